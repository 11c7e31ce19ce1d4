"""Wall time to build + settle + render one clutter scene (a script, not a test; ``affordgrasp perf``
reports scene and render p50 / p95 of whole episodes).

    python scripts/bench_scene.py [--seeds 10] [--object mug] [--width 640 --height 480]

Prints the median over the seeds of the total and of each phase: build (new
World with table, robot and camera, plus the objects' placement), settle
(dropping until at rest) and render (one RGB-D + segmentation frame).
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10, help="number of seeds (0..N-1)")
    ap.add_argument("--object", default="mug", help="target category")
    ap.add_argument("--width", type=int, default=640, help="image width (pixels)")
    ap.add_argument("--height", type=int, default=480, help="image height (pixels)")
    args = ap.parse_args(argv)

    from affordgrasp.sim import scenes
    from affordgrasp.sim.world import WorldConfig

    cfg = WorldConfig(image_width=args.width, image_height=args.height)
    rows = []
    orig_settle = scenes.settle
    timing: dict[str, float] = {}

    def timed_settle(*a, **k):
        t = time.perf_counter()
        try:
            return orig_settle(*a, **k)
        finally:
            timing["settle"] = time.perf_counter() - t

    scenes.settle = timed_settle
    try:
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            scene = scenes.make_scene("clutter", args.object, seed, cfg)
            t1 = time.perf_counter()
            scene.render()
            t2 = time.perf_counter()
            settle_s = timing.get("settle", 0.0)
            rows.append({"total": t2 - t0, "build": t1 - t0 - settle_s, "settle": settle_s, "render": t2 - t1,
                         "objects": len(scene.objects), "steps": scene.steps})
            scene.close()
    finally:
        scenes.settle = orig_settle
    med = {k: statistics.median(r[k] for r in rows) for k in ("total", "build", "settle", "render", "steps")}
    print(f"clutter scene ({args.object}, {args.width}x{args.height}), median over {len(rows)} seeds: "
          f"{med['total']:.3f} s  (build {med['build']:.3f} s, settle {med['settle']:.3f} s "
          f"[{med['steps']:.0f} steps], render {med['render']:.3f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
