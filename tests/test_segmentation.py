"""The class-agnostic tabletop segmenter on ray-cast synthetic frames (exact ground truth, fast), with
and without a real sensor's noise, holes and edge ramps; the part proposals; ``affordgrasp segment``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage as ndi

from affordgrasp.segmentation.metrics import iou, part_ceiling, score_instances
from affordgrasp.segmentation.tabletop import SegmenterConfig, propose_parts, segment_tabletop
from affordgrasp.types import CameraIntrinsics

W, H = 320, 240
K = CameraIntrinsics(W, H, 230.0, 230.0, W / 2 - 0.5, H / 2 - 0.5)
TABLE = (200, 160, 120)


def _camera(pitch_deg: float = 50.0, height_m: float = 0.6):
    """T_world_camera of a camera at (0, -d, height) looking at the origin, pitched down."""
    p = np.radians(pitch_deg)
    z = np.array([0.0, np.cos(p), -np.sin(p)])        # optical axis
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = -z * (height_m / np.sin(p))
    return T


def _ray_box(o, d, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((tmax >= tmin) & (tmax > 0), tmin, np.inf)


def _ray_cyl(o, d, c, r, h):
    """Vertical cylinder of radius r from z=0 to z=h at (c[0], c[1]): side or top."""
    ox, oy = o[0] - c[0], o[1] - c[1]
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = 2 * (ox * d[..., 0] + oy * d[..., 1])
    cc = ox * ox + oy * oy - r * r
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + t * d[..., 2]
        side = np.where((disc >= 0) & (z >= 0) & (z <= h) & (t > 0), t, np.inf)
        tt = (h - o[2]) / d[..., 2]
        px, py = ox + tt * d[..., 0], oy + tt * d[..., 1]
        top = np.where((px * px + py * py <= r * r) & (tt > 0), tt, np.inf)
    return np.minimum(side, top)


def render(objects, noise_m: float = 0.0, holes: float = 0.0, ramp_px: int = 0, seed: int = 0):
    """rgb, depth (metres), T_world_camera and the instance / part label images of a table with
    ``objects``: each ("box", lo, hi, colour, part) or ("cyl", centre, r, h, colour, part); objects
    sharing an instance number in the 'part' tuple (instance, part_id) are one object."""
    T = _camera()
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    rc = np.stack([(uu - K.cx) / K.fx, (vv - K.cy) / K.fy, np.ones_like(uu)], axis=-1)
    d = rc @ T[:3, :3].T
    o = T[:3, 3]
    t_table = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
    best = t_table.copy()
    inst = np.zeros((H, W), np.uint16)
    part = np.zeros((H, W), np.uint16)
    rgb = np.empty((H, W, 3), np.float64)
    rgb[:] = TABLE
    for ob in objects:
        if ob[0] == "box":
            _, lo, hi, col, (i, p) = ob
            t = _ray_box(o, d, np.asarray(lo, float), np.asarray(hi, float))
        else:
            _, c, r, h, col, (i, p) = ob
            t = _ray_cyl(o, d, np.asarray(c, float), r, h)
        near = t < best
        best[near] = t[near]
        inst[near], part[near] = i, p
        rgb[near] = col
    depth = (best * 1.0).astype(np.float32)  # t along rc (z component 1) is the optical depth
    rng = np.random.default_rng(seed)
    shade = 0.9 + 0.1 * rng.random((H, W, 1))
    rgb = np.clip(rgb * shade, 0, 255).astype(np.uint8)
    if ramp_px:
        depth = ndi.uniform_filter(depth, ramp_px, mode="nearest")
    if noise_m:
        depth = depth + ndi.gaussian_filter(rng.normal(0, 1, (H, W)), 1.0) * noise_m * 2.0
        depth = np.round(depth / 0.001) * 0.001
    if holes:
        depth[ndi.binary_dilation(rng.random((H, W)) < holes / 9)] = 0
    return rgb, depth.astype(np.float32), T, inst, part


MUG = [("cyl", (0.0, 0.05), 0.04, 0.10, (200, 40, 40), (1, 1)),
       ("box", (0.038, 0.043, 0.02), (0.075, 0.057, 0.08), (200, 40, 40), (1, 2))]
SCENE = MUG + [("box", (-0.16, -0.02, 0.0), (-0.08, 0.06, 0.06), (40, 60, 200), (2, 1)),
               ("cyl", (0.14, -0.04), 0.03, 0.12, (60, 170, 60), (3, 1)),
               ("box", (-0.04, -0.12, 0.0), (0.10, -0.10, 0.015), (30, 30, 30), (4, 1))]  # a flat bar


@pytest.mark.parametrize("pose", [True, False], ids=["camera_pose", "ransac"])
def test_clean_frame_every_object_is_one_instance(pose):
    rgb, depth, T, inst, _ = render(SCENE)
    seg = segment_tabletop(rgb, depth, K, T if pose else None)
    assert seg.support_source == ("camera_pose" if pose else "plane_fit")
    sc = score_instances(seg.instances, inst)
    assert all(o["found"] for o in sc["objects"].values()), sc
    assert sc["under_instances"] == 0
    assert seg.instances.dtype == np.uint16 and len(seg.ids) == 4


def test_sensor_noise_holes_and_ramps():
    rgb, depth, T, inst, _ = render(SCENE, noise_m=0.003, holes=0.05, ramp_px=5, seed=3)
    assert (depth == 0).mean() > 0.02
    seg = segment_tabletop(rgb, depth, K, None)
    sc = score_instances(seg.instances, inst)
    found = [o["found"] for o in sc["objects"].values()]
    assert sum(found) >= 4, sc
    # the table is not an instance: what is segmented lies on objects
    assert ((seg.instances > 0) & (inst == 0)).sum() < 0.5 * (inst > 0).sum()


def test_objects_that_touch_in_the_image_are_two():
    # a low box in front of a tall one 12 mm behind it (the benchmark's placement margin): in the
    # image they touch, across a depth step
    objs = [("box", (-0.04, -0.06, 0.0), (0.04, -0.012, 0.04), (200, 40, 40), (1, 1)),
            ("box", (-0.03, 0.0, 0.0), (0.03, 0.05, 0.12), (40, 60, 200), (2, 1))]
    rgb, depth, T, inst, _ = render(objs)
    seg = segment_tabletop(rgb, depth, K, T)
    sc = score_instances(seg.instances, inst)
    assert all(o["found"] for o in sc["objects"].values()), sc


def test_part_proposals_hold_the_handle():
    rgb, depth, T, inst, part = render(MUG)
    seg = segment_tabletop(rgb, depth, K, T)
    handle = (inst == 1) & (part == 2)
    best, used = part_ceiling({i: [p.mask for p in ps] for i, ps in seg.parts.items()}, seg.instances,
                              inst == 1, handle)
    assert used and best >= 0.5, best
    kinds = [p.kind for p in seg.parts[used]]
    assert kinds[0] == "whole" and len(kinds) >= 3
    for p in seg.parts[used]:  # every proposal lies inside its instance
        assert not (p.mask & ~seg.mask(used)).any()


GREEN_HANDLE_MUG = [MUG[0], ("box",) + MUG[1][1:3] + ((40, 170, 40), (1, 2))]
PAN = [("cyl", (0.0, 0.06), 0.06, 0.03, (40, 40, 45), (1, 1)),
       ("box", (-0.012, -0.10, 0.012), (0.012, 0.0, 0.024), (60, 180, 60), (1, 2))]


@pytest.mark.parametrize("noisy", [False, True], ids=["clean", "sensor"])
@pytest.mark.parametrize("objs", [GREEN_HANDLE_MUG, PAN], ids=["mug", "pan"])
def test_a_handle_of_its_own_colour_is_a_proposal_of_the_body(objs, noisy):
    # a handle of another colour is either merged (then its colour region is a proposal) or kept
    # apart and attached to the body (then it is offered whole among the body's proposals)
    kw = dict(noise_m=0.003, holes=0.05, ramp_px=5, seed=3) if noisy else {}
    rgb, depth, T, inst, part = render(objs, **kw)
    seg = segment_tabletop(rgb, depth, K, T)
    handle = (inst == 1) & (part == 2)
    best, used = part_ceiling({i: [p.mask for p in ps] for i, ps in seg.parts.items()}, seg.instances,
                              inst == 1, handle)
    assert best >= 0.7, (best, seg.attached)
    top = max(seg.parts[used], key=lambda p: iou(p.mask, handle))
    assert top.kind in ("colour", "attached"), top.kind
    # without the colour regions and the attached instances no proposal of the body holds the handle
    bare = segment_tabletop(rgb, depth, K, T, SegmenterConfig(max_attached=0, chroma_edge=5.0))
    assert not any(p.kind in ("colour", "attached") for ps in bare.parts.values() for p in ps)


def test_attached_instances_are_symmetric_whole_proposals():
    rgb, depth, T, inst, part = render(GREEN_HANDLE_MUG)
    seg = segment_tabletop(rgb, depth, K, T)
    assert seg.attached, "the green handle is not attached to the red body"
    for i, js in seg.attached.items():
        for j in js:
            assert i in seg.attached[j]
            att = [p for p in seg.parts[i] if p.kind == "attached" and p.axis == f"instance {j}"]
            assert len(att) == 1 and np.array_equal(att[0].mask, seg.mask(j))
        assert seg.parts[i][0].kind == "whole"
    assert {d["id"]: d["attached"] for d in seg.describe()} == {i: seg.attached.get(i, []) for i in seg.ids}
    none = segment_tabletop(rgb, depth, K, T, SegmenterConfig(max_attached=0))
    assert not any(p.kind == "attached" for ps in none.parts.values() for p in ps)


def test_an_isolated_pan_and_its_handle_are_one_object():
    # alone on the table (an island of two segments), a handle of its own colour that touches the
    # pan at its end joins it; without the island rule it is only attached
    rgb, depth, T, inst, _ = render(PAN)
    seg = segment_tabletop(rgb, depth, K, T)
    assert len(seg.ids) == 1 and score_instances(seg.instances, inst)["objects"][1]["best_iou"] > 0.9
    apart = segment_tabletop(rgb, depth, K, T, SegmenterConfig(island_pairs=False))
    assert len(apart.ids) == 2 and apart.attached == {1: [2], 2: [1]}


@pytest.mark.parametrize("height_m, one", [(0.008, True), (0.05, False)], ids=["flat", "tall"])
def test_two_flat_pieces_a_few_pixels_apart_are_one_object(height_m, one):
    # rings and blades 6 mm apart (a gap of a few pixels): flat on the table, the blade pointing at
    # the rings, they are one object; two tall blocks that far apart stay two
    objs = [("box", (-0.03, -0.03, 0.0), (0.01, 0.01, height_m), (30, 140, 40), (1, 1)),
            ("box", (0.016, -0.006, 0.0), (0.11, 0.006, height_m), (190, 190, 205), (1, 2))]
    rgb, depth, T, inst, _ = render(objs)
    seg = segment_tabletop(rgb, depth, K, T)
    assert len(seg.ids) == (1 if one else 2)
    assert len(segment_tabletop(rgb, depth, K, T, SegmenterConfig(island_gap_px=0)).ids) == 2


def test_the_waist_of_a_profile_is_the_stem():
    from affordgrasp.segmentation.parts import _waist

    rng = np.random.default_rng(0)
    h = np.concatenate([rng.uniform(0, 0.01, 400), rng.uniform(0.01, 0.05, 120), rng.uniform(0.05, 0.13, 900)])
    half = np.concatenate([np.full(400, 0.035), np.full(120, 0.005), np.linspace(0.01, 0.04, 900)])
    w = rng.uniform(-1, 1, len(h)) * half
    sel = _waist(h, w, 26)
    stem = (h >= 0.01) & (h < 0.05)
    assert sel is not None and iou(sel, stem) >= 0.7
    assert _waist(h, rng.uniform(-0.03, 0.03, len(h)), 26) is None  # a straight cylinder has no waist


def test_the_waist_core_drops_ramp_points_off_the_stem_axis():
    from affordgrasp.segmentation.parts import _waist_core

    # a stem band (heights 1-5 cm) holding the stem (3 mm half-width about w = 1 cm) and, in the same
    # band, 40 points a sensor's edge ramps put there from the bowl's underside and the foot
    rng = np.random.default_rng(1)
    h = np.concatenate([rng.uniform(0, 0.01, 300), rng.uniform(0.01, 0.05, 120), rng.uniform(0.01, 0.05, 40)])
    w = np.concatenate([rng.uniform(-0.035, 0.035, 300), rng.uniform(-0.003, 0.003, 120),
                        rng.choice([-1, 1], 40) * rng.uniform(0.01, 0.03, 40)]) + 0.01
    band = h >= 0.01
    stem = np.zeros(len(h), bool)
    stem[300:420] = True
    core = _waist_core(band, h, w, 0.005)
    assert iou(core, stem) == 1.0 and iou(band, stem) == 0.75
    assert not _waist_core(band, h, w, 0.001)[300:].all()  # a narrower radius keeps less


def test_an_elongated_neighbour_touching_at_its_end_is_attached():
    from affordgrasp.segmentation.joining import end_attachments

    L = np.zeros((60, 90), np.int32)
    L[10:40, 5:35] = 1  # a pan
    L[22:27, 35:80] = 2  # its handle, meeting it end on
    z = np.full(L.shape, 0.5, np.float32)
    ok = np.ones(L.shape, bool)
    assert end_attachments(L, z, ok, 2.0, 0.015, 3) == [(1, 2)]
    step = z.copy()
    step[L == 2] = 0.47  # 3 cm nearer: a bar lying across, not attached
    assert end_attachments(L, step, ok, 2.0, 0.015, 3) == []
    side = np.zeros_like(L)
    side[10:40, 5:35] = 1
    side[40:44, 5:35] = 2  # a bar along the pan's side: touches along its length, not at its end
    assert end_attachments(side, z, ok, 2.0, 0.015, 3) == []
    assert end_attachments(L, z, np.zeros_like(ok), 2.0, 0.015, 3) == []  # no depth: nothing to test
    # no depth at the contact (a scissors' thin dark rings): two pieces that both lie flat pass
    lost = ok.copy()
    lost[20:29, 33:38] = False
    flat = np.where(L > 0, 0.01, np.nan).astype(np.float32)
    assert end_attachments(L, z, lost, 2.0, 0.015, 3, heights=flat) == [(1, 2)]
    tall = np.where(L == 1, 0.08, flat).astype(np.float32)
    assert end_attachments(L, z, lost, 2.0, 0.015, 3, heights=tall) == []
    assert end_attachments(L, z, lost, 2.0, 0.015, 3) == []


def test_an_attached_piece_joins_the_region_of_its_colour():
    from affordgrasp.segmentation.tabletop import _with_own_colour

    labels = np.zeros((40, 40), np.int32)
    labels[10:30, 5:25] = 1  # a kettle's body, its handle's posts (region 3) inside it
    labels[4:10, 5:25] = 2  # the handle's bar, cut off
    regions = np.where(labels == 1, 1, 0)
    regions[10:14, 5:8] = 3
    regions[10:14, 22:25] = 3
    green, grey = (0.2, 0.6), (0.33, 0.33)
    reg_chroma = np.array([(0, 0), grey, (0, 0), green], np.float32)
    inst_chroma = np.array([(0, 0), grey, green], np.float32)
    props = _with_own_colour(1, labels, regions, reg_chroma, inst_chroma, [2], [], 0.05, 3)
    assert len(props) == 1 and props[0].kind == "attached"
    assert np.array_equal(props[0].mask, (labels == 2) | (regions == 3))
    other = np.array([(0, 0), grey, (0.6, 0.2)], np.float32)  # a red neighbour: no region of its colour
    assert _with_own_colour(1, labels, regions, reg_chroma, other, [2], [], 0.05, 3) == []


def test_proposals_of_a_flat_mask_with_no_depth():
    m = np.zeros((H, W), bool)
    m[100:110, 40:200] = True
    m[95:115, 150:200] = True  # a head at one end of a handle
    z = np.zeros((H, W), np.float32)
    props = propose_parts(m, z, K, _camera())
    assert props[0].kind == "whole" and props[0].pixels == m.sum()
    head = np.zeros_like(m)
    head[95:115, 150:200] = True
    assert max(iou(p.mask, head) for p in props) >= 0.5


def test_parts_image_bits_and_bad_inputs():
    rgb, depth, T, inst, _ = render(MUG)
    seg = segment_tabletop(rgb, depth, K, T)
    img = seg.parts_image(1)
    assert img.dtype == np.uint16
    assert ((img & 1) > 0).sum() == seg.mask(1).sum()  # bit 0 = the whole instance
    for k, p in enumerate(seg.parts[1]):
        assert np.array_equal((img >> k) & 1 == 1, p.mask)
    from affordgrasp.errors import ConfigError, InputError

    with pytest.raises(InputError):
        segment_tabletop(rgb[:10], depth, K, T)
    with pytest.raises(ConfigError):
        SegmenterConfig(ramp_window_px=4)
    with pytest.raises(InputError):  # no table: a wall of noise
        segment_tabletop(rgb, np.random.default_rng(0).uniform(0.3, 3, (H, W)).astype(np.float32), K, None)


def test_segment_cli(tmp_path):
    from affordgrasp.cli import main
    from affordgrasp.types import save_camera_json

    rgb, depth, T, inst, _ = render(SCENE)
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(tmp_path / "depth.png")
    save_camera_json(tmp_path / "camera.json", K, None)
    out = tmp_path / "out"
    rc = main(["segment", "--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / "depth.png"),
               "--camera", str(tmp_path / "camera.json"), "--out", str(out)])
    assert rc == 0
    lab = np.asarray(Image.open(out / "instances.png"))
    assert lab.dtype == np.uint16 and lab.shape == (H, W)
    ids = [int(i) for i in np.unique(lab) if i]
    assert len(ids) == 4
    doc = json.loads((out / "segments.json").read_text())
    for i in ids:
        p = np.asarray(Image.open(out / "parts" / f"{i}.png"))
        kinds = [q["kind"] for q in next(d for d in doc["instances"] if d["id"] == i)["parts"]]
        own = sum(1 << k for k, kind in enumerate(kinds) if kind != "attached")
        assert p.dtype == np.uint16 and not (((p & own) > 0) & (lab != i)).any()
        assert ((p & 1) > 0).sum() == (lab == i).sum()
    doc = json.loads((out / "segments.json").read_text())
    assert [d["id"] for d in doc["instances"]] == ids and doc["support"] == "plane_fit"
    assert (out / "overlay.png").exists()
    rc = main(["segment", "--rgb", str(tmp_path / "rgb.png"), "--depth", str(tmp_path / "nope.png"),
               "--camera", str(tmp_path / "camera.json"), "--out", str(out)])
    assert rc == 2
