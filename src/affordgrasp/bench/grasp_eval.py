"""Oracle grasp evaluation: the grasp half of the pipeline alone, in simulation.

    python -m affordgrasp.bench.grasp_eval --selector paper \
        --objects cup,spoon,hammer,bowl,screwdriver,scissors,"wine glass" --seeds 20 --setting single

Per episode: build the seeded scene, render once, take the TRUE target's
task-part mask (oracle grounding, no reasoning), generate grasps on the part
cloud (the whole scene cloud for collisions), select, transform to the world
with ``observation.T_world_camera``, execute on the simulated Panda and judge
by physics (docs/PROTOCOL.md). Prints the per-category success table and the
failure reasons; ``--jsonl FILE`` also writes one line per episode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter, defaultdict

import numpy as np

DEFAULT_OBJECTS = "cup,spoon,hammer,bowl,screwdriver,scissors,wine glass"


def run_episode(setting: str, category: str, seed: int, selector: str = "paper", grasp: str = "antipodal",
                generator_config: dict | None = None) -> dict:
    """One oracle episode; returns a JSON-able record (success, failure, timings_ms, grasp)."""
    from .. import registry
    from ..grasping.base import GraspContext
    from ..sim.execution import execute_grasp, make_reachable
    from ..sim.scenes import make_scene
    from ..types import Grounding

    rec: dict = {"setting": setting, "object": category, "seed": int(seed), "selector": selector,
                 "generator": grasp, "success": False, "failure": None, "timings_ms": {}}
    t0 = time.perf_counter()
    scene = make_scene(setting, category, seed)
    try:
        rec["timings_ms"]["scene"] = round(1e3 * (time.perf_counter() - t0), 1)
        t0 = time.perf_counter()
        render = scene.render()
        rec["timings_ms"]["render"] = round(1e3 * (time.perf_counter() - t0), 1)
        obs = render.observation
        tgt = scene.target
        part_mask = render.part_masks.get((tgt.instance_id, tgt.task_part))
        obj_mask = render.instance_mask == tgt.instance_id
        if part_mask is None or not part_mask.any():
            rec["failure"] = "no_grasp"
            rec["error"] = "task part not visible"
            return rec
        T_wc = obs.T_world_camera

        reachable = make_reachable(scene, T_wc, observation=obs)

        ctx = GraspContext(points_cam=obs.points_cam(part_mask), scene_points_cam=obs.points_cam(),
                           T_world_camera=T_wc, object_points_cam=obs.points_cam(obj_mask),
                           extra={"reachable": reachable})
        grounding = Grounding(Grounding.box_from_mask(obj_mask), obj_mask, part_mask,
                              object_label=tgt.category, part_label=tgt.task_part)
        gen = registry.create("grasp", grasp, **(generator_config or {}))
        sel = registry.create("selector", selector)
        t0 = time.perf_counter()
        grasps = gen.propose(ctx)
        rec["timings_ms"]["propose"] = round(1e3 * (time.perf_counter() - t0), 1)
        t0 = time.perf_counter()
        ranked = sel.select(grasps, grounding, obs, ctx)
        rec["timings_ms"]["select"] = round(1e3 * (time.perf_counter() - t0), 1)
        rec["n_grasps"] = len(grasps)
        if len(ranked) == 0:
            rec["failure"] = "no_grasp"
            rec["error"] = ranked.info.get("reason") or grasps.info.get("reason", "")
            return rec
        T_world_grasp = T_wc @ ranked.poses[0]
        rec["grasp"] = {"T_world_grasp": np.round(T_world_grasp, 5).tolist(), "width_m": float(ranked.width_m[0]),
                        "score": float(ranked.score[0])}
        t0 = time.perf_counter()
        out = execute_grasp(scene, T_world_grasp, float(ranked.width_m[0]))
        rec["timings_ms"]["execute"] = round(1e3 * (time.perf_counter() - t0), 1)
        rec.update(success=bool(out.success), lifted=bool(out.lifted), on_part=bool(out.on_part),
                   both_fingers=bool(out.both_fingers_contact), failure=None if out.success else out.failure)
        rec["details"] = {k: v for k, v in out.details.items() if k in (
            "phase", "target_rise_m", "closed_width_m", "approach_error_m", "moved_m", "held_object",
            "finger_target_links", "touched", "blocked")}
        return rec
    finally:
        scene.close()


def _work(args):
    setting, cat, seed, selector, grasp = args
    try:
        return run_episode(setting, cat, seed, selector, grasp)
    except Exception as e:  # noqa: BLE001 - keep the benchmark going; the error is reported
        return {"setting": setting, "object": cat, "seed": seed, "selector": selector, "success": False,
                "failure": "error", "error": f"{type(e).__name__}: {e}"}


def table(records: list[dict]) -> str:
    """Per-category success rate and failure reasons, as a Markdown table."""
    by = defaultdict(list)
    for r in records:
        by[r["object"]].append(r)
    lines = ["| object | n | success | failures |", "|---|---|---|---|"]
    rates = []
    for cat, rs in by.items():
        s = sum(r["success"] for r in rs) / len(rs)
        rates.append(s)
        fails = Counter(r["failure"] for r in rs if not r["success"])
        lines.append(f"| {cat} | {len(rs)} | {s:.2f} | {', '.join(f'{k} {v}' for k, v in fails.most_common())} |")
    allf = Counter(r["failure"] for r in records if not r["success"])
    lines.append(f"| **average** | {len(records)} | {np.mean(rates) if rates else 0:.2f} | "
                 f"{', '.join(f'{k} {v}' for k, v in allf.most_common())} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m affordgrasp.bench.grasp_eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--selector", default="paper", help="selector backend (paper, top_score, grid, ours)")
    ap.add_argument("--grasp", default="antipodal", help="grasp generator backend")
    ap.add_argument("--objects", default=DEFAULT_OBJECTS, help="comma-separated target categories")
    ap.add_argument("--seeds", type=int, default=20, help="episodes (seeds) per category")
    ap.add_argument("--seed-offset", type=int, default=0, help="first seed")
    ap.add_argument("--setting", default="single", choices=["single", "clutter"])
    ap.add_argument("--workers", type=int, default=1, help="parallel processes")
    ap.add_argument("--jsonl", default=None, help="write one JSON line per episode here")
    args = ap.parse_args(argv)
    cats = [c.strip() for c in args.objects.split(",") if c.strip()]
    jobs = [(args.setting, c, args.seed_offset + s, args.selector, args.grasp) for c in cats for s in range(args.seeds)]
    t0 = time.perf_counter()
    if args.workers > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(args.workers) as pool:
            records = pool.map(_work, jobs, chunksize=1)
    else:
        records = [_work(j) for j in jobs]
    if args.jsonl:
        with open(args.jsonl, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in records)
    print(f"oracle grounding, grasp={args.grasp}, selector={args.selector}, setting={args.setting}, "
          f"{args.seeds} seeds per object ({time.perf_counter() - t0:.0f} s)")
    print(table(records))
    errs = [r for r in records if r.get("failure") == "error"]
    if errs:
        print(f"{len(errs)} episode(s) raised, first: {errs[0]['object']} seed {errs[0]['seed']}: {errs[0]['error']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
