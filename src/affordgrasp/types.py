"""Core data types, frames and transforms shared by every stage.

Frames and units (written once, here):

* Camera frame ``cam``: the OpenCV optical frame. Origin at the optical
  centre, +x right in the image, +y down in the image, +z forward (along the
  viewing direction). Pixel (u, v) with depth z (metres) back-projects to
  ``x = (u - cx) * z / fx``, ``y = (v - cy) * z / fy``.
  (PyBullet's OpenGL camera looks down -z with +y up; ``sim.camera`` converts.)
* World frame ``world``: z up, metres. ``T_world_camera`` maps camera-frame
  points into the world: ``p_world = T_world_camera @ p_cam``.
* Transforms are 4x4 homogeneous float64 arrays named ``T_<to>_<from>``.
* Gripper frame (see :data:`GRIPPER_DEPTH_M`): origin at the hand base,
  +z the approach direction, +x the closing direction (the line between the
  fingers), +y = z x x. The fingertip centre (the point between the fingertips)
  lies ``GRIPPER_DEPTH_M`` along +z. This is the Contact-GraspNet / Franka
  Panda convention; every grasp backend converts into it at its boundary.
* Quaternions are not used in interfaces; where one appears its order is in
  the name (``quat_xyzw`` is PyBullet's order).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

#: Distance (metres) from the gripper frame origin (hand base) to the point
#: between the fingertips, along +z (approach). Franka Panda hand.
GRIPPER_DEPTH_M = 0.1034
#: Largest opening of the Panda hand (metres).
GRIPPER_MAX_WIDTH_M = 0.08
#: Distance (metres) from the Panda URDF's ``panda_hand`` frame to its grasp target
#: (``panda_grasptarget``, the fingertip centre), along the hand's z. The hand's boxes
#: (:data:`affordgrasp.grasping.collision.PANDA_HAND`) are measured from the URDF's hand frame with it,
#: and the simulated robot converts our gripper frame to the URDF's with it.
PANDA_HAND_TO_TIP_M = 0.105


# --------------------------------------------------------------------------
# transforms
# --------------------------------------------------------------------------

def make_transform(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a 3-vector translation (metres)."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = np.asarray(rotation, dtype=float)
    if translation is not None:
        T[:3, 3] = np.asarray(translation, dtype=float).reshape(3)
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (or a batch (..., 4, 4))."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points; returns (N, 3)."""
    points = np.asarray(points, dtype=float)
    return points @ np.asarray(T, dtype=float)[:3, :3].T + np.asarray(T, dtype=float)[:3, 3]


def quat_xyzw_to_matrix(quat_xyzw) -> np.ndarray:
    """3x3 rotation from a unit quaternion in PyBullet's (x, y, z, w) order."""
    x, y, z, w = [float(v) for v in quat_xyzw]
    n = x * x + y * y + z * z + w * w
    if n < 1e-12:
        raise ValueError("zero-norm quaternion")
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


def matrix_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) from a 3x3 rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()  # scipy order is xyzw


def pose_to_transform(position, quat_xyzw) -> np.ndarray:
    """4x4 transform from a PyBullet (position, quat_xyzw) pair."""
    return make_transform(quat_xyzw_to_matrix(quat_xyzw), position)


def transform_to_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    """PyBullet (position, quat_xyzw) lists from a 4x4 transform."""
    T = np.asarray(T, dtype=float)
    return T[:3, 3].tolist(), matrix_to_quat_xyzw(T[:3, :3]).tolist()


# --------------------------------------------------------------------------
# camera and observation
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v <= 0:
                raise InputError(f"camera intrinsics: {name} must be a positive integer, got {v!r}")
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise InputError(f"camera intrinsics: {name} must be a finite number, got {v!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError("camera intrinsics: fx and fy must be positive")

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points -> (N, 2) pixel coordinates (u, v)."""
        p = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        z = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
        return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"width": int(self.width), "height": int(self.height), "fx": float(self.fx),
                "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy)}


def load_camera_json(path: str | Path) -> tuple[CameraIntrinsics, np.ndarray | None]:
    """Read ``camera.json`` (``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy`` and
    optionally ``T_world_camera`` 4x4). Returns (intrinsics, T_world_camera or None)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"camera file not found: {path}") from None
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"camera file {path} is not readable JSON: {e}") from None
    if not isinstance(data, dict):
        raise InputError(f"camera file {path} must hold a JSON object")
    # Accept a nested {"intrinsics": {...}} too.
    src = data.get("intrinsics", data) if isinstance(data.get("intrinsics"), dict) else data
    missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in src]
    if missing:
        raise InputError(f"camera file {path} lacks intrinsics: missing {', '.join(missing)}")
    try:
        intr = CameraIntrinsics(int(src["width"]), int(src["height"]), float(src["fx"]),
                                float(src["fy"]), float(src["cx"]), float(src["cy"]))
    except (TypeError, ValueError) as e:
        raise InputError(f"camera file {path}: bad intrinsics value ({e})") from None
    T = data.get("T_world_camera")
    if T is not None:
        T = np.asarray(T, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"camera file {path}: T_world_camera must be a finite 4x4 matrix")
    return intr, T


def save_camera_json(path: str | Path, intrinsics: CameraIntrinsics, T_world_camera: np.ndarray | None) -> None:
    d = intrinsics.to_dict()
    if T_world_camera is not None:
        d["T_world_camera"] = np.asarray(T_world_camera, dtype=float).tolist()
    d["frame"] = "OpenCV optical frame: x right, y down, z forward; metres"
    Path(path).write_text(json.dumps(d, indent=2))


@dataclass
class Observation:
    """One RGB-D frame.

    rgb: (H, W, 3) uint8. depth_m: (H, W) float32 metric depth along the
    optical axis (0 or NaN = no reading). T_world_camera: 4x4 or None.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        rgb, depth = self.rgb, self.depth_m
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InputError("observation: intrinsics are missing")
        if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"observation: rgb must be an (H, W, 3) array, got shape {getattr(rgb, 'shape', None)}")
        if not isinstance(depth, np.ndarray) or depth.ndim != 2:
            raise InputError(f"observation: depth must be an (H, W) array, got shape {getattr(depth, 'shape', None)}")
        if rgb.shape[:2] != depth.shape:
            raise InputError(f"observation: rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is "
                             f"{depth.shape[1]}x{depth.shape[0]}")
        if (self.intrinsics.width, self.intrinsics.height) != (depth.shape[1], depth.shape[0]):
            raise InputError(f"observation: intrinsics are for {self.intrinsics.width}x{self.intrinsics.height} "
                             f"but the images are {depth.shape[1]}x{depth.shape[0]}")
        valid = np.isfinite(depth) & (depth > 0)
        if not valid.any():
            raise InputError("observation: depth has no valid pixels (all zero, negative or NaN)")
        if self.T_world_camera is not None:
            T = np.asarray(self.T_world_camera, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise InputError("observation: T_world_camera must be a finite 4x4 matrix")
            self.T_world_camera = T
        if rgb.dtype != np.uint8:
            self.rgb = np.clip(rgb, 0, 255).astype(np.uint8)
        if depth.dtype != np.float32:
            self.depth_m = depth.astype(np.float32)

    @property
    def valid_depth(self) -> np.ndarray:
        """(H, W) bool: pixels with a finite, positive depth."""
        return np.isfinite(self.depth_m) & (self.depth_m > 0)

    def points_cam(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) camera-frame points of the valid pixels (inside ``mask`` if given)."""
        return depth_to_points_cam(self.depth_m, self.intrinsics, mask)

    def points_world(self, mask: np.ndarray | None = None) -> np.ndarray:
        if self.T_world_camera is None:
            raise InputError("observation: T_world_camera is unknown, cannot express points in the world frame")
        return transform_points(self.T_world_camera, self.points_cam(mask))


def depth_to_points_cam(depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray | None = None,
                        return_pixels: bool = False):
    """Back-project a metric depth image to (N, 3) camera-frame points (OpenCV frame).

    Only pixels with finite, positive depth (and inside ``mask`` when given)
    are returned, in row-major pixel order. With ``return_pixels`` also
    returns the (N, 2) integer (v, u) pixel indices.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise InputError(f"mask is {mask.shape[1]}x{mask.shape[0]} but depth is {depth.shape[1]}x{depth.shape[0]}")
        valid &= mask.astype(bool)
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    x = (u - intrinsics.cx) * z / intrinsics.fx
    y = (v - intrinsics.cy) * z / intrinsics.fy
    pts = np.stack([x, y, z], axis=1)
    if return_pixels:
        return pts, np.stack([v, u], axis=1)
    return pts


# --------------------------------------------------------------------------
# stage outputs
# --------------------------------------------------------------------------

@dataclass
class Affordance:
    """What the reasoner decided: the task, the object that serves it, the part to hold."""

    task: str
    object: str
    part: str
    affordance: str
    reasoning: str = ""

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


@dataclass
class Grounding:
    """Where the object and its part are in the image.

    object_box_xyxy: (4,) pixel box [x0, y0, x1, y1] (float). object_mask and
    part_mask: (H, W) bool. scores: named confidences in [0, 1]. part_confidence: optional (H, W)
    float map in [0, 1], the grounder's per-pixel probability that a pixel of the object is the
    asked part rather than another part of it (None: the grounder has no such map, e.g. the
    ``oracle`` and ``mask`` grounders, whose masks are taken as exact).
    """

    object_box_xyxy: np.ndarray
    object_mask: np.ndarray
    part_mask: np.ndarray
    scores: dict[str, float] = field(default_factory=dict)
    object_label: str = ""
    part_label: str = ""
    #: JSON-able details a grounder keeps for the plan's record (e.g. the marks shown and every reply)
    info: dict[str, Any] = field(default_factory=dict)
    #: per-pixel confidence of the asked part (see above); not written to the plan's record
    part_confidence: np.ndarray | None = field(default=None, repr=False, compare=False)

    @staticmethod
    def box_from_mask(mask: np.ndarray) -> np.ndarray:
        v, u = np.nonzero(mask)
        if len(u) == 0:
            return np.zeros(4)
        return np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], dtype=float)


@dataclass
class Grasps:
    """A batch of N grasps in one frame (``frame``, normally "camera").

    poses: (N, 4, 4) gripper poses ``T_<frame>_grasp`` in the convention of
    this module. width_m: (N,) opening (metres). score: (N,) quality in [0, 1]
    (higher is better). contacts: (N, 2, 3) the two finger contact points
    (metres, same frame), NaN where unknown.
    """

    poses: np.ndarray
    width_m: np.ndarray
    score: np.ndarray
    contacts: np.ndarray
    frame: str = "camera"
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, dtype=float).reshape(-1, 4, 4)
        n = len(self.poses)
        self.width_m = np.asarray(self.width_m, dtype=float).reshape(n)
        self.score = np.asarray(self.score, dtype=float).reshape(n)
        self.contacts = np.asarray(self.contacts, dtype=float).reshape(n, 2, 3)

    @classmethod
    def empty(cls, frame: str = "camera", reason: str = "") -> Grasps:
        g = cls(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros((0, 2, 3)), frame)
        if reason:
            g.info["reason"] = reason
        return g

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def centers(self) -> np.ndarray:
        """(N, 3) fingertip centres: origin + GRIPPER_DEPTH_M * approach."""
        return self.poses[:, :3, 3] + GRIPPER_DEPTH_M * self.poses[:, :3, 2]

    @property
    def approach(self) -> np.ndarray:
        return self.poses[:, :3, 2]

    @property
    def closing(self) -> np.ndarray:
        return self.poses[:, :3, 0]

    def index(self, idx) -> Grasps:
        idx = np.asarray(idx)
        return Grasps(self.poses[idx], self.width_m[idx], self.score[idx], self.contacts[idx],
                      self.frame, dict(self.info))

    def transformed(self, T_new_old: np.ndarray, frame: str) -> Grasps:
        """The same grasps expressed in another frame."""
        T = np.asarray(T_new_old, dtype=float)
        poses = np.einsum("ij,njk->nik", T, self.poses)
        c = self.contacts.reshape(-1, 3)
        c = transform_points(T, np.nan_to_num(c)).reshape(-1, 2, 3)
        c[np.isnan(self.contacts)] = np.nan
        return Grasps(poses, self.width_m, self.score, c, frame, dict(self.info))

    @staticmethod
    def concat(items: list[Grasps]) -> Grasps:
        items = [g for g in items if len(g)]
        if not items:
            return Grasps.empty()
        return Grasps(np.concatenate([g.poses for g in items]), np.concatenate([g.width_m for g in items]),
                      np.concatenate([g.score for g in items]), np.concatenate([g.contacts for g in items]),
                      items[0].frame)


def grasp_pose_from_center(center: np.ndarray, approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """4x4 gripper pose from the fingertip centre, approach (+z) and closing (+x) directions.

    ``closing`` is orthogonalised against ``approach``.
    """
    z = np.asarray(approach, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(closing, dtype=float)
    x = x - z * np.dot(x, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = make_transform(np.stack([x, y, z], axis=1), np.asarray(center, dtype=float) - GRIPPER_DEPTH_M * z)
    return T


@dataclass
class Outcome:
    """Result of executing one grasp (simulated or real), with the success sub-conditions."""

    success: bool
    lifted: bool = False
    both_fingers_contact: bool = False
    on_part: bool = False
    others_disturbed: bool = False
    failure: str | None = None
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
