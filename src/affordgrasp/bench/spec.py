"""Benchmark episodes described as data.

An :class:`EpisodeSpec` names one episode of the simulation benchmark (see
docs/PROTOCOL.md): which method runs, in which setting, on which target category,
with which scene seed, and the backends and options it uses. It is
JSON-serialisable, so a run can be rebuilt from ``episodes.jsonl`` alone, and
``spec.key()`` identifies the episode for ``--resume``.

:func:`protocol_specs` builds the full grid (every method on the same seeds, so
methods are compared on the same scenes) and :data:`QUICK` is the small fixed
subset used in CI (``affordgrasp bench --quick``).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from .. import protocol as _protocol
from ..errors import ConfigError, InputError
from ..registry import STAGES as _STAGES

#: Methods, settings and the paper's categories (as ``PAPER_OBJECTS``), in report order: see
#: :mod:`affordgrasp.protocol`.
METHODS, SETTINGS, PAPER_OBJECTS = _protocol.METHODS, _protocol.SETTINGS, _protocol.PAPER_CATEGORIES
#: Stages whose backend an episode names; ``selector`` is optional (the method picks its own).
BACKEND_STAGES: tuple[str, ...] = _STAGES
#: Offline default backends (docs/PROTOCOL.md section 7): knowledge-base reasoner, oracle grounding, antipodal grasps.
DEFAULT_BACKENDS: dict[str, str] = {"reasoner": "knowledge", "grounder": "oracle", "grasp": "antipodal"}
#: Sensor of an episode spec that names none: records written before sensors existed saw perfect depth.
LEGACY_SENSOR = "clean"
#: Runs per (method, setting, object) in the paper's protocol.
DEFAULT_RUNS = 50

#: The small fixed subset for CI: 2 methods x 1 setting x 2 objects x 2 seeds = 8 episodes.
QUICK: dict[str, Any] = {
    "methods": ("graspnet", "affordgrasp"),
    "settings": ("single",),
    "objects": ("cup", "hammer"),
    "runs": 2,
    "seed_offset": 0,
}

_KEY_SEP = "|"


def _check_name(what: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InputError(f"episode {what} must be a non-empty string, got {value!r}")
    if _KEY_SEP in value or "\n" in value:
        raise InputError(f"episode {what} {value!r} must not contain '|' or a newline")
    return value


def _check_backends(backends: Any) -> dict[str, str]:
    if not isinstance(backends, Mapping):
        raise InputError(f"episode backends must be a dict stage -> name, got {type(backends).__name__}")
    from .. import registry

    out: dict[str, str] = {}
    for stage, name in backends.items():
        if stage not in BACKEND_STAGES:
            raise ConfigError(f"unknown backend stage {stage!r}; choose from: {', '.join(BACKEND_STAGES)}")
        if name is None:  # "let the method decide" (selector)
            continue
        if not isinstance(name, str) or name not in registry.BACKENDS[stage]:
            raise ConfigError(
                f"unknown {stage} backend {name!r}; choose one of: {', '.join(registry.names(stage))}"
            )
        out[stage] = name
    for stage in ("reasoner", "grounder", "grasp"):
        if stage not in out:
            raise ConfigError(f"episode backends must name a {stage}")
    return out


def _check_json(what: str, value: Any) -> Any:
    try:
        return json.loads(json.dumps(value, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise InputError(f"episode {what} must be JSON-serialisable ({e})") from None


@dataclass(frozen=True)
class EpisodeSpec:
    """One benchmark episode.

    Attributes:
        method: one of :data:`METHODS` (``graspnet``, ``thinkgrasp``, ``affordgrasp``, ``ours``).
        setting: ``single`` or ``clutter``.
        object: target category, e.g. ``"cup"`` or ``"wine glass"``.
        seed: scene seed (int >= 0); the same seed gives the same scene for every method.
        backends: stage -> backend name: ``reasoner``, ``grounder``, ``grasp`` required,
            ``selector`` optional (each method has its own by default).
        options: further JSON-serialisable episode options, passed to the episode function untouched.
        sensor: simulated depth-sensor profile (``clean`` or ``realsense``, see
            :mod:`affordgrasp.sim.sensor`); default ``clean``, what specs without one were run with
            (the ``bench`` command's default is ``realsense``).
        max_actions: physical actions allowed (docs/PROTOCOL.md section 10); 1 (the default) is the
            paper's one-shot protocol, and a spec with 1 has no ``max_actions`` in its dict (the
            same dict, and so the same record, as before the multi-action episode existed).
    """

    method: str
    setting: str
    object: str
    seed: int
    backends: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_BACKENDS))
    options: dict[str, Any] = field(default_factory=dict)
    sensor: str = LEGACY_SENSOR
    max_actions: int = 1

    def __post_init__(self):
        _check_name("method", self.method)
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}; choose from: {', '.join(METHODS)}")
        if self.setting not in SETTINGS:
            raise InputError(f"unknown setting {self.setting!r}; choose from: {', '.join(SETTINGS)}")
        _check_name("object", self.object)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"episode seed must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "backends", _check_backends(self.backends))
        if not isinstance(self.options, Mapping):
            raise InputError(f"episode options must be a dict, got {type(self.options).__name__}")
        object.__setattr__(self, "options", _check_json("options", dict(self.options)))
        from ..sim.sensor import sensor_profile

        sensor_profile(self.sensor)  # InputError listing the choices
        if isinstance(self.max_actions, bool) or not isinstance(self.max_actions, int) or self.max_actions < 1:
            raise InputError(f"episode max_actions must be an integer >= 1, got {self.max_actions!r}")

    def key(self) -> str:
        """Stable identifier ``method|setting|object|seed`` (what ``--resume`` matches on)."""
        return _KEY_SEP.join((self.method, self.setting, self.object, str(self.seed)))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (inverse of :meth:`from_dict`)."""
        d = asdict(self)
        d["backends"] = dict(sorted(d["backends"].items()))
        if d["max_actions"] == 1:  # the one-shot protocol: the dict as it always was
            del d["max_actions"]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EpisodeSpec:
        if not isinstance(d, Mapping):
            raise InputError(f"an episode spec must be a JSON object, got {type(d).__name__}")
        missing = [k for k in ("method", "setting", "object", "seed") if k not in d]
        if missing:
            raise InputError(f"episode spec lacks {', '.join(missing)}")
        return cls(
            method=d["method"], setting=d["setting"], object=d["object"], seed=d["seed"],
            backends=dict(d.get("backends") or DEFAULT_BACKENDS), options=dict(d.get("options") or {}),
            sensor=d.get("sensor") or LEGACY_SENSOR, max_actions=d.get("max_actions", 1),
        )


def spec_conflict(recorded: Any, spec: EpisodeSpec) -> str | None:
    """Why the spec recorded with an episode (``record["spec"]``) is not ``spec``, or None if it is.

    A recorded spec without a ``sensor`` was run with :data:`LEGACY_SENSOR`.
    """
    if not isinstance(recorded, Mapping):
        return None
    try:
        rec = EpisodeSpec.from_dict(recorded).to_dict()
    except (InputError, ConfigError):
        rec = dict(recorded)
    want = spec.to_dict()
    if json.dumps(rec, sort_keys=True) == json.dumps(want, sort_keys=True):
        return None
    if rec.get("sensor") != want["sensor"]:
        return (f"was run with sensor {rec.get('sensor')!r}, this run asks for {want['sensor']!r} "
                f"(pass --sensor {rec.get('sensor')} to resume it)")
    if rec.get("max_actions", 1) != want.get("max_actions", 1):
        return (f"was run with max_actions {rec.get('max_actions', 1)}, this run asks for "
                f"{want.get('max_actions', 1)} (pass --max-actions {rec.get('max_actions', 1)} to resume it)")
    return f"was run with other backends or options ({rec.get('backends')}, options {rec.get('options')})"


def key_of(record: Mapping[str, Any]) -> str:
    """The episode key of an ``episodes.jsonl`` record (its ``key``, or rebuilt from its fields)."""
    if isinstance(record.get("key"), str):
        return record["key"]
    try:
        return _KEY_SEP.join((record["method"], record["setting"], record["object"], str(record["seed"])))
    except KeyError as e:
        raise InputError(f"episode record lacks {e.args[0]!r}") from None


def _unique(what: str, values: Iterable[Any]) -> list[Any]:
    out: list[Any] = []
    for v in values:
        if v in out:
            raise InputError(f"{what} {v!r} given twice")
        out.append(v)
    if not out:
        raise InputError(f"no {what}s given")
    return out


def protocol_specs(
    methods: Sequence[str] = METHODS,
    objects: Sequence[str] = PAPER_OBJECTS,
    settings: Sequence[str] = SETTINGS,
    runs: int = DEFAULT_RUNS,
    seed_offset: int = 0,
    backends: Mapping[str, str] | None = None,
    options: Mapping[str, Any] | None = None,
    sensor: str = LEGACY_SENSOR,
    max_actions: int = 1,
) -> list[EpisodeSpec]:
    """The full benchmark grid: every method x setting x object x seed, all with ``sensor`` and
    ``max_actions`` (1: the one-shot protocol).

    Seeds are ``seed_offset .. seed_offset + runs - 1``, the same for every method and
    object, so that methods are compared on the same scenes. ``backends`` is merged over
    :data:`DEFAULT_BACKENDS`. Order: setting, object, seed, method (so an interrupted run has
    all methods of the scenes it reached).
    """
    methods = _unique("method", methods)
    objects = _unique("object", objects)
    settings = _unique("setting", settings)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InputError(f"runs must be an integer >= 1, got {runs!r}")
    if isinstance(seed_offset, bool) or not isinstance(seed_offset, int) or seed_offset < 0:
        raise InputError(f"seed offset must be an integer >= 0, got {seed_offset!r}")
    merged = {**DEFAULT_BACKENDS, **dict(backends or {})}
    opts = dict(options or {})
    return [
        EpisodeSpec(method=m, setting=s, object=o, seed=seed, backends=dict(merged), options=dict(opts),
                    sensor=sensor, max_actions=max_actions)
        for s in settings
        for o in objects
        for seed in range(seed_offset, seed_offset + runs)
        for m in methods
    ]


def quick_specs(backends: Mapping[str, str] | None = None, options: Mapping[str, Any] | None = None,
                sensor: str = LEGACY_SENSOR) -> list[EpisodeSpec]:
    """The :data:`QUICK` CI subset as specs."""
    return protocol_specs(QUICK["methods"], QUICK["objects"], QUICK["settings"], QUICK["runs"],
                          QUICK["seed_offset"], backends, options, sensor)


def canonical_order(values: Iterable[str], preferred: Sequence[str]) -> list[str]:
    """Unique ``values`` in ``preferred`` order first, then the others sorted."""
    present = set(values)
    return [v for v in preferred if v in present] + sorted(present - set(preferred))
