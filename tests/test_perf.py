"""`affordgrasp perf` (the performance benchmark) and the execution profiles it compares."""

import json

import numpy as np
import pybullet as p
import pytest

from affordgrasp.cli import main
from affordgrasp.errors import InputError
from affordgrasp.types import grasp_pose_from_center


def _screwdriver_handle_grasp(scene):
    tgt = scene.target
    link = tgt.parts["handle"][0]
    lo, hi = (np.asarray(v) for v in p.getAABB(tgt.body_id, link, physicsClientId=scene.world.client))
    ext = hi - lo
    centre = (lo + hi) / 2
    centre[2] = lo[2] + 0.6 * ext[2]
    closing = [1.0, 0.0, 0.0] if ext[0] < ext[1] else [0.0, 1.0, 0.0]
    return grasp_pose_from_center(centre, [0.0, 0.0, -1.0], closing), float(min(ext[0], ext[1]))


def test_exec_profiles_are_named_and_checked():
    from affordgrasp.sim.execution import EXEC_PROFILES, ExecConfig

    assert {"legacy", "fast", "fast20"} <= set(EXEC_PROFILES)
    assert ExecConfig() == ExecConfig.named("fast")  # the default
    legacy = ExecConfig.named("legacy")
    assert not legacy.sleep_resting and legacy.solver_iterations is None
    assert legacy.solver_residual_threshold is None and legacy.time_step_s is None
    fast = ExecConfig.named("fast")
    assert fast.sleep_resting and fast.hold_s == legacy.hold_s == 2.0  # the 2 s hold stays
    assert ExecConfig.named("legacy", hold_s=1.0).hold_s == 1.0
    with pytest.raises(InputError, match="unknown execution profile"):
        ExecConfig.named("turbo")
    for bad in ({"settle_s": -1.0}, {"transit_max_s": 0.0}, {"solver_iterations": 0}, {"time_step_s": 0.5}):
        with pytest.raises(InputError):
            ExecConfig(**bad)


def test_step_budgets_follow_the_time_step():
    """The hold lasts hold_s of simulated time whatever the physics step: half the steps at 120 Hz."""
    from affordgrasp.sim import execution as ex
    from affordgrasp.sim.scenes import make_scene
    from affordgrasp.sim.world import WorldConfig

    counts = {}
    real_step = p.stepSimulation
    for hz in (240, 120):
        scene = make_scene("single", "screwdriver", 0, WorldConfig(time_step_s=1.0 / hz))
        try:
            assert scene.world.robot.steps_for(2.0) == 2 * hz
            T, w = _screwdriver_handle_grasp(scene)
            n = [0]

            def counting(*a, _n=n, **k):
                _n[0] += 1
                return real_step(*a, **k)

            p.stepSimulation = counting
            try:
                out = ex.execute_grasp(scene, T, w, config=ex.ExecConfig(hold_s=1.0, hold_samples=2))
            finally:
                p.stepSimulation = real_step
            assert out.details["phase"] == "done", out
            counts[hz] = n[0]
        finally:
            scene.close()
    assert 0.4 < counts[120] / counts[240] < 0.6, counts


@pytest.mark.slow
@pytest.mark.parametrize("profile", ["legacy", "fast"])
def test_both_profiles_lift_the_screwdriver_by_its_handle(profile):
    from affordgrasp.sim.execution import execute_grasp
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene("single", "screwdriver", 0)
    try:
        T, w = _screwdriver_handle_grasp(scene)
        out = execute_grasp(scene, T, w, config=profile)
        assert out.success and out.on_part, out
        assert out.details["target_rise_m"] >= 0.10
    finally:
        scene.close()


def test_sleeping_objects_wake_when_the_hand_pushes_them():
    """A sleeping object is still physical: the hand driven through it moves it (and the push is seen)."""
    from affordgrasp.sim import execution as ex
    from affordgrasp.sim.scenes import make_scene

    scene = make_scene("single", "screwdriver", 0)
    try:
        c = scene.world.client
        tid = scene.target.body_id
        assert ex._sleep_resting(c, [tid], 0.01, 0.1) == [tid]
        pos0 = np.asarray(p.getBasePositionAndOrientation(tid, physicsClientId=c)[0])
        # descend with closed fingers onto the middle of the object: a collision, not a grasp
        T, _ = _screwdriver_handle_grasp(scene)
        T[:3, 3] -= np.array([0.0, 0.0, 0.03])
        out = ex.execute_grasp(scene, T, 0.0, config="fast")
        pos1 = np.asarray(p.getBasePositionAndOrientation(tid, physicsClientId=c)[0])
        assert out.failure == "collision" or np.linalg.norm(pos1 - pos0) > 0.002, (out, pos1 - pos0)
        assert np.linalg.norm(pos1 - pos0) > 0.002
    finally:
        scene.close()


@pytest.mark.slow
def test_perf_quick_writes_perf_json(tmp_path, capsys):
    rc = main(["perf", "--quick", "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / "perf.json").read_text())
    for key in ("plan_p50_ms", "plan_p95_ms", "episode_p50_ms", "protocol_estimate_min", "plan_reach_p50_ms",
                "peak_rss_mb"):
        assert isinstance(doc[key], (int, float)) and doc[key] > 0, key
    assert doc["plan_p95_ms"] >= doc["plan_p50_ms"]
    assert doc["protocol_estimate_min"] == pytest.approx(doc["episode"]["episode"]["mean"] * 2800 / 2 / 60e3, rel=0.01)
    for stage in ("scene", "render", "plan", "execute"):
        assert doc["episode"][stage]["n"] == 1 and doc["episode"][stage]["p50"] >= 0
    ep = doc["episodes"][0]
    assert ep["episode"] == pytest.approx(ep["scene"] + ep["render"] + ep["plan"] + ep["execute"], abs=0.5)
    assert set(doc["plan"]) == {"640x480/clean/no_reach", "640x480/clean/reach"}
    for stage in ("cloud", "grasp", "select", "plan"):
        assert doc["plan"]["640x480/clean/reach"][stage]["n"] == 1
    assert doc["plan_profile"] and all(r["self_ms_per_plan"] >= 0 for r in doc["plan_profile"])
    cum = doc["plan_profile_cumulative"]
    assert cum[0]["function"].startswith("affordgrasp") and cum[0]["cum_ms_per_plan"] >= cum[-1]["cum_ms_per_plan"]
    out = capsys.readouterr().out
    assert "plan_p50_ms" in out and "protocol_estimate_min" in out


@pytest.mark.parametrize("argv, msg", [
    (["--seeds", "0"], "--seeds"),
    (["--sensors", "kinect"], "unknown sensor"),
    (["--objects", "teapot"], "teapot"),
    (["--hd-seeds", "-1"], "--hd-seeds"),
])
def test_perf_bad_input_is_one_line_exit_2(tmp_path, capsys, argv, msg):
    rc = main(["perf", "--out", str(tmp_path), *argv])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and msg in err and len(err.splitlines()) == 1
    assert not (tmp_path / "perf.json").exists()


def test_panda_without_visual_meshes_has_the_same_physics():
    """``visual_meshes=False`` only drops what the renderer draws: the same links, joints and collision."""
    from affordgrasp.sim.robot import PandaRobot

    c = p.connect(p.DIRECT)
    try:
        a = PandaRobot(c, visual_meshes=True)
        b = PandaRobot(c, base_position=(1.0, 0.0, 0.625), visual_meshes=False)
        n = p.getNumJoints(a.body_id, physicsClientId=c)
        assert n == p.getNumJoints(b.body_id, physicsClientId=c)
        files_a = b" ".join(v[4] for v in p.getVisualShapeData(a.body_id, physicsClientId=c))
        files_b = b" ".join(v[4] for v in p.getVisualShapeData(b.body_id, physicsClientId=c))
        assert b"meshes/visual" in files_a and b"meshes/visual" not in files_b  # drawn from the hulls
        for link in range(-1, n):
            sa = [s[2:5] for s in p.getCollisionShapeData(a.body_id, link, physicsClientId=c)]
            sb = [s[2:5] for s in p.getCollisionShapeData(b.body_id, link, physicsClientId=c)]
            assert sa == sb
        assert np.allclose(a.lower, b.lower) and np.allclose(a.upper, b.upper)
    finally:
        p.disconnect(c)


def test_perf_notes_missing_contact_graspnet_weights_instead_of_failing(monkeypatch):
    """A plain install has no Contact-GraspNet weights: perf skips that comparison with a note (the
    network is loaded when the pipelines are made, not at the first plan)."""
    from affordgrasp import perf
    from affordgrasp.errors import MissingExtraError
    from affordgrasp.grasping import contact_graspnet as cg

    def missing(*args, **kwargs):
        raise MissingExtraError("cgn", cg.DISTRIBUTION, hint=cg.INSTALL_HINT)

    monkeypatch.setattr(cg, "load_model", missing)
    pipe, cgn_pipe, note = perf._pipelines(perf.PerfConfig(cgn_scenes=1))
    assert pipe is not None and cgn_pipe is None
    assert note.startswith("contact_graspnet skipped") and "cgn-pytorch" in note
