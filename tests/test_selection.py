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
