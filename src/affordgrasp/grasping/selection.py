"""Grasp selectors: rank a batch of grasps, the chosen one first.

* ``paper`` (:class:`PaperSelector`): the AffordGrasp rule, argmax of
  score / distance(grasp centre, centroid of the part-mask cloud).
* ``top_score`` (:class:`TopScoreSelector`): argmax of the generator's score.
* ``grid`` (:class:`GridSelector`): ThinkGrasp-style, the object box cut into
  3x3 cells, the cell holding most part-mask pixels, the grasp whose projected
  centre is nearest to that cell's centre (pixels).
* ``ours`` (:class:`PartContactSelector`): both finger contacts on the part's
  3D points and neither finger pad sweeping through the object's other parts,
  score / distance to the part centroid with a 1 cm floor, grasps crowding
  the object's other parts down-weighted, and a reachability check
  through ``context.reachable``.

Every selector returns a re-ordered (possibly filtered) :class:`Grasps`; its
``info["selector"]`` names the rule and ``info["reason"]`` says why it is
empty when it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..registry import configure
from ..types import Grasps, Grounding, Observation
from .base import REACH_DEFERRED, GraspContext, reachability, reachable_first
from .collision import PANDA_HAND


def _finish(grasps: Grasps, order: np.ndarray, name: str, **info) -> Grasps:
    out = grasps.index(np.asarray(order, dtype=int))
    out.info["selector"] = name
    out.info.update(info)
    return out


def _empty(grasps: Grasps, name: str, reason: str) -> Grasps:
    out = Grasps.empty(grasps.frame, reason)
    out.info["selector"] = name
    return out


def part_points(grounding: Grounding | None, observation: Observation | None,
                context: GraspContext | None) -> np.ndarray:
    """(N, 3) camera-frame points of the part mask: ``context.part_points_cam`` when the caller
    gave them, else the mask back-projected (falls back to the context's target cloud)."""
    given = context.part_points_cam if context is not None else None
    if given is not None and len(given) and grounding is not None and grounding.part_mask is not None:
        return np.asarray(given, dtype=float)
    if grounding is not None and observation is not None and grounding.part_mask is not None:
        mask = np.asarray(grounding.part_mask, bool)
        if mask.any():
            pts = observation.points_cam(mask)
            if len(pts):
                return pts
    if context is not None and context.points_cam is not None and len(context.points_cam):
        return np.asarray(context.points_cam, dtype=float)
    return np.zeros((0, 3))


def _check(grasps: Grasps, name: str) -> Grasps | None:
    if not isinstance(grasps, Grasps):
        raise InputError(f"{name} selector: expected Grasps, got {type(grasps).__name__}")
    if len(grasps) == 0:
        return _empty(grasps, name, grasps.info.get("reason", "no grasps to select from"))
    if not np.all(np.isfinite(grasps.poses)) or not np.all(np.isfinite(grasps.score)):
        raise InputError(f"{name} selector: grasp poses or scores contain NaN")
    return None


def _part_cloud_or_early(grasps: Grasps, grounding: Grounding | None, observation: Observation,
                         context: GraspContext | None, name: str, no_depth: str
                         ) -> tuple[np.ndarray, Grasps | None]:
    """The part cloud, or the answer to return at once (no grasps, or a part with no depth)."""
    early = _check(grasps, name)
    if early is not None:
        return np.zeros((0, 3)), early
    pts = part_points(grounding, observation, context)
    if len(pts) == 0:
        return pts, _empty(grasps, name, no_depth)
    return pts, None


@dataclass(frozen=True)
class TopScoreSelectorConfig:
    """Options of :class:`TopScoreSelector`: it has none."""


class TopScoreSelector:
    """Highest generator score first."""

    name = "top_score"
    config_class = TopScoreSelectorConfig

    def __init__(self, config: TopScoreSelectorConfig | None = None, **options: Any) -> None:
        self.config = configure(self, config, options)

    def select(self, grasps: Grasps, grounding: Grounding | None, observation: Observation,
               context: GraspContext) -> Grasps:
        early = _check(grasps, self.name)
        if early is not None:
            return early
        order, _ = reachable_first(grasps, np.argsort(-grasps.score, kind="stable"), context)
        return _finish(grasps, order, self.name)


@dataclass(frozen=True)
class PaperSelectorConfig:
    """Options of :class:`PaperSelector`."""

    #: floor on the distance to the part centroid (metres), so that a grasp right at the centroid
    #: does not divide by zero
    min_distance_m: float = 1e-3


class PaperSelector:
    """AffordGrasp: argmax of score / distance(grasp centre, part-mask centroid), the distance
    floored at ``min_distance_m`` (see :class:`PaperSelectorConfig`)."""

    name = "paper"
    config_class = PaperSelectorConfig

    def __init__(self, config: PaperSelectorConfig | None = None, **options: Any) -> None:
        self.config = cfg = configure(self, config, options)
        self.min_distance_m = float(cfg.min_distance_m)

    def select(self, grasps: Grasps, grounding: Grounding | None, observation: Observation,
               context: GraspContext) -> Grasps:
        pts, early = _part_cloud_or_early(grasps, grounding, observation, context, self.name,
                                          "part mask has no depth: no centroid to select by")
        if early is not None:
            return early
        centroid = pts.mean(axis=0)
        d = np.maximum(np.linalg.norm(grasps.centers - centroid, axis=1), self.min_distance_m)
        ratio = grasps.score / d
        order, _ = reachable_first(grasps, np.argsort(-ratio, kind="stable"), context)
        return _finish(grasps, order, self.name,
                       part_centroid_cam=centroid.tolist())


@dataclass(frozen=True)
class GridSelectorConfig:
    """Options of :class:`GridSelector`."""

    #: the grid over the object box has cells x cells cells (3: ThinkGrasp's); at least 1
    cells: int = 3

    def __post_init__(self) -> None:
        if int(self.cells) < 1:
            raise InputError("grid selector: cells must be >= 1")


class GridSelector:
    """ThinkGrasp-style 3x3 grid over the object box.

    The cell with the most part-mask pixels is the goal; grasps are ranked by
    the pixel distance of their projected fingertip centre to that cell's centre
    (options: :class:`GridSelectorConfig`).
    """

    name = "grid"
    config_class = GridSelectorConfig

    def __init__(self, config: GridSelectorConfig | None = None, **options: Any) -> None:
        self.config = cfg = configure(self, config, options)
        self.cells = int(cfg.cells)

    def goal_pixel(self, grounding: Grounding) -> np.ndarray:
        """(u, v) centre of the grid cell holding most part pixels."""
        box = np.asarray(grounding.object_box_xyxy, dtype=float).reshape(4)
        part = np.asarray(grounding.part_mask, bool)
        x0, y0, x1, y1 = box
        if not (x1 > x0 and y1 > y0):
            if grounding.object_mask is not None and np.asarray(grounding.object_mask).any():
                x0, y0, x1, y1 = Grounding.box_from_mask(np.asarray(grounding.object_mask, bool))
            else:
                x0, y0, x1, y1 = Grounding.box_from_mask(part)
        n = self.cells
        v, u = np.nonzero(part)
        if len(u) == 0:
            return np.array([(x0 + x1) / 2, (y0 + y1) / 2])
        cu = np.clip(((u + 0.5 - x0) / max(x1 - x0, 1e-9) * n).astype(int), 0, n - 1)
        cv = np.clip(((v + 0.5 - y0) / max(y1 - y0, 1e-9) * n).astype(int), 0, n - 1)
        counts = np.bincount(cv * n + cu, minlength=n * n)
        k = int(counts.argmax())
        r, c = divmod(k, n)
        return np.array([x0 + (c + 0.5) * (x1 - x0) / n, y0 + (r + 0.5) * (y1 - y0) / n])

    def select(self, grasps: Grasps, grounding: Grounding | None, observation: Observation,
               context: GraspContext) -> Grasps:
        early = _check(grasps, self.name)
        if early is not None:
            return early
        if grounding is None:
            return _empty(grasps, self.name, "grid selector needs a grounding (object box and part mask)")
        goal = self.goal_pixel(grounding)
        uv = observation.intrinsics.project(grasps.centers)
        d = np.linalg.norm(uv - goal, axis=1)
        order, _ = reachable_first(grasps, np.lexsort((-grasps.score, d)), context)
        return _finish(grasps, order, self.name, goal_pixel=goal.tolist())


@dataclass(frozen=True)
class PartContactSelectorConfig:
    """Options of :class:`PartContactSelector` (metres)."""

    #: a finger contact counts as on the part within this distance of a part point (metres)
    contact_tol_m: float = 0.006
    #: the distance to the part centroid is floored at this (metres), so that grasps within it of the
    #: centre compete on quality
    min_distance_m: float = 0.01
    #: grasps whose fingertip centre is closer than this to the object's other parts are down-weighted
    #: (metres)
    min_clearance_m: float = 0.015
    #: the factor the blended score of those crowded grasps is multiplied by (0..1)
    crowded_factor: float = 0.3
    #: object points farther than this from the part are the object's other parts (metres)
    other_part_gap_m: float = 0.005
    #: at most this many grasps are tried for reachability, best first (count)
    max_reach_checks: int = 12
    #: the volume a finger pad sweeps as it closes reaches this far inside the grasp width (metres)
    pad_inset_m: float = 0.004
    #: the swept pad volume is this much wider than the finger across (metres)
    pad_margin_m: float = 0.004
    #: with a grounding that carries a per-pixel ``part_confidence`` map (the ``learned`` grounder;
    #: the ``oracle`` and ``mask`` grounders have none and are ranked as without this option), the
    #: part's points whose pixel has at least this confidence (0..1) are its confident points: the
    #: finger contacts must lie on them (``contact_tol_m``) and the part centroid is theirs, so that a
    #: part mask bleeding across the part's boundary does not pull the fingers onto the next part;
    #: 0 and ``confident_rel`` 0 = ignore the map. Off by default: on development seeds 200-299
    #: (perceived tier, realsense, single) 0.75 won 3 and lost 5 episodes against the map ignored,
    #: 0.5 won 2 and lost 4 (docs/results.md)
    confident_min_prob: float = 0.0
    #: ... and at least this share (0..1) of the most confident part pixel's confidence (a thin part the
    #: network is never sure of, a wine glass's stem, keeps its surest pixels, not its seams); 0 = none
    confident_rel: float = 0.0
    #: ... unless fewer than this share (0..1) of the part's points are confident, or fewer than
    #: ``confident_min_points``: then every part point counts, as without a map
    confident_min_share: float = 0.25
    #: the least number of confident points the confident set needs (count)
    confident_min_points: int = 10
    #: with a confident set, the part centroid the grasps are ranked by is the confident points'
    #: (False: every part point's, as without a map; only the contacts use the confident set)
    confident_centroid: bool = True
    #: with a confident set, the part's uncertain points also count as the object's other parts for
    #: the finger-pad sweep and the crowding test (False: only object points off the whole part mask)
    uncertain_as_other: bool = False

    def __post_init__(self) -> None:
        for name in ("confident_min_prob", "confident_rel", "confident_min_share"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise InputError(f"ours selector: {name} must be in [0, 1], got {getattr(self, name)}")
        if int(self.confident_min_points) < 1:
            raise InputError(f"ours selector: confident_min_points must be >= 1, got {self.confident_min_points}")


class PartContactSelector:
    """Ours: only grasps whose both finger contacts lie on the part's 3D points and whose
    finger pads, as they close, sweep through no point of the object's other parts, ranked by
    score / distance to the part centroid (floored at ``min_distance_m``, so that
    grasps within a centimetre of the centre compete on quality), with grasps whose
    fingertip centre is closer than ``min_clearance_m`` to the object's other parts
    (object points farther than ``other_part_gap_m`` from the part, when
    ``context.object_points_cam`` is given) down-weighted by ``crowded_factor``;
    then the first reachable one (``context.reachable(T_camera_grasp) ->
    bool``, at most ``max_reach_checks`` tries) goes first. Options: :class:`PartContactSelectorConfig`.
    """

    name = "ours"
    config_class = PartContactSelectorConfig

    def __init__(self, config: PartContactSelectorConfig | None = None, **options: Any) -> None:
        self.config = cfg = configure(self, config, options)
        self.contact_tol_m = float(cfg.contact_tol_m)
        self.min_distance_m = float(cfg.min_distance_m)
        self.min_clearance_m = float(cfg.min_clearance_m)
        self.crowded_factor = float(cfg.crowded_factor)
        self.other_part_gap_m = float(cfg.other_part_gap_m)
        self.max_reach_checks = int(cfg.max_reach_checks)
        self.pad_inset_m = float(cfg.pad_inset_m)
        self.pad_margin_m = float(cfg.pad_margin_m)
        self.confident_min_prob = float(cfg.confident_min_prob)
        self.confident_rel = float(cfg.confident_rel)
        self.confident_min_share = float(cfg.confident_min_share)
        self.confident_min_points = int(cfg.confident_min_points)
        self.uncertain_as_other = bool(cfg.uncertain_as_other)
        self.confident_centroid = bool(cfg.confident_centroid)

    def confident_points(self, grounding: Grounding | None, observation: Observation | None,
                         n_part: int) -> np.ndarray | None:
        """(C, 3) camera-frame points of the part mask's pixels whose ``part_confidence`` is at
        least ``confident_min_prob`` and at least ``confident_rel`` times the part's highest, or
        None (every part point counts) when the grounding has no map, both options are 0, every
        part point is confident, or too few are (under ``confident_min_share`` of the ``n_part``
        part points, or under ``confident_min_points``)."""
        conf = getattr(grounding, "part_confidence", None) if grounding is not None else None
        if (conf is None or (self.confident_min_prob <= 0.0 and self.confident_rel <= 0.0)
                or observation is None or grounding.part_mask is None):
            return None
        conf = np.nan_to_num(np.asarray(conf, dtype=float), nan=0.0)
        mask = np.asarray(grounding.part_mask, bool)
        if conf.shape != mask.shape:
            raise InputError(f"ours selector: part_confidence has shape {conf.shape}, the part mask {mask.shape}")
        on = mask & observation.valid_depth
        if not on.any():
            return None
        least = max(self.confident_min_prob, self.confident_rel * float(conf[on].max()))
        sure = on & (conf >= least)
        n_sure = int(sure.sum())
        if n_sure >= int(on.sum()) or n_sure < max(self.confident_min_points, self.confident_min_share * n_part):
            return None  # every part point is sure (as without a map), or too few are
        return observation.points_cam(sure)

    def rank(self, grasps: Grasps, part_pts: np.ndarray, T_world_camera: np.ndarray | None,
             object_pts: np.ndarray | None = None, confident_pts: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """(order, blended score) over the grasps that pass the on-part filter (all if none pass).
        ``confident_pts``: the part's confident points (:meth:`confident_points`), or None."""
        on_part, blended = self._score(grasps, part_pts, object_pts, confident_pts)
        pool = np.flatnonzero(on_part) if on_part.any() else np.arange(len(grasps))
        order = pool[np.argsort(-blended[pool], kind="stable")]
        return order, blended

    def _ranked_reachable(self, grasps: Grasps, part_pts: np.ndarray, object_pts: np.ndarray | None,
                          context: GraspContext | None, confident_pts: np.ndarray | None = None) -> np.ndarray:
        """:meth:`rank` over the grasps that are reachable when the generator deferred the check:
        the on-part pool walked in order until one is reachable; when none of the on-part grasps
        is, the reachable set has none on the part and the pool is every grasp."""
        on_part, blended = self._score(grasps, part_pts, object_pts, confident_pts)
        by_blend = np.argsort(-blended, kind="stable")
        if on_part.any():
            order, found = reachable_first(grasps, by_blend[on_part[by_blend]], context)
            if found:
                return order
            by_blend = by_blend[~on_part[by_blend]]
        order, _ = reachable_first(grasps, by_blend, context)
        return order

    def _score(self, grasps: Grasps, part_pts: np.ndarray, object_pts: np.ndarray | None,
               confident_pts: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(on-part and pads clear (N,) bool, blended score (N,)). With ``confident_pts`` the
        contacts and the centroid are measured on those instead of on every part point."""
        tree = cKDTree(part_pts)
        on_pts = part_pts if confident_pts is None else np.asarray(confident_pts, float)
        on_tree = tree if confident_pts is None else cKDTree(on_pts)
        c = grasps.contacts
        known = np.all(np.isfinite(c), axis=(1, 2))
        d_c, _ = on_tree.query(np.nan_to_num(c.reshape(-1, 3)), k=1)
        d_c = d_c.reshape(-1, 2)
        d_centre, _ = on_tree.query(grasps.centers, k=1)
        on_part = np.where(known, np.all(d_c < self.contact_tol_m, axis=1), d_centre < 2 * self.contact_tol_m)
        centroid = (on_pts if self.confident_centroid else part_pts).mean(axis=0)
        if confident_pts is not None and self.uncertain_as_other:
            # the part's uncertain points join the object's other parts (the fingers keep off them)
            tree = on_tree
            object_pts = part_pts if object_pts is None else np.concatenate([np.asarray(object_pts, float), part_pts])
        d_centroid = np.maximum(np.linalg.norm(grasps.centers - centroid, axis=1), self.min_distance_m)
        blended = grasps.score / d_centroid
        pads_clear = np.ones(len(grasps), bool)
        if object_pts is not None and len(object_pts) > 3:
            # keep the fingers off the object's other parts (a finger there is a wrong-part grasp)
            obj = np.asarray(object_pts, float)
            # only "farther than the gap" matters: the search stops at the gap (inf beyond it)
            d_part, _ = tree.query(obj, k=1, distance_upper_bound=self.other_part_gap_m * (1 + 1e-9))
            other = obj[d_part > self.other_part_gap_m]
            if len(other):
                other_tree = cKDTree(other)
                d_other, _ = other_tree.query(grasps.centers, k=1)
                blended = np.where(d_other >= self.min_clearance_m, blended, self.crowded_factor * blended)
                pads_clear = ~self._pads_touch(grasps, other, other_tree)
        return on_part & pads_clear, blended

    def _pads_touch(self, grasps: Grasps, other: np.ndarray, other_tree: cKDTree) -> np.ndarray:
        """(N,) True where a point of the object's other parts lies in the volume a finger pad
        sweeps as it closes onto the contact: outward of the grasp width by the finger
        thickness, inward by ``pad_inset_m``, ``pad_margin_m`` wider than the finger across
        (y) and over the finger's length along the approach (Panda hand model)."""
        hand = PANDA_HAND
        n = len(grasps)
        touch = np.zeros(n, bool)
        if n == 0 or len(other) == 0:
            return touch
        centres = grasps.centers
        R = grasps.poses[:, :3, :3]
        half = 0.5 * np.asarray(grasps.width_m, float)
        z0, z1 = hand.finger_z_m
        reach = float(np.max(half)) + hand.finger_thickness_m + abs(z0) + hand.finger_width_m
        near = other_tree.query_ball_point(centres, r=reach)
        for i, idx in enumerate(near):
            if not idx:
                continue
            loc = (other[idx] - centres[i]) @ R[i]
            ax = np.abs(loc[:, 0])
            inside = ((ax > half[i] - self.pad_inset_m) & (ax < half[i] + hand.finger_thickness_m)
                      & (np.abs(loc[:, 1]) < 0.5 * hand.finger_width_m + self.pad_margin_m)
                      & (loc[:, 2] > z0) & (loc[:, 2] < z1))
            touch[i] = bool(inside.any())
        return touch

    def select(self, grasps: Grasps, grounding: Grounding | None, observation: Observation,
               context: GraspContext) -> Grasps:
        pts, early = _part_cloud_or_early(grasps, grounding, observation, context, self.name,
                                          "part mask has no depth")
        if early is not None:
            return early
        T_wc = context.T_world_camera if context is not None and context.T_world_camera is not None \
            else getattr(observation, "T_world_camera", None)
        obj_pts = context.object_points_cam if context is not None else None
        confident = self.confident_points(grounding, observation, len(pts))
        if grasps.info.get(REACH_DEFERRED) and reachability(context) is not None:
            order = self._ranked_reachable(grasps, pts, obj_pts, context, confident)
        else:
            order, _ = self.rank(grasps, pts, T_wc, obj_pts, confident)
        reachable = reachability(context)
        checked = 0
        if reachable is not None and len(order):
            ok_first = None
            bad: list[int] = []
            for k, gi in enumerate(order[: self.max_reach_checks]):
                checked += 1
                if reachable(grasps.poses[gi]):
                    ok_first = k
                    break
                bad.append(int(gi))
            if ok_first is not None:
                rest = [int(i) for i in order if int(i) not in bad]
                order = np.asarray(rest + bad, dtype=int)
        extra = {} if confident is None else {"confident_part_points": len(confident)}
        return _finish(grasps, order, self.name, reach_checks=checked, candidates=len(order), **extra)
