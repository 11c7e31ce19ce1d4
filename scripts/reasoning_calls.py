"""Which benchmark episodes a change of the knowledge reasoner touches.

Every episode record of ``affordgrasp bench`` keeps the reasoner's inputs (``instruction``,
``candidates``) and its answer (``chosen_object``, ``chosen_part``). This script asks the current
``knowledge`` reasoner every distinct call again (each once) and lists the calls whose answer
changed, and the episodes that made them::

    python scripts/reasoning_calls.py bench_results/*/episodes.jsonl
    python scripts/reasoning_calls.py bench_results/clean/episodes.jsonl --drop-changed runs/clean_kept.jsonl

``--drop-changed OUT`` (one input file) writes the records whose call did not change, so that
``affordgrasp bench ... --resume --out DIR`` with ``DIR/episodes.jsonl`` = OUT runs again exactly the
episodes whose reasoning changed (use the run's original options, in its ``summary.json`` meta).
Only records whose ``backends.reasoner`` is ``knowledge`` are asked; exit code 1 when a call changed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path


def _call(rec: dict) -> tuple[str, tuple[str, ...]] | None:
    if (rec.get("backends") or {}).get("reasoner") != "knowledge" or not rec.get("instruction"):
        return None
    if rec.get("chosen_object") is None or rec.get("candidates") is None:
        return None
    return rec["instruction"], tuple(rec["candidates"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("episodes", nargs="+", type=Path, help="episodes.jsonl files of benchmark runs")
    ap.add_argument("--drop-changed", type=Path, metavar="OUT",
                    help="write the records of the one input file whose call did not change")
    args = ap.parse_args(argv)
    if args.drop_changed and len(args.episodes) != 1:
        ap.error("--drop-changed takes one episodes file")
    from affordgrasp.bench.runner import read_episodes
    from affordgrasp.reasoning.knowledge import KnowledgeReasoner

    files = {p: read_episodes(p) for p in args.episodes}
    recorded: dict[tuple, set[tuple[str, str]]] = defaultdict(set)
    for recs in files.values():
        for r in recs:
            c = _call(r)
            if c is not None:
                recorded[c].add((r["chosen_object"], r["chosen_part"]))
    reasoner = KnowledgeReasoner()
    changed = {}
    for (instruction, cands), before in sorted(recorded.items()):
        aff = reasoner.reason(instruction, candidates=list(cands))
        now = (aff.object, aff.part)
        if before != {now}:
            changed[(instruction, cands)] = (sorted(before), now)
    print(f"{len(recorded)} distinct reasoning calls, {len(changed)} changed")
    for (instruction, cands), (before, now) in changed.items():
        print(f"  {instruction!r} among {list(cands)}: {before} -> {now}")
    for path, recs in files.items():
        hit = [r for r in recs if _call(r) in changed]
        print(f"{path}: {len(hit)} of {len(recs)} episodes make a changed call")
        for r in hit:
            print(f"    {r.get('method')} {r.get('setting')} {r.get('object')} seed {r.get('seed')}")
        if args.drop_changed:
            kept = [r for r in recs if _call(r) not in changed]
            args.drop_changed.parent.mkdir(parents=True, exist_ok=True)
            args.drop_changed.write_text("".join(json.dumps(r) + "\n" for r in kept), encoding="utf-8")
            print(f"wrote {len(kept)} records to {args.drop_changed}")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
