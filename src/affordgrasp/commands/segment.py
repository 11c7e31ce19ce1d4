"""``affordgrasp segment``: class-agnostic tabletop instances and part proposals of one RGB-D frame."""

from __future__ import annotations

from ._common import add_frame_arguments

HELP = "class-agnostic tabletop instances and part proposals (no weights): instances.png, parts/<id>.png"
DESCRIPTION = (
    "Segment what stands on the table in one RGB-D frame without any learned weights: the support plane "
    "(RANSAC, or the camera pose's gravity when camera.json has T_world_camera), height above it and colour "
    "away from the table's, cut at depth steps and colour edges, joined by 3D continuity. Writes "
    "OUT/instances.png (uint16, 0 = none, 1..N largest first), OUT/parts/<id>.png (uint16, one per instance: "
    "bit k set where part proposal k + 1 holds the pixel; proposal 1 is the whole instance), OUT/segments.json "
    "(per instance: pixels, box, height in metres, its proposals' kinds) and OUT/overlay.png (numbered "
    "instances). Depth: .npy in metres or a 16-bit PNG in 1/--depth-scale metres (default 1000: millimetres); "
    "camera.json: width, height, fx, fy, cx, cy in pixels.")



def add_arguments(p) -> None:
    add_frame_arguments(p)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-parts", action="store_true", help="instances only, no part proposals")
    p.add_argument("--max-proposals", type=int, default=12, help="most part proposals per instance (1-16)")


def run(args) -> int:
    import json
    from pathlib import Path

    import numpy as np
    from PIL import Image

    from ..errors import InputError
    from ..io import load_observation
    from ..segmentation.draw import draw_marks
    from ..segmentation.tabletop import MAX_PROPOSALS, segment_tabletop

    if not 1 <= args.max_proposals <= MAX_PROPOSALS:
        raise InputError(f"--max-proposals must be 1-{MAX_PROPOSALS}, got {args.max_proposals}")
    if not args.depth_scale > 0:
        raise InputError(f"--depth-scale must be > 0 units per metre, got {args.depth_scale}")
    obs = load_observation(args.rgb, args.depth, args.camera, args.depth_scale)
    seg = segment_tabletop(obs.rgb, obs.depth_m, obs.intrinsics, obs.T_world_camera,
                           parts=not args.no_parts, max_proposals=args.max_proposals)
    out = Path(args.out)
    try:
        (out / "parts").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create output directory {out}: {e}") from None
    Image.fromarray(seg.instances.astype(np.uint16)).save(out / "instances.png")
    if not args.no_parts:
        for i in seg.ids:
            Image.fromarray(seg.parts_image(i)).save(out / "parts" / f"{i}.png")
    doc = {"instances": seg.describe(), "support": seg.support_source,
           "timings_ms": {k: round(v, 2) for k, v in seg.timings_ms.items()},
           "encoding": {"instances.png": "uint16 instance id per pixel, 0 = none",
                        "parts/<id>.png": "uint16, bit k set where part proposal k + 1 of the instance holds the "
                                          "pixel (proposal 1 = the whole instance; proposals of kind 'attached' "
                                          "are neighbour instances, listed under 'attached', that may be a "
                                          "part of this one and lie outside it)"}}
    if seg.support is not None:
        doc["plane"] = {"normal_camera": [round(float(v), 6) for v in seg.support.normal_cam],
                        "offset_m": round(float(seg.support.offset_m), 6),
                        "residual_std_m": round(float(seg.support.residual_std_m), 6)}
    (out / "segments.json").write_text(json.dumps(doc, indent=1))
    draw_marks(obs.rgb, [(i, seg.mask(i)) for i in seg.ids]).save(out / "overlay.png")
    print(f"{len(seg.ids)} instance(s) in {seg.timings_ms['total']:.0f} ms "
          f"(table from {seg.support_source}); wrote {out / 'instances.png'} and {out / 'parts'}/")
    return 0
