"""The simulated Franka Panda (pybullet_data ``franka_panda/panda.urdf``).

Every pose in and out of this class is a gripper pose ``T_world_grasp`` in the
convention of :mod:`affordgrasp.types`: origin at the hand base, +z approach,
+x closing (the direction the fingers move along), fingertip centre
``GRIPPER_DEPTH_M`` along +z. The URDF's ``panda_hand`` link moves its fingers
along its own y axis and has its grasp target 0.105 m along z; the fixed
conversion is :data:`T_GRASP_HAND`.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pybullet_data

from ..types import (
    GRIPPER_DEPTH_M,
    GRIPPER_MAX_WIDTH_M,
    invert_transform,
    pose_to_transform,
    transform_to_pose,
)

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
GRASPTARGET_LINK = 11
#: Distance from panda_hand's frame to its grasp target (URDF), metres: PANDA_HAND_TO_TIP_M, written as
#: the sum it has always been (1.4e-17 m away from 0.105): the physics is chaotic enough that this
#: last bit changes a multi-action episode, and every measured run used this value (a test keeps
#: the two within 1e-12 m).
URDF_HAND_TO_TIP_M = GRIPPER_DEPTH_M + 0.0016

#: Pose of the URDF ``panda_hand`` frame in our gripper frame: hand y = our x
#: (closing), hand z = our z (approach), and the hand origin shifted so that
#: both conventions put the fingertip centre at the same point.
T_GRASP_HAND = np.array([
    [0.0, 1.0, 0.0, 0.0],
    [-1.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, GRIPPER_DEPTH_M - URDF_HAND_TO_TIP_M],
    [0.0, 0.0, 0.0, 1.0],
])
T_HAND_GRASP = invert_transform(T_GRASP_HAND)

#: Parked joint angles: arm folded up and turned away from the workspace
#: (and so out of the camera's view), gripper open.
HOME_JOINTS = np.array([np.pi / 2, -1.55, 0.0, -2.85, 0.0, 1.9, 0.785])
#: Rest pose for the IK null space: elbow up above the workspace, hand pointing down.
READY_JOINTS = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.95, 0.785])


class PandaRobot:
    """A fixed-base Panda on the table edge, under position control.

    Args:
        client: PyBullet physics client id.
        base_position: (3,) world position of the robot base (metres).
        base_yaw: yaw of the base about world z (radians); 0 = facing +x.
        arm_force_n: maximum joint force/torque for the arm motors (N m).
        finger_force_n: default finger force (N) for :meth:`open_gripper`.
        visual_meshes: load the URDF's visual meshes (True, the default). False skips them (loading
            takes ~30 ms instead of ~180 ms): the renderer then draws the arm from its collision
            hulls, which changes the pixels where the arm is seen (the parked arm is partly in the
            benchmark camera's view: ~40 depth pixels change at 640x480).
    """

    def __init__(self, client: int, base_position=(0.0, 0.0, 0.625), base_yaw: float = 0.0,
                 arm_force_n: float = 240.0, finger_force_n: float = 40.0, time_step_s: float = 1 / 240,
                 visual_meshes: bool = True):
        self.client = int(client)
        self.time_step_s = float(time_step_s)
        quat = p.getQuaternionFromEuler([0.0, 0.0, base_yaw])
        self.body_id = p.loadURDF(pybullet_data.getDataPath() + "/franka_panda/panda.urdf",
                                  basePosition=list(base_position), baseOrientation=quat,
                                  useFixedBase=True,
                                  flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
                                  | (0 if visual_meshes else p.URDF_IGNORE_VISUAL_SHAPES),
                                  physicsClientId=self.client)
        self.finger_links: tuple[int, int] = FINGER_JOINTS
        self.hand_link: int = HAND_LINK
        self.arm_joints = ARM_JOINTS
        self.arm_force_n = float(arm_force_n)
        self.finger_force_n = float(finger_force_n)
        info = [p.getJointInfo(self.body_id, j, physicsClientId=self.client) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.max_velocity = np.array([i[11] for i in info])
        for link in range(-1, p.getNumJoints(self.body_id, physicsClientId=self.client)):
            p.changeDynamics(self.body_id, link, linearDamping=0.0, angularDamping=0.0,
                             physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.changeDynamics(self.body_id, j, lateralFriction=1.0, spinningFriction=0.002,
                             frictionAnchor=True, physicsClientId=self.client)
        self._arm_target = HOME_JOINTS.copy()
        self._finger_target = GRIPPER_MAX_WIDTH_M / 2
        self._finger_force = self.finger_force_n
        #: optional callable run every ``step_hook_every`` simulation steps of a motion (e.g. to record
        #: the frames of an animation); it must not change the simulation
        self.step_hook = None
        self.step_hook_every = 40
        self._hook_steps = 0
        self.home()

    # ------------------------------------------------------------------ state
    def _step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=self.client)
            if self.step_hook is not None:
                self._hook_steps += 1
                if self._hook_steps % self.step_hook_every == 0:
                    self.step_hook()

    def joint_positions(self) -> np.ndarray:
        """(7,) current arm joint angles (radians)."""
        return np.array([s[0] for s in p.getJointStates(self.body_id, ARM_JOINTS, physicsClientId=self.client)])

    def _set_joints(self, q: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Teleport the arm joints to ``q`` (velocities 0 unless given), in one call."""
        dq = [[0.0]] * len(ARM_JOINTS) if velocities is None else [[float(v)] for v in velocities]
        p.resetJointStatesMultiDof(self.body_id, ARM_JOINTS, targetValues=[[float(v)] for v in q],
                                   targetVelocities=dq, physicsClientId=self.client)

    def _hold(self) -> None:
        """Send the current arm and finger targets to the motors."""
        p.setJointMotorControlArray(self.body_id, ARM_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=self._arm_target.tolist(),
                                    targetVelocities=[0.0] * 7,
                                    forces=[self.arm_force_n] * 4 + [self.arm_force_n / 4] * 3,
                                    positionGains=[0.3] * 7, velocityGains=[1.0] * 7,
                                    physicsClientId=self.client)
        p.setJointMotorControlArray(self.body_id, FINGER_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=[self._finger_target] * 2,
                                    forces=[self._finger_force] * 2, positionGains=[0.2] * 2,
                                    physicsClientId=self.client)

    def home(self) -> None:
        """Reset (teleport) the arm to the parked pose out of the camera view, gripper open."""
        self._set_joints(HOME_JOINTS)
        for j in FINGER_JOINTS:
            p.resetJointState(self.body_id, j, GRIPPER_MAX_WIDTH_M / 2, 0.0, physicsClientId=self.client)
        self._arm_target = HOME_JOINTS.copy()
        self._finger_target = GRIPPER_MAX_WIDTH_M / 2
        self._finger_force = self.finger_force_n
        self._hold()

    def reset_to(self, q: np.ndarray) -> None:
        """Teleport the arm to joint angles ``q`` (7,) and hold them."""
        q = np.asarray(q, dtype=float).reshape(7)
        self._set_joints(q)
        self._arm_target = q.copy()
        self._hold()

    def hand_pose(self) -> np.ndarray:
        """4x4 world pose of the URDF panda_hand frame."""
        s = p.getLinkState(self.body_id, HAND_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_to_transform(s[4], s[5])

    def T_world_grasp(self) -> np.ndarray:
        """Current gripper pose in our convention (4x4)."""
        return self.hand_pose() @ T_HAND_GRASP

    def fingertip_center(self) -> np.ndarray:
        """(3,) world point between the two fingers' pads (metres)."""
        a = p.getLinkState(self.body_id, FINGER_JOINTS[0], computeForwardKinematics=True, physicsClientId=self.client)
        b = p.getLinkState(self.body_id, FINGER_JOINTS[1], computeForwardKinematics=True, physicsClientId=self.client)
        return (np.asarray(a[4]) + np.asarray(b[4])) / 2

    # -------------------------------------------------------------------- IK
    def solve_ik(self, T_world_grasp: np.ndarray, pos_tol_m: float = 0.01, rot_tol_deg: float = 5.0,
                 seed: np.ndarray | None = None, iterations: int = 12) -> np.ndarray | None:
        """7 joint angles (radians) that put the gripper at ``T_world_grasp``.

        Iterated damped-least-squares IK (PyBullet) with the null space pulled
        towards an elbow-up rest pose. Returns None when the reached pose is
        farther than ``pos_tol_m`` / ``rot_tol_deg`` from the target or the
        solution leaves the joint limits. The simulation state is restored.
        """
        T = np.asarray(T_world_grasp, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            return None
        T_hand = T @ T_GRASP_HAND
        pos, quat = transform_to_pose(T_hand)
        saved = [(s[0], s[1]) for s in p.getJointStates(self.body_id, ARM_JOINTS, physicsClientId=self.client)]
        start = READY_JOINTS if seed is None else np.asarray(seed, dtype=float)
        self._set_joints(start)
        ranges = (self.upper - self.lower).tolist()
        best, best_err = None, (np.inf, np.inf)
        try:
            for _ in range(int(iterations)):
                q = p.calculateInverseKinematics(
                    self.body_id, HAND_LINK, pos, quat, lowerLimits=self.lower.tolist(),
                    upperLimits=self.upper.tolist(), jointRanges=ranges, restPoses=READY_JOINTS.tolist(),
                    maxNumIterations=100, residualThreshold=1e-5, physicsClientId=self.client)
                q = np.clip(np.asarray(q[:7]), self.lower, self.upper)
                self._set_joints(q)
                err = self._pose_error(T)
                if err[0] < best_err[0] - 1e-6 or (abs(err[0] - best_err[0]) < 1e-6 and err[1] < best_err[1]):
                    best, best_err = q.copy(), err
                if err[0] < 1e-3 and err[1] < 0.5:
                    break
        finally:
            self._set_joints([v for v, _ in saved], [dv for _, dv in saved])
            self._hold()
        if best is None or best_err[0] > pos_tol_m or best_err[1] > rot_tol_deg:
            return None
        return best

    def _pose_error(self, T_target: np.ndarray) -> tuple[float, float]:
        T = self.T_world_grasp()
        dp = float(np.linalg.norm(T[:3, 3] - T_target[:3, 3]))
        R = T[:3, :3].T @ T_target[:3, :3]
        ang = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))
        return dp, ang

    # ---------------------------------------------------------------- motion
    def steps_for(self, duration_s: float) -> int:
        """Number of simulation steps (>= 1) that last ``duration_s`` seconds at ``time_step_s``."""
        return max(1, int(round(float(duration_s) / self.time_step_s)))

    def move_joints(self, q_goal: np.ndarray, max_steps: int = 480, tol_rad: float = 0.01,
                    speed_rad_s: float = 1.5, max_time_s: float | None = None) -> bool:
        """Drive the arm to ``q_goal`` along a joint-space straight line, stepping the world.

        The motor targets advance at most ``speed_rad_s`` per second on the
        largest joint move; True when every joint is within ``tol_rad``.
        ``max_time_s`` (seconds of simulated time), when given, replaces ``max_steps``.
        """
        if max_time_s is not None:
            max_steps = self.steps_for(max_time_s)
        q_goal = np.clip(np.asarray(q_goal, dtype=float).reshape(7), self.lower, self.upper)
        q0 = self.joint_positions()
        n_interp = max(1, int(np.ceil(np.max(np.abs(q_goal - q0)) / (speed_rad_s * self.time_step_s))))
        n_interp = min(n_interp, max(1, int(0.75 * max_steps)))  # leave time to converge
        steps = 0
        for i in range(1, min(n_interp, max_steps) + 1):
            self._arm_target = q0 + (q_goal - q0) * (i / n_interp)
            self._hold()
            self._step()
            steps += 1
        self._arm_target = q_goal
        self._hold()
        while steps < max_steps:
            if np.max(np.abs(self.joint_positions() - q_goal)) < tol_rad:
                return True
            self._step()
            steps += 1
        return bool(np.max(np.abs(self.joint_positions() - q_goal)) < tol_rad)

    def move_to(self, T_world_grasp: np.ndarray, max_steps: int = 480, linear: bool = False,
                pos_tol_m: float = 0.01, speed_m_s: float = 0.25, max_time_s: float | None = None,
                joint_speed_rad_s: float = 1.5) -> bool:
        """Move the gripper to ``T_world_grasp`` (our convention) under position control.

        ``linear=False``: IK once, then a joint-space straight line.
        ``linear=True``: a Cartesian straight line (position interpolated,
        orientation slerped) at ``speed_m_s``, IK per waypoint seeded from the
        previous one - use it for approach and lift. Returns True when the
        gripper ends within ``pos_tol_m`` of the target; False when IK fails
        (nothing moves) or the target is not reached within ``max_steps``
        (or ``max_time_s`` seconds of simulated time, when given).
        ``joint_speed_rad_s``: joint speed of the ``linear=False`` motion.
        """
        if max_time_s is not None:
            max_steps = self.steps_for(max_time_s)
        T_goal = np.asarray(T_world_grasp, dtype=float)
        if not linear:
            q = self.solve_ik(T_goal, seed=self.joint_positions())
            if q is None:
                q = self.solve_ik(T_goal)
            if q is None:
                return False
            self.move_joints(q, max_steps=max_steps, speed_rad_s=joint_speed_rad_s)
        else:
            from scipy.spatial.transform import Rotation, Slerp

            T0 = self.T_world_grasp()
            dist = float(np.linalg.norm(T_goal[:3, 3] - T0[:3, 3]))
            n_way = int(np.clip(np.ceil(dist / 0.01), 2, 60))
            slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T_goal[:3, :3]])))
            qs = []
            seed = self.joint_positions()
            for s in np.linspace(0.0, 1.0, n_way + 1)[1:]:
                T = np.eye(4)
                T[:3, :3] = slerp([s]).as_matrix()[0]
                T[:3, 3] = T0[:3, 3] + s * (T_goal[:3, 3] - T0[:3, 3])
                q = self.solve_ik(T, seed=seed, iterations=3)
                if q is None:
                    return False
                qs.append(q)
                seed = q
            steps_total = max(len(qs), int(np.ceil(dist / (speed_m_s * self.time_step_s))))
            per_way = max(1, steps_total // len(qs))
            used = 0
            q_prev = self.joint_positions()
            for q in qs:
                for k in range(1, per_way + 1):
                    self._arm_target = q_prev + (q - q_prev) * (k / per_way)
                    self._hold()
                    self._step()
                    used += 1
                q_prev = q
            self._arm_target = qs[-1]
            self._hold()
            for _ in range(max(0, max_steps - used)):
                if np.max(np.abs(self.joint_positions() - qs[-1])) < 0.005:
                    break
                self._step()
        return bool(np.linalg.norm(self.T_world_grasp()[:3, 3] - T_goal[:3, 3]) < pos_tol_m)

    # --------------------------------------------------------------- gripper
    def gripper_width(self) -> float:
        """Current opening between the fingers (metres, 0..0.08)."""
        return float(sum(s[0] for s in p.getJointStates(self.body_id, FINGER_JOINTS, physicsClientId=self.client)))

    def open_gripper(self, width_m: float = GRIPPER_MAX_WIDTH_M, max_steps: int = 120,
                     max_time_s: float | None = None) -> None:
        """Open the fingers to ``width_m`` (metres), stepping until they get there (at most
        ``max_steps``, or ``max_time_s`` seconds of simulated time when given)."""
        if max_time_s is not None:
            max_steps = self.steps_for(max_time_s)
        width_m = float(np.clip(width_m, 0.0, GRIPPER_MAX_WIDTH_M))
        self._finger_target = width_m / 2
        self._finger_force = self.finger_force_n
        self._hold()
        for _ in range(int(max_steps)):
            if abs(self.gripper_width() - width_m) < 1e-3:
                break
            self._step()

    def close_gripper(self, force_n: float = 20.0, max_steps: int = 240, max_time_s: float | None = None,
                      still_s: float | None = None) -> float:
        """Close both fingers with at most ``force_n`` each, until they stop; returns the opening (m).

        Stops after ``max_steps`` (or ``max_time_s`` seconds of simulated time when given), or when
        the opening has not changed by 20 um for 10 steps (``still_s`` seconds when given).
        """
        if max_time_s is not None:
            max_steps = self.steps_for(max_time_s)
        still_steps = 10 if still_s is None else self.steps_for(still_s)
        self._finger_target = 0.0
        self._finger_force = float(force_n)
        self._hold()
        prev = self.gripper_width()
        still = 0
        for _ in range(int(max_steps)):
            self._step()
            w = self.gripper_width()
            still = still + 1 if abs(w - prev) < 2e-5 else 0
            prev = w
            if still >= still_steps or w < 5e-4:
                break
        return self.gripper_width()
