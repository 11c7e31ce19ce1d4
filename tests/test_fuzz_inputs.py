"""Property-based fuzzing (hypothesis) of what users and remote servers hand us: RGB / depth / mask
files, camera files, and the OpenAI-compatible reply parser. Random bytes, corrupted images and
arrays of random shapes, dtypes and values must give a clear one-line InputError (the parser: its
``_BadReply``), never another exception."""

from __future__ import annotations

import io
import json
import math
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("hypothesis")

import hypothesis.extra.numpy as hnp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from affordgrasp.errors import InputError
from affordgrasp.io import load_observation, read_camera, read_depth, read_mask, read_rgb
from affordgrasp.reasoning.openai_vlm import OpenAIReasoner, _BadReply, parse_reply
from affordgrasp.types import Affordance, Observation

FUZZ = settings(max_examples=int(__import__("os").environ.get("FUZZ_EXAMPLES", 60)), deadline=None,
                derandomize=not __import__("os").environ.get("FUZZ_EXAMPLES"),
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
H, W = 6, 8
CAMERA = {"width": W, "height": H, "fx": 10.0, "fy": 10.0, "cx": 4.0, "cy": 3.0}


def _one_line_input_error(fn, *args):
    """``fn(*args)``, or an InputError with a one-line message; anything else fails the test."""
    try:
        return fn(*args)
    except InputError as e:
        msg = str(e)
        assert msg and "\n" not in msg, repr(msg)
        return None


def _write(data: bytes, name: str) -> Path:
    d = Path(tempfile.mkdtemp(prefix="fuzz-"))
    p = d / name
    p.write_bytes(data)
    return p


def _png(a: np.ndarray, fmt: str = "PNG", mode: str | None = None) -> bytes:
    buf = io.BytesIO()
    im = Image.fromarray(a)
    if mode:
        im = im.convert(mode)
    im.save(buf, format=fmt)
    return buf.getvalue()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


GOOD_RGB = _png(np.full((H, W, 3), 100, np.uint8))
GOOD_DEPTH = _npy(np.full((H, W), 0.8, np.float32))
GOOD_CAMERA = json.dumps(CAMERA).encode()


@st.composite
def corrupted(draw, data: bytes) -> bytes:
    """``data`` truncated, with bytes flipped, or with random bytes spliced in."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["cut", "flip", "splice"]))
        if op == "cut" and b:
            del b[draw(st.integers(0, len(b) - 1)):]
        elif op == "flip" and b:
            i = draw(st.integers(0, len(b) - 1))
            b[i] = draw(st.integers(0, 255))
        else:
            i = draw(st.integers(0, len(b)))
            b[i:i] = draw(st.binary(max_size=32))
    return bytes(b)


IMAGE_ARRAYS = st.one_of(
    hnp.arrays(np.uint8, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12)),
    hnp.arrays(np.uint8, st.tuples(st.integers(1, 12), st.integers(1, 12), st.sampled_from([3, 4]))),
    hnp.arrays(np.uint16, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12)),
    hnp.arrays(np.float32, hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=12)),
)


@st.composite
def image_files(draw) -> bytes:
    """An image of random size, dtype and mode in a random format, maybe corrupted."""
    a = draw(IMAGE_ARRAYS)
    fmt = draw(st.sampled_from(["PNG", "TIFF", "BMP", "GIF", "JPEG"]))
    mode = draw(st.sampled_from([None, "1", "L", "P", "I", "F", "LA", "RGBA", "CMYK", "YCbCr"]))
    try:
        data = _png(a, fmt, mode)
    except (OSError, ValueError, TypeError, KeyError):  # a combination Pillow cannot write
        data = _png(np.clip(np.nan_to_num(a[..., 0] if a.ndim == 3 else a), 0, 255).astype(np.uint8))
    return draw(st.one_of(st.just(data), corrupted(data)))


def _check_rgb(a):
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3


# ----------------------------------------------------------------------------- images

@FUZZ
@given(data=st.one_of(st.binary(max_size=200), image_files()))
def test_rgb_reader_never_raises_another_exception(data):
    out = _one_line_input_error(read_rgb, _write(data, "rgb.png"))
    if out is not None:
        _check_rgb(out)


@FUZZ
@given(data=st.one_of(st.binary(max_size=200), image_files()),
       shape=st.one_of(st.none(), st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_mask_reader_never_raises_another_exception(data, shape):
    m = _one_line_input_error(read_mask, _write(data, "mask.png"), shape, "part_mask")
    if m is not None:
        assert m.dtype == np.bool_ and m.ndim == 2 and (shape is None or m.shape == shape)


@FUZZ
@given(data=st.one_of(st.binary(max_size=200), image_files()),
       scale=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 10**6)))
def test_depth_image_reader_never_raises_another_exception(data, scale):
    d = _one_line_input_error(read_depth, _write(data, "depth.png"), scale)
    if d is not None:
        assert d.dtype == np.float32 and d.ndim == 2


@pytest.mark.slow
def test_decompression_bomb_is_refused_before_decoding():
    """A tiny PNG that declares 30000 x 30000 pixels (900 M): refused from its header."""
    im = Image.new("1", (30000, 30000))
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=True)
    assert len(buf.getvalue()) < 200_000
    p = _write(buf.getvalue(), "bomb.png")
    for reader in (read_rgb, lambda q: read_mask(q, None, "mask"), read_depth):
        with pytest.raises(InputError, match="pixels|too large"):
            reader(p)
    with pytest.raises(InputError, match="48 pixels, over the limit of 40 pixels"):
        read_rgb(_write(GOOD_RGB, "rgb.png"), 40)  # a configurable limit (6 x 8 = 48 > 40)
    assert read_rgb(_write(GOOD_RGB, "rgb.png"), 48).shape == (H, W, 3)


# ----------------------------------------------------------------------------- depth arrays

NPY_DTYPES = st.one_of(hnp.scalar_dtypes(), hnp.byte_string_dtypes(), hnp.unicode_string_dtypes(),
                       hnp.nested_dtypes(max_itemsize=32))


@pytest.mark.slow  # 4-5 s; test_depth_npy_random_and_corrupted_bytes fuzzes the reader in the fast tier
@FUZZ
@given(a=hnp.arrays(NPY_DTYPES, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=8)))
def test_depth_npy_of_random_shape_and_dtype(a):
    d = _one_line_input_error(read_depth, _write(_npy(a), "depth.npy"))
    if d is not None:
        assert d.dtype == np.float32 and d.ndim == 2 and d.size > 0


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), corrupted(GOOD_DEPTH)))
def test_depth_npy_random_and_corrupted_bytes(data):
    _one_line_input_error(read_depth, _write(data, "depth.npy"))


def test_depth_npy_header_claiming_a_huge_array_is_refused_without_reading():
    header = {"descr": "<f4", "fortran_order": False, "shape": (200_000, 200_000)}
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    with pytest.raises(InputError):
        read_depth(_write(buf.getvalue() + b"\0" * 64, "depth.npy"))


# ----------------------------------------------------------------------------- camera files

JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-(10**30), 10**30),
                         st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
JSON_VALUES = st.recursive(JSON_SCALARS, lambda kids: st.one_of(st.lists(kids, max_size=5),
                                                              st.dictionaries(st.text(max_size=6), kids,
                                                                              max_size=4)),
                           max_leaves=20)
CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "T_world_camera", "intrinsics")


@st.composite
def camera_documents(draw) -> bytes:
    doc = {k: v for k, v in CAMERA.items()}
    for k in draw(st.lists(st.sampled_from(CAMERA_KEYS), max_size=4)):
        if draw(st.booleans()):
            doc.pop(k, None)
        else:
            doc[k] = draw(JSON_VALUES)
    if draw(st.booleans()):
        doc["T_world_camera"] = draw(st.lists(st.lists(JSON_SCALARS, min_size=3, max_size=5),
                                              min_size=3, max_size=5))
    text = json.dumps(doc if draw(st.integers(0, 9)) else draw(JSON_VALUES))
    return draw(st.one_of(st.just(text.encode()), corrupted(text.encode())))


@FUZZ
@given(data=st.one_of(camera_documents(), st.binary(max_size=100)))
def test_camera_file_never_raises_another_exception(data):
    out = _one_line_input_error(read_camera, _write(data, "camera.json"))
    if out is not None:
        intr, T = out
        assert intr.width >= 1 and intr.height >= 1 and math.isfinite(intr.fx)
        assert T is None or (T.shape == (4, 4) and np.isfinite(T).all())


def test_camera_file_deeply_nested_or_not_utf8():
    for data in (b"[" * 100_000 + b"]" * 100_000, b'{"width": \xff\xfe}', b'{"width": Infinity}'):
        with pytest.raises(InputError, match="camera file"):
            read_camera(_write(data, "camera.json"))


# ----------------------------------------------------------------------------- whole observation

DEPTH_SHAPES = st.sampled_from([(H, W), (H, W, 1), (W, H), (H, W, 2)])


@FUZZ
@given(rgb=st.one_of(st.just(GOOD_RGB), image_files(), st.binary(max_size=64)),
       depth=st.one_of(st.just(GOOD_DEPTH), corrupted(GOOD_DEPTH),
                       hnp.arrays(np.float64, DEPTH_SHAPES, elements=st.floats(width=32)).map(_npy),
                       hnp.arrays(st.sampled_from([np.uint16, np.int32, np.float16]), DEPTH_SHAPES).map(_npy)),
       camera=st.one_of(st.just(GOOD_CAMERA), camera_documents()))
def test_load_observation_never_raises_another_exception(rgb, depth, camera):
    obs = _one_line_input_error(load_observation, _write(rgb, "rgb.png"), _write(depth, "depth.npy"),
                                _write(camera, "camera.json"))
    if obs is not None:
        assert isinstance(obs, Observation) and obs.valid_depth.any()


def test_load_observation_good_files():
    obs = load_observation(_write(GOOD_RGB, "rgb.png"), _write(GOOD_DEPTH, "depth.npy"),
                           _write(GOOD_CAMERA, "camera.json"))
    assert obs.rgb.shape == (H, W, 3) and obs.depth_m.shape == (H, W)


# ----------------------------------------------------------------------------- OpenAI reply parser

REPLY_KEYS = ("task", "object", "part", "affordance", "reasoning", "parts")
GOOD_REPLY = {"task": "drink", "object": "mug", "part": "handle", "affordance": "grasp",
              "reasoning": "a mug holds drinks", "parts": [{"name": "handle", "affordance": "grasp"}]}


@st.composite
def replies(draw) -> str:
    obj = dict(GOOD_REPLY)
    for k in draw(st.lists(st.sampled_from(REPLY_KEYS), max_size=4)):
        if draw(st.booleans()):
            obj.pop(k, None)
        else:
            obj[k] = draw(JSON_VALUES)
    body = json.dumps(obj) if draw(st.integers(0, 7)) else json.dumps(draw(JSON_VALUES))
    wrap = draw(st.sampled_from(["{}", "```json\n{}\n```", "Sure. {} Hope it helps", "{}{}", "[{}]"]))
    text = wrap.replace("{}", body)
    return draw(st.one_of(st.just(text), corrupted(text.encode()).map(lambda b: b.decode("utf-8", "replace"))))


CANDIDATES = st.one_of(st.none(), st.lists(st.text(max_size=10), max_size=4),
                       st.just(["mug", "hammer", "Wine_Glass"]))


@FUZZ
@given(content=st.one_of(replies(), st.text(max_size=300)), cands=CANDIDATES)
def test_reply_parser_gives_an_affordance_or_bad_reply(content, cands):
    try:
        aff = parse_reply(content, cands)
    except _BadReply as e:
        assert str(e) and "\n" not in str(e)
        return
    assert isinstance(aff, Affordance) and aff.object and aff.part
    if cands:
        assert aff.object in cands


def test_reply_parser_deeply_nested_json():
    for content in ("[" * 50_000 + "]" * 50_000, '{"a": ' * 50_000 + "1" + "}" * 50_000):
        with pytest.raises(_BadReply):
            parse_reply(content, None)


MESSAGE_CONTENT = st.one_of(st.none(), st.integers(), replies(), st.text(max_size=50),
                            st.lists(st.one_of(st.dictionaries(st.sampled_from(["text", "type"]), JSON_SCALARS),
                                               st.text(max_size=20), st.integers()), max_size=3))


@FUZZ
@given(content=MESSAGE_CONTENT, refusal=st.one_of(st.none(), st.just(""), st.text(max_size=30)),
       n_choices=st.integers(0, 2), raw=st.one_of(st.none(), st.binary(max_size=30), st.text(max_size=30)))
def test_response_parser_on_odd_response_objects(content, refusal, n_choices, raw):
    resp = raw if raw is not None else SimpleNamespace(choices=[
        SimpleNamespace(message=SimpleNamespace(content=content, refusal=refusal)) for _ in range(n_choices)])
    reasoner = OpenAIReasoner.__new__(OpenAIReasoner)  # the parser needs no client
    try:
        aff = reasoner._parse(resp, None)
    except _BadReply as e:
        assert str(e) and "\n" not in str(e)
        return
    assert isinstance(aff, Affordance)
