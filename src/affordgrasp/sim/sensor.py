"""Depth-sensor models for the simulated camera: what a real RGB-D camera does to a perfect depth image.

A profile is a :class:`SensorProfile` (every parameter with its unit and where its value comes
from, in the field's metadata); :data:`PROFILES` holds the named ones:

- ``clean``: the renderer's depth untouched (the benchmark's historical input).
- ``realsense``: an Intel RealSense D435-like active-stereo camera, calibrated on a real
  tabletop frame of a D435 (1280x720, depth aligned to colour, table at 0.45-0.6 m).

The ``realsense`` model, applied to the rendered depth ``z0`` (metres) and RGB:

1. **Mixed pixels.** Stereo matching averages over a window, so every depth step becomes a
   ramp: ``z = box_filter(z0, ramp_px)`` (a step turns into a linear ramp ``ramp_px`` pixels
   wide: points float between an object's edge and the table behind it).
2. **Axial noise**, growing with the square of the range as the D400 depth-error model does
   (``sigma = sigma_ref * (z / z_ref)^2``), spatially correlated over a few pixels as on the
   real frame (a Gaussian-smoothed white field, scaled so that its per-pixel std is ``sigma``).
3. **Quantisation** to ``quant_m`` (the 16-bit millimetre depth format).
4. **Holes** (depth 0):
   - *shadows*: background next to a depth step, seen by the reference imager but hidden from
     the second one by the foreground (baseline horizontal, so on one side of objects only).
     Pixel u is hidden when a pixel k columns towards the other imager has a disparity
     larger by at least k: ``d(u -/+ k) - d(u) >= k`` with ``d = fx * baseline / z0``. The
     band is as wide as the disparity step (a few pixels at tabletop range);
   - *dropouts* on surfaces the matcher cannot see: dark ones (little reflected IR), bare
     metal (specular: unsaturated grey in the rendered RGB) and parts thinner than a few
     pixels (a grey closing of ``z0`` removes them); drawn as blobs with a probability
     per pixel, from the rendered RGB and the depth geometry only (no segmentation labels);
   - *range*: nothing nearer than ``min_range_m``.

Pixel sizes (ramp, correlation, blobs, thin parts) are stated at ``reference_width_px`` and
scale with the rendered width. Everything is vectorised numpy / scipy.ndimage; deterministic for
a given ``numpy.random.Generator`` (the scene seed drives it, see ``Scene.render``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..errors import InputError


def _param(default: Any, unit: str, source: str):
    """A profile field: its default, unit and where the value comes from (in the field's metadata)."""
    return field(default=default, metadata={"unit": unit, "source": source})


@dataclass(frozen=True)
class SensorProfile:
    """A depth-sensor model. ``ideal=True`` returns the rendered depth untouched (``clean``)."""

    name: str = _param("custom", "-", "the profile's name, recorded with every episode")
    ideal: bool = _param(False, "-", "True: no sensor effects at all (perfect depth)")
    reference_width_px: int = _param(
        640, "px", "image width at which the pixel sizes below are stated; they scale with the rendered width")
    # --- mixed pixels
    ramp_px: int = _param(
        7, "px", "real D435 frame: edges are ramps of 6-15 px at 1280x720 (5-12 mm at 0.5 m); 7 px is 12 mm "
                 "at the simulated camera's 0.8 m and 1.75 mm/px (odd, so the ramp is centred on the edge)")
    # --- axial noise
    noise_sigma_ref_m: float = _param(
        0.0026, "m", "real D435 frame: a plane fitted to the table (0.40-0.60 m, median 0.52 m) leaves 2.70 mm "
                     "residual std; minus 1 mm quantisation and referred to 0.5 m with the z^2 law: 2.6 mm")
    noise_ref_depth_m: float = _param(0.5, "m", "range at which noise_sigma_ref_m holds")
    noise_range_exponent: float = _param(
        2.0, "-", "Intel D400 depth-RMS-error model: error = z^2 * subpixel / (focal_px * baseline), i.e. z^2")
    noise_corr_px: float = _param(
        1.75, "px", "real D435 frame: table residuals correlate 0.95 / 0.78 / 0.61 / 0.35 at 1 / 3 / 5 / 8 px "
                    "(1280 wide), a Gaussian of ~3.5 px; halved for the 640-wide simulated image")
    quant_m: float = _param(0.001, "m", "depth stored as uint16 millimetres (z16, depth scale 0.001)")
    # --- shadows
    baseline_m: float = _param(0.050, "m", "D435 stereo baseline (Intel D400 datasheet: 50 mm)")
    shadow_side: str = _param(
        "right", "-", "side of a foreground edge on which the background is hidden: 'right' or 'left' in the "
                      "image. Real frame: 4.4 % holes within 3-7 px right of objects' depth steps, 0.5 % left")
    # --- dropouts
    dark_luma: float = _param(
        0.30, "luma 0-1", "real frame: depth is missing on 1-6 % of pixels darker than 0.3 luma, 0.1 % above")
    dark_drop_prob: float = _param(
        0.08, "probability", "real frame: 6 % holes at luma 0.05-0.1, ~1 % at 0.1-0.3 (away from depth steps); "
                             "the dropout probability rises linearly from 0 at dark_luma to this at black")
    metal_max_saturation: float = _param(
        0.15, "HSV saturation 0-1", "bare metal renders as a cool (blue >= red), unsaturated grey: the simulator's "
                                    "METAL palette has saturation 0.08-0.09; its white ceramic, paper and paint are "
                                    "warm (blue < red) and are not taken for metal. A colour cue: the renderer has "
                                    "no materials")
    metal_luma: tuple = _param(
        (0.30, 0.80), "luma 0-1", "luma band of rendered bare metal (METAL albedo 0.6-0.78 under the sim's "
                                  "ambient 0.55 + diffuse 0.5 shading)")
    metal_drop_prob: float = _param(
        0.30, "probability", "real frame: 30 % of the unsaturated grey pixels on the aluminium robot are holes "
                             "(26-66 % per region; their valid depth is 0.34-0.41 m, well above min range)")
    thin_px: int = _param(
        4, "px", "parts narrower than this (7 mm at 0.8 m) are matched unreliably: below ~half the 7 px "
                 "matching window (chosen; the real frame has no thin part to measure)")
    thin_min_height_m: float = _param(0.01, "m", "a thin part must stand this far in front of what is behind it")
    thin_drop_prob: float = _param(0.5, "probability", "chosen (not measured; see thin_px)")
    dropout_blob_px: float = _param(
        1.5, "px", "dropouts come as blobs: real frame holes away from edges form components of median 4-6 px")
    min_range_m: float = _param(0.28, "m", "D435 minimum depth at 1280x720 (Intel datasheet: ~0.28 m)")
    # --- what the profile produces (checked by the unit tests)
    hole_fraction_range: tuple = _param(
        (0.02, 0.25), "fraction", "holes around a tabletop object (its box grown by 10 px): the issue's "
                                  "2-25 %; the real frame has 10.5 % overall, 0.8 % in its objects' half")
    shadow_band_px: tuple = _param((2, 5), "px", "real frame: hole bands 2-5 px wide along object edges")

    def __post_init__(self):
        if self.shadow_side not in ("left", "right"):
            raise InputError(f"sensor {self.name}: shadow_side must be 'left' or 'right', got {self.shadow_side!r}")
        for f in ("ramp_px", "thin_px", "reference_width_px"):
            if int(getattr(self, f)) < 1:
                raise InputError(f"sensor {self.name}: {f} must be >= 1 px")
        for f in ("dark_drop_prob", "metal_drop_prob", "thin_drop_prob"):
            if not 0.0 <= float(getattr(self, f)) <= 1.0:
                raise InputError(f"sensor {self.name}: {f} must be a probability in [0, 1]")
        for f in ("noise_sigma_ref_m", "noise_ref_depth_m", "quant_m", "baseline_m", "noise_corr_px",
                  "dropout_blob_px"):
            if not float(getattr(self, f)) >= 0.0:
                raise InputError(f"sensor {self.name}: {f} must be >= 0")

    # ------------------------------------------------------------------ description
    def describe(self) -> dict[str, dict[str, Any]]:
        """``{field: {"value", "unit", "source"}}`` for every parameter (for reports and ``--help``)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = {"value": list(v) if isinstance(v, tuple) else v, "unit": f.metadata.get("unit"),
                           "source": f.metadata.get("source")}
        return out

    def summary(self) -> str:
        """One line saying what the profile does (report headers)."""
        if self.ideal:
            return f"{self.name}: perfect rendered depth (no sensor effects)"
        return (f"{self.name}: simulated D435-like depth: edge ramps {self.ramp_px} px, axial noise "
                f"{self.noise_sigma_ref_m * 1e3:.1f} mm at {self.noise_ref_depth_m:.1f} m growing with z^"
                f"{self.noise_range_exponent:g}, {self.quant_m * 1e3:g} mm steps, shadow holes "
                f"({self.shadow_side} of objects, baseline {self.baseline_m * 1e3:.0f} mm), dropouts on dark, "
                "bare-metal and thin parts")

    # ------------------------------------------------------------------ the model
    def scaled_px(self, value: float, width: int) -> float:
        return float(value) * int(width) / float(self.reference_width_px)

    def sigma_m(self, z_m: np.ndarray) -> np.ndarray:
        """Per-pixel axial noise std (metres) at range ``z_m`` (metres)."""
        r = np.asarray(z_m) / np.float32(self.noise_ref_depth_m)
        e = self.noise_range_exponent
        return np.float32(self.noise_sigma_ref_m) * (r * r if e == 2 else r ** e)

    def apply(self, depth_m: np.ndarray, rgb: np.ndarray, fx_px: float, rng: np.random.Generator) -> np.ndarray:
        """The sensor's depth image (float32 metres, 0 = no reading) for a rendered frame.

        depth_m: (H, W) rendered metric depth (> 0). rgb: (H, W, 3) uint8 rendered colour.
        fx_px: horizontal focal length (pixels). rng: drives the noise and the dropouts.
        """
        if self.ideal:
            return depth_m
        from scipy import ndimage as ndi
        from scipy.special import ndtr

        z0 = np.asarray(depth_m, dtype=np.float32)
        H, W = z0.shape
        # 1. mixed pixels: a box filter turns every step into a ramp ramp_w pixels wide
        ramp_w = _odd(self.scaled_px(self.ramp_px, W))
        z = ndi.uniform_filter(z0, size=ramp_w, mode="nearest") if ramp_w > 1 else z0.copy()
        # 2. range-dependent, spatially correlated axial noise
        if self.noise_sigma_ref_m > 0:
            z += self.sigma_m(z).astype(np.float32) * _correlated_normal(
                rng, (H, W), self.scaled_px(self.noise_corr_px, W))
        # 3. quantisation
        if self.quant_m > 0:
            z = (np.rint(z / np.float32(self.quant_m)) * np.float32(self.quant_m)).astype(np.float32)
        # 4. holes
        holes = shadow_mask(z0, fx_px, self.baseline_m, self.shadow_side)
        # dropouts, at half resolution (a quarter of the cost; blobs of 2x2 pixels and more anyway)
        p_drop = self.dropout_probability(z0[::2, ::2], np.asarray(rgb)[::2, ::2], scale_px=W / 2.0)
        if p_drop is not None:  # blobs: a smooth field, uniform per pixel, below the probability
            u = ndtr(_correlated_normal(rng, p_drop.shape, self.scaled_px(self.dropout_blob_px, W) / 2.0))
            drop = u < p_drop
            holes |= np.repeat(np.repeat(drop, 2, axis=0), 2, axis=1)[:H, :W]
        holes |= z0 < self.min_range_m
        z[holes] = 0.0
        np.maximum(z, 0.0, out=z)
        return z

    def dropout_probability(self, depth_m: np.ndarray, rgb: np.ndarray, scale_px: float | None = None
                            ) -> np.ndarray | None:
        """(H, W) float32 probability that a pixel gives no depth (dark, bare-metal, thin), or None if all 0.

        ``scale_px``: the image width the pixel sizes scale with (default: this image's width).
        """
        rgb = np.asarray(rgb)
        r, g, b = (rgb[..., i].astype(np.float32) for i in range(3))
        luma = (np.float32(0.299 / 255) * r + np.float32(0.587 / 255) * g + np.float32(0.114 / 255) * b)
        p = np.zeros(luma.shape, dtype=np.float32)
        if self.dark_drop_prob > 0 and self.dark_luma > 0:
            p = np.float32(self.dark_drop_prob) * np.clip(1.0 - luma / np.float32(self.dark_luma), 0.0, 1.0)
        if self.metal_drop_prob > 0:
            mx = np.maximum(np.maximum(r, g), b)
            mn = np.minimum(np.minimum(r, g), b)
            lo, hi = self.metal_luma
            metal = (mx - mn) < np.float32(self.metal_max_saturation) * np.maximum(mx, 1.0)
            metal &= (luma >= lo) & (luma <= hi) & (b >= r)  # cool grey; white paint, paper, ceramic are warm
            p = np.where(metal, np.maximum(p, np.float32(self.metal_drop_prob)), p)
        width = depth_m.shape[1] if scale_px is None else scale_px
        thin_w = _odd(self.scaled_px(self.thin_px, width) + 1)  # parts narrower than thin_w - 1 px go
        if self.thin_drop_prob > 0 and thin_w >= 3:
            z = np.asarray(depth_m, dtype=np.float32)
            h = np.float32(self.thin_min_height_m)
            thin = np.zeros(z.shape, dtype=bool)
            for axis in (0, 1):  # a grey closing along each image axis removes what is narrower than thin_w
                closed = _sliding(_sliding(z, thin_w, axis, np.maximum), thin_w, axis, np.minimum)
                thin |= (closed - z) > h
            p = np.where(thin, np.maximum(p, np.float32(self.thin_drop_prob)), p)
        return p if p.any() else None


def _odd(x: float) -> int:
    n = max(1, int(round(x)))
    return n if n % 2 else n + 1


def _sliding(a: np.ndarray, size: int, axis: int, op) -> np.ndarray:
    """Centred running ``op`` (np.maximum / np.minimum) over ``size`` (odd) pixels along ``axis``, edges repeated."""
    r = size // 2
    pad = [(0, 0), (0, 0)]
    pad[axis] = (r, r)
    ap = np.pad(a, pad, mode="edge")
    n = a.shape[axis]
    sl = [slice(None), slice(None)]
    sl[axis] = slice(0, n)
    out = ap[tuple(sl)].copy()
    for k in range(1, size):
        sl[axis] = slice(k, k + n)
        op(out, ap[tuple(sl)], out=out)
    return out


def _correlated_normal(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> np.ndarray:
    """A stationary, close to Gaussian field with unit per-pixel std and a Gaussian correlation of ``sigma_px``
    pixels: white uniform noise (unit variance) smoothed by a Gaussian (many samples per pixel, so close to
    normal) and rescaled by the kernel's norm."""
    from scipy import ndimage as ndi

    w = rng.random(shape, dtype=np.float32)
    w -= np.float32(0.5)
    w *= np.float32(math.sqrt(12.0))
    if sigma_px <= 0.3:
        return w
    g = ndi.gaussian_filter(w, sigma_px, mode="reflect", truncate=3.0)
    r = int(3.0 * sigma_px + 0.5)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    k /= k.sum()
    g *= np.float32(1.0 / float(np.sum(k ** 2)))  # 2-D variance = (sum of the 1-D kernel squared)^2
    return g


def shadow_mask(depth_m: np.ndarray, fx_px: float, baseline_m: float, side: str = "right") -> np.ndarray:
    """(H, W) bool: pixels hidden from the second imager of a horizontal stereo pair.

    Pixel u (``side='right'``: the background right of a foreground edge) is hidden when some
    pixel u - k (k = 1, 2, ...) has a disparity larger by at least k, ``d = fx * b / z``.
    With ``e(u) = d(u) + u`` that is ``max_{k>=1} e(u - k) >= e(u)``: one running maximum per row.
    """
    from scipy import ndimage as ndi

    z = np.asarray(depth_m, dtype=np.float32)
    if baseline_m <= 0:
        return np.zeros(z.shape, dtype=bool)
    d = np.float32(fx_px * baseline_m) / np.maximum(z, np.float32(1e-3))
    if side == "left":
        d = d[:, ::-1]
    H, W = d.shape
    k_max = int(min(max(2.0, math.ceil(float(d.max() - d.min())) + 1), W - 1))
    e = d + np.arange(W, dtype=np.float32)[None, :]
    prev = np.empty_like(e)
    prev[:, 0] = -np.inf
    prev[:, 1:] = e[:, :-1]  # prev[u] = e[u - 1]
    # running max of prev over [u - k_max + 1, u]: a window of k_max ending at u
    run = ndi.maximum_filter1d(prev, size=k_max, axis=1, origin=(k_max - 1) // 2, mode="nearest")
    hidden = run >= e
    return hidden[:, ::-1] if side == "left" else hidden


#: Named profiles. ``clean`` leaves the rendered depth untouched; ``realsense`` is D435-like.
PROFILES: dict[str, SensorProfile] = {
    "clean": SensorProfile(name="clean", ideal=True),
    "realsense": SensorProfile(name="realsense"),
}
SENSORS: tuple[str, ...] = tuple(PROFILES)


def sensor_profile(name: str | SensorProfile) -> SensorProfile:
    """The profile called ``name`` (or ``name`` itself if it is a profile); InputError lists the choices."""
    if isinstance(name, SensorProfile):
        return name
    if not isinstance(name, str) or name not in PROFILES:
        raise InputError(f"unknown sensor {name!r}; choose one of: {', '.join(SENSORS)}")
    return PROFILES[name]
