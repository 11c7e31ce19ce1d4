"""The learned part segmenter: checkpoints, training code on a tiny model, seeds, grounding logic."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from affordgrasp.errors import GroundingError, InputError
from affordgrasp.grounding import learned as L
from affordgrasp.grounding import train as T
from affordgrasp.grounding.classes import CLASS_INDEX, CLASSES
from affordgrasp.types import Affordance, CameraIntrinsics, Observation

TINY = (4, 4, 6, 6, 8)


def _obs(h=48, w=64, depth=None):
    K = CameraIntrinsics(w, h, 50.0, 50.0, w / 2 - 0.5, h / 2 - 0.5)
    d = np.full((h, w), 0.8, dtype=np.float32) if depth is None else depth
    return Observation(np.zeros((h, w, 3), dtype=np.uint8), d, K, np.eye(4))


class _FixedNet:
    """Stands in for the network: logits that make ``labels`` (working grid) the certain answer."""

    def __init__(self, labels: np.ndarray):
        onehot = np.eye(len(CLASSES), dtype=np.float32)[labels]  # (h, w, C)
        self.logits = torch.from_numpy(np.moveaxis(onehot, -1, 0) * 20.0)[None]

    def __call__(self, x):
        assert x.shape[-2:] == self.logits.shape[-2:]
        return self.logits


def _grounder(labels: np.ndarray, **options) -> L.LearnedGrounder:
    g = L.LearnedGrounder.__new__(L.LearnedGrounder)
    g.net, g.checkpoint, g.weights = _FixedNet(labels), {}, "test"
    g.downsample, g.threads, g._cache, g._part_prior = 2, None, None, None
    g.config = L.LearnedGrounderConfig(**options)
    return g


def _cup_scene():
    """Working grid 24x32: a cup (body + handle) on the table and a box, the box nearer the camera."""
    lab = np.zeros((24, 32), dtype=np.int64)
    lab[4:14, 4:12] = CLASS_INDEX[("cup", "body")]
    lab[6:12, 12:15] = CLASS_INDEX[("cup", "handle")]
    lab[14:22, 20:30] = CLASS_INDEX[("box", "body")]
    depth = np.full((48, 64), 0.9, dtype=np.float32)
    depth[8:28, 8:30] = 0.8
    depth[28:44, 40:60] = 0.7
    return lab, depth


def test_grounder_masks_have_the_frame_shape_and_carry_confidence():
    lab, depth = _cup_scene()
    g = _grounder(lab)
    obs = _obs(depth=depth)
    res = g.ground(obs, Affordance("drink", "cup", "handle", "grasp"))
    assert res.object_mask.shape == res.part_mask.shape == (48, 64)
    assert res.part_mask.any() and not (res.part_mask & ~res.object_mask).any()
    v, u = np.nonzero(res.part_mask)
    assert 12 <= v.min() and v.max() < 24 and 24 <= u.min() and u.max() < 30  # the handle, upsampled x2
    assert 0.99 < res.scores["object"] <= 1.0 and 0.99 < res.scores["part"] <= 1.0
    assert res.scores["part_pixels"] == res.part_mask.sum()
    assert sorted(g.labels(obs)) == ["box", "cup"]


def test_labels_list_a_second_guess_that_holds_a_fair_share_of_an_object():
    """A cup whose pixels are 60 % taken for a mug: listed as mug and cup (and groundable as cup);
    with ``label_share`` 1.0 only the majority, mug."""
    lab = np.zeros((24, 32), dtype=np.int64)
    lab[4:14, 4:10] = CLASS_INDEX[("mug", "body")]
    lab[4:14, 10:14] = CLASS_INDEX[("cup", "body")]
    depth = np.full((48, 64), 0.9, dtype=np.float32)
    depth[8:28, 8:28] = 0.8
    g = _grounder(lab)
    obs = _obs(depth=depth)
    assert g.labels(obs) == ["cup", "mug"]
    assert g.ground(obs, Affordance("drink", "cup", "body", "grasp")).object_mask.any()
    g.config = L.LearnedGrounderConfig(label_share=1.0)
    g._cache = None
    assert g.labels(obs) == ["mug"]
    with pytest.raises(InputError):
        L.LearnedGrounderConfig(label_share=0.0)


def test_the_region_keeps_the_asked_objects_pixels_when_a_neighbour_touches_it():
    """A cup and a box at one depth, touching in the image: one connected component. Grounding the
    cup keeps the cup's pixels only (the box's are never given to the cup's parts); with
    ``region_min_prob`` 0 the whole component is the region, as before."""
    lab = np.zeros((24, 32), dtype=np.int64)
    lab[4:14, 4:12] = CLASS_INDEX[("cup", "body")]
    lab[4:14, 12:28] = CLASS_INDEX[("box", "body")]  # the larger, so the component is taken for a box
    depth = np.full((48, 64), 0.9, dtype=np.float32)
    depth[8:28, 8:56] = 0.8
    g = _grounder(lab)
    obs = _obs(depth=depth)
    assert g.labels(obs) == ["box", "cup"]  # the cup as the component's second guess (1/3 of it)
    res = g.ground(obs, Affordance("drink", "cup", "body", "grasp"))
    v, u = np.nonzero(res.object_mask)
    assert u.max() < 25 and res.object_mask.sum() == pytest.approx(20 * 16, abs=40)
    assert not (res.part_mask & ~res.object_mask).any() and res.part_mask.any()
    assert res.scores["object"] > 0.99
    g.config = L.LearnedGrounderConfig(region_min_prob=0.0)
    whole = g.ground(obs, Affordance("drink", "cup", "body", "grasp")).object_mask
    assert np.nonzero(whole)[1].max() > 50  # the box's pixels too
    with pytest.raises(InputError):
        L.LearnedGrounderConfig(region_min_prob=1.0)


def test_a_small_object_joined_to_a_large_one_is_listed_by_its_piece():
    """A spoon touching a box at one depth holds 160 of the component's 760 pixels (21 %, under
    ``label_share``), in one piece: listed and grounded (its own pixels only) with the piece
    test, not without it (``label_piece_px`` 0)."""
    lab = np.zeros((48, 64), dtype=np.int64)
    lab[10:30, 10:40] = CLASS_INDEX[("box", "body")]
    lab[10:20, 40:56] = CLASS_INDEX[("spoon", "handle")]
    depth = np.full((96, 128), 0.9, dtype=np.float32)
    depth[20:60, 20:112] = 0.8
    g = _grounder(lab)
    obs = _obs(h=96, w=128, depth=depth)
    assert g.labels(obs) == ["box", "spoon"]
    res = g.ground(obs, Affordance("stir", "spoon", "handle", "grasp"))
    assert res.part_mask.sum() == pytest.approx(20 * 32, abs=60) and np.nonzero(res.part_mask)[1].min() >= 78
    g.config = L.LearnedGrounderConfig(label_piece_px=0)
    assert g.labels(obs) == ["box"]
    with pytest.raises(GroundingError, match="not in view"):
        g.ground(obs, Affordance("stir", "spoon", "handle", "grasp"))
    with pytest.raises(InputError):
        L.LearnedGrounderConfig(label_piece_px=-1)


def test_a_part_not_seen_in_the_cut_region_is_sought_over_the_whole_instance():
    """Scissors whose blades the network is sure are a knife's and whose rings it calls a knife's
    handle with the knife's probability under the cut: grounding the knife's handle falls back to
    the whole instance instead of finding no part."""
    lab = np.zeros((24, 32), dtype=np.int64)
    lab[4:14, 4:16] = CLASS_INDEX[("knife", "blade")]
    lab[4:14, 16:22] = CLASS_INDEX[("knife", "handle")]
    probs = np.eye(len(CLASSES), dtype=np.float32)[lab] * 20.0
    probs[4:14, 16:22, CLASS_INDEX[("knife", "handle")]] = 1.0  # knife handle, but not sure of it
    probs[4:14, 16:22, CLASS_INDEX[("scissors", "rings")]] = 25.0
    g = _grounder(lab)
    g.net.logits = torch.from_numpy(np.moveaxis(np.log(np.maximum(probs, 1e-3)), -1, 0))[None]
    depth = np.full((48, 64), 0.9, dtype=np.float32)
    depth[8:28, 8:44] = 0.8
    res = g.ground(_obs(depth=depth), Affordance("cut", "knife", "handle", "grasp"))
    assert res.part_mask.sum() > 100 and np.nonzero(res.part_mask)[1].min() >= 30


def test_own_region_drops_stray_pixels_and_falls_back_to_the_mask():
    mask = np.zeros((20, 20), dtype=bool)
    mask[2:18, 2:18] = True
    p = np.zeros((20, 20), dtype=np.float32)
    p[2:10, 2:10] = 0.9  # 64 pixels of the asked category
    p[15, 15] = 0.9  # one stray pixel
    keep = L.own_region(mask, p, 0.25)
    assert keep.sum() == 64 and not keep[15, 15]
    assert (L.own_region(mask, np.zeros_like(p), 0.25) == mask).all()  # nothing of it: the mask
    assert (L.own_region(mask, p, 0.0) == mask).all()


def test_grounder_raises_when_the_category_is_absent_or_unknown():
    lab, depth = _cup_scene()
    g = _grounder(lab)
    with pytest.raises(GroundingError, match="not in view; visible: box, cup"):
        g.ground(_obs(depth=depth), Affordance("", "kettle", "handle", ""))
    with pytest.raises(GroundingError, match="knows no object"):
        g.ground(_obs(depth=depth), Affordance("", "power drill", "handle", ""))
    with pytest.raises(GroundingError, match="has no part"):
        g.ground(_obs(depth=depth), Affordance("", "cup", "lid", ""))


def test_depth_step_separates_a_small_object_and_pieces_of_one_category_join():
    lab = np.zeros((24, 32), dtype=np.int64)
    lab[4:20, 4:28] = CLASS_INDEX[("bowl", "body")]
    lab[4:20, 24:28] = CLASS_INDEX[("box", "body")]  # a box touching the bowl: under the split share
    depth = np.full((24, 32), 0.9, dtype=np.float32)
    depth[4:20, 4:24] = 0.80
    depth[4:20, 24:28] = 0.70  # 10 cm nearer
    probs = np.eye(len(CLASSES), dtype=np.float32)[lab]
    found = L.find_objects(probs, depth)
    # the far side of the step (the bowl's last column) is cut
    assert sorted((o.category, o.pixels) for o in found) == [("bowl", 16 * 19), ("box", 16 * 4)]
    depth[4:20, 24:28] = 0.80  # no step: one component, the box under the split share joins the bowl
    assert [o.category for o in L.find_objects(probs, depth)] == ["bowl"]
    lab[4:20, 24:28] = CLASS_INDEX[("bowl", "body")]
    depth[4:20, 16:28] = 0.85  # one category across a step (a glass's bowl over its stem): one object
    probs = np.eye(len(CLASSES), dtype=np.float32)[lab]
    assert [(o.category, o.pixels) for o in L.find_objects(probs, depth)] == [("bowl", 16 * 23)]


def test_training_seeds_never_reach_the_benchmark_range():
    T.check_training_seeds([T.TRAIN_SEED_MIN, T.VAL_SEED_MIN + 5])
    with pytest.raises(InputError, match="reserved for the benchmark"):
        T.check_training_seeds([T.TRAIN_SEED_MIN, 49])
    assert T.scene_plan(0)[2] == T.TRAIN_SEED_MIN
    with pytest.raises(InputError):
        T.scene_plan(0, seed_base=0)
    with pytest.raises(InputError):
        T.render_dataset("/nonexistent-never-created", 1, seed_base=10)


def _tiny_data(n=3, h=24, w=32):
    rng = np.random.default_rng(0)
    return {"rgb": rng.integers(0, 255, (n, h, w, 3), dtype=np.uint8),
            "depth": rng.uniform(0.7, 0.9, (n, h, w)).astype(np.float16),
            "label": rng.integers(0, len(CLASSES), (n, h, w)).astype(np.uint8),
            "seeds": np.arange(T.TRAIN_SEED_MIN, T.TRAIN_SEED_MIN + n)}


@pytest.mark.slow
def test_tiny_training_writes_a_loadable_checkpoint_and_resumes(tmp_path):
    data = _tiny_data()
    cfg = T.TrainConfig(epochs=1, batch=2, crop=(16, 16), widths=TINY)
    out = T.train(data, tmp_path, cfg, val=data, progress=False, meta={"command": "test"})
    assert len(out["history"]) == 1 and np.isfinite(out["history"][0]["loss"])
    assert len(out["class_weights"]) == len(CLASSES)
    assert 0.0 <= out["history"][0]["val"]["pixel_accuracy"] <= 1.0
    net, doc = L.load_network(tmp_path / "model.pt")
    assert tuple(net.widths) == TINY and doc["meta"]["command"] == "test"
    assert doc["meta"]["class_weights"] == out["class_weights"]  # the part prior can undo the weighting
    g = L.LearnedGrounder(tmp_path / "model.pt", threads=1)
    probs, depth_w, _ = g.probabilities(_obs())
    assert probs.shape == (24, 32, len(CLASSES)) and np.allclose(probs.sum(-1), 1.0, atol=1e-4)
    cfg2 = T.TrainConfig(epochs=2, batch=2, crop=(16, 16), widths=TINY)
    out2 = T.train(data, tmp_path, cfg2, resume=True, progress=False)
    assert [h["epoch"] for h in out2["history"]] == [1, 2]
    with pytest.raises(InputError, match="widths"):
        T.train(data, tmp_path, T.TrainConfig(epochs=3, batch=2, crop=(16, 16), widths=(4, 4, 4, 4, 4)),
                resume=True, progress=False)
    with pytest.raises(InputError, match="no training state"):
        T.train(data, tmp_path / "fresh", cfg, resume=True, progress=False)


@pytest.mark.parametrize("widths", ["8,24,40,64", "8,24,x,64,96", "8,24,0,64,96"])
def test_train_grounder_refuses_bad_widths_before_rendering(tmp_path, widths, capsys):
    from affordgrasp.cli import main

    assert main(["train-grounder", "--scenes", "1", "--widths", widths, "--out", str(tmp_path / "run")]) == 2
    assert "--widths must be 5 positive integers" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_bad_checkpoint_is_a_one_line_input_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all\n" * 10)
    with pytest.raises(InputError) as e:
        L.LearnedGrounder(bad)
    assert "not a readable grounder checkpoint" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(InputError, match="not found"):
        L.LearnedGrounder(tmp_path / "missing.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not an affordgrasp part-segmenter"):
        L.read_checkpoint(tmp_path / "other.pt")
    from affordgrasp.cli import main

    assert main(["eval-grounder", "--out", str(tmp_path / "o"), "--runs", "1", "--objects", "cup",
                 "--settings", "single", "--weights", str(bad), "--no-progress"]) == 2


def test_part_edges_mark_where_two_parts_meet_not_the_background_border():
    y = torch.tensor([[[0, 0, 0, 0, 0],
                       [0, 1, 1, 2, 0],
                       [0, 1, 1, 2, 0],
                       [0, 0, 0, 0, 0]]])
    edge = T.part_edges(y)[0]
    assert edge.tolist() == [[False] * 5,
                             [False, False, True, True, False],
                             [False, False, True, True, False],
                             [False] * 5]
    assert not T.part_edges(torch.tensor([[[0, 3, 3], [0, 3, 3]]])).any()  # one part against background only


@pytest.mark.slow
def test_part_edge_weight_trains_and_is_recorded(tmp_path):
    data = _tiny_data()
    cfg = T.TrainConfig(epochs=1, batch=2, crop=(16, 16), widths=TINY, part_edge_weight=4.0)
    out = T.train(data, tmp_path, cfg, progress=False)
    assert np.isfinite(out["history"][0]["loss"]) and out["config"]["part_edge_weight"] == 4.0
    from affordgrasp.cli import main

    assert main(["train-grounder", "--scenes", "1", "--part-edge-weight", "0", "--out", str(tmp_path / "r")]) == 2
    assert not (tmp_path / "r").exists()


def test_part_prior_undoes_the_class_weighting_where_two_parts_are_close_calls():
    """A handle the network prefers to the body by a small margin (logit 20 against 19.5) is the part
    without the prior; with the handle weighted 4 times the body in training and power 1 the body
    wins those pixels; with equal weights the prior changes nothing."""
    lab, depth = _cup_scene()
    g = _grounder(lab)
    handle, body = CLASS_INDEX[("cup", "handle")], CLASS_INDEX[("cup", "body")]
    g.net.logits[0, body][torch.from_numpy(lab == handle)] = 19.5
    obs, aff = _obs(depth=depth), Affordance("drink", "cup", "handle", "grasp")
    plain = g.ground(obs, aff).part_mask
    assert plain.sum() > 0
    w = np.ones(len(CLASSES))
    g._part_prior = w ** -1.0
    assert np.array_equal(g.ground(obs, aff).part_mask, plain)
    w[handle] = 4.0
    g._part_prior = w ** -1.0
    assert g.ground(obs, aff).part_mask.sum() == 0


def test_part_prior_needs_weights_that_record_their_class_weights(tmp_path):
    net = L.build_network(TINY)
    L.save_checkpoint(tmp_path / "plain.pt", net, {"command": "test"})
    with pytest.raises(InputError) as e:
        L.LearnedGrounder(tmp_path / "plain.pt", part_prior_power=0.5)
    assert "class weights" in str(e.value) and "\n" not in str(e.value)
    assert L.LearnedGrounder(tmp_path / "plain.pt")._part_prior is None  # off: any checkpoint
    L.save_checkpoint(tmp_path / "cw.pt", net, {"class_weights": [2.0] * len(CLASSES)})
    g = L.LearnedGrounder(tmp_path / "cw.pt", part_prior_power=0.5)
    assert np.allclose(g._part_prior, 2.0 ** -0.5)
    with pytest.raises(InputError, match="part_prior_power"):
        L.LearnedGrounderConfig(part_prior_power=3.0)


def test_class_weights_downweight_frequent_classes():
    labels = np.zeros((1, 10, 10), dtype=np.uint8)
    labels[0, :2, :2] = 5
    w = T.class_weights(labels)
    assert w[0] < w[5] and w[7] == 1.0


@pytest.mark.slow
def test_rendered_training_scenes_label_the_parts(tmp_path):
    shards = T.render_dataset(tmp_path, 2, progress=False, width=160, height=120)
    data = T.load_shards(shards)
    assert data["rgb"].shape == (2, 60, 80, 3) and data["label"].shape == (2, 60, 80)
    assert list(data["seeds"]) == [T.TRAIN_SEED_MIN, T.TRAIN_SEED_MIN + 1]
    setting, category, _ = T.scene_plan(0)
    assert setting == "single" and category == "cup"
    present = set(np.unique(data["label"][0]).tolist())
    assert CLASS_INDEX[("cup", "body")] in present and present <= {0, *range(len(CLASSES))}
    # cached: a second call reuses the shard without rendering
    assert T.render_dataset(tmp_path, 2, progress=False, width=160, height=120) == shards


@pytest.mark.slow
def test_shipped_weights_find_the_cup_handle_in_a_benchmark_scene():
    if not L.DEFAULT_WEIGHTS.is_file():
        pytest.skip("no shipped weights in this checkout")
    from affordgrasp.sim.scenes import make_scene

    g = L.LearnedGrounder(threads=1)
    with make_scene("single", "cup", 0) as scene:
        r = scene.render()
    res = g.ground(r.observation, Affordance("", "cup", "handle", ""))
    gt = r.part_masks[(scene.target.instance_id, "handle")]
    assert res.part_mask.shape == gt.shape
    assert (res.part_mask & gt).sum() / (res.part_mask | gt).sum() >= 0.5


@pytest.mark.slow
@pytest.mark.parametrize("grounder,source", [("learned", "perceived"), ("oracle", "simulator")])
def test_episode_records_where_its_candidate_labels_came_from(grounder, source):
    if grounder == "learned" and not L.DEFAULT_WEIGHTS.is_file():
        pytest.skip("no shipped weights in this checkout")
    from affordgrasp.bench.episode import run_episode
    from affordgrasp.bench.spec import EpisodeSpec

    spec = EpisodeSpec("ours", "clutter", "hammer", 1,
                       {"reasoner": "knowledge", "grounder": grounder, "grasp": "antipodal"})
    rec = run_episode(spec)
    assert rec["candidates_source"] == source
    assert rec["backends"]["grounder"] == grounder
    if grounder == "learned":
        assert "hammer" in rec["candidates_simulator"]
        assert rec["candidates"] == L.LearnedGrounder().labels(_render_obs("clutter", "hammer", 1))
    else:
        assert "candidates_simulator" not in rec


def _render_obs(setting, category, seed):
    from affordgrasp.sim.scenes import make_scene

    with make_scene(setting, category, seed) as scene:
        return scene.render().observation


def test_grounding_carries_the_asked_parts_per_pixel_confidence():
    """``part_confidence``: the renormalised probability of the asked part per frame pixel, high on
    the part, low on the object's other parts, off the object the nearest object pixel's."""
    lab, depth = _cup_scene()
    aff = Affordance("drink", "cup", "handle", "grasp")
    assert _grounder(lab).ground(_obs(depth=depth), aff).part_confidence is None  # only when asked
    res = _grounder(lab, confidence_map=True).ground(_obs(depth=depth), aff)
    conf = res.part_confidence
    assert conf is not None and conf.shape == res.part_mask.shape and conf.dtype == np.float32
    assert 0.0 <= conf.min() and conf.max() <= 1.0
    # the handle's silhouette against the background stays sure; only its seam with the body is not
    assert np.median(conf[res.part_mask]) > 0.99 and conf[res.part_mask].mean() > 0.9
    assert conf[res.part_mask].min() >= 0.4
    body = res.object_mask & ~res.part_mask
    assert body.any() and conf[body].mean() < 0.05
    # off the object: the nearest object pixel's value (the masks the pipeline grows stay the object's)
    v, u = np.nonzero(res.part_mask)
    right = u.max() + 1  # the handle's outer edge, and beyond it the background
    rows = v[u == u.max()]
    assert not res.object_mask[rows, right].any()
    assert np.allclose(conf[rows, right], conf[rows, right - 1]) and conf[rows, right].min() > 0.9
    assert conf[~res.object_mask].max() <= 1.0


def test_the_confidence_window_equals_the_whole_frames_upsampling():
    """``part_confidence_map`` upsamples only a crop around the object: the same values as the whole
    frame's upsampling, renormalised, with off-object pixels given their nearest object pixel's."""
    from scipy import ndimage

    from affordgrasp.grounding.upsampling import CONFIDENCE_GROW_PX, part_confidence_map, upsample

    probs = np.random.default_rng(0).random((24, 32, 3)).astype(np.float32)
    for box in ((10, 30, 12, 40), (0, 6, 0, 9), (40, 48, 55, 64)):
        mask = np.zeros((48, 64), bool)
        mask[box[0]:box[1], box[2]:box[3]] = True
        up = upsample(probs, (48, 64), 2)
        ref = np.clip(up[..., 1] / up.sum(-1), 0, 1)
        _, (r, c) = ndimage.distance_transform_edt(~mask, return_distances=True, return_indices=True)
        got = part_confidence_map(probs, 1, mask, 2)
        near = ndimage.binary_dilation(mask, iterations=CONFIDENCE_GROW_PX)
        assert np.allclose(got[near], ref[r, c][near], atol=1e-6)
        assert np.allclose(got[mask], ref[mask], atol=1e-6)
