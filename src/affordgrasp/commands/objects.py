"""``affordgrasp objects``: the object categories, their parts and task parts."""

from __future__ import annotations

import json

HELP = "list the object categories, their parts (links) and the part to grasp for each task"
DESCRIPTION = ("List the 13 procedural object categories of the simulator with their parts, each part's "
               "affordances, the task part, and the plain clutter distractors.")


def add_arguments(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of a table")


def _import_quietly():
    """Import the object library; pybullet prints its build time on stdout at import (kept off --json)."""
    import os
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            from ..sim import objects
    finally:
        os.dup2(saved, 1)
        os.close(saved)
    return objects


def run(args) -> int:
    lib = _import_quietly()
    CATEGORIES, DISTRACTORS, SIM_CATEGORIES = lib.CATEGORIES, lib.DISTRACTORS, lib.SIM_CATEGORIES

    if args.json:
        doc = {"categories": [dict(c.to_dict(), simulation=c.name in SIM_CATEGORIES) for c in CATEGORIES.values()],
               "distractors": [d.to_dict() for d in DISTRACTORS.values()]}
        print(json.dumps(doc, indent=2))
        return 0
    w = max(len(n) for n in CATEGORIES) + 2
    print(f"{'category':<{w}}{'task part':<12}{'parts':<28}typical task")
    for c in CATEGORIES.values():
        star = "*" if c.name in SIM_CATEGORIES else " "
        print(f"{c.name:<{w}}{c.task_part:<12}{', '.join(c.parts):<28}{', '.join(c.typical_tasks)} {star}")
    print(f"distractors: {', '.join(DISTRACTORS)} (one part: body)")
    print("* = one of the paper's 7 simulation categories")
    return 0
