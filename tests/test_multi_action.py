"""Multi-action episodes (--max-actions K): blocker choice, exclusions, slots, records and report."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.bench.multi import (
    MultiConfig,
    blocker_scores,
    check_max_actions,
    drop_excluded,
    excluding,
    near_excluded,
    neighbour_masks,
    rank_blockers,
)
from affordgrasp.bench.report import multi_counts, render_report, summarise
from affordgrasp.bench.spec import EpisodeSpec, protocol_specs, spec_conflict
from affordgrasp.errors import InputError
from affordgrasp.sim.actions import PLACE_SLOTS_XY, free_slots
from affordgrasp.types import Grasps


def _pose(x: float, y: float, z: float, approach=(0.0, 0.0, -1.0)) -> np.ndarray:
    a = np.asarray(approach, float) / np.linalg.norm(approach)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x_ax = np.cross(ref, a)
    x_ax /= np.linalg.norm(x_ax)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x_ax, np.cross(a, x_ax), a, (x, y, z)
    return T


# ---------------------------------------------------------------- blocker choice
def test_blocker_ranking_prefers_enabled_grasps_then_points_near_the_part():
    cands = [
        {"object": "ball", "enables": 0, "near_points": 40, "distance_m": 0.01},
        {"object": "bowl", "enables": 3, "near_points": 5, "distance_m": 0.06},
        {"object": "can", "enables": 3, "near_points": 9, "distance_m": 0.08},
        {"object": "box", "enables": 0, "near_points": 0, "distance_m": 0.12},  # blocks nothing
    ]
    assert [c["object"] for c in rank_blockers(cands)] == ["can", "bowl", "ball"]
    assert rank_blockers([cands[3]]) == []


def test_blocker_scores_count_points_within_reach_of_the_part():
    part = np.array([[0.5, 0.0, 0.70], [0.5, 0.01, 0.70]])
    obj = np.concatenate([part, [[0.5, 0.05, 0.66]]])
    close = np.array([[0.55, 0.0, 0.70], [0.56, 0.0, 0.71], [0.80, 0.0, 0.70]])  # two within 9 cm
    far = np.array([[0.9, 0.3, 0.70]])
    d_close, n_close = blocker_scores(part, obj, close)
    d_far, n_far = blocker_scores(part, obj, far)
    assert n_close == 2 and n_far == 0
    assert d_close == pytest.approx(0.05, abs=1e-6) and d_far > 0.4
    assert blocker_scores(part, obj, np.zeros((0, 3))) == (float("inf"), 0)


def test_neighbours_from_oracle_instance_masks_leave_out_the_target():
    class _Pipe:
        class config:
            grounder = "oracle"

    inst = np.zeros((6, 8), np.uint16)
    inst[1:3, 1:3] = 1  # target
    inst[1:3, 5:7] = 2
    inst[4:6, 0:4] = 3
    ctx = {"instance_mask": inst, "labels": {1: "wine glass", 2: "bowl", 3: "knife"}}
    neigh, source = neighbour_masks(_Pipe(), None, ["bowl", "knife", "wine glass"], None, inst == 1, ctx)
    assert sorted(n["object"] for n in neigh) == ["bowl", "knife"]
    assert all(not (n["mask"] & (inst == 1)).any() for n in neigh)
    assert "oracle" in source


def test_neighbours_from_another_grounder_are_the_labels_it_can_ground():
    from affordgrasp.errors import GroundingError
    from affordgrasp.types import Affordance, Grounding

    bowl = np.zeros((6, 8), bool)
    bowl[0:2, 5:8] = True

    class _Grounder:
        def ground(self, observation, affordance, context=None):
            if affordance.object != "bowl":
                raise GroundingError(f"{affordance.object} not found")
            return Grounding(Grounding.box_from_mask(bowl), bowl, bowl)

    class _Pipe:
        class config:
            grounder = "hf"

        grounder = _Grounder()

    target = np.zeros((6, 8), bool)
    target[3:5, 1:3] = True
    aff = Affordance("drink", "wine glass", "stem", "hold")
    neigh, source = neighbour_masks(_Pipe(), None, ["bowl", "knife", "wine glass"], aff, target, None)
    assert [n["object"] for n in neigh] == ["bowl"] and neigh[0]["instance"] is None
    assert "grounder hf" in source


def test_neighbours_from_instance_masks_skip_pieces_of_the_target():
    from affordgrasp.types import Affordance

    target = np.zeros((12, 16), bool)
    target[2:6, 2:6] = True  # the glass's bowl, found
    foot = np.zeros_like(target)
    foot[7:9, 2:6] = True  # its foot, 1 px below, another instance of its category
    far_glass = np.zeros_like(target)
    far_glass[2:6, 12:15] = True  # another wine glass, 6 px away
    box = np.zeros_like(target)
    box[2:6, 7:10] = True

    class _Grounder:
        def instances(self, observation):
            return [("wine glass", target, 0.9), ("wine glass", foot, 0.8), ("wine glass", far_glass, 0.9),
                    ("box", box, 0.9)]

    class _Pipe:
        class config:
            grounder = "learned"

        grounder = _Grounder()

    aff = Affordance("drink", "wine glass", "stem", "hold")
    neigh, source = neighbour_masks(_Pipe(), None, None, aff, target, None, own_piece_px=4)
    assert sorted(n["object"] for n in neigh) == ["box", "wine glass"] and source == "grounder learned instance masks"
    assert [n["mask"] for n in neigh if n["object"] == "wine glass"][0].sum() == far_glass.sum()
    kept = neighbour_masks(_Pipe(), None, None, aff, target, None, own_piece_px=0)[0]
    assert len(kept) == 3  # off: the foot is a neighbour too


# ---------------------------------------------------------------- exclusions
def test_failed_grasp_excludes_its_neighbourhood_only():
    cfg = MultiConfig(exclude_dist_m=0.03, exclude_angle_deg=30.0)
    failed = _pose(0.5, 0.0, 0.8)
    assert near_excluded(_pose(0.51, 0.0, 0.8), [failed], cfg)
    assert not near_excluded(_pose(0.56, 0.0, 0.8), [failed], cfg)                 # 6 cm away
    assert not near_excluded(_pose(0.5, 0.0, 0.8, (1.0, 0.0, -0.2)), [failed], cfg)  # another approach
    assert not near_excluded(failed, [], cfg)


def test_excluding_is_the_callback_itself_without_exclusions():
    def reach(T):
        return True

    assert excluding(reach, np.eye(4), []) is reach
    wrapped = excluding(reach, np.eye(4), [_pose(0.5, 0.0, 0.8)])
    assert wrapped(_pose(0.5, 0.0, 0.8)) is False and wrapped(_pose(0.3, 0.2, 0.8)) is True
    g = Grasps(np.stack([_pose(0.5, 0.0, 0.8), _pose(0.3, 0.2, 0.8)]), [0.02, 0.03], [0.9, 0.5],
               np.full((2, 2, 3), np.nan))
    kept = drop_excluded(g, np.eye(4), [_pose(0.5, 0.0, 0.8)])
    assert len(kept) == 1 and kept.score[0] == 0.5
    assert drop_excluded(g, np.eye(4), []) is g


def test_max_actions_must_be_a_positive_integer():
    assert check_max_actions(3) == 3
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(InputError):
            check_max_actions(bad)


# ---------------------------------------------------------------- put-down slots
def test_free_slots_skip_taken_and_occupied_slots_but_not_depth_noise():
    table_z = 0.625
    rng = np.random.default_rng(0)
    noise = np.c_[rng.uniform(0.0, 0.3, (400, 2)) - [0.0, 0.2], table_z + rng.normal(0, 0.006, 400)]
    assert free_slots(noise, table_z) == list(PLACE_SLOTS_XY)
    x, y = PLACE_SLOTS_XY[1]
    box = np.array([[x + dx, y + dy, table_z + 0.05] for dx in (-0.02, 0.0, 0.02) for dy in (-0.02, 0.0, 0.02)])
    free = free_slots(np.concatenate([noise, box]), table_z, taken=[PLACE_SLOTS_XY[0]])
    assert PLACE_SLOTS_XY[0] not in free and PLACE_SLOTS_XY[1] not in free and PLACE_SLOTS_XY[2] in free


# ---------------------------------------------------------------- spec, records and report
def test_spec_max_actions_one_keeps_the_old_dict_and_key():
    one = EpisodeSpec("ours", "clutter", "spoon", 3)
    three = EpisodeSpec("ours", "clutter", "spoon", 3, max_actions=3)
    assert "max_actions" not in one.to_dict() and three.to_dict()["max_actions"] == 3
    assert one.key() == three.key() == "ours|clutter|spoon|3"
    assert EpisodeSpec.from_dict(three.to_dict()) == three and EpisodeSpec.from_dict(one.to_dict()) == one
    assert spec_conflict(one.to_dict(), one) is None
    assert "--max-actions 1" in spec_conflict(one.to_dict(), three)
    assert all(s.max_actions == 2 for s in protocol_specs(["ours"], ["cup"], ["single"], 2, max_actions=2))
    with pytest.raises(InputError):
        EpisodeSpec("ours", "clutter", "spoon", 3, max_actions=0)


def _multi_rec(spec: EpisodeSpec, kinds: list[tuple[str, bool]]) -> dict:
    acts = [{"index": i + 1, "kind": k, "object": spec.object if k == "grasp_target" else "bowl",
             "success": ok, "failure": None if ok else "slipped"} for i, (k, ok) in enumerate(kinds)]
    success = bool(acts) and acts[-1]["kind"] == "grasp_target" and acts[-1]["success"]
    first_ok = bool(acts) and acts[0]["kind"] == "grasp_target" and acts[0]["success"]
    return {"key": spec.key(), "method": spec.method, "setting": spec.setting, "object": spec.object,
            "seed": spec.seed, "success": success, "lifted": success, "on_part": success,
            "failure": None if success else "no_grasp", "backends": {"reasoner": "knowledge"},
            "timings_ms": {"execute": 5.0}, "spec": spec.to_dict(), "max_actions": spec.max_actions,
            "n_actions": len(acts), "success_at_1": first_ok, "failure_at_1": None if first_ok else "no_grasp",
            "actions": acts}


def test_report_gives_gsr_at_1_and_at_k_with_mean_actions():
    specs = protocol_specs(["ours"], ["wine glass"], ["clutter"], runs=4, max_actions=3)
    plans = [[("grasp_target", True)],                                        # one shot
             [("remove_blocker", True), ("grasp_target", True)],              # cleared, then grasped
             [("grasp_target", False), ("grasp_target", True)],               # retried
             [("remove_blocker", True), ("remove_blocker", False)]]           # gave up
    recs = [_multi_rec(s, p) for s, p in zip(specs, plans)]
    sm = summarise(recs, specs)
    cell = sm["results"]["ours"]["clutter"]
    ma = cell["multi_action"]
    assert sm["max_actions"] == 3 and ma["max_actions"] == 3
    assert ma["successes_at_1"] == 1 and ma["gsr_at_1"] == 0.25
    assert ma["successes_at_k"] == 3 and ma["gsr_at_k"] == 0.75 == cell["gsr"]
    assert ma["mean_actions"] == pytest.approx(7 / 4) and ma["mean_actions_success"] == pytest.approx(5 / 3, abs=1e-6)
    assert ma["removals"] == 3 and ma["retries"] == 1
    assert ma["objects"]["wine glass"]["gsr_at_1"] == 0.25
    md = render_report(sm)
    assert "### GSR@1: clutter (sensor: clean)" in md and "### GSR@3: clutter (sensor: clean)" in md
    assert "### Mean number of actions: clutter" in md and "| ours (measured) | 0.25 | 0.25 |" in md
    # the paper's one-shot rows stand beside GSR@1, not beside the within-K table
    main_table = md.split("## Grasp success rate: clutter")[1].split("## Multi-action")[0]
    at_1 = md.split("### GSR@1: clutter")[1].split("### GSR@3")[0]
    assert "reported in the paper" not in main_table and "AffordGrasp (reported in the paper)" in at_1


def test_one_shot_summary_has_no_multi_action_block():
    specs = protocol_specs(["ours"], ["cup"], ["single"], runs=2)
    recs = [{"key": s.key(), "method": s.method, "setting": s.setting, "object": s.object, "seed": s.seed,
             "success": s.seed == 0, "lifted": False, "on_part": False, "failure": None if s.seed == 0 else "slipped",
             "grasp": {}, "spec": s.to_dict()} for s in specs]
    sm = summarise(recs, specs)
    assert "max_actions" not in sm and "multi_action" not in sm["results"]["ours"]["single"]
    assert "Multi-action" not in render_report(sm)
    # a one-shot record read as a multi-action one: one action, GSR@1 = GSR
    mc = multi_counts(recs)
    assert mc["gsr_at_1"] == mc["gsr_at_k"] == 0.5 and mc["mean_actions"] == 1.0


# ---------------------------------------------------------------- end to end
@pytest.mark.slow
def test_two_action_episode_end_to_end():
    """Wine glass in clutter, seed 3, realsense depth: the one-shot plan finds no grasp on the stem;
    with 2 actions the blocking neighbour is put down outside the workspace and the glass grasped.
    The first action is the one-shot episode's (GSR@1 is the paper's protocol)."""
    from affordgrasp.bench.episode import run_episode

    one = run_episode(EpisodeSpec("ours", "clutter", "wine glass", 3, sensor="realsense"))
    assert "actions" not in one and "max_actions" not in one  # the one-shot record as before
    two = run_episode(EpisodeSpec("ours", "clutter", "wine glass", 3, sensor="realsense", max_actions=2))
    assert two.get("traceback") is None, two.get("traceback")
    assert two["max_actions"] == 2 and 1 <= two["n_actions"] == len(two["actions"]) <= 2
    assert two["success_at_1"] == one["success"] and two["failure_at_1"] == one["failure"]
    assert two["instruction"] == one["instruction"] and two["chosen_part"] == one["chosen_part"]
    first = two["actions"][0]
    for a in two["actions"]:
        assert {"index", "kind", "object", "why", "plan", "grasp", "outcome", "success", "failure",
                "timings_ms"} <= set(a)
    if one["failure"] == "no_grasp":
        assert first["kind"] == "remove_blocker" and first["blocker"]["ranked"]
        assert first["object"] != "wine glass"
        if first["success"]:
            (x0, x1), (y0, y1) = (0.30, 0.82), (-0.18, 0.18)
            ox, oy = first["place"]["object_xy"]
            assert not (x0 <= ox <= x1 and y0 <= oy <= y1)
            assert two["actions"][1]["kind"] == "grasp_target"
    else:
        assert first["kind"] == "grasp_target" and first["grasp"] == one["grasp"]
    assert two["success"] == (two["actions"][-1]["kind"] == "grasp_target" and two["actions"][-1]["success"])


def test_resume_refuses_another_action_budget(tmp_path):
    import dataclasses

    from affordgrasp.bench.runner import run_benchmark

    specs = protocol_specs(["graspnet"], ["cup"], ["single"], runs=2)
    run_benchmark(specs, tmp_path, episode_fn="bench_fake:run_episode", progress=False)
    more = [dataclasses.replace(s, max_actions=3) for s in specs]
    with pytest.raises(InputError, match="--max-actions 1"):
        run_benchmark(more, tmp_path, resume=True, episode_fn="bench_fake:run_episode", progress=False)
    # the same budget resumes (nothing left to run)
    run_benchmark(specs, tmp_path, resume=True, episode_fn="bench_fake:run_episode", progress=False)


def test_cli_refuses_a_budget_below_one(tmp_path):
    from affordgrasp.cli import main

    assert main(["bench", "--max-actions", "0", "--out", str(tmp_path)]) == 2
    assert main(["demo", "--max-actions", "0", "--out", str(tmp_path)]) == 2
