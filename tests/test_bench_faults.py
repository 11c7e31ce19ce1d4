"""Benchmark fault tolerance: a per-episode time limit (``failure: "timeout"``, the run goes on),
a worker killed mid-episode (replaced, the episode retried once), a worker that dies every time
(recorded as an error after the retry), and ``--resume`` giving the identical summary.

Faults come from tests/bench_fault_episodes.py through spec options (no slow physics)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import bench_fake
import pytest

from affordgrasp.bench.report import summary_without_timings
from affordgrasp.bench.runner import read_episodes, run_benchmark
from affordgrasp.bench.spec import EpisodeSpec
from affordgrasp.errors import InputError

FN = "bench_fault_episodes:run_episode"


def _with_options(specs, **options):
    return [EpisodeSpec(s.method, s.setting, s.object, s.seed, s.backends, options) for s in specs]


def _by_key(out: Path) -> dict[str, dict]:
    return {r["key"]: r for r in read_episodes(out / "episodes.jsonl")}


def _assert_fake_outcomes(recs: dict[str, dict], skip=()):
    for k, r in recs.items():
        if k in skip:
            continue
        want = bench_fake.outcome(k)
        assert (r["success"], r["failure"]) == (want["success"], want["failure"]), k


class _Killer(threading.Thread):
    """SIGKILLs the first worker that announces itself in ``pid_dir`` (once)."""

    def __init__(self, pid_dir: Path, timeout_s: float = 60.0):
        super().__init__(daemon=True)
        self.pid_dir, self.timeout_s = pid_dir, timeout_s
        self.killed: int | None = None
        self.stop = threading.Event()

    def run(self):
        deadline = time.monotonic() + self.timeout_s
        while not self.stop.is_set() and time.monotonic() < deadline:
            pids = sorted(self.pid_dir.glob("*.pid"))
            if pids:
                self.killed = int(pids[0].stem)
                os.kill(self.killed, signal.SIGKILL)
                return
            time.sleep(0.02)


@pytest.mark.slow
def test_hanging_episode_times_out_and_the_run_goes_on(tmp_path):
    base = bench_fake.small_grid(runs=1)[:6]
    hung = base[2].key()
    specs = _with_options(base, hang_on=[hung])
    t0 = time.monotonic()
    summary = run_benchmark(specs, tmp_path, workers=2, episode_fn=FN, progress=False, episode_timeout_s=1.0)
    assert time.monotonic() - t0 < 30
    recs = _by_key(tmp_path)
    assert sorted(recs) == sorted(s.key() for s in specs)
    assert recs[hung]["failure"] == "timeout" and not recs[hung]["success"]
    assert "time limit of 1 s" in recs[hung]["error"]
    _assert_fake_outcomes(recs, skip={hung})
    s = next(iter(summary["results"].values()))
    assert summary["meta"]["episode_timeout_s"] == 1.0
    assert any("timeout" in c["failures"] for per in summary["results"].values() for c in per.values()), s
    assert summary["episodes"]["errors"] == 0


def test_time_limit_with_one_worker_runs_out_of_process(tmp_path):
    """workers=1 with a limit: the hung episode is stopped (in process it could not be)."""
    base = bench_fake.small_grid(runs=1)[:3]
    hung = base[0].key()
    run_benchmark(_with_options(base, hang_on=[hung]), tmp_path, workers=1, episode_fn=FN, progress=False,
                  episode_timeout_s=1.0)
    recs = _by_key(tmp_path)
    assert recs[hung]["failure"] == "timeout"
    assert all(r["worker"]["pid"] != os.getpid() for r in recs.values())
    _assert_fake_outcomes(recs, skip={hung})


@pytest.mark.slow
def test_worker_killed_mid_episode_is_replaced_and_the_episode_retried(tmp_path):
    base = bench_fake.small_grid(runs=1)[:6]
    victim = base[1].key()
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    specs = _with_options(base, announce_on=[victim], pid_dir=str(pid_dir), announce_wait_s=1.5)
    killer = _Killer(pid_dir)
    killer.start()
    try:
        run_benchmark(specs, tmp_path / "out", workers=2, episode_fn=FN, progress=False, episode_timeout_s=20.0)
    finally:
        killer.stop.set()
        killer.join(5)
    assert killer.killed is not None
    recs = _by_key(tmp_path / "out")
    assert sorted(recs) == sorted(s.key() for s in specs)
    # the retry ran on a fresh worker and gave the episode's true outcome
    assert recs[victim]["failure"] != "error" and recs[victim]["worker"]["pid"] != killer.killed
    assert len(list(pid_dir.glob("*.pid"))) == 2  # announced twice: first run (killed) and the retry
    _assert_fake_outcomes(recs)


def test_worker_that_dies_every_time_is_an_error_after_one_retry(tmp_path):
    base = bench_fake.small_grid(runs=1)[:4]
    dead = base[0].key()
    summary = run_benchmark(_with_options(base, crash_on=[dead]), tmp_path, workers=2, episode_fn=FN,
                            progress=False)
    recs = _by_key(tmp_path)
    assert recs[dead]["failure"] == "error" and "died" in recs[dead]["error"] and "2 times" in recs[dead]["error"]
    _assert_fake_outcomes(recs, skip={dead})
    assert summary["episodes"]["errors"] == 1


@pytest.mark.slow
def test_resume_after_faults_gives_the_identical_summary(tmp_path):
    base = bench_fake.small_grid(runs=1)
    hung, dead = base[1].key(), base[4].key()
    specs = _with_options(base, hang_on=[hung], crash_on=[dead])
    kw = dict(workers=2, episode_fn=FN, progress=False, episode_timeout_s=1.0)
    full = run_benchmark(specs, tmp_path / "full", **kw)
    # a run that stopped after the first half (both faults in it), then resumed
    run_benchmark(specs[:len(specs) // 2 + 1], tmp_path / "cut", **kw)
    resumed = run_benchmark(specs, tmp_path / "cut", resume=True, **kw)
    assert resumed["meta"]["episodes_run"] == len(specs) - (len(specs) // 2 + 1)  # faults not re-run
    keys = [r["key"] for r in read_episodes(tmp_path / "cut" / "episodes.jsonl")]
    assert sorted(keys) == sorted(s.key() for s in specs)
    a, b = summary_without_timings(full), summary_without_timings(resumed)
    assert json.dumps(a) == json.dumps(b)
    assert _by_key(tmp_path / "cut")[hung]["failure"] == "timeout"
    assert _by_key(tmp_path / "cut")[dead]["failure"] == "error"


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), True, "10"])
def test_bad_time_limit_is_refused(tmp_path, bad):
    with pytest.raises(InputError, match="episode_timeout_s"):
        run_benchmark(bench_fake.small_grid(runs=1)[:1], tmp_path, episode_fn=FN, progress=False,
                      episode_timeout_s=bad)


@pytest.mark.slow
def test_ray_hanging_episode_times_out(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install 'affordgrasp[ray]')")
    base = bench_fake.small_grid(runs=1)[:3]
    hung = base[1].key()
    # a Ray worker's first task includes starting the worker and importing the package: seconds on
    # a loaded 2-core machine, so the limit leaves room for that and still stops the hung episode
    run_benchmark(_with_options(base, hang_on=[hung]), tmp_path, workers=2, executor="ray", episode_fn=FN,
                  progress=False, episode_timeout_s=15.0)
    recs = _by_key(tmp_path)
    assert sorted(recs) == sorted(s.key() for s in base)
    assert recs[hung]["failure"] == "timeout"
    _assert_fake_outcomes(recs, skip={hung})
    import ray

    assert not ray.is_initialized()
