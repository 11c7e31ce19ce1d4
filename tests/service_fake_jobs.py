"""Planner jobs for tests/test_service_limits.py, run in the service's worker processes in place of
the real pipeline (``create_app(plan_job=...)``): they take the decoded request and answer after a
fixed time, or kill their worker. Importable by spawned workers (tests/ is on their sys.path)."""

from __future__ import annotations

import os
import time

from affordgrasp.service import _Reject, decode_request


def _answer(key, req, sleep_s: float) -> dict:
    """Decode the request as the real worker does, then answer after ``sleep_s`` seconds."""
    t0 = time.perf_counter()
    try:
        obs, ctx = decode_request(req)
    except _Reject as r:
        return {"status": r.status, "error": r.message, "field": r.field, "stages_ms": {}, "pid": os.getpid()}
    time.sleep(sleep_s)
    doc = {"instruction": req["instruction"], "key": list(key), "shape": list(obs.depth_m.shape),
           "masks": sorted(ctx), "candidates": req["candidates"],
           "timings_ms": {"reason": 1.0, "grasp": sleep_s * 1e3}}
    return {"status": 200, "doc": doc, "stages_ms": {"plan": (time.perf_counter() - t0) * 1e3}, "pid": os.getpid()}


def quick_job(key, req) -> dict:
    return _answer(key, req, 0.0)


def slow_job(key, req) -> dict:
    return _answer(key, req, float(req["instruction"].split()[-1]))


def crash_job(key, req) -> dict:
    if req["instruction"] == "crash":
        os._exit(7)
    return quick_job(key, req)
