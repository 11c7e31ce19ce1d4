"""Oracle and mask grounders on synthetic arrays."""

import numpy as np
import pytest
from PIL import Image

from affordgrasp import registry
from affordgrasp.errors import GroundingError, InputError
from affordgrasp.grounding.base import Grounder
from affordgrasp.grounding.mask import MaskGrounder, load_mask
from affordgrasp.grounding.oracle import OracleGrounder
from affordgrasp.types import Affordance, CameraIntrinsics, Observation

H, W = 24, 32


def _obs(depth=None):
    depth = np.full((H, W), 0.8, np.float32) if depth is None else depth
    return Observation(np.zeros((H, W, 3), np.uint8), depth, CameraIntrinsics(W, H, 30.0, 30.0, W / 2, H / 2))


def _aff(obj="cup", part="handle"):
    return Affordance(task="drink", object=obj, part=part, affordance="grasp")


def _scene():
    inst = np.zeros((H, W), np.uint16)
    inst[2:10, 2:10] = 1  # small cup
    inst[12:22, 10:28] = 2  # large cup
    inst[2:8, 20:30] = 3  # wine glass
    parts = {}
    for i, names in ((1, ("body", "handle")), (2, ("body", "handle")), (3, ("bowl", "stem", "base"))):
        m = inst == i
        cols = np.nonzero(m.any(0))[0]
        split = cols[len(cols) // 2]
        for k, n in enumerate(names):
            pm = m.copy()
            if k == 0:
                pm[:, split:] = False
            else:
                pm[:, :split] = False
            parts[(i, n)] = pm
    parts[(2, "handle")] = np.zeros((H, W), bool)  # fully occluded handle of the big cup
    labels = {1: "cup", 2: "cup", 3: "wine_glass"}
    return {"instance_mask": inst, "part_masks": parts, "labels": labels}


def test_oracle_registered_and_protocol():
    g = registry.create("grounder", "oracle")
    assert isinstance(g, OracleGrounder) and isinstance(g, Grounder)


def test_oracle_picks_largest_and_target_instance():
    ctx = _scene()
    g = OracleGrounder()
    res = g.ground(_obs(), _aff("cup", "body"), ctx)
    assert np.array_equal(res.object_mask, ctx["instance_mask"] == 2)
    assert np.array_equal(res.object_box_xyxy, [10, 12, 28, 22])
    assert "oracle" in res.object_label
    res1 = g.ground(_obs(), _aff("Cup", "handle"), dict(ctx, target_instance=1))
    assert np.array_equal(res1.object_mask, ctx["instance_mask"] == 1)
    assert np.array_equal(res1.part_mask, ctx["part_masks"][(1, "handle")])
    assert res1.scores["part_pixels"] == ctx["part_masks"][(1, "handle")].sum() > 0
    # a target that is not of the asked category is ignored
    res3 = g.ground(_obs(), _aff("cup", "body"), dict(ctx, target_instance=3))
    assert np.array_equal(res3.object_mask, ctx["instance_mask"] == 2)


def test_oracle_normalises_labels():
    res = OracleGrounder().ground(_obs(), _aff("wine glass", "stem"), _scene())
    assert res.part_mask.any() and not (res.part_mask & ~res.object_mask).any()


def test_oracle_occluded_part_is_empty_not_an_error():
    res = OracleGrounder().ground(_obs(), _aff("cup", "handle"), _scene())
    assert res.part_mask.shape == (H, W) and not res.part_mask.any()
    assert res.scores["part_pixels"] == 0


def test_oracle_errors():
    g = OracleGrounder()
    with pytest.raises(GroundingError, match=r"'hammer' is not in view; visible: cup, wine glass"):
        g.ground(_obs(), _aff("hammer", "handle"), _scene())
    with pytest.raises(GroundingError, match=r"no part 'blade'.*base, bowl, stem"):
        g.ground(_obs(), _aff("wine glass", "blade"), _scene())
    with pytest.raises(InputError, match="simulator"):
        g.ground(_obs(), _aff(), {})
    ctx = _scene()
    ctx["instance_mask"] = ctx["instance_mask"][:10]
    with pytest.raises(InputError, match="32x24"):
        g.ground(_obs(), _aff(), ctx)


def test_mask_single_mask_array_and_png(tmp_path):
    m = np.zeros((H, W), bool)
    m[5:9, 6:12] = True
    res = MaskGrounder(mask=m).ground(_obs(), _aff())
    assert np.array_equal(res.object_mask, m) and np.array_equal(res.part_mask, m)
    assert np.array_equal(res.object_box_xyxy, [6, 5, 12, 9])
    png = tmp_path / "m.png"
    Image.fromarray((m * 7).astype(np.uint8)).save(png)  # any nonzero value counts
    res2 = registry.create("grounder", "mask", mask=str(png)).ground(_obs(), _aff())
    assert np.array_equal(res2.part_mask, m)
    rgba = np.zeros((H, W, 4), np.uint8)
    rgba[..., 3] = 255
    rgba[m, 0] = 200
    Image.fromarray(rgba).save(tmp_path / "rgba.png")
    assert np.array_equal(load_mask(tmp_path / "rgba.png"), m)


def test_mask_object_and_part_and_context():
    obj = np.zeros((H, W), bool)
    obj[4:20, 4:20] = True
    part = np.zeros((H, W), bool)
    part[4:8, 4:20] = True
    res = MaskGrounder(object_mask=obj, part_mask=part).ground(_obs(), _aff())
    assert np.array_equal(res.object_mask, obj) and np.array_equal(res.part_mask, part)
    assert np.array_equal(res.object_box_xyxy, [4, 4, 20, 20])
    res2 = MaskGrounder().ground(_obs(), _aff(), {"object_mask": obj, "part_mask": part})
    assert np.array_equal(res2.part_mask, part)
    res3 = MaskGrounder(part_mask=part).ground(_obs(), _aff())
    assert np.array_equal(res3.object_mask, part)


def test_mask_errors(tmp_path):
    good = np.zeros((H, W), bool)
    good[2:5, 2:5] = True
    with pytest.raises(InputError, match=r"16x12 but the image is 32x24"):
        MaskGrounder(mask=np.ones((12, 16), bool)).ground(_obs(), _aff())
    with pytest.raises(InputError, match="empty"):
        MaskGrounder(mask=np.zeros((H, W), bool)).ground(_obs(), _aff())
    depth = np.full((H, W), 0.8, np.float32)
    depth[0:10, 0:10] = 0.0
    depth[0, 0] = np.nan
    with pytest.raises(InputError, match="mask covers no valid depth"):
        MaskGrounder(mask=good).ground(_obs(depth), _aff())
    with pytest.raises(InputError, match="part mask.*no valid depth"):
        MaskGrounder(object_mask=np.ones((H, W), bool), part_mask=good).ground(_obs(depth), _aff())
    with pytest.raises(InputError, match="not found"):
        MaskGrounder(mask=tmp_path / "missing.png")
    (tmp_path / "bad.png").write_text("not an image")
    with pytest.raises(InputError, match="cannot read"):
        MaskGrounder(mask=tmp_path / "bad.png")
    with pytest.raises(InputError, match="needs a mask"):
        MaskGrounder().ground(_obs(), _aff())
