"""The transformers grounder end to end on tiny randomly initialised models (no weights).

With random weights the boxes and masks mean nothing: these tests check the
two-step flow (what the detector is shown and asked), the post-processing
(shapes, boxes inside the image, part mask inside the object mask, scores in
[0, 1]), loading from local directories and the configuration errors.
"""

import numpy as np
import pytest

transformers = pytest.importorskip("transformers")
torch = pytest.importorskip("torch")

from affordgrasp import registry
from affordgrasp.errors import ConfigError, GroundingError
from affordgrasp.grounding.hf import PART_NOT_FOUND, TransformersGrounder, _box_pixels
from affordgrasp.types import Affordance, CameraIntrinsics, Observation

H, W = 48, 80
LETTERS = "abcdefghijklmnopqrstuvwxyz"


def _sam():
    from transformers import (
        SamConfig,
        SamImageProcessor,
        SamMaskDecoderConfig,
        SamModel,
        SamProcessor,
        SamPromptEncoderConfig,
        SamVisionConfig,
    )

    torch.manual_seed(0)
    vc = SamVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                         image_size=64, patch_size=16, output_channels=16, num_pos_feats=8,
                         global_attn_indexes=[1], window_size=2, mlp_dim=64)
    pc = SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=16, mask_input_channels=4)
    mc = SamMaskDecoderConfig(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, mlp_dim=32,
                              iou_head_hidden_dim=16)
    model = SamModel(SamConfig(vision_config=vc.to_dict(), prompt_encoder_config=pc.to_dict(),
                               mask_decoder_config=mc.to_dict())).eval()
    proc = SamProcessor(image_processor=SamImageProcessor(
        size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
        mask_size={"longest_edge": 16}, mask_pad_size={"height": 16, "width": 16}))
    return model, proc


def _owlv2():
    from transformers import (
        CLIPTokenizer,
        Owlv2Config,
        Owlv2ForObjectDetection,
        Owlv2ImageProcessor,
        Owlv2Processor,
    )

    torch.manual_seed(0)
    # id 0 is a plain token: OWLv2 drops queries whose first (start) token id is 0
    vocab = {"!": 0}
    vocab.update({c: len(vocab) + i for i, c in enumerate(LETTERS)})
    vocab.update({c + "</w>": len(vocab) + i for i, c in enumerate(LETTERS)})
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)  # highest id: pooled at argmax(input_ids)
    tok = CLIPTokenizer(vocab=vocab, merges=[], model_max_length=24)
    proc = Owlv2Processor(image_processor=Owlv2ImageProcessor(size={"height": 64, "width": 64}), tokenizer=tok)
    text = {"vocab_size": len(vocab), "hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                "num_attention_heads": 2, "max_position_embeddings": 24, "bos_token_id": vocab["<|startoftext|>"],
                "eos_token_id": vocab["<|endoftext|>"], "pad_token_id": vocab["<|endoftext|>"]}
    vision = {"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1, "num_attention_heads": 2,
                  "image_size": 64, "patch_size": 16}
    model = Owlv2ForObjectDetection(Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)).eval()
    return model, proc


def _grounding_dino():
    from transformers import (
        BertTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoImageProcessor,
        GroundingDinoProcessor,
    )

    torch.manual_seed(0)
    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "of", "mug", "handle"]
    words += list(LETTERS) + ["##" + c for c in LETTERS]
    words = list(dict.fromkeys(words))
    tok = BertTokenizer(vocab={w: i for i, w in enumerate(words)}, model_max_length=32)  # vocab=, not vocab_file
    proc = GroundingDinoProcessor(
        image_processor=GroundingDinoImageProcessor(size={"shortest_edge": 64, "longest_edge": 96}),
        tokenizer=tok)
    cfg = GroundingDinoConfig(
        backbone_config={"model_type": "swin", "image_size": 64, "patch_size": 4, "embed_dim": 8,
                         "depths": [1, 1, 1, 1], "num_heads": [1, 1, 1, 1], "window_size": 2, "out_indices": [2, 3, 4]},
        text_config={"model_type": "bert", "vocab_size": len(words), "hidden_size": 32, "num_hidden_layers": 1,
                         "num_attention_heads": 2, "intermediate_size": 64, "max_position_embeddings": 32},
        d_model=32, encoder_layers=1, decoder_layers=2, encoder_ffn_dim=64, decoder_ffn_dim=64,
        encoder_attention_heads=2, decoder_attention_heads=2, num_queries=12, max_text_len=32,
        encoder_n_points=2, decoder_n_points=2)
    return GroundingDinoForObjectDetection(cfg).eval(), proc


class RecordingProcessor:
    """Delegates to a real processor and records what each call was shown and asked."""

    def __init__(self, inner):
        self._inner = inner
        self.calls = []

    def __call__(self, *args, images=None, text=None, **kwargs):
        self.calls.append({"image": np.asarray(images).copy(), "text": text})
        return self._inner(*args, images=images, text=text, **kwargs)

    def __getattr__(self, name):
        return getattr(self._inner, name)


@pytest.fixture(scope="module")
def sam():
    return _sam()


@pytest.fixture(scope="module")
def owlv2():
    return _owlv2()


@pytest.fixture(scope="module")
def gdino():
    return _grounding_dino()


def _obs():
    rgb = np.random.default_rng(3).integers(1, 256, size=(H, W, 3), dtype=np.uint8)  # no black pixel
    return Observation(rgb, np.full((H, W), 0.7, np.float32), CameraIntrinsics(W, H, 60.0, 60.0, W / 2, H / 2))


AFF = Affordance(task="drink coffee", object="mug", part="handle", affordance="hold")


def _check_grounding(g, obs):
    assert g.object_box_xyxy.shape == (4,)
    x0, y0, x1, y1 = g.object_box_xyxy
    assert 0 <= x0 < x1 <= W and 0 <= y0 < y1 <= H
    for m in (g.object_mask, g.part_mask):
        assert m.shape == (H, W) and m.dtype == bool
    assert g.object_mask.any() and g.part_mask.any()
    assert not (g.part_mask & ~g.object_mask).any()
    u0, v0, u1, v1 = _box_pixels(g.object_box_xyxy, W, H)
    inside = np.zeros((H, W), bool)
    inside[v0:v1, u0:u1] = True
    assert not (g.object_mask & ~inside).any()
    assert set(g.scores) == {"object_box", "part_box", "object_mask", "part_mask"}
    assert all(0.0 <= v <= 1.0 for v in g.scores.values())


def _check_two_steps(calls, g, obs):
    assert len(calls) == 2
    first, second = calls
    assert np.array_equal(first["image"], obs.rgb)
    assert "mug" in str(first["text"]) and "handle" not in str(first["text"])
    u0, v0, u1, v1 = _box_pixels(g.object_box_xyxy, W, H)
    inside = np.zeros((H, W), bool)
    inside[v0:v1, u0:u1] = True
    assert np.array_equal(second["image"][inside], obs.rgb[inside])
    assert not second["image"][~inside].any()  # black outside the object box
    assert "handle" in str(second["text"]) and "mug" in str(second["text"])


@pytest.mark.parametrize("detector", ["owlv2", "grounding_dino"])
def test_two_step_flow_and_post_processing(detector, sam, owlv2, gdino):
    det_model, det_proc = owlv2 if detector == "owlv2" else gdino
    spy = RecordingProcessor(det_proc)
    g = registry.create("grounder", "transformers", detector=detector, detector_model=det_model,
                        detector_processor=spy, sam_model=sam[0], sam_processor=sam[1],
                        box_threshold=0.0, text_threshold=0.0, part_inside_fraction=1e-6)
    obs = _obs()
    res = g.ground(obs, AFF)
    _check_two_steps(spy.calls, res, obs)
    _check_grounding(res, obs)
    if detector == "owlv2":  # with this seed OWLv2 returns a part box overlapping the object box
        assert res.part_label == "handle of a mug" or res.part_label.startswith("handle of a mug (box")
    if res.part_label == PART_NOT_FOUND:  # random weights: the tiny Grounding DINO may find no part box
        assert res.scores["part_box"] == 0.0 and np.array_equal(res.part_mask, res.object_mask)


def test_part_not_found_falls_back_to_object_box(sam, owlv2, monkeypatch):
    g = TransformersGrounder(detector="owlv2", detector_model=owlv2[0], detector_processor=owlv2[1],
                             sam_model=sam[0], sam_processor=sam[1], box_threshold=0.0)
    real = g.detect
    queries = []

    def detect(rgb, qs):
        queries.append(list(qs))
        out = real(rgb, qs)
        if "handle" in qs[0]:  # the part query: the detector finds nothing
            out[0]["boxes"], out[0]["scores"] = out[0]["boxes"][:0], out[0]["scores"][:0]
        return out

    monkeypatch.setattr(g, "detect", detect)
    res = g.ground(_obs(), AFF)
    assert queries == [["a mug"], ["handle of a mug"]]
    assert res.scores["part_box"] == 0.0 and res.part_label == PART_NOT_FOUND
    assert np.array_equal(res.part_mask, res.object_mask)
    _check_grounding(res, _obs())


def test_part_boxes_outside_the_object_box_are_ignored(sam, owlv2, monkeypatch):
    g = TransformersGrounder(detector="owlv2", detector_model=owlv2[0], detector_processor=owlv2[1],
                             sam_model=sam[0], sam_processor=sam[1], box_threshold=0.0)
    obj_box = np.array([10.0, 10.0, 40.0, 30.0])

    def detect(rgb, qs):
        if "handle" in qs[0]:
            return [{"query": qs[0], "boxes": np.array([[50.0, 5.0, 70.0, 20.0], [20.0, 12.0, 30.0, 28.0]]),
                     "scores": np.array([0.9, 0.4])}]
        return [{"query": qs[0], "boxes": obj_box[None], "scores": np.array([0.8])}]

    monkeypatch.setattr(g, "detect", detect)
    res = g.ground(_obs(), AFF)
    assert np.allclose(res.object_box_xyxy, obj_box)
    assert res.scores["object_box"] == pytest.approx(0.8)
    assert res.scores["part_box"] == pytest.approx(0.4)  # the higher-scored box lies outside the object
    assert not res.part_mask[:, :20].any() and not res.part_mask[:, 30:].any()


def test_object_not_found_raises(sam, owlv2):
    g = TransformersGrounder(detector="owlv2", detector_model=owlv2[0], detector_processor=owlv2[1],
                             sam_model=sam[0], sam_processor=sam[1], box_threshold=1.0)
    with pytest.raises(GroundingError, match="'mug' is not in view"):
        g.ground(_obs(), AFF)


def test_candidates(sam, owlv2):
    g = TransformersGrounder(detector="owlv2", detector_model=owlv2[0], detector_processor=owlv2[1],
                             sam_model=sam[0], sam_processor=sam[1], box_threshold=0.0)
    found = g.candidates(_obs().rgb, ["mug", "spoon", "hammer"])
    # OWLv2 gives each box its best query, so with random weights not every label wins a box
    assert found and len(set(found)) == len(found) and set(found) <= {"mug", "spoon", "hammer"}
    g.box_threshold = 1.0
    assert g.candidates(_obs().rgb, ["mug", "spoon"]) == []


@pytest.mark.parametrize("detector", ["owlv2", "grounding_dino"])
def test_loads_from_local_directories(detector, tmp_path, sam, owlv2, gdino):
    det_model, det_proc = owlv2 if detector == "owlv2" else gdino
    det_dir, sam_dir = tmp_path / detector, tmp_path / "sam"
    det_model.save_pretrained(det_dir)
    det_proc.save_pretrained(det_dir)
    sam[0].save_pretrained(sam_dir)
    sam[1].save_pretrained(sam_dir)
    g = registry.create("grounder", "transformers", detector=detector, detector_model=str(det_dir),
                        sam_model=str(sam_dir), box_threshold=0.0, text_threshold=0.0,
                        part_inside_fraction=1e-6)
    res = g.ground(_obs(), AFF)
    _check_grounding(res, _obs())
    assert type(g._det) is type(det_model) and isinstance(g._sam, transformers.SamModel)
    for a, b in zip(g._det.state_dict().values(), det_model.state_dict().values()):
        assert torch.equal(a, b)
    # the same weights give the same answer as the in-memory objects
    ref = TransformersGrounder(detector=detector, detector_model=det_model, detector_processor=det_proc,
                               sam_model=sam[0], sam_processor=sam[1], box_threshold=0.0,
                               text_threshold=0.0, part_inside_fraction=1e-6).ground(_obs(), AFF)
    assert np.allclose(res.object_box_xyxy, ref.object_box_xyxy, atol=1e-3)
    assert np.array_equal(res.object_mask, ref.object_mask)


def test_missing_models_give_config_errors(tmp_path):
    g = TransformersGrounder(detector="owlv2", detector_model=str(tmp_path / "nowhere"))
    with pytest.raises(ConfigError, match="directory not found: .*nowhere"):
        g.load()
    g = TransformersGrounder(detector="grounding_dino", detector_model="no-such-org/no-such-model")
    with pytest.raises(ConfigError, match="not in the local Hugging Face cache .*allow_download"):
        g.load()
    (tmp_path / "empty").mkdir()
    g = TransformersGrounder(detector="owlv2", detector_model=str(tmp_path / "empty"))
    with pytest.raises(ConfigError, match="cannot load the detector from"):
        g.load()


def test_config_validation(owlv2):
    with pytest.raises(ConfigError, match="detector must be one of"):
        TransformersGrounder(detector="yolo")
    with pytest.raises(ConfigError, match="box_threshold"):
        TransformersGrounder(box_threshold=1.5)
    with pytest.raises(ConfigError, match="part_query"):
        TransformersGrounder(part_query="{part}")
    with pytest.raises(ConfigError, match="needs its processor"):
        TransformersGrounder(detector="owlv2", detector_model=owlv2[0]).load()
    with pytest.raises(ConfigError, match="bad configuration"):
        registry.create("grounder", "transformers", no_such_option=1)
