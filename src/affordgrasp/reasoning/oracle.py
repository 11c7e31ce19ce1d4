"""Oracle reasoner for simulation ablations: returns the episode's true target and task part."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..types import Affordance


class OracleReasoner:
    """Returns the ground truth it was constructed with (simulation only, for ablations that
    take the reasoner out of the comparison).

    Args:
        object: the target's category (as the simulator names it, e.g. "wine glass").
        part: the task part to hold (e.g. "stem").
        affordance: optional affordance text (default "grasp the <part> for the task").
    """

    name = "oracle"

    def __init__(self, object: str, part: str, affordance: str | None = None):
        if not isinstance(object, str) or not object.strip():
            raise InputError("oracle reasoner: 'object' (the target category) must be a non-empty string")
        if not isinstance(part, str) or not part.strip():
            raise InputError("oracle reasoner: 'part' (the task part) must be a non-empty string")
        self.object = object.strip()
        self.part = part.strip()
        self.affordance = affordance or f"grasp the {self.part} for the task"

    def reason(self, instruction: str, rgb: np.ndarray | None = None,
               candidates: Sequence[str] | None = None) -> Affordance:
        """The constructed target and part; ``rgb`` and ``candidates`` are ignored."""
        if not isinstance(instruction, str) or not instruction.strip():
            raise InputError("the instruction is empty")
        return Affordance(task=instruction.strip(), object=self.object, part=self.part,
                          affordance=self.affordance, reasoning="oracle: ground truth from the simulator")
