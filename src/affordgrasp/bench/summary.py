"""Aggregate benchmark episodes into ``summary.json``: GSR per method x setting x object with Wilson
intervals, paired comparisons, failure reasons, the multi-action counts, the backends used and the
stage timings (:func:`summarise`).

Everything except the ``timings_ms`` and ``meta`` blocks of a summary is a deterministic
function of the episode records of the requested specs (canonical order, no dependence on
completion order), so an interrupted and resumed run summarises exactly like an
uninterrupted one: compare with :func:`summary_without_timings`. Its renderings, ``report.md``
and ``gsr.png``, are :mod:`.report`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..failures import Failure
from .spec import METHODS, PAPER_OBJECTS, SETTINGS, EpisodeSpec, canonical_order, key_of

SCHEMA_VERSION = 1
#: Blocks of a summary that depend on machine speed or the invocation, not on the outcomes.
NONDETERMINISTIC_BLOCKS = ("timings_ms", "meta")
#: Failure words in the report's column order (see :class:`affordgrasp.failures.Failure`).
FAILURE_REASONS = tuple(f.value for f in (Failure.NO_OBJECT, Failure.WRONG_OBJECT, Failure.NO_GRASP,
                                          Failure.UNREACHABLE, Failure.COLLISION, Failure.WRONG_PART,
                                          Failure.SLIPPED, Failure.ERROR))


def _rate(num: int, den: int) -> float | None:
    return round(num / den, 6) if den else None


def _percentile(values: Sequence[float], q: float) -> float:
    """Linear-interpolated percentile, ``q`` in [0, 100]."""
    xs = sorted(values)
    pos = (len(xs) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def _counts(recs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    n = len(recs)
    succ = sum(bool(r.get("success")) for r in recs)
    lifted = sum(bool(r.get("lifted")) for r in recs)
    on_part = sum(bool(r.get("on_part")) for r in recs)
    return {"executed": n, "successes": succ, "gsr": _rate(succ, n),
            "lifted": lifted, "lift_rate": _rate(lifted, n),
            "on_part": on_part, "on_part_rate": _rate(on_part, n)}


def _n_actions(r: Mapping[str, Any]) -> int:
    """Physical actions of an episode record (a one-shot record: 1 when a grasp was executed)."""
    n = r.get("n_actions")
    return int(n) if isinstance(n, int) and not isinstance(n, bool) else int("grasp" in r)


def _success_at_1(r: Mapping[str, Any]) -> bool:
    """The first action's verdict (the one-shot protocol): ``success_at_1`` of a multi-action record,
    ``success`` of a one-shot one."""
    return bool(r.get("success_at_1")) if "success_at_1" in r or "max_actions" in r else bool(r.get("success"))


def multi_counts(recs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """GSR@1 (first action only), GSR@K (within the episode's K actions), the mean number of
    actions (all episodes, and successful ones), and how many actions were removals and retries."""
    n = len(recs)
    at1 = sum(_success_at_1(r) for r in recs)
    atk = sum(bool(r.get("success")) for r in recs)
    acts = [_n_actions(r) for r in recs]
    acts_ok = [a for a, r in zip(acts, recs) if r.get("success")]
    kinds = [a.get("kind") for r in recs for a in (r.get("actions") or [])]
    return {"executed": n, "successes_at_1": at1, "gsr_at_1": _rate(at1, n), "successes_at_k": atk,
            "gsr_at_k": _rate(atk, n), "mean_actions": round(sum(acts) / n, 6) if n else None,
            "mean_actions_success": round(sum(acts_ok) / len(acts_ok), 6) if acts_ok else None,
            "removals": kinds.count("remove_blocker"),
            "retries": sum(max(0, [a.get("kind") for a in (r.get("actions") or [])].count("grasp_target") - 1)
                           for r in recs)}


def _multi_cell(per_obj_recs: Mapping[str, Sequence[Mapping[str, Any]]], k: int) -> dict[str, Any]:
    objs = {o: multi_counts(rs) for o, rs in per_obj_recs.items()}
    pooled = multi_counts([r for rs in per_obj_recs.values() for r in rs])

    def avg(key):
        v = [c[key] for c in objs.values() if c[key] is not None]
        return round(sum(v) / len(v), 6) if v else None

    return {"max_actions": k, "objects": objs, "avg_gsr_at_1": avg("gsr_at_1"), "avg_gsr_at_k": avg("gsr_at_k"),
            "avg_mean_actions": avg("mean_actions"), **pooled}


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float] | None:
    """95 % Wilson score interval of a rate (None when n = 0)."""
    if n <= 0:
        return None
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def sign_test_p(wins: int, losses: int) -> float:
    """Exact two-sided sign test p-value of ``wins`` against ``losses`` (ties left out)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def _paired(a: Mapping[tuple, bool], b: Mapping[tuple, bool]) -> dict[str, Any]:
    """Paired comparison of two methods on the episodes both ran (same setting, object, seed)."""
    both = sorted(set(a) & set(b))
    wins = sum(1 for k in both if a[k] and not b[k])
    losses = sum(1 for k in both if b[k] and not a[k])
    return {"episodes": len(both), "wins": wins, "losses": losses, "ties": len(both) - wins - losses,
            "sign_test_p": float(f"{sign_test_p(wins, losses):.4g}")}


def _failures(recs: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in recs:
        if not r.get("success"):
            reason = r.get("failure") or "unknown"
            counts[reason] = counts.get(reason, 0) + 1
    order = canonical_order(counts, FAILURE_REASONS)
    return {k: counts[k] for k in order}


def _seed_ranges(seeds: Sequence[int]) -> str:
    """``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    out, start, prev = [], None, None
    for s in sorted(seeds):
        if start is None:
            start = prev = s
        elif s == prev + 1:
            prev = s
        else:
            out.append(f"{start}-{prev}" if prev != start else f"{start}")
            start = prev = s
    if start is not None:
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
    return ", ".join(out)


def _first_records(records: Iterable[Mapping[str, Any]], wanted: Mapping[str, EpisodeSpec]
                   ) -> dict[str, Mapping[str, Any]]:
    """The first record of each key among ``wanted`` (records of other keys are ignored)."""
    by_key: dict[str, Mapping[str, Any]] = {}
    for r in records:
        k = key_of(r)
        if k in wanted and k not in by_key:
            by_key[k] = r
    return by_key


def _result_cell(specs: Sequence[EpisodeSpec], m: str, st: str, objs: Sequence[str],
                 cells: Mapping[tuple[str, str, str], list[Mapping[str, Any]]]) -> dict[str, Any]:
    """The summary of one method x setting over ``objs``: per-object counts, the avg of the
    per-object GSRs, the pooled counts with their Wilson interval, the failures and, for
    multi-action specs, GSR@1 and GSR@K apart."""
    per_obj = {o: _counts(cells.get((m, st, o), [])) for o in objs}
    pooled = [r for o in objs for r in cells.get((m, st, o), [])]
    rates = [c["gsr"] for c in per_obj.values() if c["gsr"] is not None]
    counts = _counts(pooled)
    ci = wilson_interval(counts["successes"], counts["executed"])
    cell = {
        "objects": per_obj,
        "avg_gsr": round(sum(rates) / len(rates), 6) if rates else None,
        **counts,
        "gsr_ci95": [round(ci[0], 6), round(ci[1], 6)] if ci else None,
        "failures": _failures(pooled),
    }
    k = max((s.max_actions for s in specs if (s.method, s.setting) == (m, st)), default=1)
    if k > 1:  # multi-action episodes: GSR@1 and GSR@K apart (a one-shot run's summary is unchanged)
        cell["multi_action"] = _multi_cell({o: cells.get((m, st, o), []) for o in objs}, k)
    return cell


def _results(specs: Sequence[EpisodeSpec], methods: Sequence[str], settings: Sequence[str],
             objects: Sequence[str], cells: Mapping[tuple[str, str, str], list[Mapping[str, Any]]]
             ) -> dict[str, dict[str, Any]]:
    """``results`` [method][setting] of the summary (cells with no requested object left out), each
    method but ours with its paired comparison against ours on the same episodes."""
    requested: dict[tuple[str, str], set[str]] = {}
    for s in specs:
        requested.setdefault((s.method, s.setting), set()).add(s.object)
    results: dict[str, dict[str, Any]] = {}
    for m in methods:
        for st in settings:
            objs = [o for o in objects if o in requested.get((m, st), ())]
            if not objs:
                continue
            results.setdefault(m, {})[st] = _result_cell(specs, m, st, objs, cells)
    # each method against ours on the same episodes (wins = it succeeded where ours failed)
    outcome: dict[tuple[str, str], dict[tuple, bool]] = {}
    for (m, st, o), rs in cells.items():
        for r in rs:
            outcome.setdefault((m, st), {})[(o, int(r.get("seed", -1)))] = bool(r.get("success"))
    for m in methods:
        for st in settings:
            if m != "ours" and (m, st) in outcome and ("ours", st) in outcome and st in results.get(m, {}):
                results[m][st]["vs_ours"] = _paired(outcome[(m, st)], outcome[("ours", st)])
    return results


def _backends_used(recs: Sequence[Mapping[str, Any]], wanted: Mapping[str, EpisodeSpec]
                   ) -> tuple[dict[str, list[str]], dict[str, dict[str, list[str]]], list[str]]:
    """The backend names the records used, per stage (sorted): over all records, per method, and
    the stages where an oracle was used. Returns (used, by_method, oracle_stages)."""
    backends: dict[str, list[str]] = {}
    by_method: dict[str, dict[str, list[str]]] = {}
    for r in recs:
        m = wanted[key_of(r)].method
        used = dict(r.get("backends") or {})
        sel = (r.get("spec") or {}).get("backends", {}).get("selector")
        if sel and "selector" not in used:
            used["selector"] = sel
        picker = str((((r.get("grounding") or {}).get("marks") or {}).get("picker")) or "")
        for stage, name in used.items():
            if name is None:
                continue
            name = str(name)
            if stage == "grounder" and picker.startswith("oracle"):
                name += " (oracle picker)"  # the marks grounder choosing by ground-truth IoU: an oracle
            for table in (backends.setdefault(stage, []), by_method.setdefault(m, {}).setdefault(stage, [])):
                if name not in table:
                    table.append(name)
    for table in [backends, *by_method.values()]:
        for stage in table:
            table[stage].sort()
    oracle = sorted(stage for stage, names in backends.items() if any("oracle" in n for n in names))
    return backends, by_method, oracle


def _stage_timings(recs: Sequence[Mapping[str, Any]], wanted: Mapping[str, EpisodeSpec],
                   methods: Sequence[str]) -> dict[str, dict[str, dict[str, float]]]:
    """``timings_ms`` [method][stage] -> {n, p50, p95} over the records' finite stage timings."""
    timings: dict[str, dict[str, dict[str, float]]] = {}
    for m in methods:
        samples: dict[str, list[float]] = {}
        for r in recs:
            if wanted[key_of(r)].method != m:
                continue
            for stage, ms in (r.get("timings_ms") or {}).items():
                if isinstance(ms, (int, float)) and not isinstance(ms, bool) and math.isfinite(ms):
                    samples.setdefault(stage, []).append(float(ms))
        if samples:
            timings[m] = {stage: {"n": len(v), "p50": round(_percentile(v, 50), 3),
                                  "p95": round(_percentile(v, 95), 3)} for stage, v in samples.items()}
    return timings


def summarise(records: Iterable[Mapping[str, Any]], specs: Sequence[EpisodeSpec],
              meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The summary of the episodes of ``specs`` found in ``records``.

    Records whose key is not among the specs are ignored (an earlier, larger run in the
    same folder); the first record of a key wins. GSR = successes / executed episodes
    (an episode that errored counts as executed and failed). Per method x setting,
    ``avg_gsr`` is the mean over objects of the per-object GSR (the paper's avg column)
    and ``gsr`` the pooled rate.

    Returns a JSON-ready dict: ``schema``, ``episodes`` (requested, executed, missing,
    errors), ``methods``/``settings``/``objects``/``seeds`` (canonical order), ``results``
    [method][setting] -> {objects: {obj: counts}, avg_gsr, counts..., failures},
    ``backends``, ``sensor`` (the simulated depth sensor of the specs; names joined by ", " if
    several), ``sensor_profiles`` (name -> the profile's parameters), ``timings_ms`` [method][stage]
    -> {n, p50, p95}, ``meta``.
    """
    wanted = {s.key(): s for s in specs}
    by_key = _first_records(records, wanted)
    methods = canonical_order((s.method for s in specs), METHODS)
    settings = canonical_order((s.setting for s in specs), SETTINGS)
    objects = canonical_order((s.object for s in specs), PAPER_OBJECTS)
    seeds = sorted({s.seed for s in specs})
    sensors = sorted({s.sensor for s in specs})

    cells: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for k in sorted(by_key):
        s = wanted[k]
        cells.setdefault((s.method, s.setting, s.object), []).append(by_key[k])
    results = _results(specs, methods, settings, objects, cells)
    recs = [by_key[k] for k in sorted(by_key)]
    backends, by_method, oracle = _backends_used(recs, wanted)
    timings = _stage_timings(recs, wanted, methods)

    max_k = max((s.max_actions for s in specs), default=1)
    return {
        **({"max_actions": max_k} if max_k > 1 else {}),
        "schema": SCHEMA_VERSION,
        "episodes": {
            "requested": len(wanted),
            "executed": len(by_key),
            "missing": sorted(set(wanted) - set(by_key)),
            "errors": sum(1 for r in recs if r.get("failure") == "error"),
        },
        "methods": methods,
        "settings": settings,
        "objects": objects,
        "seeds": seeds,
        "sensor": ", ".join(sensors),
        "sensor_profiles": _sensor_profiles(sensors),
        "results": results,
        "backends": {"used": backends, "by_method": {m: by_method[m] for m in methods if m in by_method},
                     "oracle_stages": oracle},
        "timings_ms": timings,
        "meta": dict(meta or {}),
    }


def _sensor_profiles(names: Sequence[str]) -> dict[str, dict[str, Any]]:
    from ..sim.sensor import PROFILES

    return {n: {k: d["value"] for k, d in PROFILES[n].describe().items()} for n in names if n in PROFILES}


def _sensor_line(summary: Mapping[str, Any]) -> str:
    from ..sim.sensor import PROFILES

    names = [n.strip() for n in str(summary.get("sensor") or "clean").split(",")]
    return "; ".join(PROFILES[n].summary() if n in PROFILES else n for n in names)


def summary_without_timings(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The deterministic part of a summary: everything but ``timings_ms`` and ``meta``."""
    return {k: v for k, v in summary.items() if k not in NONDETERMINISTIC_BLOCKS}


def write_json_atomic(path: str | os.PathLike, data: Any) -> Path:
    """Write JSON via a temporary file + rename, so a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, allow_nan=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path
