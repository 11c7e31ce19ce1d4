"""Reading user files (RGB, depth, camera, masks) with clear errors, and writing plan outputs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import InputError
from .types import Observation, depth_to_points_cam, load_camera_json


def open_image(path: str | Path, what: str = "image") -> Image.Image:
    """Open and decode an image file, with one-line InputErrors naming ``what``."""
    path = Path(path)
    try:
        im = Image.open(path)
        im.load()
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except (UnidentifiedImageError, OSError) as e:
        raise InputError(f"cannot read {what} {path}: {e}") from None
    return im


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 from an image file (PNG/JPEG; alpha dropped, grey expanded)."""
    return np.asarray(open_image(path, "image").convert("RGB"), dtype=np.uint8)


def read_depth(path: str | Path, depth_scale: float = 1000.0) -> np.ndarray:
    """(H, W) float32 metres from ``.npy`` (metres) or a 16-bit PNG (units per metre = ``depth_scale``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"depth file not found: {path}")
    if path.suffix.lower() == ".npy":
        try:
            d = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise InputError(f"cannot read depth {path}: {e}") from None
        d = np.asarray(d)
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[..., 0]
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.number):
            raise InputError(f"depth {path} must be a 2-D numeric array, got shape {d.shape} dtype {d.dtype}")
        return d.astype(np.float32)
    if depth_scale <= 0 or not np.isfinite(depth_scale):
        raise InputError("--depth-scale must be a positive number (depth units per metre)")
    try:
        im = Image.open(path)
        im.load()
    except (UnidentifiedImageError, OSError) as e:
        raise InputError(f"cannot read depth image {path}: {e}") from None
    a = np.asarray(im)
    if a.ndim != 2:
        raise InputError(f"depth image {path} must be single-channel (16-bit PNG), got shape {a.shape}")
    if a.dtype == np.uint8:
        raise InputError(f"depth image {path} is 8-bit; expected a 16-bit PNG (or .npy in metres)")
    return (a.astype(np.float32) / float(depth_scale)).astype(np.float32)


def read_mask(path: str | Path, shape: tuple[int, int] | None = None, what: str = "mask") -> np.ndarray:
    """(H, W) bool: any nonzero pixel is inside."""
    path = Path(path)
    a = np.asarray(open_image(path, what))
    if a.ndim == 3:
        a = a[..., :3].max(axis=2)
    m = a != 0
    if shape is not None and m.shape != tuple(shape):
        raise InputError(f"{what} {path} is {m.shape[1]}x{m.shape[0]} but the depth image is {shape[1]}x{shape[0]}")
    return m


def load_observation(rgb_path, depth_path, camera_path, depth_scale: float = 1000.0) -> Observation:
    """An Observation from files, checking that sizes agree and depth is usable."""
    rgb = read_rgb(rgb_path)
    depth = read_depth(depth_path, depth_scale)
    intr, T = load_camera_json(camera_path)
    if rgb.shape[:2] != depth.shape:
        raise InputError(f"rgb {rgb_path} is {rgb.shape[1]}x{rgb.shape[0]} but depth {depth_path} is "
                         f"{depth.shape[1]}x{depth.shape[0]}")
    return Observation(rgb, depth, intr, T)


def colours_for_points(obs: Observation) -> np.ndarray:
    v, u = np.nonzero(obs.valid_depth)
    return obs.rgb[v, u]


def write_plan_outputs(result, out_dir: str | Path, title: str = "") -> dict[str, Path]:
    """Write grasp.json, overlay.png and grasp.html for a PlanResult; returns the paths."""
    from .viz import draw_overlay, write_grasp_html

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"grasp": out / "grasp.json", "overlay": out / "overlay.png", "html": out / "grasp.html"}
    paths["grasp"].write_text(json.dumps(result.to_json(), indent=2))
    obs = result.observation
    draw_overlay(obs.rgb, obs.intrinsics, result.grounding, result.grasps, title=title).save(paths["overlay"])
    pts, pix = depth_to_points_cam(obs.depth_m, obs.intrinsics, return_pixels=True)
    cols = obs.rgb[pix[:, 0], pix[:, 1]]
    part_pts = None
    if result.grounding is not None and result.grounding.part_mask.any():
        part_pts = obs.points_cam(result.grounding.part_mask & obs.valid_depth)
    write_grasp_html(paths["html"], pts, cols, result.grasps, part_pts, title=title)
    return paths


def json_default(o: Any):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")
