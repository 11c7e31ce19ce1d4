import json

import numpy as np
import pybullet as p
import pytest

from affordgrasp.errors import InputError
from affordgrasp.types import (
    GRIPPER_DEPTH_M,
    CameraIntrinsics,
    Grasps,
    Observation,
    depth_to_points_cam,
    grasp_pose_from_center,
    invert_transform,
    load_camera_json,
    pose_to_transform,
    transform_points,
    transform_to_pose,
)


def _rand_pose(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return rng.normal(size=3).tolist(), q.tolist()


def test_transforms_match_pybullet():
    rng = np.random.default_rng(0)
    for _ in range(20):
        (pa, qa), (pb, qb) = _rand_pose(rng), _rand_pose(rng)
        pos, orn = p.multiplyTransforms(pa, qa, pb, qb)
        T = pose_to_transform(pa, qa) @ pose_to_transform(pb, qb)
        assert np.allclose(T[:3, 3], pos, atol=1e-6)
        assert np.allclose(T[:3, :3], np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3), atol=1e-6)
        ipos, iorn = p.invertTransform(pa, qa)
        Ti = invert_transform(pose_to_transform(pa, qa))
        assert np.allclose(Ti[:3, 3], ipos, atol=1e-6)
        pos2, q2 = transform_to_pose(T)
        assert np.allclose(pose_to_transform(pos2, q2), T, atol=1e-6)


def test_backprojection_known_values():
    intr = CameraIntrinsics(4, 3, fx=2.0, fy=2.0, cx=1.5, cy=1.0)
    depth = np.zeros((3, 4), np.float32)
    depth[1, 3] = 2.0  # u=3, v=1
    depth[0, 0] = np.nan
    pts = depth_to_points_cam(depth, intr)
    assert pts.shape == (1, 3)
    assert np.allclose(pts[0], [(3 - 1.5) * 2.0 / 2.0, 0.0, 2.0])
    assert np.allclose(intr.project(pts), [[3, 1]])


def test_observation_validation():
    intr = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    rgb = np.zeros((3, 4, 3), np.uint8)
    with pytest.raises(InputError, match="no valid pixels"):
        Observation(rgb, np.zeros((3, 4), np.float32), intr)
    with pytest.raises(InputError, match="rgb is"):
        Observation(np.zeros((2, 4, 3), np.uint8), np.ones((3, 4), np.float32), intr)
    with pytest.raises(InputError, match="intrinsics are for"):
        Observation(np.zeros((3, 5, 3), np.uint8), np.ones((3, 5), np.float32), intr)
    obs = Observation(rgb, np.ones((3, 4)), intr, np.eye(4))
    assert obs.points_world().shape == (12, 3)


def test_camera_json(tmp_path):
    f = tmp_path / "camera.json"
    f.write_text(json.dumps({"width": 4, "height": 3}))
    with pytest.raises(InputError, match="missing fx"):
        load_camera_json(f)
    f.write_text(json.dumps({"width": 4, "height": 3, "fx": 2, "fy": 2, "cx": 1, "cy": 1,
                             "T_world_camera": np.eye(4).tolist()}))
    intr, T = load_camera_json(f)
    assert intr.width == 4 and np.allclose(T, np.eye(4))


def test_grasp_convention():
    center = np.array([0.1, 0.2, 0.5])
    T = grasp_pose_from_center(center, approach=[0, 0, 1], closing=[1, 0.2, 0])
    assert np.allclose(T[:3, 3], center - [0, 0, GRIPPER_DEPTH_M])
    assert np.allclose(np.linalg.det(T[:3, :3]), 1.0)
    g = Grasps(T[None], [0.05], [0.9], np.full((1, 2, 3), np.nan))
    assert np.allclose(g.centers[0], center)
    Tm = pose_to_transform([1, 2, 3], [0, 0, np.sin(0.3), np.cos(0.3)])
    g2 = g.transformed(Tm, "world")
    assert np.allclose(g2.centers[0], transform_points(Tm, center[None])[0])
    assert np.isnan(g2.contacts).all()
