"""Selectors on hand-built grasps."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from affordgrasp import registry
from affordgrasp.errors import InputError
from affordgrasp.grasping.base import REACH_DEFERRED, GraspContext
from affordgrasp.grasping.selection import (
    GridSelector,
    PaperSelector,
    PartContactSelector,
    TopScoreSelector,
)
from affordgrasp.types import (
    CameraIntrinsics,
    Grasps,
    Grounding,
    Observation,
    grasp_pose_from_center,
)

INTR = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)


def _obs_and_masks():
    depth = np.full((48, 64), 0.5, np.float32)
    obj = np.zeros((48, 64), bool)
    obj[12:36, 16:48] = True           # object box 16..48 x 12..36
    part = np.zeros_like(obj)
    part[12:20, 38:48] = True          # part in the top-right cell
    return Observation(np.zeros((48, 64, 3), np.uint8), depth, INTR), obj, part


def _pixel_point(u, v, z=0.5):
    return np.array([(u - INTR.cx) * z / INTR.fx, (v - INTR.cy) * z / INTR.fy, z])


def _grasps(centres, scores, contacts=None):
    poses = [grasp_pose_from_center(c, [0, 0, 1.0], [1.0, 0, 0]) for c in centres]
    n = len(centres)
    if contacts is None:
        contacts = np.stack([np.array(centres) - [0.01, 0, 0], np.array(centres) + [0.01, 0, 0]], axis=1)
    return Grasps(np.array(poses), np.full(n, 0.02), np.array(scores, float), contacts)


def test_registry_names():
    for name, cls in (("paper", PaperSelector), ("top_score", TopScoreSelector), ("grid", GridSelector),
                      ("ours", PartContactSelector)):
        assert isinstance(registry.create("selector", name), cls)


def test_top_score():
    g = _grasps([_pixel_point(20, 20), _pixel_point(40, 15), _pixel_point(30, 30)], [0.2, 0.9, 0.5])
    obs, _, _ = _obs_and_masks()
    out = TopScoreSelector().select(g, None, obs, GraspContext(np.zeros((0, 3)), np.zeros((0, 3))))
    assert np.allclose(out.score, [0.9, 0.5, 0.2])
    assert out.info["selector"] == "top_score"


def test_paper_prefers_score_over_distance_ratio():
    obs, obj, part = _obs_and_masks()
    gr = Grounding(Grounding.box_from_mask(obj), obj, part)
    centroid = obs.points_cam(part).mean(axis=0)
    near = centroid + [0.002, 0, 0]       # 2 mm away, score 0.3 -> ratio 150
    far = centroid + [0.05, 0, 0]         # 5 cm away, score 0.9 -> ratio 18
    mid = centroid + [0.01, 0, 0]         # 1 cm away, score 0.6 -> ratio 60
    g = _grasps([far, mid, near], [0.9, 0.6, 0.3])
    out = PaperSelector().select(g, gr, obs, GraspContext(np.zeros((0, 3)), np.zeros((0, 3))))
    assert np.allclose(out.centers[0], near) and np.allclose(out.centers[1], mid)


def test_grid_picks_cell_with_part():
    obs, obj, part = _obs_and_masks()
    gr = Grounding(Grounding.box_from_mask(obj), obj, part)
    sel = GridSelector()
    goal = sel.goal_pixel(gr)
    # box 16..48 x 12..36, 3x3: the top-right cell centre
    assert np.allclose(goal, [16 + 2.5 * 32 / 3, 12 + 0.5 * 24 / 3])
    g = _grasps([_pixel_point(20, 30), _pixel_point(43, 16), _pixel_point(30, 20)], [0.9, 0.1, 0.5])
    out = sel.select(g, gr, obs, GraspContext(np.zeros((0, 3)), np.zeros((0, 3))))
    assert np.allclose(out.score[0], 0.1)


def test_ours_keeps_contacts_on_part_and_checks_reach():
    obs, obj, part = _obs_and_masks()
    gr = Grounding(Grounding.box_from_mask(obj), obj, part)
    part_pts = obs.points_cam(part)
    c0 = part_pts.mean(axis=0)
    off = _pixel_point(20, 30)            # a grasp off the part, with a higher score
    on_a = part_pts[np.argmin(np.linalg.norm(part_pts - c0, axis=1))]   # the part point nearest its centre
    on_b = part_pts[0] + [0.0, 0.0, 0.0]
    contacts = np.stack([np.stack([off, off]), np.stack([on_a, on_a]), np.stack([on_b, on_b])])
    g = _grasps([off, on_a, on_b], [0.99, 0.5, 0.5], contacts)
    ctx = GraspContext(part_pts, obs.points_cam())
    out = PartContactSelector().select(g, gr, obs, ctx)
    assert len(out) == 2 and np.allclose(out.centers[0], on_a)    # central on-part grasp first
    # the central grasp is unreachable: the other on-part grasp goes first
    ctx.extra["reachable"] = lambda T: not np.allclose(T[:3, 3] + 0.1034 * T[:3, 2], on_a)
    out2 = PartContactSelector().select(g, gr, obs, ctx)
    assert np.allclose(out2.centers[0], on_b) and out2.info["reach_checks"] == 2
    # a callback that raises is not fatal
    ctx.extra["reachable"] = lambda T: 1 / 0
    assert len(PartContactSelector().select(g, gr, obs, ctx)) == 2


def test_empty_and_bad_inputs():
    obs, obj, part = _obs_and_masks()
    gr = Grounding(Grounding.box_from_mask(obj), obj, part)
    ctx = GraspContext(np.zeros((0, 3)), np.zeros((0, 3)))
    for sel in (PaperSelector(), TopScoreSelector(), GridSelector(), PartContactSelector()):
        out = sel.select(Grasps.empty(reason="no collision-free grasp"), gr, obs, ctx)
        assert len(out) == 0 and out.info["reason"]
    g = _grasps([_pixel_point(20, 20)], [0.5])
    g.poses[0, 0, 3] = np.nan
    with pytest.raises(InputError):
        PaperSelector().select(g, gr, obs, ctx)
    # a part mask with no depth and no target cloud: empty with a reason
    no_depth = Grounding(Grounding.box_from_mask(obj), obj, np.zeros_like(part))
    g = _grasps([_pixel_point(20, 20)], [0.5])
    out = PaperSelector().select(g, no_depth, obs, ctx)
    assert len(out) == 0 and "no depth" in out.info["reason"]


def test_ours_rejects_a_finger_pad_on_another_part():
    # a bar-shaped part along y at x=0, the object's other part a block just outside the +x pad of
    # grasp A (closing along x, width 2 cm: pads at x = +-1 cm); grasp B on the same bar is clear
    ys = np.linspace(-0.05, 0.05, 41)
    part = np.array([[x, y, z] for y in ys for x in (-0.01, 0.0, 0.01) for z in (0.50, 0.51)])
    other = np.array([[x, y, 0.505] for x in (0.014, 0.018, 0.022) for y in np.linspace(0.030, 0.05, 6)])
    obj = np.concatenate([part, other])
    a = [0.0, 0.04, 0.505]  # fingertip centres at the bar's middle height, approach +z
    b = [0.0, -0.03, 0.505]
    g = _grasps([a, b], [0.9, 0.5],
                contacts=np.array([[[-0.01, 0.04, 0.505], [0.01, 0.04, 0.505]],
                                   [[-0.01, -0.03, 0.505], [0.01, -0.03, 0.505]]]))
    sel = PartContactSelector(min_distance_m=0.1)  # equal centroid terms: score alone would pick A
    order, _ = sel.rank(g, part, None, obj)
    assert order.tolist() == [1]
    touch = sel._pads_touch(g, other, cKDTree(other))
    assert touch.tolist() == [True, False]
    # without the object context both grasps are on the part and the better score wins
    order2, _ = sel.rank(g, part, None, None)
    assert order2[0] == 0


def _eager_then_select(selector, g, reach, gr, obs, part_pts):
    """What the selector chose when the generator dropped every unreachable grasp beforehand."""
    keep = np.flatnonzero([reach(T) for T in g.poses])
    sub = g.index(keep)
    return selector.select(sub, gr, obs, GraspContext(part_pts, obs.points_cam(), extra={"reachable": reach}))


@pytest.mark.parametrize("blocked", ["none", "central", "all_on_part"])
def test_deferred_reachability_chooses_what_the_eager_filter_would(blocked):
    """A generator that leaves some reachability checks to the selector (``REACH_DEFERRED``) must
    lead every selector to the same first grasp as checking everything first, including ours'
    fall-back to grasps off the part when none on it is reachable."""
    obs, obj, part = _obs_and_masks()
    gr = Grounding(Grounding.box_from_mask(obj), obj, part)
    part_pts = obs.points_cam(part)
    c0 = part_pts.mean(axis=0)
    on = part_pts[np.argsort(np.linalg.norm(part_pts - c0, axis=1))[[0, 5, 20]]]
    off = np.array([_pixel_point(20, 30), _pixel_point(24, 32)])
    centres = np.concatenate([off, on])
    contacts = np.stack([np.stack([c, c]) for c in centres])
    g = _grasps(list(centres), [0.99, 0.9, 0.5, 0.6, 0.7], contacts)
    g.info[REACH_DEFERRED] = len(g)
    bad = {"none": [], "central": [2], "all_on_part": [2, 3, 4]}[blocked]

    def reach(T):
        c = T[:3, 3] + 0.1034 * T[:3, 2]
        return not any(np.allclose(c, centres[b]) for b in bad)

    for sel in (PartContactSelector(), PaperSelector(), TopScoreSelector(), GridSelector()):
        lazy = sel.select(g, gr, obs, GraspContext(part_pts, obs.points_cam(), extra={"reachable": reach}))
        eager = _eager_then_select(sel, g, reach, gr, obs, part_pts)
        assert np.allclose(lazy.poses[0], eager.poses[0]), (sel.name, blocked)
        assert reach(lazy.poses[0])


# --- ours with a grounder's per-pixel part confidence (1 px = 1 mm at 0.5 m) -----------------------
FINE = CameraIntrinsics(120, 60, 500.0, 500.0, 60.0, 30.0)
#: the confidence options on (the selector's defaults leave them off: see PartContactSelectorConfig)
ON = {"confident_min_prob": 0.75}


def _fine_point(u, v, z=0.5):
    return np.array([(u - FINE.cx) * z / FINE.fx, (v - FINE.cy) * z / FINE.fy, z])


def _bleeding_part(core_conf=0.95, bleed_conf=0.55, core_end=50):
    """A 100 mm bar mask (columns 10..110): its confident core (columns 10..``core_end``) and the
    rest of the mask bleeding past the part's boundary with low confidence."""
    depth = np.full((60, 120), 0.5, np.float32)
    part = np.zeros((60, 120), bool)
    part[20:40, 10:110] = True
    conf = np.zeros((60, 120), np.float32)
    conf[20:40, 10:core_end] = core_conf
    conf[20:40, core_end:110] = bleed_conf
    obs = Observation(np.zeros((60, 120, 3), np.uint8), depth, FINE)
    return obs, part, conf


def _bleed_grasps():
    # A on the bleed (column 80; 20 mm from the whole mask's centroid), score 0.9: the old choice;
    # B on the core (column 30; 30 mm from it, at the confident pixels' centroid), score 0.5
    return _grasps([_fine_point(80, 30), _fine_point(30, 30)], [0.9, 0.5])


def _ours_first(grounding, obs, **options):
    ctx = GraspContext(np.zeros((0, 3)), np.zeros((0, 3)))
    out = PartContactSelector(**{**ON, **options}).select(_bleed_grasps(), grounding, obs, ctx)
    return out.centers[0], out.info


def test_ours_keeps_the_fingers_on_the_confident_part_pixels():
    obs, part, conf = _bleeding_part()
    a, b = _fine_point(80, 30), _fine_point(30, 30)
    box = Grounding.box_from_mask(part)
    # without a map (oracle, mask grounders): the whole mask counts, the grasp on the bleed wins
    first, info = _ours_first(Grounding(box, part, part), obs)
    assert np.allclose(first, a) and "confident_part_points" not in info
    # with the map: the bleed's contacts are off the confident points, the core's grasp goes first
    first, info = _ours_first(Grounding(box, part, part, part_confidence=conf), obs)
    assert np.allclose(first, b) and info["confident_part_points"] == 20 * 40
    # the option at 0 ignores the map; a threshold above the core's confidence leaves too few points
    assert np.allclose(_ours_first(Grounding(box, part, part, part_confidence=conf), obs,
                                   confident_min_prob=0.0)[0], a)
    assert np.allclose(_ours_first(Grounding(box, part, part, part_confidence=conf), obs,
                                   confident_min_prob=0.99)[0], a)


def test_ours_confident_points_fall_back_to_the_whole_part_when_few_are_sure():
    obs, part, conf = _bleeding_part()
    sel = PartContactSelector(**ON)
    box = Grounding.box_from_mask(part)
    n = int(part.sum())
    assert sel.confident_points(Grounding(box, part, part), obs, n) is None
    pts = sel.confident_points(Grounding(box, part, part, part_confidence=conf), obs, n)
    assert len(pts) == 800 and np.allclose(pts.mean(axis=0), _fine_point(29.5, 29.5), atol=1e-4)
    # 800 of 2000 points are confident: under a 50 % share the map is not used
    assert PartContactSelector(**ON, confident_min_share=0.5).confident_points(
        Grounding(box, part, part, part_confidence=conf), obs, n) is None
    with pytest.raises(InputError):
        sel.confident_points(Grounding(box, part, part, part_confidence=conf[:, :10]), obs, n)
    for bad in ({"confident_min_prob": 1.5}, {"confident_min_share": -0.1}, {"confident_min_points": 0}):
        with pytest.raises(InputError):
            PartContactSelector(**bad)


def test_ours_uncertain_points_as_other_parts_keep_the_pads_off_them():
    """With ``uncertain_as_other`` the bleed's points are other parts: a grasp on the core whose
    pad reaches into the bleed is crowded out, as a pad on another part would be."""
    obs, part, conf = _bleeding_part(core_end=70)  # the bleed, columns 70..110, is "other" from 75 on
    box = Grounding.box_from_mask(part)
    gr = Grounding(box, part, part, part_confidence=conf)
    obj_pts = obs.points_cam(part)
    sel = PartContactSelector(**ON, uncertain_as_other=True)
    # closing along x: contacts 10 mm either side, 20 mm thick pads; the grasp at column 50 has its
    # contacts at columns 40 and 60 (confident) and a pad sweeping to column 80; at column 30, to 60
    near_edge, core = _fine_point(50, 30), _fine_point(30, 30)
    g = _grasps([near_edge, core], [0.9, 0.5])
    conf_pts = sel.confident_points(gr, obs, len(obj_pts))
    on_part, _ = sel._score(g, obj_pts, obj_pts, conf_pts)
    assert not on_part[0] and on_part[1]
    on_part_plain, _ = PartContactSelector(**ON)._score(g, obj_pts, obj_pts, conf_pts)
    assert on_part_plain.all()


def test_ours_relative_confidence_keeps_a_thin_parts_surest_pixels():
    """A part the network is never sure of (a stem: 0.55 at best, 0.3 at its seams): no pixel passes
    an absolute 0.75, so the whole mask counts; ``confident_rel`` 0.8 keeps the surest pixels."""
    obs, part, conf = _bleeding_part(core_conf=0.55, bleed_conf=0.3)
    box = Grounding.box_from_mask(part)
    gr = Grounding(box, part, part, part_confidence=conf)
    assert np.allclose(_ours_first(gr, obs)[0], _fine_point(80, 30))
    first, info = _ours_first(gr, obs, confident_min_prob=0.0, confident_rel=0.8)
    assert np.allclose(first, _fine_point(30, 30)) and info["confident_part_points"] == 800
    with pytest.raises(InputError):
        PartContactSelector(confident_rel=2.0)


def test_ours_a_map_sure_of_every_part_pixel_ranks_as_without_one():
    """A one-part object (a bowl's body): the map is 1 on it, so the selector takes the whole part,
    exactly as without a map (no second back-projection of the same points)."""
    obs, part, _ = _bleeding_part()
    box = Grounding.box_from_mask(part)
    ones = np.ones(part.shape, np.float32)
    assert PartContactSelector(**ON).confident_points(Grounding(box, part, part, part_confidence=ones), obs,
                                                      int(part.sum())) is None
    first, info = _ours_first(Grounding(box, part, part, part_confidence=ones), obs)
    assert np.allclose(first, _fine_point(80, 30)) and "confident_part_points" not in info


def test_ours_confident_contacts_with_the_whole_parts_centroid():
    """``confident_centroid`` False: the contacts must still be on the confident points, but the
    grasps are ranked by distance to the whole mask's centroid."""
    obs, part, conf = _bleeding_part(core_end=70)
    box = Grounding.box_from_mask(part)
    gr = Grounding(box, part, part, part_confidence=conf)
    # at column 58 (2 mm from the whole mask's centroid, column 59.5) against column 25 (near the
    # confident points' centroid, 39.5), both on the core and equally scored
    g = _grasps([_fine_point(25, 30), _fine_point(58, 30)], [0.5, 0.5])
    ctx = GraspContext(np.zeros((0, 3)), np.zeros((0, 3)))
    assert np.allclose(PartContactSelector(**ON).select(g, gr, obs, ctx).centers[0], _fine_point(25, 30))
    out = PartContactSelector(**ON, confident_centroid=False).select(g, gr, obs, ctx)
    assert np.allclose(out.centers[0], _fine_point(58, 30))


def test_ours_by_default_ignores_the_map():
    """The defaults leave the confidence off (it lost on development seeds): a grounding with a map
    ranks exactly as the same grounding without one."""
    obs, part, conf = _bleeding_part()
    box = Grounding.box_from_mask(part)
    ctx = GraspContext(np.zeros((0, 3)), np.zeros((0, 3)))
    with_map = PartContactSelector().select(_bleed_grasps(), Grounding(box, part, part, part_confidence=conf),
                                            obs, ctx)
    without = PartContactSelector().select(_bleed_grasps(), Grounding(box, part, part), obs, ctx)
    assert np.array_equal(with_map.poses, without.poses) and with_map.info == without.info
