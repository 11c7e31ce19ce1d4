"""Backend options: listed with defaults and meaning, set with ``--set STAGE.KEY=VALUE``, checked."""

from __future__ import annotations

import json

import pytest
from test_plan_cli import INSTRUCTION, dump_scene, target_files

from affordgrasp import registry
from affordgrasp.cli import main
from affordgrasp.errors import InputError
from affordgrasp.options import backend_options, check_settings, parse_settings, pipeline_overrides


def test_parse_settings_reads_json_values_and_plain_strings():
    s = parse_settings(["grasp.friction_mu=0.5", "grasp.approach_angles_deg=[0, 45]", "pipeline.mask_snap_px=4",
                        "grasp.contacts_on_target=false", "reasoner.model=qwen2-vl", "grasp.seed=3"])
    assert s == {"grasp": {"friction_mu": 0.5, "approach_angles_deg": [0, 45], "contacts_on_target": False,
                           "seed": 3},
                 "pipeline": {"mask_snap_px": 4}, "reasoner": {"model": "qwen2-vl"}}


@pytest.mark.parametrize("bad", ["friction_mu=0.5", "grasp.friction_mu", "gripper.width=1", "grasp.=1"])
def test_parse_settings_rejects_malformed_items(bad):
    with pytest.raises(InputError, match="--set"):
        parse_settings([bad])


def test_check_settings_converts_to_the_default_types():
    backends = {"grasp": "antipodal", "selector": "ours"}
    s = check_settings(parse_settings(["grasp.friction_mu=1", "grasp.approach_angles_deg=[0, 45]",
                                       "selector.max_reach_checks=5.0"]), backends)
    assert s["grasp"]["friction_mu"] == 1.0 and isinstance(s["grasp"]["friction_mu"], float)
    assert s["grasp"]["approach_angles_deg"] == (0, 45)
    assert s["selector"]["max_reach_checks"] == 5 and isinstance(s["selector"]["max_reach_checks"], int)
    kw = pipeline_overrides(s)
    assert kw["grasp_options"]["friction_mu"] == 1.0 and kw["selector_options"] == {"max_reach_checks": 5}


@pytest.mark.parametrize("item, match", [
    ("grasp.frictoin_mu=0.5", "has no option 'frictoin_mu'.*friction_mu"),
    ("grasp.num_seeds=2.5", "expected an integer"),
    ("grasp.contacts_on_target=1", "expected true or false"),
    ("grasp.friction_mu=high", "expected a number"),
    ("grasp.approach_angles_deg=30", "expected a JSON list"),
    ("pipeline.depth_cleaning=[1]", "expected a JSON dict"),
    ("grounder.weights=x", "uses no grounder"),
])
def test_check_settings_one_line_errors(item, match):
    with pytest.raises(InputError, match=match) as e:
        check_settings(parse_settings([item]), {"grasp": "antipodal"})
    assert "\n" not in str(e.value)


def test_every_backend_lists_its_options_with_defaults_and_meaning():
    ant = backend_options("grasp", "antipodal")
    assert ant["friction_mu"].default == 0.4 and "friction" in ant["friction_mu"].doc.lower()
    assert ant["max_scene_points"].doc  # "a / b: text" entries document both names
    ours = backend_options("selector", "ours")
    assert ours["contact_tol_m"].default == 0.006 and "part" in ours["contact_tol_m"].doc
    pipe = backend_options("pipeline", "pipeline")
    assert "mask_snap_px" in pipe and "grasp_options" not in pipe and pipe["mask_snap_px"].doc
    knowledge = backend_options("reasoner", "knowledge")
    assert "cosine" in knowledge["mention_bonus"].doc  # from an ``Args:`` section
    for kind in ("reasoner", "grounder", "grasp", "selector"):
        for name in registry.names(kind):
            for opt in backend_options(kind, name).values():
                assert opt.doc, f"{kind} {name}: option {opt.name} is undocumented"


def test_backends_command_lists_json_and_rejects_unknown_names(capsys):
    assert main(["backends", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == {"reasoner", "grounder", "grasp", "selector", "pipeline"}
    assert set(doc["grasp"]) == set(registry.names("grasp"))
    names = [o["name"] for o in doc["grasp"]["antipodal"]]
    assert "friction_mu" in names and "side_elevations_deg" in names
    assert main(["backends", "grasp", "nope"]) == 2
    assert "unknown grasp backend 'nope'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return dump_scene(tmp_path_factory)


@pytest.mark.slow
def test_plan_set_reaches_the_backend_and_bad_keys_exit_2(scene_dir, tmp_path, capsys):
    obj, part, _ = target_files(scene_dir)
    base = ["plan", "--rgb", str(scene_dir / "rgb.png"), "--depth", str(scene_dir / "depth.npy"),
            "--camera", str(scene_dir / "camera.json"), "--instruction", INSTRUCTION,
            "--object-mask", str(obj), "--part-mask", str(part), "--reasoner", "knowledge"]
    rc = main([*base, "--out", str(tmp_path / "a"), "--set", "grasp.nope=1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "has no option 'nope'" in err[0]
    # max_grasps caps what the generator returns: the option must reach it
    assert main([*base, "--out", str(tmp_path / "b"), "--set", "grasp.max_grasps=1"]) == 0
    doc = json.loads((tmp_path / "b" / "grasp.json").read_text())
    assert doc["n_proposed"] == 1


def test_bench_selector_settings_need_a_selector(tmp_path, capsys):
    rc = main(["bench", "--quick", "--out", str(tmp_path), "--set", "selector.contact_tol_m=0.01", "--no-progress"])
    assert rc == 2 and "give --selector too" in capsys.readouterr().err
    rc = main(["bench", "--quick", "--out", str(tmp_path), "--set", "grasp.friction=1", "--no-progress"])
    assert rc == 2 and "has no option 'friction'" in capsys.readouterr().err


def test_demo_checks_settings_before_building_a_scene(tmp_path, capsys):
    rc = main(["demo", "--out", str(tmp_path), "--set", "selector.contact_tol=0.01"])
    err = capsys.readouterr().err
    assert rc == 2 and "selector backend 'ours' has no option 'contact_tol'" in err and "contact_tol_m" in err


def test_set_settings_reach_the_typed_stage_config():
    from affordgrasp.pipeline import PipelineConfig

    backends = {"grasp": "contact_graspnet", "selector": "grid"}
    s = check_settings(parse_settings(["grasp.num_contacts=512", "selector.cells=5", "grasp.seed=2"]), backends)
    cfg = PipelineConfig.for_method("thinkgrasp", grasp="contact_graspnet", **pipeline_overrides(s))
    grasp, sel = cfg.stage_config("grasp"), cfg.stage_config("selector")
    assert (grasp.num_contacts, grasp.seed, grasp.num_points) == (512, 2, 20000) and sel.cells == 5
    assert {o.name: o.default for o in backend_options("grasp", "contact_graspnet").values()} == {
        f: getattr(type(grasp)(), f) for f in backend_options("grasp", "contact_graspnet")}
