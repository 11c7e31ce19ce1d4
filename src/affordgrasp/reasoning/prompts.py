"""Prompt and response schema of the VLM reasoner (the paper's three reasoning steps)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

SCHEMA_NAME = "affordance_reasoning"

SYSTEM_PROMPT = """You are the reasoning module of a robot that grasps household objects for people.
You receive a user's instruction, which is often implicit (it states a need, not an object),
and an image of the scene in front of the robot. Reason in three steps:
1. Task analysis: work out the task the user wants to accomplish from the instruction.
2. Object: find the object in the image that is most relevant to that task{candidates_rule}.
3. Parts and affordances: decompose that object into its parts, give each part's affordance
   (what it is for), and choose the one part the robot should grasp so that the user can
   then do the task (for example the handle of a mug, the rings of scissors, the stem of a
   wine glass). If the instruction names a part to hold, choose that part.
Answer with one JSON object only, no other text, with these fields:
  task: the task in a few words;
  object: the chosen object's name{object_rule};
  parts: a list of {{"name": ..., "affordance": ...}} for the object's parts;
  part: the name of the part to grasp (one of the parts);
  affordance: what grasping that part affords;
  reasoning: one or two sentences explaining the choice."""

USER_TEMPLATE = "Instruction: {instruction}"


def response_schema() -> dict[str, Any]:
    """JSON schema of the reply (strict mode: every field required, no additional properties)."""
    part = {
        "type": "object",
        "properties": {"name": {"type": "string"}, "affordance": {"type": "string"}},
        "required": ["name", "affordance"],
        "additionalProperties": False,
    }
    return {
        "type": "object",
        "properties": {
            "task": {"type": "string"},
            "object": {"type": "string"},
            "parts": {"type": "array", "items": part},
            "part": {"type": "string"},
            "affordance": {"type": "string"},
            "reasoning": {"type": "string"},
        },
        "required": ["task", "object", "parts", "part", "affordance", "reasoning"],
        "additionalProperties": False,
    }


def response_format() -> dict[str, Any]:
    """The ``response_format`` argument of a chat-completions request (strict json_schema)."""
    return {"type": "json_schema", "json_schema": {"name": SCHEMA_NAME, "strict": True, "schema": response_schema()}}


def system_prompt(candidates: Sequence[str] | None) -> str:
    if candidates:
        rule = " among the candidate objects listed by the user"
        obj = ", spelled exactly as one of the candidate objects"
    else:
        rule, obj = "", ""
    return SYSTEM_PROMPT.format(candidates_rule=rule, object_rule=obj)


def user_text(instruction: str, candidates: Sequence[str] | None, has_image: bool) -> str:
    lines = [USER_TEMPLATE.format(instruction=instruction)]
    if candidates:
        lines.append("Candidate objects in view: " + ", ".join(candidates))
    if not has_image:
        lines.append("(No image is available; reason from the instruction"
                     + (" and the candidate objects.)" if candidates else ".)"))
    return "\n".join(lines)
