"""``affordgrasp backends``: every backend of every stage, with its options, defaults and meaning."""

from __future__ import annotations

import json
import textwrap

HELP = "list the backends of each stage and every option they take (set them with --set STAGE.KEY=VALUE)"
DESCRIPTION = ("List the backends of each stage (reasoner, grounder, grasp, selector) and the pipeline's own "
               "options, each option with its default and meaning. `plan` and `bench` take any of them as "
               "--set STAGE.KEY=VALUE (values are JSON), e.g. --set grasp.friction_mu=0.5.")


def add_arguments(p) -> None:
    p.add_argument("stage", nargs="?", default=None,
                   help="only this stage: reasoner, grounder, grasp, selector or pipeline")
    p.add_argument("name", nargs="?", default=None, help="only this backend of the stage")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of text")


def _listing(stage: str | None, name: str | None) -> dict:
    from .. import registry
    from ..errors import InputError
    from ..options import STAGES, backend_options

    if stage is not None and stage not in STAGES:
        raise InputError(f"unknown stage {stage!r}; choose one of: {', '.join(STAGES)}")
    doc: dict = {}
    for st in [stage] if stage else list(STAGES):
        names = ["pipeline"] if st == "pipeline" else registry.names(st)
        if name is not None:
            if name not in names:
                raise InputError(f"unknown {st} backend {name!r}; choose one of: {', '.join(names)}")
            names = [name]
        doc[st] = {n: [o.to_dict() for o in backend_options(st, n).values()] for n in names}
    return doc


def run(args) -> int:
    doc = _listing(args.stage, args.name)
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    for stage, backends in doc.items():
        for name, opts in backends.items():
            title = stage if stage == "pipeline" else f"{stage} {name}"
            print(title + ("" if opts else ": no options"))
            for o in opts:
                default = "(required)" if o["required"] else json.dumps(o["default"])
                print(f"  --set {stage}.{o['name']}={default}")
                if o["doc"]:
                    print(textwrap.fill(o["doc"], width=100, initial_indent="      ", subsequent_indent="      "))
        print()
    return 0
