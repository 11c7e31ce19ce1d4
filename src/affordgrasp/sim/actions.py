"""Physical actions beyond one grasp: grasp any object, put it down clear of the workspace, retreat.

Used by the multi-action episode (``--max-actions K``, docs/PROTOCOL.md section 10). Every motion is
the simulated Panda's under position control, stepping the physics; nothing is teleported except the
arm's final reset to its parked pose (where it already is after :func:`retreat`) before a render.

- :func:`execute_on`: :func:`~affordgrasp.sim.execution.execute_grasp` on any object of the scene
  (judged as if that object were the target: lifted, held by both fingers, nothing else lifted;
  objects that fell off the table are left out).
- :func:`place_aside`: the hand holds an object after a lift: raise it, carry it in joint space
  above a free put-down slot outside the workspace, lower it until it is back at the height it was
  picked from (plus a small gap), open, rise.
- :func:`retreat`: put back down what the hand still holds after a failed attempt (lower by the
  lift, open), rise, and move through the ready pose to the parked pose.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..types import GRIPPER_MAX_WIDTH_M
from .robot import HOME_JOINTS, READY_JOINTS

#: Put-down slots (world x, y, metres), in the order they are used: on the table beside the
#: workspace, first on the side away from the camera (x below the workspace's 0.30 m), then on the
#: camera's side (x above 0.82 m); all within the Panda's reach from its base at (0.56, -0.52).
PLACE_SLOTS_XY: tuple[tuple[float, float], ...] = (
    (0.14, -0.26), (0.14, -0.08), (0.14, 0.10), (0.02, -0.26), (0.02, -0.08), (0.02, 0.10),
    (0.95, -0.28), (0.95, -0.08),
)
#: Gaps between the object and the table when it is let go, tried in order (metres).
PLACE_GAPS_M = (0.015, 0.04)
#: Height above the table of the carry (metres), and its speed (m/s).
CARRY_HEIGHT_M = 0.32
CARRY_SPEED_M_S = 0.15
#: A put-down object must end within this of its slot (metres, horizontally) and on the table.
PLACE_TOL_M = 0.15
#: A slot is taken when at least ``SLOT_MIN_POINTS`` observed points (1 cm grid) higher than
#: ``SLOT_HEIGHT_M`` above the table lie within ``SLOT_CLEAR_M`` of it (a depth camera's noise at the
#: far end of the table reaches 2 cm; an object stands out above 3 cm).
SLOT_CLEAR_M = 0.10
SLOT_HEIGHT_M = 0.03
SLOT_MIN_POINTS = 8


def execute_on(scene, obj, T_world_grasp: np.ndarray, width_m: float | None, config=None, on_frame=None):
    """Execute a grasp on scene object ``obj`` (a :class:`~affordgrasp.sim.objects.SceneObject`),
    judged with ``obj`` as the target (its task part, its lift; every other object, the real
    target included, must not rise). Returns the :class:`~affordgrasp.types.Outcome`."""
    from .execution import execute_grasp

    # an object that fell off the table (a drop on the way) is out of the scene: it would count as
    # "moved" at every step of every later motion
    objects = [o for o in scene.objects if o.body_id == obj.body_id or on_table(scene, o)]
    return execute_grasp(replace(scene, target=obj, objects=objects), T_world_grasp, width_m, config=config,
                         on_frame=on_frame)


def _yawed(T: np.ndarray, centre: np.ndarray, yaw: float) -> np.ndarray:
    """``T`` rotated by ``yaw`` about the vertical line through ``centre``."""
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = np.array(T, dtype=float)
    out[:3, :3] = Rz @ T[:3, :3]
    out[:3, 3] = Rz @ (T[:3, 3] - centre) + centre
    return out


def free_slots(obstacles_world: np.ndarray | None, table_z: float,
               slots: tuple[tuple[float, float], ...] = PLACE_SLOTS_XY, taken=()) -> list[tuple[float, float]]:
    """The slots, in order, that are not in ``taken`` (where this robot already put something) and
    where the observed points (world frame, one per 1 cm cell) show no object (see
    :data:`SLOT_MIN_POINTS`)."""
    taken = {tuple(round(float(v), 4) for v in xy) for xy in taken}
    pts = np.zeros((0, 3)) if obstacles_world is None else np.asarray(obstacles_world, float).reshape(-1, 3)
    pts = pts[pts[:, 2] > table_z + SLOT_HEIGHT_M]
    out = []
    for xy in slots:
        if tuple(round(float(v), 4) for v in xy) in taken:
            continue
        if int((np.linalg.norm(pts[:, :2] - np.asarray(xy), axis=1) < SLOT_CLEAR_M).sum()) < SLOT_MIN_POINTS:
            out.append(xy)
    return out


def _place_pose(robot, T_now: np.ndarray, pick_z: float, slot_xy, table_z: float):
    """(T_place, T_carry, q_carry, yaw_deg) for putting the held object down at ``slot_xy``: the hand's
    orientation kept up to a yaw (tried 0, +-45, +-90, +-135, 180 degrees), the hand at the height it
    picked from plus a gap of :data:`PLACE_GAPS_M`; None when none is reachable."""
    tip = T_now[:3, 3]
    for gap, deg in ((g, d) for g in PLACE_GAPS_M for d in (0, 45, -45, 90, -90, 135, -135, 180)):
        T = _yawed(T_now, tip, np.deg2rad(deg))
        T[0, 3] += slot_xy[0] - tip[0]
        T[1, 3] += slot_xy[1] - tip[1]
        T_place = np.array(T)
        T_place[2, 3] = pick_z + gap
        T_carry = np.array(T)
        T_carry[2, 3] = max(table_z + CARRY_HEIGHT_M, T_now[2, 3])
        q_place = robot.solve_ik(T_place)
        if q_place is None:
            continue
        q_carry = robot.solve_ik(T_carry, seed=q_place)
        if q_carry is not None:
            return T_place, T_carry, q_carry, deg
    return None


def place_aside(scene, obj, pick_z: float, obstacles_world: np.ndarray | None = None,
                slots: tuple[tuple[float, float], ...] = PLACE_SLOTS_XY, taken=()) -> dict:
    """Put the object the hand holds (``obj``, just lifted from where the hand stood at world
    height ``pick_z``) down on the first free (see :func:`free_slots`; ``taken``: slots used
    before), reachable slot outside the workspace.

    Motion: straight up to the carry height, a straight line at that height to above the slot (joint
    space, slowly, where the line has no IK solution), straight down until the
    hand is a gap (:data:`PLACE_GAPS_M`) above its pick height, open fully, straight up. Returns a JSON-able dict:
    ``placed`` (the object ends on the table outside the workspace, within :data:`PLACE_TOL_M` of
    the slot), ``slot_xy``,
    ``yaw_deg`` of the carry, ``object_xy`` / ``object_rise_m`` where it ended (simulator state, read
    for the record only), ``reason`` when it was not placed."""
    import pybullet as p

    world = scene.world
    robot = world.robot
    table_z = world.table_z
    T_now = robot.T_world_grasp()
    info: dict = {"placed": False}
    chosen = None
    for xy in free_slots(obstacles_world, table_z, slots, taken):
        pose = _place_pose(robot, T_now, pick_z, xy, table_z)
        if pose is not None:
            chosen = (xy, pose)
            break
    if chosen is None:
        info["reason"] = "no free slot the arm can reach with the object"
        return info
    xy, (T_place, T_carry, q_carry, yaw) = chosen
    info["slot_xy"] = [round(float(v), 3) for v in xy]
    info["yaw_deg"] = yaw
    z0 = float(p.getBasePositionAndOrientation(obj.body_id, physicsClientId=world.client)[0][2])
    up = np.array(T_now)
    up[2, 3] = T_carry[2, 3]
    robot.move_to(up, max_time_s=2.0, linear=True, speed_m_s=0.15)
    # carried in a straight line at carry height (a joint-space swing flings a heavy can out of
    # a fingertip grasp); joint space, slowly, only where the line has no IK solution
    dist = float(np.linalg.norm(T_carry[:3, 3] - up[:3, 3]))
    if not robot.move_to(T_carry, max_time_s=dist / CARRY_SPEED_M_S + 1.5, linear=True, speed_m_s=CARRY_SPEED_M_S):
        robot.move_joints(q_carry, max_time_s=6.0, speed_rad_s=0.5)
        info["carry"] = "joint space"
    robot.move_to(T_place, max_time_s=3.0, linear=True, speed_m_s=0.1)
    robot.open_gripper(GRIPPER_MAX_WIDTH_M, max_time_s=0.5)
    for _ in range(robot.steps_for(0.25)):
        p.stepSimulation(physicsClientId=world.client)
    robot.move_to(T_carry, max_time_s=2.5, linear=True, speed_m_s=0.2)
    pos = np.asarray(p.getBasePositionAndOrientation(obj.body_id, physicsClientId=world.client)[0])
    (x0, x1), (y0, y1) = world.workspace_xy
    outside = not (x0 <= pos[0] <= x1 and y0 <= pos[1] <= y1)
    at_slot = float(np.linalg.norm(pos[:2] - np.asarray(xy))) <= PLACE_TOL_M
    on_table = table_z - 0.02 < pos[2] < table_z + 0.3
    info["object_xy"] = [round(float(v), 3) for v in pos[:2]]
    info["object_rise_m"] = round(float(pos[2] - z0), 4)
    info["placed"] = bool(outside and at_slot and on_table)
    if not info["placed"]:
        info["reason"] = ("the object ended inside the workspace" if not outside else
                          "the object fell off the table" if pos[2] <= table_z - 0.02 else
                          "the object did not come down" if not on_table else "the object was dropped on the way")
    return info


def on_table(scene, obj, margin_m: float = 0.05) -> bool:
    """The object's base is no lower than ``margin_m`` below the table top (it has not fallen off)."""
    import pybullet as p

    z = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=scene.world.client)[0][2]
    return bool(z > scene.world.table_z - margin_m)


def retreat(scene, lower_m: float = 0.0) -> None:
    """Leave the scene: lower the hand by ``lower_m`` first (to put down what a failed grasp still
    holds in the air), open fully, rise 10 cm, then move through the ready pose to the parked pose."""
    import pybullet as p

    robot = scene.world.robot
    T = robot.T_world_grasp()
    if lower_m > 0:
        down = np.array(T)
        down[2, 3] -= float(lower_m)
        robot.move_to(down, max_time_s=2.0, linear=True, speed_m_s=0.15)
        T = robot.T_world_grasp()
    robot.open_gripper(GRIPPER_MAX_WIDTH_M, max_time_s=0.5)
    for _ in range(robot.steps_for(0.25)):
        p.stepSimulation(physicsClientId=scene.world.client)
    up = np.array(T)
    up[2, 3] += 0.10
    robot.move_to(up, max_time_s=1.5, linear=True, speed_m_s=0.2)
    robot.move_joints(READY_JOINTS, max_time_s=3.0, speed_rad_s=1.5)
    robot.move_joints(HOME_JOINTS, max_time_s=3.0, speed_rad_s=1.5)
