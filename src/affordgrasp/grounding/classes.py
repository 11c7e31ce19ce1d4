"""The label set of the learned part segmenter: one class per (category, part), the distractors, background.

Class 0 is background (the table and anything that is not an object); then, in the order of
:data:`affordgrasp.sim.objects.CATEGORIES`, one class per part of each target category; then one
class per plain distractor kind (``box``, ``can``, ``ball``, ``block``, a single ``body`` part).
The order is part of a checkpoint: a model stores its class list and refuses another.
"""

from __future__ import annotations

from ..sim.objects import CATEGORIES, DISTRACTORS

BACKGROUND = "background"


def class_table() -> list[tuple[str, str]]:
    """[(category, part), ...] with ``("background", "")`` first."""
    out: list[tuple[str, str]] = [(BACKGROUND, "")]
    for name, spec in CATEGORIES.items():
        out += [(name, part) for part in spec.parts]
    for name, spec in DISTRACTORS.items():
        out += [(name, part) for part in spec.parts]
    return out


CLASSES: list[tuple[str, str]] = class_table()
#: Object categories in class order (targets, then distractors); background excluded.
OBJECT_CATEGORIES: list[str] = list(dict.fromkeys(c for c, _ in CLASSES[1:]))
CLASS_INDEX: dict[tuple[str, str], int] = {cp: i for i, cp in enumerate(CLASSES)}


def class_names() -> list[str]:
    """Printable names, ``"category/part"`` (``"background"`` for class 0)."""
    return [c if not p else f"{c}/{p}" for c, p in CLASSES]
