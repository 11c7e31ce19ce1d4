"""Grounder interface: image + Affordance -> Grounding (object box, object mask, part mask)."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from ..types import Affordance, Grounding, Observation


@runtime_checkable
class Grounder(Protocol):
    name: str

    def ground(self, observation: Observation, affordance: Affordance,
               context: dict[str, Any] | None = None) -> Grounding:
        """Find ``affordance.object`` and its ``affordance.part`` in the image.

        ``context`` carries backend-specific inputs (the simulator's
        segmentation for ``oracle``; user mask arrays for ``mask``). Raises
        GroundingError when the object is not in view."""
        ...
