"""The AffordGrasp paper's reported simulation results (its Tables I-III; docs/PROTOCOL.md section 9), as data.

These numbers are printed beside measured ones in every report, always in rows labelled
"reported in the paper", never mixed with what a run measured.
"""

from __future__ import annotations

from .spec import PAPER_OBJECTS

_COLS = PAPER_OBJECTS  # cup, spoon, hammer, bowl, screwdriver, scissors, wine glass


def _row(values: tuple[float, ...]) -> dict[str, float]:
    assert len(values) == len(_COLS)
    return dict(zip(_COLS, values))


#: setting -> our method name -> object -> GSR reported in the paper (simulation, 50 runs each).
REPORTED_GSR: dict[str, dict[str, dict[str, float]]] = {
    "single": {
        "graspnet": _row((0.68, 0.42, 0.60, 0.84, 0.84, 0.14, 0.44)),
        "thinkgrasp": _row((0.70, 0.92, 0.86, 0.90, 0.94, 0.48, 0.46)),
        "affordgrasp": _row((0.92, 0.98, 0.88, 0.88, 1.00, 0.62, 0.66)),
    },
    "clutter": {
        "thinkgrasp": _row((0.70, 0.88, 0.76, 0.96, 0.16, 0.30, 0.00)),
        "affordgrasp": _row((0.84, 0.92, 0.90, 0.94, 0.76, 0.50, 0.52)),
    },
}

#: setting -> method -> the "avg" column as printed in the paper (over its 7 objects).
REPORTED_AVG: dict[str, dict[str, float]] = {
    "single": {"graspnet": 0.57, "thinkgrasp": 0.75, "affordgrasp": 0.85},
    "clutter": {"thinkgrasp": 0.54, "affordgrasp": 0.77},
}

#: Real-world average GSR (8 objects, 10 trials each), for the record; not simulated here.
REPORTED_REAL_WORLD_AVG: dict[str, float] = {"RAM": 0.14, "AnyGrasp": 0.61, "ThinkGrasp": 0.73,
                                             "AffordGrasp": 0.83}

#: Our method name -> the paper's name for the row it plays.
PAPER_NAMES: dict[str, str] = {"graspnet": "GraspNet", "thinkgrasp": "ThinkGrasp", "affordgrasp": "AffordGrasp"}

RUNS_PER_CELL = 50


def reported(setting: str, method: str) -> dict[str, float] | None:
    """Per-object GSR the paper reports for ``method`` in ``setting``, or None."""
    return REPORTED_GSR.get(setting, {}).get(method)
