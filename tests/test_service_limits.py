"""HTTP service limits and robustness (extra [serve]): sizes and pixels checked before decoding,
errors that name the field and never a server path, body and planning time limits, a bounded queue
(503 + Retry-After), parallel workers, a dying worker, bearer-token auth, the OpenAPI schema and the
access log. The pipeline is replaced by the jobs of tests/service_fake_jobs.py."""

from __future__ import annotations

import asyncio
import io
import json
import logging
import threading
import time

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("fastapi", reason="the [serve] extra (fastapi) is not installed")
pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx (pip install httpx)")
pytest.importorskip("multipart", reason="the [serve] extra needs python-multipart")

import service_fake_jobs as jobs
from fastapi.testclient import TestClient

from affordgrasp.cli import main as cli_main
from affordgrasp.commands.serve import is_loopback
from affordgrasp.errors import ConfigError
from affordgrasp.service import ServiceLimits, create_app

H, W = 24, 32
TOKEN = "s3cret-token-for-tests"


def _png(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


CAMERA = json.dumps({"width": W, "height": H, "fx": 30.0, "fy": 30.0, "cx": W / 2, "cy": H / 2}).encode()
RGB = _png(np.full((H, W, 3), 120, np.uint8))
DEPTH = _npy(np.full((H, W), 0.7, np.float32))
MASK = _png(np.pad(np.full((4, 4), 255, np.uint8), ((10, 10), (14, 14))))


def _bomb() -> bytes:
    buf = io.BytesIO()
    Image.new("1", (30000, 30000)).save(buf, format="PNG", optimize=True)  # 900 M pixels in ~100 kB
    return buf.getvalue()


BOMB = _bomb()  # made once (about 2 s) for the three fields that receive it


def files(**over):
    f = {"rgb": ("rgb.png", RGB, "image/png"), "depth": ("depth.npy", DEPTH, "application/octet-stream"),
         "camera": ("camera.json", CAMERA, "application/json"), "mask": ("mask.png", MASK, "image/png")}
    for k, v in over.items():
        if v is None:
            f.pop(k, None)
        else:
            f[k] = (f"{k}.bin", v, "application/octet-stream")
    return f


def form(instruction="I am thirsty", **kw):
    return {"instruction": instruction, **kw}


@pytest.fixture(scope="module")
def client():
    app = create_app(workers=2, limits=ServiceLimits(max_request_bytes=2_000_000, max_file_bytes=300_000,
                                                     max_pixels=200_000, max_queue=2),
                     plan_job=jobs.quick_job)
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


def test_good_request_reaches_a_worker(client):
    r = client.post("/v1/plan", files=files(), data=form(objects="mug, cup"))
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["shape"] == [H, W] and doc["masks"] == ["object_mask", "part_mask"]
    assert doc["candidates"] == ["mug", "cup"] and doc["key"][2] == "mask"
    assert r.headers["x-request-id"]
    assert doc["key"][5] == "{}"  # no backend options


def test_backend_options_reach_the_worker_checked_and_typed(client):
    opts = json.dumps({"grasp": {"friction_mu": 1, "approach_angles_deg": [0, 45]}, "pipeline": {"mask_snap_px": 2}})
    r = client.post("/v1/plan", files=files(), data=form(options=opts))
    assert r.status_code == 200, r.text
    got = json.loads(r.json()["key"][5])
    assert got == {"grasp": {"friction_mu": 1.0, "approach_angles_deg": [0, 45]}, "pipeline": {"mask_snap_px": 2}}
    assert isinstance(got["grasp"]["friction_mu"], float)


BAD = {
    # name: (files overrides, form overrides, status, field, word in the error)
    "bomb_rgb": ({"rgb": BOMB}, {}, 400, "rgb", "pixels"),
    "bomb_mask": ({"mask": BOMB}, {}, 400, "mask", "pixels"),
    "bomb_depth_png": ({"depth": BOMB}, {}, 400, "depth", "pixels"),
    "npy_header_huge": ({"depth": _npy(np.zeros((1, 1), np.float32)).replace(b"(1, 1)", b"(99999, 99999)")},
                        {}, 400, "depth", "depth"),
    "too_many_pixels": ({"rgb": _png(np.zeros((500, 500, 3), np.uint8))}, {}, 400, "rgb", "limit of 200000"),
    "file_too_large": ({"depth": b"\x93NUMPY" + b"\0" * 400_000}, {}, 413, "depth", "limit of 300000"),
    "garbage_rgb": ({"rgb": b"\x89PNG\r\n\x1a\n garbage"}, {}, 400, "rgb", "cannot read"),
    "truncated_rgb": ({"rgb": RGB[: len(RGB) // 2]}, {}, 400, "rgb", "rgb"),
    "empty_file": ({"camera": b""}, {}, 400, "camera", "empty"),
    "camera_not_json": ({"camera": b"\xff\xfe{"}, {}, 400, "camera", "camera"),
    "camera_infinity": ({"camera": CAMERA.replace(b'"width": 32', b'"width": Infinity')}, {}, 400, "camera",
                        "camera"),
    "camera_ragged_pose": ({"camera": json.dumps({**json.loads(CAMERA), "T_world_camera": [[1, 2], [3]]}).encode()},
                           {}, 400, "camera", "camera"),
    "depth_object_array": ({"depth": b"\x93NUMPY\x01\x00v\x00{'descr': '|O', 'fortran_order': False, "
                                     b"'shape': (24, 32), }" + b" " * 50 + b"\n"}, {}, 400, "depth", "depth"),
    "depth_nan": ({"depth": _npy(np.full((H, W), np.nan, np.float32))}, {}, 400, None, "no valid"),
    "depth_wrong_shape": ({"depth": _npy(np.ones((H, W, 3), np.float32))}, {}, 400, "depth", "2-D"),
    "mask_wrong_size": ({"mask": _png(np.ones((5, 5), np.uint8))}, {}, 400, "mask", "5x5"),
    "empty_instruction": ({}, {"instruction": "   "}, 400, "instruction", "empty"),
    "long_instruction": ({}, {"instruction": "x" * 5000}, 400, "instruction", "limit"),
    "unknown_method": ({}, {"method": "magic"}, 400, "method", "magic"),
    "unknown_grasp": ({}, {"grasp": "nope"}, 400, "grasp", "antipodal"),
    "oracle_grounder": ({}, {"grounder": "oracle"}, 400, "grounder", "simulator"),
    "mask_grounder_no_mask": ({"mask": None}, {"grounder": "mask"}, 400, "mask", "mask"),
    "bad_depth_scale": ({"depth": _png(np.full((H, W), 700, np.uint16))}, {"depth_scale": "-3"}, 400,
                        "depth_scale", "depth_scale"),
    "depth_scale_not_a_number": ({}, {"depth_scale": "abc"}, 422, "depth_scale", "depth_scale"),
    "missing_rgb": ({"rgb": None}, {}, 422, "rgb", "rgb"),
    "options_not_json": ({}, {"options": "{grasp: 1"}, 400, "options", "JSON object"),
    "options_not_by_stage": ({}, {"options": '{"grasp": 0.5}'}, 400, "options", "JSON object"),
    "options_unknown_key": ({}, {"options": '{"grasp": {"frictoin_mu": 0.5}}'}, 400, "options", "friction_mu"),
    "options_wrong_type": ({}, {"options": '{"grasp": {"num_seeds": "many"}}'}, 400, "options", "integer"),
    "options_unknown_stage": ({}, {"options": '{"gripper": {"x": 1}}'}, 400, "options", "unknown stage"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_is_a_4xx_naming_the_field_without_server_paths(client, name):
    over, frm, status, field, word = BAD[name]
    r = client.post("/v1/plan", files=files(**over), data=form(**frm))
    assert r.status_code == status, (r.status_code, r.text)
    body = r.json()
    assert isinstance(body.get("error"), str) and "\n" not in body["error"]
    assert word.lower() in body["error"].lower(), body
    assert body.get("field") == field, body
    for leak in ("/tmp", "affordgrasp-", "Traceback", str(__import__("tempfile").gettempdir())):
        assert leak not in body["error"], body


def test_body_over_the_limit_is_refused_before_it_is_read(client):
    r = client.post("/v1/plan", files=files(depth=b"\0" * 2_100_000), data=form())
    assert r.status_code == 413 and "limit of 2000000 bytes" in r.json()["error"]


def _asgi_call(app, chunks, delay_s=0.0, content_length=None):
    """Drive the ASGI app directly with a body in ``chunks`` (no Content-Length unless given), pausing
    ``delay_s`` before the last chunk: a slow or chunked upload."""
    sent = []

    async def run():
        q = list(chunks)

        async def receive():
            if len(q) == 1 and delay_s:
                await asyncio.sleep(delay_s)
            if not q:
                await asyncio.sleep(60)
                return {"type": "http.disconnect"}
            body = q.pop(0)
            return {"type": "http.request", "body": body, "more_body": bool(q)}

        async def send(msg):
            sent.append(msg)

        headers = [(b"content-type", b"multipart/form-data; boundary=xyz")]
        if content_length is not None:
            headers.append((b"content-length", str(content_length).encode()))
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
                 "scheme": "http", "path": "/v1/plan", "raw_path": b"/v1/plan", "query_string": b"",
                 "root_path": "", "headers": headers, "client": ("127.0.0.1", 5), "server": ("127.0.0.1", 80)}
        await asyncio.wait_for(app(scope, receive, send), 20)

    asyncio.run(run())
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], json.loads(body)


def test_slow_upload_gets_408():
    app = create_app(workers=1, limits=ServiceLimits(body_timeout_s=0.3), plan_job=jobs.quick_job)
    t0 = time.monotonic()
    status, body = _asgi_call(app, [b"--xyz\r\n", b"rest"], delay_s=5.0)
    assert status == 408 and "0.3 s" in body["error"] and time.monotonic() - t0 < 3


def test_chunked_body_over_the_limit_gets_413():
    app = create_app(workers=1, limits=ServiceLimits(max_request_bytes=10_000), plan_job=jobs.quick_job)
    head = (b'--xyz\r\nContent-Disposition: form-data; name="rgb"; filename="rgb.png"\r\n'
            b"Content-Type: image/png\r\n\r\n")
    status, body = _asgi_call(app, [head] + [b"a" * 4000] * 5)
    assert status == 413 and "10000" in body["error"]


def _concurrent_posts(client, instructions, **kw):
    out = [None] * len(instructions)

    def go(i):
        out[i] = client.post("/v1/plan", files=files(), data=form(instructions[i]), **kw)

    threads = [threading.Thread(target=go, args=(i,)) for i in range(len(instructions))]
    for t in threads:
        t.start()
        time.sleep(0.05)
    for t in threads:
        t.join(60)
    return out


@pytest.mark.slow
def test_requests_plan_in_parallel_and_a_full_queue_gets_503():
    app = create_app(workers=2, limits=ServiceLimits(max_queue=1), plan_job=jobs.slow_job)
    with TestClient(app, raise_server_exceptions=False) as c:
        _concurrent_posts(c, ["warm 0.01"] * 2)  # start both workers
        t0 = time.monotonic()
        rs = _concurrent_posts(c, ["sleep 1.0"] * 2)
        wall = time.monotonic() - t0
        assert [r.status_code for r in rs] == [200, 200]
        assert len({r.json()["key"][0] for r in rs}) == 1
        assert wall < 1.8, f"2 requests of 1 s each took {wall:.2f} s on 2 workers: not parallel"
        # 2 planning + 1 queued are admitted; the 4th and 5th are refused
        rs = _concurrent_posts(c, ["sleep 1.5"] * 5)
        codes = sorted(r.status_code for r in rs)
        assert codes == [200, 200, 200, 503, 503], codes
        busy = [r for r in rs if r.status_code == 503]
        assert all(int(r.headers["retry-after"]) >= 1 and "busy" in r.json()["error"] for r in busy)
        assert c.get("/healthz").json()["admitted"] == 0


@pytest.mark.slow
def test_planning_past_its_time_gets_504_and_the_server_goes_on():
    app = create_app(workers=1, limits=ServiceLimits(plan_timeout_s=0.5), plan_job=jobs.slow_job)
    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.post("/v1/plan", files=files(), data=form("sleep 2"))
        assert r.status_code == 504 and "0.5 s" in r.json()["error"]
        # the abandoned plan keeps its worker (and its place in the queue) until it is done
        assert c.get("/healthz").json()["admitted"] == 1
        deadline = time.monotonic() + 10
        while c.get("/healthz").json()["admitted"] and time.monotonic() < deadline:
            time.sleep(0.05)
        r = c.post("/v1/plan", files=files(), data=form("sleep 0"))
        assert r.status_code == 200


def test_a_dying_worker_gives_503_and_is_replaced():
    app = create_app(workers=1, plan_job=jobs.crash_job)
    with TestClient(app, raise_server_exceptions=False) as c:
        first = c.post("/v1/plan", files=files(), data=form("fine")).json()
        r = c.post("/v1/plan", files=files(), data=form("crash"))
        assert r.status_code == 503 and r.headers["retry-after"] == "1" and "died" in r.json()["error"]
        r = c.post("/v1/plan", files=files(), data=form("fine again"))
        assert r.status_code == 200 and r.json()["instruction"] == "fine again"
        assert first["instruction"] == "fine"


def test_bearer_token():
    app = create_app(workers=1, token=TOKEN, plan_job=jobs.quick_job)
    with TestClient(app, raise_server_exceptions=False) as c:
        assert c.get("/healthz").status_code == 200  # liveness stays open
        for hdr in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}):
            r = c.post("/v1/plan", files=files(), data=form(), headers=hdr)
            assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer" and "token" in r.json()["error"]
        r = c.post("/v1/plan", files=files(), data=form(), headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200


def test_token_from_environment(monkeypatch):
    monkeypatch.setenv("AFFORDGRASP_TOKEN", TOKEN)
    with TestClient(create_app(workers=1, plan_job=jobs.quick_job), raise_server_exceptions=False) as c:
        assert c.post("/v1/plan", files=files(), data=form()).status_code == 401


def test_serve_refuses_a_public_address_without_a_token(capsys, monkeypatch):
    monkeypatch.delenv("AFFORDGRASP_TOKEN", raising=False)
    for host in ("0.0.0.0", "192.168.1.20", "::"):
        assert cli_main(["serve", "--host", host]) == 2
        assert "without a bearer token" in capsys.readouterr().err
    assert cli_main(["serve", "--host", "0.0.0.0", "--token", "short"]) == 2
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("example.org")


def test_limits_are_validated():
    with pytest.raises(ConfigError, match="max_pixels"):
        ServiceLimits(max_pixels=0)
    with pytest.raises(ConfigError, match="plan_timeout_s"):
        ServiceLimits(plan_timeout_s=float("nan"))
    with pytest.raises(ConfigError, match="workers"):
        create_app(workers=0)


def test_openapi_documents_every_field_with_units(client):
    schema = client.get("/openapi.json").json()
    op = schema["paths"]["/v1/plan"]["post"]
    ref = op["requestBody"]["content"]["multipart/form-data"]["schema"]["$ref"].split("/")[-1]
    props = schema["components"]["schemas"][ref]["properties"]
    want = {"rgb", "depth", "camera", "instruction", "objects", "depth_scale", "mask", "object_mask", "part_mask",
            "method", "reasoner", "grounder", "grasp", "selector"}
    assert want <= set(props)
    for name in want:
        assert len(props[name].get("description", "")) > 20, name
    for name, unit in (("depth", "metres"), ("camera", "pixels"), ("depth_scale", "per metre"), ("rgb", "pixels")):
        assert unit in props[name]["description"], name
    assert {"200", "400", "413", "503", "504"} <= set(op["responses"])
    assert "metres" in op["responses"]["200"]["description"]


def test_access_log_is_one_json_line_with_stage_timings(client, caplog):
    with caplog.at_level(logging.INFO, logger="affordgrasp.access"):
        client.post("/v1/plan", files=files(), data=form(), headers={"X-Request-ID": "abc123"})
        client.post("/v1/plan", files=files(rgb=b"nope"), data=form())
    recs = [json.loads(r.getMessage()) for r in caplog.records if r.name == "affordgrasp.access"]
    ok, bad = recs[-2], recs[-1]
    assert ok["request_id"] == "abc123" and ok["status"] == 200 and ok["path"] == "/v1/plan"
    assert {"receive", "queue", "plan", "plan.reason", "plan.grasp"} <= set(ok["stages_ms"])
    assert ok["bytes_in"] > len(RGB) and ok["total_ms"] >= ok["stages_ms"]["plan"] and ok["worker_pid"]
    assert bad["status"] == 400 and bad["field"] == "rgb" and "cannot read" in bad["error"]
