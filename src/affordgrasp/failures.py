"""Why an episode or a plan failed: one word each (docs/PROTOCOL.md section 7), as an enum.

:class:`Failure` members are strings (``Failure.SLIPPED == "slipped"``), so records and JSON keep
the plain words. An error raised by a stage carries its word (``AffordGraspError.failure``): the
episode records it without looking at the message.
"""

from __future__ import annotations

from enum import Enum


class Failure(str, Enum):
    """The failure words, in the report's order."""

    #: the reasoner's object is not in view (grounding found no such object), or the target cloud is empty
    NO_OBJECT = "no_object"
    #: the pipeline: the task part has no valid depth in view, or the object has no such part
    #: (recorded as ``no_grasp`` by the benchmark, see :func:`recorded`)
    NO_PART = "no_part"
    #: nothing proposed, nothing collision-free or reachable, or nothing kept by the selector
    NO_GRASP = "no_grasp"
    #: IK fails for the chosen grasp or its pre-grasp at execution time
    UNREACHABLE = "unreachable"
    #: an object moved before closing, the robot pressed on the table, or the approach was blocked
    COLLISION = "collision"
    #: another object lifted or held
    WRONG_OBJECT = "wrong_object"
    #: not lifted, or lifted without both fingers on the target
    SLIPPED = "slipped"
    #: lifted by the target, but not by its task part throughout the hold
    WRONG_PART = "wrong_part"
    #: multi-action: a neighbour moved aside was not put down clear of the workspace
    NOT_PLACED = "not_placed"
    #: the episode ran past its time limit
    TIMEOUT = "timeout"
    #: an exception inside the episode (a bug, or a worker that died twice)
    ERROR = "error"
    #: an episode function returned a failed record without a word
    UNKNOWN = "unknown"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


#: The words in report order.
FAILURE_WORDS: tuple[str, ...] = tuple(f.value for f in Failure)


def recorded(failure: Failure | str | None) -> Failure | None:
    """The word a benchmark record keeps for a plan's failure: ``no_part`` folds into ``no_grasp``
    (so that the tables stay comparable with the runs before the enum), the rest as they are."""
    if failure is None:
        return None
    f = Failure(failure)
    return Failure.NO_GRASP if f is Failure.NO_PART else f


def of_error(error: BaseException) -> Failure:
    """The word of an error raised by a stage: its ``failure`` (``error`` when it has none)."""
    return Failure(getattr(error, "failure", Failure.ERROR))
