"""Execute one grasp on the simulated Panda and judge it (docs/PROTOCOL.md, section 4).

Sequence: open the hand (to the grasp width plus a margin, or fully), move
above the pre-grasp (10 cm back along the approach), descend to the
pre-grasp, approach in a straight line, close the fingers by force, lift
15 cm straight up, hold 2 s while sampling the finger contacts. No constraint
ever attaches the object: only friction holds it.

Failure words: ``unreachable`` (IK fails for the pre-grasp or the grasp),
``collision`` (the hand pushed the target or another object more than
``moved_tol_m`` before closing, or touched the table, or was blocked on the
approach), then the verdict of :func:`affordgrasp.sim.success.judge`
(``wrong_object``, ``wrong_part``, ``slipped``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as p

from ..errors import InputError
from ..failures import Failure
from ..types import GRIPPER_MAX_WIDTH_M, Outcome, transform_points
from .robot import READY_JOINTS
from .success import LIFT_MIN_M, OTHERS_MAX_M, body_positions, judge, sample_hold


@dataclass
class ExecConfig:
    """Execution settings (metres, seconds, newtons). Every step budget is a duration in seconds of
    simulated time, turned into steps with the world's ``time_step_s``.

    pregrasp_m: pre-grasp distance back along the approach. transit_height_m: height above the
    table of the waypoint above the pre-grasp. lift_m: lift height. hold_s: hold duration.
    hold_samples: contact checks during the hold. force_n: finger closing force each (Panda: 70 N
    continuous). open_margin_m: opening beyond the grasp width on each side (full opening when the
    width is unknown). approach_speed_m_s / lift_speed_m_s / descent_speed_m_s: Cartesian speeds of
    the approach, the lift and the straight descent from above the pre-grasp to it.
    joint_speed_rad_s: joint-space transit speed (largest joint). moved_tol_m: an object pushed
    farther than this before closing is a collision. reach_tol_m: the grasp pose must be reached
    within this. settle_s: time after closing before lifting. transit_max_s: time limit of each
    joint-space transit move. descent_max_s: time limit of the descent to the pre-grasp.
    motion_extra_s: time allowed beyond the planned duration of the approach and of the lift for
    the arm to converge. open_max_s / close_max_s: time limits to open / close the fingers.
    via_ready: pass through the robot's ready pose (elbow up above the workspace) before the transit.
    sleep_resting: objects at rest when the execution starts are put to sleep (Bullet's own
    deactivation: a sleeping body is not simulated until an awake body - the arm, or an object it
    moved - comes within its bounding box, then it wakes with its physics unchanged; it falls asleep
    again only after 2 s at rest). The success test is unchanged: nothing is frozen that the robot
    touches, and nothing attaches the object. The objects at rest are put to sleep again before the
    approach and before the hold. transit_solver_iterations: solver iterations while the hand
    moves in free space (up to the pre-grasp; None = ``solver_iterations``). solver_iterations,
    solver_residual_threshold: the constraint solver's settings during the execution (None = the
    world's; restored afterwards; the solver stops early once its residual, (N s)^2, is below the
    threshold). time_step_s: the physics step during the execution (None = the world's
    ``time_step_s``; restored afterwards). The defaults are the ``fast`` profile
    (:data:`EXEC_PROFILES`).
    """

    pregrasp_m: float = 0.10
    transit_height_m: float = 0.25
    lift_m: float = 0.15
    hold_s: float = 2.0
    hold_samples: int = 5
    force_n: float = 40.0
    open_margin_m: float = 0.012
    approach_speed_m_s: float = 0.15
    lift_speed_m_s: float = 0.15
    descent_speed_m_s: float = 0.3
    joint_speed_rad_s: float = 1.5
    moved_tol_m: float = 0.02
    reach_tol_m: float = 0.015
    settle_s: float = 0.25
    transit_max_s: float = 2.5
    descent_max_s: float = 1.0
    motion_extra_s: float = 0.5
    open_max_s: float = 0.5
    close_max_s: float = 1.0
    via_ready: bool = True
    sleep_resting: bool = True
    transit_solver_iterations: int | None = None
    solver_iterations: int | None = None
    solver_residual_threshold: float | None = 1e-4
    time_step_s: float | None = None
    lift_min_m: float = LIFT_MIN_M
    others_max_m: float = OTHERS_MAX_M

    def __post_init__(self) -> None:
        if self.force_n <= 0 or self.hold_s < 0 or self.lift_m <= 0 or int(self.hold_samples) < 1:
            raise InputError("ExecConfig: force_n and lift_m must be > 0, hold_s >= 0, hold_samples >= 1")
        for name in ("approach_speed_m_s", "lift_speed_m_s", "descent_speed_m_s", "joint_speed_rad_s",
                     "transit_max_s", "descent_max_s", "close_max_s", "open_max_s"):
            if not getattr(self, name) > 0:
                raise InputError(f"ExecConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("settle_s", "motion_extra_s"):
            if not getattr(self, name) >= 0:
                raise InputError(f"ExecConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("transit_solver_iterations", "solver_iterations"):
            if getattr(self, name) is not None and int(getattr(self, name)) < 1:
                raise InputError(f"ExecConfig.{name} must be >= 1 or None")
        if self.time_step_s is not None and not 0 < self.time_step_s <= 0.05:
            raise InputError(f"ExecConfig.time_step_s must be in (0, 0.05] seconds or None, got {self.time_step_s!r}")
        if self.solver_residual_threshold is not None and not self.solver_residual_threshold >= 0:
            raise InputError("ExecConfig.solver_residual_threshold must be >= 0 or None")

    @classmethod
    def named(cls, name: str, **overrides) -> ExecConfig:
        """The execution profile ``name`` (a key of :data:`EXEC_PROFILES`), with ``overrides``."""
        if name not in EXEC_PROFILES:
            raise InputError(f"unknown execution profile {name!r}; choose one of: {', '.join(EXEC_PROFILES)}")
        return cls(**{**EXEC_PROFILES[name], **overrides})


#: Named execution profiles (ExecConfig field overrides of the defaults). ``fast`` (the default):
#: objects at rest sleep until the arm comes near them, and the solver stops iterating once its
#: residual is under 1e-4 (at most the world's 50 iterations); same motions, same 240 Hz step, same
#: 2 s hold, same success test. ``legacy``: the execution before the speed work (every object
#: simulated at every step, 50 solver iterations run to the end). ``fast20``: ``fast`` with the
#: solver capped at 20 iterations (residual 1e-5): faster again, but marginal friction grips slip
#: more often. On 276 executed benchmark episodes (seeds 0-4, sensor clean, the same grasps) the
#: outcome equalled ``legacy``'s in 274 with ``fast`` (successes 204 -> 204) and 270 with ``fast20``
#: (204 -> 202); see scripts/exec_equivalence.py.
EXEC_PROFILES: dict[str, dict] = {
    "fast": {},
    "legacy": {"sleep_resting": False, "solver_residual_threshold": None, "solver_iterations": None},
    "fast20": {"solver_residual_threshold": 1e-5, "solver_iterations": 20},
}


def _sleep_resting(client: int, bodies, lin_m_s: float, ang_rad_s: float) -> list[int]:
    """Put to sleep the bodies slower than ``lin_m_s`` and ``ang_rad_s``; returns them. They may
    sleep again (after Bullet's 2 s at rest) once below the same speeds."""
    asleep = []
    thr = float(lin_m_s) ** 2 + float(ang_rad_s) ** 2  # Bullet's multibody test: |v|^2 + |w|^2
    for b in bodies:
        v, w = p.getBaseVelocity(int(b), physicsClientId=client)
        if np.linalg.norm(v) <= lin_m_s and np.linalg.norm(w) <= ang_rad_s:
            p.changeDynamics(int(b), -1, sleepThreshold=thr, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
                             physicsClientId=client)
            p.changeDynamics(int(b), -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=client)
            asleep.append(int(b))
    return asleep


def _translate(T: np.ndarray, d_world: np.ndarray) -> np.ndarray:
    out = np.array(T, dtype=float)
    out[:3, 3] += d_world
    return out


def _touching(client: int, a: int, b: int, min_force_n: float = 1.0) -> bool:
    """Bodies a and b press on each other (a contact with a normal force above ``min_force_n``)."""
    return any(c[9] > min_force_n for c in p.getContactPoints(bodyA=a, bodyB=b, physicsClientId=client))


#: arm links checked against the observed cloud (panda_link3 to panda_link6: the upper arm, elbow
#: and forearm; the wrist and hand sit next to the target by design)
ARM_CHECK_LINKS = (2, 3, 4, 5)


_LINK_HULLS: dict[tuple[str, int], np.ndarray | None] = {}


def _link_hull(client: int, body: int, link: int) -> np.ndarray | None:
    """(F, 4) outward facet planes [n, d] (n.x + d <= 0 inside) of a link's collision shape, in the
    link's centre-of-mass frame (the frame ``getLinkState`` reports first); None without a mesh.
    PyBullet collides with the convex hull of a mesh, so the hull is the shape it uses."""
    from scipy.spatial import ConvexHull

    shapes = p.getCollisionShapeData(body, link, physicsClientId=client)
    key = (repr([(sh[2], sh[3], sh[4], tuple(sh[5]), tuple(sh[6])) for sh in shapes]), link)
    if key in _LINK_HULLS:
        return _LINK_HULLS[key]
    planes = None
    pts = []
    for sh in shapes:
        if sh[2] != p.GEOM_MESH:
            continue
        fname = sh[4].decode() if isinstance(sh[4], bytes) else str(sh[4])
        try:
            import trimesh

            v = np.asarray(trimesh.load(fname, force="mesh").vertices, float) * np.asarray(sh[3], float)
        except Exception:  # noqa: BLE001 - an unreadable mesh: no hull, the link is not checked
            continue
        R = np.asarray(p.getMatrixFromQuaternion(sh[6]), float).reshape(3, 3)
        pts.append(v @ R.T + np.asarray(sh[5], float))
    if pts:
        planes = ConvexHull(np.concatenate(pts)).equations
    _LINK_HULLS[key] = planes
    return planes


def observed_obstacles(observation, table_z: float, above_m: float = 0.015, voxel_m: float = 0.01) -> np.ndarray:
    """World points of ``observation`` higher than ``table_z + above_m``, one per ``voxel_m`` cell."""
    from ..cloud import above_table

    T = getattr(observation, "T_world_camera", None)
    if T is None:
        return np.zeros((0, 3))
    return above_table(transform_points(T, observation.points_cam()), table_z, above_m, voxel_m)


def _obstacle_array(world, observation, obstacles_world) -> np.ndarray | None:
    """The finite obstacle points (N, 3, world frame) of :func:`make_reachable`: ``obstacles_world``,
    else the observation's points above the table; None when there are none."""
    obst = None
    if obstacles_world is None and observation is not None:
        obstacles_world = observed_obstacles(observation, world.table_z)
    if obstacles_world is not None:
        obst = np.asarray(obstacles_world, dtype=float).reshape(-1, 3)
        obst = obst[np.all(np.isfinite(obst), axis=1)]
        if len(obst) == 0:
            obst = None
    return obst


class _ArmClearance:
    """The clearance test of :func:`make_reachable`, called with joint angles ``q``: the arm clear
    of the table, and ``check_links`` (+ the call's ``extra_links``) clear of the observed
    obstacles. Link collision hulls are looked up once per instance; the arm's joint state is
    restored after each test."""

    def __init__(self, robot, client: int, table_id: int | None, obst: np.ndarray | None,
                 table_margin_m: float, obstacle_margin_m: float, check_links: tuple[int, ...]):
        self.robot, self.client, self.table_id, self.obst = robot, client, table_id, obst
        self.table_margin_m, self.obstacle_margin_m, self.check_links = table_margin_m, obstacle_margin_m, check_links
        self.arm = tuple(robot.arm_joints)
        self.hulls: dict[int, np.ndarray | None] = {}  # link -> facet planes, looked up once per callback
        self.zero_dq = [[0.0]] * len(self.arm)
        # the obstacles' x, y and z, each contiguous (the box test of a link compares them)
        self.obst_xyz = () if obst is None else tuple(np.ascontiguousarray(obst[:, i]) for i in range(3))
        # the obstacles' bounding box: a link box clear of it is clear of every point
        self.obst_lo = None if obst is None else obst.min(axis=0).tolist()
        self.obst_hi = None if obst is None else obst.max(axis=0).tolist()

    def __call__(self, q: np.ndarray, extra_links: tuple[int, ...] = ()) -> bool:
        """At joint angles ``q``: arm clear of the table, and ``check_links`` + ``extra_links``
        clear of the observed obstacles."""
        robot, client, arm = self.robot, self.client, self.arm
        if self.table_id is None and self.obst is None:
            return True
        saved = [[s[0]] for s in p.getJointStates(robot.body_id, arm, physicsClientId=client)]
        try:
            p.resetJointStatesMultiDof(robot.body_id, arm, targetValues=[[float(v)] for v in q],
                                       targetVelocities=self.zero_dq, physicsClientId=client)
            if self.table_id is not None and self._near_table():
                return False
            if self.obst is not None:
                for link in tuple(self.check_links) + tuple(extra_links):
                    if self._link_hits_obstacles(link):
                        return False
            return True
        finally:
            p.resetJointStatesMultiDof(robot.body_id, arm, targetValues=saved, targetVelocities=self.zero_dq,
                                       physicsClientId=client)

    def _near_table(self) -> bool:
        """True when an arm link 2-7 is within ``table_margin_m`` of the table (in the current state)."""
        robot = self.robot
        pts = p.getClosestPoints(robot.body_id, self.table_id, self.table_margin_m, physicsClientId=self.client)
        # arm links 2-7 only: links 0-1 stand on the table; the hand and fingers are the
        # generator's business (they may come close to the table for flat objects)
        return any(2 <= c[3] < robot.hand_link for c in pts)

    def _link_hits_obstacles(self, link: int) -> bool:
        """True when an obstacle point lies within ``obstacle_margin_m`` of ``link``'s collision hull
        (or near its box, for a link without a hull) in the current state."""
        robot, client, obst, margin = self.robot, self.client, self.obst, self.obstacle_margin_m
        lo, hi = p.getAABB(robot.body_id, link, physicsClientId=client)
        if any(b + margin < c0 or a - margin > c1 for a, b, c0, c1 in zip(lo, hi, self.obst_lo, self.obst_hi)):
            return False  # the grown link box misses the obstacles' bounding box: no point is inside it
        inside = None
        for c, a, b in zip(self.obst_xyz, lo, hi):
            in_c = (c >= a - margin) & (c <= b + margin)
            inside = in_c if inside is None else inside & in_c
        near = obst[inside]
        if len(near) == 0:
            return False
        if link not in self.hulls:
            self.hulls[link] = _link_hull(client, robot.body_id, link)
        planes = self.hulls[link]
        if planes is None:
            return True  # no shape to test against: its box is all we know
        st = p.getLinkState(robot.body_id, link, computeForwardKinematics=True,
                            physicsClientId=client)
        R = np.asarray(p.getMatrixFromQuaternion(st[1]), float).reshape(3, 3)
        local = (near - np.asarray(st[0], float)) @ R
        # within the margin of every facet plane: inside the hull grown by the margin
        return bool(np.any(np.max(local @ planes[:, :3].T + planes[:, 3], axis=1) < margin))


def make_reachable(scene, T_world_camera: np.ndarray, pregrasp_m: float = 0.10,
                   table_margin_m: float = 0.003, observation=None, obstacles_world: np.ndarray | None = None,
                   obstacle_margin_m: float = 0.01, check_links: tuple[int, ...] = ARM_CHECK_LINKS,
                   transit_height_m: float = ExecConfig.transit_height_m) -> Callable[[np.ndarray], bool]:
    """A ``reachable(T_camera_grasp) -> bool`` callback for :class:`GraspContext.extra`.

    True when IK solves both the grasp and its pre-grasp (``pregrasp_m`` back
    along the approach) and, at both solutions, no arm or hand link comes
    within ``table_margin_m`` of the table (the hand itself is checked by the
    generator's box model) and, with ``obstacles_world`` (the observed cloud
    above the table, world frame), no point lies within ``obstacle_margin_m``
    of the collision hull of the arm links ``check_links`` (a tall neighbour in the
    forearm's way), nor of the hand and fingers at the pre-grasp and
    at the top of the vertical descent to it (``transit_height_m`` above the table,
    as :func:`execute_grasp` moves). Only the robot's own model and the camera's points are
    used, never the simulator's objects. ``observation`` (with ``T_world_camera``) gives
    ``obstacles_world`` as its points more than 1.5 cm above the table, on a 1 cm grid.
    The simulation state is restored.
    """
    world = scene.world
    robot = world.robot
    client = world.client
    table_id = getattr(world, "table_id", None)
    T_wc = np.asarray(T_world_camera, dtype=float)
    obst = _obstacle_array(world, observation, obstacles_world)
    hand_links = (robot.hand_link,) + tuple(robot.finger_links)
    clear = _ArmClearance(robot, client, table_id, obst, table_margin_m, obstacle_margin_m, check_links)

    def reachable(T_camera_grasp: np.ndarray) -> bool:
        T_w = T_wc @ np.asarray(T_camera_grasp, dtype=float)
        q = robot.solve_ik(T_w)
        if q is None or not clear(q):
            return False
        T_pre = np.array(T_w)
        T_pre[:3, 3] -= pregrasp_m * T_w[:3, 2] / np.linalg.norm(T_w[:3, 2])
        q_pre = robot.solve_ik(T_pre, seed=q)
        if q_pre is None:
            return False
        if obst is None:
            return clear(q_pre)
        # the hand itself at the pre-grasp and at the top of the straight descent to it (the way
        # execute_grasp comes in): nothing observed may be near it there
        if not clear(q_pre, hand_links):
            return False
        T_above = np.array(T_pre)
        T_above[2, 3] = max(T_pre[2, 3], world.table_z + transit_height_m)
        if T_above[2, 3] <= T_pre[2, 3] + 1e-6:
            return True
        q_above = robot.solve_ik(T_above, seed=q_pre)
        return q_above is None or clear(q_above, hand_links)

    return reachable


def execute_grasp(scene, T_world_grasp: np.ndarray, width_m: float | None = None,
                  config: ExecConfig | str | None = None, on_frame: Callable[[], None] | None = None) -> Outcome:
    """Run the grasp ``T_world_grasp`` (4x4, our gripper convention) in ``scene``.

    width_m: expected object width between the fingers (metres), or None to
    open fully. config: an :class:`ExecConfig` or the name of one of
    :data:`EXEC_PROFILES`. on_frame: optional callback called at phase ends and
    during the hold (e.g. to record frames). Returns an :class:`Outcome`;
    ``details`` holds the phase reached, displacements and ``held_object``
    (the category the fingers hold at the end, or None).
    """
    cfg = ExecConfig.named(config) if isinstance(config, str) else (config or ExecConfig())
    T = np.asarray(T_world_grasp, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError("execute_grasp: T_world_grasp must be a finite 4x4 matrix")
    world = scene.world
    wc = world.config
    iters = int(wc.solver_iterations if cfg.solver_iterations is None else cfg.solver_iterations)
    resid = float(wc.solver_residual_threshold if cfg.solver_residual_threshold is None
                  else cfg.solver_residual_threshold)
    dt = float(wc.time_step_s if cfg.time_step_s is None else cfg.time_step_s)
    base = (int(wc.solver_iterations), float(wc.solver_residual_threshold), float(wc.time_step_s))
    changed = (iters, resid, dt) != base
    robot_dt = world.robot.time_step_s
    if changed:
        p.setPhysicsEngineParameter(numSolverIterations=iters, solverResidualThreshold=resid, fixedTimeStep=dt,
                                    physicsClientId=world.client)
        world.robot.time_step_s = dt
    try:
        return _execute(scene, T, width_m, cfg, on_frame, iters)
    finally:
        if changed:
            p.setPhysicsEngineParameter(numSolverIterations=base[0], solverResidualThreshold=base[1],
                                        fixedTimeStep=base[2], physicsClientId=world.client)
            world.robot.time_step_s = robot_dt


class _Execution:
    """What one grasp execution carries through its phases: the scene's bodies (target, others,
    table), the target's task-part links, the finger links, the ``details`` being filled, and the
    objects' positions at the start (for the displacement checks and the judge)."""

    def __init__(self, scene, cfg: ExecConfig, on_frame: Callable[[], None] | None, iters: int):
        world = scene.world
        self.scene, self.cfg, self.on_frame, self.iters = scene, cfg, on_frame, iters
        self.world = world
        self.robot = world.robot
        self.client = world.client
        self.target = scene.target
        self.tid = self.target.body_id
        self.others = [o.body_id for o in scene.objects if o.body_id != self.tid]
        self.all_ids = [self.tid, *self.others]
        self.table_id = getattr(world, "table_id", None)
        self.part_links = self.target.parts.get(self.target.task_part, [])
        self.fingers = tuple(int(f) for f in self.robot.finger_links)
        self.details: dict = {"phase": "start"}
        self.pos0 = body_positions(self.client, self.all_ids)
        self.z0 = {b: float(v[2]) for b, v in self.pos0.items()}

    def frame(self) -> None:
        """Call ``on_frame`` (when given)."""
        if self.on_frame is not None:
            self.on_frame()

    def moved(self) -> dict[int, float]:
        """How far each object has moved since the start (metres, by body id)."""
        now = body_positions(self.client, self.all_ids)
        return {b: float(np.linalg.norm(now[b] - self.pos0[b])) for b in self.all_ids}

    def fail(self, reason: str, **info) -> Outcome:
        """The failed Outcome for ``reason``, ``info`` added to the details (nothing held)."""
        self.details.update(info)
        self.details["held_object"] = None
        return Outcome(False, failure=reason, details=self.details)

    def rest(self) -> None:
        """Put the objects at rest to sleep (``sleep_resting``)."""
        if self.cfg.sleep_resting:
            wc = self.world.config
            _sleep_resting(self.client, self.all_ids, wc.settle_lin_speed_m_s, wc.settle_ang_speed_rad_s)


def _transit(run: _Execution, T_pre: np.ndarray, q_pre, q_above) -> Outcome | None:
    """Joint-space transit (via the ready pose) to above the pre-grasp and straight down to it, or
    straight to it when there is no IK above it; the collision Outcome when an object moved too
    far, else None."""
    cfg, robot, client = run.cfg, run.robot, run.client
    run.details["phase"] = "transit"
    if cfg.transit_solver_iterations is not None:
        p.setPhysicsEngineParameter(numSolverIterations=int(cfg.transit_solver_iterations), physicsClientId=client)
    try:
        # via the ready pose (elbow up, hand down above the workspace) so that the arm does not sweep
        # low through the scene on its way from the parked pose
        if cfg.via_ready:
            robot.move_joints(READY_JOINTS, max_time_s=cfg.transit_max_s, speed_rad_s=cfg.joint_speed_rad_s)
        if q_above is not None:
            robot.move_joints(q_above, max_time_s=cfg.transit_max_s, speed_rad_s=cfg.joint_speed_rad_s)
            robot.move_to(T_pre, max_time_s=cfg.descent_max_s, linear=True, speed_m_s=cfg.descent_speed_m_s)
        else:
            robot.move_joints(q_pre, max_time_s=cfg.transit_max_s, speed_rad_s=cfg.joint_speed_rad_s)
    finally:
        if cfg.transit_solver_iterations is not None:
            p.setPhysicsEngineParameter(numSolverIterations=run.iters, physicsClientId=client)
    run.frame()
    disp = run.moved()
    if max(disp.values()) > cfg.moved_tol_m:
        return run.fail(Failure.COLLISION, phase="transit",
                        moved_m={int(b): round(v, 4) for b, v in disp.items() if v > 0.005})
    return None


def _approach(run: _Execution, T: np.ndarray) -> Outcome | None:
    """Straight-line approach from the pre-grasp to the grasp; the collision Outcome when an object
    moved too far, the hand touched the table or was blocked short of the grasp, else None."""
    cfg, robot = run.cfg, run.robot
    run.details["phase"] = "approach"
    run.rest()
    ok = robot.move_to(T, max_time_s=cfg.pregrasp_m / cfg.approach_speed_m_s + cfg.motion_extra_s, linear=True,
                       speed_m_s=cfg.approach_speed_m_s, pos_tol_m=cfg.reach_tol_m)
    run.frame()
    disp = run.moved()
    err = float(np.linalg.norm(robot.T_world_grasp()[:3, 3] - T[:3, 3]))
    run.details["approach_error_m"] = round(err, 4)
    if max(disp.values()) > cfg.moved_tol_m:
        return run.fail(Failure.COLLISION, phase="approach",
                        moved_m={int(b): round(v, 4) for b, v in disp.items() if v > 0.005})
    if run.table_id is not None and _touching(run.client, robot.body_id, run.table_id):
        return run.fail(Failure.COLLISION, phase="approach", touched="table")
    if not ok and err > cfg.reach_tol_m:
        return run.fail(Failure.COLLISION, phase="approach", blocked=True)
    return None


def _close_and_lift(run: _Execution) -> None:
    """Close the fingers by force, let the contacts settle, then lift straight up keeping the
    orientation."""
    cfg, robot, details = run.cfg, run.robot, run.details
    # close by force, let the contacts settle
    details["phase"] = "close"
    details["closed_width_m"] = round(robot.close_gripper(cfg.force_n, max_time_s=cfg.close_max_s), 4)
    if cfg.settle_s > 0:
        for _ in range(robot.steps_for(cfg.settle_s)):
            p.stepSimulation(physicsClientId=run.client)
    run.frame()
    # lift straight up, keeping the orientation
    details["phase"] = "lift"
    T_lift = _translate(robot.T_world_grasp(), np.array([0.0, 0.0, cfg.lift_m]))
    robot.move_to(T_lift, max_time_s=cfg.lift_m / cfg.lift_speed_m_s + cfg.motion_extra_s, linear=True,
                  speed_m_s=cfg.lift_speed_m_s)
    run.frame()


def _hold_and_judge(run: _Execution) -> Outcome:
    """Hold, sampling the finger contacts at evenly spaced instants (the last at the end), judge
    the grasp, and name the object the fingers hold at the end (``held_object``)."""
    cfg, robot, client, tid, others, fingers = run.cfg, run.robot, run.client, run.tid, run.others, run.fingers
    run.details["phase"] = "hold"
    run.rest()
    n_hold = round(cfg.hold_s / robot.time_step_s)
    n_s = int(cfg.hold_samples)
    marks = {round(n_hold * (k + 1) / n_s) for k in range(n_s)}
    samples = []
    for step in range(1, n_hold + 1):
        p.stepSimulation(physicsClientId=client)
        if step in marks:
            samples.append(sample_hold(client, robot.body_id, fingers, tid, others, step * robot.time_step_s))
            run.frame()
    if not samples:
        samples.append(sample_hold(client, robot.body_id, fingers, tid, others, 0.0))
    outcome = judge(tid, run.part_links, others, run.z0, samples, fingers, cfg.lift_min_m, cfg.others_max_m,
                    run.details)
    last = samples[-1]
    held = None
    if all(last.finger_links_on_target.get(f) for f in fingers):
        held = run.target.category
    else:
        for o in run.scene.objects:
            if o.body_id != tid and all(o.body_id in last.finger_touches_other.get(f, ()) for f in fingers):
                held = o.category
                break
    outcome.details["held_object"] = held
    outcome.details["phase"] = "done"
    return outcome


def _execute(scene, T: np.ndarray, width_m: float | None, cfg: ExecConfig,
             on_frame: Callable[[], None] | None, iters: int) -> Outcome:
    """The phases of :func:`execute_grasp` (its physics settings already applied): IK of the grasp,
    the pre-grasp and the point above it, open, transit, approach, close, lift, hold, judge."""
    run = _Execution(scene, cfg, on_frame, iters)
    robot = run.robot
    approach = T[:3, 2] / np.linalg.norm(T[:3, 2])
    T_pre = _translate(T, -cfg.pregrasp_m * approach)
    T_above = np.array(T_pre)
    T_above[2, 3] = max(T_pre[2, 3], run.world.table_z + cfg.transit_height_m)
    q_grasp = robot.solve_ik(T)
    q_pre = robot.solve_ik(T_pre, seed=q_grasp) if q_grasp is not None else None
    if q_grasp is None or q_pre is None:
        return run.fail(Failure.UNREACHABLE, phase="ik", ik_grasp=q_grasp is not None, ik_pregrasp=q_pre is not None)
    q_above = robot.solve_ik(T_above, seed=q_pre)

    opening = GRIPPER_MAX_WIDTH_M if width_m is None or not np.isfinite(width_m) else \
        float(np.clip(width_m + 2 * cfg.open_margin_m, 0.0, GRIPPER_MAX_WIDTH_M))
    run.rest()
    robot.open_gripper(opening, max_time_s=cfg.open_max_s)
    # transit: joint-space to above the pre-grasp (or straight to it), then straight down to it
    failed = _transit(run, T_pre, q_pre, q_above)
    if failed is None:
        failed = _approach(run, T)
    if failed is not None:
        return failed
    _close_and_lift(run)
    return _hold_and_judge(run)
