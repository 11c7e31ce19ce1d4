"""What the multi-action loop (:mod:`.multi`) plans with: its settings (:class:`MultiConfig`), the
exclusion of failed grasps (a candidate near a failed grasp's fingertip centre and approach is not
taken again), the plan of a neighbour as a whole object, and the choice of the neighbour that
blocks the target most (:func:`choose_blocker`; the rule is in :mod:`.multi`'s docstring).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import AffordGraspError, InputError
from ..types import Affordance, Grasps, Grounding, Observation, transform_points


@dataclass(frozen=True)
class MultiConfig:
    """Settings of the multi-action loop (metres, degrees).

    exclude_dist_m / exclude_angle_deg: a candidate whose fingertip centre lies within
    ``exclude_dist_m`` of a failed grasp's and whose approach is within ``exclude_angle_deg`` of its
    approach is excluded. blocker_candidates: nearest neighbours whose removal is tried in the
    planner. blocker_near_m: neighbours farther than this from the target object are not blockers.
    reach_m: "within the hand's reach" of the part (the proxy count). hider_near_px: a target the
    grounder does not find is looked for again after moving a perceived object within this many
    pixels of where the grounder expects it (:func:`rank_hiders`). doubt_below: after a failed
    grasp of a target the learned grounder found with a confidence below this (or seen mostly as
    another category), the largest perceived object within ``hider_near_px`` of it is moved before
    the next look (:func:`rank_adjacent`; 0 = off). own_piece_px: with a grounder's own instance
    segmentation (the learned one), an instance of the target's own category within this many
    pixels of the target's mask is taken for a piece of the target (a wine glass's foot cut off at
    a depth step), not a neighbour to move (0 = off). On development seeds (clutter, ``--max-actions
    3``: cup, spoon and wine glass 50-79, cup and wine glass 80-179; 290 episodes) it changed the
    neighbour moved in one episode and no outcome.
    """

    exclude_dist_m: float = 0.03
    exclude_angle_deg: float = 30.0
    blocker_candidates: int = 6
    blocker_near_m: float = 0.15
    reach_m: float = 0.09
    hider_near_px: float = 40.0
    doubt_below: float = 0.0
    own_piece_px: int = 4


def check_max_actions(value: Any) -> int:
    """``value`` as an action budget (an integer >= 1), else InputError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 1:
        raise InputError(f"max actions must be an integer >= 1, got {value!r}")
    return int(value)


# --------------------------------------------------------------------------- exclusions
def _tip(T: np.ndarray) -> np.ndarray:
    from ..types import GRIPPER_DEPTH_M

    return T[:3, 3] + GRIPPER_DEPTH_M * T[:3, 2] / np.linalg.norm(T[:3, 2])


def near_excluded(T_world: np.ndarray, excluded: list[np.ndarray], cfg: MultiConfig = MultiConfig()) -> bool:
    """True when the grasp ``T_world`` is within the exclusion radius and angle of a failed one."""
    if not excluded:
        return False
    tip = _tip(T_world)
    a = T_world[:3, 2] / np.linalg.norm(T_world[:3, 2])
    cos_max = np.cos(np.deg2rad(cfg.exclude_angle_deg))
    for E in excluded:
        a_e = E[:3, 2] / np.linalg.norm(E[:3, 2])
        if np.linalg.norm(_tip(E) - tip) < cfg.exclude_dist_m and float(a @ a_e) > cos_max:
            return True
    return False


def excluding(reachable, T_world_camera: np.ndarray, excluded: list[np.ndarray], cfg: MultiConfig = MultiConfig()):
    """The reachability callback with the excluded grasps answered False (``reachable`` itself when
    nothing is excluded, so that a first plan is the one-shot plan)."""
    if not excluded:
        return reachable
    T_wc = np.asarray(T_world_camera, float)

    def reach(T_camera_grasp: np.ndarray) -> bool:
        T_w = T_wc @ np.asarray(T_camera_grasp, float)
        return (not near_excluded(T_w, excluded, cfg)) and reachable(T_camera_grasp)

    return reach


def _reach(scene, pipe, obs, excluded: list[np.ndarray], cfg: MultiConfig):
    """The episode's reachability callback (the arm clear of the cloud the pipeline's
    :meth:`~affordgrasp.pipeline.Pipeline.obstacle_observation` gives) with ``excluded`` answered False."""
    from ..sim.execution import make_reachable

    reachable = make_reachable(scene, obs.T_world_camera, observation=pipe.obstacle_observation(obs))
    return excluding(reachable, obs.T_world_camera, excluded, cfg)


def drop_excluded(grasps: Grasps, T_world_camera: np.ndarray, excluded: list[np.ndarray],
                  cfg: MultiConfig = MultiConfig()) -> Grasps:
    """``grasps`` without the excluded ones (for selectors that do not ask the callback)."""
    if not excluded or not len(grasps):
        return grasps
    T_wc = np.asarray(T_world_camera, float)
    keep = [i for i in range(len(grasps)) if not near_excluded(T_wc @ grasps.poses[i], excluded, cfg)]
    return grasps.index(np.asarray(keep, dtype=int)) if len(keep) < len(grasps) else grasps


# --------------------------------------------------------------------------- whole-object plan
class _FixedReasoner:
    """Reasoner override for grasping a neighbour as a whole object (no part constraint)."""

    name = "fixed"

    def __init__(self, label: str):
        self.label = label

    def reason(self, instruction, rgb=None, candidates=None) -> Affordance:
        return Affordance(task="clear the way to the target", object=self.label, part="whole object",
                          affordance="move aside", reasoning=f"{self.label} blocks the target: move it aside")


class _MaskGrounder:
    """Grounder override: the neighbour's mask is both its object and its part."""

    name = "neighbour mask"

    def __init__(self, mask: np.ndarray, label: str):
        self.mask = np.asarray(mask, bool)
        self.label = label

    def ground(self, observation, affordance, context=None) -> Grounding:
        from ..grounding.mask import pair_masks

        obj, part, _ = pair_masks(mask=self.mask)
        return Grounding(Grounding.box_from_mask(obj), obj, part.copy(),
                         {"object": 1.0, "part": 1.0}, self.label, "whole object")


def plan_whole_object(pipe, obs: Observation, instruction: str, visible, label: str, mask: np.ndarray, extra):
    """The pipeline's grasp of the neighbour ``label`` (``mask``) as a whole object."""
    return pipe.plan(obs, instruction, visible, grounding_context=None, reasoner=_FixedReasoner(label),
                     grounder=_MaskGrounder(mask, label), extra=extra)


# --------------------------------------------------------------------------- blocker choice
def rank_hiders(instances: list[tuple[str, np.ndarray, float]], place: tuple[int, int] | None,
                near_px: float) -> list[dict]:
    """The perceived objects that may hide a target the grounder does not find, best first:
    with ``place`` (the frame pixel where the target is expected) those within ``near_px`` pixels
    of it, nearest first (the largest first among equals); without, every object, largest first.
    Each ``{object, instance, mask, distance_px, pixels}``."""
    from scipy import ndimage

    out = []
    for label, mask, _confidence in instances:
        mask = np.asarray(mask, bool)
        n = int(mask.sum())
        if not n:
            continue
        d = None
        if place is not None:
            d = 0.0 if mask[place] else float(ndimage.distance_transform_edt(~mask)[place])
            if d > near_px:
                continue
        out.append({"object": label, "instance": None, "mask": mask, "distance_px": d, "pixels": n})
    return sorted(out, key=lambda c: ((c["distance_px"] if place is not None else 0.0), -c["pixels"]))


def rank_adjacent(neighbours: list[dict], target_mask: np.ndarray, near_px: float) -> list[dict]:
    """The neighbours (``neighbour_masks``) within ``near_px`` pixels of the target's mask, the
    largest first (what may hide or touch a doubtful detection); each gets ``distance_px`` and
    ``pixels``."""
    from scipy import ndimage

    target_mask = np.asarray(target_mask, bool)
    if not target_mask.any():
        return []
    dist = ndimage.distance_transform_edt(~target_mask)
    out = []
    for c in neighbours:
        m = np.asarray(c["mask"], bool)
        if not m.any():
            continue
        d = float(dist[m].min())
        if d <= near_px:
            out.append({**c, "distance_px": d, "pixels": int(m.sum())})
    return sorted(out, key=lambda c: (-c["pixels"], c["distance_px"]))


def _world_points(obs: Observation, mask: np.ndarray, voxel_m: float = 0.01) -> np.ndarray:
    from ..cloud import voxel_downsample

    m = np.asarray(mask, bool) & obs.valid_depth
    if not m.any() or obs.T_world_camera is None:
        return np.zeros((0, 3))
    pts = transform_points(obs.T_world_camera, obs.points_cam(m))
    return voxel_downsample(pts, voxel_m) if len(pts) else pts


def neighbour_masks(pipe, obs: Observation, visible, affordance: Affordance | None, target_mask: np.ndarray,
                    grounding_context: dict | None, own_piece_px: int = 0) -> tuple[list[dict], str]:
    """The objects in view other than the target, each ``{object, instance, mask}``, and where their
    masks came from. Oracle grounder: the renderer's instance masks; a grounder with an instance
    segmentation of its own (``instances(obs)``: the learned grounder) its instances, less those of
    the target's own category within ``own_piece_px`` pixels of the target (pieces of it;
    0 keeps them); any other grounder: each other label grounded with it (labels it cannot ground
    are left out). A mask that is mostly the target's is no neighbour; the others lose the
    target's pixels."""
    from scipy import ndimage

    from ..labels import normalise_label

    target_mask = np.asarray(target_mask, bool)
    want = normalise_label(affordance.object) if affordance else None
    out: list[dict] = []

    def add(label, inst, mask):
        mask = np.asarray(mask, bool)
        n = int(mask.sum())
        if n and int((mask & target_mask).sum()) < 0.5 * n:
            out.append({"object": label, "instance": inst, "mask": mask & ~target_mask})

    if pipe.config.grounder == "oracle" and grounding_context and "instance_mask" in grounding_context:
        inst = np.asarray(grounding_context["instance_mask"])
        for i in np.unique(inst[inst != 0]):
            add(grounding_context["labels"].get(int(i), "object"), int(i), inst == i)
        return out, "oracle instance masks (simulator ground truth)"
    instances = getattr(pipe.grounder, "instances", None)
    if callable(instances):  # a grounder with an instance segmentation of its own (learned)
        near_target = None
        if own_piece_px > 0 and want is not None and target_mask.any():
            near_target = ndimage.binary_dilation(target_mask, np.ones((3, 3), bool), iterations=int(own_piece_px))
        for label, mask, _confidence in instances(obs):
            own = near_target is not None and normalise_label(label) == want
            if own and (np.asarray(mask, bool) & near_target).any():
                continue  # a piece of the target itself
            add(label, None, mask)
        return out, f"grounder {pipe.config.grounder} instance masks"
    for label in visible or ():
        if normalise_label(label) == want:
            continue
        try:
            g = pipe.grounder.ground(obs, Affordance("clear the way", label, label, "move aside"), grounding_context)
        except Exception:  # noqa: BLE001 - a label the grounder cannot find is no neighbour
            continue
        if g is not None and g.object_mask is not None:
            add(label, None, g.object_mask)
    return out, f"grounder {pipe.config.grounder} object masks"


def blocker_scores(part_pts: np.ndarray, object_pts: np.ndarray, neighbour_pts: np.ndarray,
                   cfg: MultiConfig = MultiConfig()) -> tuple[float, int]:
    """(distance of the neighbour to the target object, its points within ``reach_m`` of the
    target's part) from world points (1 cm voxels)."""
    from scipy.spatial import cKDTree

    if not len(neighbour_pts) or not len(object_pts):
        return float("inf"), 0
    d_obj = float(cKDTree(object_pts).query(neighbour_pts, k=1)[0].min())
    ref = part_pts if len(part_pts) else object_pts
    near = int((cKDTree(ref).query(neighbour_pts, k=1)[0] < cfg.reach_m).sum())
    return d_obj, near


def rank_blockers(cands: list[dict]) -> list[dict]:
    """Blockers best first: most grasps enabled by its removal alone, then most points near the part;
    a neighbour that does neither is no blocker."""
    useful = [c for c in cands if c["enables"] > 0 or c["near_points"] > 0]
    return sorted(useful, key=lambda c: (-c["enables"], -c["near_points"], c["distance_m"]))


def choose_blocker(scene, pipe, obs: Observation, instruction: str, visible, plan, grounding_context,
                   reasoner, excluded_target: list, cfg: MultiConfig = MultiConfig(),
                   only: str | None = None) -> tuple[list[dict], str]:
    """Rank the neighbours that block the target's part (see the module docstring). Returns the
    ranked candidates (``object``, ``instance``, ``mask``, ``enables``, ``near_points``,
    ``distance_m``), best first, and the mask source. ``only``: the neighbours with this label,
    nearest first, without planning (the object a failed grasp lifted or held with the target)."""
    g = plan.grounding
    if g is None or obs.T_world_camera is None:
        return [], "no grounding of the target"
    neigh, source = neighbour_masks(pipe, obs, visible, plan.affordance, g.object_mask, grounding_context,
                                    cfg.own_piece_px)
    part_w = _world_points(obs, g.part_mask, 0.005)
    obj_w = _world_points(obs, g.object_mask, 0.005)
    for c in neigh:
        c["distance_m"], c["near_points"] = blocker_scores(part_w, obj_w, _world_points(obs, c["mask"]), cfg)
        c["enables"] = 0
    near = sorted((c for c in neigh if c["distance_m"] <= cfg.blocker_near_m), key=lambda c: c["distance_m"])
    if only is not None:
        return [c for c in near if c["object"] == only], source
    for c in near[: cfg.blocker_candidates]:
        depth = np.array(obs.depth_m, copy=True)
        depth[c["mask"]] = 0.0  # the neighbour's points taken out: no obstacle for hand nor arm
        obs2 = Observation(obs.rgb, depth, obs.intrinsics, obs.T_world_camera)
        reach = _reach(scene, pipe, obs2, excluded_target, cfg)
        try:
            res = pipe.plan(obs2, instruction, visible, grounding_context=grounding_context, reasoner=reasoner,
                            extra={"reachable": reach})
            c["enables"] = len(drop_excluded(res.grasps, obs.T_world_camera, excluded_target, cfg)) if res.ok else 0
        except AffordGraspError:
            c["enables"] = 0
    return rank_blockers(near), source
