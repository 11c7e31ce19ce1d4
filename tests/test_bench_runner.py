"""The benchmark runner: durable episodes.jsonl, resume after SIGINT / SIGKILL, local pool,
error episodes. Uses the deterministic fake episodes of tests/bench_fake.py."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import bench_fake
import pytest

from affordgrasp.bench.report import summary_without_timings
from affordgrasp.bench.runner import _EpisodeLog, read_episodes, run_benchmark
from affordgrasp.bench.spec import QUICK, EpisodeSpec, protocol_specs, quick_specs
from affordgrasp.errors import ConfigError, InputError

TESTS_DIR = Path(__file__).resolve().parent
FAST = "bench_fake:run_episode"
SLOW = "bench_fake:run_episode_slow"


def _lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]


# ----------------------------------------------------------------------------- specs

def test_spec_key_roundtrip_and_validation():
    s = EpisodeSpec("affordgrasp", "clutter", "wine glass", 3, options={"depth_noise_m": 0.001})
    assert s.key() == "affordgrasp|clutter|wine glass|3"
    assert EpisodeSpec.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    assert s.backends == {"reasoner": "knowledge", "grounder": "oracle", "grasp": "antipodal"}
    with pytest.raises(InputError, match="setting"):
        EpisodeSpec("affordgrasp", "table", "cup", 0)
    with pytest.raises(InputError, match="seed"):
        EpisodeSpec("affordgrasp", "single", "cup", -1)
    with pytest.raises(ConfigError, match="method"):
        EpisodeSpec("magic", "single", "cup", 0)
    with pytest.raises(ConfigError, match="grasp backend"):
        EpisodeSpec("ours", "single", "cup", 0, backends={"reasoner": "knowledge", "grounder": "oracle",
                                                            "grasp": "nope"})
    with pytest.raises(InputError, match="JSON"):
        EpisodeSpec("ours", "single", "cup", 0, options={"x": object()})
    with pytest.raises(InputError, match="spec lacks seed"):
        EpisodeSpec.from_dict({"method": "ours", "setting": "single", "object": "cup"})


def test_protocol_grid_same_seeds_for_every_method():
    specs = protocol_specs(["graspnet", "ours"], ["cup", "bowl"], ["single"], runs=3, seed_offset=10,
                           backends={"grasp": "contact_graspnet"})
    assert len(specs) == 2 * 2 * 3
    assert len({s.key() for s in specs}) == len(specs)
    for m in ("graspnet", "ours"):
        assert sorted({s.seed for s in specs if s.method == m}) == [10, 11, 12]
    assert all(s.backends["grasp"] == "contact_graspnet" and s.backends["reasoner"] == "knowledge" for s in specs)
    q = quick_specs()
    assert len(q) == len(QUICK["methods"]) * len(QUICK["objects"]) * len(QUICK["settings"]) * QUICK["runs"]
    with pytest.raises(InputError, match="twice"):
        protocol_specs(["ours", "ours"], ["cup"], ["single"], runs=1)
    with pytest.raises(InputError, match="runs"):
        protocol_specs(["ours"], ["cup"], ["single"], runs=0)


# ----------------------------------------------------------------------------- in process

def test_inprocess_run_records_and_summary(tmp_path):
    specs = bench_fake.small_grid(runs=2)
    summary = run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False, meta={"command": "test"})
    lines = _lines(tmp_path)
    assert sorted(r["key"] for r in lines) == sorted(s.key() for s in specs)
    for r in lines:
        want = bench_fake.outcome(r["key"])
        assert (r["success"], r["lifted"], r["on_part"], r["failure"]) == (
            want["success"], want["lifted"], want["on_part"], want["failure"])
        assert r["spec"]["seed"] == r["seed"] and r["timings_ms"]["reason"] == want["reason_ms"]
    # GSR of one cell and the avg column, from the fake's outcome function directly
    cell = [s for s in specs if s.method == "affordgrasp" and s.setting == "clutter"]
    per_obj = {}
    for o in ("cup", "wine glass"):
        ks = [s.key() for s in cell if s.object == o]
        per_obj[o] = sum(bench_fake.outcome(k)["success"] for k in ks) / len(ks)
        assert summary["results"]["affordgrasp"]["clutter"]["objects"][o]["gsr"] == pytest.approx(per_obj[o])
    assert summary["results"]["affordgrasp"]["clutter"]["avg_gsr"] == pytest.approx(sum(per_obj.values()) / 2)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary and on_disk["meta"]["command"] == "test"
    assert (tmp_path / "report.md").exists() and (tmp_path / "gsr.png").exists()


def test_existing_run_is_refused_without_resume(tmp_path):
    specs = bench_fake.small_grid(runs=1)[:2]
    run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False)
    before = (tmp_path / "episodes.jsonl").read_bytes()
    with pytest.raises(InputError, match="exists; pass --resume or use a new --out"):
        run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False)
    assert (tmp_path / "episodes.jsonl").read_bytes() == before
    # resume with nothing left to do re-writes the same summary
    s2 = run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False, resume=True)
    assert (tmp_path / "episodes.jsonl").read_bytes() == before
    assert s2["meta"]["episodes_run"] == 0


def test_resume_refuses_other_backends(tmp_path):
    specs = bench_fake.small_grid(runs=1)[:2]
    run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False)
    other = [EpisodeSpec(s.method, s.setting, s.object, s.seed,
                         backends={**s.backends, "grasp": "contact_graspnet"}) for s in specs]
    with pytest.raises(InputError, match="other backends or options"):
        run_benchmark(other, tmp_path, episode_fn=FAST, progress=False, resume=True)


def test_raising_episode_is_recorded_and_run_continues(tmp_path):
    base = bench_fake.small_grid(runs=2)[:6]
    bad = base[2].key()
    specs = [EpisodeSpec(s.method, s.setting, s.object, s.seed, s.backends, {"raise_on": [bad]}) for s in base]
    summary = run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False)
    lines = {r["key"]: r for r in _lines(tmp_path)}
    assert len(lines) == 6
    assert lines[bad]["failure"] == "error" and lines[bad]["success"] is False
    assert "RuntimeError: fake failure in" in lines[bad]["error"]
    assert all(r["failure"] != "error" for k, r in lines.items() if k != bad)
    assert summary["episodes"]["errors"] == 1
    # a record that is not a dict is an error, too
    out2 = tmp_path / "b"
    run_benchmark(base[:1], out2, episode_fn="bench_fake:not_a_dict", progress=False)
    assert "not a dict" in _lines(out2)[0]["error"]


def test_bad_arguments(tmp_path):
    specs = bench_fake.small_grid(runs=1)[:1]
    with pytest.raises(ConfigError, match="cannot load episode function"):
        run_benchmark(specs, tmp_path, episode_fn="bench_fake:nope", progress=False)
    with pytest.raises(InputError, match="workers"):
        run_benchmark(specs, tmp_path, workers=0, episode_fn=FAST, progress=False)
    with pytest.raises(InputError, match="twice"):
        run_benchmark(specs * 2, tmp_path, episode_fn=FAST, progress=False)
    with pytest.raises(ConfigError, match="executor"):
        run_benchmark(specs, tmp_path, executor="slurm", episode_fn=FAST, progress=False)
    assert not (tmp_path / "episodes.jsonl").exists() or (tmp_path / "episodes.jsonl").stat().st_size == 0


@pytest.mark.parametrize("workers", [1, 2])
def test_config_error_stops_the_run(tmp_path, workers):
    """A missing extra fails every episode alike: stop with its message, record nothing."""
    specs = bench_fake.small_grid(runs=1)[:3]
    with pytest.raises(ConfigError, match=r"affordgrasp\[hf\]"):
        run_benchmark(specs, tmp_path, workers=workers, episode_fn="bench_fake:bad_config", progress=False)
    assert read_episodes(tmp_path / "episodes.jsonl") == []


def test_torn_last_line_is_cut_on_resume(tmp_path):
    specs = bench_fake.small_grid(runs=2)
    full = run_benchmark(specs, tmp_path / "a", episode_fn=FAST, progress=False)
    # a run killed mid-write: 5 whole lines, then half of the 6th
    src = (tmp_path / "a" / "episodes.jsonl").read_bytes().splitlines(keepends=True)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "episodes.jsonl").write_bytes(b"".join(src[:5]) + src[5][: len(src[5]) // 2])
    assert len(read_episodes(tmp_path / "b" / "episodes.jsonl")) == 5
    resumed = run_benchmark(specs, tmp_path / "b", episode_fn=FAST, progress=False, resume=True)
    assert resumed["meta"]["episodes_run"] == len(specs) - 5
    keys = [r["key"] for r in _lines(tmp_path / "b")]
    assert sorted(keys) == sorted(s.key() for s in specs)
    assert summary_without_timings(resumed) == summary_without_timings(full)
    # a corrupt line in the middle is not silently dropped
    p = tmp_path / "b" / "episodes.jsonl"
    lines = p.read_bytes().splitlines(keepends=True)
    p.write_bytes(b"".join(lines[:2]) + b"{garbage\n" + b"".join(lines[2:]))
    with pytest.raises(InputError, match=r"episodes.jsonl:3: not a JSON"):
        run_benchmark(specs, tmp_path / "b", episode_fn=FAST, progress=False, resume=True)


def test_one_writer_per_folder(tmp_path):
    log = _EpisodeLog(tmp_path / "episodes.jsonl")
    try:
        with pytest.raises(InputError, match="another benchmark run"):
            _EpisodeLog(tmp_path / "episodes.jsonl")
    finally:
        log.close()


# ----------------------------------------------------------------------------- local pool

@pytest.mark.slow
def test_pool_matches_inprocess_and_survives_a_dying_worker(tmp_path):
    base = bench_fake.small_grid(runs=2)[:8]
    dead = base[3].key()
    # every episode waits until two workers have started (tests/bench_fake.py), so that the episodes
    # spread over the pool however loaded the machine is
    meet = {"crash_on": [dead], "meet_dir": str(tmp_path / "meet")}
    specs = [EpisodeSpec(s.method, s.setting, s.object, s.seed, s.backends, meet) for s in base]
    pooled = run_benchmark(specs, tmp_path / "pool", workers=2, episode_fn=FAST, progress=False)
    lines = {r["key"]: r for r in _lines(tmp_path / "pool")}
    assert sorted(lines) == sorted(s.key() for s in specs)
    assert lines[dead]["failure"] == "error" and "died" in lines[dead]["error"]
    assert len({r["worker"]["pid"] for r in lines.values() if r["failure"] != "error"}) >= 2
    for k, r in lines.items():
        if k != dead:
            assert r["success"] == bench_fake.outcome(k)["success"] and r["failure"] == bench_fake.outcome(k)["failure"]
    # the same specs without the crash, in process: identical outcomes elsewhere
    ok = [s for s in base if s.key() != dead]
    single = run_benchmark(ok, tmp_path / "one", workers=1, episode_fn=FAST, progress=False)
    for s in ok:
        o = s.object
        assert single["results"][s.method][s.setting]["objects"][o]["executed"] >= 1
    one = {r["key"]: r for r in _lines(tmp_path / "one")}
    assert all(one[k]["success"] == lines[k]["success"] for k in one)
    assert pooled["episodes"]["errors"] == 1


# ----------------------------------------------------------------------------- interrupted runs

_SCRIPT = """
import signal
import sys
# Ctrl-C as in a terminal: a job started in the background by a shell without job control (nohup
# cmd &, some CI runners) inherits SIGINT ignored, and then the interrupt would never arrive
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, {tests!r})
import bench_fake
from affordgrasp.bench.runner import run_benchmark
if __name__ == "__main__":  # spawned pool workers import this file as __mp_main__
    try:
        run_benchmark(bench_fake.small_grid(runs=3), {out!r}, workers={workers}, episode_fn={fn!r},
                      resume={resume}, progress=False)
    except KeyboardInterrupt:
        sys.exit(130)
"""


def _live_in_group(pgid: int) -> list[int]:
    """Processes of a process group that are still running (zombies are dead already)."""
    if not Path("/proc").is_dir():
        return []
    live = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] not in ("Z", "X"):
            live.append(int(d.name))
    return live


def _interrupted_run(tmp_path: Path, out: Path, sig: int, workers: int) -> int:
    script = tmp_path / f"run_{sig}.py"
    script.write_text(_SCRIPT.format(tests=str(TESTS_DIR), out=str(out), workers=workers, fn=SLOW,
                                     resume=False))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script)], start_new_session=True, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        path = out / "episodes.jsonl"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if path.exists() and path.read_bytes().count(b"\n") >= 3:
                break
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.05)
        else:
            pytest.fail("the interrupted run wrote nothing in 90 s")
        os.killpg(proc.pid, sig)  # like Ctrl-C in a terminal / an OOM kill of the whole job
        rc = proc.wait(timeout=60)
        deadline = time.monotonic() + 10
        while _live_in_group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _live_in_group(proc.pid) == [], "a worker process was left behind"
        return rc
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=10)


@pytest.mark.slow
@pytest.mark.parametrize("sig,workers", [(signal.SIGINT, 2), (signal.SIGKILL, 1)], ids=["sigint-pool", "sigkill"])
def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, sig, workers):
    specs = bench_fake.small_grid(runs=3)
    full = run_benchmark(specs, tmp_path / "full", episode_fn=FAST, progress=False)

    out = tmp_path / "cut"
    rc = _interrupted_run(tmp_path, out, sig, workers)
    assert rc == (130 if sig == signal.SIGINT else -signal.SIGKILL)
    partial = read_episodes(out / "episodes.jsonl")
    assert 3 <= len(partial) < len(specs)
    assert not (out / "summary.json").exists()

    resumed = run_benchmark(specs, out, workers=2, episode_fn=FAST, progress=False, resume=True)
    keys = [r["key"] for r in _lines(out)]
    assert len(keys) == len(specs) and sorted(keys) == sorted(s.key() for s in specs)  # none lost or doubled
    assert resumed["meta"]["episodes_run"] == len(specs) - len(partial)
    assert all(r["success"] == bench_fake.outcome(r["key"])["success"] and r["failure"] != "error"
               for r in _lines(out))  # an interrupted episode is not recorded as a failure
    a, b = summary_without_timings(full), summary_without_timings(resumed)
    assert json.dumps(a) == json.dumps(b)  # same values, same order
    on_disk = json.loads((out / "summary.json").read_text())
    assert summary_without_timings(on_disk) == a


def test_records_and_summary_name_the_sensor(tmp_path):
    specs = protocol_specs(["graspnet"], ["cup"], ["single"], runs=2, sensor="realsense")
    summary = run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False)
    recs = read_episodes(tmp_path / "episodes.jsonl")
    assert [r["sensor"] for r in recs] == ["realsense"] * 2 and all(r["spec"]["sensor"] == "realsense" for r in recs)
    assert summary["sensor"] == "realsense" and summary["sensor_profiles"]["realsense"]["ramp_px"] >= 5
    md = (tmp_path / "report.md").read_text()
    assert "- sensor: realsense: simulated D435-like depth" in md
    assert "## Grasp success rate: single (sensor: realsense)" in md


def test_resume_refuses_another_sensor(tmp_path):
    specs = bench_fake.small_grid(runs=1)[:2]  # sensor clean (the default of specs)
    run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False)
    other = [dataclasses.replace(s, sensor="realsense") for s in specs]
    with pytest.raises(InputError, match="sensor 'clean', this run asks for 'realsense'"):
        run_benchmark(other, tmp_path, episode_fn=FAST, progress=False, resume=True)
    with pytest.raises(InputError, match="unknown sensor 'kinect'; choose one of: clean, realsense"):
        dataclasses.replace(specs[0], sensor="kinect")


def test_records_from_before_sensors_resume_as_clean(tmp_path):
    specs = bench_fake.small_grid(runs=1)[:3]
    run_benchmark(specs[:2], tmp_path, episode_fn=FAST, progress=False)
    path = tmp_path / "episodes.jsonl"
    old = []
    for r in read_episodes(path):  # as written before sensors existed: no sensor anywhere
        r.pop("sensor")
        r["spec"].pop("sensor")
        old.append(json.dumps(r))
    path.write_text("\n".join(old) + "\n")
    with pytest.raises(InputError, match="sensor 'clean'"):
        run_benchmark([dataclasses.replace(s, sensor="realsense") for s in specs], tmp_path, episode_fn=FAST,
                      progress=False, resume=True)
    summary = run_benchmark(specs, tmp_path, episode_fn=FAST, progress=False, resume=True)
    assert summary["meta"]["episodes_run"] == 1 and summary["sensor"] == "clean"
