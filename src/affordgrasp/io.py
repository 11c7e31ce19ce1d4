"""Reading user files (RGB, depth, camera, masks) with clear errors, and writing plan outputs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from .errors import InputError
from .types import CameraIntrinsics, Observation, depth_to_points_cam, load_camera_json

#: Largest image (width x height) the readers decode, checked from the file header before decoding
#: (a small compressed file can declare a huge image: a decompression bomb). 2**26 = 8192 x 8192.
MAX_PIXELS = 1 << 26


def _decode_failed(what: str, path: Path, e: BaseException) -> InputError:
    msg = " ".join(str(e).split()) or type(e).__name__
    return InputError(f"cannot read {what} {path}: {msg}")


def _check_pixels(what: str, path: Path, width: int, height: int, max_pixels: int) -> None:
    if width * height > max_pixels:
        raise InputError(f"{what} {path} is {width}x{height} = {width * height} pixels, over the limit of "
                         f"{max_pixels} pixels")


def open_image(path: str | Path, what: str = "image", max_pixels: int = MAX_PIXELS) -> Image.Image:
    """Open and decode an image file, with one-line InputErrors naming ``what``.

    The image's size is checked against ``max_pixels`` (width x height) from its header,
    before any pixel is decoded.
    """
    path = Path(path)
    try:
        im = Image.open(path)
    except FileNotFoundError:
        raise InputError(f"{what} not found: {path}") from None
    except Image.DecompressionBombError as e:  # Pillow's own limit, hit while reading the header
        raise InputError(f"{what} {path} is too large to decode ({e})") from None
    except Exception as e:  # noqa: BLE001 - image plugins raise many types on corrupt data; all mean bad input
        raise _decode_failed(what, path, e) from None
    try:
        _check_pixels(what, path, im.width, im.height, max_pixels)
        if im.width < 1 or im.height < 1:
            raise InputError(f"{what} {path} is empty ({im.width}x{im.height} pixels)")
        im.load()
    except InputError:
        im.close()
        raise
    except Exception as e:  # noqa: BLE001 - decoders raise OSError, ValueError, SyntaxError, EOFError, ...
        im.close()
        raise _decode_failed(what, path, e) from None
    return im


def _as_array(im: Image.Image, what: str, path: Path, mode: str | None = None) -> np.ndarray:
    try:
        return np.asarray(im.convert(mode) if mode else im)
    except Exception as e:  # noqa: BLE001 - an exotic mode Pillow cannot convert: bad input
        raise InputError(f"cannot read {what} {path}: image mode {im.mode!r} is not supported ({e})") from None


def read_rgb(path: str | Path, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """(H, W, 3) uint8 from an image file (PNG/JPEG; alpha dropped, grey expanded)."""
    path = Path(path)
    return np.asarray(_as_array(open_image(path, "image", max_pixels), "image", path, "RGB"), dtype=np.uint8)


def _read_npy(path: Path, what: str, max_pixels: int) -> np.ndarray:
    """A numeric ``.npy`` array; its header (shape, dtype) is checked before the data is read."""
    try:
        # memory-mapped: the header is parsed and checked against the file size, no data read yet
        d = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - numpy's header parser raises ValueError, EOFError, SyntaxError,
        raise _decode_failed(what, path, e) from None  # tokenize.TokenError, ... on corrupt files
    if not isinstance(d, np.ndarray):
        raise InputError(f"cannot read {what} {path}: not a single .npy array")
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2 or not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        raise InputError(f"{what} {path} must be a 2-D numeric (real-valued) array, got shape {d.shape} "
                         f"dtype {d.dtype}")
    _check_pixels(what, path, d.shape[1], d.shape[0], max_pixels)
    if d.shape[0] < 1 or d.shape[1] < 1:
        raise InputError(f"{what} {path} is empty (shape {d.shape})")
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # out-of-range values become inf: no reading
            return np.array(d, dtype=np.float32)
    except (ValueError, OSError) as e:
        raise _decode_failed(what, path, e) from None


def read_depth(path: str | Path, depth_scale: float = 1000.0, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """(H, W) float32 metres from ``.npy`` (metres) or a 16-bit PNG (units per metre = ``depth_scale``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"depth file not found: {path}")
    if path.suffix.lower() == ".npy":
        return _read_npy(path, "depth", max_pixels)
    if (isinstance(depth_scale, bool) or not isinstance(depth_scale, (int, float, np.floating, np.integer))
            or not np.isfinite(depth_scale) or depth_scale <= 0):
        raise InputError("--depth-scale must be a positive number (depth units per metre)")
    a = _as_array(open_image(path, "depth image", max_pixels), "depth image", path)
    if a.ndim != 2:
        raise InputError(f"depth image {path} must be single-channel (16-bit PNG), got shape {a.shape}")
    if a.dtype in (np.uint8, np.int8, np.bool_):
        raise InputError(f"depth image {path} is {'1' if a.dtype == np.bool_ else '8'}-bit; expected a 16-bit PNG "
                         "(or .npy in metres)")
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise InputError(f"depth image {path} holds {a.dtype} values; expected a 16-bit PNG (or .npy in metres)")
    return (a.astype(np.float32) / float(depth_scale)).astype(np.float32)


def read_mask(path: str | Path, shape: tuple[int, int] | None = None, what: str = "mask",
              max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """(H, W) bool: any nonzero pixel is inside."""
    path = Path(path)
    a = _as_array(open_image(path, what, max_pixels), what, path)
    if a.ndim == 3:
        a = a[..., :3].max(axis=2)
    if a.ndim != 2:
        raise InputError(f"{what} {path} must be a 2-D image, got shape {a.shape}")
    m = a != 0
    if shape is not None and m.shape != tuple(shape):
        raise InputError(f"{what} {path} is {m.shape[1]}x{m.shape[0]} but the depth image is {shape[1]}x{shape[0]}")
    return m


def read_camera(path: str | Path) -> tuple[CameraIntrinsics, np.ndarray | None]:
    """:func:`~affordgrasp.types.load_camera_json` with every malformed value as an InputError
    (a non-UTF-8 file, ``Infinity`` for a size, a ragged or non-numeric ``T_world_camera``,
    nesting too deep for the JSON parser)."""
    path = Path(path)
    try:
        return load_camera_json(path)
    except InputError:
        raise
    except (ValueError, TypeError, OverflowError, RecursionError) as e:
        msg = " ".join(str(e).split())[:200] or type(e).__name__
        raise InputError(f"camera file {path}: bad value ({type(e).__name__}: {msg})") from None


def load_observation(rgb_path, depth_path, camera_path, depth_scale: float = 1000.0,
                     max_pixels: int = MAX_PIXELS) -> Observation:
    """An Observation from files, checking that sizes agree and depth is usable; images larger
    than ``max_pixels`` (width x height) are refused before they are decoded."""
    rgb = read_rgb(rgb_path, max_pixels)
    depth = read_depth(depth_path, depth_scale, max_pixels)
    intr, T = read_camera(camera_path)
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
