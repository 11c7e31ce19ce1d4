import numpy as np
import pybullet as p
import pytest

from affordgrasp.errors import InputError
from affordgrasp.sim.objects import CATEGORIES
from affordgrasp.sim.scenes import distractor_pool, make_scene
from affordgrasp.sim.world import WorldConfig

SMALL = WorldConfig(image_width=320, image_height=240)


def _at_rest_on_table(scene, obj):
    c = scene.world.client
    lows = [p.getAABB(obj.body_id, link, physicsClientId=c)[0][2] for links in obj.parts.values() for link in links]
    lin, ang = p.getBaseVelocity(obj.body_id, physicsClientId=c)
    on_table = abs(min(lows) - scene.world.table_z) < 0.01
    return on_table and np.linalg.norm(lin) < 0.02 and np.linalg.norm(ang) < 0.2


def _penetration_m(scene):
    c = scene.world.client
    ids = {o.body_id for o in scene.objects}
    deepest = 0.0
    for cp in p.getContactPoints(physicsClientId=c):
        if cp[1] in ids or cp[2] in ids:
            deepest = min(deepest, cp[8])
    return -deepest


@pytest.mark.slow
@pytest.mark.parametrize("category", list(CATEGORIES))
def test_single_scenes_settle_and_task_part_visible(category):
    visible = 0
    for seed in range(20):
        scene = make_scene("single", category, seed, SMALL)
        try:
            assert scene.settled and scene.steps <= SMALL.settle_max_steps
            assert len(scene.objects) == 1 and scene.target.is_target
            assert _at_rest_on_table(scene, scene.target), (category, seed)
            r = scene.render()
            t = scene.target
            if r.part_masks[(t.instance_id, t.task_part)].sum() > 0:
                visible += 1
            assert (r.instance_mask == t.instance_id).sum() > 50
        finally:
            scene.close()
    assert visible >= 18


@pytest.mark.slow
def test_clutter_seeds_place_without_interpenetration():
    targets = list(CATEGORIES)
    for seed in range(20):
        cat = targets[seed % len(targets)]
        scene = make_scene("clutter", cat, seed, SMALL)
        try:
            assert 5 <= len(scene.objects) <= 9
            assert scene.settled, (cat, seed)
            assert _penetration_m(scene) < 0.004, (cat, seed)
            cats = [o.category for o in scene.objects if not o.is_target]
            pool = set(distractor_pool(cat))
            assert all(c in pool for c in cats)
            assert cat not in cats and not set(cats) & set(CATEGORIES[cat].confusable)
            assert sorted(o.instance_id for o in scene.objects) == list(range(1, len(scene.objects) + 1))
            for o in scene.objects:
                assert _at_rest_on_table(scene, o) or o.category == "ball", (cat, seed, o.category)
            r = scene.render()
            t = scene.target
            assert r.part_masks[(t.instance_id, t.task_part)].sum() > 0, (cat, seed)
        finally:
            scene.close()


def _snapshot(setting, cat, seed):
    scene = make_scene(setting, cat, seed, SMALL)
    try:
        r = scene.render()
        poses = [p.getBasePositionAndOrientation(o.body_id, physicsClientId=scene.world.client)
                 for o in scene.objects]
        return r, poses, [o.category for o in scene.objects], scene.steps
    finally:
        scene.close()


def test_determinism_and_seed_sensitivity():
    r1, poses1, cats1, steps1 = _snapshot("clutter", "mug", 7)
    r2, poses2, cats2, steps2 = _snapshot("clutter", "mug", 7)
    assert cats1 == cats2 and steps1 == steps2
    assert poses1 == poses2
    assert np.array_equal(r1.observation.depth_m, r2.observation.depth_m)
    assert np.array_equal(r1.observation.rgb, r2.observation.rgb)
    assert np.array_equal(r1.instance_mask, r2.instance_mask)
    r3, poses3, cats3, _ = _snapshot("clutter", "mug", 8)
    assert cats3 != cats1 or poses3 != poses1
    assert not np.array_equal(r1.observation.depth_m, r3.observation.depth_m)


def test_render_masks_consistent_with_camera():
    scene = make_scene("single", "hammer", 3, SMALL)
    try:
        r = scene.render()
        obs = r.observation
        assert obs.rgb.shape == (240, 320, 3) and obs.depth_m.dtype == np.float32
        t = scene.target
        body = r.instance_mask == t.instance_id
        union = np.zeros_like(body)
        for name in t.parts:
            union |= r.part_masks[(t.instance_id, name)]
        assert np.array_equal(union, body)
        # back-projected object pixels land on the object (world frame, metres)
        pts = obs.points_world(body)
        lo, hi = p.getAABB(t.body_id, -1, physicsClientId=scene.world.client)
        for link in range(p.getNumJoints(t.body_id, physicsClientId=scene.world.client)):
            a, b = p.getAABB(t.body_id, link, physicsClientId=scene.world.client)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        inside = np.all((pts >= np.asarray(lo) - 0.01) & (pts <= np.asarray(hi) + 0.01), axis=1)
        assert inside.mean() > 0.97
        table = (r.instance_mask == 0) & (r.raw.seg_body == scene.world.table_id)
        assert abs(np.median(obs.points_world(table)[:, 2]) - scene.world.table_z) < 0.003
        assert scene.object_by_body(t.body_id) is t and scene.object_by_body(-5) is None
    finally:
        scene.close()


def test_depth_noise_option_is_seeded():
    cfg = WorldConfig(image_width=160, image_height=120, depth_noise=True)
    a = make_scene("single", "bowl", 1, cfg)
    b = make_scene("single", "bowl", 1, WorldConfig(image_width=160, image_height=120))
    try:
        da, db = a.render().observation.depth_m, b.render().observation.depth_m
        assert np.array_equal(da, a.render().observation.depth_m)  # deterministic per scene seed
        valid = (da > 0)
        assert 0.0005 < np.abs(da - db)[valid].mean() < 0.01
    finally:
        a.close()
        b.close()


def test_bad_inputs():
    with pytest.raises(InputError):
        make_scene("pile", "mug", 0)
    with pytest.raises(InputError, match="choose one of"):
        make_scene("single", "spork", 0)
    with pytest.raises(InputError):
        make_scene("single", "box", 0)
    with pytest.raises(InputError):
        make_scene("single", "mug", -1)


@pytest.mark.slow
@pytest.mark.parametrize("category", ["mug", "hammer"])
def test_top_down_handle_grasp_lifts(category):
    """move_to + close_gripper(20 N) + linear lift raises the object by its handle."""
    from affordgrasp.types import grasp_pose_from_center

    scene = make_scene("single", category, 1, SMALL)
    try:
        w, o, rb, c = scene.world, scene.target, scene.world.robot, scene.world.client
        link = o.parts["handle"][0]
        lo, hi = map(np.asarray, p.getAABB(o.body_id, link, physicsClientId=c))
        cen = np.asarray(p.getLinkState(o.body_id, link, physicsClientId=c)[0]) if link >= 0 else \
            np.asarray(p.getBasePositionAndOrientation(o.body_id, physicsClientId=c)[0])
        base_pos, base_q = p.getBasePositionAndOrientation(o.body_id, physicsClientId=c)
        R = np.asarray(p.getMatrixFromQuaternion(base_q)).reshape(3, 3)
        if category == "mug":
            radial = (cen - np.asarray(base_pos))[:2]
            radial /= np.linalg.norm(radial)
            closing = np.array([-radial[1], radial[0], 0.0])
        else:
            closing = R[:, 1]
        centre = np.array([cen[0], cen[1], max(hi[2] - 0.012, w.table_z + 0.008)])
        T = grasp_pose_from_center(centre, np.array([0, 0, -1.0]), closing)
        pre = T.copy()
        pre[:3, 3] -= 0.1 * T[:3, 2]
        z0 = base_pos[2]
        assert rb.move_to(pre, max_steps=600)
        assert rb.move_to(T, linear=True, max_steps=300)
        assert rb.close_gripper(20.0) > 0.005
        lift = T.copy()
        lift[2, 3] += 0.15
        assert rb.move_to(lift, linear=True, max_steps=400)
        w.step(480)  # hold 2 s
        z1 = p.getBasePositionAndOrientation(o.body_id, physicsClientId=c)[0][2]
        assert z1 - z0 > 0.1
    finally:
        scene.close()
