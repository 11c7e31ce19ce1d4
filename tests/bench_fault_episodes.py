"""Fake benchmark episodes that hang or get their worker killed, for tests/test_bench_faults.py.

Importable by spawned pool workers (tests/ is on their sys.path). The faults are injected
through the spec's options, never through real slow physics:

- ``hang_on``: keys whose episode never returns (sleeps an hour);
- ``pid_dir`` + ``announce_on``: keys whose episode writes its worker's pid into ``pid_dir`` and
  then waits ``announce_wait_s`` before finishing normally, so a test can SIGKILL the worker
  mid-episode; the retry on a fresh worker announces itself again and finishes.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import bench_fake


def run_episode(spec) -> dict:
    key = spec.key()
    opts = spec.options
    if key in opts.get("hang_on", ()):
        time.sleep(3600)
    if key in opts.get("announce_on", ()):
        d = Path(opts["pid_dir"])
        tmp = d / f".{os.getpid()}.tmp"
        tmp.write_text(f"{os.getpid()} {key}")
        tmp.rename(d / f"{os.getpid()}.pid")  # whole files only
        time.sleep(float(opts.get("announce_wait_s", 1.5)))
    return bench_fake.run_episode(spec)
