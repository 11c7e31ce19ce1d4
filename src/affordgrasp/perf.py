"""Performance benchmark: where the time goes on the plan path and in a benchmark episode.

Not a timed test: it measures, on a fixed set of seeded simulated scenes
(single and clutter, the paper's 7 categories, 640x480 and 1280x720, each depth
sensor profile), with one thread:

- the plan path without a reasoner (oracle grounding = the renderer's exact
  masks): cloud + grasp + select for the antipodal generator with the ``ours``
  selector, with and without the robot's reachability check (IK + arm
  clearance, :func:`affordgrasp.sim.execution.make_reachable`); the same clouds
  through Contact-GraspNet when its extra is installed;
- whole episodes (scene build + settle, render, plan with the reachability
  check, execute): the execution with the default profile and, on the same
  grasp in the same rebuilt scene, with the ``legacy`` profile (the execution
  before the speed work), so both are timed in the same run;
- the process's peak resident memory.

:func:`run_perf` returns the ``perf.json`` document; :func:`format_table`
renders it for a terminal. Timings are wall-clock milliseconds on this machine
and vary with its load: compare ratios measured in the same run.
"""

from __future__ import annotations

import os
import platform
import resource
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .protocol import PAPER_CATEGORIES, SETTINGS

#: The paper's 7 simulation categories, the perf scenes' targets.
PERF_OBJECTS: tuple[str, ...] = PAPER_CATEGORIES
PERF_SETTINGS: tuple[str, ...] = SETTINGS
#: Episodes of the paper's protocol (4 methods x 2 settings x 7 objects x 50 seeds) and its workers.
PROTOCOL_EPISODES = 2800
PROTOCOL_WORKERS = 2
PLAN_STAGES: tuple[str, ...] = ("cloud", "grasp", "select")
EPISODE_STAGES: tuple[str, ...] = ("scene", "render", "plan", "execute")


@dataclass
class PerfConfig:
    """What ``affordgrasp perf`` measures.

    seeds: scene seeds per (setting, object) at 640x480. hd_seeds: the same at 1280x720.
    sensors: depth-sensor profiles the plan path is measured on. episode_seeds: whole episodes
    per (setting, object) (640x480, ``episode_sensor``). legacy_execution: also execute each
    episode's grasp with the ``legacy`` execution profile (before / after in the same run).
    cgn_scenes: 640x480 clouds also planned with Contact-GraspNet (0 = skip; skipped with a note
    when its extra is missing). profile: run the plan path (antipodal, 640x480, reachability on)
    once more under cProfile, untimed, and keep the top functions.
    """

    seeds: tuple[int, ...] = (0, 1)
    hd_seeds: tuple[int, ...] = (0,)
    sensors: tuple[str, ...] = ("clean", "realsense")
    objects: tuple[str, ...] = PERF_OBJECTS
    settings: tuple[str, ...] = PERF_SETTINGS
    episode_seeds: tuple[int, ...] = (0,)
    episode_sensor: str = "clean"
    legacy_execution: bool = True
    cgn_scenes: int = 4
    profile: bool = True
    profile_top: int = 25
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def quick(cls) -> PerfConfig:
        """A tiny run (a few seconds of work) for tests."""
        return cls(seeds=(0,), hd_seeds=(), sensors=("clean",), objects=("cup",), settings=("single",),
                   episode_seeds=(0,), legacy_execution=False, cgn_scenes=0, profile=True, profile_top=10)

    def __post_init__(self) -> None:
        from .sim.objects import CATEGORIES, canonical_category
        from .sim.sensor import SENSORS

        for s in (*self.sensors, self.episode_sensor):
            if s not in SENSORS:
                raise InputError(f"unknown sensor {s!r}; choose one of: {', '.join(SENSORS)}")
        for st in self.settings:
            if st not in PERF_SETTINGS:
                raise InputError(f"unknown setting {st!r}; choose one of: {', '.join(PERF_SETTINGS)}")
        objs = tuple(canonical_category(o) for o in self.objects)
        for o in objs:
            if o not in CATEGORIES:
                raise InputError(f"unknown target category {o!r}; see `affordgrasp objects`")
        self.objects = objs
        for name in ("seeds", "hd_seeds", "episode_seeds"):
            if any(int(s) < 0 for s in getattr(self, name)):
                raise InputError(f"{name}: seeds must be >= 0")
        if not self.seeds:
            raise InputError("seeds: at least one 640x480 seed is needed (plan_p50_ms is measured there)")


def percentiles(values) -> dict[str, float | int | None]:
    """``{"p50", "p95", "mean", "n"}`` of ``values`` (milliseconds), None when empty."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if len(v) == 0:
        return {"p50": None, "p95": None, "mean": None, "n": 0}
    return {"p50": round(float(np.median(v)), 2), "p95": round(float(np.percentile(v, 95)), 2),
            "mean": round(float(v.mean()), 2), "n": int(len(v))}


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MiB)."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kb / 1024.0 if sys.platform != "darwin" else kb / 2**20, 1)


def _one_thread() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except Exception:  # noqa: BLE001 - torch missing or already configured: nothing to do
        pass


def _oracle_inputs(scene, render):
    from .reasoning.oracle import OracleReasoner

    t = scene.target
    reasoner = OracleReasoner(object=t.category, part=t.task_part)
    return reasoner, render.oracle_context(t.instance_id), render.labels_in_view()


def _plan(pipe, scene, render, reachable=None):
    """One plan (oracle reasoner and grounder); returns (PlanResult, {stage: ms, "plan": ms})."""
    reasoner, ctx, visible = _oracle_inputs(scene, render)
    extra = {"reachable": reachable} if reachable is not None else None
    res = pipe.plan(render.observation, "perf", visible, grounding_context=ctx, reasoner=reasoner, extra=extra)
    st = {k: float(res.timings_ms.get(k, 0.0)) for k in PLAN_STAGES}
    st["plan"] = sum(st.values())
    return res, st


def _progress(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def _pipelines(cfg: PerfConfig) -> tuple[Any, Any, str | None]:
    """The measured pipelines: (antipodal ``ours``, Contact-GraspNet or None, why it was skipped or
    None). Contact-GraspNet is loaded only when ``cgn_scenes`` > 0; a missing extra or weights is a
    note, not a failure."""
    from .pipeline import Pipeline, PipelineConfig

    pipe = Pipeline(PipelineConfig.for_method("ours", reasoner="oracle", grounder="oracle", grasp="antipodal"))
    cgn_pipe, cgn_note = None, None
    if cfg.cgn_scenes > 0:
        try:
            cgn_pipe = Pipeline(PipelineConfig.for_method("ours", reasoner="oracle", grounder="oracle",
                                                          grasp="contact_graspnet"))
            _ = cgn_pipe.generator.model  # load the network now: a missing extra or weights is a note
        except Exception as e:  # noqa: BLE001 - missing extra or weights: skipped with the reason
            cgn_pipe, cgn_note = None, f"contact_graspnet skipped: {type(e).__name__}: {str(e).splitlines()[0]}"
    return pipe, cgn_pipe, cgn_note


@dataclass
class _PlanPath:
    """What the plan-path measurement gathers: ``samples[(resolution, sensor, reach)][stage]`` -> ms,
    (antipodal, Contact-GraspNet) plan ms on the same clouds, the profiler and how many plans it saw,
    and whether the warm-up plan has run."""

    samples: dict[tuple[str, str, bool], dict[str, list[float]]] = field(default_factory=dict)
    cgn_pairs: list[tuple[float, float]] = field(default_factory=list)
    profiler: Any = None
    n_profiled: int = 0
    warmed: bool = False


def _plan_scene(state: _PlanPath, cfg: PerfConfig, pipes: tuple[Any, Any], scene, res_name: str,
                sensor: str) -> None:
    """Time the plans of one scene: without and with the reachability check (the latter also
    profiled at 640x480 on the first sensor, in a second, untimed run of the same plan), and
    Contact-GraspNet on the same cloud while ``cgn_scenes`` allows; the first scene of the run is
    planned once beforehand to warm imports and caches."""
    from .sim.execution import make_reachable

    pipe, cgn_pipe = pipes
    render = scene.render()

    def reachable():  # a fresh callback per plan (the arm check of the benchmark's episodes)
        return make_reachable(scene, render.observation.T_world_camera,
                              observation=pipe.obstacle_observation(render.observation))

    if not state.warmed:  # imports and first-call caches out of the numbers
        _plan(pipe, scene, render, reachable())
        state.warmed = True
    for reach in (False, True):
        prof = state.profiler is not None and reach and res_name == "640x480" and \
            sensor == cfg.sensors[0]
        _, st = _plan(pipe, scene, render, reachable() if reach else None)
        if prof:  # profiled once more, untimed: the profiler's own overhead stays out of the timings
            cb = reachable()
            state.profiler.enable()
            try:
                _plan(pipe, scene, render, cb)
            finally:
                state.profiler.disable()
                state.n_profiled += 1
        d = state.samples.setdefault((res_name, sensor, reach), {})
        for k, v in st.items():
            d.setdefault(k, []).append(v)
        if (cgn_pipe is not None and not reach and res_name == "640x480"
                and sensor == cfg.sensors[0] and len(state.cgn_pairs) < cfg.cgn_scenes):
            _, st_c = _plan(cgn_pipe, scene, render, None)
            state.cgn_pairs.append((st["plan"], st_c["plan"]))


def _measure_plan_path(cfg: PerfConfig, pipes: tuple[Any, Any], quiet: bool,
                       on_scene: Callable[[str], None] | None) -> _PlanPath:
    """Plan every perf scene (resolution x sensor x setting x object x seed), announcing each."""
    from .sim.scenes import make_scene
    from .sim.world import WorldConfig

    state = _PlanPath()
    if cfg.profile:
        import cProfile

        state.profiler = cProfile.Profile()
    grids = [("640x480", 640, 480, cfg.seeds), ("1280x720", 1280, 720, cfg.hd_seeds)]
    for res_name, w, h, seeds in grids:
        for sensor in cfg.sensors:
            for setting in cfg.settings:
                for obj in cfg.objects:
                    for seed in seeds:
                        label = f"plan {res_name} {sensor} {setting} {obj} seed {seed}"
                        _progress(label, quiet)
                        if on_scene is not None:
                            on_scene(label)
                        scene = make_scene(setting, obj, int(seed),
                                           WorldConfig(image_width=w, image_height=h, sensor=sensor))
                        try:
                            _plan_scene(state, cfg, pipes, scene, res_name, sensor)
                        finally:
                            scene.close()
    return state


def _episode_row(cfg: PerfConfig, pipe, fast_cfg, setting: str, obj: str, seed: int) -> dict[str, Any]:
    """One timed episode (scene build, render, plan with reachability, execute with the default
    profile) and, with ``legacy_execution``, the same grasp executed with the ``legacy`` profile in
    the same scene rebuilt. Returns the row of stage times (ms) and verdicts."""
    from .sim.execution import execute_grasp, make_reachable
    from .sim.scenes import make_scene
    from .sim.world import WorldConfig

    wcfg = WorldConfig(sensor=cfg.episode_sensor)
    row: dict[str, Any] = {"setting": setting, "object": obj, "seed": int(seed)}
    t0 = time.perf_counter()
    scene = make_scene(setting, obj, int(seed), wcfg)
    row["scene"] = (time.perf_counter() - t0) * 1e3
    try:
        t0 = time.perf_counter()
        render = scene.render()
        row["render"] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        reach = make_reachable(scene, render.observation.T_world_camera,
                               observation=pipe.obstacle_observation(render.observation))
        res, _ = _plan(pipe, scene, render, reach)
        row["plan"] = (time.perf_counter() - t0) * 1e3
        if res.ok:
            T, width = res.T_world_grasp, float(res.grasps.width_m[0])
            t0 = time.perf_counter()
            out = execute_grasp(scene, T, width, config=fast_cfg)
            row["execute"] = (time.perf_counter() - t0) * 1e3
            row["success"] = bool(out.success)
        else:
            row["execute"] = 0.0
            row["success"] = False
            T = None
    finally:
        scene.close()
    if cfg.legacy_execution and T is not None:
        scene = make_scene(setting, obj, int(seed), wcfg)
        try:
            scene.world.robot.home()
            t0 = time.perf_counter()
            out = execute_grasp(scene, T, width, config="legacy")
            row["execute_legacy"] = (time.perf_counter() - t0) * 1e3
            row["success_legacy"] = bool(out.success)
        finally:
            scene.close()
    row["episode"] = sum(row[k] for k in EPISODE_STAGES)
    return row


def _measure_episodes(cfg: PerfConfig, pipe, fast_cfg, quiet: bool,
                      on_scene: Callable[[str], None] | None) -> list[dict[str, Any]]:
    """The timed episodes of every (setting, object, episode seed), announcing each."""
    ep_rows: list[dict[str, Any]] = []
    for setting in cfg.settings:
        for obj in cfg.objects:
            for seed in cfg.episode_seeds:
                label = f"episode {setting} {obj} seed {seed}"
                _progress(label, quiet)
                if on_scene is not None:
                    on_scene(label)
                ep_rows.append(_episode_row(cfg, pipe, fast_cfg, setting, obj, seed))
    return ep_rows


def _headline(doc: dict[str, Any], cfg: PerfConfig, samples: dict, ep_rows: list[dict[str, Any]]) -> None:
    """Fill the document's headline figures (plan and episode p50 / p95, the protocol estimate) and
    their definitions."""
    main = samples.get(("640x480", cfg.sensors[0], False), {})
    main_reach = samples.get(("640x480", cfg.sensors[0], True), {})
    doc["plan_p50_ms"] = percentiles(main.get("plan", []))["p50"]
    doc["plan_p95_ms"] = percentiles(main.get("plan", []))["p95"]
    doc["plan_reach_p50_ms"] = percentiles(main_reach.get("plan", []))["p50"]
    doc["plan_reach_p95_ms"] = percentiles(main_reach.get("plan", []))["p95"]
    ep = [r["episode"] for r in ep_rows]
    doc["episode_p50_ms"] = percentiles(ep)["p50"]
    doc["episode_p95_ms"] = percentiles(ep)["p95"]
    mean_s = float(np.mean(ep)) / 1e3 if ep else None
    doc["protocol_estimate_min"] = None if mean_s is None else \
        round(mean_s * PROTOCOL_EPISODES / PROTOCOL_WORKERS / 60.0, 1)
    doc["plan_definition"] = ("cloud + grasp + select, antipodal generator, ours selector, oracle grounding, no "
                              f"reasoner, 640x480, sensor {cfg.sensors[0]}, one thread; plan_reach_*: the same "
                              "with the reachability check")
    doc["protocol_estimate_definition"] = (f"mean episode time x {PROTOCOL_EPISODES} episodes / "
                                           f"{PROTOCOL_WORKERS} workers, assuming the workers scale linearly on "
                                           "free cores; the episodes here use the ours method with oracle "
                                           "reasoner and grounder (the protocol's knowledge reasoner adds its "
                                           "own time, and a one-off model load per worker)")


def _stage_blocks(doc: dict[str, Any], cfg: PerfConfig, samples: dict, ep_rows: list[dict[str, Any]],
                  fast_cfg) -> None:
    """Fill the per-stage percentiles of the plan path and the episodes, and the legacy
    execution's comparison on the same episodes."""
    doc["plan"] = {f"{r}/{s}/{'reach' if re else 'no_reach'}": {k: percentiles(v) for k, v in d.items()}
                   for (r, s, re), d in samples.items()}
    doc["episode"] = {k: percentiles([r.get(k) for r in ep_rows]) for k in (*EPISODE_STAGES, "episode")}
    doc["episode"]["scene_render"] = percentiles([r["scene"] + r["render"] for r in ep_rows])
    doc["episode_sensor"] = cfg.episode_sensor
    doc["execute_profile"] = "default (" + ", ".join(f"{k}={v}" for k, v in _exec_diff(fast_cfg).items()) + ")"
    if cfg.legacy_execution:
        leg = [r for r in ep_rows if "execute_legacy" in r]
        doc["execute_legacy"] = percentiles([r["execute_legacy"] for r in leg])
        doc["execute_same_episodes"] = percentiles([r["execute"] for r in leg])
        if leg:
            doc["execute_speedup_p50"] = round(float(np.median([r["execute_legacy"] for r in leg]))
                                               / max(1e-9, float(np.median([r["execute"] for r in leg]))), 2)
            doc["execute_same_outcome"] = f"{sum(r['success'] == r['success_legacy'] for r in leg)}/{len(leg)}"


def _cgn_and_profile(doc: dict[str, Any], cfg: PerfConfig, plan: _PlanPath, cgn_note: str | None) -> None:
    """Fill the Contact-GraspNet comparison (or why it was skipped) and the plan path's profile."""
    if plan.cgn_pairs:
        a = np.asarray(plan.cgn_pairs, float)
        doc["contact_graspnet"] = {"plan_ms": percentiles(a[:, 1]), "antipodal_plan_ms": percentiles(a[:, 0]),
                                   "antipodal_over_cgn_p50": round(float(np.median(a[:, 0]) / np.median(a[:, 1])), 4),
                                   "cgn_over_antipodal_p50": round(float(np.median(a[:, 1]) / np.median(a[:, 0])), 2),
                                   "clouds": len(plan.cgn_pairs)}
    elif cgn_note or cfg.cgn_scenes == 0:
        doc["contact_graspnet"] = {"skipped": cgn_note or "cgn_scenes = 0"}
    if plan.profiler is not None and plan.n_profiled:
        doc["plan_profile"] = profile_rows(plan.profiler, plan.n_profiled, cfg.profile_top)
        doc["plan_profile_cumulative"] = profile_rows(plan.profiler, plan.n_profiled, cfg.profile_top, by="cum")
        doc["plan_profile_plans"] = plan.n_profiled


def _run_facts(doc: dict[str, Any], cfg: PerfConfig, ep_rows: list[dict[str, Any]], t_start: float) -> None:
    """Fill the episode rows, the peak memory, the machine, the configuration and the wall time."""
    doc["episodes"] = [{k: (round(v, 1) if isinstance(v, float) else v) for k, v in r.items()} for r in ep_rows]
    doc["peak_rss_mb"] = peak_rss_mb()
    doc["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(),
                      "load_avg_1m_at_end": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
                      "threads": 1}
    doc["config"] = {"seeds": list(cfg.seeds), "hd_seeds": list(cfg.hd_seeds), "sensors": list(cfg.sensors),
                     "objects": list(cfg.objects), "settings": list(cfg.settings),
                     "episode_seeds": list(cfg.episode_seeds)}
    doc["wall_s"] = round(time.perf_counter() - t_start, 1)


def run_perf(config: PerfConfig | None = None, quiet: bool = False,
             on_scene: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the benchmark of ``config``; returns the ``perf.json`` document."""
    cfg = config or PerfConfig()
    _one_thread()
    from .sim.execution import ExecConfig

    t_start = time.perf_counter()
    pipe, cgn_pipe, cgn_note = _pipelines(cfg)
    plan = _measure_plan_path(cfg, (pipe, cgn_pipe), quiet, on_scene)
    fast_cfg = ExecConfig()
    ep_rows = _measure_episodes(cfg, pipe, fast_cfg, quiet, on_scene)

    doc: dict[str, Any] = {"version": 1}
    _headline(doc, cfg, plan.samples, ep_rows)
    _stage_blocks(doc, cfg, plan.samples, ep_rows, fast_cfg)
    _cgn_and_profile(doc, cfg, plan, cgn_note)
    _run_facts(doc, cfg, ep_rows, t_start)
    return doc


def _exec_diff(cfg) -> dict[str, Any]:
    from dataclasses import fields

    from .sim.execution import ExecConfig

    ref = ExecConfig.named("legacy")
    return {f.name: getattr(cfg, f.name) for f in fields(cfg) if getattr(cfg, f.name) != getattr(ref, f.name)}


def profile_rows(profiler, n_plans: int, top: int, by: str = "self") -> list[dict[str, Any]]:
    """The ``top`` functions of a cProfile run over ``n_plans`` plans (ms per plan), by own time
    (``by="self"``) or, among this package's functions, by time including callees (``"cum"``)."""
    import pstats

    st = pstats.Stats(profiler)
    rows = []
    for (fname, line, func), (_cc, nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        short = fname
        k = fname.find("affordgrasp")
        if k >= 0:
            short = fname[k:]
        elif "site-packages" in fname:
            short = fname.split("site-packages/")[-1]
        rows.append({"function": f"{short}:{line}({func})", "calls_per_plan": round(nc / n_plans, 1),
                     "self_ms_per_plan": round(1e3 * tt / n_plans, 2), "cum_ms_per_plan": round(1e3 * ct / n_plans, 2)})
    if by == "cum":
        rows = [r for r in rows if r["function"].startswith("affordgrasp")]
    rows.sort(key=lambda r: -r[f"{by}_ms_per_plan"])
    return rows[:top]


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.0f}" if v >= 100 else f"{v:.1f}"


def format_table(doc: dict[str, Any]) -> str:
    """The perf document as a plain-text table."""
    lines = [f"affordgrasp perf ({doc['wall_s']:.0f} s, peak RSS {doc['peak_rss_mb']:.0f} MiB, one thread)", ""]
    lines.append(f"plan_p50_ms {_fmt(doc['plan_p50_ms'])}   plan_p95_ms {_fmt(doc['plan_p95_ms'])}   "
                 f"with reachability p50 {_fmt(doc['plan_reach_p50_ms'])} p95 {_fmt(doc['plan_reach_p95_ms'])}")
    lines.append(f"episode_p50_ms {_fmt(doc['episode_p50_ms'])}   protocol_estimate_min "
                 f"{_fmt(doc['protocol_estimate_min'])} ({PROTOCOL_EPISODES} episodes, {PROTOCOL_WORKERS} workers)")
    lines.append("")
    head = f"{'plan path (ms)':<34}" + "".join(f"{s + ' p50/p95':>18}" for s in (*PLAN_STAGES, "plan"))
    lines.append(head)
    for key, d in doc["plan"].items():
        cells = "".join(f"{_fmt(d.get(s, {}).get('p50')) + ' / ' + _fmt(d.get(s, {}).get('p95')):>18}"
                        for s in (*PLAN_STAGES, "plan"))
        n = d.get("plan", {}).get("n", 0)
        lines.append(f"{key + f' (n={n})':<34}{cells}")
    lines.append("")
    lines.append(f"{'episode (ms), sensor ' + str(doc.get('episode_sensor')):<34}"
                 + "".join(f"{s + ' p50/p95':>18}" for s in (*EPISODE_STAGES, "episode")))
    e = doc["episode"]
    lines.append(f"{'n=' + str(e['episode']['n']):<34}" + "".join(
        f"{_fmt(e[s]['p50']) + ' / ' + _fmt(e[s]['p95']):>18}" for s in (*EPISODE_STAGES, "episode")))
    lines.append(f"scene + render p50 {_fmt(e['scene_render']['p50'])} ms; execute profile {doc['execute_profile']}")
    if "execute_legacy" in doc:
        lg, sm = doc["execute_legacy"], doc["execute_same_episodes"]
        lines.append(f"execute, same grasps: legacy p50 {_fmt(lg['p50'])} / p95 {_fmt(lg['p95'])} ms -> default "
                     f"p50 {_fmt(sm['p50'])} / p95 {_fmt(sm['p95'])} ms (x{doc.get('execute_speedup_p50')} at p50; "
                     f"same success in {doc.get('execute_same_outcome')})")
    c = doc.get("contact_graspnet", {})
    if "plan_ms" in c:
        lines.append(f"contact_graspnet plan p50 {_fmt(c['plan_ms']['p50'])} ms vs antipodal "
                     f"{_fmt(c['antipodal_plan_ms']['p50'])} ms on the same {c['clouds']} clouds: antipodal / CGN = "
                     f"{c['antipodal_over_cgn_p50']:.3f} (CGN {c['cgn_over_antipodal_p50']:.1f}x slower)")
    elif c:
        lines.append(c.get("skipped", ""))
    if doc.get("plan_profile"):
        lines.append("")
        lines.append(f"plan path profile (antipodal + ours + reachability, 640x480, per plan over "
                     f"{doc['plan_profile_plans']} plans; top by own time)")
        for r in doc["plan_profile"][:12]:
            lines.append(f"  {r['self_ms_per_plan']:8.2f} ms self {r['cum_ms_per_plan']:8.2f} ms cum "
                         f"{r['calls_per_plan']:8.1f} calls  {r['function']}")
    return "\n".join(lines)
