"""Failure words: one enum, carried by the errors, recorded as plain words."""

from __future__ import annotations

import json

import numpy as np
import pytest

from affordgrasp.errors import ConfigError, GraspError, GroundingError, InputError, PartGroundingError, ReasonerError
from affordgrasp.failures import FAILURE_WORDS, Failure, of_error, recorded


def test_failures_are_their_words_in_json_and_text():
    assert Failure.SLIPPED == "slipped" and f"{Failure.WRONG_PART}" == "wrong_part" and str(Failure.ERROR) == "error"
    assert json.loads(json.dumps({"failure": Failure.NO_GRASP})) == {"failure": "no_grasp"}
    assert len(set(FAILURE_WORDS)) == len(FAILURE_WORDS) and "no_part" in FAILURE_WORDS


def test_errors_carry_their_failure_word():
    assert of_error(GroundingError("object 'mug' is not in view")) is Failure.NO_OBJECT
    assert of_error(PartGroundingError("object 'mug' has no part 'spout'")) is Failure.NO_PART
    assert of_error(GraspError("no grasp was found")) is Failure.NO_GRASP
    # the message does not decide: an input error that mentions an object is still an error
    assert of_error(InputError("the object mask is empty")) is Failure.ERROR
    assert of_error(ReasonerError("malformed reply")) is Failure.ERROR
    assert of_error(ConfigError("bad")) is Failure.ERROR
    assert of_error(ValueError("anything")) is Failure.ERROR


def test_the_benchmark_records_no_part_as_no_grasp():
    assert recorded(Failure.NO_PART) is Failure.NO_GRASP
    assert recorded("no_object") is Failure.NO_OBJECT and recorded(None) is None
    with pytest.raises(ValueError):
        recorded("melted")


def test_oracle_grounder_raises_the_part_error_for_a_part_the_object_lacks():
    from affordgrasp.grounding.oracle import OracleGrounder
    from affordgrasp.types import Affordance, CameraIntrinsics, Observation

    H, W = 8, 8
    inst = np.zeros((H, W), np.int32)
    inst[2:6, 2:6] = 1
    part = np.zeros((H, W), bool)
    part[2:4, 2:6] = True
    obs = Observation(np.zeros((H, W, 3), np.uint8), np.full((H, W), 0.5, np.float32),
                      CameraIntrinsics(W, H, 10.0, 10.0, 4.0, 4.0))
    ctx = {"instance_mask": inst, "part_masks": {(1, "handle"): part}, "labels": {1: "mug"}, "target_instance": 1}
    with pytest.raises(PartGroundingError, match="has no part .spout."):
        OracleGrounder().ground(obs, Affordance(task="drink", object="mug", part="spout", affordance="pour"), ctx)
    with pytest.raises(GroundingError, match="not in view") as e:
        OracleGrounder().ground(obs, Affordance(task="drink", object="hammer", part="handle", affordance="hold"), ctx)
    assert of_error(e.value) is Failure.NO_OBJECT
