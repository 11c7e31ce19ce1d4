"""Fake, deterministic benchmark episodes for the runner tests.

Importable by spawned pool workers and Ray workers (tests/ is on their sys.path). The
outcome of an episode is a function of its key only (a hash), never of timing or order.
"""

from __future__ import annotations

import hashlib
import os
import time

FAILURES = ("no_object", "wrong_object", "no_grasp", "unreachable", "collision", "wrong_part", "slipped")


def outcome(key: str) -> dict:
    """The deterministic outcome of the episode with this key."""
    h = hashlib.sha256(key.encode()).digest()
    success = h[0] < 140  # ~55 %
    lifted = success or h[1] < 100
    on_part = success or (not lifted and h[2] < 80)
    failure = None if success else ("wrong_part" if lifted else FAILURES[h[3] % len(FAILURES)])
    return {"success": success, "lifted": lifted, "on_part": on_part, "failure": failure,
            "chosen_part": "handle" if on_part else "body", "reason_ms": 1.0 + h[4] / 10}


def _episode(spec, sleep_s: float) -> dict:
    key = spec.key()
    opts = spec.options
    if key in opts.get("raise_on", ()):
        raise RuntimeError(f"fake failure in {key}")
    if key in opts.get("crash_on", ()):
        os._exit(3)  # a worker that dies (segfault-like)
    t0 = time.perf_counter()
    if opts.get("meet_dir"):
        _meet(opts["meet_dir"], int(opts.get("meet_n", 2)))
    time.sleep(sleep_s)
    o = outcome(key)
    return {
        "method": spec.method, "setting": spec.setting, "object": spec.object, "seed": spec.seed,
        "instruction": f"fake instruction for {spec.object}",
        "success": o["success"], "lifted": o["lifted"], "on_part": o["on_part"], "failure": o["failure"],
        "chosen_object": spec.object, "chosen_part": o["chosen_part"],
        "backends": {k: spec.backends[k] for k in ("reasoner", "grounder", "grasp")},
        "timings_ms": {"reason": o["reason_ms"], "execute": (time.perf_counter() - t0) * 1e3},
    }


def _meet(folder: str, n: int, timeout_s: float = 30.0) -> None:
    """Leave this process's pid in ``folder`` and wait (at most ``timeout_s``) until ``n`` distinct
    processes have left theirs: a pool test can then require episodes in several workers however
    slowly the machine starts them (a single worker only waits out the timeout, and the test fails)."""
    os.makedirs(folder, exist_ok=True)
    open(os.path.join(folder, str(os.getpid())), "w").close()
    deadline = time.monotonic() + timeout_s
    while len(os.listdir(folder)) < n and time.monotonic() < deadline:
        time.sleep(0.01)


def run_episode(spec) -> dict:
    return _episode(spec, 0.003)


def run_episode_slow(spec) -> dict:
    return _episode(spec, 0.25)


def not_a_dict(spec):
    return [spec.key()]


def small_grid(runs: int = 3):
    """2 methods x 2 settings x 2 objects x ``runs`` seeds."""
    from affordgrasp.bench.spec import protocol_specs

    return protocol_specs(["graspnet", "affordgrasp"], ["cup", "wine glass"], ["single", "clutter"], runs=runs,
                          seed_offset=7)


def bad_config(spec):
    from affordgrasp.errors import MissingExtraError

    raise MissingExtraError("hf", "transformers")
