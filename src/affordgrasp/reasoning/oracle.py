"""Oracle reasoner for simulation ablations: returns the episode's true target and task part."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..registry import configure
from ..types import Affordance


@dataclass(frozen=True)
class OracleReasonerConfig:
    """Options of :class:`OracleReasoner` (``object`` and ``part`` are required)."""

    #: the target's category, as the simulator names it (e.g. "wine glass"; required)
    object: str
    #: the task part to hold (e.g. "stem"; required)
    part: str
    #: affordance text of the answer (default None: "grasp the <part> for the task")
    affordance: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.object, str) or not self.object.strip():
            raise InputError("oracle reasoner: 'object' (the target category) must be a non-empty string")
        if not isinstance(self.part, str) or not self.part.strip():
            raise InputError("oracle reasoner: 'part' (the task part) must be a non-empty string")


class OracleReasoner:
    """Returns the ground truth it was constructed with (simulation only, for ablations that
    take the reasoner out of the comparison). Options: :class:`OracleReasonerConfig` (as keywords,
    or ``config=``).
    """

    name = "oracle"
    config_class = OracleReasonerConfig

    def __init__(self, config: OracleReasonerConfig | None = None, **options: Any):
        self.config = cfg = configure(self, config, options)
        self.object = cfg.object.strip()
        self.part = cfg.part.strip()
        self.affordance = cfg.affordance or f"grasp the {self.part} for the task"

    def reason(self, instruction: str, rgb: np.ndarray | None = None,
               candidates: Sequence[str] | None = None) -> Affordance:
        """The constructed target and part; ``rgb`` and ``candidates`` are ignored."""
        if not isinstance(instruction, str) or not instruction.strip():
            raise InputError("the instruction is empty")
        return Affordance(task=instruction.strip(), object=self.object, part=self.part,
                          affordance=self.affordance, reasoning="oracle: ground truth from the simulator")
