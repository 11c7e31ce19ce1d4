"""Reasoner interface: instruction (+ image, + candidate labels) -> Affordance."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from ..types import Affordance


@runtime_checkable
class Reasoner(Protocol):
    name: str

    def reason(self, instruction: str, rgb: np.ndarray | None = None,
               candidates: Sequence[str] | None = None) -> Affordance:
        """Work out the task, the object among ``candidates`` (category labels in
        view, when known) and the part to hold. Raises InputError for an empty
        instruction, ReasonerError when no valid answer can be produced."""
        ...
