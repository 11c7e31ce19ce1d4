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
    """

    points_cam: np.ndarray
    scene_points_cam: np.ndarray
    T_world_camera: np.ndarray | None = None
    object_points_cam: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def reachability(context: GraspContext | None) -> Callable[[np.ndarray], bool] | None:
    """``context.extra["reachable"]`` (pose -> bool) wrapped so that a callback that raises counts
    as reachable (a broken check must not lose the grasps); None when there is no callback."""
    reach = context.extra.get("reachable") if context is not None and isinstance(context.extra, dict) else None
    if not callable(reach):
        return None

    def safe(pose: np.ndarray) -> bool:
        try:
            return bool(reach(pose))
        except Exception:  # noqa: BLE001 - see the docstring
            return True

    return safe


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
