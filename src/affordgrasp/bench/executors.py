"""Where benchmark episodes run: in process, in a local process pool, or on Ray.

Every executor takes specs and yields ``(spec, record)`` pairs as episodes finish
(completion order, not submission order). A record is always produced: an episode
that raises, or whose worker process dies, gives a record with ``failure: "error"``
and the reason in ``error``, so one bad episode never stops a run.

At most ``workers`` episodes are in flight at a time, so a KeyboardInterrupt stops
submitting at once and a crashed worker can be traced to its episode.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import importlib
import json
import multiprocessing
import os
import signal
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from ..errors import ConfigError, InputError, MissingExtraError, require
from .spec import EpisodeSpec

DEFAULT_EPISODE_FN = "affordgrasp.bench.episode:run_episode"

#: Fields every episode record has (PROTOCOL.md / DESIGN.md ``bench``), with their defaults.
RECORD_DEFAULTS: dict[str, Any] = {
    "instruction": None,
    "success": False,
    "lifted": False,
    "on_part": False,
    "failure": None,
    "chosen_object": None,
    "chosen_part": None,
    "backends": None,
    "timings_ms": None,
}

#: Environment for worker processes: one math thread each (torch / BLAS on shared cores).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
              "TOKENIZERS_PARALLELISM": "false", "HF_HUB_OFFLINE": "1"}

_FN_CACHE: dict[str, Callable] = {}

Result = tuple[EpisodeSpec, dict]


# ----------------------------------------------------------------------------- episode wrapper

def resolve_episode_fn(path: str) -> Callable[[EpisodeSpec], dict]:
    """Import ``"package.module:function"`` (cached per process)."""
    if path in _FN_CACHE:
        return _FN_CACHE[path]
    if not isinstance(path, str) or path.count(":") != 1:
        raise ConfigError(f"episode function must be 'module:function', got {path!r}")
    module, attr = path.split(":")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"cannot load episode function {path!r}: {e}") from None
    if not callable(fn):
        raise ConfigError(f"episode function {path!r} is not callable")
    _FN_CACHE[path] = fn
    return fn


def _json_default(obj: Any):
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return obj.tolist()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def error_record(spec: EpisodeSpec, message: str, tb: str | None = None) -> dict:
    """The record of an episode that could not produce its own: ``failure: "error"``."""
    rec = {
        "method": spec.method, "setting": spec.setting, "object": spec.object, "seed": spec.seed,
        **RECORD_DEFAULTS,
        "failure": "error",
        "error": message,
        "backends": {k: spec.backends.get(k) for k in ("reasoner", "grounder", "grasp")},
        "timings_ms": {},
    }
    if tb:
        rec["traceback"] = tb
    return rec


def _finish(spec: EpisodeSpec, rec: Any, wall_ms: float) -> dict:
    """Check and complete an episode's record; attach key, spec and provenance."""
    if not isinstance(rec, dict):
        rec = error_record(spec, f"episode function returned {type(rec).__name__}, not a dict")
    else:
        rec = dict(rec)
        for field, want in (("method", spec.method), ("setting", spec.setting),
                            ("object", spec.object), ("seed", spec.seed)):
            got = rec.setdefault(field, want)
            if got != want:
                rec = error_record(spec, f"episode function returned {field}={got!r} for an episode "
                                         f"with {field}={want!r}")
                break
        else:
            if "success" not in rec:
                rec = error_record(spec, "episode record lacks 'success'")
            else:
                for k, v in RECORD_DEFAULTS.items():
                    rec.setdefault(k, v)
                for k in ("success", "lifted", "on_part"):
                    rec[k] = bool(rec[k])
                if rec["success"]:
                    rec["failure"] = None
                elif not rec["failure"]:
                    rec["failure"] = "unknown"
    rec["key"] = spec.key()
    rec["spec"] = spec.to_dict()
    rec["wall_ms"] = round(wall_ms, 3)
    rec["worker"] = {"host": socket.gethostname(), "pid": os.getpid()}
    try:  # the record must survive the trip to the parent and into episodes.jsonl
        return json.loads(json.dumps(rec, default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as e:
        return error_record(spec, f"episode record is not JSON-serialisable: {e}") | {
            k: rec[k] for k in ("key", "spec", "wall_ms", "worker")}


def execute_episode(spec: EpisodeSpec, episode_fn: str) -> dict:
    """Run one episode. Whatever the episode raises becomes an error record, except what
    would fail every episode alike and so stops the run: an episode function that cannot be
    imported, a :class:`ConfigError` or :class:`MissingExtraError` (raised as ConfigError);
    KeyboardInterrupt passes through."""
    fn = resolve_episode_fn(episode_fn)
    t0 = time.perf_counter()
    try:
        rec = fn(spec)
    except (ConfigError, MissingExtraError) as e:  # bad backend config: every episode would fail alike
        raise ConfigError(str(e)) from None  # (plain ConfigError: picklable back from any worker)
    except Exception as e:  # noqa: BLE001 - one bad episode must not stop the run
        tb = "".join(traceback.format_exception(type(e), e, e.__traceback__)[-8:])
        rec = error_record(spec, f"{type(e).__name__}: {e}".strip(), tb)
    return _finish(spec, rec, (time.perf_counter() - t0) * 1e3)


# ----------------------------------------------------------------------------- in process

def run_inprocess(specs: Sequence[EpisodeSpec], episode_fn: str) -> Iterator[Result]:
    """One episode after the other in this process (``workers=1``)."""
    for spec in specs:
        yield spec, execute_episode(spec, episode_fn)


# ----------------------------------------------------------------------------- local pool

def _pool_init(episode_fn: str) -> None:
    """Worker start: one math thread, SIGINT left to the parent, episode function imported once."""
    os.environ.update(WORKER_ENV)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        resolve_episode_fn(episode_fn)
    except ConfigError:
        pass  # raised by the first episode (execute_episode), which stops the run
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _pool_task(spec_dict: dict, episode_fn: str) -> dict:
    return execute_episode(EpisodeSpec.from_dict(spec_dict), episode_fn)


def _new_pool(workers: int, episode_fn: str) -> cf.ProcessPoolExecutor:
    # spawn, not fork: pybullet and torch misbehave when forked from a process with threads.
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_pool_init, initargs=(episode_fn,))


def _kill_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel queued work and terminate its worker processes."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        if p.is_alive():
            p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.join(timeout=5)


def _pool_works(pool: cf.ProcessPoolExecutor, timeout_s: float = 300.0) -> bool:
    """Whether a (fresh) pool can run a trivial task at all."""
    try:
        pool.submit(os.getpid).result(timeout=timeout_s)
        return True
    except (cf.process.BrokenProcessPool, cf.TimeoutError):
        return False


def run_pool(specs: Sequence[EpisodeSpec], episode_fn: str, workers: int) -> Iterator[Result]:
    """Episodes in a pool of ``workers`` spawned processes, yielded as they finish.

    If a worker process dies (segfault, OOM kill), the pool is rebuilt; the episodes that
    were in flight are re-run one at a time, and the one that kills its worker again is
    recorded as an error.
    """
    queue = collections.deque(specs)
    suspects: collections.deque[EpisodeSpec] = collections.deque()
    pool = _new_pool(workers, episode_fn)
    inflight: dict[cf.Future, EpisodeSpec] = {}
    isolating = False
    try:
        while queue or suspects or inflight:
            # submit: normally up to `workers` at once; while isolating a crash, one suspect alone
            if suspects and not isolating and not inflight:
                isolating = True
            source, limit = (suspects, 1) if isolating else (queue, workers)
            while source and len(inflight) < limit:
                s = source.popleft()
                try:
                    inflight[pool.submit(_pool_task, s.to_dict(), episode_fn)] = s
                except cf.process.BrokenProcessPool:  # broke since the last wait
                    source.appendleft(s)
                    if not inflight:
                        pool.shutdown(wait=False, cancel_futures=True)
                        pool = _new_pool(workers, episode_fn)
                        continue
                    break  # the in-flight futures report the break below
            if not inflight:
                isolating = False
                continue
            done, _ = cf.wait(list(inflight), return_when=cf.FIRST_COMPLETED)
            broken = False
            for fut in done:
                spec = inflight.pop(fut)
                try:
                    rec = fut.result()
                except cf.process.BrokenProcessPool:
                    broken = True
                    if isolating:
                        pool.shutdown(wait=False, cancel_futures=True)
                        pool = _new_pool(workers, episode_fn)
                        if not _pool_works(pool):  # not this episode: workers cannot start at all
                            raise RuntimeError("benchmark worker processes die at start (see their "
                                               "output above); no episode was recorded for this") from None
                        yield spec, _finish(spec, error_record(
                            spec, "the worker process running this episode died (crash or kill)"), 0.0)
                    else:
                        suspects.append(spec)
                    continue
                yield spec, rec
            if broken and not isolating:
                for fut, spec in list(inflight.items()):  # their futures fail too: re-run them
                    suspects.append(spec)
                inflight.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = _new_pool(workers, episode_fn)
            if isolating and not suspects and not inflight:
                isolating = False
    except BaseException:
        _kill_pool(pool)
        raise
    else:
        pool.shutdown(wait=True)


# ----------------------------------------------------------------------------- ray

def _ray_task(spec_dict: dict, episode_fn: str, sys_path: list[str]) -> dict:
    for entry in sys_path:  # the driver's import path (local Ray only), after the worker's own
        if entry not in sys.path:
            sys.path.append(entry)
    os.environ.update(WORKER_ENV)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
    return execute_episode(EpisodeSpec.from_dict(spec_dict), episode_fn)


def run_ray(specs: Sequence[EpisodeSpec], episode_fn: str, workers: int,
            address: str | None = None) -> Iterator[Result]:
    """Each episode a Ray task (``num_cpus=1``), results streamed back with ``ray.wait``.

    Without ``address`` a private local Ray with ``num_cpus=workers`` is started (never an
    existing local cluster) and shut down at the end; with ``address`` the run joins that
    cluster (the package and episode function must be importable on its nodes) and keeps up
    to ``workers`` episodes in flight. A Ray already initialised by the caller is used as is.
    """
    ray = require("ray", "ray")
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "WARNING",
                                  "runtime_env": {"env_vars": dict(WORKER_ENV)}}
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(address="local", num_cpus=workers, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise InputError(f"cannot start or reach Ray{f' at {address}' if address else ''}: {e}") from None
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
    # a local Ray's workers run here and can import what the driver imports (e.g. a test helper);
    # a cluster's nodes need the package and episode function installed
    sys_path = [] if address else [p for p in sys.path if p and os.path.isdir(p)]
    queue = collections.deque(specs)
    inflight: dict[Any, EpisodeSpec] = {}
    try:
        while queue or inflight:
            while queue and len(inflight) < workers:
                s = queue.popleft()
                inflight[remote.remote(s.to_dict(), episode_fn, sys_path)] = s
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                spec = inflight.pop(ref)
                try:
                    rec = ray.get(ref)
                except ray.exceptions.RayError as e:  # worker died, task error outside the wrapper, ...
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, ConfigError):  # the episode function is not importable there
                        raise ConfigError(f"on a Ray worker: {cause}") from None
                    msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                    rec = _finish(spec, error_record(spec, f"{type(e).__name__}: {msg}"), 0.0)
                yield spec, rec
    except BaseException:
        for ref in inflight:
            with contextlib.suppress(Exception):  # best effort while stopping
                ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def run_specs(specs: Sequence[EpisodeSpec], episode_fn: str = DEFAULT_EPISODE_FN, workers: int = 1,
              executor: str = "local", ray_address: str | None = None) -> Iterator[Result]:
    """Dispatch to :func:`run_inprocess`, :func:`run_pool` or :func:`run_ray`."""
    if executor == "ray":
        return run_ray(specs, episode_fn, workers, ray_address)
    if executor != "local":
        raise ConfigError(f"unknown executor {executor!r}; choose 'local' or 'ray'")
    if ray_address:
        raise InputError("a Ray address needs --executor ray")
    if workers == 1:
        return run_inprocess(specs, episode_fn)
    return run_pool(specs, episode_fn, workers)
