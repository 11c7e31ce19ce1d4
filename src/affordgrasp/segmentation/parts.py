"""Part proposals inside one tabletop instance, from its geometry alone (no weights): the whole
instance; the thick core and the thin protrusions a morphological opening separates (a handle, a
spout, a stem); and slabs between breaks of the width and height profiles along the instance's
long axis and along the image direction of "up" (a handle against a head or a blade, a stem
between a base and a bowl, a neck above a body). Used by
:func:`affordgrasp.segmentation.tabletop.segment_tabletop` for every instance it finds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi

from ..types import CameraIntrinsics

#: The most part proposals per instance (the PNG of an instance's proposals holds one bit each).
MAX_PROPOSALS = 16


@dataclass
class PartProposal:
    """One part proposal of an instance, kept as a crop: ``crop`` (h, w) bool placed at rows
    ``box[0]:box[1]`` and columns ``box[2]:box[3]`` of an image of ``shape``; ``mask`` is the full
    (H, W) bool. ``kind``: ``whole``, ``colour`` (a colour region), ``attached`` (a neighbour
    instance, or a group of them, offered as a part: it lies outside the instance), ``core``,
    ``protrusion``, ``slab`` or ``waist``; ``axis``: ``long`` or ``up`` for slabs, the opening
    radius for cores and protrusions, ``instance J`` / ``instances J+K`` for attached ones."""

    crop: np.ndarray
    box: tuple[int, int, int, int]
    shape: tuple[int, int]
    kind: str
    axis: str = ""

    @classmethod
    def from_mask(cls, mask: np.ndarray, kind: str, axis: str = "") -> PartProposal:
        """The proposal of a full-size (H, W) bool ``mask`` (not empty), cropped to its box."""
        vs, us = np.nonzero(mask)
        v0, v1, u0, u1 = int(vs.min()), int(vs.max()) + 1, int(us.min()), int(us.max()) + 1
        return cls(np.asarray(mask, bool)[v0:v1, u0:u1].copy(), (v0, v1, u0, u1), tuple(mask.shape), kind, axis)

    @property
    def mask(self) -> np.ndarray:
        out = np.zeros(self.shape, bool)
        v0, v1, u0, u1 = self.box
        out[v0:v1, u0:u1] = self.crop
        return out

    @property
    def pixels(self) -> int:
        return int(self.crop.sum())

    def upsampled(self, stride: int, shape: tuple[int, int]) -> PartProposal:
        """The same proposal on a grid ``stride`` times finer (of ``shape``)."""
        if stride == 1:
            return self
        v0, v1, u0, u1 = (int(b) * stride for b in self.box)
        crop = np.repeat(np.repeat(self.crop, stride, axis=0), stride, axis=1)
        v1, u1 = min(v1, shape[0]), min(u1, shape[1])
        return PartProposal(crop[: v1 - v0, : u1 - u0], (v0, v1, u0, u1), tuple(shape), self.kind, self.axis)


def _profile_breaks(t: np.ndarray, values: np.ndarray | None, n_bins: int, max_breaks: int = 3,
                    stat: str = "count") -> list[float]:
    """Positions along ``t`` where a profile changes most: the pixel count per bin (``count``), the
    90th percentile of ``values`` per bin (``p90``, e.g. the height: a thickness profile) or the
    spread of ``values`` per bin (``spread``, p95 - p5: a width)."""
    lo, hi = float(t.min()), float(t.max())
    if hi - lo < 1e-6 or n_bins < 6:
        return []
    b = np.clip(((t - lo) / (hi - lo) * n_bins).astype(int), 0, n_bins - 1)
    cnt = np.bincount(b, minlength=n_bins).astype(np.float64)
    if stat == "count":
        prof = cnt
    else:
        order = np.lexsort((values, b))
        vs = values[order]
        ends = np.cumsum(cnt).astype(np.int64)
        starts = ends - cnt.astype(np.int64)
        m = cnt.astype(np.int64)
        empty = cnt == 0
        last = np.maximum(ends - 1, 0)
        if stat == "p90":
            prof = vs[np.minimum(starts + (0.9 * m).astype(np.int64), last)]
        else:
            prof = (vs[np.minimum(starts + (0.95 * m).astype(np.int64), last)]
                    - vs[np.minimum(starts + (0.05 * m).astype(np.int64), last)])
        prof = np.where(empty, 0.0, prof).astype(np.float64)
        # empty bins take their neighbours' values
        if empty.all():
            return []
        if empty.any():
            idx = np.arange(n_bins)
            prof[empty] = np.interp(idx[empty], idx[~empty], prof[~empty])
    prof = ndi.gaussian_filter1d(prof, 1.0, mode="nearest")
    scale = max(float(np.percentile(prof, 90)), 1e-9)
    g = np.abs(np.gradient(prof)) / scale
    g[:1] = 0
    g[-1:] = 0
    breaks: list[float] = []
    for k in np.argsort(-g):
        if g[k] < 0.06 or len(breaks) >= max_breaks:
            break
        pos = lo + (k + 0.5) / n_bins * (hi - lo)
        if all(abs(pos - p) > 0.1 * (hi - lo) for p in breaks):
            breaks.append(pos)
    return sorted(breaks)


def _waist(t: np.ndarray, values: np.ndarray, n_bins: int) -> np.ndarray | None:
    """The waist along ``t``: the run of bins around the narrowest one (the spread p95 - p5 of
    ``values`` per bin) no wider than 1.5 times it, where both sides of the run are at least twice
    as wide (a glass's stem between its foot and bowl, a bottle's neck); None when there is none."""
    lo, hi = float(t.min()), float(t.max())
    if hi - lo < 1e-6 or n_bins < 6:
        return None
    b = np.clip(((t - lo) / (hi - lo) * n_bins).astype(int), 0, n_bins - 1)
    cnt = np.bincount(b, minlength=n_bins)
    order = np.lexsort((values, b))
    vs = values[order]
    ends = np.cumsum(cnt)
    starts = ends - cnt
    last = np.maximum(ends - 1, 0)
    width = (vs[np.minimum(starts + (0.95 * cnt).astype(int), last)]
             - vs[np.minimum(starts + (0.05 * cnt).astype(int), last)])
    ok = cnt >= 3
    if ok.sum() < 4:
        return None
    inner = np.nonzero(ok)[0][1:-1]  # not the end bins: a waist has both sides
    if not len(inner):
        return None
    k = int(inner[np.argmin(width[inner])])
    w0 = max(float(width[k]), 1e-4)
    a, z = k, k
    while a - 1 >= 0 and (not ok[a - 1] or width[a - 1] <= 2.0 * w0):
        a -= 1
    while z + 1 < n_bins and (not ok[z + 1] or width[z + 1] <= 2.0 * w0):
        z += 1
    below = width[:a][ok[:a]]
    above = width[z + 1:][ok[z + 1:]]
    if not len(below) or not len(above) or below.max() < 2.5 * w0 or above.max() < 2.5 * w0:
        return None
    return (b >= a) & (b <= z)


def _waist_core(waist: np.ndarray, t: np.ndarray, values: np.ndarray, r: float) -> np.ndarray:
    """The waist's points within ``r`` of its axis in ``values`` (the axis: the median of the
    points in the middle half of the waist along ``t``). A sensor's edge ramps and noise put points
    of a glass's bowl underside and foot into its stem's height band, off the stem's axis."""
    tb = t[waist]
    mid = waist & (t >= np.percentile(tb, 25)) & (t <= np.percentile(tb, 75))
    axis = float(np.median(values[mid])) if mid.any() else float(np.median(values[waist]))
    return waist & (np.abs(values - axis) <= r)


def _slabs(t: np.ndarray, breaks: list[float]) -> list[np.ndarray]:
    """Boolean selections of ``t`` between every pair of consecutive-or-not breaks (not the whole)."""
    edges = [float(t.min()) - 1.0] + sorted(breaks) + [float(t.max()) + 1.0]
    out = []
    for i in range(len(edges) - 1):
        for j in range(i + 1, len(edges)):
            if i == 0 and j == len(edges) - 1:
                continue
            out.append((t > edges[i]) & (t <= edges[j]))
    return out


def _open_disc(mask: np.ndarray, r: float, inside: np.ndarray | None = None) -> np.ndarray:
    """Morphological opening of a bool image by a Euclidean disc of radius ``r`` (pixels), by two
    distance transforms (as fast for any radius): erosion = farther than r from the outside, then
    dilation = within r of what is left. ``inside``: the mask's distance to its outside, when it is
    known already (:func:`_inside_distance`; one for every radius)."""
    if inside is None:
        inside = _inside_distance(mask)
    inner = inside > r
    if not inner.any():
        return inner
    return ndi.distance_transform_edt(~inner) <= r


def _inside_distance(mask: np.ndarray) -> np.ndarray:
    """Distance of every pixel of ``mask`` to the nearest pixel outside it (the image's border is outside)."""
    return ndi.distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]


def propose_parts(mask: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                  T_support_camera: np.ndarray, max_proposals: int = 12,
                  box: tuple[slice, slice] | None = None,
                  regions: np.ndarray | None = None, waist_only: bool = False) -> list[PartProposal]:
    """Part proposals inside one instance's (H, W) bool mask, from its 3D geometry alone.

    depth_m: (H, W) depth (0 = none; pixels without depth are placed on their ray at the
    instance's median height). T_support_camera: the table's frame (z up, table at z = 0;
    :meth:`affordgrasp.cloud.SupportPlane.T_support_camera`). Proposals, each a set of the mask's
    pixels:

    * the whole instance;
    * in the top view (the footprint on the table, 4 mm cells): the thick core an opening with a
      disc of radius 14 / 22 mm keeps, and the thin protrusions it takes off (a handle, a
      spout, a pan's handle);
    * slabs between the breaks of the width and thickness profiles along the footprint's long
      axis (a handle against a head, a blade or a bowl; rings against blades);
    * slabs between the breaks of the width profile along the height (a stem between a base and a
      bowl, a neck above a body, a lid).
    * with ``regions`` ((H, W) int labels, e.g. the instance's colour regions): each region inside the
      instance (a handle, a blade, rings or a lid of their own colour);
    * in the image: the silhouette's thin protrusions (openings of 10 / 18 mm), for parts whose depth
      the sensor lost (a glass's stem, a dark handle).

    The kinds are interleaved (one of each in turn) before the budget is applied. ``waist_only``:
    the whole and the waist only.

    Returns the whole instance first, then the proposals that differ from all kept ones
    (IoU < 0.85), at most ``max_proposals``."""
    m = np.asarray(mask, bool)
    H, W = m.shape
    if box is None:
        vs, us = np.nonzero(m)
        if not len(vs):
            return []
        box = (slice(int(vs.min()), int(vs.max()) + 1), slice(int(us.min()), int(us.max()) + 1))
    v0, v1, u0, u1 = box[0].start, box[0].stop, box[1].start, box[1].stop
    sm = m[v0:v1, u0:u1]
    bx = (v0, v1, u0, u1)
    out = [PartProposal(sm.copy(), bx, (H, W), "whole")]
    lv, lu = np.nonzero(sm)
    n_px = len(lv)
    if n_px < 20:
        return out
    K = intrinsics
    z = np.asarray(depth_m, np.float32)[v0:v1, u0:u1][lv, lu].astype(np.float64)
    rx = (lu + u0 - K.cx) / K.fx
    ry = (lv + v0 - K.cy) / K.fy
    T = np.asarray(T_support_camera, float)
    ok = z > 0
    # height along each ray: h(z) = z * (T[2,:3] . r) + T[2,3]
    nr = T[2, 0] * rx + T[2, 1] * ry + T[2, 2]
    if ok.sum() >= 10:
        h_med = float(np.median(z[ok] * nr[ok] + T[2, 3]))
    else:
        h_med = 0.01
    z_fill = np.where(np.abs(nr) > 1e-6, (h_med - T[2, 3]) / np.where(np.abs(nr) > 1e-6, nr, 1.0), 0.0)
    z = np.where(ok, z, np.maximum(z_fill, 0.0))
    P = np.stack([rx * z, ry * z, z], axis=1) @ T[:3, :3].T + T[:3, 3]
    xy, hgt = P[:, :2], np.maximum(P[:, 2], 0.0)
    c = np.median(xy, axis=0)
    cov = np.cov((xy - c).T) + np.eye(2) * 1e-9
    _, vecs = np.linalg.eigh(cov)
    a1, a2 = vecs[:, 1], vecs[:, 0]
    t1, t2 = (xy - c) @ a1, (xy - c) @ a2
    cands: list[tuple[np.ndarray, str, str]] = []
    if regions is not None:
        reg = np.asarray(regions)[v0:v1, u0:u1][lv, lu]
        ids, counts = np.unique(reg[reg > 0], return_counts=True)
        if len(ids) > 1:
            for j in ids[np.argsort(-counts, kind="stable")][:4]:
                cands.append((reg == j, "colour", "region"))
    if not waist_only:
        # top-view footprint: protrusions off the thick core
        cell = 0.004
        p1_1, p1_99 = np.percentile(t1, [1, 99])
        lo1, lo2 = p1_1 - 2 * cell, np.percentile(t2, 1) - 2 * cell
        i1 = np.clip(((t1 - lo1) / cell).astype(int), 0, None)
        i2 = np.clip(((t2 - lo2) / cell).astype(int), 0, None)
        n1, n2 = min(int(i1.max()) + 3, 200), min(int(i2.max()) + 3, 200)
        i1, i2 = np.minimum(i1, n1 - 1), np.minimum(i2, n2 - 1)
        occ = np.zeros((n1, n2), bool)
        occ[i1, i2] = True
        occ = ndi.binary_fill_holes(ndi.binary_closing(occ, structure=np.ones((3, 3), bool)))
        occ_inside = _inside_distance(occ)
        for r_m in (0.014, 0.022):
            r = int(round(r_m / cell))
            if 2 * r + 1 > min(n1, n2):
                continue
            core = _open_disc(occ, r, occ_inside)
            if not core.any():
                continue
            rest_cells = occ & ~core
            lab, k = ndi.label(rest_cells)
            if not k:
                continue
            px_lab = lab[i1, i2]
            sizes = np.bincount(px_lab, minlength=k + 1)[1:]
            big = [j + 1 for j in np.argsort(-sizes) if sizes[j] >= max(8, 0.03 * n_px)][:3]
            if not big:
                continue
            tag = f"r={r_m * 1000:.0f}mm"
            cands.append((core[i1, i2], "core", tag))
            for j in big:
                cands.append((px_lab == j, "protrusion", tag))
            if len(big) > 1:
                cands.append((np.isin(px_lab, big), "protrusion", tag))
        # slabs along the long axis: breaks of the width (spread across) and of the thickness (height)
        ext1 = float(p1_99 - p1_1)
        nb = int(np.clip(ext1 / 0.005, 8, 48))
        br = _profile_breaks(t1, np.abs(t2), nb, 3, "p90")
        br += [b for b in _profile_breaks(t1, hgt, nb, 2, "p90") if all(abs(b - q) > 0.08 * ext1 for q in br)]
        for sel in _slabs(t1, br):
            cands.append((sel, "slab", "long"))
    # slabs along the height: breaks of the width (spread across the view) with height
    ext_h = float(np.percentile(hgt, 99))
    if ext_h > 0.03:
        nbh = int(np.clip(ext_h / 0.005, 8, 48))
        view = T[:2, 2]  # the optical axis in the table's frame, horizontal part
        across = np.array([-view[1], view[0]]) / max(float(np.linalg.norm(view)), 1e-9)
        wide = (xy - c) @ across  # the horizontal axis across the view: seen at its full width
        brh = [] if waist_only else _profile_breaks(hgt, wide, nbh, 3, "spread")
        for sel in _slabs(hgt, brh):
            cands.append((sel, "slab", "up"))
        waist = _waist(hgt, wide, nbh)
        if waist is not None:
            cands.append((waist, "waist", "up"))
            for r_m in (0.005, 0.008):
                cands.append((_waist_core(waist, hgt, wide, r_m), "waist", f"core r={r_m * 1000:.0f}mm"))
    if not waist_only:
        # in the image: the thin protrusions of the silhouette (a handle, a stem whose depth the sensor
        # lost). (Slabs between the breaks of the silhouette's width along the image's "up" were tried
        # too: on the development scenes no target part was found by them alone, and they were dropped.)
        pc = np.median(np.stack([rx * z, ry * z, z], axis=1), axis=0)
        pix_m = float(pc[2]) / K.fx
        sm_inside = _inside_distance(sm)
        for r_m in (0.010, 0.018):
            r = int(round(r_m / max(pix_m, 1e-5)))
            if r < 2 or 2 * r + 1 > min(sm.shape):
                continue
            core = _open_disc(sm, r, sm_inside)
            if not core.any():
                continue
            lab, k = ndi.label(sm & ~core)
            if not k:
                continue
            px_lab = lab[lv, lu]
            sizes = np.bincount(px_lab, minlength=k + 1)[1:]
            for j in [j + 1 for j in np.argsort(-sizes) if sizes[j] >= max(8, 0.03 * n_px)][:2]:
                cands.append((px_lab == j, "protrusion", f"image r={r_m * 1000:.0f}mm"))
    # one of each kind in turn (colour regions, top-view protrusions, long-axis slabs, height slabs,
    # image protrusions), so that a short budget still holds every kind
    groups: dict[str, list] = {}
    for c_ in cands:
        groups.setdefault(f"{c_[1]}/{c_[2].split(' ')[0].split('=')[0]}", []).append(c_)
    order = []
    for k_ in range(max((len(g) for g in groups.values()), default=0)):
        order += [g[k_] for g in groups.values() if k_ < len(g)]
    cands = order
    kept = np.ones((1, n_px), bool)
    kept_area = np.array([n_px], np.int64)
    for sel, kind, axis in cands:
        a = int(np.count_nonzero(sel))
        if a < max(8, 0.02 * n_px) or a > 0.97 * n_px:
            continue
        inter = (kept & sel).sum(axis=1)
        if (inter / (a + kept_area - inter) > 0.85).any():
            continue
        kept = np.vstack([kept, sel])
        kept_area = np.append(kept_area, a)
        crop = np.zeros_like(sm)
        crop[lv[sel], lu[sel]] = True
        out.append(PartProposal(crop, bx, (H, W), kind, axis))
        if len(out) >= max_proposals:
            break
    return out


# --------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------
