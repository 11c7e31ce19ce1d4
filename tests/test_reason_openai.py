"""The openai reasoner against a real HTTP server on loopback (tests/fake_openai_server.py)."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest

pytest.importorskip("openai")

from fake_openai_server import CANDS, GOOD, FakeChatServer, clear_proxy_env, make_reasoner

from affordgrasp import registry
from affordgrasp.errors import InputError, ReasonerError


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    clear_proxy_env(monkeypatch)


def make(server, **kw):
    return make_reasoner(server, **{"max_retries": 2, **kw})


def rgb_image():
    img = np.zeros((12, 16, 3), np.uint8)
    img[2:6, 3:9] = (200, 30, 40)
    return img


def test_request_carries_image_data_url_and_strict_schema():
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        aff = make(srv).reason("I am thirsty", rgb=rgb_image(), candidates=CANDS)
    assert (aff.object, aff.part, aff.task) == ("mug", "handle", "drink water")
    assert len(srv.requests) == 1 and srv.paths[0] == "/v1/chat/completions"
    body = srv.requests[0]
    assert body["model"] == "fake-vlm"
    rf = body["response_format"]
    assert rf["type"] == "json_schema" and rf["json_schema"]["strict"] is True
    schema = rf["json_schema"]["schema"]
    assert schema["additionalProperties"] is False
    assert set(schema["required"]) == set(schema["properties"]) == {
        "task", "object", "parts", "part", "affordance", "reasoning"}
    item = schema["properties"]["parts"]["items"]
    assert item["additionalProperties"] is False and set(item["required"]) == {"name", "affordance"}
    user = [m for m in body["messages"] if m["role"] == "user"][-1]["content"]  # the question, after the examples
    text = " ".join(c["text"] for c in user if c["type"] == "text")
    assert "I am thirsty" in text and "mug, hammer, knife" in text
    urls = [c["image_url"]["url"] for c in user if c["type"] == "image_url"]
    assert len(urls) == 1 and urls[0].startswith("data:image/png;base64,")
    from PIL import Image

    png = Image.open(io.BytesIO(base64.b64decode(urls[0].split(",", 1)[1])))
    assert png.format == "PNG" and png.size == (16, 12)
    assert np.array_equal(np.asarray(png.convert("RGB")), rgb_image())
    system = next(m for m in body["messages"] if m["role"] == "system")["content"]
    assert "Task analysis" in system and "parts" in system


@pytest.mark.parametrize("content", [
    "```json\n" + json.dumps(GOOD) + "\n```",
    "Sure! Here is my analysis.\n" + json.dumps(GOOD, indent=2) + "\nLet me know if you need more.",
])
def test_fenced_or_prose_reply_parses(content):
    with FakeChatServer([("content", content)]) as srv:
        aff = make(srv).reason("I am thirsty", candidates=CANDS)
    assert (aff.object, aff.part) == ("mug", "handle") and len(srv.requests) == 1


def test_object_label_normalised_to_the_candidate():
    reply = dict(GOOD, object="Wine_Glass", part="Stem")
    with FakeChatServer([("content", json.dumps(reply))]) as srv:
        aff = make(srv).reason("red wine please", candidates=["wine glass", "cup"])
    assert (aff.object, aff.part) == ("wine glass", "stem")


def test_recovers_after_a_bad_reply():
    with FakeChatServer([("content", "no idea"), ("content", json.dumps(GOOD))]) as srv:
        aff = make(srv).reason("I am thirsty", candidates=CANDS)
    assert aff.object == "mug" and len(srv.requests) == 2


@pytest.mark.parametrize("script,expect", [
    ([("refusal", "I'm sorry, I can't assist with that.")], "refused"),
    ([("content", "I can't help with that request.")], "refused"),
    ([("status", 500)], "HTTP 500"),
    ([("sleep", 1.0, json.dumps(GOOD))], "timed out after 0.2 s"),
    ([("content", "{\"task\": \"drink\", \"object\": ")], "no JSON object"),
    ([("raw", "<html>definitely not json</html>")], "not a chat completion"),
    ([("content", json.dumps(dict(GOOD, object="teapot")))], "not among the candidates"),
    ([("content", json.dumps(dict(GOOD, part="")))], "part"),
])
def test_failures_raise_clear_error_after_the_retry_bound(script, expect):
    with FakeChatServer(script) as srv:
        r = make(srv, max_retries=2, timeout_s=0.2)
        with pytest.raises(ReasonerError) as ei:
            r.reason("I am thirsty", candidates=CANDS)
    msg = str(ei.value)
    assert expect in msg and "after 3 attempt(s)" in msg and "fake-vlm" in msg, msg
    assert len(srv.requests) == 3


def test_client_error_is_not_retried():
    with FakeChatServer([("status", 401)]) as srv, pytest.raises(ReasonerError, match="HTTP 401"):
        make(srv).reason("I am thirsty", candidates=CANDS)
    assert len(srv.requests) == 1


# the error body of llama-cpp-python's server (0.3.x) for a json_schema response_format
_NO_SCHEMA = ("1 validation error: {'type': 'literal_error', 'loc': ('body', 'response_format', 'type'), "
              "'msg': \"Input should be 'text' or 'json_object'\"}")


@pytest.mark.parametrize("code", [400, 422, 500])
def test_server_that_rejects_the_schema_is_asked_again_in_the_next_format(code):
    with FakeChatServer([("status", code, _NO_SCHEMA), ("content", json.dumps(GOOD))]) as srv:
        r = make(srv, max_retries=0)  # the retry in another format does not use up the one attempt
        assert r.reason("I am thirsty", candidates=CANDS).object == "mug"
        assert r.reason("I am thirsty", candidates=CANDS).part == "handle"
    assert len(srv.requests) == 3
    assert srv.requests[0]["response_format"]["type"] == "json_schema"
    for q in srv.requests[1:]:  # json_object with the schema beside it, kept for the next question
        rf = q["response_format"]
        assert rf["type"] == "json_object" and rf["schema"]["properties"]["object"]["enum"] == CANDS
    assert r.response_mode == "json_object" and len(r.formats_rejected) == 1
    assert f"HTTP {code}" in r.formats_rejected[0]


def test_a_server_that_rejects_both_formats_gets_none():
    with FakeChatServer([("status", 500, _NO_SCHEMA), ("status", 400, "unknown response_format 'json_object'"),
                         ("content", json.dumps(GOOD))]) as srv:
        assert make(srv, max_retries=0).reason("I am thirsty", candidates=CANDS).object == "mug"
    assert [q.get("response_format", {}).get("type") for q in srv.requests] == ["json_schema", "json_object", None]


def test_the_schema_names_the_candidates():
    from affordgrasp.reasoning import prompts

    assert prompts.response_schema(CANDS)["properties"]["object"] == {"type": "string", "enum": CANDS}
    assert prompts.response_schema()["properties"]["object"] == {"type": "string"}
    with pytest.raises(ValueError, match="unknown response format"):
        prompts.response_format(CANDS, "xml")


def test_a_rejection_without_the_schema_is_an_ordinary_error():
    # the same message once the schema is off (json_schema=False) is not dropped twice
    with FakeChatServer([("status", 400, _NO_SCHEMA)]) as srv, pytest.raises(ReasonerError, match="HTTP 400"):
        make(srv, json_schema=False).reason("I am thirsty", candidates=CANDS)
    assert len(srv.requests) == 1 and "response_format" not in srv.requests[0]
    with FakeChatServer([("status", 400, "model not found")]) as srv, pytest.raises(ReasonerError, match="not found"):
        make(srv).reason("I am thirsty", candidates=CANDS)
    assert len(srv.requests) == 1  # an error that names no response format is not a schema rejection


def test_settings_from_environment(monkeypatch):
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        monkeypatch.setenv("AFFORDGRASP_OPENAI_BASE_URL", srv.base_url)
        monkeypatch.setenv("AFFORDGRASP_VLM_MODEL", "env-model")
        r = registry.create("reasoner", "openai", max_retries=0)
        assert r.reason("I am thirsty").object == "mug"
    assert srv.requests[0]["model"] == "env-model"
    assert "response_format" in srv.requests[0]
    user = srv.requests[0]["messages"][-1]["content"]
    assert isinstance(user, str) and "I am thirsty" in user  # no image given -> plain text, no parts


def test_bad_input():
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        r = make(srv)
        with pytest.raises(InputError):
            r.reason("   ", candidates=CANDS)
        with pytest.raises(InputError):
            r.reason("I am thirsty", candidates=["", " "])
        with pytest.raises(InputError):
            r.reason("I am thirsty", rgb=np.zeros((4, 4, 7)), candidates=CANDS)
    assert srv.requests == []


def test_no_json_schema_flag(capsys, monkeypatch):
    """`reason --no-json-schema` and the shared backend flag of plan/serve send no response format."""
    import argparse

    from affordgrasp.cli import main
    from affordgrasp.commands._common import add_backend_arguments, reasoner_options

    monkeypatch.setenv("OPENAI_API_KEY", "k")
    with FakeChatServer([("content", json.dumps(GOOD))]) as srv:
        base = ["reason", "--reasoner", "openai", "--base-url", srv.base_url, "--model", "fake-vlm",
                "--instruction", "I am thirsty", "--objects", "mug,hammer,knife", "--max-retries", "0"]
        assert main(base + ["--no-json-schema"]) == 0
        assert main(base) == 0
    assert "response_format" not in srv.requests[0] and "response_format" in srv.requests[1]
    assert json.loads(capsys.readouterr().out.splitlines()[0])["object"] == "mug"
    p = argparse.ArgumentParser()
    add_backend_arguments(p)
    assert reasoner_options(p.parse_args(["--reasoner", "openai", "--no-json-schema"])) == {"json_schema": False}
    assert reasoner_options(p.parse_args(["--reasoner", "knowledge", "--no-json-schema"])) == {}
