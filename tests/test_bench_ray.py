"""The Ray executor gives the same episode records as the local runner (a local Ray, 2 CPUs)."""

from __future__ import annotations

import importlib.util
import json

import bench_fake
import pytest

from affordgrasp.bench.report import summary_without_timings
from affordgrasp.bench.runner import run_benchmark
from affordgrasp.bench.spec import EpisodeSpec

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                       reason="ray is not installed (pip install 'affordgrasp[ray]')"),
]

FIELDS = ("success", "lifted", "on_part", "failure", "chosen_object", "chosen_part", "instruction", "backends")


def _by_key(path):
    return {r["key"]: r for r in map(json.loads, path.read_text().splitlines())}


def test_ray_matches_local(tmp_path):
    base = bench_fake.small_grid(runs=1)[:4]
    bad = base[1].key()
    specs = [EpisodeSpec(s.method, s.setting, s.object, s.seed, s.backends, {"raise_on": [bad]}) for s in base]
    local = run_benchmark(specs, tmp_path / "local", episode_fn="bench_fake:run_episode", progress=False)
    remote = run_benchmark(specs, tmp_path / "ray", workers=2, executor="ray",
                           episode_fn="bench_fake:run_episode", progress=False)
    a, b = _by_key(tmp_path / "local" / "episodes.jsonl"), _by_key(tmp_path / "ray" / "episodes.jsonl")
    assert sorted(a) == sorted(b) == sorted(s.key() for s in specs)
    for k in a:
        assert {f: a[k][f] for f in FIELDS} == {f: b[k][f] for f in FIELDS}, k
    assert b[bad]["failure"] == "error" and "fake failure" in b[bad]["error"]
    assert summary_without_timings(local) == summary_without_timings(remote)
    assert remote["meta"]["executor"] == "ray"
    import ray

    assert not ray.is_initialized()  # the Ray it started is shut down
