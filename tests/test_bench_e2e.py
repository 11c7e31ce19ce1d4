"""The benchmark on REAL simulated episodes (not the fake episode of test_bench_runner):
the CLI, resume after SIGKILL giving the same summary, and Ray vs the local pool giving the
same per-episode outcomes. Tiny subsets; the oracle reasoner keeps model loading out of it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from affordgrasp.bench.report import summary_without_timings
from affordgrasp.cli import main

pytestmark = pytest.mark.slow

GRID = ["--methods", "graspnet,affordgrasp", "--objects", "cup,hammer", "--settings", "single", "--runs", "2",
        "--reasoner", "oracle", "--no-progress"]
OUTCOME_KEYS = ("method", "setting", "object", "seed", "instruction", "success", "lifted", "on_part", "failure",
                "chosen_object", "chosen_part", "backends")


def _records(out: Path) -> dict[str, dict]:
    recs = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines() if line.strip()]
    keys = [r["key"] for r in recs]
    assert len(keys) == len(set(keys)), "an episode was recorded twice"
    return {r["key"]: {k: r.get(k) for k in OUTCOME_KEYS} for r in recs}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "ref"
    assert main(["bench", *GRID, "--out", str(out)]) == 0
    return out


def test_cli_writes_outputs(reference):
    for name in ("episodes.jsonl", "summary.json", "report.md", "gsr.png"):
        assert (reference / name).exists(), name
    recs = _records(reference)
    assert len(recs) == 8
    for r in recs.values():
        assert r["backends"]["grasp"] == "antipodal"
        assert r["failure"] != "error", r
        if r["method"] == "affordgrasp":
            assert r["backends"]["reasoner"] == "oracle" and r["backends"]["grounder"] == "oracle"
            assert r["chosen_part"] == "handle"
    raw = [json.loads(line) for line in (reference / "episodes.jsonl").read_text().splitlines() if line.strip()]
    for r in raw:  # every executed episode says how far it got (phase) and what moved or touched
        if "grasp" in r:
            assert r["execution"]["phase"] in ("ik", "transit", "approach", "close", "lift", "hold", "done"), r
    report = (reference / "report.md").read_text()
    assert "reported in the paper" in report and "oracle" in report.lower()
    # the physics decides: at least the paper's method lifts something by its handle here
    assert sum(r["success"] for r in recs.values() if r["method"] == "affordgrasp") >= 2


def test_sigkill_then_resume_gives_same_summary(reference, tmp_path):
    out = tmp_path / "killed"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "affordgrasp", "bench", *GRID, "--out", str(out)],
                            env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    episodes = out / "episodes.jsonl"
    deadline = time.time() + 240
    try:
        while time.time() < deadline:
            if episodes.exists() and len(episodes.read_text().splitlines()) >= 3:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    done_before = set(_records(out))
    assert 3 <= len(done_before) < 8
    assert main(["bench", *GRID, "--resume", "--out", str(out)]) == 0
    after = _records(out)
    assert set(after) == set(_records(reference)) and done_before <= set(after)
    assert after == _records(reference)
    a = summary_without_timings(json.loads((reference / "summary.json").read_text()))
    b = summary_without_timings(json.loads((out / "summary.json").read_text()))
    assert a == b


def test_ray_matches_local_pool(tmp_path):
    pytest.importorskip("ray", reason="the [ray] extra is not installed")
    grid = ["--methods", "affordgrasp", "--objects", "cup,spoon", "--settings", "single", "--runs", "1",
            "--reasoner", "oracle", "--no-progress", "--workers", "2"]
    assert main(["bench", *grid, "--executor", "local", "--out", str(tmp_path / "pool")]) == 0
    assert main(["bench", *grid, "--executor", "ray", "--out", str(tmp_path / "ray")]) == 0
    assert _records(tmp_path / "pool") == _records(tmp_path / "ray")
