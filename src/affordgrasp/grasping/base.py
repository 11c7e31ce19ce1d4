"""Grasp generator and selector interfaces.

Generators return :class:`affordgrasp.types.Grasps` in the camera frame and
in the gripper convention of :mod:`affordgrasp.types`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..types import Grasps, Grounding, Observation


@dataclass
class GraspContext:
    """Everything a generator may use besides the target cloud.

    points_cam: (N, 3) target points (camera frame) on which grasps are wanted
    (the masked cloud). scene_points_cam: (M, 3) the whole scene cloud for
    collision checks. T_world_camera: camera pose, when known (gives gravity).
    part_points_cam: (P, 3) the points of the grounding's part mask, when the caller has them
    (the pipeline does): selectors use them instead of back-projecting the mask again.
    reachable: the robot's reachability check, ``reachable(T_camera_grasp (4, 4)) -> bool`` (IK for
    the grasp and its pre-grasp, arm clear of the scene; see
    :func:`affordgrasp.sim.execution.make_reachable`), or None; read through :func:`reachability`.
    reach_memo: the answers of the reachability callback so far (pose bytes -> bool, and the
    callback they came from under "callback"), shared
    by the generator and the selector of one plan so that no pose is checked twice.
    extra: optional hints for particular backends: ``table_z_world`` (antipodal: the table's height
    in the world frame, metres, when the caller knows it), ``up_cam`` (contact_graspnet: the up
    direction in the camera frame), ``full_scene`` (contact_graspnet: True / False overrides whether
    the network sees the scene around the target), ``instruction`` (the request's text, for
    logging). ``reachable`` given here instead of as the field is still honoured.
    """

    points_cam: np.ndarray
    scene_points_cam: np.ndarray
    T_world_camera: np.ndarray | None = None
    object_points_cam: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    part_points_cam: np.ndarray | None = None
    reachable: Callable[[np.ndarray], bool] | None = field(default=None, repr=False, compare=False)
    reach_memo: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)


#: ``Grasps.info`` key: how many of the returned grasps the generator left for the selector to
#: check for reachability (it checked the best ones only until it knew enough; see
#: :func:`reachable_first`).
REACH_DEFERRED = "reach_deferred"


def _pose_key(pose: np.ndarray) -> bytes:
    return np.ascontiguousarray(pose, dtype=float).tobytes()


def reachability(context: GraspContext | None) -> Callable[[np.ndarray], bool] | None:
    """``context.reachable`` (pose -> bool; ``context.extra["reachable"]`` when the field is unset)
    wrapped so that a callback that raises counts as reachable (a broken check must not lose the
    grasps) and that each pose is checked once per context (``context.reach_memo``); None when there
    is no callback."""
    if context is None:
        return None
    reach = context.reachable
    if reach is None and isinstance(context.extra, dict):
        reach = context.extra.get("reachable")
    if not callable(reach):
        return None
    memo = context.reach_memo
    if memo.get("callback") is not reach:  # answers of another callback do not hold for this one
        memo.clear()
        memo["callback"] = reach

    def safe(pose: np.ndarray) -> bool:
        key = _pose_key(pose)
        if key not in memo:
            try:
                memo[key] = bool(reach(pose))
            except Exception:  # noqa: BLE001 - see the docstring
                memo[key] = True
        return memo[key]

    return safe


def reachable_first(grasps: Grasps, order: np.ndarray, context: GraspContext | None
                    ) -> tuple[np.ndarray, bool]:
    """Resolve the reachability the generator deferred (``grasps.info[REACH_DEFERRED]`` > 0).

    Walks ``order`` (indices into ``grasps``), checking each grasp with the context's
    reachability callback (memoised: grasps the generator confirmed cost nothing) and
    dropping those that fail, up to the first that passes. Returns (the new order, whether a
    reachable grasp was found). The first grasp of the new order is then the one the
    generator's full filter followed by the same ranking would have put first; grasps after
    it may be unchecked. Without deferred grasps or a callback ``order`` is returned as is."""
    order = np.asarray(order, dtype=int)
    reach = reachability(context)
    if reach is None or not grasps.info.get(REACH_DEFERRED):
        return order, True
    for k, gi in enumerate(order):
        if reach(grasps.poses[gi]):
            return order[k:], True
    return order[:0], False


@runtime_checkable
class GraspGenerator(Protocol):
    name: str

    def propose(self, context: GraspContext) -> Grasps:
        """Propose grasps on ``context.points_cam``. Returns an empty Grasps with
        ``info['reason']`` rather than raising when none is found; raises
        InputError for malformed input (NaN points, wrong shapes)."""
        ...


@runtime_checkable
class Selector(Protocol):
    name: str

    def select(self, grasps: Grasps, grounding: Grounding | None, observation: Observation,
               context: GraspContext) -> Grasps:
        """Rank ``grasps``; the chosen one first. May drop grasps; may return empty."""
        ...
