"""The ``marks`` grounder: numbered marks drawn, the VLM asked over the OpenAI-compatible protocol (a fake
server on loopback), replies constrained and validated, failures retried and surfaced; the oracle
picker (a test double that chooses by ground-truth IoU); the record kept with the plan."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest
from fake_openai_server import FakeChatServer, clear_proxy_env
from PIL import Image
from test_segmentation import GREEN_HANDLE_MUG, MUG, SCENE, K, render

from affordgrasp import registry
from affordgrasp.errors import ConfigError, GroundingError, InputError
from affordgrasp.grounding import marks as marks_mod
from affordgrasp.grounding import marks_box
from affordgrasp.segmentation.metrics import iou
from affordgrasp.segmentation.tabletop import segment_tabletop
from affordgrasp.types import Affordance, Observation

pytest.importorskip("openai")

AFF = Affordance(task="drink coffee", object="mug", part="handle", affordance="grasp the handle")


def reply(mark, why="because") -> str:
    return json.dumps({"mark": mark, "reasoning": why})


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    clear_proxy_env(monkeypatch)


@pytest.fixture(scope="module")
def frame():
    rgb, depth, T, inst, part = render(SCENE)
    return Observation(rgb, depth, K, T), inst, part


def grounder(server, **kw):
    cfg = {"base_url": server.base_url, "model": "fake-vlm", "api_key": "k", "timeout_s": 2.0,
           "max_retries": 2, "retry_base_delay_s": 0.01}
    cfg.update(kw)
    return registry.create("grounder", "marks", **cfg)


def _image(req) -> np.ndarray:
    user = req["messages"][-1]["content"]
    url = [c for c in user if c["type"] == "image_url"][0]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))


def test_marks_drawn_schema_examples_and_record(frame):
    obs, inst, part = frame
    seg = segment_tabletop(obs.rgb, obs.depth_m, obs.intrinsics, obs.T_world_camera)
    with FakeChatServer([("content", reply(1)), ("content", reply(2, "the loop"))]) as srv:
        g = grounder(srv).ground(obs, AFF)
    assert len(srv.requests) == 2
    r_obj, r_part = srv.requests
    # the object question: every instance a mark, the reply's mark an enum of exactly those
    ids = seg.ids
    fmt = r_obj["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    assert fmt["json_schema"]["schema"]["properties"]["mark"]["enum"] == ids
    assert marks_mod.OBJECT_RULE in r_obj["messages"][0]["content"]
    img = _image(r_obj)
    assert img.shape[:2] == obs.rgb.shape[:2]
    for i in ids:  # each mark tints its instance: the image differs from the frame there
        m = seg.mask(i)
        assert np.abs(img[m].astype(int) - obs.rgb[m].astype(int)).mean() > 10
    assert (img[seg.instances == 0] == obs.rgb[seg.instances == 0]).all(axis=-1).mean() > 0.9
    # worked examples from data, as user / assistant pairs before the question
    ex = [m for m in r_obj["messages"][1:-1]]
    assert [m["role"] for m in ex] == ["user", "assistant"] and json.loads(ex[1]["content"])["mark"] == 2
    assert len(r_part["messages"]) == 2 + 2 * 2
    # the part question: one tile per proposal of the chosen instance
    props = seg.parts[1][:12]  # the grounder shows at most max_proposals (12) of them
    assert r_part["response_format"]["json_schema"]["schema"]["properties"]["mark"]["enum"] == \
        list(range(1, len(props) + 1))
    tiles = _image(r_part)
    assert tiles.shape[0] % 224 == 0 and tiles.shape[1] % 224 == 0
    assert "handle of the mug" in r_part["messages"][-1]["content"][0]["text"]
    # the grounding and its record
    assert np.array_equal(g.object_mask, seg.mask(1)) and np.array_equal(g.part_mask, props[1].mask)
    rec = g.info["marks"]
    assert rec["object_mark"] == 1 and rec["part_mark"] == 2 and rec["picker"].startswith("vlm")
    assert [m["mark"] for m in rec["marks"]] == ids and len(rec["part_marks"]) == len(props)
    assert [r["mark"] for r in rec["replies"]] == [1, 2] and rec["replies"][1]["reasoning"] == "the loop"
    assert "mark 1 of" in g.object_label and "proposal 2 of" in g.part_label


def test_malformed_and_out_of_range_replies_are_retried_and_kept(frame):
    obs, _, _ = frame
    script = [("content", "I think it is the red one"), ("content", reply(99)), ("content", '{"mark": "2"}'),
              ("content", "```json\n" + reply(1) + "\n```")]
    with FakeChatServer(script) as srv:
        g = grounder(srv, max_retries=3).ground(obs, AFF)
    rec = g.info["marks"]["replies"]
    assert "no JSON object" in rec[0]["error"] and "not among the marks" in rec[1]["error"]
    assert rec[2]["mark"] == 2 and rec[3]["mark"] == 1  # "2" as a string is read; the fenced reply too
    assert g.info["marks"]["object_mark"] == 2


def test_only_out_of_range_replies_fail_clearly(frame):
    obs, _, _ = frame
    with FakeChatServer([("content", reply(42))]) as srv:
        with pytest.raises(GroundingError, match="not among the marks shown"):
            grounder(srv, max_retries=1).ground(obs, AFF)
    assert len(srv.requests) == 2


def test_timeout_and_auth_errors(frame):
    obs, _, _ = frame
    with FakeChatServer([("sleep", 1.5, reply(1))]) as srv:
        with pytest.raises(GroundingError, match="timed out"):
            grounder(srv, timeout_s=0.3, max_retries=1).ground(obs, AFF)
    with FakeChatServer([("status", 401, "bad key")]) as srv:
        with pytest.raises(GroundingError, match="HTTP 401"):
            grounder(srv).ground(obs, AFF)
    assert len(srv.requests) == 1  # not retried


def test_a_server_rejecting_json_schema_gets_json_object(frame):
    obs, _, _ = frame
    script = [("status", 400, "response_format type json_schema is not supported"), ("content", reply(1)),
              ("content", reply(1))]
    with FakeChatServer(script) as srv:
        grounder(srv, max_retries=0).ground(obs, AFF)
    assert srv.requests[1]["response_format"]["type"] == "json_object"
    assert srv.requests[2]["response_format"]["type"] == "json_object"


def test_oracle_picker_chooses_by_ground_truth_and_says_so():
    rgb, depth, T, inst, part = render(MUG)
    obs = Observation(rgb, depth, K, T)
    ctx = {"instance_mask": inst, "labels": {1: "mug"}, "target_instance": 1,
           "part_masks": {(1, "body"): (inst == 1) & (part == 1), (1, "handle"): (inst == 1) & (part == 2)}}
    g = registry.create("grounder", "marks", picker="oracle").ground(obs, AFF, ctx)
    assert iou(g.object_mask, inst == 1) > 0.8
    assert iou(g.part_mask, ctx["part_masks"][(1, "handle")]) >= 0.5
    rec = g.info["marks"]
    assert "oracle" in rec["picker"] and all(r["oracle"] for r in rec["replies"])
    assert "oracle" in g.object_label and "oracle" in g.part_label
    with pytest.raises(InputError, match="simulator's segmentation"):
        registry.create("grounder", "marks", picker="oracle").ground(obs, AFF, {})
    with pytest.raises(GroundingError, match="not in view"):
        registry.create("grounder", "marks", picker="oracle").ground(
            obs, Affordance("cut", "knife", "handle", ""), ctx)


def test_an_attached_handle_is_shown_taken_as_the_part_and_joins_the_object(frame):
    # a handle of another colour is its own instance, attached to the body: the part tiles show it,
    # the VLM may take it, and the grounding's object mask then holds body and handle
    rgb, depth, T, inst, part = render(GREEN_HANDLE_MUG)
    obs = Observation(rgb, depth, K, T)
    seg = segment_tabletop(rgb, depth, K, T)
    body = max(seg.ids, key=lambda i: iou(seg.mask(i), (inst == 1) & (part == 1)))
    props = seg.parts[body]
    k = 1 + next(n for n, p in enumerate(props) if p.kind == "attached")
    with FakeChatServer([("content", reply(body)), ("content", reply(k))]) as server:
        g = grounder(server).ground(obs, AFF)
        tiles = _image(server.requests[1])
    handle = (inst == 1) & (part == 2)
    assert iou(g.part_mask, handle) > 0.7 and "attached" in g.part_label
    assert iou(g.object_mask, inst == 1) > 0.8 and g.object_mask.sum() > seg.mask(body).sum()
    assert tiles.shape[0] >= 224 and g.info["marks"]["part_marks"][k - 1]["kind"] == "attached"


def test_options_and_examples(tmp_path):
    with pytest.raises(ConfigError, match="picker"):
        registry.create("grounder", "marks", picker="guess")
    assert len(marks_mod.load_mark_examples()) >= 2
    bad = tmp_path / "ex.json"
    bad.write_text(json.dumps({"examples": [{"step": "object", "object": "mug", "part": "handle", "task": "t",
                                             "marks": [1, 2], "scene": "s", "answer": {"mark": 3}}]}))
    with pytest.raises(InputError, match="example 1"):
        marks_mod.load_mark_examples(bad)
    schema = marks_mod.mark_schema([3, 1])
    assert schema["properties"]["mark"]["enum"] == [3, 1] and schema["additionalProperties"] is False


def test_the_record_reaches_grasp_json(frame):
    from affordgrasp.pipeline import Pipeline, PipelineConfig
    from affordgrasp.reasoning.oracle import OracleReasoner

    obs, _, _ = frame
    with FakeChatServer([("content", reply(1)), ("content", reply(1))]) as srv:
        pipe = Pipeline(PipelineConfig(grounder="marks", grasp="antipodal", selector="ours",
                                       grounder_options={"base_url": srv.base_url, "api_key": "k",
                                                         "model": "fake-vlm"}))
        res = pipe.plan(obs, "I want coffee", reasoner=OracleReasoner(object="mug", part="handle"))
    doc = res.to_json()
    assert doc["grounding"]["info"]["marks"]["object_mark"] == 1
    assert doc["backends"]["grounder"] == "marks"
    json.dumps(doc)  # JSON-able


# ---------------------------------------------------------------- box / point mode


def box_reply(box, points=(), why="there") -> str:
    return json.dumps({"box": [float(v) for v in box], "points": [list(p) for p in points], "reasoning": why})


def _bbox(mask, grow=0):
    v, u = np.nonzero(mask)
    H, W = mask.shape
    return [max(0, u.min() - grow), max(0, v.min() - grow), min(W, u.max() + 1 + grow), min(H, v.max() + 1 + grow)]


def _centre_pixel(mask):
    """A pixel of ``mask`` (the one nearest its centroid), as (x, y) at the pixel's centre."""
    v, u = np.nonzero(mask)
    k = int(np.argmin((v - v.mean()) ** 2 + (u - u.mean()) ** 2))
    return float(u[k]) + 0.5, float(v[k]) + 0.5


def _box_scene(frame):
    obs, inst, part = frame
    seg = segment_tabletop(obs.rgb, obs.depth_m, obs.intrinsics, obs.T_world_camera)
    found = {g: max(seg.ids, key=lambda i, g=g: iou(seg.mask(i), inst == g)) for g in (1, 2, 3, 4)}
    mug = found[1]
    view = marks_box.part_view(seg.mask(mug))
    handle = (inst == 1) & (part == 2)

    def in_view(box_or_pt):  # frame pixels -> pixels of the part view shown to the VLM
        xy = np.asarray(box_or_pt, float).reshape(-1, 2)
        return ((xy - [view.u0, view.v0]) * view.scale).ravel().tolist()

    return obs, seg, found, view, handle, in_view


def test_box_mode_selects_the_instance_and_part_the_box_names(frame):
    obs, seg, found, view, handle, in_view = _box_scene(frame)
    mug = found[1]
    part_box = in_view(_bbox(handle & seg.mask(mug)))
    part_pt = in_view(_centre_pixel(handle & seg.mask(mug)))
    with FakeChatServer([("content", box_reply(_bbox(seg.mask(mug), 2), [_centre_pixel(seg.mask(mug))])),
                         ("content", box_reply(part_box, [part_pt], "the loop"))]) as srv:
        g = grounder(srv, mode="box").ground(obs, AFF)
    assert len(srv.requests) == 2
    r_obj, r_part = srv.requests
    # the object question: the plain image, the box schema (strict: every field required)
    assert np.array_equal(_image(r_obj), obs.rgb)
    fmt = r_obj["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    schema = fmt["json_schema"]["schema"]
    assert schema["required"] == ["box", "points", "reasoning"] and schema["additionalProperties"] is False
    assert schema["properties"]["box"] == {"type": "array", "items": {"type": "number"}, "minItems": 4,
                                           "maxItems": 4}
    assert schema["properties"]["points"]["type"] == "array"
    assert "320x240 pixels" in r_obj["messages"][-1]["content"][0]["text"]
    assert marks_box.BOX_OBJECT_RULE in r_obj["messages"][0]["content"]
    ex = r_obj["messages"][1:-1]  # the box examples of the object step, from data
    assert [m["role"] for m in ex] == ["user", "assistant"] and "box" in json.loads(ex[1]["content"])
    # the part question: the mug's crop, enlarged, everything outside the mug greyed
    tiles = _image(r_part)
    assert (tiles.shape[1], tiles.shape[0]) == view.size
    m = seg.mask(mug)[view.v0:view.v1, view.u0:view.u1]
    crop = obs.rgb[view.v0:view.v1, view.u0:view.u1]
    small = tiles[::view.scale, ::view.scale]
    assert np.array_equal(small[m], crop[m]) and not np.array_equal(small[~m], crop[~m])
    assert "handle of the mug" in r_part["messages"][-1]["content"][0]["text"]
    # the grounding: the mug, and a proposal on its handle (not the whole mug)
    assert np.array_equal(g.object_mask, seg.mask(mug))
    rec = g.info["marks"]
    assert rec["mode"] == "box" and rec["object_mark"] == mug and rec["part_fallback"] is False
    k = rec["part_mark"]
    props = seg.parts[mug][:12]
    assert np.array_equal(g.part_mask, props[k - 1].mask) and props[k - 1].kind != "whole"
    assert iou(g.part_mask, handle) >= 0.5
    assert rec["object_box"] == [float(v) for v in _bbox(seg.mask(mug), 2)]
    assert rec["part_box"] == [round(v, 2) for v in part_box] and len(rec["part_points"]) == 1
    assert rec["part_view"]["scale"] == view.scale
    obj_rep, part_rep = rec["replies"]
    assert obj_rep["mark"] == mug and sum(s["selected"] for s in obj_rep["instances"]) == 1
    assert part_rep["reasoning"] == "the loop" and len(part_rep["proposals"]) == len(props)
    assert "box mode" in g.object_label and f"proposal {k} of" in g.part_label
    json.dumps(rec)  # JSON-able


def test_box_mode_another_box_another_instance_and_part(frame):
    """The selection follows the reply: the blue box's box selects it; a body box on the mug does not
    give the handle; a part box on the greyed background falls back to the whole instance."""
    obs, seg, found, view, handle, in_view = _box_scene(frame)
    mug = found[1]
    body = seg.mask(mug) & ~handle
    script = [("content", box_reply(_bbox(seg.mask(found[2]), 1))),
              ("content", box_reply([0, 0, 4, 4])),  # a corner of the crop: greyed background
              ("content", box_reply(_bbox(seg.mask(mug)), [_centre_pixel(body)])),
              ("content", box_reply(in_view(_bbox(body)), [in_view(_centre_pixel(body))]))]
    with FakeChatServer(script) as srv:
        g1 = grounder(srv, mode="box").ground(obs, AFF)
        g2 = grounder(srv, mode="box").ground(obs, AFF)
    assert g1.info["marks"]["object_mark"] == found[2] and np.array_equal(g1.object_mask, seg.mask(found[2]))
    assert g1.info["marks"]["part_fallback"] is True and g1.info["marks"]["part_mark"] is None
    assert np.array_equal(g1.part_mask, seg.mask(found[2])) and "whole instance" in g1.part_label
    assert g2.info["marks"]["object_mark"] == mug
    assert iou(g2.part_mask, handle) < 0.3 and iou(g2.part_mask, body) > 0.5


def test_box_mode_malformed_and_out_of_range_replies_are_retried_and_kept(frame):
    obs, seg, found, _, _, _ = _box_scene(frame)
    good = box_reply(_bbox(seg.mask(found[3])))
    script = [("content", "the can is on the right"),
              ("content", box_reply([10, 10, 400, 100])),                     # past the 320 px width
              ("content", json.dumps({"box": [200, 150, 100, 50], "points": []})),  # inverted
              ("content", json.dumps({"box": ["a", 1, 2, 3], "points": []})),
              ("content", box_reply([1, 1, 3, 3])),                           # selects nothing
              ("content", "```json\n" + good + "\n```")]
    with FakeChatServer(script + [("content", box_reply([0, 0, 1, 1]))]) as srv:
        g = grounder(srv, mode="box", max_retries=5).ground(obs, AFF)
    rec = g.info["marks"]["replies"]
    errs = [r.get("error", "") for r in rec[:5]]
    assert "no JSON object" in errs[0] and "outside the 320x240 image" in errs[1]
    assert "inverted" in errs[2] and "not a number" in errs[3] and "select no segment" in errs[4]
    assert rec[5]["mark"] == found[3] and g.info["marks"]["object_mark"] == found[3]
    assert all(r["content"] is not None for r in rec[:5])  # the replies themselves are kept


@pytest.mark.parametrize("bad", [box_reply([0, 0, 330, 10]), box_reply([-1, 0, 10, 10]),
                                 box_reply([5, 5, 50, 50], [[400, 5]]), '{"box": [1, 2, 3]}'],
                         ids=["past_width", "negative", "point_outside", "three_numbers"])
def test_box_mode_only_bad_boxes_fail_with_one_line(frame, bad):
    obs, _, _ = frame
    with FakeChatServer([("content", bad)]) as srv:
        with pytest.raises(GroundingError, match="no valid object box after 2 attempt") as e:
            grounder(srv, mode="box", max_retries=1).ground(obs, AFF)
    assert "\n" not in str(e.value)
    assert len(srv.requests) == 2


def test_box_mode_options_parser_and_examples(tmp_path):
    with pytest.raises(ConfigError, match="mode"):
        registry.create("grounder", "marks", mode="points")
    with pytest.raises(ConfigError, match="picker 'vlm'"):
        registry.create("grounder", "marks", mode="box", picker="oracle")
    r = marks_box.parse_box_reply('{"bbox_2d": [1, 2, 30, 40.5], "label": "mug"}', 64, 48)  # Qwen2.5-VL's key
    assert r.box == (1.0, 2.0, 30.0, 40.5) and r.points == ()
    with pytest.raises(marks_box.BadBoxReply, match="not a number"):
        marks_box.parse_box_reply('{"box": [true, 2, 30, 40], "points": []}', 64, 48)
    assert {e.step for e in marks_box.load_box_examples()} == {"object", "part"}
    bad = tmp_path / "ex.json"
    bad.write_text(json.dumps({"examples": [{"step": "part", "object": "mug", "part": "handle", "task": "t",
                                             "size": [100, 100], "scene": "s",
                                             "answer": {"box": [10, 10, 120, 20], "points": []}}]}))
    with pytest.raises(InputError, match="example 1"):
        marks_box.load_box_examples(bad)


def test_box_mode_points_decide_within_a_loose_box(frame):
    """A box around the whole table holds every instance; the point on the green can selects it, and
    without the point the box's best-covered instance is another one."""
    obs, seg, found, _, _, _ = _box_scene(frame)
    can = found[3]
    whole = [0, 0, 320, 240]
    script = [("content", box_reply(whole, [_centre_pixel(seg.mask(can))])), ("content", box_reply([0, 0, 8, 8])),
              ("content", box_reply(whole)), ("content", box_reply([0, 0, 8, 8]))]
    with FakeChatServer(script) as srv:
        g1 = grounder(srv, mode="box").ground(obs, AFF)
        g2 = grounder(srv, mode="box").ground(obs, AFF)
    assert g1.info["marks"]["object_mark"] == can and g1.info["marks"]["object_points"]
    inst = g2.info["marks"]["replies"][0]["instances"]
    assert all(s["selected"] for s in inst)  # every instance lies inside the loose box
    assert g2.info["marks"]["object_mark"] == max(inst, key=lambda s: s["box_iou"])["mark"] != can


def test_box_mode_a_server_rejecting_json_schema_gets_json_object_with_the_box_schema(frame):
    obs, seg, found, _, _, _ = _box_scene(frame)
    script = [("status", 400, "response_format type json_schema is not supported"),
              ("content", box_reply(_bbox(seg.mask(found[2])))), ("content", box_reply([0, 0, 8, 8]))]
    with FakeChatServer(script) as srv:
        g = grounder(srv, mode="box", max_retries=0).ground(obs, AFF)
    assert [r["response_format"]["type"] for r in srv.requests] == ["json_schema", "json_object", "json_object"]
    assert srv.requests[1]["response_format"]["schema"] == marks_box.box_schema()
    assert g.info["marks"]["object_mark"] == found[2] and "HTTP 400" in g.info["marks"]["replies"][0]["error"]
