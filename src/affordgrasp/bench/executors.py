"""Where benchmark episodes run: in process, in a local process pool, or on Ray.

Every executor takes specs and yields ``(spec, record)`` pairs as episodes finish
(completion order, not submission order). A record is always produced: an episode
that raises, or whose worker process dies, gives a record with ``failure: "error"``
and the reason in ``error``, so one bad episode never stops a run.

At most ``workers`` episodes are in flight at a time, so a KeyboardInterrupt stops
submitting at once and a crashed worker can be traced to its episode. An episode may be given
a time limit: past it, it is stopped and recorded with ``failure: "timeout"``. A worker that
dies is replaced and its episode run once more before it is recorded as an error.
"""

from __future__ import annotations

import collections
import contextlib
import importlib
import json
import multiprocessing
import multiprocessing.connection
import os
import signal
import socket
import sys
import time
import traceback
from collections.abc import Callable, Generator, Iterator, Sequence
from typing import Any

from ..errors import ConfigError, InputError, MissingExtraError, require
from ..failures import Failure
from .spec import EpisodeSpec

DEFAULT_EPISODE_FN = "affordgrasp.bench.episode:run_episode"

#: Fields every episode record has (docs/PROTOCOL.md section 8), with their defaults.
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
        "failure": Failure.ERROR,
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
                    rec["failure"] = Failure.UNKNOWN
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

#: How long a fresh worker process may take to import its episode function (seconds).
WORKER_START_TIMEOUT_S = 300.0
#: The longest a wait for workers lasts before the pool looks at deadlines again (seconds).
_POLL_S = 5.0
#: Attempts per episode whose worker process dies (the first run plus one retry).
CRASH_ATTEMPTS = 2


def timeout_record(spec: EpisodeSpec, limit_s: float) -> dict:
    """The record of an episode stopped at its time limit: ``failure: "timeout"``."""
    return {**error_record(spec, f"the episode ran past its time limit of {limit_s:g} s and was stopped"),
            "failure": Failure.TIMEOUT}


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


def _worker_main(conn, episode_fn: str) -> None:
    """A pool worker: announce itself, then run the episodes the parent sends until told to stop
    (``None``) or until the parent is gone (the pipe closes)."""
    _pool_init(episode_fn)
    try:
        conn.send(("ready", os.getpid()))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return
            if msg is None:
                return
            try:
                out = ("done", execute_episode(EpisodeSpec.from_dict(msg), episode_fn))
            except ConfigError as e:
                out = ("config", str(e))
            except Exception as e:  # noqa: BLE001 - reported to the parent as this episode's error
                out = ("fatal", f"{type(e).__name__}: {e}".strip())
            conn.send(out)
    except (BrokenPipeError, EOFError, OSError):
        return


class _Worker:
    """One spawned worker process and its pipe; runs one episode at a time."""

    def __init__(self, ctx, episode_fn: str):
        self.conn, child = ctx.Pipe(duplex=True)
        # spawn, not fork: pybullet and torch misbehave when forked from a process with threads.
        self.proc = ctx.Process(target=_worker_main, args=(child, episode_fn), daemon=True,
                                name="affordgrasp-bench-worker")
        self.proc.start()
        child.close()
        self.spawned = time.monotonic()
        self.ready = False
        self.spec: EpisodeSpec | None = None
        self.attempt = 0
        self.started = 0.0

    def assign(self, spec: EpisodeSpec, attempt: int) -> bool:
        try:
            self.conn.send(spec.to_dict())
        except OSError:  # died since the last look; its death is handled with the others
            return False
        self.spec, self.attempt, self.started = spec, attempt, time.monotonic()
        return True

    def stop(self, grace_s: float = 0.0) -> None:
        """End the process: ask (``grace_s`` > 0), then terminate, then kill; never hangs."""
        if grace_s > 0 and self.proc.is_alive():
            with contextlib.suppress(OSError):
                self.conn.send(None)
            self.proc.join(grace_s)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(2.0)
        self.conn.close()


class _Pool:
    """The state of :func:`run_pool`: its worker processes, the episodes waiting for one (each
    with its attempt number) and how many workers in a row died before they started."""

    def __init__(self, specs: Sequence[EpisodeSpec], episode_fn: str, workers: int,
                 episode_timeout_s: float | None):
        self.ctx = multiprocessing.get_context("spawn")
        self.episode_fn, self.workers, self.episode_timeout_s = episode_fn, workers, episode_timeout_s
        self.queue: collections.deque[tuple[EpisodeSpec, int]] = collections.deque((s, 1) for s in specs)
        self.pool: list[_Worker] = []
        self.start_failures = 0

    def busy(self) -> list[_Worker]:
        """The workers running an episode."""
        return [w for w in self.pool if w.spec is not None]

    def fill(self) -> None:
        """Spawn workers up to what the waiting and running episodes need (at most ``workers``) and
        hand a waiting episode to each idle worker that is ready (put back if the hand-over fails)."""
        while len(self.pool) < min(self.workers, len(self.queue) + len(self.busy())):
            self.pool.append(_Worker(self.ctx, self.episode_fn))
        for w in self.pool:
            if w.ready and w.spec is None and self.queue:
                spec, attempt = self.queue.popleft()
                if not w.assign(spec, attempt):
                    self.queue.appendleft((spec, attempt))

    def wait(self) -> float:
        """Wait for a message or a death of a worker, at most until the nearest deadline (an
        episode's time limit, a worker's start limit) or ``_POLL_S``. Returns the time the wait began."""
        now = time.monotonic()
        deadlines = [now + _POLL_S]
        for w in self.pool:
            if w.spec is not None and self.episode_timeout_s:
                deadlines.append(w.started + self.episode_timeout_s)
            elif not w.ready:
                deadlines.append(w.spawned + WORKER_START_TIMEOUT_S)
        multiprocessing.connection.wait([w.conn for w in self.pool] + [w.proc.sentinel for w in self.pool],
                                        timeout=max(0.0, min(deadlines) - now))
        return now

    def _read(self, w: _Worker) -> Iterator[Result]:
        """Read the worker's pending messages: mark it ready, raise a ConfigError it reports, and
        yield the record of the episode it finished (or the error it reported for it)."""
        try:
            while w.conn.poll():
                kind, payload = w.conn.recv()
                if kind == "ready":
                    w.ready = True
                    self.start_failures = 0
                elif kind == "config":
                    raise ConfigError(payload)
                else:
                    spec, w.spec = w.spec, None
                    if spec is None:
                        continue
                    if kind == "done":
                        yield spec, payload
                    else:
                        yield spec, _finish(spec, error_record(spec, payload), 0.0)
        except (EOFError, OSError):
            pass  # a pipe closed by a dying worker; handled below

    def collect(self, now: float) -> Generator[Result, None, tuple[list[tuple[_Worker, str]], float]]:
        """Yield the finished episodes of every worker and find the workers to remove: dead, past
        their episode's time limit, or not started within ``WORKER_START_TIMEOUT_S``. Returns
        ((worker, why) to remove, the time of the last look)."""
        finished: list[tuple[_Worker, str]] = []  # (worker, why) to remove
        for w in self.pool:
            yield from self._read(w)
            now = time.monotonic()
            if not w.proc.is_alive():
                finished.append((w, "died"))
            elif w.spec is not None and self.episode_timeout_s and now - w.started >= self.episode_timeout_s:
                finished.append((w, "timeout"))
            elif not w.ready and now - w.spawned >= WORKER_START_TIMEOUT_S:
                finished.append((w, "no start"))
        return finished, now

    def retire(self, finished: list[tuple[_Worker, str]], now: float) -> Iterator[Result]:
        """Stop and remove the ``finished`` workers; yield a timeout record for an episode past its
        limit, queue a crashed episode once more, or yield its error record after its last attempt.
        RuntimeError when workers keep dying before they start."""
        for w, why in finished:
            self.pool.remove(w)
            w.stop()
            spec, attempt, pid = w.spec, w.attempt, w.proc.pid
            if not w.ready:
                self.start_failures += 1
                if self.start_failures >= max(3, self.workers + 1):
                    raise RuntimeError("benchmark worker processes die at start (see their output "
                                       "above); no episode was recorded for this")
            if spec is None:
                continue
            if why == "timeout":
                rec = _finish(spec, timeout_record(spec, self.episode_timeout_s), (now - w.started) * 1e3)
                rec["worker"]["pid"] = pid
                yield spec, rec
            elif attempt < CRASH_ATTEMPTS:
                self.queue.appendleft((spec, attempt + 1))
            else:
                rec = _finish(spec, error_record(
                    spec, f"the worker process running this episode died (crash or kill; exit code "
                          f"{w.proc.exitcode}), {attempt} times"), 0.0)
                rec["worker"]["pid"] = pid
                yield spec, rec


def run_pool(specs: Sequence[EpisodeSpec], episode_fn: str, workers: int,
             episode_timeout_s: float | None = None) -> Iterator[Result]:
    """Episodes in ``workers`` spawned processes, one episode per process at a time, yielded
    as they finish.

    - An episode still running ``episode_timeout_s`` seconds after it was handed to its worker
      is stopped by killing that worker, recorded with ``failure: "timeout"``, and the worker is
      replaced; the run goes on.
    - A worker process that dies (segfault, OOM kill, SIGKILL) is replaced and its episode run
      once more on a fresh worker; if that dies too, the episode is recorded as an error.
    - Workers that die before they can start at all stop the run (RuntimeError).

    No wait lasts longer than a few seconds, so deadlines are checked however the workers behave.
    """
    state = _Pool(specs, episode_fn, workers, episode_timeout_s)
    try:
        while state.queue or state.busy():
            state.fill()
            now = state.wait()
            finished, now = yield from state.collect(now)
            yield from state.retire(finished, now)
    except BaseException:
        for w in state.pool:
            w.stop()
        raise
    else:
        for w in state.pool:
            w.stop(grace_s=5.0)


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
            address: str | None = None, episode_timeout_s: float | None = None) -> Iterator[Result]:
    """Each episode a Ray task (``num_cpus=1``), results streamed back with ``ray.wait``.

    A task whose worker dies is rerun once by Ray (``max_retries=1``), then recorded as an
    error; a task still unfinished ``episode_timeout_s`` seconds after its submission is
    cancelled (its worker killed) and recorded with ``failure: "timeout"``.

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
    remote = ray.remote(num_cpus=1, max_retries=CRASH_ATTEMPTS - 1)(_ray_task)  # retries worker deaths only
    # a local Ray's workers run here and can import what the driver imports (e.g. a test helper);
    # a cluster's nodes need the package and episode function installed
    sys_path = [] if address else [p for p in sys.path if p and os.path.isdir(p)]
    queue = collections.deque(specs)
    inflight: dict[Any, EpisodeSpec] = {}
    submitted: dict[Any, float] = {}
    try:
        while queue or inflight:
            while queue and len(inflight) < workers:
                s = queue.popleft()
                ref = remote.remote(s.to_dict(), episode_fn, sys_path)
                inflight[ref], submitted[ref] = s, time.monotonic()
            now = time.monotonic()
            wait_s = _POLL_S
            if episode_timeout_s:
                wait_s = min(wait_s, max(0.0, min(submitted.values()) + episode_timeout_s - now))
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=wait_s)
            if episode_timeout_s:
                now = time.monotonic()
                for ref in [r for r in inflight if r not in ready
                            and now - submitted[r] >= episode_timeout_s]:
                    spec = inflight.pop(ref)
                    submitted.pop(ref)
                    with contextlib.suppress(Exception):  # best effort: the record says timeout anyway
                        ray.cancel(ref, force=True)
                    yield spec, _finish(spec, timeout_record(spec, episode_timeout_s), episode_timeout_s * 1e3)
            for ref in ready:
                spec = inflight.pop(ref)
                submitted.pop(ref)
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
              executor: str = "local", ray_address: str | None = None,
              episode_timeout_s: float | None = None) -> Iterator[Result]:
    """Dispatch to :func:`run_inprocess`, :func:`run_pool` or :func:`run_ray`.

    ``episode_timeout_s`` (seconds, None = no limit) bounds each episode; a hung episode can
    only be stopped by ending its process, so with a limit ``workers=1`` runs in one worker
    process instead of in this one.
    """
    if episode_timeout_s is not None and (isinstance(episode_timeout_s, bool) or not episode_timeout_s > 0):
        raise InputError(f"the episode time limit must be a positive number of seconds, got {episode_timeout_s!r}")
    if executor == "ray":
        return run_ray(specs, episode_fn, workers, ray_address, episode_timeout_s)
    if executor != "local":
        raise ConfigError(f"unknown executor {executor!r}; choose 'local' or 'ray'")
    if ray_address:
        raise InputError("a Ray address needs --executor ray")
    if workers == 1 and episode_timeout_s is None:
        return run_inprocess(specs, episode_fn)
    return run_pool(specs, episode_fn, workers, episode_timeout_s)
