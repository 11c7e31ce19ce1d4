"""The third held-out instruction set (data/instructions_heldout3.jsonl), for the final measurement
of the knowledge reasoner (issue 14).

The set was written blind on 2026-12-15: without running the reasoner on it and without reading the
reasoner's code or its knowledge files (knowledge_base.json, part_knowledge.json). Only the format
and the wording of the older sets (instructions.jsonl, instructions_heldout.jsonl,
instructions_heldout2.jsonl) were read, so that no line repeats one of theirs. Half of the lines ask
for one of the benchmark's 13 categories, half for an everyday object outside them, most among
distractors on the same topic. These tests check the form of the set only; they hold no accuracy
figure. The set is read with json here, not with the reasoner's loaders."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / "src" / "affordgrasp" / "data"
HELDOUT3 = DATA / "instructions_heldout3.jsonl"
OLDER = ("instructions.jsonl", "instructions_heldout.jsonl", "instructions_heldout2.jsonl")
# the benchmark's 13 categories
CATEGORIES = {
    c.strip()
    for c in "cup, mug, spoon, hammer, bowl, screwdriver, scissors, wine glass, knife, spatula, "
    "kettle, pan, bottle".split(",")
}
KEYS = {"id", "instruction", "target", "objects", "answers"}


def _read(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return _read(HELDOUT3)


@pytest.fixture(scope="module")
def older() -> list[dict]:
    return [r for name in OLDER for r in _read(DATA / name)]


def test_heldout3_is_well_formed(rows):
    assert len(rows) >= 120
    for r in rows:
        assert set(r) == KEYS, r
        assert r["instruction"].strip() and r["id"].startswith("h3-"), r
        objects = r["objects"]
        assert 3 <= len(objects) <= 6 and len(set(objects)) == len(objects), r
        assert r["target"] in objects, r
        assert r["answers"] and all(set(a) == {"object", "part"} for a in r["answers"]), r
        assert all(a["object"] in objects and a["part"].strip() for a in r["answers"]), r
        assert r["target"] in {a["object"] for a in r["answers"]}, r
    ids = [r["id"] for r in rows]
    assert len(set(ids)) == len(ids)
    # the target is not always at the same place in the view
    assert len({r["objects"].index(r["target"]) for r in rows}) >= 3


def test_heldout3_mix_of_targets(rows):
    known = [r for r in rows if r["target"] in CATEGORIES]
    unknown = [r for r in rows if r["target"] not in CATEGORIES]
    assert len(known) >= 60 and {r["target"] for r in known} == CATEGORIES
    assert len(unknown) >= 60 and len({r["target"] for r in unknown}) >= 50
    # most lines do not name what they ask for
    naming = [r for r in rows if " ".join(_words(r["target"])) in " ".join(_words(r["instruction"]))]
    assert len(naming) <= 0.2 * len(rows), [r["instruction"] for r in naming]


def test_heldout3_parts_follow_the_older_sets(rows, older):
    """For the 13 categories the answers use the part names the older sets use."""
    seen: dict[str, set[str]] = {}
    for r in older:
        seen.setdefault(r["target"], set()).update(a["part"] for a in r["answers"])
    for r in rows:
        if r["target"] in CATEGORIES:
            assert {a["part"] for a in r["answers"]} <= seen[r["target"]], r


def test_heldout3_shares_no_line_with_the_older_sets(rows, older):
    norm = lambda t: " ".join(_words(t))  # noqa: E731 - case and punctuation do not make a line new
    old_text = {norm(r["instruction"]) for r in older}
    assert not [r["instruction"] for r in rows if norm(r["instruction"]) in old_text]
    assert not [t for t, n in Counter(norm(r["instruction"]) for r in rows).items() if n > 1]
    assert not {r["id"] for r in older} & {r["id"] for r in rows}


def test_heldout3_has_no_close_paraphrase_of_an_older_line(rows, older):
    """No line shares most of its words with an older line (word-set overlap below 0.6)."""
    old_sets = [set(_words(r["instruction"])) for r in older]
    close = []
    for r in rows:
        new = set(_words(r["instruction"]))
        overlap = max(len(new & o) / len(new | o) for o in old_sets)
        if overlap >= 0.6:
            close.append((round(overlap, 2), r["instruction"]))
    assert not close, close
