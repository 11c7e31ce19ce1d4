"""Pictures: 2D overlay (size, tinted part mask, visible gripper), self-contained 3D HTML, GIF."""

from __future__ import annotations

import numpy as np
from PIL import Image

from affordgrasp.types import (
    GRIPPER_DEPTH_M,
    CameraIntrinsics,
    Grasps,
    Grounding,
    grasp_pose_from_center,
)
from affordgrasp.viz import draw_overlay, gripper_boxes, write_gif, write_grasp_html

INTR = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)


def _scene():
    rgb = np.full((240, 320, 3), 120, np.uint8)
    obj = np.zeros((240, 320), bool)
    obj[80:160, 100:220] = True
    part = np.zeros_like(obj)
    part[100:140, 180:220] = True
    g = Grounding(Grounding.box_from_mask(obj), obj, part, {}, "mug", "handle")
    return rgb, g


def _grasps(approach):
    centre = np.array([0.05, 0.0, 0.5])  # projects to (189.5, 119.5): on the part
    closing = np.array([1.0, 0.0, 0.0]) if abs(approach[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    T = grasp_pose_from_center(centre, np.asarray(approach, float), closing)
    return Grasps(T[None], [0.03], [0.9], np.full((1, 2, 3), np.nan))


def test_overlay_size_tint_and_gripper():
    rgb, g = _scene()
    # approach along the viewing ray: the worst case for a line drawing (the skeleton collapses)
    grasps = _grasps([0.0, 0.0, 1.0])
    assert np.allclose(grasps.centers[0], [0.05, 0.0, 0.5])
    im = np.asarray(draw_overlay(rgb, INTR, g, grasps, title="test"))
    assert im.shape == rgb.shape
    assert np.all(im[200:230, 20:60] == 120)  # untouched background
    part_px = im[g.part_mask].astype(int)
    assert (part_px[:, 1] > part_px[:, 0] + 40).mean() > 0.5  # part tinted green where not drawn over
    red = (im[..., 0] > 200) & (im[..., 1] < 60) & (im[..., 2] < 60)
    assert red.sum() >= 30, "the chosen gripper is not visibly drawn"
    ys, xs = np.nonzero(red)
    assert abs(xs.mean() - 189.5) < 15 and abs(ys.mean() - 119.5) < 15
    # white fingertip-centre dot at the projected centre
    assert (im[118:122, 188:192] > 230).all(axis=2).any()


def test_overlay_without_grounding_or_grasps():
    rgb, _ = _scene()
    im = draw_overlay(rgb, INTR, None, None)
    assert im.size == (320, 240) and np.array_equal(np.asarray(im), rgb)


def test_gripper_boxes_fingers_apart():
    T = np.eye(4)
    b = gripper_boxes(T, 0.04)
    assert b.shape == (3, 8, 3)
    assert np.isclose(b[0, :, 0].max(), -0.02) and np.isclose(b[1, :, 0].min(), 0.02)
    assert b[0, :, 2].max() > GRIPPER_DEPTH_M


def test_grasp_html_is_self_contained(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.1, 0.1, (500, 3)) + [0, 0, 0.5]
    cols = rng.integers(0, 255, (500, 3))
    p = tmp_path / "g.html"
    write_grasp_html(p, pts, cols, _grasps([0.0, 0.3, 1.0]), part_points_cam=pts[:50], title="t")
    html = p.read_text()
    assert "<html" in html[:200].lower() and html.rstrip().endswith("</html>") and "plotly" in html.lower()
    assert "scatter3d" in html and "chosen grasp" in html
    assert '<script src="http' not in html  # plotly.js is embedded, nothing fetched
    assert len(html) > 1_000_000


def test_gif_has_all_frames(tmp_path):
    frames = [np.full((24, 32, 3), 40 * i, np.uint8) for i in range(4)]
    write_gif(tmp_path / "a.gif", frames, fps=8)
    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 4 and im.size == (32, 24)
