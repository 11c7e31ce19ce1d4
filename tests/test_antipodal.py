"""Antipodal generator on synthetic shapes rendered to depth (no simulator)."""

import numpy as np
import pytest
import trimesh

from affordgrasp import registry
from affordgrasp.cloud import estimate_table_height
from affordgrasp.errors import ConfigError, InputError
from affordgrasp.grasping.antipodal import (
    AntipodalConfig,
    AntipodalGenerator,
    fill_occluded,
)
from affordgrasp.grasping.base import REACH_DEFERRED, GraspContext
from affordgrasp.grasping.collision import PANDA_HAND
from affordgrasp.grasping.normals import estimate_normals, voxel_downsample
from affordgrasp.grasping.selection import TopScoreSelector
from affordgrasp.testing import (
    default_intrinsics,
    look_at_camera,
    mug_meshes,
    render_meshes,
)
from affordgrasp.types import GRIPPER_MAX_WIDTH_M, invert_transform, transform_points

T_WC = look_at_camera([0.0, -0.45, 0.55], [0.0, 0.0, 0.0])


def _box_scene(extents=(0.03, 0.10, 0.06), yaw=0.0):
    m = trimesh.creation.box(extents=extents)
    m.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    m.apply_translation([0, 0, extents[2] / 2])
    return render_meshes([(1, "body", m)], T_WC, default_intrinsics(), seed=0)


def _ctx(sc, mask):
    obs = sc.observation
    return GraspContext(obs.points_cam(mask), obs.points_cam(), obs.T_world_camera)


@pytest.fixture(scope="module")
def box_grasps():
    sc = _box_scene(yaw=0.4)
    g = AntipodalGenerator().propose(_ctx(sc, sc.instance_mask == 1))
    return sc, g


def test_registry_builds_generator():
    gen = registry.create("grasp", "antipodal", friction_mu=0.5)
    assert isinstance(gen, AntipodalGenerator) and gen.config.friction_mu == 0.5
    with pytest.raises(ConfigError):
        registry.create("grasp", "antipodal", no_such_option=1)
    with pytest.raises(ConfigError):
        AntipodalGenerator(min_width_m=0.09)


def test_box_grasps_close_across_short_side(box_grasps):
    sc, g = box_grasps
    assert len(g) >= 5, g.info
    gw = g.transformed(sc.observation.T_world_camera, "world")
    short_axis = np.array([np.cos(0.4), np.sin(0.4), 0.0])  # box x (3 cm) after the yaw
    best = gw.index(np.arange(min(5, len(g))))
    # the best grasps close along the short side, top-down, with a width near 3 cm
    align = np.abs(best.closing @ short_axis)
    assert np.mean(align > 0.9) >= 0.6, align
    top = best.index(np.flatnonzero(align > 0.9))
    cos = np.abs(top.closing @ short_axis)
    assert np.all(top.width_m <= 0.03 / cos + 0.006) and np.all(top.width_m >= 0.02)
    assert np.all(top.approach[:, 2] < -0.5)
    # widths within the gripper and scores in [0, 1], sorted
    assert np.all(g.width_m <= GRIPPER_MAX_WIDTH_M) and np.all((g.score >= 0) & (g.score <= 1))
    assert np.all(np.diff(g.score) <= 1e-12)


def test_no_finger_below_table_and_palm_clear(box_grasps):
    sc, g = box_grasps
    gw = g.transformed(sc.observation.T_world_camera, "world")
    boxes = PANDA_HAND.boxes(GRIPPER_MAX_WIDTH_M)
    for k in range(len(gw)):
        T = gw.poses[k].copy()
        T[:3, 3] = gw.centers[k]  # fingertip frame
        for name in ("finger_pos", "finger_neg"):
            lo, hi = boxes[name]
            h = min(GRIPPER_MAX_WIDTH_M, g.width_m[k] + 0.02) / 2
            lo, hi = lo.copy(), hi.copy()
            sgn = 1 if name == "finger_pos" else -1
            lo[0], hi[0] = sorted([sgn * h, sgn * (h + PANDA_HAND.finger_thickness_m)])
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            zw = transform_points(T, corners)[:, 2]
            assert zw.min() > sc.table_z, (k, name, zw.min())
    # contacts lie on the box (within a few mm of its surface)
    c = gw.contacts.reshape(-1, 3)
    assert np.all(np.abs(c[:, 2] - 0.03) <= 0.031 + 0.004)


def test_antipodal_pairs_on_a_visible_gap():
    # two thin walls facing each other (a U shape seen from above): both inner faces visible
    a = trimesh.creation.box(extents=[0.006, 0.08, 0.05])
    a.apply_translation([-0.02, 0, 0.025])
    b = trimesh.creation.box(extents=[0.006, 0.08, 0.05])
    b.apply_translation([0.02, 0, 0.025])
    T = look_at_camera([0.0, -0.05, 0.6], [0.0, 0.0, 0.0])
    sc = render_meshes([(1, "wall", a), (1, "wall", b)], T, default_intrinsics(), seed=1)
    g = AntipodalGenerator().propose(_ctx(sc, sc.instance_mask == 1))
    assert len(g) > 0
    assert g.info["candidates"] > 0


def test_mug_handle_grasps_are_on_handle():
    body, handle = mug_meshes()
    sc = render_meshes([(1, "body", body), (1, "handle", handle)], T_WC, default_intrinsics(), seed=2)
    ctx = _ctx(sc, sc.part_masks[(1, "handle")])
    g = AntipodalGenerator().propose(ctx)
    assert len(g) > 0, g.info
    gw = g.transformed(sc.observation.T_world_camera, "world")
    # the handle lies beyond the body radius along +x
    assert np.all(gw.centers[:, 0] > 0.03)


def test_bad_inputs():
    gen = AntipodalGenerator()
    pts = np.random.default_rng(0).normal(size=(100, 3)) * 0.01 + [0, 0, 0.5]
    bad = pts.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        gen.propose(GraspContext(bad, pts))
    with pytest.raises(InputError):
        gen.propose(GraspContext(pts, bad))
    with pytest.raises(InputError, match="shape"):
        gen.propose(GraspContext(pts[:, :2], pts))
    empty = gen.propose(GraspContext(np.zeros((0, 3)), pts))
    assert len(empty) == 0 and "empty cloud" in empty.info["reason"]
    few = gen.propose(GraspContext(pts[:5], pts))
    assert len(few) == 0 and "too few" in few.info["reason"]
    # a mask with no depth gives an empty cloud and an empty result, never a crash
    sc = _box_scene()
    mask = np.zeros_like(sc.instance_mask, bool)
    mask[0:5, 0:5] = True
    ctx = GraspContext(sc.observation.points_cam(mask & (sc.observation.depth_m < 0)), sc.observation.points_cam())
    out = gen.propose(ctx)
    assert len(out) == 0 and out.info["reason"]


def test_normals_face_camera_and_voxel():
    # a plane z = 0.5 in front of the camera: normals (0, 0, -1)
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 30), np.linspace(-0.05, 0.05, 30)), -1).reshape(-1, 2)
    pts = np.c_[g, np.full(len(g), 0.5)]
    n, curv = estimate_normals(pts, k=10)
    assert np.allclose(n, [0, 0, -1], atol=1e-6) and np.all(curv < 1e-6)
    v = voxel_downsample(pts, 0.01)
    assert 80 <= len(v) <= 150


def test_table_height_estimate():
    sc = _box_scene()
    obs = sc.observation
    z = estimate_table_height(obs.points_cam(), obs.T_world_camera)
    assert abs(z - sc.table_z) < 0.003


def test_deterministic():
    sc = _box_scene()
    ctx = _ctx(sc, sc.instance_mask == 1)
    a, b = AntipodalGenerator().propose(ctx), AntipodalGenerator().propose(ctx)
    assert np.allclose(a.poses, b.poses) and np.allclose(a.score, b.score)


def test_reachability_callback_filters():
    sc = _box_scene()
    ctx = _ctx(sc, sc.instance_mask == 1)
    T_cw = invert_transform(sc.observation.T_world_camera)
    calls = []

    def reach(T):
        calls.append(T)
        return (sc.observation.T_world_camera @ T)[0, 3] > 0.0  # only x > 0 in the world

    ctx.extra["reachable"] = reach
    g = AntipodalGenerator().propose(ctx)
    assert g.info["ik_checked"] > 0
    ok = (sc.observation.T_world_camera @ g.poses)[:, 0, 3] > 0.0
    # the best grasps are checked until enough are known reachable; the rest are left to the selector
    deferred = g.info[REACH_DEFERRED]
    if deferred == 0:
        assert np.all(ok)
    else:
        assert ok.sum() >= AntipodalConfig().side_trigger
    # no pose is checked twice (the answers are memoised on the context)
    assert len({np.asarray(T).tobytes() for T in calls}) == len(calls)
    # a selector puts a reachable grasp first: the first of its order that the check accepts
    chosen = TopScoreSelector().select(g, None, sc.observation, ctx)
    assert len(chosen) and (sc.observation.T_world_camera @ chosen.poses[0])[0, 3] > 0.0
    eager = [k for k in np.argsort(-g.score, kind="stable") if ok[k]]
    assert np.allclose(chosen.poses[0], g.poses[eager[0]])
    ctx.extra["reachable"] = lambda T: False
    none = AntipodalGenerator().propose(ctx)
    assert len(none) == 0 and "reachable" in none.info["reason"]
    assert T_cw.shape == (4, 4)


def test_occlusion_fill_extends_other_objects_along_the_ray():
    own = np.array([[0.0, 0.0, 0.60], [0.005, 0.0, 0.60]])          # the target object
    other = np.array([[0.1, 0.0, 0.50], [0.0, 0.1, 0.55]])         # two points of a neighbour
    scene = np.concatenate([own, other])
    out = fill_occluded(scene, own, depth_m=0.02, step_m=0.005, own_gap_m=0.005)
    assert len(out) == len(scene) + 2 * 4                          # 4 steps behind each neighbour point
    added = out[len(scene):]
    for p in other:                                                 # on the ray through p, behind it
        ray = p / np.linalg.norm(p)
        mine = added[np.linalg.norm(np.cross(added, ray), axis=1) < 1e-9]
        assert len(mine) == 4 and np.all(mine @ ray > np.linalg.norm(p))
        assert np.isclose((mine @ ray).max() - np.linalg.norm(p), 0.02)
    # nothing is added behind the target itself, and a zero depth adds nothing
    assert not np.any(np.linalg.norm(added[:, None] - own[None], axis=2) < 0.004)
    assert len(fill_occluded(scene, own, 0.0, 0.005, 0.005)) == len(scene)
    with pytest.raises(ConfigError):
        AntipodalGenerator(occlusion_fill_m=-0.01)


def test_local_pairs_matches_a_brute_force_per_candidate_search():
    """The grouped search finds exactly the (candidate, point) pairs of a per-candidate brute force,
    with the same local coordinates, whatever the cell size of its groups."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from affordgrasp.grasping.collision import local_pairs

    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.1, 0.1, size=(3000, 3))
    C = 60
    R = Rotation.random(C, random_state=4).as_matrix()
    centres = rng.uniform(-0.05, 0.05, size=(C, 3))
    probe_z, radius, y_max, z_lo, z_hi = -0.02, 0.05, 0.012, -0.05, 0.01
    want = set()
    for k in range(C):
        d = pts - centres[k]
        loc = np.stack([d[:, 0] * R[k, 0, j] + d[:, 1] * R[k, 1, j] + d[:, 2] * R[k, 2, j] for j in range(3)], axis=1)
        ok = ((np.abs(loc[:, 1]) < y_max) & (loc[:, 2] > z_lo) & (loc[:, 2] < z_hi)
              & (loc[:, 0] ** 2 + loc[:, 1] ** 2 + (loc[:, 2] - probe_z) ** 2 <= radius ** 2))
        want |= {(k, int(i), tuple(loc[i])) for i in np.flatnonzero(ok)}
    assert len(want) > 100
    tree = cKDTree(pts)
    for cell in (0.005, 0.02, 0.2):
        cand, idx, loc = local_pairs(tree, pts, R, centres, probe_z, radius, y_max, z_lo, z_hi, cell_m=cell)
        got = {(int(c), int(i), tuple(v)) for c, i, v in zip(cand, idx, loc)}
        assert got == want


def test_rescue_finds_a_narrow_reachable_gap_the_coarse_sources_miss():
    """A robot that can reach the box only from one narrow low side direction (between the probe
    directions, below their elevation): without the rescue no grasp, with it one from that gap."""
    sc = _box_scene(extents=(0.03, 0.03, 0.08))
    ctx = _ctx(sc, sc.instance_mask == 1)
    R_wc = sc.observation.T_world_camera[:3, :3]
    g = R_wc.T @ np.array([0.0, 0.0, -1.0])
    ref = np.cross(g, [1.0, 0.0, 0.0])
    ref /= np.linalg.norm(ref)
    a = np.deg2rad(7.5)  # halfway between two of the 24 probe directions, 2.5 deg from a rescue one
    gap = np.cos(a) * ref + np.sin(a) * np.cross(g, ref)
    gap_w = R_wc @ gap

    def reach(T):
        z = R_wc @ np.asarray(T)[:3, 2]
        elev = np.degrees(np.arcsin(np.clip(-z[2], -1, 1)))
        h = z[:2] / max(np.linalg.norm(z[:2]), 1e-9)
        return bool(elev < 25.0 and h @ gap_w[:2] / np.linalg.norm(gap_w[:2]) > np.cos(np.deg2rad(5.0)))

    ctx.extra["reachable"] = reach
    assert len(AntipodalGenerator().propose(ctx)) == 0
    ctx2 = _ctx(sc, sc.instance_mask == 1)
    ctx2.extra["reachable"] = reach
    got = AntipodalGenerator(rescue_azimuths=36).propose(ctx2)
    assert len(got) > 0 and got.info.get("rescued") and got.info["rescue_checked"] > 0
    assert all(reach(T) for T in got.poses)
    with pytest.raises(ConfigError):
        AntipodalGenerator(rescue_azimuths=-1)
