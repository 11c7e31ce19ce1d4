"""Test fixtures (``affordgrasp.testing``): synthetic RGB-D scenes, trimesh shapes point-splatted into a
depth image with exact masks, for the tests of the stages without the simulator.

:func:`render_meshes` renders meshes above a table plane; :func:`synthetic_clutter` builds a mug
among boxes and cylinders; :func:`look_at_camera` and :func:`default_intrinsics` give a camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .types import CameraIntrinsics, Observation


def look_at_camera(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


@dataclass
class SyntheticScene:
    """A rendered synthetic scene: observation plus exact masks.

    instance_mask: (H, W) int, 0 background/table, i >= 1 the i-th mesh.
    part_masks: dict (instance id, part name) -> (H, W) bool.
    """

    observation: Observation
    instance_mask: np.ndarray
    part_masks: dict
    table_z: float


def render_meshes(parts: list[tuple[int, str, object]], T_world_camera: np.ndarray,
                  intrinsics: CameraIntrinsics, table_half_m: float = 0.5, table_z: float = 0.0,
                  density_per_m2: float = 4.0e6, seed: int = 0) -> SyntheticScene:
    """Render trimesh meshes (world frame) above a table plane to depth by point splatting.

    parts: list of (instance id >= 1, part name, trimesh.Trimesh in world
    coordinates). The table is the square |x|, |y| < table_half_m at z = table_z.
    """
    import trimesh  # core dependency

    rng = np.random.default_rng(seed)
    W, H = intrinsics.width, intrinsics.height
    pts_list, lab_list = [], []
    # table as a dense grid
    n = int(2 * table_half_m / 0.0015)
    gx, gy = np.meshgrid(np.linspace(-table_half_m, table_half_m, n), np.linspace(-table_half_m, table_half_m, n))
    pts_list.append(np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, table_z)], axis=1))
    lab_list.append(np.zeros(gx.size, int))
    for k, (_inst, _part, mesh) in enumerate(parts):
        count = int(max(2000, mesh.area * density_per_m2))
        samp, _ = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(1 << 30)))
        pts_list.append(np.asarray(samp))
        lab_list.append(np.full(len(samp), k + 1))
    pw = np.concatenate(pts_list)
    lab = np.concatenate(lab_list)
    Tcw = np.linalg.inv(T_world_camera)
    pc = pw @ Tcw[:3, :3].T + Tcw[:3, 3]
    front = pc[:, 2] > 0.05
    pc, lab = pc[front], lab[front]
    u = np.round(intrinsics.fx * pc[:, 0] / pc[:, 2] + intrinsics.cx).astype(int)
    v = np.round(intrinsics.fy * pc[:, 1] / pc[:, 2] + intrinsics.cy).astype(int)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, zc, lab = u[inside], v[inside], pc[inside, 2], lab[inside]
    flat = v * W + u
    order = np.lexsort((zc, flat))
    flat, zc, lab = flat[order], zc[order], lab[order]
    first = np.r_[True, np.diff(flat) != 0]
    depth = np.zeros(H * W, np.float32)
    label = np.zeros(H * W, int)
    depth[flat[first]] = zc[first]
    label[flat[first]] = lab[first]
    depth = depth.reshape(H, W)
    label = label.reshape(H, W)
    inst_mask = np.zeros((H, W), int)
    part_masks: dict = {}
    for k, (inst, part, _) in enumerate(parts):
        m = label == k + 1
        inst_mask[m] = inst
        key = (inst, part)
        part_masks[key] = part_masks.get(key, np.zeros((H, W), bool)) | m
    rgb = np.full((H, W, 3), 128, np.uint8)
    rgb[inst_mask > 0] = (200, 60, 60)
    obs = Observation(rgb, depth, intrinsics, T_world_camera)
    return SyntheticScene(obs, inst_mask, part_masks, table_z)


def default_intrinsics(width: int = 640, height: int = 480, fov_y_deg: float = 55.0) -> CameraIntrinsics:
    f = 0.5 * height / np.tan(np.deg2rad(fov_y_deg) / 2)
    return CameraIntrinsics(width, height, float(f), float(f), width / 2.0, height / 2.0)


def mug_meshes(centre_xy=(0.0, 0.0), radius=0.04, height=0.09, handle_r=0.03, tube_r=0.006, table_z=0.0):
    """A mug: (body mesh, handle mesh) in world coordinates, handle towards +x."""
    import trimesh

    body = trimesh.creation.annulus(r_min=radius - 0.004, r_max=radius, height=height)
    body.apply_translation([centre_xy[0], centre_xy[1], table_z + height / 2])
    handle = trimesh.creation.torus(major_radius=handle_r, minor_radius=tube_r)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([centre_xy[0] + radius + handle_r * 0.6, centre_xy[1], table_z + height / 2])
    return body, handle


def synthetic_clutter(seed: int, intrinsics: CameraIntrinsics | None = None) -> tuple[SyntheticScene, int, str]:
    """A mug (target, part ``handle``) among boxes and cylinders. Returns (scene, target id, part)."""
    import trimesh

    rng = np.random.default_rng(seed)
    intr = intrinsics or default_intrinsics()
    T_wc = look_at_camera([0.0, -0.55, 0.65], [0.0, 0.0, 0.0])
    parts = []
    body, handle = mug_meshes((rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)))
    parts += [(1, "body", body), (1, "handle", handle)]
    placed = [body.bounds.mean(axis=0)[:2]]
    for k in range(int(rng.integers(4, 7))):
        for _ in range(30):
            xy = rng.uniform(-0.22, 0.22, 2)
            if all(np.linalg.norm(xy - q) > 0.12 for q in placed):
                break
        placed.append(xy)
        if rng.random() < 0.5:
            ext = rng.uniform([0.03, 0.03, 0.03], [0.08, 0.08, 0.12])
            m = trimesh.creation.box(extents=ext)
            m.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(0, np.pi), [0, 0, 1]))
            m.apply_translation([xy[0], xy[1], ext[2] / 2])
        else:
            r, h = rng.uniform(0.02, 0.04), rng.uniform(0.05, 0.12)
            m = trimesh.creation.cylinder(radius=r, height=h)
            m.apply_translation([xy[0], xy[1], h / 2])
        parts.append((k + 2, "body", m))
    return render_meshes(parts, T_wc, intr, seed=seed), 1, "handle"
