"""Executing grasps on the simulated Panda (slow: PyBullet episodes)."""

import numpy as np
import pytest

from affordgrasp.errors import InputError
from affordgrasp.sim.success import HoldSample, judge
from affordgrasp.types import grasp_pose_from_center


def _part_grasp(scene, part: str, closing_world=None, height_frac: float = 0.5):
    """A top-down grasp on the centre of a part's first link, closing across its short side."""
    import pybullet as p

    tgt = scene.target
    link = tgt.parts[part][0]
    cid = scene.world.client
    if link == -1:
        lo, hi = p.getAABB(tgt.body_id, -1, physicsClientId=cid)
    else:
        lo, hi = p.getAABB(tgt.body_id, link, physicsClientId=cid)
    lo, hi = np.asarray(lo), np.asarray(hi)
    ext = hi - lo
    centre = (lo + hi) / 2
    centre[2] = lo[2] + height_frac * ext[2]
    if closing_world is None:
        closing_world = [1.0, 0.0, 0.0] if ext[0] < ext[1] else [0.0, 1.0, 0.0]
    return grasp_pose_from_center(centre, [0.0, 0.0, -1.0], closing_world), ext


@pytest.mark.slow
def test_lift_screwdriver_by_handle_succeeds():
    from affordgrasp.sim.execution import execute_grasp
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene("single", "screwdriver", 0)
    try:
        T, ext = _part_grasp(scene, "handle", height_frac=0.6)
        out = execute_grasp(scene, T, float(min(ext[0], ext[1])))
        assert out.success, out
        assert out.lifted and out.both_fingers_contact and out.on_part and not out.others_disturbed
        assert out.failure is None and out.details["held_object"] == "screwdriver"
        assert out.details["target_rise_m"] >= 0.10
    finally:
        scene.close()


@pytest.mark.slow
def test_grasp_on_wrong_part_is_wrong_part():
    from affordgrasp.sim.execution import execute_grasp
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene("single", "hammer", 0)
    try:
        T, _ = _part_grasp(scene, "head", height_frac=0.6)
        out = execute_grasp(scene, T, None)
        assert not out.success
        assert out.lifted and out.both_fingers_contact and not out.on_part
        assert out.failure == "wrong_part"
    finally:
        scene.close()


@pytest.mark.slow
def test_unreachable_and_bad_pose():
    from affordgrasp.sim.execution import execute_grasp
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene("single", "spoon", 1)
    try:
        far = grasp_pose_from_center([3.0, 0.0, 0.7], [0, 0, -1.0], [1.0, 0, 0])
        out = execute_grasp(scene, far, 0.02)
        assert not out.success and out.failure == "unreachable"
        with pytest.raises(InputError):
            execute_grasp(scene, np.full((4, 4), np.nan), 0.02)
    finally:
        scene.close()


def test_judge_rules():
    f = (9, 10)
    z0 = {1: 0.0, 2: 0.0}
    ok = [HoldSample(t, {1: 0.15, 2: 0.0}, {9: {0}, 10: {0}}, {9: set(), 10: set()}) for t in (0.4, 2.0)]
    assert judge(1, [0], [2], z0, ok, f).success
    # lifted, both fingers, but on the wrong link at one instant -> wrong_part
    bad = ok[:1] + [HoldSample(2.0, {1: 0.15, 2: 0.0}, {9: {0}, 10: {-1}}, {9: set(), 10: set()})]
    out = judge(1, [0], [2], z0, bad, f)
    assert not out.success and out.failure == "wrong_part" and out.lifted and not out.on_part
    # dropped during the hold -> slipped
    drop = ok[:1] + [HoldSample(2.0, {1: 0.01, 2: 0.0}, {9: set(), 10: set()}, {9: set(), 10: set()})]
    out = judge(1, [0], [2], z0, drop, f)
    assert out.failure == "slipped" and not out.lifted
    # another object lifted, target not -> wrong_object
    other = [HoldSample(2.0, {1: 0.0, 2: 0.15}, {9: set(), 10: set()}, {9: {2}, 10: {2}})]
    out = judge(1, [0], [2], z0, other, f)
    assert out.failure == "wrong_object" and out.others_disturbed


@pytest.mark.slow
def test_reachable_sees_observed_obstacles_in_the_arms_way():
    import pybullet as p

    from affordgrasp.sim.execution import make_reachable
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene("single", "screwdriver", 0)
    try:
        obs = scene.render().observation
        T_wc = obs.T_world_camera
        T, _ = _part_grasp(scene, "handle", height_frac=0.6)
        T_cam = np.linalg.inv(T_wc) @ T
        assert make_reachable(scene, T_wc)(T_cam)
        # the scene's own cloud (the screwdriver lies low) does not block the arm
        assert make_reachable(scene, T_wc, observation=obs)(T_cam)
        # a column of points where the forearm is at the grasp's IK solution blocks it
        robot, cid = scene.world.robot, scene.world.client
        q = robot.solve_ik(T)
        saved = [s[0] for s in p.getJointStates(robot.body_id, robot.arm_joints, physicsClientId=cid)]
        for j, v in zip(robot.arm_joints, q):
            p.resetJointState(robot.body_id, j, float(v), physicsClientId=cid)
        lo, hi = (np.asarray(v) for v in p.getAABB(robot.body_id, 4, physicsClientId=cid))
        for j, v in zip(robot.arm_joints, saved):
            p.resetJointState(robot.body_id, j, float(v), physicsClientId=cid)
        column = np.linspace(lo, hi, 20)
        assert not make_reachable(scene, T_wc, obstacles_world=column)(T_cam)
        # the same points far away block nothing
        assert make_reachable(scene, T_wc, obstacles_world=column + [0, 0, 1.0])(T_cam)
    finally:
        scene.close()
