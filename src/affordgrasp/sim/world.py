"""The simulated world: one PyBullet DIRECT client with a table, the Panda and the camera.

Layout (world frame, metres, z up): the table top is at ``table_z``; the robot
base stands on the table at ``robot_base_xy`` facing +y; the workspace (where
objects are placed) is the rectangle ``workspace_xy`` in front of it; the
camera stands on the far side of the table, off to one side, looking down at
the workspace centre at ~50 degrees. Library code never touches PyBullet's
default client: every call passes ``physicsClientId``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from ..errors import ConfigError
from .camera import SimCamera
from .robot import PandaRobot
from .sensor import SENSORS

TABLE_Z = 0.625


@dataclass
class WorldConfig:
    """Simulation settings.

    time_step_s: physics step (seconds). gravity: world z gravity (m/s^2).
    solver_iterations: constraint solver iterations per step.
    solver_residual_threshold: the solver stops iterating early once its least-squares residual
        (sum of squared impulse changes, (N s)^2) is below this (Bullet's default, 1e-7).
    image_width, image_height: rendered image size (pixels).
    hfov_deg: camera horizontal field of view (degrees).
    sensor: depth-sensor profile applied to every rendered depth image, a name of
        :data:`~affordgrasp.sim.sensor.PROFILES`: ``clean`` (default: the perfect rendered depth)
        or ``realsense`` (D435-like holes, edge ramps, range-dependent noise, 1 mm steps).
    depth_noise: legacy switch: ``True`` selects ``sensor="realsense"`` (kept for old configs).
    shadows: render cast shadows (nicer pictures, ~2x slower rendering).
    table_z: table top height (metres).
    workspace_xy: ((x_min, x_max), (y_min, y_max)) object region on the table (metres).
    camera_eye, camera_target: camera optical centre and look-at point (metres, world).
    settle_max_steps: step limit when settling a scene.
    settle_lin_speed_m_s, settle_ang_speed_rad_s: "at rest" thresholds.
    settle_solver_iterations: solver iterations while settling a scene (restored afterwards).
    """

    time_step_s: float = 1.0 / 240.0
    gravity: float = -9.81
    solver_iterations: int = 50
    solver_residual_threshold: float = 1e-7
    image_width: int = 640
    image_height: int = 480
    hfov_deg: float = 70.0
    sensor: str = "clean"
    depth_noise: bool = False
    table_z: float = TABLE_Z
    workspace_xy: tuple = ((0.30, 0.82), (-0.18, 0.18))
    camera_eye: tuple = (1.08, 0.08, TABLE_Z + 0.6)
    camera_target: tuple = (0.56, 0.04, TABLE_Z)
    shadows: bool = False
    settle_max_steps: int = 1200
    settle_solver_iterations: int = 10
    settle_lin_speed_m_s: float = 0.01
    settle_ang_speed_rad_s: float = 0.1
    robot_base_xy: tuple = (0.56, -0.52)
    robot_base_yaw: float = float(np.pi / 2)
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0 < self.time_step_s <= 0.05:
            raise ConfigError(f"WorldConfig.time_step_s must be in (0, 0.05] seconds, got {self.time_step_s}")
        for name in ("image_width", "image_height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or not 16 <= v <= 4096:
                raise ConfigError(f"WorldConfig.{name} must be an integer in [16, 4096] pixels, got {v!r}")
        if int(self.solver_iterations) < 1:
            raise ConfigError("WorldConfig.solver_iterations must be >= 1")
        if not self.solver_residual_threshold >= 0:
            raise ConfigError("WorldConfig.solver_residual_threshold must be >= 0")
        if int(self.settle_max_steps) < 1:
            raise ConfigError("WorldConfig.settle_max_steps must be >= 1")
        (x0, x1), (y0, y1) = self.workspace_xy
        if not (x0 < x1 and y0 < y1):
            raise ConfigError("WorldConfig.workspace_xy must be ((x_min, x_max), (y_min, y_max))")
        if self.depth_noise and self.sensor == "clean":
            self.sensor = "realsense"
        if self.sensor not in SENSORS:
            raise ConfigError(f"WorldConfig.sensor: unknown sensor {self.sensor!r}; choose one of: "
                              f"{', '.join(SENSORS)}")


class World:
    """One PyBullet DIRECT client holding a table, a Panda and an RGB-D camera.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, config: WorldConfig | None = None):
        self.config = config or WorldConfig()
        c = self.config
        self.client: int = p.connect(p.DIRECT)
        self._closed = False
        try:
            p.resetSimulation(physicsClientId=self.client)
            p.setPhysicsEngineParameter(fixedTimeStep=c.time_step_s, numSolverIterations=int(c.solver_iterations),
                                        solverResidualThreshold=float(c.solver_residual_threshold),
                                        deterministicOverlappingPairs=1, physicsClientId=self.client)
            p.setGravity(0.0, 0.0, c.gravity, physicsClientId=self.client)
            self.table_z: float = float(c.table_z)
            self.wall_id, self.table_id = self._build_table()
            self.robot = PandaRobot(self.client, base_position=(c.robot_base_xy[0], c.robot_base_xy[1], self.table_z),
                                    base_yaw=c.robot_base_yaw, time_step_s=c.time_step_s)
            # The fixed base stands on the table: no need to compute that contact every step.
            for link in (-1, 0):
                p.setCollisionFilterPair(self.robot.body_id, self.table_id, link, -1, 0, physicsClientId=self.client)
            self.camera = SimCamera(c.camera_eye, c.camera_target, c.image_width, c.image_height,
                                    hfov_deg=c.hfov_deg, sensor=c.sensor, shadows=c.shadows)
        except Exception:
            self.close()
            raise
        self.steps_taken = 0

    def _build_table(self) -> tuple[int, int]:
        """A large table top (a box) filling the camera view."""
        cid = self.client
        half = [1.3, 1.3, 0.025]
        tcol = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        tvis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.74, 0.6, 0.45, 1], physicsClientId=cid)
        table = p.createMultiBody(0, tcol, tvis, basePosition=[0.3, 0.0, self.table_z - half[2]],
                                  physicsClientId=cid)
        p.changeDynamics(table, -1, lateralFriction=0.8, physicsClientId=cid)
        return -1, table

    @property
    def workspace_xy(self):
        return self.config.workspace_xy

    @property
    def workspace_center(self) -> np.ndarray:
        (x0, x1), (y0, y1) = self.config.workspace_xy
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, self.table_z])

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``time_step_s``."""
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=self.client)
        self.steps_taken += int(n)

    def render(self, rng: np.random.Generator | None = None):
        """Render the camera (see :meth:`SimCamera.render`); does not move the robot."""
        return self.camera.render(self.client, rng)

    def close(self) -> None:
        if not self._closed:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self._closed = True

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:  # noqa: BLE001 - a finaliser must never raise (the interpreter may be shutting down)
            pass
