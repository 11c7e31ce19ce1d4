"""Same grasps, old and new execution: does the outcome change? (a check, not a test)

    python scripts/exec_equivalence.py --out runs/exec_eq [--runs 5] [--workers 2]
        [--reference legacy] [--candidates fast] [--grasps runs/exec_eq/equivalence.jsonl]

For every episode of the grid (methods x settings x objects x seeds 0..runs-1,
the benchmark's own episodes: ``affordgrasp.bench.episode.run_episode`` with the
protocol's default backends and ``--sensor``), the method plans once and its
chosen grasp is executed with the ``--reference`` execution profile (the
episode's own execution); then the same scene is rebuilt from its seed and the
same grasp is executed with each ``--candidates`` profile - no re-planning.
A profile is a name of ``affordgrasp.sim.execution.EXEC_PROFILES`` or a JSON
object of ``ExecConfig`` fields. With ``--grasps`` the grasps come from an
earlier run's ``equivalence.jsonl`` and nothing is planned at all (the reference
outcome recorded there is reused when it was made with the same ``--reference``).

Every ``--determinism-every``-th episode is also re-executed with the reference
profile on a rebuilt scene: it must give the very same outcome (else the
comparison means nothing).

Writes ``OUT/equivalence.jsonl`` (one line per episode: the grasp, each
profile's outcome, rise and execute time) and ``OUT/summary.json`` (agreement
per candidate over the executed episodes, the episodes that differ with their
phase / rise / finger contacts, execute p50 / p95 per profile), and prints them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

OBJECTS = ("cup", "spoon", "hammer", "bowl", "screwdriver", "scissors", "wine glass")


def _profile(text: str):
    from affordgrasp.sim.execution import EXEC_PROFILES, ExecConfig

    text = text.strip()
    if text.startswith("{"):
        return text, ExecConfig(**json.loads(text))
    if text not in EXEC_PROFILES:
        raise SystemExit(f"error: unknown execution profile {text!r}; choose one of: {', '.join(EXEC_PROFILES)} "
                         "or give a JSON object of ExecConfig fields")
    return text, ExecConfig.named(text)


def _summary_of(outcome, ms: float) -> dict:
    d = outcome.details or {}
    return {"success": bool(outcome.success), "failure": None if outcome.success else (outcome.failure or "slipped"),
            "lifted": bool(outcome.lifted), "on_part": bool(outcome.on_part), "phase": d.get("phase"),
            "rise_m": None if d.get("target_rise_m") is None else round(float(d["target_rise_m"]), 4),
            "closed_width_m": d.get("closed_width_m"), "fingers": d.get("finger_target_links"),
            "held": d.get("held_object"), "moved_m": d.get("moved_m"), "execute_ms": round(ms, 1)}


def _execute_fresh(setting: str, category: str, seed: int, wcfg, T, width, cfg) -> dict:
    from affordgrasp.sim.execution import execute_grasp
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene(setting, category, seed, config=wcfg)
    try:
        scene.world.robot.home()  # where the episode leaves it before executing (render parks it)
        t0 = time.perf_counter()
        out = execute_grasp(scene, T, width, config=cfg)
        return _summary_of(out, (time.perf_counter() - t0) * 1e3)
    finally:
        scene.close()


def _work(job: dict) -> dict:
    import numpy as np

    import affordgrasp.sim.execution as ex
    from affordgrasp.sim.world import WorldConfig

    ref_name, ref_cfg = _profile(job["reference"])
    cands = [_profile(c) for c in job["candidates"]]
    wcfg = WorldConfig(sensor=job["sensor"])
    row = {k: job[k] for k in ("method", "setting", "object", "seed")}
    row["key"] = f"{job['method']}|{job['setting']}|{job['object']}|{job['seed']}"
    captured: dict = {}
    if job.get("grasp") is None and not job.get("planned"):
        from affordgrasp.bench.episode import run_episode
        from affordgrasp.bench.spec import DEFAULT_BACKENDS, EpisodeSpec

        original = ex.execute_grasp

        def capture(scene, T_world_grasp, width_m=None, config=None, on_frame=None):
            captured["T"] = np.asarray(T_world_grasp, float).copy()
            captured["width"] = None if width_m is None else float(width_m)
            t0 = time.perf_counter()
            out = original(scene, T_world_grasp, width_m, config=ref_cfg, on_frame=on_frame)
            captured["ref"] = _summary_of(out, (time.perf_counter() - t0) * 1e3)
            return out

        ex.execute_grasp = capture
        try:
            spec = EpisodeSpec(method=job["method"], setting=job["setting"], object=job["object"], seed=job["seed"],
                               backends=dict(DEFAULT_BACKENDS), sensor=job["sensor"])
            rec = run_episode(spec)
        finally:
            ex.execute_grasp = original
        row["episode_failure"] = rec.get("failure")
        if "T" not in captured:
            row["executed"] = False
            return row
    elif job.get("grasp") is None:
        row["executed"] = False
        return row
    else:
        captured["T"] = np.asarray(job["grasp"]["T_world_grasp"], float)
        captured["width"] = job["grasp"]["width_m"]
        captured["ref"] = job.get("reference_outcome") or _execute_fresh(
            job["setting"], job["object"], job["seed"], wcfg, captured["T"], captured["width"], ref_cfg)
    row["executed"] = True
    row["grasp"] = {"T_world_grasp": captured["T"].tolist(), "width_m": captured["width"]}
    row["profiles"] = {ref_name: captured["ref"]}
    for name, cfg in cands:
        row["profiles"][name] = _execute_fresh(job["setting"], job["object"], job["seed"], wcfg, captured["T"],
                                               captured["width"], cfg)
    if job.get("determinism"):
        again = _execute_fresh(job["setting"], job["object"], job["seed"], wcfg, captured["T"], captured["width"],
                               ref_cfg)
        ref = captured["ref"]
        row["deterministic"] = all(again[k] == ref[k] for k in ("success", "failure", "rise_m", "closed_width_m"))
    return row


def _same(a: dict, b: dict) -> bool:
    return a["success"] == b["success"] and a["failure"] == b["failure"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--runs", type=int, default=5, help="seeds 0..runs-1 per method, setting and object")
    ap.add_argument("--methods", default="graspnet,thinkgrasp,affordgrasp,ours")
    ap.add_argument("--settings", default="single,clutter")
    ap.add_argument("--objects", default=",".join(OBJECTS))
    ap.add_argument("--sensor", default="clean", help="depth sensor profile of the scenes (clean, realsense)")
    ap.add_argument("--reference", default="legacy", help="execution profile of the episode (name or JSON)")
    ap.add_argument("--candidates", default="fast",
                    help="';'-separated execution profiles to compare (names or JSON objects)")
    ap.add_argument("--grasps", default=None, help="equivalence.jsonl of an earlier run: re-execute its grasps "
                                                   "instead of planning")
    ap.add_argument("--workers", type=int, default=2, help="processes (at most 2 on a shared 2-core machine)")
    ap.add_argument("--determinism-every", type=int, default=10,
                    help="re-run the reference on every N-th episode (0 = never)")
    args = ap.parse_args(argv)

    ref_name, _ = _profile(args.reference)
    cand_names = [_profile(c)[0] for c in args.candidates.split(";") if c.strip()]
    jobs = []
    if args.grasps:
        for line in Path(args.grasps).read_text().splitlines():
            r = json.loads(line)
            job = {k: r[k] for k in ("method", "setting", "object", "seed")} | {"grasp": r.get("grasp"),
                                                                                 "planned": True}
            ref = (r.get("profiles") or {}).get(args.reference)
            if ref is not None:  # the reference outcome is deterministic: reuse it (still spot-checked)
                job["reference_outcome"] = ref
            jobs.append(job)
    else:
        for method in args.methods.split(","):
            for setting in args.settings.split(","):
                for obj in args.objects.split(","):
                    for seed in range(args.runs):
                        jobs.append({"method": method, "setting": setting, "object": obj, "seed": seed})
    for i, j in enumerate(jobs):
        j.update(reference=args.reference, candidates=cand_names, sensor=args.sensor,
                 determinism=bool(args.determinism_every) and i % args.determinism_every == 0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    with open(out / "equivalence.jsonl", "w") as fh:
        if args.workers > 1:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(args.workers, maxtasksperchild=40) as pool:
                it = pool.imap_unordered(_work, jobs)
                for k, row in enumerate(it, 1):
                    rows.append(row)
                    fh.write(json.dumps(row) + "\n")
                    fh.flush()
                    print(f"\r{k}/{len(jobs)} episodes", end="", file=sys.stderr, flush=True)
        else:
            for k, job in enumerate(jobs, 1):
                row = _work(job)
                rows.append(row)
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                print(f"\r{k}/{len(jobs)} episodes", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    wall_s = time.perf_counter() - t0

    import numpy as np

    executed = [r for r in rows if r.get("executed")]
    det = [r for r in executed if "deterministic" in r]
    summary = {"episodes": len(rows), "executed": len(executed), "sensor": args.sensor, "reference": ref_name,
               "wall_s": round(wall_s, 1), "workers": args.workers,
               "determinism_checked": len(det), "determinism_failed": [r["key"] for r in det if not r["deterministic"]],
               "execute_ms": {}, "candidates": {}}
    for name in [ref_name, *cand_names]:
        ms = [r["profiles"][name]["execute_ms"] for r in executed]
        if ms:
            summary["execute_ms"][name] = {"p50": round(float(np.median(ms)), 1),
                                           "p95": round(float(np.percentile(ms, 95)), 1)}
    for name in cand_names:
        diff = [r for r in executed if not _same(r["profiles"][ref_name], r["profiles"][name])]
        ref_s = sum(r["profiles"][ref_name]["success"] for r in executed)
        new_s = sum(r["profiles"][name]["success"] for r in executed)
        summary["candidates"][name] = {
            "agree": len(executed) - len(diff),
            "agreement": round((len(executed) - len(diff)) / max(1, len(executed)), 4),
            "agreement_all_episodes": round((len(rows) - len(diff)) / max(1, len(rows)), 4),
            "successes_reference": int(ref_s), "successes_candidate": int(new_s),
            "differ": [{"key": r["key"], "reference": r["profiles"][ref_name], "candidate": r["profiles"][name]}
                       for r in diff]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"{len(rows)} episodes ({len(executed)} executed), sensor {args.sensor}, {wall_s:.0f} s wall, "
          f"{args.workers} workers; determinism: {len(det) - len(summary['determinism_failed'])}/{len(det)} identical")
    for name, ms in summary["execute_ms"].items():
        print(f"  execute {name}: p50 {ms['p50']:.0f} ms, p95 {ms['p95']:.0f} ms")
    for name, c in summary["candidates"].items():
        print(f"  {name} vs {ref_name}: same outcome in {c['agree']}/{len(executed)} executed episodes "
              f"({100 * c['agreement']:.1f} %), successes {c['successes_reference']} -> {c['successes_candidate']}")
        for d in c["differ"]:
            a, b = d["reference"], d["candidate"]
            print(f"    {d['key']}: {a['failure'] or 'success'} (rise {a['rise_m']}, phase {a['phase']}, "
                  f"fingers {a['fingers']}) -> {b['failure'] or 'success'} (rise {b['rise_m']}, phase {b['phase']}, "
                  f"fingers {b['fingers']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
