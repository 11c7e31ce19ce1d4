"""The VLM prompt's in-context examples (data/vlm_examples.json or the user's file): the request
carries them as user / assistant turns before the question, and the reply parser still holds.
Against the loopback fake server of tests/fake_openai_server.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("openai")

from fake_openai_server import CANDS, GOOD, FakeChatServer, clear_proxy_env, make_reasoner

from affordgrasp.cli import main
from affordgrasp.errors import ConfigError, InputError
from affordgrasp.reasoning import prompts
from affordgrasp.reasoning.openai_vlm import parse_reply


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    clear_proxy_env(monkeypatch)


def make(server, **kw):
    return make_reasoner(server, **{"max_retries": 0, **kw})


def example(instruction, objects, obj, part, task="a task"):
    return {"instruction": instruction, "objects": objects,
            "answer": {"task": task, "object": obj,
                       "parts": [{"name": part, "affordance": "hold it here"}, {"name": "other", "affordance": "x"}],
                       "part": part, "affordance": f"grasp the {part}", "reasoning": "Task analysis: ... "}}


def _text(msg):
    c = msg["content"]
    return c if isinstance(c, str) else " ".join(p["text"] for p in c if p["type"] == "text")


def test_shipped_examples_are_three_step_and_pass_the_parser():
    exs = prompts.load_examples()
    assert len(exs) >= 1
    for e in exs:
        aff = parse_reply(json.dumps(e.answer), list(e.objects) if e.objects else None)
        assert aff.object in e.objects and aff.part in {p["name"] for p in e.answer["parts"]}
        assert len(e.answer["parts"]) >= 2
        low = e.answer["reasoning"].lower()
        assert low.index("task analysis") < low.index("relevant object") < low.index("parts and affordances")


def test_request_carries_the_examples_before_the_question():
    img = np.zeros((6, 8, 3), np.uint8)
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        aff = make(srv).reason("I am thirsty", rgb=img, candidates=CANDS)
    assert (aff.object, aff.part) == ("mug", "handle")  # the parser still reads the real reply
    msgs = srv.requests[0]["messages"]
    exs = prompts.load_examples()
    assert [m["role"] for m in msgs] == ["system"] + ["user", "assistant"] * len(exs) + ["user"]
    for k, e in enumerate(exs):
        user, assistant = msgs[1 + 2 * k], msgs[2 + 2 * k]
        assert e.instruction in _text(user) and ", ".join(e.objects) in _text(user)
        assert isinstance(user["content"], str)  # text only: no image with an example
        assert json.loads(assistant["content"]) == e.answer
    last = msgs[-1]
    assert "I am thirsty" in _text(last) and "mug, hammer, knife" in _text(last)
    assert [p["type"] for p in last["content"]] == ["text", "image_url"]
    assert srv.requests[0]["response_format"]["json_schema"]["strict"] is True


def test_user_examples_file_replaces_the_shipped_ones(tmp_path):
    f = tmp_path / "ex.json"
    f.write_text(json.dumps({"examples": [example("I need to mash garlic", ["pestle", "cup"], "pestle", "handle"),
                                          example("fetch the wine", ["wine glass", "box"], "wine glass", "stem")]}))
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        aff = make(srv, examples_path=str(f)).reason("I am thirsty", candidates=CANDS)
    assert aff.object == "mug"
    msgs = srv.requests[0]["messages"]
    assert [m["role"] for m in msgs] == ["system", "user", "assistant", "user", "assistant", "user"]
    assert "mash garlic" in _text(msgs[1]) and json.loads(msgs[2]["content"])["object"] == "pestle"
    assert "fetch the wine" in _text(msgs[3]) and json.loads(msgs[4]["content"])["part"] == "stem"
    shipped = {e.instruction for e in prompts.load_examples()}
    assert not any(s in _text(m) for m in msgs for s in shipped)


def test_zero_shot_sends_no_examples():
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        make(srv, few_shot=False).reason("I am thirsty", candidates=CANDS)
    assert [m["role"] for m in srv.requests[0]["messages"]] == ["system", "user"]
    with pytest.raises(ConfigError, match="few_shot"):
        make(srv, few_shot=False, examples_path="x.json")


@pytest.mark.parametrize("content", [
    "```json\n" + json.dumps(GOOD) + "\n```",
    "Task analysis first.\n" + json.dumps(GOOD, indent=2),
])
def test_parser_still_holds_with_examples(content):
    with FakeChatServer([("content", content)]) as srv:
        aff = make(srv).reason("I am thirsty", candidates=CANDS)
    assert (aff.object, aff.part, aff.task) == ("mug", "handle", "drink water")


def test_a_reply_copying_the_example_is_rejected_when_not_a_candidate():
    """A model that parrots the example's object (not in view) gets no answer through."""
    from affordgrasp.errors import ReasonerError

    e = prompts.load_examples()[0]
    with FakeChatServer([("content", json.dumps(dict(e.answer, object="teapot")))]) as srv, \
            pytest.raises(ReasonerError, match="not among the candidates"):
        make(srv).reason("I am thirsty", candidates=["cup", "hammer"])


@pytest.mark.parametrize("doc,needle", [
    ({"examples": []}, "non-empty list"),
    ({"examples": [{"objects": ["cup"], "answer": GOOD}]}, "no 'instruction'"),
    ({"examples": [{"instruction": "x", "objects": ["cup"]}]}, "no 'answer'"),
    ({"examples": [{"instruction": "x", "objects": ["cup"], "answer": {"task": "t"}}]}, "lacks object"),
    ({"examples": [{"instruction": "x", "objects": ["cup"], "answer": dict(GOOD, extra=1)}]}, "unknown field"),
    ({"examples": [{"instruction": "x", "objects": ["cup", "knife"], "answer": GOOD}]}, "not among the candidates"),
    ({"examples": [{"instruction": "x", "objects": ["mug"], "answer": dict(GOOD, part="spout")}]},
     "not one of its 'parts'"),
    ({"examples": [{"instruction": "x", "objects": ["mug"], "answer": dict(GOOD, parts="handle")}]}, "'parts'"),
])
def test_bad_examples_are_one_line_errors(doc, needle):
    with pytest.raises(InputError, match=needle) as ei:
        prompts.parse_examples(doc)
    assert "\n" not in str(ei.value)


def test_cli_options(capsys, tmp_path, monkeypatch):
    f = tmp_path / "ex.json"
    f.write_text(json.dumps({"examples": [example("open the jar", ["jar", "cup"], "jar", "lid")]}))
    monkeypatch.setenv("OPENAI_API_KEY", "k")
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        base = ["reason", "--reasoner", "openai", "--base-url", srv.base_url, "--model", "fake-vlm",
                "--instruction", "I am thirsty", "--objects", "mug,hammer,knife", "--max-retries", "0"]
        assert main(base + ["--vlm-examples", str(f)]) == 0
        assert main(base + ["--zero-shot"]) == 0
        assert main(base) == 0
    out = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [(o["object"], o["part"]) for o in out] == [("mug", "handle")] * 3
    roles = [[m["role"] for m in r["messages"]] for r in srv.requests]
    assert roles[0] == ["system", "user", "assistant", "user"]
    assert "open the jar" in _text(srv.requests[0]["messages"][1])
    assert roles[1] == ["system", "user"]
    assert len(roles[2]) == 2 + 2 * len(prompts.load_examples())
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(base + ["--vlm-examples", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read VLM examples" in err[0]


def test_plan_options_reach_the_openai_reasoner(tmp_path):
    """`plan` (and every command built on the shared backend arguments) passes --vlm-examples /
    --zero-shot to the openai reasoner, and refuses both at once."""
    import argparse

    from affordgrasp.commands._common import add_backend_arguments, reasoner_options

    p = argparse.ArgumentParser()
    add_backend_arguments(p)
    f = tmp_path / "ex.json"
    assert reasoner_options(p.parse_args(["--reasoner", "openai", "--zero-shot"])) == {"few_shot": False}
    assert reasoner_options(p.parse_args(["--reasoner", "openai", "--vlm-examples", str(f)])) == {
        "examples_path": str(f)}
    assert reasoner_options(p.parse_args(["--reasoner", "knowledge", "--zero-shot"])) == {}
    with pytest.raises(SystemExit):
        p.parse_args(["--reasoner", "openai", "--zero-shot", "--vlm-examples", str(f)])
    # the options are valid constructor arguments of the reasoner
    make_opts = reasoner_options(p.parse_args(["--reasoner", "openai", "--zero-shot", "--model", "m",
                                               "--base-url", "http://127.0.0.1:9/v1"]))
    from affordgrasp import registry

    r = registry.create("reasoner", "openai", api_key="k", **make_opts)
    assert r.examples == []
