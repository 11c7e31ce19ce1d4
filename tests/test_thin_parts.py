"""Thin parts on noisy depth: enclosure of a part lying on the table, the upright-part axis frames,
side approaches from the reachable directions, the table height on noisy points and the palm test's
stray-point count (no simulator)."""

import numpy as np
import pytest

from affordgrasp.cloud import gravity_in_camera
from affordgrasp.errors import ConfigError
from affordgrasp.grasping.antipodal import (
    AntipodalConfig,
    AntipodalGenerator,
    side_directions,
    upright_axis_frames,
)
from affordgrasp.grasping.base import GraspContext
from affordgrasp.grasping.collision import PANDA_HAND, enclosure_fraction
from affordgrasp.testing import look_at_camera
from affordgrasp.types import invert_transform, transform_points

T_WC = look_at_camera([0.0, -0.45, 0.55], [0.0, 0.0, 0.0])
T_CW = invert_transform(T_WC)


def _to_cam(pts_world: np.ndarray) -> np.ndarray:
    return transform_points(T_CW, pts_world)


def _bar_points(height=0.016, width=0.016, length=0.12, step=0.002, noise_m=0.0, seed=0) -> np.ndarray:
    """World points of the visible faces (top, and the side towards the camera at -y) of a bar lying
    along x on the table (z = 0), with Gaussian noise."""
    xs = np.arange(-length / 2, length / 2, step)
    ys = np.arange(-width / 2, width / 2, step)
    zs = np.arange(step, height, step)
    top = np.array([[x, y, height] for x in xs for y in ys])
    side = np.array([[x, -width / 2, z] for x in xs for z in zs])
    pts = np.concatenate([top, side])
    return pts + np.random.default_rng(seed).normal(0.0, noise_m, pts.shape)


def _vertical_grasp(centre_world: np.ndarray, closing_world=(0.0, 1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(1, 3, 3) camera-frame rotation of a top-down grasp closing along ``closing_world``, and its
    (1, 3) camera-frame fingertip centre."""
    R_w = np.stack([np.asarray(closing_world, float), np.cross([0, 0, -1.0], closing_world), [0, 0, -1.0]], axis=1)
    return (T_CW[:3, :3] @ R_w)[None], _to_cam(np.asarray(centre_world, float)[None])


def test_enclosure_low_grasp_full_and_grasp_on_the_top_low():
    pts = _to_cam(_bar_points())
    open_m = np.array([0.04])
    # fingertips 1 mm above the table: the whole cross-section between the pads
    R, c = _vertical_grasp([0.0, 0.0, 0.001 + PANDA_HAND.finger_z_m[1]])
    assert enclosure_fraction(R, c, open_m, pts)[0] > 0.95
    # fingertips at the top of the bar: the part lies past them
    R, c = _vertical_grasp([0.0, 0.0, 0.016 + PANDA_HAND.finger_z_m[1]])
    assert enclosure_fraction(R, c, open_m, pts)[0] < 0.3
    # nothing near: no evidence, 1.0
    R, c = _vertical_grasp([0.5, 0.5, 0.1])
    assert enclosure_fraction(R, c, open_m, pts)[0] == 1.0


def test_generator_reaches_down_around_a_noisy_bar_lying_on_the_table():
    rng = np.random.default_rng(1)
    bar = _bar_points(noise_m=0.006, seed=2)
    gx, gy = np.meshgrid(np.linspace(-0.15, 0.15, 100), np.linspace(-0.15, 0.15, 100))
    table = np.stack([gx.ravel(), gy.ravel(), rng.normal(0.0, 0.006, gx.size)], axis=1)
    table = table[~((np.abs(table[:, 0]) < 0.062) & (np.abs(table[:, 1]) < 0.01))]
    ctx = GraspContext(_to_cam(bar), _to_cam(np.concatenate([table, bar])), T_WC)
    g = AntipodalGenerator().propose(ctx)
    assert len(g), g.info
    tips_world = transform_points(T_WC, g.centers + PANDA_HAND.finger_z_m[1] * g.approach)
    # the best grasps reach down to the lower half of the 16 mm bar, not its noisy top (before the
    # enclosure test the best one stopped 18.6 mm above the table)
    assert np.all(tips_world[:3, 2] < 0.008), tips_world[:3, 2]


def _stem_points(radius=0.005, z0=0.01, z1=0.06, noise_m=0.0, seed=0) -> np.ndarray:
    """World points of the half of a vertical cylinder at the origin that faces the camera (-y)."""
    ang = np.linspace(np.pi, 2 * np.pi, 12)
    zs = np.arange(z0, z1, 0.002)
    pts = np.array([[radius * np.cos(a), radius * np.sin(a), z] for a in ang for z in zs])
    return pts + np.random.default_rng(seed).normal(0.0, noise_m, pts.shape)


@pytest.mark.parametrize("noise_m", [0.0, 0.002])
def test_upright_axis_frames_centre_on_the_stem_axis(noise_m):
    cfg = AntipodalConfig()
    g = gravity_in_camera(T_WC)
    dirs = _to_cam(np.array([[1.0, 0, 0], [0, 1.0, 0]]) + T_WC[:3, 3]) - _to_cam(T_WC[:3, 3][None])
    R, c = upright_axis_frames(_to_cam(_stem_points(noise_m=noise_m)), g, cfg, dirs)
    assert len(R) == cfg.upright_stations * len(dirs) * len(cfg.side_elevations_deg)
    cw = transform_points(T_WC, c)
    assert np.all(np.linalg.norm(cw[:, :2], axis=1) < 0.004), cw[:, :2]
    # fingers close horizontally
    assert np.all(np.abs(transform_points(T_WC, c + R[:, :, 0])[:, 2] - cw[:, 2]) < 1e-6)
    # a bar lying on the table is not upright
    assert len(upright_axis_frames(_to_cam(_bar_points()), g, cfg, dirs)[0]) == 0


def test_side_directions_come_from_the_reachable_cone():
    cfg = AntipodalConfig()
    g = gravity_in_camera(T_WC)
    ref = np.cross(g, [1.0, 0.0, 0.0])
    ref /= np.linalg.norm(ref)
    centre = _to_cam(np.array([[0.0, 0.0, 0.03]]))[0]
    assert len(side_directions(None, cfg, g, ref, centre)) == cfg.side_azimuths

    def reach_from_plus_x(T_camera_grasp):  # approaching towards -x in the world only
        return (T_WC[:3, :3] @ T_camera_grasp[:3, 2])[0] < -0.3

    dirs = side_directions(reach_from_plus_x, cfg, g, ref, centre)
    dw = dirs @ T_WC[:3, :3].T
    assert 0 < len(dirs) < cfg.side_probe_azimuths and np.all(dw[:, 0] < 0), dw
    # no direction reachable: all round
    assert len(side_directions(lambda T: False, cfg, g, ref, centre)) == cfg.side_azimuths


def _bar_scene(noise_m: float, extra_world: np.ndarray | None = None) -> GraspContext:
    rng = np.random.default_rng(1)
    bar = _bar_points(noise_m=noise_m, seed=2)
    gx, gy = np.meshgrid(np.linspace(-0.15, 0.15, 100), np.linspace(-0.15, 0.15, 100))
    table = np.stack([gx.ravel(), gy.ravel(), rng.normal(0.0, noise_m, gx.size)], axis=1)
    table = table[~((np.abs(table[:, 0]) < 0.062) & (np.abs(table[:, 1]) < 0.01))]
    scene = np.concatenate([table, bar] + ([] if extra_world is None else [extra_world]))
    return GraspContext(_to_cam(bar), _to_cam(scene), T_WC)


def _palm_strays(g) -> np.ndarray:
    """World points: 4 isolated points inside the palm box of the best grasp of ``g``, clear of its
    finger boxes and their approach sweep (local |y| > finger half-width), 1-3 cm apart."""
    R, c = g.poses[0, :3, :3], g.centers[0]
    z_mid = 0.5 * sum(PANDA_HAND.palm_z_m)
    local = np.array([[x, y, z_mid] for x in (-0.005, 0.005) for y in (-0.015, 0.015)])
    return transform_points(T_WC, c[None] + local @ R.T)


@pytest.mark.parametrize("noise_m", [0.0, 0.006])
def test_palm_ignores_a_few_stray_points_on_noisy_depth_only(noise_m):
    # on noisy depth a handful of stray points in the palm box (noise spikes) is no collision
    # (``noisy_palm_min_points``); on exact depth a single point still is
    gen = AntipodalGenerator()
    ref = gen.propose(_bar_scene(noise_m))
    assert len(ref), ref.info
    strays = _palm_strays(ref)
    got = gen.propose(_bar_scene(noise_m, strays))
    strict = AntipodalGenerator(noisy_palm_min_points=0).propose(_bar_scene(noise_m, strays))

    def same_best(a) -> bool:  # within 1 mm and 1e-3 of the rotation: the scene's subsample may move it
        return len(a) > 0 and np.allclose(a.poses[0], ref.poses[0], atol=1e-3)

    # the strict generator loses the reference's best grasp on both: the points are in its palm
    assert not same_best(strict)
    assert same_best(got) == (noise_m > 0)


def test_negative_collision_counts_are_refused():
    with pytest.raises(ConfigError):
        AntipodalConfig(noisy_palm_min_points=-1)
