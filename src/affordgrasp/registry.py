"""Backends registered by name, imported lazily.

Each stage kind maps a backend name to "module:attribute" so that optional
extras are only imported when that backend is asked for. A backend's
attribute is a class whose constructor takes keyword configuration.
"""

from __future__ import annotations

import importlib
from typing import Any

from .errors import ConfigError

BACKENDS: dict[str, dict[str, str]] = {
    "reasoner": {
        "knowledge": "affordgrasp.reasoning.knowledge:KnowledgeReasoner",
        "openai": "affordgrasp.reasoning.openai_vlm:OpenAIReasoner",
        "oracle": "affordgrasp.reasoning.oracle:OracleReasoner",
    },
    "grounder": {
        "oracle": "affordgrasp.grounding.oracle:OracleGrounder",
        "mask": "affordgrasp.grounding.mask:MaskGrounder",
        "transformers": "affordgrasp.grounding.hf:TransformersGrounder",
        "learned": "affordgrasp.grounding.learned:LearnedGrounder",
    },
    "grasp": {
        "antipodal": "affordgrasp.grasping.antipodal:AntipodalGenerator",
        "contact_graspnet": "affordgrasp.grasping.contact_graspnet:ContactGraspNetGenerator",
    },
    "selector": {
        "paper": "affordgrasp.grasping.selection:PaperSelector",
        "top_score": "affordgrasp.grasping.selection:TopScoreSelector",
        "grid": "affordgrasp.grasping.selection:GridSelector",
        "ours": "affordgrasp.grasping.selection:PartContactSelector",
    },
}


def names(kind: str) -> list[str]:
    return sorted(BACKENDS[kind])


def resolve(kind: str, name: str):
    """The backend class for ``name`` of stage ``kind``."""
    if kind not in BACKENDS:
        raise ConfigError(f"unknown stage kind {kind!r}")
    table = BACKENDS[kind]
    if name not in table:
        raise ConfigError(f"unknown {kind} backend {name!r}; choose one of: {', '.join(sorted(table))}")
    module, attr = table[name].split(":")
    mod = importlib.import_module(module)
    return getattr(mod, attr)


def create(kind: str, name: str, **config: Any):
    """Instantiate backend ``name`` of stage ``kind`` with keyword config."""
    cls = resolve(kind, name)
    try:
        return cls(**config)
    except TypeError as e:
        raise ConfigError(f"{kind} backend {name!r}: bad configuration ({e})") from None
