"""Success test of one simulated grasp episode, exactly as docs/PROTOCOL.md (section 6) says.

An episode succeeds when, after the hold phase:

1. the target rose by at least ``lift_min_m`` (10 cm) and stayed there through the hold;
2. both fingers are in contact with the target;
3. each finger has at least one contact on the task part's link(s) at every
   sampled instant of the hold;
4. no other object rose by more than ``others_max_m`` (5 cm).

The executor records :class:`HoldSample` s during the hold and calls
:func:`judge`, which returns an :class:`~affordgrasp.types.Outcome` with the
sub-conditions and a failure reason word (``wrong_object``, ``wrong_part``,
``slipped``) when it fails.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from ..failures import Failure
from ..types import Outcome

#: Target rise needed (metres).
LIFT_MIN_M = 0.10
#: Largest rise allowed for any other object (metres).
OTHERS_MAX_M = 0.05


def body_heights(client: int, body_ids) -> dict[int, float]:
    """World z (metres) of each body's base link."""
    return {int(b): float(p.getBasePositionAndOrientation(int(b), physicsClientId=client)[0][2]) for b in body_ids}


def body_positions(client: int, body_ids) -> dict[int, np.ndarray]:
    """World position (3,) of each body's base link."""
    return {int(b): np.asarray(p.getBasePositionAndOrientation(int(b), physicsClientId=client)[0])
            for b in body_ids}


@dataclass
class HoldSample:
    """Contact state at one instant of the hold.

    heights: body id -> world z (metres). finger_links_on_target: finger link ->
    the target's link indices it touches. finger_touches_other: finger link ->
    body ids of other objects it touches.
    """

    t_s: float
    heights: dict[int, float]
    finger_links_on_target: dict[int, set[int]]
    finger_touches_other: dict[int, set[int]] = field(default_factory=dict)


def sample_hold(client: int, robot_id: int, finger_links, target_id: int, other_ids, t_s: float) -> HoldSample:
    """Read the heights and the finger contacts now."""
    on_target: dict[int, set[int]] = {}
    other: dict[int, set[int]] = {}
    for f in finger_links:
        pts = p.getContactPoints(bodyA=robot_id, bodyB=target_id, linkIndexA=int(f), physicsClientId=client)
        on_target[int(f)] = {int(c[4]) for c in pts}
        touched = set()
        for b in other_ids:
            if p.getContactPoints(bodyA=robot_id, bodyB=int(b), linkIndexA=int(f), physicsClientId=client):
                touched.add(int(b))
        other[int(f)] = touched
    heights = body_heights(client, [target_id, *other_ids])
    return HoldSample(float(t_s), heights, on_target, other)


def judge(target_id: int, part_links, other_ids, z0: dict[int, float], samples: list[HoldSample],
          finger_links, lift_min_m: float = LIFT_MIN_M, others_max_m: float = OTHERS_MAX_M,
          details: dict | None = None) -> Outcome:
    """Outcome of a hold from its samples (the last one is the end of the hold).

    z0: body id -> height before the grasp. part_links: the task part's link
    indices on the target (base = -1).
    """
    part = {int(v) for v in part_links}
    det = dict(details or {})
    if not samples:
        return Outcome(False, failure=Failure.SLIPPED, details={**det, "reason": "no hold samples"})
    rises = [s.heights[target_id] - z0[target_id] for s in samples]
    lifted = bool(min(rises) >= lift_min_m)
    last = samples[-1]
    both = all(len(last.finger_links_on_target.get(int(f), ())) > 0 for f in finger_links)
    on_part = all(
        all(len(s.finger_links_on_target.get(int(f), set()) & part) > 0 for f in finger_links) for s in samples)
    other_rise = {b: max(s.heights[b] for s in samples) - z0[b] for b in other_ids}
    disturbed = bool(any(r > others_max_m for r in other_rise.values()))
    holds_other = any(len(v) > 0 for v in last.finger_touches_other.values())
    success = lifted and both and on_part and not disturbed
    failure = None
    if not success:
        if not lifted:
            failure = Failure.WRONG_OBJECT if (disturbed or holds_other) else Failure.SLIPPED
        elif disturbed:
            failure = Failure.WRONG_OBJECT
        elif not both:
            failure = Failure.SLIPPED
        else:
            failure = Failure.WRONG_PART
    det.update({"target_rise_m": float(rises[-1]), "target_rise_min_m": float(min(rises)),
                "other_max_rise_m": float(max(other_rise.values())) if other_rise else 0.0,
                "finger_target_links": {int(f): sorted(last.finger_links_on_target.get(int(f), ()))
                                        for f in finger_links},
                "hold_samples": len(samples)})
    return Outcome(bool(success), lifted=lifted, both_fingers_contact=bool(both), on_part=bool(on_part),
                   others_disturbed=disturbed, failure=failure, details=det)
