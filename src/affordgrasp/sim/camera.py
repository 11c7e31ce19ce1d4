"""Fixed eye-to-hand RGB-D camera rendered with PyBullet's tiny renderer.

The camera looks down at the workspace at an oblique angle. Its pose is kept
as ``T_world_camera`` in the OpenCV optical frame (x right, y down, z forward);
PyBullet's OpenGL camera (looking down -z, +y up) is converted once here.
Intrinsics follow from a horizontal field of view (default 70 degrees, close to
a RealSense L515 depth camera: ~70 x 55 degrees at 4:3) with square pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from ..errors import InputError
from ..types import CameraIntrinsics, Observation, invert_transform
from .sensor import SensorProfile, sensor_profile

#: OpenGL camera frame (x right, y up, z backward) -> OpenCV frame (x right, y down, z forward).
_T_GL_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class SimRender:
    """One rendered frame.

    rgb: (H, W, 3) uint8. depth_m: (H, W) float32 metric depth along the optical
    axis (metres). seg_body: (H, W) int32 PyBullet body id per pixel (-1 none).
    seg_link: (H, W) int32 link index per pixel (-1 = base link or none; check
    ``seg_body >= 0``).
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    seg_body: np.ndarray
    seg_link: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray

    def observation(self) -> Observation:
        """The frame as an :class:`~affordgrasp.types.Observation` (copies the arrays)."""
        return Observation(self.rgb.copy(), self.depth_m.copy(), self.intrinsics, self.T_world_camera.copy())

    def mask(self, body_id: int, links: list[int] | None = None) -> np.ndarray:
        """(H, W) bool: pixels of ``body_id`` (restricted to ``links`` when given)."""
        m = self.seg_body == int(body_id)
        if links is not None:
            m &= np.isin(self.seg_link, np.asarray(links, dtype=np.int32))
        return m


def decode_segmentation(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split PyBullet's ``OBJECT_AND_LINKINDEX`` buffer into (body, link) int32 arrays.

    ``body = seg & 0xFFFFFF`` and ``link = (seg >> 24) - 1`` where ``seg >= 0``;
    pixels with no object get body -1 and link -1.
    """
    seg = np.asarray(seg).astype(np.int64)
    hit = seg >= 0
    body = np.where(hit, seg & 0xFFFFFF, -1).astype(np.int32)
    link = np.where(hit, (seg >> 24) - 1, -1).astype(np.int32)
    return body, link


class SimCamera:
    """A pinhole RGB-D camera at a fixed pose.

    Args:
        eye_world: (3,) optical centre in the world frame (metres).
        target_world: (3,) point the optical axis passes through (metres).
        width, height: image size (pixels).
        hfov_deg: horizontal field of view (degrees); the vertical one follows
            from the aspect ratio (square pixels).
        near_m, far_m: clipping planes (metres).
        sensor: the depth-sensor model applied to every rendered depth image: a name of
            :data:`~affordgrasp.sim.sensor.PROFILES` (``clean`` = the perfect rendered depth,
            ``realsense`` = D435-like) or a :class:`~affordgrasp.sim.sensor.SensorProfile`.
        noise: legacy switch: ``True`` means ``sensor="realsense"`` (the old simple noise
            model is gone; ``realsense`` replaces it).
        shadows: render cast shadows (about twice the render time).
    """

    def __init__(self, eye_world, target_world, width: int = 640, height: int = 480,
                 hfov_deg: float = 70.0, near_m: float = 0.05, far_m: float = 3.0,
                 noise: bool = False, light_direction=(1.0, 0.3, 2.5), shadows: bool = False,
                 sensor: str | SensorProfile = "clean"):
        if int(width) <= 0 or int(height) <= 0:
            raise InputError(f"camera: image size must be positive, got {width}x{height}")
        if not 10.0 <= hfov_deg <= 150.0:
            raise InputError(f"camera: hfov_deg must be in [10, 150], got {hfov_deg}")
        self.width, self.height = int(width), int(height)
        self.near_m, self.far_m = float(near_m), float(far_m)
        self.sensor = sensor_profile("realsense" if noise and sensor == "clean" else sensor)
        self.noise = not self.sensor.ideal
        self.shadows = bool(shadows)
        self.light_direction = [float(v) for v in light_direction]
        self.eye_world = np.asarray(eye_world, dtype=float)
        self.target_world = np.asarray(target_world, dtype=float)
        aspect = self.width / self.height
        self.hfov_deg = float(hfov_deg)
        self.vfov_deg = float(np.degrees(2 * np.arctan(np.tan(np.radians(hfov_deg) / 2) / aspect)))
        forward = self.target_world - self.eye_world
        up = np.array([0.0, 0.0, 1.0])
        self._view = p.computeViewMatrix(self.eye_world.tolist(), self.target_world.tolist(), up.tolist())
        self._proj = p.computeProjectionMatrixFOV(self.vfov_deg, aspect, self.near_m, self.far_m)
        V = np.asarray(self._view, dtype=float).reshape(4, 4).T  # world -> GL camera
        P = np.asarray(self._proj, dtype=float).reshape(4, 4).T
        self.T_world_camera = invert_transform(V) @ _T_GL_CV
        fx = P[0, 0] * self.width / 2.0
        fy = P[1, 1] * self.height / 2.0
        # Pixel (u, v) integer indices sit at pixel centres: NDC x = (u + 0.5) / W * 2 - 1.
        self.intrinsics = CameraIntrinsics(self.width, self.height, float(fx), float(fy),
                                           self.width / 2.0 - 0.5, self.height / 2.0 - 0.5)
        if np.linalg.norm(forward) < 1e-6:
            raise InputError("camera: eye and target coincide")

    def render(self, client: int, rng: np.random.Generator | None = None) -> SimRender:
        """Render RGB, metric depth and segmentation with the tiny renderer.

        The camera's sensor model is applied to the depth; ``rng`` drives it (a fixed default
        generator when None, so renders stay deterministic). ``clean`` returns the renderer's
        depth untouched.
        """
        _, _, rgba, zbuf, seg = p.getCameraImage(
            self.width, self.height, viewMatrix=self._view, projectionMatrix=self._proj,
            renderer=p.ER_TINY_RENDERER, flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            lightDirection=self.light_direction, shadow=int(self.shadows), lightAmbientCoeff=0.55,
            lightDiffuseCoeff=0.5, lightSpecularCoeff=0.08, physicsClientId=client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3].copy()
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(self.height, self.width)
        f, n = self.far_m, self.near_m
        depth = (f * n / (f - (f - n) * zbuf)).astype(np.float32)
        if not self.sensor.ideal:
            depth = self.sensor.apply(depth, rgb, self.intrinsics.fx,
                                      rng if rng is not None else np.random.default_rng(0))
        body, link = decode_segmentation(np.asarray(seg).reshape(self.height, self.width))
        return SimRender(rgb, depth, body, link, self.intrinsics, self.T_world_camera.copy())
