"""The simulated depth sensor: measured on a simulated box on the table against what the profile states."""

import dataclasses
import time

import numpy as np
import pybullet as p
import pytest
from scipy import ndimage as ndi

from affordgrasp.errors import ConfigError, InputError
from affordgrasp.sim.objects import build_object
from affordgrasp.sim.scenes import make_scene
from affordgrasp.sim.sensor import PROFILES, SENSORS, SensorProfile, sensor_profile, shadow_mask
from affordgrasp.sim.world import World, WorldConfig

RS = PROFILES["realsense"]


@pytest.fixture(scope="module")
def box_frame():
    """A 12.6 x 7.6 x 9.9 cm box (seed 4 of the project's box generator) settled on the table, rendered clean."""
    world = World(WorldConfig())
    try:
        obj = build_object(world.client, "box", np.random.default_rng(4), (0.56, 0.04), 0.35, world.table_z)
        world.step(120)
        raw = world.render()
        yield world, obj, raw
    finally:
        world.close()


def _realsense(raw, seed=0, profile=RS):
    return profile.apply(raw.depth_m, raw.rgb, raw.intrinsics.fx, np.random.default_rng(seed)).astype(float)


def _line(ks, ys, kq):
    a, b = np.polyfit(ks, ys, 1)
    return a * kq + b


def test_profiles_document_every_parameter():
    assert set(SENSORS) >= {"clean", "realsense"}
    for prof in PROFILES.values():
        for name, d in prof.describe().items():
            assert d["unit"] and d["source"], name
    assert "realsense" in RS.summary() and "perfect" in PROFILES["clean"].summary()
    with pytest.raises(InputError, match="choose one of: clean, realsense"):
        sensor_profile("kinect")
    with pytest.raises(ConfigError, match="clean, realsense"):
        WorldConfig(sensor="kinect")
    with pytest.raises(InputError):
        SensorProfile(shadow_side="up")
    assert WorldConfig(depth_noise=True).sensor == "realsense"  # the legacy switch maps to the profile


def test_holes_around_the_box(box_frame):
    world, obj, raw = box_frame
    z = _realsense(raw)
    box = raw.seg_body == obj.body_id
    vs, us = np.nonzero(box)
    region = np.zeros_like(box)
    region[vs.min() - 10:vs.max() + 11, us.min() - 10:us.max() + 11] = True
    lo, hi = RS.hole_fraction_range
    frac = float((z[region] == 0).mean())
    assert lo <= frac <= hi, frac
    # shadow bands: right of the box (the side away from the second imager), none on the left
    right, left = [], []
    for v in range(vs.min(), vs.max() + 1):
        row = np.nonzero(box[v])[0]
        if len(row) < 10:
            continue
        n = 0
        while z[v, row.max() + 1 + n] == 0:
            n += 1
        right.append(n)
        n = 0
        while z[v, row.min() - 1 - n] == 0:
            n += 1
        left.append(n)
    right, left = np.array(right), np.array(left)
    assert (right > 0).mean() > 0.6 and (left > 0).mean() < 0.05
    b_lo, b_hi = RS.shadow_band_px
    assert b_lo <= np.median(right[right > 0]) <= b_hi


def test_shadow_geometry_exact():
    z = np.full((20, 60), 0.8, dtype=np.float32)
    z[5:15, 20:30] = 0.7  # a step 10 cm nearer: disparity 457 * 0.05 * (1/0.7 - 1/0.8) = 4.08 px
    hidden = shadow_mask(z, 457.0, 0.05, "right")
    assert hidden[5:15, 30:34].all() and not hidden[5:15, 34:].any()
    assert not hidden[:5].any() and not hidden[15:].any() and not hidden[:, :30].any()
    assert np.array_equal(shadow_mask(z, 457.0, 0.05, "left")[:, ::-1], shadow_mask(z[:, ::-1], 457.0, 0.05))


def test_ramp_width_at_the_box_edge(box_frame):
    """Across the box's far top edge (a clean step of 15 cm onto the table behind), the sensor's depth is a ramp."""
    world, obj, raw = box_frame
    z0 = raw.depth_m.astype(float)
    box = raw.seg_body == obj.body_id
    us = np.nonzero(box.any(axis=0))[0]
    ks = np.arange(-12, 13)
    bgk, fgk = ks[ks <= -5], ks[ks >= 5]
    widths = []
    for seed in range(3):
        z = _realsense(raw, seed)
        prof, prof0 = [], []
        for u in range(us.min() + 5, us.max() - 4):
            e = np.nonzero(box[:, u])[0].min()
            bg = _line(bgk, z0[e + bgk, u], ks)  # the table behind, extrapolated across the edge
            fg = _line(fgk, z0[e + fgk, u], ks)  # the box top
            if np.min(bg - fg) < 0.03:
                continue
            c = (z[e + ks, u] - bg) / (fg - bg)
            c[z[e + ks, u] == 0] = np.nan
            prof.append(c)
            prof0.append((z0[e + ks, u] - bg) / (fg - bg))
        assert len(prof) > 30

        def width(m):  # 10-90 % rise of the median profile, as the full width of a linear ramp
            def cross(level):
                i = np.nonzero(m >= level)[0][0]
                return ks[i - 1] + (level - m[i - 1]) / (m[i] - m[i - 1])
            return (cross(0.9) - cross(0.1)) / 0.8

        assert width(np.median(np.array(prof0), axis=0)) <= 1.5  # the rendered edge is a step
        widths.append(width(np.nanmedian(np.array(prof), axis=0)))
    assert abs(np.mean(widths) - RS.ramp_px) <= 1.0, widths
    assert all(5 <= w <= 15 for w in widths)


def test_flat_table_noise(box_frame):
    """Residual std of a plane fitted to the table = the profile's range-dependent axial noise (+ quantisation)."""
    world, obj, raw = box_frame
    K = raw.intrinsics
    z0 = raw.depth_m.astype(float)
    box = raw.seg_body == obj.body_id
    for seed in range(2):
        z = _realsense(raw, seed)
        table = (raw.seg_body == world.table_id) & ~ndi.binary_dilation(box, iterations=20) & (z > 0)
        v, u = np.nonzero(table)
        pts = np.c_[(u - K.cx) / K.fx * z[v, u], (v - K.cy) / K.fy * z[v, u], z[v, u]]
        c = pts.mean(axis=0)
        n = np.linalg.svd(pts - c, full_matrices=False)[2][2]
        res = float(((pts - c) @ n).std())
        # expected: axial sigma(z) along each pixel's ray, projected on the plane normal
        zc = z0[v, u]
        ray_on_n = np.abs(np.c_[(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(zc)] @ n)
        expected = float(np.sqrt(np.mean((RS.sigma_m(zc) ** 2 + RS.quant_m ** 2 / 12) * ray_on_n ** 2)))
        assert abs(res / expected - 1) < 0.08, (res, expected)
        assert 0.7 < np.median(zc) < 0.9  # the simulated table is ~0.8 m away: sigma ~2.6 mm * (0.8/0.5)^2
    mm = z[z > 0] * 1000
    assert np.abs(mm - np.rint(mm)).max() < 1e-3  # 1 mm steps (to float32 precision)


def test_dropouts_on_dark_and_metal_not_on_matte(box_frame):
    world, obj, raw = box_frame
    box = raw.seg_body == obj.body_id
    inner = ndi.binary_erosion(box, iterations=6)
    assert (_realsense(raw)[inner] == 0).mean() < 0.01  # a light matte box: no dropouts inside
    for rgba, lo, hi in (((0.08, 0.08, 0.08, 1), 0.03, 0.10),  # black: the real frame's 6 % at luma 0.05-0.1
                         ((0.72, 0.74, 0.78, 1), RS.metal_drop_prob - 0.08, RS.metal_drop_prob + 0.08)):
        p.changeVisualShape(obj.body_id, -1, rgbaColor=list(rgba), physicsClientId=world.client)
        try:
            r2 = world.render()
        finally:
            p.changeVisualShape(obj.body_id, -1, rgbaColor=obj.params["part_rgba"]["body"],
                                physicsClientId=world.client)
        rates = [(_realsense(r2, s)[inner] == 0).mean() for s in range(3)]
        assert lo <= np.mean(rates) <= hi, (rgba, rates)


def test_thin_parts_drop_out():
    z = np.full((40, 80), 0.8, dtype=np.float32)
    z[10:30, 20:22] = 0.75  # a bar 2 px wide standing 5 cm out
    z[10:30, 50:60] = 0.75  # a block 10 px wide
    rgb = np.full((40, 80, 3), 180, dtype=np.uint8)  # light, warm: no dark or metal dropouts
    rgb[..., 2] = 120
    prob = RS.dropout_probability(z, rgb, scale_px=640)
    assert np.allclose(prob[10:30, 20:22], RS.thin_drop_prob)
    assert not prob[:, 40:].any() and not prob[:, :19].any()


def test_deterministic_by_seed_and_scene_seed(box_frame):
    world, obj, raw = box_frame
    a, b, c = _realsense(raw, 7), _realsense(raw, 7), _realsense(raw, 8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    cfg = WorldConfig(image_width=160, image_height=120, sensor="realsense")
    s1, s2 = make_scene("single", "mug", 3, cfg), make_scene("single", "mug", 3, cfg)
    try:
        d1 = s1.render().observation.depth_m
        assert np.array_equal(d1, s1.render().observation.depth_m)
        assert np.array_equal(d1, s2.render().observation.depth_m)
        assert (d1 == 0).any()
    finally:
        s1.close()
        s2.close()


def test_clean_is_the_rendered_depth_bit_for_bit(box_frame):
    """``clean`` gives exactly the renderer's depth, computed here from PyBullet's z-buffer as before sensors."""
    world, obj, raw = box_frame
    cam = world.camera
    assert cam.sensor.ideal and cam.sensor.name == "clean"
    _, _, _, zbuf, _ = p.getCameraImage(
        cam.width, cam.height, viewMatrix=cam._view, projectionMatrix=cam._proj, renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX, lightDirection=cam.light_direction, shadow=0,
        lightAmbientCoeff=0.55, lightDiffuseCoeff=0.5, lightSpecularCoeff=0.08, physicsClientId=world.client)
    zbuf = np.asarray(zbuf, dtype=np.float64).reshape(cam.height, cam.width)
    f, n = cam.far_m, cam.near_m
    assert np.array_equal(raw.depth_m, (f * n / (f - (f - n) * zbuf)).astype(np.float32))
    # the camera with the realsense profile = the clean render passed through the model
    cam.sensor = RS
    try:
        noisy = world.render(np.random.default_rng(5))
    finally:
        cam.sensor = PROFILES["clean"]
    assert np.array_equal(noisy.depth_m, _realsense(raw, 5).astype(np.float32))
    assert np.array_equal(noisy.rgb, raw.rgb) and np.array_equal(noisy.seg_body, raw.seg_body)


def test_profile_is_a_frozen_dataclass():
    with pytest.raises(dataclasses.FrozenInstanceError):
        RS.ramp_px = 3  # type: ignore[misc]
    custom = dataclasses.replace(RS, name="quiet", noise_sigma_ref_m=0.0)
    assert custom.noise_sigma_ref_m == 0.0 and RS.noise_sigma_ref_m > 0


@pytest.mark.slow
def test_added_render_time_is_a_small_part_of_the_render(box_frame):
    """Timed against the clean 640x480 render in the same run (a ratio, robust to a loaded machine): the render
    takes ~80 ms here, so 0.25 of it is the 20 ms budget."""
    world, obj, raw = box_frame

    def best(fn, n):
        ts = []
        for i in range(n):
            t0 = time.perf_counter()
            fn(i)
            ts.append(time.perf_counter() - t0)
        return min(ts)

    t_render = best(lambda i: world.render(), 5)
    t_sensor = best(lambda i: _realsense(raw, i), 10)
    assert t_sensor < 0.25 * t_render, f"sensor {t_sensor * 1e3:.1f} ms, render {t_render * 1e3:.1f} ms"
