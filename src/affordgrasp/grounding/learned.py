"""Learned part segmenter (grounder ``learned``): RGB-D in, per-pixel (category, part) out.

The network (:class:`PartSegNet`) is a small fully convolutional encoder-decoder with additive
skips. It sees the frame subsampled by :data:`DOWNSAMPLE` (320x240 for the benchmark's 640x480):
three colour channels, the depth relative to the frame's median depth (in units of
:data:`DEPTH_SCALE_M`) and a valid-depth channel, and predicts one of the classes of
:mod:`affordgrasp.grounding.classes` per pixel.

Grounding follows the paper's two steps. **Objects**: pixels whose background probability is
under one half, cut at depth discontinuities (neighbours more than :data:`DEPTH_EDGE_M` apart),
form connected components; each component takes the category with most pixels (with
:data:`SPLIT_SHARE` set, a second category holding that share splits it; off by default), and
pieces of one category that touch are joined again (a wine glass's bowl overhangs its stem by
more than the depth step). Asked for a category that no object is mostly taken for, the
grounder takes an object that holds it as a second guess: at least :data:`SECONDARY_SHARE` of the
pixels, or one connected piece of :data:`LABEL_PIECE_PX` pixels (its label says so). The chosen
object's region keeps only the pixels the network gives the asked category at least
:data:`REGION_MIN_PROB` (objects touching in the image form one component). **Part**: inside
that region every pixel takes the most probable part of the object's category (the category's
part probabilities, renormalised), and the asked part is kept (sought over the whole instance
when the region holds none of it). Masks are upsampled to the frame's resolution
(bilinear on the working-grid masks, threshold one half). Scores: ``object`` is the mean category
probability over the object's pixels, ``part`` the mean renormalised part probability over the
part's pixels (0 when the part is not seen), plus ``object_pixels`` / ``part_pixels``. The
grounding's ``part_confidence`` is the renormalised probability of the asked part per pixel at the
frame's resolution near the object (``upsampling.part_confidence_map``): the ``ours`` selector can
keep the fingers on its confident pixels.

:meth:`LearnedGrounder.perceive` lists the objects found (category, pixels, confidence): the
benchmark gives these labels to the reasoner instead of the simulator's (``candidates_source``
``"perceived"``). The last frame's network output is cached, so perceive-then-ground runs the
network once.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import GroundingError, InputError, PartGroundingError
from ..registry import configure
from ..types import Affordance, Grounding, Observation
from .classes import BACKGROUND, CLASSES, OBJECT_CATEGORIES, class_names
from .upsampling import part_confidence_map
from .upsampling import upsample as _upsample
from .upsampling import upsample_mask as _upsample_mask

#: Subsampling from the frame to the network's working grid.
DOWNSAMPLE = 2
#: Depth channel: (depth - median depth of the frame) / DEPTH_SCALE_M, clipped to +-DEPTH_CLIP.
DEPTH_SCALE_M = 0.1
DEPTH_CLIP = 4.0
#: Neighbouring working-grid pixels further apart than this in depth belong to different objects.
DEPTH_EDGE_M = 0.02
#: A second category with at least this share of a component's pixels splits it (None: never; on held-out
#: seeds splitting cost more, by cutting objects whose parts the network takes for another category, than it
#: gained on touching objects, which the scene generator keeps 12 mm apart).
SPLIT_SHARE: float | None = None
#: Asked for a category no object is mostly taken for, ground the object with at least this share of it.
SECONDARY_SHARE = 0.3
#: Objects smaller than this on the working grid (pixels) are ignored.
MIN_OBJECT_PX = 20
#: Grounding keeps of the chosen object's region the pixels the network gives the asked category at
#: least this probability (neighbours that a connected component joined to it have almost none).
REGION_MIN_PROB = 0.05
#: ... and, of those, the pieces of at least this many working-grid pixels (stray pixels elsewhere).
REGION_MIN_PIECE_PX = 10
#: A connected piece of another category this large (working-grid pixels) inside an object makes that
#: category a second guess of the object, whatever its share (a spoon joined to a box it touches).
LABEL_PIECE_PX = 150
CHECKPOINT_FORMAT = "affordgrasp-part-segmenter"
CHECKPOINT_VERSION = 1
#: The weights shipped in the package.
DEFAULT_WEIGHTS = Path(__file__).resolve().parent.parent / "data" / "grounder" / "segmenter.pt"
#: Channel widths of the shipped network (stem, then the four encoder stages).
DEFAULT_WIDTHS = (8, 24, 40, 64, 96)


def to_working(a: np.ndarray, downsample: int = DOWNSAMPLE) -> np.ndarray:
    """Nearest-neighbour subsampling of an (H, W, ...) array to the network's working grid."""
    d = int(downsample)
    return np.ascontiguousarray(a[d // 2::d, d // 2::d])


def network_input(rgb: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(5, h, w) float32 network input from working-grid RGB (uint8) and depth (metres; 0/NaN = none)."""
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0)
    valid = depth > 0
    sample = depth[::4, ::4]
    sample = sample[sample > 0]
    med = float(np.median(sample)) if sample.size else (float(np.median(depth[valid])) if valid.any() else 1.0)
    rel = np.where(valid, np.clip((depth - med) / DEPTH_SCALE_M, -DEPTH_CLIP, DEPTH_CLIP), 0.0)
    x = np.empty((5,) + depth.shape, dtype=np.float32)
    x[:3] = np.moveaxis(np.asarray(rgb, dtype=np.float32), -1, 0) / 255.0 - 0.5
    x[3] = rel
    x[4] = valid
    return x


def build_network(widths=DEFAULT_WIDTHS, n_classes: int | None = None):
    """A :class:`PartSegNet` (torch is imported here, so importing this module stays light)."""
    import torch
    from torch import nn

    n_classes = len(CLASSES) if n_classes is None else int(n_classes)

    def block(cin, cout, stride=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True))

    class PartSegNet(nn.Module):
        """Encoder (stride 1, 2, 4, 8, 16) and a decoder with additive skips back to stride 1."""

        def __init__(self):
            super().__init__()
            w0, w1, w2, w3, w4 = (int(w) for w in widths)
            self.widths = (w0, w1, w2, w3, w4)
            self.e0 = block(5, w0)
            self.e1 = block(w0, w1, 2)
            self.e2 = nn.Sequential(block(w1, w2, 2), block(w2, w2))
            self.e3 = nn.Sequential(block(w2, w3, 2), block(w3, w3))
            self.e4 = nn.Sequential(block(w3, w4, 2), block(w4, w4))
            self.l3, self.l2 = nn.Conv2d(w4, w3, 1), nn.Conv2d(w3, w2, 1)
            self.l1, self.l0 = nn.Conv2d(w2, w1, 1), nn.Conv2d(w1, w0, 1)
            self.d3, self.d2, self.d1, self.d0 = block(w3, w3), block(w2, w2), block(w1, w1), block(w0, w0)
            self.head = nn.Conv2d(w0, n_classes, 1)

        @staticmethod
        def _up(x, like):
            return nn.functional.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)

        def forward(self, x):
            s0 = self.e0(x)
            s1 = self.e1(s0)
            s2 = self.e2(s1)
            s3 = self.e3(s2)
            y = self.e4(s3)
            y = self.d3(self._up(self.l3(y), s3) + s3)
            y = self.d2(self._up(self.l2(y), s2) + s2)
            y = self.d1(self._up(self.l1(y), s1) + s1)
            y = self.d0(self._up(self.l0(y), s0) + s0)
            return self.head(y)

    torch.manual_seed(0)
    return PartSegNet()


def save_checkpoint(path, net, meta: dict[str, Any], extra: dict[str, Any] | None = None) -> None:
    """Write the network, its class list and ``meta`` (data, seeds, command, scores) to ``path``."""
    import torch

    doc = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "classes": class_names(),
           "widths": list(net.widths), "downsample": DOWNSAMPLE, "state_dict": net.state_dict(), "meta": meta}
    doc.update(extra or {})
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(doc, tmp)
    tmp.replace(path)


def read_checkpoint(path) -> dict[str, Any]:
    """The checkpoint document at ``path``; InputError (one line) when it is missing or not one."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise InputError(f"grounder weights not found: {path}")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means "not a checkpoint"
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise InputError(f"{path} is not a readable grounder checkpoint ({first})") from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path} is not an affordgrasp part-segmenter checkpoint")
    if doc.get("version") != CHECKPOINT_VERSION:
        raise InputError(f"{path}: checkpoint version {doc.get('version')!r}, this affordgrasp reads "
                         f"version {CHECKPOINT_VERSION}")
    if list(doc.get("classes") or []) != class_names():
        raise InputError(f"{path} was trained on another class list than this affordgrasp's "
                         f"({len(doc.get('classes') or [])} vs {len(CLASSES)} classes)")
    return doc


def load_network(path=None):
    """(network in eval mode, checkpoint document) from ``path`` (default: the shipped weights)."""
    doc = read_checkpoint(DEFAULT_WEIGHTS if path is None else path)
    net = build_network(doc["widths"])
    try:
        net.load_state_dict(doc["state_dict"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise InputError(f"grounder checkpoint {path or DEFAULT_WEIGHTS}: weights do not fit the network "
                         f"({str(e).splitlines()[0][:160]})") from None
    net.eval()
    _fold_batch_norm(net)
    import torch

    # channels-last: faster small convolutions on CPU, and the logits come out (h, w, classes)-contiguous
    net = net.to(memory_format=torch.channels_last)
    return net, doc


def _fold_batch_norm(net) -> None:
    """Fold every eval-mode BatchNorm into the convolution before it (same outputs, fewer passes)."""
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for module in net.modules():
        if isinstance(module, nn.Sequential):
            kids = list(module)
            for i in range(len(kids) - 1):
                if isinstance(kids[i], nn.Conv2d) and isinstance(kids[i + 1], nn.BatchNorm2d):
                    module[i] = fuse_conv_bn_eval(kids[i], kids[i + 1])
                    module[i + 1] = nn.Identity()


#: :meth:`LearnedGrounder.expected_place`: window (working-grid pixels), least mean probability in it
EXPECT_WINDOW_PX, EXPECT_MIN_PROB = 9, 0.05


@dataclass
class PerceivedObject:
    """One object instance the segmenter found (masks on the working grid)."""

    category: str
    mask: np.ndarray
    confidence: float
    #: share of the object's pixels whose most probable category is each category (the object's own included)
    shares: dict[str, float] = field(default_factory=dict)
    #: for each other category with at least :data:`LABEL_PIECE_PX` pixels in the object, the size of
    #: its largest 8-connected piece (working-grid pixels): a small object joined to a large
    #: neighbour is such a piece
    pieces: dict[str, int] = field(default_factory=dict)

    def holds(self, category: str, share: float, piece_px: int) -> bool:
        """Whether the object holds ``category`` as a second guess: at least ``share`` of its
        pixels, or one connected piece of at least ``piece_px`` pixels (0: no piece test)."""
        return (self.shares.get(category, 0.0) >= share
                or (piece_px > 0 and self.pieces.get(category, 0) >= piece_px))

    @property
    def pixels(self) -> int:
        return int(self.mask.sum())


def _category_matrix() -> np.ndarray:
    """(n_classes, 1 + n_categories) 0/1 matrix summing class probabilities per category (column 0 background)."""
    m = np.zeros((len(CLASSES), 1 + len(OBJECT_CATEGORIES)), dtype=np.float32)
    m[0, 0] = 1.0
    for i, (cat, _) in enumerate(CLASSES[1:], start=1):
        m[i, 1 + OBJECT_CATEGORIES.index(cat)] = 1.0
    return m


_CAT_MATRIX = _category_matrix()


def _depth_cuts(depth: np.ndarray, edge_m: float = DEPTH_EDGE_M) -> np.ndarray:
    """(h, w) bool: pixels with a valid neighbour more than ``edge_m`` nearer (the far side of a step is cut)."""
    d = np.nan_to_num(depth.astype(np.float32), nan=0.0)
    cut = np.zeros(d.shape, dtype=bool)
    for a, b in ((d[:, 1:], d[:, :-1]), (d[1:, :], d[:-1, :])):
        ok = (a > 0) & (b > 0)
        step = ok & (np.abs(a - b) > edge_m)
        far_a = step & (a > b)
        far_b = step & (b > a)
        if a.shape[1] != d.shape[1]:  # horizontal pairs
            cut[:, 1:] |= far_a
            cut[:, :-1] |= far_b
        else:
            cut[1:, :] |= far_a
            cut[:-1, :] |= far_b
    return cut


def find_objects(probs: np.ndarray, depth: np.ndarray, split_share: float | None = SPLIT_SHARE
                 ) -> list[PerceivedObject]:
    """Object instances from class probabilities (h, w, n_classes) and working-grid depth (h, w).

    ``split_share``: a second category with this share of a component splits it (None: never)."""
    from scipy import ndimage

    catp = probs @ _CAT_MATRIX  # (h, w, 1 + n_cat): background, then each category
    fg = catp[..., 0] < 0.5
    comp, n = ndimage.label(fg & ~_depth_cuts(depth))
    found: list[PerceivedObject] = []
    if n == 0:
        return found
    best = np.zeros(fg.shape, dtype=np.int64)
    best[fg] = np.argmax(catp[fg][:, 1:], axis=-1)
    sizes = np.bincount(comp.ravel(), minlength=n + 1)
    for k, sl in enumerate(ndimage.find_objects(comp), start=1):
        if sl is None or sizes[k] < MIN_OBJECT_PX:
            continue
        region = np.zeros(fg.shape, dtype=bool)
        region[sl] = comp[sl] == k
        counts = np.bincount(best[region], minlength=len(OBJECT_CATEGORIES))
        share = counts / counts.sum()
        keep = [] if split_share is None else [
            int(c) for c in np.argsort(-share) if share[c] >= split_share and counts[c] >= MIN_OBJECT_PX]
        if not keep:
            keep = [int(np.argmax(counts))]
        if len(keep) == 1:
            parts = {keep[0]: region}
        else:
            sub = np.argmax(catp[..., 1 + np.asarray(keep)], axis=-1)
            parts = {c: region & (sub == j) for j, c in enumerate(keep)}
        for c, m in parts.items():
            if m.sum() < MIN_OBJECT_PX:
                continue
            n_c = np.bincount(best[m], minlength=len(OBJECT_CATEGORIES))
            sh = n_c / m.sum()
            found.append(PerceivedObject(OBJECT_CATEGORIES[c], m, float(catp[..., 1 + c][m].mean()),
                                         {OBJECT_CATEGORIES[i]: float(sh[i]) for i in np.nonzero(sh)[0]},
                                         _largest_pieces(m, best, n_c, c)))
    found = _merge_touching(found)
    found.sort(key=lambda o: -o.pixels)
    return found


def _largest_pieces(mask: np.ndarray, best: np.ndarray, counts: np.ndarray, own: int) -> dict[str, int]:
    """Largest 8-connected piece (pixels) of each category other than ``own`` that has at least
    :data:`LABEL_PIECE_PX` pixels in ``mask`` (``best``: per-pixel category index, ``counts``: its
    pixel counts in the mask)."""
    from scipy import ndimage

    out: dict[str, int] = {}
    for c in np.nonzero(counts >= LABEL_PIECE_PX)[0]:
        if c == own:
            continue
        lab, n = ndimage.label(mask & (best == c), structure=np.ones((3, 3), dtype=bool))
        out[OBJECT_CATEGORIES[c]] = int(np.bincount(lab.ravel())[1:].max()) if n else 0
    return out


def _merge_touching(found: list[PerceivedObject]) -> list[PerceivedObject]:
    """Join pieces of one category that touch across a cut (within 2 pixels): a wine glass's bowl
    overhangs its stem by more than the depth step; two touching objects of one category become one."""
    from scipy import ndimage

    out: list[PerceivedObject] = []
    for cat in dict.fromkeys(o.category for o in found):
        pieces = [o for o in found if o.category == cat]
        if len(pieces) == 1:
            out.append(pieces[0])
            continue
        union = np.zeros(pieces[0].mask.shape, dtype=bool)
        for o in pieces:
            union |= o.mask
        # dilating the union by one pixel joins pieces at most 2 pixels apart
        groups, _ = ndimage.label(ndimage.binary_dilation(union, structure=np.ones((3, 3), dtype=bool)),
                                  structure=np.ones((3, 3), dtype=bool))
        by_group: dict[int, list[PerceivedObject]] = {}
        for o in pieces:
            by_group.setdefault(int(groups[o.mask][0]), []).append(o)
        for members in by_group.values():
            n = np.array([o.pixels for o in members], dtype=float)
            mask = np.logical_or.reduce([o.mask for o in members])
            conf = float(np.dot(n, [o.confidence for o in members]) / n.sum())
            shares = {c: float(sum(o.shares.get(c, 0.0) * k for o, k in zip(members, n)) / n.sum())
                      for c in {c for o in members for c in o.shares}}
            pieces = {c: max(o.pieces.get(c, 0) for o in members) for c in {c for o in members for c in o.pieces}}
            out.append(PerceivedObject(cat, mask, conf, shares, pieces))
    return out


def own_region(mask: np.ndarray, want_p: np.ndarray, min_prob: float,
               min_piece_px: int = REGION_MIN_PIECE_PX) -> np.ndarray:
    """The pixels of an object's ``mask`` (working grid) that belong to the asked category: those
    whose probability ``want_p`` of it is at least ``min_prob``, in 8-connected pieces of at least
    ``min_piece_px`` pixels. ``min_prob`` 0, or nothing left, gives ``mask`` unchanged."""
    from scipy import ndimage

    if min_prob <= 0.0:
        return mask
    keep = mask & (want_p >= min_prob)
    pieces, n = ndimage.label(keep, structure=np.ones((3, 3), dtype=bool))
    if n:
        big = np.bincount(pieces.ravel(), minlength=n + 1) >= min_piece_px
        big[0] = False
        keep = big[pieces]
    return keep if keep.any() else mask


@dataclass(frozen=True)
class LearnedGrounderConfig:
    """Options of :class:`LearnedGrounder`."""

    #: checkpoint path (default None: the weights shipped in the package,
    #: ``affordgrasp/data/grounder/segmenter.pt``, see its MODEL_CARD.md)
    weights: str | Path | None = None
    #: torch intra-op threads of the forward pass (count; None: leave torch's setting)
    threads: int | None = None
    #: :meth:`LearnedGrounder.labels` also lists a category that holds at least this share of some
    #: object's pixels without being its majority (what a detector's second guess hands the
    #: reasoner: a cup half taken for a mug is listed as both, and ``ground`` finds it by that
    #: share); 1.0 = the majority category of each object only
    label_share: float = SECONDARY_SHARE
    #: ... or that forms one connected piece of at least this many working-grid pixels inside an
    #: object (a small object the components joined to a large neighbour; 0 = shares only)
    label_piece_px: int = LABEL_PIECE_PX
    #: the object's region is cut down to the pixels whose probability of the asked category is at
    #: least this (0 = the whole connected component, as found): objects that touch in the image
    #: form one component, and without the cut the part step hands the neighbour's pixels to the
    #: asked object's parts
    region_min_prob: float = REGION_MIN_PROB
    #: also give the grounding's per-pixel ``part_confidence`` (about 3 ms a frame): the ``ours``
    #: selector's ``confident_*`` options use it, and do nothing without it
    confidence_map: bool = False
    #: the part step divides the part probabilities by the training's class weights to this power
    #: (0 = off; 1 undoes the weighting): trained with rare classes weighted up, the network leans to
    #: a rare part where two parts meet (a stem 2.8, a bowl 0.6). Needs ``meta["class_weights"]``
    part_prior_power: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.part_prior_power) <= 2.0:
            raise InputError(f"part_prior_power must be in [0, 2], got {self.part_prior_power}")
        if not 0.0 < float(self.label_share) <= 1.0:
            raise InputError(f"label_share must be in (0, 1], got {self.label_share}")
        if int(self.label_piece_px) < 0:
            raise InputError(f"label_piece_px must be >= 0, got {self.label_piece_px}")
        if not 0.0 <= float(self.region_min_prob) < 1.0:
            raise InputError(f"region_min_prob must be in [0, 1), got {self.region_min_prob}")


class LearnedGrounder:
    """Grounding with the learned part segmenter (CPU, one thread is enough). Options:
    :class:`LearnedGrounderConfig` (as keywords, or ``config=``; ``weights`` may also come first,
    by position).
    """

    name = "learned"
    config_class = LearnedGrounderConfig

    def __init__(self, weights: str | Path | None = None, config: LearnedGrounderConfig | None = None,
                 **options: Any) -> None:
        if weights is not None:
            options["weights"] = weights
        self.config = cfg = configure(self, config, options)
        self.net, self.checkpoint = load_network(cfg.weights)
        self.weights = str(DEFAULT_WEIGHTS if cfg.weights is None else cfg.weights)
        self.downsample = int(self.checkpoint.get("downsample", DOWNSAMPLE))
        self.threads = cfg.threads
        power, cw = float(cfg.part_prior_power), (self.checkpoint.get("meta") or {}).get("class_weights")
        if power > 0 and (cw is None or len(cw) != len(CLASSES) or min(cw) <= 0):
            raise InputError(f"part_prior_power needs grounder weights that record their class weights "
                             f"(meta['class_weights']); {self.weights} does not")
        self._part_prior = np.asarray(cw, np.float64) ** -power if power > 0 else None
        self._cache: tuple[int, np.ndarray, np.ndarray, list[PerceivedObject]] | None = None

    # ------------------------------------------------------------------ network
    def _key(self, observation: Observation) -> int:
        rgb = np.ascontiguousarray(observation.rgb)
        depth = np.ascontiguousarray(observation.depth_m)
        return zlib.crc32(depth.tobytes(), zlib.crc32(rgb.tobytes())) ^ hash(rgb.shape)

    def probabilities(self, observation: Observation) -> tuple[np.ndarray, np.ndarray, list[PerceivedObject]]:
        """(class probabilities (h, w, n_classes), working depth (h, w), objects found) for a frame."""
        import torch

        key = self._key(observation)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2], self._cache[3]
        rgb = np.asarray(observation.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"learned grounder needs an (H, W, 3) RGB image, got shape {rgb.shape}")
        rgb_w = to_working(rgb, self.downsample)
        depth_w = to_working(np.asarray(observation.depth_m, dtype=np.float32), self.downsample)
        x = torch.from_numpy(network_input(rgb_w, depth_w))[None].contiguous(memory_format=torch.channels_last)
        old = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(int(self.threads))
        try:
            with torch.inference_mode():
                logits = self.net(x)[0].permute(1, 2, 0).contiguous()
                probs = torch.softmax(logits, dim=-1).numpy()
        finally:
            if self.threads:
                torch.set_num_threads(old)
        objects = find_objects(probs, depth_w, SPLIT_SHARE)
        self._cache = (key, probs, depth_w, objects)
        return probs, depth_w, objects

    def perceive(self, observation: Observation) -> list[PerceivedObject]:
        """The object instances found in the frame, largest first."""
        return self.probabilities(observation)[2]

    def labels(self, observation: Observation) -> list[str]:
        """Sorted distinct categories found in the frame (what a detector hands the reasoner): each
        object's majority category, and any other holding ``label_share`` of an object's pixels or
        a connected piece of ``label_piece_px`` pixels in it."""
        objects = self.perceive(observation)
        share, piece = float(self.config.label_share), int(self.config.label_piece_px)
        found = {o.category for o in objects}
        found |= {c for o in objects for c in {*o.shares, *o.pieces} if o.holds(c, share, piece)}
        return sorted(found)

    def instances(self, observation: Observation) -> list[tuple[str, np.ndarray, float]]:
        """The instances found, largest first, each (majority category, mask at the frame's
        resolution, confidence): the multi-action loop's neighbours."""
        shape = observation.depth_m.shape
        return [(o.category, _upsample_mask(o.mask, shape, self.downsample), float(o.confidence))
                for o in self.perceive(observation)]

    def expected_place(self, observation: Observation, category: str, window_px: int = EXPECT_WINDOW_PX,
                       min_prob: float = EXPECT_MIN_PROB) -> tuple[int, int] | None:
        """Where ``category`` most likely is when :meth:`ground` does not find it: the frame pixel
        (row, column) at the centre of the working-grid window of ``window_px`` pixels with the
        highest mean probability of the category (its parts summed), or None when that mean is
        below ``min_prob`` (the network sees it nowhere)."""
        from scipy import ndimage

        from ..labels import normalise_label
        from ..sim.objects import spec_of
        want = normalise_label(category)
        if want not in OBJECT_CATEGORIES:
            return None
        probs = self.probabilities(observation)[0]
        idx = [CLASSES.index((want, p)) for p in spec_of(want).parts]
        mean = ndimage.uniform_filter(probs[..., idx].sum(-1).astype(np.float32), size=int(window_px),
                                      mode="constant")
        r, c = np.unravel_index(int(np.argmax(mean)), mean.shape)
        if float(mean[r, c]) < float(min_prob):
            return None
        d = self.downsample
        H, W = observation.depth_m.shape
        return min(int(r) * d + d // 2, H - 1), min(int(c) * d + d // 2, W - 1)

    # ------------------------------------------------------------------ grounding
    def ground(self, observation: Observation, affordance: Affordance,
               context: dict[str, Any] | None = None) -> Grounding:
        from ..labels import normalise_label
        from ..sim.objects import spec_of

        want = normalise_label(affordance.object)
        if want not in OBJECT_CATEGORIES:
            raise GroundingError(f"the learned grounder knows no object {affordance.object!r}; it segments: "
                                 f"{', '.join(OBJECT_CATEGORIES)}")
        probs, _depth, objects = self.probabilities(observation)
        matches = [o for o in objects if o.category == want]
        secondary = False
        if not matches:  # an object mostly taken for another category but with a large share of this one
            least = min(SECONDARY_SHARE, float(self.config.label_share))  # every label it lists can be grounded
            matches = [o for o in objects if o.holds(want, least, int(self.config.label_piece_px))]
            secondary = bool(matches)
        if not matches:
            seen = sorted({o.category for o in objects})
            raise GroundingError(f"object {affordance.object!r} is not in view; visible: "
                                 f"{', '.join(seen) if seen else '(nothing)'} (learned grounder)")
        parts = list(spec_of(want).parts)
        idx = [CLASSES.index((want, p)) for p in parts]
        want_p = probs[..., idx].sum(-1)
        regions = [own_region(o.mask, want_p, float(self.config.region_min_prob)) for o in matches]
        # the instance with the most of the asked category (its probability summed over the region)
        k = max(range(len(matches)), key=lambda i: float(want_p[regions[i]].sum()))
        obj, region = matches[k], regions[k]
        want_part = normalise_label(affordance.part)
        by_norm = {normalise_label(p): p for p in parts}
        if want_part not in by_norm:
            raise PartGroundingError(f"object {want!r} has no part {affordance.part!r}; its parts: {', '.join(parts)}")
        pp = probs[..., idx]
        if self._part_prior is not None:  # undo (part of) the training's class weighting
            pp = pp * self._part_prior[idx].astype(pp.dtype)
        pp = pp / np.maximum(pp.sum(-1, keepdims=True), 1e-8)
        j = parts.index(by_norm[want_part])
        is_part = np.argmax(pp, axis=-1) == j
        part_w = region & is_part
        if not part_w.any() and region is not obj.mask:
            # the part is not seen among the pixels sure of the category (scissors taken for a knife
            # keep its blades only): the part step runs over the whole instance, as without the cut
            region = obj.mask
            part_w = region & is_part
        shape = observation.depth_m.shape
        object_mask = _upsample_mask(region, shape, self.downsample)
        # the part decided at full resolution from the upsampled part probabilities (thin parts keep their width)
        part_mask = object_mask & (np.argmax(_upsample(pp, shape, self.downsample), axis=-1) == j)
        part_confidence = (part_confidence_map(probs[..., idx], j, object_mask, self.downsample)
                           if self.config.confidence_map else None)
        part_score = float(pp[..., j][part_w].mean()) if part_w.any() else 0.0
        confidence = float(want_p[region].mean())  # the asked category's probability
        return Grounding(
            object_box_xyxy=Grounding.box_from_mask(object_mask),
            object_mask=object_mask,
            part_mask=part_mask,
            scores={"object": confidence, "part": part_score, "object_pixels": float(object_mask.sum()),
                    "part_pixels": float(part_mask.sum())},
            object_label=f"{want} (learned{', seen mostly as ' + obj.category if secondary else ''}, "
                         f"confidence {confidence:.2f})",
            part_label=f"{by_norm[want_part]} (learned{'' if part_mask.any() else ': not seen'})",
            part_confidence=part_confidence,
        )


__all__ = ["BACKGROUND", "LearnedGrounder", "PerceivedObject", "build_network", "find_objects", "load_network",
           "network_input", "read_checkpoint", "save_checkpoint", "to_working"]
