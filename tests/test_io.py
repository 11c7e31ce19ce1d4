"""Reading user files: RGB, depth (.npy metres, 16-bit PNG with a scale), masks, camera; clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from affordgrasp.errors import InputError
from affordgrasp.io import load_observation, read_depth, read_mask, read_rgb


def _camera(path, w=8, h=6, **extra):
    path.write_text(json.dumps({"width": w, "height": h, "fx": 10.0, "fy": 10.0, "cx": w / 2, "cy": h / 2, **extra}))
    return path


def test_read_rgb_modes(tmp_path):
    Image.fromarray(np.full((6, 8), 7, np.uint8)).save(tmp_path / "g.png")
    Image.fromarray(np.full((6, 8, 4), 9, np.uint8)).save(tmp_path / "a.png")
    assert read_rgb(tmp_path / "g.png").shape == (6, 8, 3)
    rgba = read_rgb(tmp_path / "a.png")
    assert rgba.shape == (6, 8, 3) and rgba.dtype == np.uint8 and rgba.max() == 9
    with pytest.raises(InputError, match="not found"):
        read_rgb(tmp_path / "none.png")


def test_read_depth_npy_and_png_scales(tmp_path):
    d = np.linspace(0.3, 2.0, 48, dtype=np.float32).reshape(6, 8)
    np.save(tmp_path / "d.npy", d)
    assert np.array_equal(read_depth(tmp_path / "d.npy"), d)
    np.save(tmp_path / "d3.npy", d[..., None])
    assert read_depth(tmp_path / "d3.npy").shape == (6, 8)
    for scale in (1000.0, 4000.0):
        Image.fromarray(np.round(d * scale).astype(np.uint16)).save(tmp_path / "d.png")
        got = read_depth(tmp_path / "d.png", scale)
        assert got.dtype == np.float32 and np.allclose(got, d, atol=0.5 / scale + 1e-6)


@pytest.mark.parametrize("make,word", [
    (lambda p: Image.fromarray(np.full((6, 8), 5, np.uint8)).save(p / "x.png"), "8-bit"),
    (lambda p: Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(p / "x.png"), "single-channel"),
    (lambda p: (p / "x.png").write_text("garbage"), "cannot read"),
    (lambda p: np.save(p / "x.npy", np.zeros((2, 3, 4))), "2-D"),
    (lambda p: np.save(p / "x.npy", np.array(["a", "b"])), "numeric"),
])
def test_read_depth_errors(tmp_path, make, word):
    make(tmp_path)
    f = next(tmp_path.iterdir())
    with pytest.raises(InputError, match=word):
        read_depth(f)


def test_read_depth_scale_and_missing(tmp_path):
    Image.fromarray(np.ones((6, 8), np.uint16)).save(tmp_path / "d.png")
    with pytest.raises(InputError, match="depth-scale"):
        read_depth(tmp_path / "d.png", 0.0)
    with pytest.raises(InputError, match="not found"):
        read_depth(tmp_path / "none.npy")


def test_read_mask(tmp_path):
    m = np.zeros((6, 8, 3), np.uint8)
    m[1:3, 2:5, 1] = 200
    Image.fromarray(m).save(tmp_path / "m.png")
    got = read_mask(tmp_path / "m.png", (6, 8))
    assert got.dtype == bool and got.sum() == 6
    with pytest.raises(InputError, match="8x6 but the depth image is 4x3"):
        read_mask(tmp_path / "m.png", (3, 4), "--part-mask")


def test_load_observation_checks(tmp_path):
    Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(tmp_path / "rgb.png")
    Image.fromarray(np.zeros((3, 4, 3), np.uint8)).save(tmp_path / "small.png")
    np.save(tmp_path / "d.npy", np.ones((6, 8), np.float32))
    np.save(tmp_path / "z.npy", np.zeros((6, 8), np.float32))
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    cam = _camera(tmp_path / "cam.json", T_world_camera=T.tolist())
    obs = load_observation(tmp_path / "rgb.png", tmp_path / "d.npy", cam)
    assert obs.rgb.shape == (6, 8, 3) and np.allclose(obs.T_world_camera, T) and obs.intrinsics.fx == 10.0
    with pytest.raises(InputError, match="4x3"):
        load_observation(tmp_path / "small.png", tmp_path / "d.npy", cam)
    with pytest.raises(InputError, match="no valid pixels"):
        load_observation(tmp_path / "rgb.png", tmp_path / "z.npy", cam)
    (tmp_path / "nointr.json").write_text(json.dumps({"width": 8, "height": 6}))
    with pytest.raises(InputError, match="lacks intrinsics"):
        load_observation(tmp_path / "rgb.png", tmp_path / "d.npy", tmp_path / "nointr.json")
    with pytest.raises(InputError, match="intrinsics are for 16x6"):
        load_observation(tmp_path / "rgb.png", tmp_path / "d.npy", _camera(tmp_path / "c2.json", w=16))
