"""The seventh held-out instruction set (data/instructions_heldout7.jsonl), a fresh blind measurement
of the knowledge reasoner.

The set was written blind on 2026-12-20: by hand, without running the reasoner on it and without
reading the reasoner's code (affordgrasp.reasoning) or its knowledge files (knowledge_base.json,
part_knowledge.json). Only the format, the part names and the wording of the seven older sets
(instructions.jsonl, instructions_heldout.jsonl, instructions_heldout2.jsonl,
instructions_heldout3.jsonl, instructions_heldout4.jsonl, instructions_heldout5.jsonl,
instructions_heldout6.jsonl) were read, so that no line repeats or closely rewords one of theirs. Half
of the lines ask for one of the benchmark's 13 categories (4 or 5 each), half for an everyday object
outside them (kitchen, bathroom, home, office, crafts, garden, workshop, sport, toys, pets, travel,
car, baby care), mostly ones that none of heldout3, heldout4, heldout5 and heldout6 asks for. Every
line states a need or a situation rather than naming the object, among distractors that are often on
the same topic; one object in view is the sensible choice. These tests check the form of the set
only; they hold no accuracy figure. The set is read with json (tests/instruction_sets.py), not with
the reasoner's loaders."""

from __future__ import annotations

from collections import Counter

import pytest
from instruction_sets import CATEGORIES, KEYS, close_paraphrases, norm, parts_seen, read_set, shared_lines, words

HELDOUT7 = "instructions_heldout7.jsonl"
OLDER = (
    "instructions.jsonl",
    "instructions_heldout.jsonl",
    "instructions_heldout2.jsonl",
    "instructions_heldout3.jsonl",
    "instructions_heldout4.jsonl",
    "instructions_heldout5.jsonl",
    "instructions_heldout6.jsonl",
)


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return read_set(HELDOUT7)


@pytest.fixture(scope="module")
def older() -> list[dict]:
    return [r for name in OLDER for r in read_set(name)]


def test_heldout7_is_well_formed(rows):
    assert len(rows) == 120
    for r in rows:
        assert set(r) == KEYS, r
        assert r["instruction"].strip() and r["id"].startswith("h7-"), r
        objects = r["objects"]
        assert 3 <= len(objects) <= 7 and len(set(objects)) == len(objects), r
        assert r["target"] in objects, r
        assert r["answers"] and all(set(a) == {"object", "part"} for a in r["answers"]), r
        assert all(a["object"] in objects and a["part"].strip() for a in r["answers"]), r
        assert r["target"] in {a["object"] for a in r["answers"]}, r
        parts = [(a["object"], a["part"]) for a in r["answers"]]
        assert len(set(parts)) == len(parts), r
    ids = [r["id"] for r in rows]
    assert len(set(ids)) == len(ids)
    # the target is not always at the same place in the view
    places = Counter(r["objects"].index(r["target"]) for r in rows)
    assert len(places) >= 4 and max(places.values()) <= 0.4 * len(rows), places


def test_heldout7_mix_of_targets(rows):
    known = [r for r in rows if r["target"] in CATEGORIES]
    unknown = [r for r in rows if r["target"] not in CATEGORIES]
    assert len(known) == 60 and len(unknown) == 60
    per_category = Counter(r["target"] for r in known)
    assert set(per_category) == CATEGORIES and set(per_category.values()) <= {4, 5}, per_category
    assert len({r["target"] for r in unknown}) >= 45
    # no line names what it asks for (neither as a word nor inside a longer word)
    naming = [r["instruction"] for r in rows if norm(r["target"]) in norm(r["instruction"])]
    assert not naming, naming


def test_heldout7_asks_mostly_for_objects_heldout3_to_heldout6_do_not(rows):
    h3456_targets = {r["target"] for name in ("instructions_heldout3.jsonl", "instructions_heldout4.jsonl",
                                              "instructions_heldout5.jsonl", "instructions_heldout6.jsonl")
                     for r in read_set(name)}
    unknown = {r["target"] for r in rows if r["target"] not in CATEGORIES}
    assert len(unknown & h3456_targets) < len(unknown) / 3, sorted(unknown & h3456_targets)


def test_heldout7_parts_follow_the_older_sets(rows, older):
    """For the 13 categories the answers use the part names the older sets use for them; for other
    objects, part names the older sets use for objects outside the 13."""
    seen = parts_seen(older)
    other_parts = {p for t, ps in seen.items() if t not in CATEGORIES for p in ps}
    for r in rows:
        parts = {a["part"] for a in r["answers"]}
        assert parts <= (seen[r["target"]] if r["target"] in CATEGORIES else other_parts), r


def test_heldout7_distractors_are_not_answers(rows):
    """More than one answer only as two names of the same object's grasp, never a second object."""
    for r in rows:
        assert {a["object"] for a in r["answers"]} == {r["target"]}, r


def test_heldout7_shares_no_line_with_the_older_sets(rows, older):
    repeated, twice, ids = shared_lines(rows, older)
    assert not repeated
    assert not twice
    assert not ids


def test_heldout7_has_no_close_paraphrase_of_an_older_line(rows, older):
    """No line shares most of its words with an older line (word-set overlap below 0.5)."""
    close = close_paraphrases(rows, older, 0.5)
    assert not close, close


def test_heldout7_lines_differ_from_each_other(rows):
    """Within the set, too, no two lines share most of their words."""
    sets = [set(words(r["instruction"])) for r in rows]
    close = [
        (rows[i]["instruction"], rows[j]["instruction"])
        for i in range(len(sets))
        for j in range(i + 1, len(sets))
        if len(sets[i] & sets[j]) / len(sets[i] | sets[j]) >= 0.5
    ]
    assert not close, close
