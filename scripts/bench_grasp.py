"""Timing of the grasp generators on the same clouds (a script, not a test; ``affordgrasp perf``
measures the same and more).

    python scripts/bench_grasp.py --scenes 10

On the same 640x480 clutter observations (the simulator's) times ``antipodal``
propose + ``paper`` select and ``contact_graspnet`` propose (skipped with a note
when its extra is not installed), and prints p50 / p95 of each and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from affordgrasp.types import Grounding


def _observations(n: int, seed0: int):
    """Yield (observation, part_mask, object_mask, note) for n 640x480 clutter scenes."""
    from affordgrasp.sim.scenes import make_scene

    cats = ["cup", "spoon", "hammer", "bowl", "screwdriver", "scissors", "wine glass"]
    for k in range(n):
        scene = make_scene("clutter", cats[k % len(cats)], seed0 + k)
        try:
            r = scene.render()
            t = scene.target
            part = r.part_masks[(t.instance_id, t.task_part)]
            obj = r.instance_mask == t.instance_id
            yield r.observation, part, obj, "simulated clutter (sim.scenes)"
        finally:
            scene.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python scripts/bench_grasp.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=10, help="number of 640x480 clutter observations")
    ap.add_argument("--seed", type=int, default=0, help="first scene seed")
    ap.add_argument("--no-cgn", action="store_true", help="skip contact_graspnet")
    args = ap.parse_args(argv)

    from affordgrasp import registry
    from affordgrasp.grasping.base import GraspContext

    gen = registry.create("grasp", "antipodal")
    sel = registry.create("selector", "paper")
    cgn, cgn_note = None, ""
    if not args.no_cgn:
        try:
            cgn = registry.create("grasp", "contact_graspnet")
        except Exception as e:  # noqa: BLE001 - missing module or extra: skip with a note
            cgn_note = f"contact_graspnet skipped: {type(e).__name__}: {e}"
    t_ap, t_cgn, n_grasps, notes = [], [], [], set()
    for obs, part, obj, note in _observations(args.scenes, args.seed):
        notes.add(note)
        ctx = GraspContext(points_cam=obs.points_cam(part), scene_points_cam=obs.points_cam(),
                           T_world_camera=obs.T_world_camera, object_points_cam=obs.points_cam(obj))
        grounding = Grounding(Grounding.box_from_mask(obj), obj, part)
        t0 = time.perf_counter()
        g = gen.propose(ctx)
        chosen = sel.select(g, grounding, obs, ctx)
        t_ap.append(1000 * (time.perf_counter() - t0))
        n_grasps.append(len(chosen))
        if cgn is not None:
            t0 = time.perf_counter()
            try:
                cgn.propose(ctx)
                t_cgn.append(1000 * (time.perf_counter() - t0))
            except Exception as e:  # noqa: BLE001 - report and go on without it
                cgn_note = f"contact_graspnet failed: {type(e).__name__}: {e}"
                cgn = None
    print(f"observations: {len(t_ap)} x 640x480 ({', '.join(sorted(notes))})")
    print(f"antipodal propose+select: p50 {np.median(t_ap):.1f} ms, p95 {np.percentile(t_ap, 95):.1f} ms, "
          f"grasps per scene p50 {int(np.median(n_grasps))}")
    if t_cgn:
        print(f"contact_graspnet propose: p50 {np.median(t_cgn):.1f} ms, p95 {np.percentile(t_cgn, 95):.1f} ms")
        print(f"ratio contact_graspnet / antipodal (p50): {np.median(t_cgn) / np.median(t_ap):.1f}x")
    if cgn_note:
        print(cgn_note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
