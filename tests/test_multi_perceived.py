"""Multi-action episodes in the perceived tier (learned grounder): neighbours from the grounder's own
instance segmentation, the labels it perceives, and another look after moving what may hide a
target it does not find."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.bench.clearing import neighbour_masks, rank_hiders
from affordgrasp.bench.steps import candidate_labels
from affordgrasp.types import Affordance


def _box(shape, r0, r1, c0, c1):
    m = np.zeros(shape, bool)
    m[r0:r1, c0:c1] = True
    return m


def test_neighbours_from_a_grounder_with_instances_are_its_instances_without_the_target():
    shape = (20, 30)
    target = _box(shape, 5, 10, 5, 10)
    merged = target | _box(shape, 5, 15, 10, 25)  # the target's component joined to a box: mostly box
    cup = _box(shape, 15, 20, 0, 4)

    class _Grounder:
        def instances(self, observation):
            return [("box", merged, 0.9), ("cup", cup, 0.8), ("spoon", target.copy(), 0.7)]

        def ground(self, *a, **k):  # must not be asked: the instances are the neighbours
            raise AssertionError("neighbours are not grounded label by label")

    class _Pipe:
        class config:
            grounder = "learned"

        grounder = _Grounder()

    aff = Affordance("stir", "spoon", "handle", "hold")
    neigh, source = neighbour_masks(_Pipe(), None, ["box", "cup", "spoon"], aff, target, None)
    assert [n["object"] for n in neigh] == ["box", "cup"]
    assert not any((n["mask"] & target).any() for n in neigh)
    assert neigh[0]["mask"].sum() == merged.sum() - target.sum()
    assert "instance masks" in source


def test_hiders_nearest_the_expected_place_first_and_far_ones_left_out():
    shape = (100, 100)
    big = ("box", _box(shape, 0, 20, 0, 40), 0.9)  # 30 px away
    small = ("can", _box(shape, 45, 55, 45, 55), 0.9)  # holds the place
    near = ("ball", _box(shape, 45, 55, 60, 70), 0.9)  # 10 px away
    far = ("block", _box(shape, 90, 100, 90, 100), 0.9)
    ranked = rank_hiders([big, small, near, far], (50, 50), near_px=20.0)
    assert [c["object"] for c in ranked] == ["can", "ball"]
    assert ranked[0]["distance_px"] == 0.0 and ranked[1]["distance_px"] == pytest.approx(10.0)
    # expected nowhere: every object, the largest first
    assert [c["object"] for c in rank_hiders([small, big, far], None, 20.0)] == ["box", "can", "block"]
    assert rank_hiders([far], (50, 50), 20.0) == []


def test_candidate_labels_are_perceived_with_the_learned_grounder_only():
    class _Render:
        observation = "frame"

        def labels_in_view(self):
            return ["cup", "spoon"]

    def pipe(grounder, use_reasoner=True):
        class _G:
            def labels(self, observation):
                assert observation == "frame"
                return ["mug"]

        class _P:
            class config:
                pass

        _P.config.grounder, _P.config.use_reasoner, _P.grounder = grounder, use_reasoner, _G()
        return _P()

    assert candidate_labels(pipe("learned"), _Render()) == (["mug"], "perceived")
    assert candidate_labels(pipe("oracle"), _Render()) == (["cup", "spoon"], "simulator")
    assert candidate_labels(pipe("learned", use_reasoner=False), _Render()) == (["cup", "spoon"], "simulator")


def test_expected_place_is_the_peak_of_the_category_probability_or_none():
    from affordgrasp.grounding.classes import BACKGROUND, CLASSES
    from affordgrasp.grounding.learned import LearnedGrounder
    from affordgrasp.types import CameraIntrinsics, Observation

    g = LearnedGrounder()
    h, w = 60, 80  # working grid; the frame is twice as large
    probs = np.zeros((h, w, len(CLASSES)), np.float32)
    probs[..., CLASSES.index((BACKGROUND, ""))] = 1.0
    handle = CLASSES.index(("spoon", "handle"))
    probs[30:34, 50:54, :] = 0.0
    probs[30:34, 50:54, handle] = 0.6
    obs = Observation(np.zeros((2 * h, 2 * w, 3), np.uint8), np.ones((2 * h, 2 * w), np.float32),
                      CameraIntrinsics(2 * w, 2 * h, 100.0, 100.0, w, h))
    g.probabilities = lambda observation: (probs, np.ones((h, w), np.float32), [])
    r, c = g.expected_place(obs, "spoon")
    assert abs(r - 2 * 32) <= 10 and abs(c - 2 * 52) <= 10  # within the window of the peak
    assert g.expected_place(obs, "cup") is None  # seen nowhere
    assert g.expected_place(obs, "spoon", min_prob=0.5) is None  # the window's mean is below it
    assert g.expected_place(obs, "unicorn") is None


def test_adjacent_neighbours_of_a_doubtful_detection_largest_first():
    from affordgrasp.bench.clearing import rank_adjacent

    shape = (60, 60)
    target = _box(shape, 20, 30, 20, 30)
    neigh = [{"object": "can", "instance": None, "mask": _box(shape, 20, 30, 32, 36)},  # 3 px away, small
             {"object": "box", "instance": None, "mask": _box(shape, 31, 50, 10, 40)},  # 2 px away, large
             {"object": "ball", "instance": None, "mask": _box(shape, 0, 5, 55, 60)}]  # far
    ranked = rank_adjacent(neigh, target, near_px=10.0)
    assert [c["object"] for c in ranked] == ["box", "can"]
    assert ranked[0]["distance_px"] == pytest.approx(2.0) and ranked[0]["pixels"] == 19 * 30
    assert rank_adjacent(neigh, np.zeros(shape, bool), 10.0) == []


def test_a_detection_is_doubtful_below_the_confidence_or_seen_as_another_category():
    from affordgrasp.bench.clearing import MultiConfig
    from affordgrasp.bench.multi import _Loop
    from affordgrasp.types import Grounding

    m = _box((10, 10), 2, 5, 2, 5)

    def result(conf, label, grounder="learned"):
        class _R:
            grounding = Grounding(Grounding.box_from_mask(m), m, m, {"object": conf, "part": 0.9}, label, "stem")

        class _P:
            class config:
                pass

        _P.config.grounder = grounder
        return _R(), _P()

    def doubt(conf, label, grounder="learned", below=0.6):
        r, p = result(conf, label, grounder)
        loop = _Loop(None, p, "drink", 3, None, False, None, None, MultiConfig(doubt_below=below))
        return loop.doubtful(r)

    assert doubt(0.9, "wine glass (learned, confidence 0.90)") is None
    assert "below" in doubt(0.4, "wine glass (learned, confidence 0.40)")
    assert "seen mostly as" in doubt(0.9, "wine glass (learned, seen mostly as bowl, confidence 0.90)")
    assert doubt(0.4, "wine glass", grounder="oracle") is None  # only the learned grounder's confidence
    assert doubt(0.4, "wine glass", below=0.0) is None  # off


@pytest.mark.slow
def test_perceived_tier_episode_removes_a_perceived_neighbour_then_grasps():
    """Wine glass in clutter, development seed 200, realsense, learned grounder: the glass's stem has no
    reachable grasp at first; the loop moves a neighbour (the bowl) chosen from the grounder's own
    instance masks (before, grounding each label as its own part found no neighbour and the episode
    ended), the reasoner's labels are the perceived ones, and the next look grasps the glass. (With the
    grounder trained on 2,000 scenes this was spoon seed 201; the 4,000-scene weights grasp it
    another way.)"""
    from affordgrasp.bench.episode import run_episode
    from affordgrasp.bench.spec import EpisodeSpec

    spec = EpisodeSpec("ours", "clutter", "wine glass", 200, backends={"reasoner": "knowledge", "grounder": "learned",
                       "grasp": "antipodal"}, sensor="realsense", max_actions=3)
    r = run_episode(spec)
    assert r.get("traceback") is None, r.get("traceback")
    assert r["candidates_source"] == "perceived" and "candidates_simulator" in r
    first = r["actions"][0]
    assert first["kind"] == "remove_blocker" and first["blocker"]["source"] == "grounder learned instance masks"
    assert first["blocker"]["ranked"] and first["object"] != "wine glass" and first["success"]
    assert r["success"] and r["actions"][-1]["kind"] == "grasp_target"
