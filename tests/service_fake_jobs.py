"""Planner jobs for tests/test_service_limits.py, run in the service's worker processes in place of
the real pipeline (``create_app(plan_job=...)``): they take the decoded request and answer after a
fixed time, or kill their worker. Importable by spawned workers (tests/ is on their sys.path)."""

from __future__ import annotations

import os
import time


def _answer(key, obs, instruction, candidates, ctx, sleep_s: float) -> dict:
    t0 = time.perf_counter()
    time.sleep(sleep_s)
    doc = {"instruction": instruction, "key": list(key), "shape": list(obs.depth_m.shape),
           "masks": sorted(ctx), "candidates": candidates,
           "timings_ms": {"reason": 1.0, "grasp": sleep_s * 1e3}}
    return {"status": 200, "doc": doc, "plan_ms": (time.perf_counter() - t0) * 1e3, "pid": os.getpid()}


def quick_job(key, obs, instruction, candidates, ctx) -> dict:
    return _answer(key, obs, instruction, candidates, ctx, 0.0)


def slow_job(key, obs, instruction, candidates, ctx) -> dict:
    return _answer(key, obs, instruction, candidates, ctx, float(instruction.split()[-1]))


def crash_job(key, obs, instruction, candidates, ctx) -> dict:
    if instruction == "crash":
        os._exit(7)
    return quick_job(key, obs, instruction, candidates, ctx)
