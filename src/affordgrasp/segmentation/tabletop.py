"""Class-agnostic tabletop segmentation from one RGB-D frame, with no learned weights.

What stands on a table is found from geometry and colour alone:

1. **Support plane.** The table's plane by RANSAC on the cloud (:func:`affordgrasp.cloud.estimate_support`),
   or, when the camera pose is known, gravity's "up" and the table's height
   (:func:`affordgrasp.cloud.estimate_table_height`). Every pixel gets a height above it.
2. **Foreground.** A pixel stands above the table when its height exceeds the sensor's noise there
   (3 robust sigma of the table's residual, growing with the square of the range as a stereo
   camera's does), or when its colour is far from the table's (a Mahalanobis distance in
   chromaticity and log-intensity, so that shading and shadows on the table stay table) and its
   depth, if it has any, is not below the table. Colour keeps thin, flat, dark or shiny parts a
   depth camera loses (holes) in the foreground.
3. **Cuts.** Mixed pixels (a real sensor ramps every depth step over several pixels: points float
   between an object and what lies behind it) are found as in :func:`affordgrasp.cloud.clean_depth`
   and cut out, together with strong colour edges between two non-table colours; what is left
   falls into *atoms* (4-connected components).
4. **Merging.** Two atoms that face each other across a cut are one object when their depths
   continue across it (3D connectivity: the depth difference of facing pixels within the surface
   slope and the noise), or, where one side has no depth, when their colours agree.
5. **Fill.** Cut pixels and holes of the foreground join the nearest atom within a few pixels;
   segments smaller than ``min_area_px`` (at 640 px width) are dropped.

Part proposals inside each instance come from its geometry
(:func:`affordgrasp.segmentation.parts.propose_parts`).

Frames with more than ``work_width_px`` columns are processed on a grid subsampled by an integer
stride and the labels are brought back to full size. Everything is numpy / scipy.ndimage on one
thread.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi

from ..cloud import SupportPlane, estimate_support, estimate_table_height
from ..errors import ConfigError, InputError
from ..types import CameraIntrinsics
from .joining import (
    atom_chroma,
    attached_groups,
    colour_regions,
    end_attachments,
    join_island_pairs,
    merge_atoms,
    same_colour,
)
from .parts import MAX_PROPOSALS, PartProposal, propose_parts

__all__ = ["MAX_PROPOSALS", "PartProposal", "Segmentation", "SegmenterConfig", "propose_parts", "segment_tabletop"]



@dataclass(frozen=True)
class SegmenterConfig:
    """Options of :func:`segment_tabletop` (metres, pixels at 640 px image width unless said)."""

    #: least height above the table of a foreground pixel (metres), whatever the noise
    min_height_m: float = 0.006
    #: a pixel is foreground when its height exceeds this many sigma of the table's noise at its range
    noise_k: float = 3.0
    #: colour distance from the table (Mahalanobis units) above which a pixel is not table
    colour_dist: float = 6.0
    #: side of the window in which mixed pixels are looked for (pixels; spans a sensor's edge ramp)
    ramp_window_px: int = 7
    #: least depth step between two objects that cuts them apart (metres)
    jump_m: float = 0.015
    #: a smoothed depth slope (depth change per pixel / pixel footprint) above this is a step
    step_slope: float = 2.5
    #: chromaticity difference (|dr| + |dg| of r = R / (R + G + B)) between neighbours that cuts two
    #: non-table colours apart, and under which two atoms' mean colours count as the same
    chroma_edge: float = 0.06
    #: the least contact of two atoms, for small atoms: this many times the square root of the
    #: smaller one's pixels (never more than the usual least contact)
    small_contact: float = 0.25
    #: how far apart (pixels) two atoms may face each other across a cut and still be compared
    reach_px: int = 6
    #: depth tolerance of the continuity test across a cut (metres, plus slope and noise allowances)
    continuity_m: float = 0.006
    #: segments smaller than this (pixels at 640 px width) are dropped
    min_area_px: int = 120
    #: segments smaller than this (pixels at 640 px width) get no part proposals but the whole
    min_parts_area_px: int = 400
    #: cut and hole pixels join an atom no farther than this (pixels)
    fill_px: int = 4
    #: ... and no farther than this when they have the atom's colour (pixels)
    colour_fill_px: int = 10
    #: two instances of different colours whose depths continue across their contact by a looser
    #: test (of the facing pixel pairs with depth on both sides, ``attach_close`` within the slope
    #: allowance and ``attach_strict`` without it) are not merged, but each is offered among the
    #: other's part proposals (kind ``attached``, at most ``max_attached``): a pan's handle cut off
    #: its pan, or a touching neighbour, for the picker to take or leave. (As a merge rule this
    #: joined a simulated pan to its handle but, on a real sensor's smoothed depth, the touching
    #: objects of a cluttered table too.)
    attach_close: float = 0.8
    attach_strict: float = 0.2
    max_attached: int = 3
    #: two instances that touch where one is elongated, at its end, with the median depth change
    #: across the contact under this (metres), are offered to each other as ``attached`` part
    #: proposals too, whatever their colours (a pan's handle meeting the pan's rim in a pile;
    #: :func:`~affordgrasp.segmentation.joining.end_attachments`; 0 = off)
    end_attach_dz_m: float = 0.015
    #: ... but merged when the two make an island of the foreground by themselves (nothing else
    #: touches them) and have one colour, or one is elongated (principal axes ``end_elongation``
    #: to 1 or more) and they touch at its end
    #: (:func:`~affordgrasp.segmentation.joining.join_island_pairs`)
    island_pairs: bool = True
    end_elongation: float = 2.0
    #: an island bridges gaps of up to this many pixels (a scissors' rings apart from its blades)
    island_gap_px: int = 4
    #: ... between two segments that both lie flat (95th percentile of height at most this, metres)
    island_gap_flat_m: float = 0.03
    #: images wider than this are processed on a subsampled grid (pixels)
    work_width_px: int = 320
    #: RANSAC hypotheses of the support plane
    plane_iterations: int = 150
    #: seed of the plane's RANSAC (the result is deterministic for a given seed)
    seed: int = 0

    @property
    def same_chroma(self) -> float:
        """Mean chromaticities closer than this (half ``chroma_edge``) are one colour."""
        return 0.5 * self.chroma_edge

    def __post_init__(self) -> None:
        for name in ("min_height_m", "noise_k", "colour_dist", "jump_m", "step_slope", "continuity_m", "chroma_edge"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"segmenter option {name} must be > 0, got {getattr(self, name)!r}")
        for name in ("attach_close", "attach_strict"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ConfigError(f"segmenter option {name} must be in [0, 1], got {getattr(self, name)!r}")
        if not float(self.end_attach_dz_m) >= 0:
            raise ConfigError(f"segmenter option end_attach_dz_m must be >= 0, got {self.end_attach_dz_m!r}")
        if not float(self.small_contact) >= 0:
            raise ConfigError(f"segmenter option small_contact must be >= 0, got {self.small_contact!r}")
        for name in ("max_attached", "colour_fill_px", "min_parts_area_px", "island_gap_px"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 0:
                raise ConfigError(f"segmenter option {name} must be an integer >= 0, got {v!r}")
        for name in ("ramp_window_px", "reach_px", "min_area_px", "work_width_px", "plane_iterations"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"segmenter option {name} must be a positive integer, got {v!r}")
        if self.ramp_window_px % 2 == 0:
            raise ConfigError(f"segmenter option ramp_window_px must be odd, got {self.ramp_window_px}")


@dataclass
class Segmentation:
    """The result of :func:`segment_tabletop`.

    instances: (H, W) uint16, 0 = no instance, 1..N instances ordered by size (largest first).
    parts: instance id -> its part proposals (the whole instance first). support: the table plane in
    the camera frame (None when none was found). heights_m: (H, W) float32 height above it (NaN
    without depth). timings_ms: per step.
    """

    instances: np.ndarray
    parts: dict[int, list[PartProposal]] = field(default_factory=dict)
    support: SupportPlane | None = None
    support_source: str = "none"
    heights_m: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: instance id -> the instances attached to it (offered among its part proposals, kind ``attached``)
    attached: dict[int, list[int]] = field(default_factory=dict)

    @property
    def ids(self) -> list[int]:
        return [int(i) for i in np.unique(self.instances) if i]

    def mask(self, instance: int) -> np.ndarray:
        return self.instances == int(instance)

    def parts_image(self, instance: int) -> np.ndarray:
        """(H, W) uint16 of an instance's proposals, bit k set where proposal k + 1 holds the pixel."""
        out = np.zeros(self.instances.shape, np.uint16)
        for k, p in enumerate(self.parts.get(int(instance), [])[:MAX_PROPOSALS]):
            v0, v1, u0, u1 = p.box
            out[v0:v1, u0:u1][p.crop] |= np.uint16(1 << k)
        return out

    def describe(self) -> list[dict]:
        """One JSON-able entry per instance: id, pixels, box, median height and its proposals."""
        out = []
        for i in self.ids:
            m = self.mask(i)
            v, u = np.nonzero(m)
            h = self.heights_m[m] if self.heights_m is not None else np.array([])
            h = h[np.isfinite(h)]
            out.append({"id": i, "pixels": int(m.sum()),
                        "box_xyxy": [int(u.min()), int(v.min()), int(u.max()) + 1, int(v.max()) + 1],
                        "height_m": round(float(np.percentile(h, 95)), 4) if len(h) else None,
                        "attached": list(self.attached.get(i, [])),
                        "parts": [{"index": k + 1, "bit": k, "kind": p.kind, "axis": p.axis, "pixels": p.pixels}
                                  for k, p in enumerate(self.parts.get(i, [])[:MAX_PROPOSALS])]})
        return out


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

def _window_min_max(z: np.ndarray, valid: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    big = np.float32(1e3)
    lo = ndi.minimum_filter(np.where(valid, z, big), size=size, mode="nearest")
    hi = ndi.maximum_filter(np.where(valid, z, 0).astype(np.float32), size=size, mode="nearest")
    return lo, hi


def _median3x3(z: np.ndarray) -> np.ndarray:
    """3x3 median with edge replication, equal to ``ndimage.median_filter(z, 3, mode="nearest")``,
    by a 19-exchange selection network on the nine shifted images (several times faster)."""
    zp = np.pad(z, 1, mode="edge")
    H, W = z.shape
    p = [zp[dv: dv + H, du: du + W] for dv in range(3) for du in range(3)]

    def srt(a: int, b: int) -> None:
        p[a], p[b] = np.minimum(p[a], p[b]), np.maximum(p[a], p[b])

    for a, b in ((1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3), (5, 8),
                 (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2)):
        srt(a, b)
    return np.ascontiguousarray(p[4])


def _colour_features(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32: two chromaticities and a log-intensity (shading and shadows move the last)."""
    f = rgb.astype(np.float32) + 4.0
    s = f.sum(axis=2)
    out = np.empty(rgb.shape[:2] + (3,), np.float32)
    out[..., 0] = f[..., 0] / s
    out[..., 1] = f[..., 1] / s
    out[..., 2] = np.log(s) * 0.08  # intensity counts less than chromaticity
    return out


def _table_colour_distance(feat: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Mahalanobis distance of every pixel's colour from the table pixels' colours."""
    sample = feat[table]
    if len(sample) > 5000:
        sample = sample[:: len(sample) // 5000 + 1]
    if len(sample) < 50:
        return np.zeros(feat.shape[:2], np.float32)
    med = np.median(sample, axis=0)
    cov = np.cov((sample - med).T) + np.eye(3) * 1e-6
    # robust: refit on the table pixels within 3 sigma
    d = (sample - med) @ np.linalg.inv(cov)
    d2 = np.einsum("ij,ij->i", d, sample - med)
    keep = d2 < 9.0
    if keep.sum() > 50:
        med = sample[keep].mean(axis=0)
        cov = np.cov((sample[keep] - med).T) * 1.2
    # a floor: a rendered table is one flat colour, a real one is not; neither is told apart from
    # an object by a chromaticity step under 1 % or an intensity step under ~10 %
    cov = cov + np.diag([0.008 ** 2, 0.008 ** 2, 0.01 ** 2])
    inv = np.linalg.inv(cov).astype(np.float32)
    x = [feat[..., c] - np.float32(med[c]) for c in range(3)]
    # x^T inv x on the three planes (a (N, 3) @ (3, 3) product is slow for so small an inner size)
    d2 = (inv[0, 0] * x[0] * x[0] + inv[1, 1] * x[1] * x[1] + inv[2, 2] * x[2] * x[2]
          + 2 * (inv[0, 1] * x[0] * x[1] + inv[0, 2] * x[0] * x[2] + inv[1, 2] * x[1] * x[2]))
    return np.sqrt(np.maximum(d2, 0.0)).astype(np.float32)


def _support(points: np.ndarray, T_world_camera: np.ndarray | None, cfg: SegmenterConfig):
    """(SupportPlane or None, source): the table from the camera pose (gravity and the table's
    height) when it is known and rigid, else by RANSAC."""
    if T_world_camera is not None:
        T = np.asarray(T_world_camera, float)
        z = estimate_table_height(points, T)
        # height above the table: world z - z_table = R[2] . p + t_z - z_table
        n = T[2, :3]
        if z is not None and abs(float(np.linalg.norm(n)) - 1.0) < 1e-3:
            n = n / np.linalg.norm(n)
            d = float(T[2, 3] - z)
            h = points @ n + d
            near = h[np.abs(h) < 0.02]
            sigma = 1.4826 * float(np.median(np.abs(near - np.median(near)))) if len(near) > 50 else 0.002
            return SupportPlane(n, d, float((np.abs(h) < 0.008).mean()), sigma), "camera_pose"
    plane = estimate_support(points, iterations=cfg.plane_iterations, max_points=3000, seed=cfg.seed)
    return plane, ("plane_fit" if plane is not None else "none")


def _subsample(rgb: np.ndarray, depth: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    if stride == 1:
        return rgb, depth
    H, W = depth.shape
    h, w = H // stride, W // stride
    # block sums as stride * stride strided slices (much faster than reductions over a reshaped view)
    rs = np.zeros((h, w, 3), np.uint32)
    s = np.zeros((h, w), np.float32)
    n = np.zeros((h, w), np.int32)
    for dv in range(stride):
        for du in range(stride):
            rs += rgb[dv: h * stride: stride, du: w * stride: stride]
            zb = depth[dv: h * stride: stride, du: w * stride: stride]
            ok = np.isfinite(zb) & (zb > 0)
            s += np.where(ok, zb, np.float32(0))
            n += ok
    r = (rs // (stride * stride)).astype(np.uint8)
    z = np.where(n >= (stride * stride + 1) // 2, s / np.maximum(n, 1), 0).astype(np.float32)
    return r, z


def _upsample(labels: np.ndarray, stride: int, shape: tuple[int, int]) -> np.ndarray:
    if stride == 1:
        return labels
    up = np.repeat(np.repeat(labels, stride, axis=0), stride, axis=1)
    out = np.zeros(shape, labels.dtype)
    h, w = min(shape[0], up.shape[0]), min(shape[1], up.shape[1])
    out[:h, :w] = up[:h, :w]
    return out


# --------------------------------------------------------------------------
# instances
# --------------------------------------------------------------------------

def _instances(rgb: np.ndarray, z: np.ndarray, K: CameraIntrinsics, T_world_camera: np.ndarray | None,
               cfg: SegmenterConfig, timings: dict[str, float]):
    H, W = z.shape
    scale = W / 640.0
    t0 = time.perf_counter()
    valid = np.isfinite(z) & (z > 0)
    z = np.where(valid, z, 0).astype(np.float32)
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float32)
    X = (uu - np.float32(K.cx)) * z / np.float32(K.fx)
    Y = (vv - np.float32(K.cy)) * z / np.float32(K.fy)
    step = max(1, int(round(3 * scale)))
    sub = valid[::step, ::step]
    pts = np.stack([X[::step, ::step][sub], Y[::step, ::step][sub], z[::step, ::step][sub]], axis=1).astype(np.float64)
    plane, source = _support(pts, T_world_camera, cfg)
    timings["plane"] = (time.perf_counter() - t0) * 1e3
    if plane is None:
        raise InputError("segment: no support plane (table) found in the depth image")
    t0 = time.perf_counter()
    n = plane.normal_cam.astype(np.float32)
    h = np.where(valid, X * n[0] + Y * n[1] + z * n[2] + np.float32(plane.offset_m), np.nan).astype(np.float32)
    # the noise at each pixel's range (stereo: sigma grows with the square of the range)
    table = valid & (np.abs(h) < max(3 * plane.residual_std_m, 0.004))
    z_ref = float(np.median(z[table][::7])) if table.any() else float(np.median(z[valid][::7]))
    sigma0 = max(float(plane.residual_std_m), 0.0005)
    sigma_z = (sigma0 * (np.where(valid, z, z_ref) / z_ref) ** 2).astype(np.float32)
    thr = np.maximum(cfg.min_height_m, cfg.noise_k * sigma_z)
    feat = _colour_features(rgb)
    table_tight = valid & (np.abs(h) < 2 * sigma_z)
    cd = _table_colour_distance(feat, table_tight)
    high = valid & (h > thr)
    colourful = cd > cfg.colour_dist
    not_below = ~valid | (h > -3 * sigma_z)
    # colour-only pixels count where depth is missing or not below the table (thin flat parts)
    # (the opening takes noise specks off the heights; thin coloured parts, a stem, stay)
    fg = ndi.binary_opening(high, structure=np.ones((3, 3), bool)) | (colourful & not_below)
    timings["foreground"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    # cuts: depth steps between two objects. A sensor ramps a step over several pixels and its noise
    # is several millimetres, so steps are found on the depth smoothed over a window of valid pixels,
    # where the slope (depth change per pixel over the pixel's footprint) is steeper than any
    # surface seen from the camera (a ramped step of a few centimetres is, a wall at 50 degrees not)
    win = max(3, int(round(cfg.ramp_window_px * scale)) | 1)
    wv = ndi.uniform_filter(valid.astype(np.float32), win, mode="nearest")
    zs = ndi.uniform_filter(z, win, mode="nearest") / np.maximum(wv, 1e-3)
    vm = valid & (wv > 0.5)
    gy, gx = np.gradient(zs)
    pix = np.where(valid, z, z_ref) / np.float32(K.fx)
    slope = np.sqrt(gx * gx + gy * gy) / pix
    lo, hi = _window_min_max(zs, vm, win)
    n_r = (uu - np.float32(K.cx)) / np.float32(K.fx) * n[0] + (vv - np.float32(K.cy)) / np.float32(K.fy) * n[1] + n[2]
    far_above = hi * n_r + np.float32(plane.offset_m) > thr  # the far side is an object, not the table
    mixed = vm & (slope > cfg.step_slope) & ((hi - lo) > cfg.jump_m) & far_above
    # cuts: chromaticity edges between two non-table colours (shading changes intensity, not these)
    cr, cg = np.ascontiguousarray(feat[..., 0]), np.ascontiguousarray(feat[..., 1])
    dc = np.zeros((H, W), np.float32)
    dc[:, :-1] = np.abs(cr[:, 1:] - cr[:, :-1]) + np.abs(cg[:, 1:] - cg[:, :-1])
    dc[:-1] = np.maximum(dc[:-1], np.abs(cr[1:] - cr[:-1]) + np.abs(cg[1:] - cg[:-1]))
    cedge = (dc > cfg.chroma_edge) & colourful
    cuts = mixed | cedge
    core = fg & ~cuts
    atoms, n_atoms = ndi.label(core)
    # specks are no atoms (they would bridge two objects in the merging); the fill gives them back
    sizes = np.bincount(atoms.ravel(), minlength=n_atoms + 1)
    small = sizes < max(4, int(round(12 * scale * scale)))
    small[0] = False
    if small.any():
        keep = np.cumsum(~small) - 1
        keep[small] = 0
        keep[0] = 0
        atoms = keep[atoms].astype(np.int32)
        n_atoms = int(keep.max())
    timings["atoms"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    pix_m = (np.where(valid, z, z_ref) / np.float32(K.fx)).astype(np.float32)
    # the continuity test: median-filtered depth (noise down, steps kept sharp)
    zmed = _median3x3(z)
    vmed = valid & (zmed > 0)
    roots, loose = merge_atoms(atoms, n_atoms, zmed, vmed, rgb, pix_m, 0.6 * sigma_z, cfg, scale)
    timings["merge"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    # fill the cut and hole pixels of the foreground from the nearest atom within fill_px, or within
    # colour_fill_px where the pixel has that atom's colour (a handle's side lost to its edge ramp)
    fill = max(1, int(round(cfg.fill_px * scale)))
    far = max(fill, int(round(cfg.colour_fill_px * scale)))
    todo = fg & (atoms == 0)
    if todo.any():
        dist, (iv, iu) = ndi.distance_transform_edt(atoms == 0, return_indices=True)
        atoms = atoms.copy()
        take = todo & (dist <= fill)
        if far > fill:
            cand = todo & ~take & (dist <= far)
            if cand.any():
                cols = atom_chroma(atoms, n_atoms, feat)
                near = atoms[iv[cand], iu[cand]]
                dch = np.abs(feat[..., :2][cand] - cols[near]).sum(axis=1)
                take[cand] = dch < cfg.same_chroma
        atoms[take] = atoms[iv[take], iu[take]]
    merged = roots[atoms]
    min_area = max(8, int(cfg.min_area_px * scale * scale))
    if cfg.island_pairs:
        chroma = atom_chroma(merged, int(merged.max()), feat)
        roots = join_island_pairs(merged, roots, loose, min_area, chroma, cfg.same_chroma,
                                   cfg.end_elongation, int(round(cfg.island_gap_px * scale)), h, cfg.island_gap_flat_m)
        merged = roots[atoms]
    # holes inside an instance (no depth, table-like colour: a reflection) stay out; drop specks
    ids, counts = np.unique(merged[merged > 0], return_counts=True)
    keep = ids[counts >= min_area]
    order = keep[np.argsort(-counts[counts >= min_area], kind="stable")]
    lut = np.zeros(int(merged.max()) + 1, np.uint16)
    lut[order] = np.arange(1, len(order) + 1, dtype=np.uint16)
    labels = lut[merged]
    attached: dict[int, set[int]] = {}
    pairs = [(int(lut[roots[a]]), int(lut[roots[b]])) for a, b, *_ in loose]
    if cfg.end_attach_dz_m > 0:
        pairs += end_attachments(labels, zmed, vmed, cfg.end_elongation, cfg.end_attach_dz_m,
                                 max(3, int(round(12 * scale))), heights=h, flat_m=cfg.island_gap_flat_m)
    for ia, ib in pairs:
        if ia and ib and ia != ib:
            attached.setdefault(ia, set()).add(ib)
            attached.setdefault(ib, set()).add(ia)
    regions = colour_regions(np.where(labels > 0, atoms, 0), labels, n_atoms, feat, cfg.same_chroma)
    timings["fill"] = (time.perf_counter() - t0) * 1e3
    inst_chroma = atom_chroma(labels.astype(np.int64), len(order), feat)
    # the colour regions' mean chromaticities (for an attached piece's regions of its colour)
    reg_chroma = atom_chroma(regions, int(regions.max()), feat) if attached else None
    return (labels, plane, source, h, np.where(vm, zs, 0).astype(np.float32), regions, attached, inst_chroma,
            reg_chroma)


# --------------------------------------------------------------------------
# part proposals
# --------------------------------------------------------------------------

def _with_own_colour(i: int, labels: np.ndarray, regions: np.ndarray, reg_chroma: np.ndarray,
                     inst_chroma: np.ndarray, offered: list[int], groups: list[list[int]], same: float,
                     limit: int) -> list[PartProposal]:
    """Proposals of instance ``i``: each attached piece (an instance of ``offered`` or one of
    ``groups``) joined with the colour regions of ``i`` that have its colour, where those are a
    part of ``i`` (each under 60 % of it), at most ``limit``."""
    mask_i = labels == i
    n_i = int(mask_i.sum())
    ids, counts = np.unique(regions[mask_i], return_counts=True)
    ids = ids[(ids > 0) & (counts < 0.6 * n_i) & (counts >= 8)]
    out: list[PartProposal] = []
    if not len(ids):
        return out
    for piece in [[j] for j in offered] + groups:
        c = inst_chroma[piece].mean(axis=0)
        near = ids[np.abs(reg_chroma[ids] - c).sum(axis=1) < same]
        if not len(near):
            continue
        mask = np.isin(labels, piece) | (mask_i & np.isin(regions, near))
        out.append(PartProposal.from_mask(mask, "attached", "+".join(str(j) for j in piece) + " with its colour"))
        if len(out) >= limit:
            break
    return out


def segment_tabletop(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                     T_world_camera: np.ndarray | None = None, config: SegmenterConfig | None = None,
                     parts: bool = True, max_proposals: int = 16) -> Segmentation:
    """Class-agnostic instances (and, with ``parts``, part proposals) of what stands on the table.

    rgb: (H, W, 3) uint8. depth_m: (H, W) metres along the optical axis, 0 / NaN = no reading.
    intrinsics: of the full-size image. T_world_camera: 4x4 (gravity and the table's height) or None
    (the table is found by RANSAC). Raises InputError on mismatched shapes or when no table plane is
    found."""
    cfg = config or SegmenterConfig()
    rgb = np.asarray(rgb)
    depth = np.asarray(depth_m, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or depth.ndim != 2 or rgb.shape[:2] != depth.shape:
        raise InputError(f"segment: rgb {rgb.shape} and depth {depth.shape} must be (H, W, 3) and (H, W)")
    if (intrinsics.width, intrinsics.height) != (depth.shape[1], depth.shape[0]):
        raise InputError(f"segment: the camera is {intrinsics.width}x{intrinsics.height} but the images are "
                         f"{depth.shape[1]}x{depth.shape[0]}")
    if rgb.dtype != np.uint8:
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    H, W = depth.shape
    stride = max(1, int(np.ceil(W / cfg.work_width_px - 1e-9)))
    r_s, z_s = _subsample(rgb, depth, stride)
    K = intrinsics
    K_s = CameraIntrinsics(z_s.shape[1], z_s.shape[0], K.fx / stride, K.fy / stride,
                           (K.cx + 0.5) / stride - 0.5, (K.cy + 0.5) / stride - 0.5) if stride > 1 else K
    labels_s, plane, source, h_s, zs_s, regions_s, attached, inst_chroma, reg_chroma = _instances(
        r_s, z_s, K_s, T_world_camera, cfg, timings)
    t0 = time.perf_counter()
    props: dict[int, list[PartProposal]] = {}
    offered: dict[int, list[int]] = {}
    if parts:
        T_sc = plane.T_support_camera()
        scale_s = labels_s.shape[1] / 640.0
        boxes = ndi.find_objects(labels_s)
        for i, sl in enumerate(boxes, 1):
            if sl is None:
                continue
            mask_i = labels_s[sl] == i
            if mask_i.sum() < cfg.min_parts_area_px * (scale_s * scale_s):
                # too small to have parts worth a proposal (a fragment, a cap): the whole only
                props[i] = [PartProposal(mask_i, (sl[0].start, sl[0].stop, sl[1].start, sl[1].stop),
                                         labels_s.shape, "whole")]
                continue
            props[i] = propose_parts(labels_s == i, zs_s, K_s, T_sc, max_proposals, sl, regions=regions_s)
        # the instances attached to one (a handle the strict test cut off its body, or a neighbour
        # touching it) follow its whole as proposals of their own: the picker may take them as the part
        sizes = np.bincount(labels_s.ravel())
        for i, js in attached.items():
            if i not in props:
                continue
            offered[i] = sorted(js, key=lambda j: -int(sizes[j]))[: cfg.max_attached]
            extra = [PartProposal.from_mask(labels_s == j, "attached", f"instance {j}") for j in offered[i]]
            # the waist of the instance with its neighbours of its colour (a glass's stem, which
            # lies in its foot when the foot came out apart)
            kin = [j for j in js if same_colour(inst_chroma, i, j, cfg.same_chroma)]
            if kin:
                union = np.isin(labels_s, [i] + kin)
                extra += [p for p in propose_parts(union, zs_s, K_s, T_sc, max_proposals, waist_only=True)
                          if p.kind == "waist"]
            groups = attached_groups(i, attached, inst_chroma, cfg.same_chroma)[: cfg.max_attached]
            for group in groups:
                extra.append(PartProposal.from_mask(np.isin(labels_s, group), "attached",
                                                    "instances " + "+".join(str(g) for g in group)))
                offered[i] = sorted(set(offered[i]) | set(group))
            # an attached piece with the colour region of the instance that continues it (a kettle's
            # handle whose posts lie in the body's instance and whose bar came out apart)
            extra += _with_own_colour(i, labels_s, regions_s, reg_chroma, inst_chroma, offered[i], groups,
                                      cfg.same_chroma, cfg.max_attached)
            props[i] = (props[i][:1] + extra + props[i][1:])[:max_proposals]
    timings["parts"] = (time.perf_counter() - t0) * 1e3
    labels = _upsample(labels_s, stride, (H, W))
    if stride > 1:
        props = {i: [p.upsampled(stride, (H, W)) for p in ps] for i, ps in props.items()}
        h_full = _upsample(np.nan_to_num(h_s, nan=-1e3), stride, (H, W))
        heights = np.where(h_full > -1e2, h_full, np.nan).astype(np.float32)
    else:
        heights = h_s
    timings["total"] = (time.perf_counter() - t_all) * 1e3
    return Segmentation(labels, props, plane, source, heights, timings,
                        {i: sorted(js) for i, js in sorted(offered.items()) if js})
