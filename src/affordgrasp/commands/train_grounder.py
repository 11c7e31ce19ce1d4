"""``affordgrasp train-grounder``: render simulator scenes and train the learned part segmenter."""

from __future__ import annotations

HELP = "train the learned part segmenter (grounder 'learned') on rendered simulator scenes -> DIR/model.pt"
DESCRIPTION = (
    "Render --scenes seeded training scenes (seeds from 1,000,000 up: never a benchmark seed; single and clutter "
    "alternate, the 13 categories cycle; camera pose, light, table colour and the depth-sensor profile vary per "
    "scene) and --val-scenes held-out scenes (seeds from 5,000,000), cache them in --data, then train with a "
    "progress bar. After every epoch DIR/last.pt (training state, for --resume), DIR/model.pt (the grounder "
    "checkpoint: use it with the learned grounder's 'weights' option or copy it to "
    "affordgrasp/data/grounder/segmenter.pt) and DIR/training.json (loss and held-out pixel scores per epoch) "
    "are written. See docs/GROUNDER.md."
)


def add_arguments(parser) -> None:
    parser.add_argument("--scenes", type=int, required=True, help="training scenes to render (or reuse)")
    parser.add_argument("--out", required=True, help="output directory (model.pt, last.pt, training.json)")
    parser.add_argument("--data", default=None, help="scene cache directory (default: OUT/data)")
    parser.add_argument("--val-scenes", type=int, default=100, help="held-out scenes scored after every epoch")
    parser.add_argument("--epochs", type=int, default=8, help="passes over the training scenes")
    parser.add_argument("--batch", type=int, default=8, help="crops per step")
    parser.add_argument("--lr", type=float, default=3e-3, help="peak learning rate (one-cycle schedule)")
    parser.add_argument("--width", type=int, default=640, help="rendered frame width (pixels)")
    parser.add_argument("--height", type=int, default=480, help="rendered frame height (pixels)")
    parser.add_argument("--widths", default="8,24,40,64,96",
                        help="the network's channel widths at strides 1, 2, 4, 8 and 16, comma-separated "
                             "(the shipped model's by default)")
    parser.add_argument("--part-edge-weight", type=float, default=1.0,
                        help="loss weight of the pixels where two parts meet (1 = plain weighted cross-entropy)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for training")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    import json
    import sys
    import time
    from pathlib import Path

    from ..errors import InputError
    from ..grounding import train as T

    for name in ("scenes", "epochs", "batch", "threads"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.val_scenes < 0:
        raise InputError(f"--val-scenes must be >= 0, got {args.val_scenes}")
    if not args.lr > 0:
        raise InputError(f"--lr must be > 0, got {args.lr}")
    if not args.part_edge_weight > 0:
        raise InputError(f"--part-edge-weight must be > 0, got {args.part_edge_weight}")
    try:
        widths = tuple(int(w) for w in str(args.widths).split(","))
    except ValueError:
        widths = ()
    if len(widths) != 5 or min(widths) < 1:
        raise InputError(f"--widths must be 5 positive integers, comma-separated, got {args.widths!r}")
    out = Path(args.out)
    data_dir = Path(args.data) if args.data else out / "data"
    progress = not args.no_progress
    t0 = time.perf_counter()
    shards = T.render_dataset(data_dir, args.scenes, T.TRAIN_SEED_MIN, progress, args.width, args.height)
    val = None
    if args.val_scenes:
        val = T.load_shards(T.render_dataset(data_dir, args.val_scenes, T.VAL_SEED_MIN, progress,
                                             args.width, args.height))
    render_s = time.perf_counter() - t0
    data = T.load_shards(shards)
    cfg = T.TrainConfig(epochs=args.epochs, batch=args.batch, lr=args.lr, threads=args.threads, widths=widths,
                        part_edge_weight=args.part_edge_weight)
    meta = {"command": "affordgrasp " + " ".join(sys.argv[1:]) if sys.argv[1:] else "affordgrasp train-grounder",
            "train_seeds": [T.TRAIN_SEED_MIN, T.TRAIN_SEED_MIN + args.scenes - 1],
            "val_seeds": [T.VAL_SEED_MIN, T.VAL_SEED_MIN + args.val_scenes - 1] if args.val_scenes else None,
            "frame": [args.width, args.height], "render_seconds": render_s}
    summary = T.train(data, out, cfg, val=val, resume=args.resume, progress=progress, meta=meta)
    last = summary["history"][-1] if summary["history"] else {}
    print(json.dumps({"model": str(out / "model.pt"), "epochs": len(summary["history"]),
                      "loss": last.get("loss"), "val": last.get("val"),
                      "train_seconds": round(summary["wall_seconds"], 1), "render_seconds": round(render_s, 1)}))
    return 0
