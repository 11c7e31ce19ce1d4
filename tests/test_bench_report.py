"""summary.json, report.md and gsr.png from episode records."""

from __future__ import annotations

import json

import pytest

from affordgrasp.bench.reference import REPORTED_AVG, REPORTED_GSR
from affordgrasp.bench.report import (
    bar_intervals,
    gsr_figure,
    render_report,
    summarise,
    summary_without_timings,
    wilson_interval,
    write_report,
)
from affordgrasp.bench.spec import PAPER_OBJECTS, EpisodeSpec, protocol_specs


def _rec(spec: EpisodeSpec, success: bool, lifted: bool | None = None, failure: str | None = None,
         ms: float = 10.0, backends: dict | None = None) -> dict:
    return {"key": spec.key(), "method": spec.method, "setting": spec.setting, "object": spec.object,
            "seed": spec.seed, "success": success, "lifted": success if lifted is None else lifted,
            "on_part": success, "failure": None if success else (failure or "slipped"),
            "backends": backends or {"reasoner": "knowledge", "grounder": "oracle", "grasp": "antipodal"},
            "timings_ms": {"reason": ms, "grasp": 2 * ms}, "spec": spec.to_dict()}


@pytest.fixture
def grid():
    return protocol_specs(["affordgrasp", "graspnet"], ["hammer", "cup", "mug"], ["single"], runs=4)


def test_summarise_counts_rates_and_order(grid):
    recs = []
    for s in grid:
        # affordgrasp: cup 4/4, hammer 2/4, mug 1/4; graspnet: nothing, lifted half the time
        if s.method == "affordgrasp":
            n_ok = {"cup": 4, "hammer": 2, "mug": 1}[s.object]
            recs.append(_rec(s, s.seed < n_ok, failure="wrong_part", ms=float(s.seed)))
        else:
            recs.append(_rec(s, False, lifted=s.seed % 2 == 0, failure="no_grasp" if s.seed else "error"))
    stranger = EpisodeSpec("ours", "single", "cup", 99)
    recs.append(_rec(stranger, True))           # not requested: ignored
    recs.append(_rec(grid[0], not recs[0]["success"]))  # duplicate key: the first record wins
    sm = summarise(list(reversed(recs[:-2])) + recs[-2:], grid)
    assert sm["methods"] == ["graspnet", "affordgrasp"]            # canonical method order
    assert sm["objects"] == ["cup", "hammer", "mug"]              # paper order, then others
    cell = sm["results"]["affordgrasp"]["single"]
    assert [cell["objects"][o]["gsr"] for o in sm["objects"]] == [1.0, 0.5, 0.25]
    assert cell["avg_gsr"] == pytest.approx((1 + 0.5 + 0.25) / 3)
    assert (cell["executed"], cell["successes"]) == (12, 7)
    assert cell["failures"] == {"wrong_part": 5}
    g = sm["results"]["graspnet"]["single"]
    assert g["gsr"] == 0.0 and g["lift_rate"] == 0.5 and g["failures"] == {"no_grasp": 9, "error": 3}
    assert sm["episodes"] == {"requested": 24, "executed": 24, "missing": [], "errors": 3}
    t = sm["timings_ms"]["affordgrasp"]["reason"]
    assert (t["n"], t["p50"], t["p95"]) == (12, 1.5, pytest.approx(3.0))
    assert sm["backends"]["oracle_stages"] == ["grounder"]
    # order of the records does not matter; timings are outside the deterministic part
    again = summarise([dict(r, timings_ms={"reason": 1e6}) for r in recs], grid)
    assert json.dumps(summary_without_timings(again)) == json.dumps(summary_without_timings(sm))
    assert again["timings_ms"] != sm["timings_ms"]


def test_the_marks_grounders_oracle_picker_is_named_an_oracle(grid):
    from affordgrasp.bench.report import render_report

    marks = {"reasoner": "knowledge", "grounder": "marks", "grasp": "antipodal"}
    recs = [dict(_rec(s, True, backends=marks),
                 grounding={"marks": {"picker": "oracle (ground-truth IoU; simulation only)"}}) for s in grid]
    sm = summarise(recs, grid)
    assert sm["backends"]["oracle_stages"] == ["grounder"]
    assert sm["backends"]["used"]["grounder"] == ["marks (oracle picker)"]
    assert "marks (oracle picker)" in render_report(sm) and "oracle used for: grounder" in render_report(sm)
    vlm = [dict(_rec(s, True, backends=marks), grounding={"marks": {"picker": "vlm (qwen)"}}) for s in grid]
    assert summarise(vlm, grid)["backends"]["oracle_stages"] == []


def test_missing_episodes_are_reported(grid):
    sm = summarise([_rec(s, True) for s in grid[:5]], grid)
    assert sm["episodes"]["executed"] == 5 and len(sm["episodes"]["missing"]) == len(grid) - 5
    assert sm["results"]["graspnet"]["single"]["objects"]["mug"]["gsr"] is None


def test_report_tables_and_plot(tmp_path):
    specs = protocol_specs(["graspnet", "thinkgrasp", "affordgrasp", "ours"], list(PAPER_OBJECTS),
                           ["single", "clutter"], runs=2)
    recs = [_rec(s, (s.seed + len(s.object) + len(s.method)) % 3 != 0) for s in specs]
    sm = summarise(recs, specs, meta={"command": "affordgrasp bench --runs 2", "wall_time_s": 12.5})
    paths = write_report(sm, tmp_path)
    md = paths["report"].read_text()
    for title in ("## Grasp success rate: single", "## Grasp success rate: clutter", "## Failure reasons",
                  "## Lift-only and on-part rates", "## Stage timings"):
        assert title in md
    single = md.split("## Grasp success rate: single")[1].split("## Grasp success rate: clutter")[0]
    clutter = md.split("## Grasp success rate: clutter")[1].split("## Lift-only")[0]
    assert "| method | cup | spoon | hammer | bowl | screwdriver | scissors | wine glass | avg |" in single
    c = sm["results"]["ours"]["single"]
    row = "| ours (measured) | " + " | ".join(f"{c['objects'][o]['gsr']:.2f}" for o in PAPER_OBJECTS) \
        + f" | {c['avg_gsr']:.2f} |"
    assert row in single
    assert "| GraspNet (reported in the paper) | 0.68 | 0.42 | 0.60 | 0.84 | 0.84 | 0.14 | 0.44 | 0.57 |" in single
    assert "| AffordGrasp (reported in the paper) | 0.92 | 0.98 | 0.88 | 0.88 | 1.00 | 0.62 | 0.66 | 0.85 |" in single
    assert "GraspNet (reported" not in clutter  # the paper has no GraspNet clutter row
    assert "| ThinkGrasp (reported in the paper) | 0.70 | 0.88 | 0.76 | 0.96 | 0.16 | 0.30 | 0.00 | 0.54 |" in clutter
    assert ("backends: all methods: reasoner knowledge, grounder oracle (ORACLE: simulator ground truth), "
            "grasp generator antipodal") in md
    assert "seeds: 0-1" in md and "wall time: 12.5 s" in md and "affordgrasp bench --runs 2" in md
    png = paths["plot"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # the plot's error bars: each object's Wilson interval, the pooled one for the avg
    cis = bar_intervals(c, list(PAPER_OBJECTS))
    for o, ci in zip(PAPER_OBJECTS, cis):
        n, k = c["objects"][o]["executed"], c["objects"][o]["successes"]
        assert ci == wilson_interval(k, n) and ci[0] <= k / n <= ci[1]
    assert cis[-1] == tuple(c["gsr_ci95"]) and cis[-1][0] <= c["avg_gsr"] <= cis[-1][1]


def test_report_on_a_subset_marks_the_paper_average():
    specs = protocol_specs(["affordgrasp"], ["hammer", "cup"], ["single"], runs=1)
    md = render_report(summarise([_rec(s, True) for s in specs], specs))
    ref = REPORTED_GSR["single"]["affordgrasp"]
    sub_avg = (ref["cup"] + ref["hammer"]) / 2
    assert f"| AffordGrasp (reported in the paper) | 0.92 | 0.88 | {sub_avg:.2f}* |" in md
    assert f"7-object avg: GraspNet {REPORTED_AVG['single']['graspnet']:.2f}" in md
    assert "| affordgrasp (measured) | 1.00 | 1.00 | 1.00 |" in md


def test_report_without_paper_objects_stars_nothing(tmp_path):
    """Objects the paper has no value for: no paper rows, no footnote star, no paper legend entry;
    one episode per cell reads "1 episode"."""
    specs = protocol_specs(["affordgrasp"], ["mug"], ["single"], runs=1)
    sm = summarise([_rec(s, True) for s in specs], specs)
    md = render_report(sm)
    assert "*" not in md.replace("**", "") and "reported in the paper" not in md
    assert "The paper reports no value for these objects." in md
    assert "1 episode per cell" in md and "1 episodes" not in md
    fig = gsr_figure(sm)
    labels = [t.get_text() for ax in fig.axes for t in ax.get_legend().get_texts()]
    assert labels and not any("paper" in t for t in labels)
    assert "1 episode," in fig._suptitle.get_text()


def _texts_inside(fig) -> None:
    """Every title, the suptitle and every legend lie inside the figure (nothing cut at its edges)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    artists = [fig._suptitle] + [ax.title for ax in fig.axes] + [ax.get_legend() for ax in fig.axes]
    for a in artists:
        ext = a.get_window_extent(renderer)
        assert ext.x0 >= box.x0 - 1 and ext.x1 <= box.x1 + 1 and ext.y1 <= box.y1 + 1, (a, ext, box)


@pytest.mark.parametrize("objects", [["cup"], ["cup", "hammer"], list(PAPER_OBJECTS)])
def test_plot_texts_fit_and_name_each_methods_backends(objects):
    specs = protocol_specs(["graspnet", "thinkgrasp", "affordgrasp", "ours"], objects, ["single", "clutter"],
                           runs=1)
    none = {"reasoner": "none", "grounder": "none", "grasp": "antipodal"}
    sm = summarise([_rec(s, True, backends=none if s.method == "graspnet" else None) for s in specs], specs)
    fig = gsr_figure(sm)
    _texts_inside(fig)
    sup = " ".join(fig._suptitle.get_text().split())
    assert sup.startswith("all methods: grasp generator antipodal;") and "knowledge, none" not in sup
    labels = [" ".join(t.get_text().split()) for t in fig.axes[0].get_legend().get_texts()]
    assert "graspnet (measured): no reasoner, no grounder" in labels
    assert "ours (measured): reasoner knowledge, grounder oracle (simulator ground truth)" in labels
    assert "AffordGrasp (reported in the paper)" in labels


def test_reference_matches_protocol_averages():
    for setting, rows in REPORTED_GSR.items():
        for m, row in rows.items():
            assert list(row) == list(PAPER_OBJECTS)
            assert abs(sum(row.values()) / len(row) - REPORTED_AVG[setting][m]) <= 0.006


def test_wilson_interval_and_sign_test_values():
    from affordgrasp.bench.report import sign_test_p, wilson_interval

    lo, hi = wilson_interval(45, 50)
    assert lo == pytest.approx(0.7864, abs=1e-4) and hi == pytest.approx(0.9565, abs=1e-4)
    assert wilson_interval(0, 0) is None
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and 0.16 < hi < 0.17
    assert sign_test_p(9, 1) == pytest.approx(22 / 1024)
    assert sign_test_p(5, 5) == 1.0 and sign_test_p(0, 0) == 1.0
    assert sign_test_p(0, 6) == pytest.approx(2 / 64)


def test_each_method_is_paired_with_ours_on_the_same_episodes():
    specs = protocol_specs(["affordgrasp", "ours"], ["cup", "hammer"], ["single"], runs=5)
    recs = []
    for s in specs:
        if s.method == "ours":
            ok = True                      # ours: 10/10
        else:
            ok = s.object == "cup" or s.seed == 0  # affordgrasp: cup 5/5, hammer 1/5
        recs.append(_rec(s, ok))
    sm = summarise(recs, specs)
    v = sm["results"]["affordgrasp"]["single"]["vs_ours"]
    assert v == {"episodes": 10, "wins": 0, "losses": 4, "ties": 6, "sign_test_p": pytest.approx(0.125)}
    assert "vs_ours" not in sm["results"]["ours"]["single"]
    lo, hi = sm["results"]["affordgrasp"]["single"]["gsr_ci95"]
    assert lo < 0.6 < hi
    text = render_report(sm)
    assert "sign-test p" in text and "| affordgrasp | single | 0.60 |" in text
