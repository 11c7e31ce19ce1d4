"""How the tabletop segmenter's pieces join (:func:`affordgrasp.segmentation.tabletop.segment_tabletop`).

* :func:`merge_atoms`: atoms (pieces between depth and colour cuts) that face each other across a
  cut are one object when their depths continue across it (one colour), or continue tightly along
  a long contact (two colours); pairs that pass only a looser test are returned apart.
* :func:`join_island_pairs`: an isolated cluster of two segments (or three or four of one colour)
  is one object where the looser evidence and the shapes agree.
* :func:`attached_groups`, :func:`colour_regions`: neighbours and colour regions offered as part
  proposals.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage as ndi

#: an island's major segments hold at least this share of its largest segment's pixels (an edge's
#: sliver of mixed colour, a rim's highlight, neither counts nor blocks)
MAJOR_SHARE = 0.2


def same_colour(chroma: np.ndarray, a: int, b: int, same: float) -> bool:
    """Whether rows ``a`` and ``b`` of ``chroma`` (mean chromaticities) are at most ``same`` apart (L1)."""
    return float(np.abs(chroma[a] - chroma[b]).sum()) < same


def _finder(parent: np.ndarray):
    """The root-finding function of a union-find forest kept in ``parent`` (with path halving)."""

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    return find


def atom_chroma(atoms: np.ndarray, n: int, feat: np.ndarray) -> np.ndarray:
    """(n + 1, 2) mean chromaticity of every atom (row 0 unused)."""
    flat = atoms.ravel()
    at = np.flatnonzero(flat)
    idx = flat[at]
    cnt = np.maximum(np.bincount(idx, minlength=n + 1), 1).astype(np.float64)
    return np.stack([np.bincount(idx, weights=feat[..., c].ravel()[at].astype(np.float64), minlength=n + 1) / cnt
                     for c in range(2)], axis=1).astype(np.float32)


def colour_regions(atoms: np.ndarray, labels: np.ndarray, n: int, feat: np.ndarray, same: float) -> np.ndarray:
    """(H, W) int32 colour regions: within each instance, its atoms grouped by mean chromaticity
    (single linkage, ``same`` apart at most); 0 outside the instances. A handle, a blade or a
    lid of its own colour is one region (a part proposal, :func:`propose_parts`)."""
    cols = atom_chroma(atoms, n, feat)
    idx = atoms.ravel()
    inst = np.zeros(n + 1, np.int64)
    inst[idx] = labels.ravel()
    parent = np.arange(n + 1)
    find = _finder(parent)

    present = np.unique(idx[idx > 0])
    for i in np.unique(inst[present]):
        mem = present[inst[present] == i]
        if len(mem) < 2:
            continue
        d = np.abs(cols[mem][:, None, :] - cols[mem][None, :, :]).sum(axis=2)
        for x, y in zip(*np.nonzero(np.triu(d < same, 1))):
            ra, rb = find(int(mem[x])), find(int(mem[y]))
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    for a in range(n + 1):
        parent[a] = find(a)
    return parent[atoms].astype(np.int32)


def merge_atoms(atoms: np.ndarray, n: int, z: np.ndarray, valid: np.ndarray, rgb: np.ndarray,
                 pix_m: np.ndarray, sigma_z: np.ndarray, cfg: Any, scale: float) -> tuple[np.ndarray, list]:
    """Union-find over atoms that face each other across cuts: (one root label per atom, 0 kept;
    the pairs that passed only the looser test, as (atom, atom, contact row, contact column)).
    ``cfg``: the :class:`~affordgrasp.segmentation.tabletop.SegmenterConfig`."""
    parent = np.arange(n + 1)
    find = _finder(parent)

    if n < 2:
        return parent, []
    H, W = atoms.shape
    border = (atoms > 0) & (ndi.minimum_filter(atoms, size=3, mode="nearest") != ndi.maximum_filter(
        atoms, size=3, mode="nearest"))
    bv, bu = np.nonzero(border)
    la = atoms[bv, bu]
    za = z[bv, bu]
    va = valid[bv, bu]
    reach = max(2, int(round(cfg.reach_px * scale)))
    pair_keys, close_list, strict_list, known_list, pos_v, pos_u = [], [], [], [], [], []
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)):
        for k in range(1, reach + 1):
            v2, u2 = bv + dy * k, bu + dx * k
            inb = (v2 >= 0) & (v2 < H) & (u2 >= 0) & (u2 < W)
            v2c, u2c = np.clip(v2, 0, H - 1), np.clip(u2, 0, W - 1)
            lb = atoms[v2c, u2c]
            sel = inb & (lb > 0) & (lb != la)
            if not sel.any():
                continue
            a, b = la[sel], lb[sel]
            both = va[sel] & valid[v2c[sel], u2c[sel]]
            dist_px = k * (1.4142 if dx and dy else 1.0)
            # allowed depth change: the continuity tolerance, a steep surface's slope, the noise
            tol = (cfg.continuity_m + 2.0 * pix_m[bv[sel], bu[sel]] * dist_px
                   + 2.0 * sigma_z[bv[sel], bu[sel]])
            dzz = np.abs(za[sel] - z[v2c[sel], u2c[sel]])
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            pair_keys.append(lo.astype(np.int64) * (n + 1) + hi)
            close_list.append(both & (dzz < tol))
            # strict: no allowance for a steep surface (two colours must meet on one surface)
            strict_list.append(both & (dzz < tol - 1.5 * pix_m[bv[sel], bu[sel]] * dist_px))
            known_list.append(both)
            pos_v.append(bv[sel] + 0.5 * dy * k)
            pos_u.append(bu[sel] + 0.5 * dx * k)
            # a pixel that found another atom at distance k does not look farther in that direction
            if k == reach:
                break
    if not pair_keys:
        return parent, []
    keys = np.concatenate(pair_keys)
    close = np.concatenate(close_list)
    strict = np.concatenate(strict_list)
    known = np.concatenate(known_list)
    uk, inv = np.unique(keys, return_inverse=True)
    n_all = np.bincount(inv, minlength=len(uk))
    n_known = np.bincount(inv, weights=known, minlength=len(uk))
    n_close = np.bincount(inv, weights=close, minlength=len(uk))
    n_strict = np.bincount(inv, weights=strict, minlength=len(uk))
    # mean colours of the atoms
    idx = atoms.ravel()
    cnt = np.bincount(idx, minlength=n + 1).astype(np.float64)
    cols = np.stack([np.bincount(idx, weights=rgb[..., c].ravel().astype(np.float64), minlength=n + 1)
                     for c in range(3)], axis=1) / np.maximum(cnt, 1)[:, None] + 4.0
    chroma = cols[:, :2] / cols.sum(axis=1, keepdims=True)
    # where each pair touches: the mean of its facing points
    at_v = np.bincount(inv, weights=np.concatenate(pos_v), minlength=len(uk)) / np.maximum(n_all, 1)
    at_u = np.bincount(inv, weights=np.concatenate(pos_u), minlength=len(uk)) / np.maximum(n_all, 1)
    base_contact = max(3, int(4 * scale))
    loose: list[tuple[int, int, float, float, bool]] = []
    for key, na, nk, nc, ns, cv_, cu_ in zip(uk, n_all, n_known, n_close, n_strict, at_v, at_u):
        a, b = int(key // (n + 1)), int(key % (n + 1))
        # a small atom (a scissors' ring, a thin handle's end) touches along a short contact only
        small = float(np.sqrt(min(cnt[a], cnt[b])))
        min_contact = min(base_contact, max(2.0, cfg.small_contact * small))
        one_colour = same_colour(chroma, a, b, cfg.same_chroma)
        if na < min_contact:
            if one_colour:  # one colour, a contact too short to test (a glass's thin stem): attached
                loose.append((a, b, float(cv_), float(cu_)))
            continue
        if one_colour:
            # one colour on both sides of a cut: one object (a rim, a handle cut off by its ramp)
            merge = (nk >= min_contact and nc >= 0.5 * nk) or nk < 0.2 * na
            if not merge:  # one colour across a depth step: a glass's bowl over its foot
                loose.append((a, b, float(cv_), float(cu_)))
        else:
            # two colours: one object only where the surface continues along a long contact
            merge = nk >= 2 * min_contact and ns >= 0.8 * nk
            if not merge and nk >= 2 * min_contact and nc >= cfg.attach_close * nk and ns >= cfg.attach_strict * nk:
                loose.append((a, b, float(cv_), float(cu_)))
        if merge:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    for a in range(n + 1):
        parent[a] = find(a)
    return parent, [x for x in loose if parent[x[0]] != parent[x[1]]]


def elongated_end(seg: np.ndarray, at_v: float, at_u: float, elongation: float) -> bool:
    """Whether the (H, W) bool segment is elongated (principal axes at least ``elongation`` to 1)
    and the point (at_v, at_u) lies at one of its ends (the outer fifths of its length)."""
    vs, us = np.nonzero(seg)
    if len(vs) < 10:
        return False
    cov = np.cov(np.stack([vs, us]).astype(np.float64))
    w, vec = np.linalg.eigh(cov)
    if w[0] <= 1e-9 or w[1] < elongation ** 2 * w[0]:
        return False
    t = abs(float((at_v - vs.mean()) * vec[0, 1] + (at_u - us.mean()) * vec[1, 1]))
    return t >= 0.6 * float(np.sqrt(3.0 * w[1]))  # half the length of a uniform bar: sqrt(3 var)


def join_island_pairs(merged: np.ndarray, roots: np.ndarray, loose: list, min_area: int, chroma: np.ndarray,
                       same: float, elongation: float, gap: int = 0, heights: np.ndarray | None = None,
                       flat_m: float = 0.03) -> np.ndarray:
    """Roots with the segments of an island joined, as the classic tabletop pipeline's "one
    cluster above the plane, one object" has it, where nothing else speaks against it.

    An island is 8-connected foreground with table all round (gaps of up to ``gap`` pixels
    bridged); its major segments have ``min_area`` pixels or more and at least 20 % (``MAJOR_SHARE``) of its largest
    (an edge's sliver of mixed colour neither counts nor blocks). An island of exactly two is one
    object when they passed the looser test of :func:`merge_atoms` or share a colour (``chroma``:
    mean chromaticity per segment, ``same`` apart at most: a glass's bowl and foot), and either
    have one colour or one of them is elongated and they touch at its end (a spatula's blade and
    handle, a pan and its handle; two boxes side by side touch along a side and stay two). Across a
    gap (no contact to test) only two segments that both lie flat (``heights`` at most ``flat_m``)
    join, by the end test (a scissors' rings and blades). An island of three or four segments of
    one colour is one object (a glass cut into bowl, rim and foot). In a pile, where a cluster
    holds several objects, nothing merges here (the looser test only offers the neighbour as a
    part proposal)."""
    fg = merged > 0
    grown = ndi.binary_dilation(fg, structure=np.ones((3, 3), bool), iterations=gap) if gap > 0 else fg
    islands, _ = ndi.label(grown, structure=np.ones((3, 3), bool))
    islands[~fg] = 0
    ids, counts = np.unique(merged[merged > 0], return_counts=True)
    big = set(int(i) for i in ids[counts >= min_area])
    members: dict[int, set[int]] = {}
    where = ndi.find_objects(islands)
    size = dict(zip((int(i) for i in ids), (int(c) for c in counts)))
    for k, sl in enumerate(where, 1):
        if sl is not None:
            segs = set(int(v) for v in np.unique(merged[sl][islands[sl] == k])) & big
            # an island's major segments: a fragment under MAJOR_SHARE of its largest (an edge's sliver of
            # mixed colour) neither counts nor blocks
            top = max((size[r] for r in segs), default=0)
            members[k] = {r for r in segs if size[r] >= MAJOR_SHARE * top}
    seg_island = {r: k for k, segs in members.items() for r in segs}
    roots = roots.copy()
    pairs: list[tuple[int, int, tuple[float, float] | None]] = [(int(roots[a]), int(roots[b]), (v, u))
                                                                  for a, b, v, u in loose]
    # two segments of one colour that share an island though their contact is too short to be tested
    # (a glass's bowl and foot, joined by a stem a few pixels wide)
    linked = {(min(ra, rb), max(ra, rb)) for ra, rb, *_ in pairs}
    for k, segs in members.items():
        if len(segs) == 2:
            ra, rb = sorted(segs)
            pairs.append((ra, rb, None))
            if (ra, rb) not in linked:
                # no contact was tested (a gap of a few pixels: a scissors' rings and blades): where
                # they come closest stands for the contact of the end test
                sl = where[k - 1]
                sub = merged[sl]
                d, (iv, iu) = ndi.distance_transform_edt(sub != ra, return_indices=True)
                vb, ub = np.nonzero(sub == rb)
                j = int(np.argmin(d[vb, ub]))
                low = all(float(np.nanpercentile(np.where(sub == r, heights[sl], np.nan), 95)) <= flat_m
                          for r in (ra, rb)) if heights is not None else True
                if d[vb[j], ub[j]] > 1.5 and low:  # apart (segments that touch had their contact tested)
                    va, ua = iv[vb[j], ub[j]], iu[vb[j], ub[j]]
                    pairs.append((ra, rb, (sl[0].start + 0.5 * (vb[j] + va), sl[1].start + 0.5 * (ub[j] + ua))))
    done: set[int] = set()
    # an island of up to four segments of one colour is one object (a glass cut into bowl, rim and foot)
    for k, segs in members.items():
        if 3 <= len(segs) <= 4:
            c = chroma[sorted(segs)]
            if float(np.abs(c[:, None, :] - c[None, :, :]).sum(axis=2).max()) < same:
                for r in segs:
                    roots[roots == r] = min(segs)
                done.add(k)
    for ra, rb, at in pairs:
        if ra == rb or ra not in big or rb not in big:
            continue
        k = seg_island.get(ra)
        if k is None or k in done or k != seg_island.get(rb) or len(members[k]) != 2:
            continue
        if same_colour(chroma, ra, rb, same):
            join = True
        elif at is None:  # no contact point to test the ends at
            join = False
        else:
            sl = where[k - 1]
            sub = np.where(islands[sl] == k, merged[sl], 0)
            v, u = at[0] - sl[0].start, at[1] - sl[1].start
            join = any(elongated_end(sub == r, v, u, elongation) for r in (ra, rb))
        if join:
            roots[roots == max(ra, rb)] = min(ra, rb)
            done.add(k)
    return roots


def attached_groups(i: int, attached: dict[int, set[int]], chroma: np.ndarray, same: float) -> list[list[int]]:
    """Groups of two or more instances of one colour, linked through ``attached`` (not through
    ``i``), that start at one attached to ``i``: a kettle's handle that depth steps cut in pieces,
    offered whole among the kettle's proposals."""
    out: list[list[int]] = []
    seen: set[int] = set()
    for j in sorted(attached.get(i, ())):
        if j in seen:
            continue
        group, todo = {j}, [j]
        while todo:
            a = todo.pop()
            for b in attached.get(a, ()):
                if b != i and b not in group and same_colour(chroma, a, b, same):
                    group.add(b)
                    todo.append(b)
        seen |= group
        if len(group) >= 2:
            out.append(sorted(group))
    return out


def end_attachments(labels: np.ndarray, z: np.ndarray, valid: np.ndarray, elongation: float, max_dz_m: float,
                    min_contact: int, reach: int = 2, heights: np.ndarray | None = None,
                    flat_m: float = 0.03) -> list[tuple[int, int]]:
    """Pairs of instances (``labels``: (H, W) ints, 0 = none) that touch where one is elongated, at
    its end, and depth continues across the contact (the median depth change of the facing pixel
    pairs, ``reach`` pixels apart at most, with depth on both sides, under ``max_dz_m``, over at
    least ``min_contact`` of them): a pan's handle that meets its pan at the rim, in a pile where
    :func:`join_island_pairs` does not apply. Where the contact has too little depth to test (thin
    dark parts a sensor loses: a scissors' rings against its blades), two instances that both lie
    flat (``heights``, metres above the table, at most ``flat_m`` at their 95th percentile) pass
    instead. Offered as part proposals, not merged: a spoon whose tip touches a box passes the
    same test."""
    n = int(labels.max()) + 1
    H, W = labels.shape
    # only pixels with another instance within ``reach`` can face one
    size = 2 * reach + 1
    lab_hi = ndi.maximum_filter(labels, size=size, mode="nearest")
    lab_lo = ndi.minimum_filter(np.where(labels > 0, labels, n), size=size, mode="nearest")
    bv, bu = np.nonzero((labels > 0) & ((lab_hi != labels) | (lab_lo != labels)))
    la, za, va = labels[bv, bu], z[bv, bu], valid[bv, bu]
    keys, dzs, known, pv, pu = [], [], [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        for k in range(1, reach + 1):
            v2, u2 = bv + dy * k, bu + dx * k
            inb = (v2 < H) & (u2 >= 0) & (u2 < W)
            v2, u2 = np.minimum(v2, H - 1), np.clip(u2, 0, W - 1)
            lb = labels[v2, u2]
            sel = inb & (lb > 0) & (lb != la)
            if not sel.any():
                continue
            a, b = la[sel], lb[sel]
            keys.append(np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b))
            dzs.append(np.abs(za[sel] - z[v2[sel], u2[sel]]))
            known.append(va[sel] & valid[v2[sel], u2[sel]])
            pv.append(bv[sel] + 0.5 * dy * k)
            pu.append(bu[sel] + 0.5 * dx * k)
    if not keys:
        return []
    key = np.concatenate(keys)
    order = np.argsort(key, kind="stable")  # the facing pairs grouped by instance pair
    key = key[order]
    dz = np.concatenate(dzs)[order]
    ok = np.concatenate(known)[order]
    v_all, u_all = np.concatenate(pv)[order], np.concatenate(pu)[order]
    out = []
    boxes = ndi.find_objects(labels)
    flat: dict[int, bool] = {}

    def lies_flat(r: int) -> bool:
        if r not in flat:
            sl = boxes[r - 1]
            hs = heights[sl][(labels[sl] == r) & np.isfinite(heights[sl])] if heights is not None else []
            flat[r] = bool(len(hs)) and float(np.percentile(hs, 95)) <= flat_m
        return flat[r]

    uk, start = np.unique(key, return_index=True)
    stop = np.append(start[1:], len(key))
    for kk, s0, s1 in zip(uk, start, stop):
        if s1 - s0 < min_contact:
            continue
        i, j = int(kk // n), int(kk % n)
        tested = ok[s0:s1]
        if int(tested.sum()) >= min_contact:
            if float(np.median(dz[s0:s1][tested])) >= max_dz_m:
                continue
        elif heights is None or not (lies_flat(i) and lies_flat(j)):
            continue
        cv, cu = float(v_all[s0:s1].mean()), float(u_all[s0:s1].mean())
        for r in (i, j):
            sl = boxes[r - 1]
            if sl is not None and elongated_end(labels[sl] == r, cv - sl[0].start, cu - sl[1].start, elongation):
                out.append((i, j))
                break
    return out
