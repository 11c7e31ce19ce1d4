import numpy as np
import pybullet as p
import pytest

from affordgrasp.sim.world import World, WorldConfig
from affordgrasp.types import GRIPPER_DEPTH_M, grasp_pose_from_center


@pytest.fixture(scope="module")
def world():
    w = World(WorldConfig(image_width=160, image_height=120))
    yield w
    w.close()


def _finger_origins(w):
    rb = w.robot
    return [np.asarray(p.getLinkState(rb.body_id, link, computeForwardKinematics=True,
                                      physicsClientId=w.client)[4]) for link in rb.finger_links]


@pytest.mark.parametrize("approach", [(0, 0, -1.0), (0.5, 0.0, -0.85), (0.0, 0.6, -0.8)])
def test_gripper_convention_after_move(world, approach):
    rb = world.robot
    rb.home()
    centre = np.array([0.56, 0.0, world.table_z + 0.12])
    T = grasp_pose_from_center(centre, np.array(approach), np.array([1.0, 1.0, 0.0]))
    assert rb.solve_ik(T) is not None
    assert rb.move_to(T, max_steps=700)
    Tg = rb.T_world_grasp()
    assert np.linalg.norm(Tg[:3, 3] - T[:3, 3]) < 0.01
    ang = np.degrees(np.arccos(np.clip((np.trace(Tg[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1)))
    assert ang < 5.0
    rb.open_gripper(0.08)
    a, b = _finger_origins(world)
    tip = Tg[:3, 3] + GRIPPER_DEPTH_M * Tg[:3, 2]
    # the URDF's grasp target (link 11, between the fingertips) is our fingertip centre
    grasptarget = np.asarray(p.getLinkState(rb.body_id, 11, computeForwardKinematics=True,
                                            physicsClientId=world.client)[4])
    assert np.linalg.norm(grasptarget - tip) < 0.005
    # the fingers sit symmetrically about the approach axis
    off = (a + b) / 2 - tip
    off -= (off @ Tg[:3, 2]) * Tg[:3, 2]
    assert np.linalg.norm(off) < 0.005
    sep = (a - b) / np.linalg.norm(a - b)
    assert abs(sep @ Tg[:3, 0]) > 0.97  # the fingers move along +x of our gripper frame
    assert abs(rb.gripper_width() - 0.08) < 0.002
    assert rb.close_gripper(20.0) < 0.002  # nothing between the fingers: closes fully


def test_ik_unreachable_returns_none(world):
    T = grasp_pose_from_center(np.array([2.5, 0.0, world.table_z + 0.1]), np.array([0, 0, -1.0]),
                               np.array([1.0, 0, 0]))
    assert world.robot.solve_ik(T) is None
    assert world.robot.move_to(T) is False


def test_home_pose_out_of_view(world):
    world.robot.home()
    r = world.render()
    robot_px = r.seg_body == world.robot.body_id
    assert robot_px.mean() < 0.03  # only a sliver of the base at the image edge
    h, w = robot_px.shape
    assert not robot_px[:, w // 5:].any()  # never over the workspace part of the image


def test_the_robot_and_the_collision_model_use_the_same_hand_length():
    from affordgrasp.grasping.collision import HAND_TO_CENTRE_M
    from affordgrasp.sim.robot import URDF_HAND_TO_TIP_M
    from affordgrasp.types import PANDA_HAND_TO_TIP_M

    assert HAND_TO_CENTRE_M == PANDA_HAND_TO_TIP_M
    assert abs(URDF_HAND_TO_TIP_M - PANDA_HAND_TO_TIP_M) < 1e-12
