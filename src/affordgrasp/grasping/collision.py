"""Box model of the Franka Panda hand and a vectorised closing-region /
collision test against point clouds.

Coordinates in this module are in the *fingertip frame*: the gripper frame of
:mod:`affordgrasp.types` shifted by ``GRIPPER_DEPTH_M`` along +z, so that the
origin is the point between the fingertips, +z the approach, +x the closing
direction. Dimensions come from the collision meshes of pybullet_data's
``franka_panda`` (hand: 0.21 m along the closing axis, 0.063 m across,
fingers 0.054 m long starting 0.0584 m from the URDF hand frame, whose grasp
target, our fingertip centre, is 0.105 m from it: the fingertips reach 7 mm
beyond the centre).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from scipy.spatial import cKDTree

from ..types import GRIPPER_MAX_WIDTH_M, PANDA_HAND_TO_TIP_M

#: Distance from the URDF ``panda_hand`` frame to the fingertip centre (its grasp target), metres.
HAND_TO_CENTRE_M = PANDA_HAND_TO_TIP_M


@dataclass(frozen=True)
class GripperModel:
    """Panda hand as three boxes, metres, in the fingertip frame.

    finger_z_m: (start, end) of a finger along the approach axis relative to the
    fingertip centre. finger_width_m: finger size across (y). finger_thickness_m:
    finger size along the closing axis, outward from its inner face.
    palm_*: the hand body box. wrist_*: the flange and last arm link behind the hand
    (a box used only against the table plane). approach_sweep_m: how far back along -z the
    fingers travel during the straight approach (checked as part of the finger
    boxes). clearance_m: points closer than this to a box count as inside.
    """

    finger_z_m: tuple[float, float] = (0.0584 - HAND_TO_CENTRE_M, 0.1122 - HAND_TO_CENTRE_M)
    finger_width_m: float = 0.021
    finger_thickness_m: float = 0.02
    palm_half_x_m: float = 0.105
    palm_half_y_m: float = 0.032
    palm_z_m: tuple[float, float] = (-0.026 - HAND_TO_CENTRE_M, 0.066 - HAND_TO_CENTRE_M)
    approach_sweep_m: float = 0.10
    clearance_m: float = 0.002
    wrist_half_m: float = 0.045
    wrist_z_m: tuple[float, float] = (-0.026 - HAND_TO_CENTRE_M - 0.12, -0.026 - HAND_TO_CENTRE_M)
    max_width_m: float = GRIPPER_MAX_WIDTH_M

    def boxes(self, open_width_m: float) -> dict[str, np.ndarray]:
        """Axis-aligned boxes (2, 3) [min, max] of palm and fingers at an opening (fingertip frame)."""
        h = open_width_m / 2.0
        fy = self.finger_width_m / 2.0
        z0, z1 = self.finger_z_m
        return {
            "palm": np.array([[-self.palm_half_x_m, -self.palm_half_y_m, self.palm_z_m[0]],
                              [self.palm_half_x_m, self.palm_half_y_m, self.palm_z_m[1]]]),
            "finger_pos": np.array([[h, -fy, z0], [h + self.finger_thickness_m, fy, z1]]),
            "finger_neg": np.array([[-h - self.finger_thickness_m, -fy, z0], [-h, fy, z1]]),
        }


PANDA_HAND = GripperModel()


class Reject(IntEnum):
    """Why a candidate grasp was rejected (``evaluate_candidates(...)["reason"]``; the antipodal
    generator adds the last two stages' codes)."""

    OK = 0
    EMPTY_REGION = 1  #: no scene point between the fingers
    WIDTH = 2  #: the object between the fingers is too wide or too narrow
    NO_TARGET = 3  #: too few target points between the fingers, or a contact not on the target
    COLLISION = 4  #: a finger, the palm or the approach sweep hits scene points
    SHORT_OF_PART = 5  #: the fingertips stop short of a part lying on the table (enclosure test)


def _probe_groups(tree: cKDTree, R: np.ndarray, centres: np.ndarray, probe_z_m: float, radius_m: float,
                  cell_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The candidates grouped by the ``cell_m`` cube their probe falls in, and the scene points near
    each group: (members (C,) candidate indices ordered by group, starts (G + 1,) their offsets,
    idx the scene points of all groups, group after group, g_starts (G + 1,) their offsets), or None
    when no point is near any group. A group's points are those within ``radius_m`` + the largest
    distance of a probe from its group's mean probe of that mean: they hold every point within
    ``radius_m`` of each member's probe."""
    probes = centres + probe_z_m * R[:, :, 2]
    key = np.floor(probes / cell_m).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    # one integer per cell, ordered as the (x, y, z) cell rows are
    _, inverse = np.unique((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2], return_inverse=True)
    inverse = np.asarray(inverse).reshape(-1)
    n_groups = int(inverse.max()) + 1
    count = np.bincount(inverse, minlength=n_groups)
    mean = np.zeros((n_groups, 3))
    np.add.at(mean, inverse, probes)
    mean /= count[:, None]
    spread = float(np.max(np.linalg.norm(probes - mean[inverse], axis=1)))
    members = np.argsort(inverse, kind="stable")
    starts = np.r_[0, np.cumsum(count)]
    pairs = cKDTree(mean).sparse_distance_matrix(tree, radius_m + spread + 1e-9,
                                                 output_type="ndarray")
    if len(pairs) == 0:
        return None
    group = pairs["i"]
    # the pairs group by group, each group's in their order: a stable sort, by radix on 16-bit keys
    order = np.argsort(group.astype(np.uint16) if n_groups <= 1 << 16 else group, kind="stable")
    idx = pairs["j"][order].astype(np.int64)
    g_starts = np.r_[0, np.cumsum(np.bincount(group, minlength=n_groups))]
    return members, starts, idx, g_starts


def local_pairs(tree: cKDTree, pts: np.ndarray, R: np.ndarray, centres: np.ndarray,
                 probe_z_m: float, radius_m: float, y_max: float, z_lo: float, z_hi: float,
                 cell_m: float = 0.02):
    """Scene points near each candidate, in that candidate's fingertip frame.

    The points within ``radius_m`` of each candidate's probe (``centre + probe_z_m * approach``)
    that lie in the slab |y| < ``y_max``, ``z_lo`` < z < ``z_hi`` of its fingertip frame (every
    test of the callers needs both). Returns (cand (P,), idx (P,), local (P, 3)), grouped by
    centre cell.

    Candidates come in families around nearby centres (the approach angles about a pair's closing
    axis, the closing angles and depths at a seed, the side azimuths): they are grouped by the
    ``cell_m`` cube their probe falls in and the scene is queried and gathered once per group (see
    :func:`_probe_groups`). Every caller only counts or takes extremes per candidate, so the
    grouping (the order of the pairs) does not matter; each pair's local coordinates are computed
    the same way whatever the group: (p - c) . R[:, j] summed in the order x, y, z.
    """
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)))
    if len(centres) == 0:
        return empty
    groups = _probe_groups(tree, R, centres, probe_z_m, radius_m, cell_m)
    if groups is None:
        return empty
    members, starts, idx_all, g_starts = groups
    Pt = np.ascontiguousarray(pts.T)
    Ct = np.ascontiguousarray(centres.T)
    # the thin y slab first, on every (member, point) pair of a group, by one product p . y_axis
    # against c . y_axis +- (y_max + eps): its rounding differs from the exact local y by far less
    # than eps, so it keeps every pair the exact test below keeps (and a few more, dropped there)
    Ry = np.ascontiguousarray(R[:, :, 1])
    cy = np.einsum("ij,ij->i", Ry, centres)
    eps = 1e-9 + 1e-12 * (float(np.abs(Pt).max()) + float(np.abs(Ct).max())) * max(1.0, float(np.abs(Ry).max()))
    lo, hi = cy - (y_max + eps), cy + (y_max + eps)
    out_c, out_i = [], []
    g_starts, starts = g_starts.tolist(), starts.tolist()
    for g in range(len(starts) - 1):
        if g_starts[g] == g_starts[g + 1]:
            continue
        sel = idx_all[g_starts[g]:g_starts[g + 1]]
        ks = members[starts[g]:starts[g + 1]]
        v = Ry[ks] @ Pt[:, sel]
        flat = np.flatnonzero((v > lo[ks][:, None]) & (v < hi[ks][:, None]))
        k_i, n_i = np.divmod(flat, len(sel))
        out_c.append(ks.take(k_i))
        out_i.append(sel.take(n_i))
    cand, idx = np.concatenate(out_c), np.concatenate(out_i)
    d = [Pt[i].take(idx) - Ct[i].take(cand) for i in range(3)]
    Rt = np.ascontiguousarray(R.transpose(2, 1, 0))  # Rt[j, i] = R[:, i, j], contiguous
    lx, ly, lz = (d[0] * Rt[j, 0].take(cand) + d[1] * Rt[j, 1].take(cand) + d[2] * Rt[j, 2].take(cand)
                  for j in range(3))
    keep = np.flatnonzero((np.abs(ly) < y_max) & (lz > z_lo) & (lz < z_hi)
                          & (lx ** 2 + ly ** 2 + (lz - probe_z_m) ** 2 <= radius_m * radius_m))
    if len(keep) == 0:
        return empty
    # (3, P) rows, returned as its (P, 3) transpose: each coordinate a contiguous row
    return cand.take(keep), idx.take(keep), np.stack([lx.take(keep), ly.take(keep), lz.take(keep)]).T


def _first_contacts(C: int, cand: np.ndarray, idx: np.ndarray, x: np.ndarray, z: np.ndarray,
                    region: np.ndarray) -> tuple[np.ndarray, ...]:
    """The two first contacts of each of C candidates from its (candidate, point) pairs in the
    closing region: (xmin, xmax) the extremes along the closing axis, (i_neg, i_pos) their point
    indices (of points at exactly the same extreme, the highest index; -1 when none) and the mean
    approach coordinate of the two (0 when none)."""
    big = 1e3
    xr = np.where(region, x, big)
    xmin = np.full(C, big)
    np.minimum.at(xmin, cand, xr)
    xr2 = np.where(region, x, -big)
    xmax = np.full(C, -big)
    np.maximum.at(xmax, cand, xr2)
    is_min = region & (x == xmin[cand])
    is_max = region & (x == xmax[cand])
    i_neg = -np.ones(C, int)
    i_pos = -np.ones(C, int)
    np.maximum.at(i_neg, cand[is_min], idx[is_min])
    np.maximum.at(i_pos, cand[is_max], idx[is_max])
    cz_neg = np.zeros(C)
    cz_pos = np.zeros(C)
    at_neg = is_min & (idx == i_neg[cand])
    at_pos = is_max & (idx == i_pos[cand])
    cz_neg[cand[at_neg]] = z[at_neg]
    cz_pos[cand[at_pos]] = z[at_pos]
    return xmin, xmax, i_neg, i_pos, 0.5 * (cz_neg + cz_pos)


def evaluate_candidates(R: np.ndarray, centres: np.ndarray, scene_pts: np.ndarray,
                        scene_is_target: np.ndarray, model: GripperModel = PANDA_HAND,
                        open_margin_m: float = 0.01, min_width_m: float = 0.005,
                        tree: cKDTree | None = None, min_hits: int = 1) -> dict[str, np.ndarray]:
    """Closing region, width and finger collision of C candidate grasps (stage 1).

    R: (C, 3, 3) gripper rotations (columns x closing, y, z approach), camera frame.
    centres: (C, 3) fingertip centres (metres, camera frame). scene_pts: (S, 3)
    the obstacle cloud (the whole scene near the target, the target included);
    scene_is_target: (S,) bool, which of those points belong to the target.

    For each candidate the *closing region* is the slab between the fingers at
    full opening (|x| < max_width/2, |y| < finger_width/2, z over the finger
    length). The scene points in it give the two first contacts (extremes along
    x) and the width; the candidate is re-centred on them (``shift_x``). It is
    valid when the width fits, the region holds target points and no scene
    point lies in the finger boxes at the opening ``width + 2 * open_margin_m``
    (capped at the max). The palm and the approach sweep are checked by
    :func:`palm_and_sweep_collision` (stage 2, on the survivors).

    Returns a dict of (C,) arrays: ``valid`` (bool), ``width_m``, ``open_m``,
    ``shift_x`` (metres along x to re-centre), ``support`` (target points in
    the region), ``region`` (scene points in the region), ``i_neg``/``i_pos``
    (indices into scene_pts of the contacts, -1 if none), ``contact_z``
    (mean z of the two contacts in the fingertip frame), ``reason`` (a :class:`Reject` code:
    0 ok, 1 empty region, 2 too wide/narrow, 3 no target support, 4 collision).
    A finger collides when at least ``min_hits`` scene points lie in its box (1: any point; more
    tolerates a few stray points of a real depth camera).
    """
    C = len(centres)
    out = {
        "valid": np.zeros(C, bool), "width_m": np.zeros(C), "open_m": np.zeros(C), "shift_x": np.zeros(C),
        "support": np.zeros(C, int), "region": np.zeros(C, int), "i_neg": -np.ones(C, int),
        "i_pos": -np.ones(C, int), "contact_z": np.zeros(C), "reason": np.full(C, int(Reject.EMPTY_REGION)),
    }
    if C == 0 or len(scene_pts) == 0:
        return out
    S = np.asarray(scene_pts, float)
    tree = tree if tree is not None else cKDTree(S)
    is_t = np.asarray(scene_is_target, bool)
    hw = model.max_width_m / 2.0
    fy = model.finger_width_m / 2.0
    fz0, fz1 = model.finger_z_m
    clr = model.clearance_m
    zc = 0.5 * (fz0 + fz1)
    reach_x = hw + model.finger_thickness_m + clr
    radius = float(np.sqrt(reach_x ** 2 + (fy + clr) ** 2 + (0.5 * (fz1 - fz0) + clr) ** 2))
    # every test below needs |y| < fy + clr and fz0 - clr < z < fz1 + clr: only that slab is kept
    cand, idx, loc = local_pairs(tree, S, R, np.asarray(centres, float), zc, radius,
                                  fy + clr, fz0 - clr, fz1 + clr)
    if len(cand) == 0:
        return out
    x, y, z = loc[:, 0], loc[:, 1], loc[:, 2]
    region = (np.abs(y) < fy) & (z > fz0) & (z < fz1) & (np.abs(x) < hw)
    n_region = np.bincount(cand[region], minlength=C)
    has = n_region > 0
    xmin, xmax, i_neg, i_pos, cz = _first_contacts(C, cand, idx, x, z, region)
    width = np.where(has, xmax - xmin, 0.0)
    mid = np.where(has, 0.5 * (xmin + xmax), 0.0)
    opening = np.minimum(model.max_width_m, width + 2 * open_margin_m)
    fits = has & (width >= min_width_m) & (width <= opening - 2 * clr - 1e-6)
    ax = np.abs(x - mid[cand])
    ho = opening[cand] / 2.0
    fing = ((np.abs(y) < fy + clr) & (z > fz0 - clr) & (z < fz1 + clr)
            & (ax > ho - clr) & (ax < ho + model.finger_thickness_m + clr))
    collide = np.bincount(cand[fing], minlength=C) >= max(1, int(min_hits))
    sup = np.bincount(cand[region & is_t[idx]], minlength=C)
    reason = np.where(~has, Reject.EMPTY_REGION, np.where(~fits, Reject.WIDTH, np.where(
        sup < 1, Reject.NO_TARGET, np.where(collide, Reject.COLLISION, Reject.OK))))
    out.update({"valid": reason == 0, "width_m": width, "open_m": opening, "shift_x": mid, "support": sup,
                "region": n_region, "i_neg": np.where(has, i_neg, -1), "i_pos": np.where(has, i_pos, -1),
                "contact_z": cz, "reason": reason})
    return out


def palm_and_sweep_collision(R: np.ndarray, centres: np.ndarray, open_m: np.ndarray, scene_pts: np.ndarray,
                             model: GripperModel = PANDA_HAND, tree: cKDTree | None = None,
                             min_hits: int = 1) -> np.ndarray:
    """(C,) bool: a scene point lies in the palm box or in the fingers' approach sweep.

    centres: (C, 3) fingertip centres already re-centred between the contacts;
    open_m: (C,) openings. The sweep is the finger boxes extended back along
    -z by ``model.approach_sweep_m`` (the straight approach from the pre-grasp). A grasp collides
    when at least ``min_hits`` points lie in those boxes.
    """
    C = len(centres)
    if C == 0 or len(scene_pts) == 0:
        return np.zeros(C, bool)
    S = np.asarray(scene_pts, float)
    tree = tree if tree is not None else cKDTree(S)
    clr = model.clearance_m
    fz0, fz1 = model.finger_z_m
    z_lo = min(model.palm_z_m[0], fz0 - model.approach_sweep_m) - clr
    z_hi = fz1 + clr
    zc = 0.5 * (z_lo + z_hi)
    radius = float(np.sqrt((model.palm_half_x_m + clr) ** 2 + (model.palm_half_y_m + clr) ** 2
                           + (0.5 * (z_hi - z_lo)) ** 2))
    # palm and sweep both lie within |y| < palm_half_y + clr and z_lo < z < z_hi
    cand, _, loc = local_pairs(tree, S, R, np.asarray(centres, float), zc, radius,
                                model.palm_half_y_m + clr, z_lo - 1e-9, z_hi + 1e-9)
    if len(cand) == 0:
        return np.zeros(C, bool)
    x, y, z = loc[:, 0], loc[:, 1], loc[:, 2]
    ax, ay = np.abs(x), np.abs(y)
    palm = ((ax < model.palm_half_x_m + clr) & (ay < model.palm_half_y_m + clr)
            & (z > model.palm_z_m[0] - clr) & (z < model.palm_z_m[1] + clr))
    ho = open_m[cand] / 2.0
    sweep = ((ay < model.finger_width_m / 2 + clr) & (z > fz0 - model.approach_sweep_m - clr) & (z < fz1 + clr)
             & (ax > ho - clr) & (ax < ho + model.finger_thickness_m + clr))
    return np.bincount(cand[palm | sweep], minlength=C) >= max(1, int(min_hits))


def box_corners(box: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box given as (2, 3) [min, max]."""
    lo, hi = box
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def lowest_point_z(R: np.ndarray, centres: np.ndarray, open_m: np.ndarray, up: np.ndarray,
                   model: GripperModel = PANDA_HAND) -> np.ndarray:
    """Lowest height (projection on ``up``, metres) of the finger, palm and wrist boxes for each grasp.

    R: (C, 3, 3); centres: (C, 3) fingertip centres (already re-centred);
    open_m: (C,) openings; up: (3,) unit vector opposite to gravity in the
    same frame as R and centres. Used to keep the hand above the table plane.
    """
    C = len(centres)
    if C == 0:
        return np.zeros(0)
    up = np.asarray(up, dtype=float)
    # height of a local point (x, y, z) is c.up + x (X.up) + y (Y.up) + z (Z.up): minimise per box
    cu = centres @ up
    au = np.einsum("cij,i->cj", R, up)  # (C, 3): up-component of each gripper axis
    h = open_m / 2.0
    fy = model.finger_width_m / 2
    lows = np.full(C, np.inf)
    boxes = [
        (h, h + model.finger_thickness_m, -fy, fy, *model.finger_z_m),
        (-h - model.finger_thickness_m, -h, -fy, fy, *model.finger_z_m),
        (np.full(C, -model.palm_half_x_m), np.full(C, model.palm_half_x_m), -model.palm_half_y_m,
         model.palm_half_y_m, *model.palm_z_m),
        (np.full(C, -model.wrist_half_m), np.full(C, model.wrist_half_m), -model.wrist_half_m,
         model.wrist_half_m, *model.wrist_z_m),
    ]
    for x0, x1, y0, y1, z0, z1 in boxes:
        low = cu + np.minimum(x0 * au[:, 0], x1 * au[:, 0]) + np.minimum(y0 * au[:, 1], y1 * au[:, 1]) \
            + np.minimum(z0 * au[:, 2], z1 * au[:, 2])
        lows = np.minimum(lows, low)
    return lows


def enclosure_fraction(R: np.ndarray, centres: np.ndarray, open_m: np.ndarray, part_pts: np.ndarray,
                       model: GripperModel = PANDA_HAND, beyond_m: float = 0.02, min_points: int = 5,
                       tree: cKDTree | None = None) -> np.ndarray:
    """(C,) share of the part that the fingers enclose rather than stop short of.

    Between the open fingers (|x| < open/2, |y| < finger_width/2, fingertip frame), the part points
    over the pads' length (``finger_z_m``) are enclosed; those up to ``beyond_m`` past the fingertips
    (further along the approach) are parts of the same cross-section that the fingers do not reach.
    A grasp whose fingertips stop on the top of a part lying on the table (its contacts on the noisy
    top surface of a depth camera) encloses little of it and slips; one whose fingertips reach past
    the part encloses all of it (1.0). Fewer than ``min_points`` points in both zones: 1.0 (no evidence).
    """
    C = len(centres)
    out = np.ones(C)
    if C == 0 or len(part_pts) == 0:
        return out
    P = np.asarray(part_pts, float)
    tree = tree if tree is not None else cKDTree(P)
    fy = model.finger_width_m / 2.0
    z0, z1 = model.finger_z_m
    z_hi = z1 + float(beyond_m)
    half = np.asarray(open_m, float) / 2.0
    radius = float(np.sqrt(float(np.max(half)) ** 2 + fy ** 2 + (0.5 * (z_hi - z0)) ** 2))
    cand, _, loc = local_pairs(tree, P, R, centres, 0.5 * (z0 + z_hi), radius, fy, z0, z_hi + 1e-9)
    if len(cand) == 0:
        return out
    slab = (np.abs(loc[:, 1]) < fy) & (np.abs(loc[:, 0]) < half[cand])
    z = loc[:, 2]
    n_in = np.bincount(cand[slab & (z > z0) & (z <= z1)], minlength=C)
    n_out = np.bincount(cand[slab & (z > z1) & (z <= z_hi)], minlength=C)
    n = n_in + n_out
    enough = n >= max(1, int(min_points))
    out[enough] = n_in[enough] / n[enough]
    return out
