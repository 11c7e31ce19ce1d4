"""The benchmark protocol's names, defined once (docs/PROTOCOL.md): the methods compared, the scene
settings and the paper's seven simulation categories, each in report order. No dependencies, so
that every layer (the simulator, the pipeline presets, the benchmark, ``perf``) can import it."""

from __future__ import annotations

#: Methods compared in one run, in report order (docs/PROTOCOL.md section 5); each is a preset of
#: :data:`affordgrasp.pipeline.METHODS`.
METHODS: tuple[str, ...] = ("graspnet", "thinkgrasp", "affordgrasp", "ours")
#: Scene settings, in report order.
SETTINGS: tuple[str, ...] = ("single", "clutter")
#: The paper's seven simulation categories, in the column order of its tables.
PAPER_CATEGORIES: tuple[str, ...] = ("cup", "spoon", "hammer", "bowl", "screwdriver", "scissors", "wine glass")
