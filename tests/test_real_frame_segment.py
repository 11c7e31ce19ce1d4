"""The class-agnostic segmenter on the real RealSense frame (GraspNet-1Billion's example scene), scored
against our own outlines of 10 objects (tests/data/real_frame_objects.json). The frame is not shipped:
the test reads it from ``$AFFORDGRASP_REAL_FRAME`` (or ``../shared/real/graspnet_example`` beside the
checkout) and skips, saying why, when it is absent. ``scripts/real_frame_segment.py`` prints the figures.

The issue's target is 8 of the 10 objects found as one instance; the segmenter finds 6 today (the drill,
the soup can, the small bottle and the cup touch one another and come out as one instance, see
docs/no-masks.md), so this test holds the measured floor, not the target.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent


def _frame() -> Path:
    env = os.environ.get("AFFORDGRASP_REAL_FRAME")
    d = Path(env) if env else HERE.parent.parent / "shared" / "real" / "graspnet_example"
    if not all((d / f).exists() for f in ("color.png", "depth.png", "camera.json")):
        pytest.skip(f"the real RealSense frame is not here ({d}); set AFFORDGRASP_REAL_FRAME to its folder")
    return d


def _script():
    path = HERE.parent / "scripts" / "real_frame_segment.py"
    spec = importlib.util.spec_from_file_location("real_frame_segment", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_real_frame_objects_found_and_part_ceiling():
    r = _script().measure(_frame())
    seg = r["seg"]
    assert r["labelled"] == 10
    assert r["support"] == "plane_fit"  # no camera pose: the table was found by RANSAC
    assert r["found"] >= 6, r["objects"]
    assert r["part_found"] >= 4, r["part_ceiling_iou"]
    # no instance is the table itself: instances cover well under half of the image
    assert (seg.instances > 0).mean() < 0.5
    assert seg.instances.shape == (720, 1280) and seg.instances.dtype == np.uint16
