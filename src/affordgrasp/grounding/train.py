"""Training the learned part segmenter from simulator renders.

Data: seeded scenes from :func:`affordgrasp.sim.scenes.make_scene`, with seeds at or above
:data:`TRAIN_SEED_MIN` only. The benchmark draws its scene seeds from ``seed_offset`` ..
``seed_offset + runs - 1`` (default 0..49), far below; :func:`check_training_seeds` refuses any
training seed under the bound, so no benchmark scene is ever trained on (a benchmark run with
``--seed-offset`` of a million or more would overlap: docs/GROUNDER.md says so).

Each training scene varies what a real camera varies, without touching the simulator's own code:
the camera eye and look-at point are jittered by up to :data:`CAMERA_JITTER_M` (through
:class:`~affordgrasp.sim.world.WorldConfig`), the light direction is drawn per scene, the table's
colour is jittered, the depth comes from the ``clean`` or the ``realsense`` sensor profile (half
each; the realsense noise is drawn from the scene seed), and the training loop jitters brightness,
contrast and colour balance per sample. Scenes alternate between the ``single`` and ``clutter``
settings and cycle through the 13 target categories.

Rendered scenes are cached as ``.npz`` shards (working resolution, see
:func:`affordgrasp.grounding.learned.working_grid`) in a data directory, so a second run reuses
them. Training: AdamW, class-weighted cross-entropy, random crops; a checkpoint
(``last.pt``) after every epoch; ``resume=True`` continues from it.
"""

from __future__ import annotations

import json
import math
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .classes import CLASS_INDEX, CLASSES

#: Smallest scene seed used for training data. Benchmark seeds are ``seed_offset .. seed_offset+runs-1``
#: (default 0..49): training seeds never go below this bound (:func:`check_training_seeds`).
TRAIN_SEED_MIN = 1_000_000
#: Held-out validation scenes (reported in the model card) start here, above the training range.
VAL_SEED_MIN = 5_000_000
#: Largest camera eye / target displacement per axis for training scenes (metres).
CAMERA_JITTER_M = 0.03
SHARD_SIZE = 100


def check_training_seeds(seeds) -> None:
    """Raise InputError when any seed is below :data:`TRAIN_SEED_MIN` (it could be a benchmark seed)."""
    bad = [int(s) for s in seeds if int(s) < TRAIN_SEED_MIN]
    if bad:
        raise InputError(f"training scene seed {bad[0]} is below {TRAIN_SEED_MIN:,}: seeds under that are "
                         "reserved for the benchmark (its scenes must never be trained on)")


def scene_plan(index: int, seed_base: int = TRAIN_SEED_MIN) -> tuple[str, str, int]:
    """(setting, category, seed) of training scene ``index``: settings alternate, categories cycle."""
    from ..sim.objects import CATEGORIES

    cats = list(CATEGORIES)
    setting = ("single", "clutter")[index % 2]
    category = cats[(index // 2) % len(cats)]
    seed = seed_base + index
    check_training_seeds([seed])
    return setting, category, seed


def label_map(render) -> np.ndarray:
    """(H, W) uint8 class map (see :mod:`affordgrasp.grounding.classes`) of a :class:`SceneRender`."""
    from ..sim.objects import canonical_category

    lab = np.zeros(render.instance_mask.shape, dtype=np.uint8)
    for (iid, part), m in render.part_masks.items():
        cat = canonical_category(render.labels[iid])
        lab[m] = CLASS_INDEX[(cat, part)]
    return lab


def render_training_scene(index: int, seed_base: int = TRAIN_SEED_MIN, width: int = 640,
                          height: int = 480, sensor: str | None = None):
    """Render training scene ``index`` with a jittered camera, light, table colour and sensor.

    Returns (rgb, depth, label) at the working resolution of a ``width`` x ``height`` frame."""
    import pybullet as p

    from ..sim.scenes import make_scene
    from ..sim.world import WorldConfig
    from .learned import to_working

    setting, category, seed = scene_plan(index, seed_base)
    rng = np.random.default_rng([seed, zlib.crc32(b"grounder-train")])
    base = WorldConfig()
    eye = np.asarray(base.camera_eye) + rng.uniform(-CAMERA_JITTER_M, CAMERA_JITTER_M, 3)
    target = np.asarray(base.camera_target) + rng.uniform(-CAMERA_JITTER_M, CAMERA_JITTER_M, 3)
    if sensor is None:
        sensor = "realsense" if rng.random() < 0.5 else "clean"
    cfg = WorldConfig(image_width=width, image_height=height, sensor=sensor,
                      camera_eye=tuple(eye), camera_target=tuple(target))
    scene = make_scene(setting, category, seed, config=cfg)
    try:
        az, el = rng.uniform(-math.pi, math.pi), rng.uniform(0.6, 1.4)
        scene.world.camera.light_direction = [math.cos(az) * math.cos(el), math.sin(az) * math.cos(el),
                                              math.sin(el) * 2.5]
        tint = np.clip(np.array([0.74, 0.6, 0.45]) * rng.uniform(0.75, 1.2) + rng.uniform(-0.06, 0.06, 3), 0, 1)
        p.changeVisualShape(scene.world.table_id, -1, rgbaColor=[*tint, 1.0], physicsClientId=scene.world.client)
        render = scene.render()
    finally:
        scene.close()
    obs = render.observation
    rgb, depth = to_working(obs.rgb), to_working(obs.depth_m)
    return rgb, depth.astype(np.float16), to_working(label_map(render))


def render_dataset(data_dir, n_scenes: int, seed_base: int = TRAIN_SEED_MIN, progress: bool = True,
                   width: int = 640, height: int = 480, only_shards=None) -> list[Path]:
    """Render (or reuse) ``n_scenes`` training scenes into shards of :data:`SHARD_SIZE` in ``data_dir``.

    ``only_shards``: render only these shard indices (several processes can share the work)."""
    from tqdm import tqdm

    check_training_seeds([seed_base])
    out = Path(data_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create data directory {out}: {e}") from None
    shards = []
    n_shards = math.ceil(n_scenes / SHARD_SIZE)
    bar = tqdm(total=n_scenes, desc="render scenes", unit="scene", disable=not progress)
    for k in range(n_shards):
        lo, hi = k * SHARD_SIZE, min(n_scenes, (k + 1) * SHARD_SIZE)
        path = out / f"shard_{seed_base}_{width}x{height}_{lo:06d}_{hi:06d}.npz"
        if only_shards is not None and k not in only_shards:
            continue
        if not path.is_file():
            rgbs, depths, labels = [], [], []
            for i in range(lo, hi):
                r, d, lab = render_training_scene(i, seed_base, width, height)
                rgbs.append(r)
                depths.append(d)
                labels.append(lab)
                bar.update(1)
            tmp = path.with_suffix(".tmp.npz")
            np.savez_compressed(tmp, rgb=np.stack(rgbs), depth=np.stack(depths), label=np.stack(labels),
                                seeds=np.arange(seed_base + lo, seed_base + hi))
            tmp.replace(path)
        else:
            bar.update(hi - lo)
        shards.append(path)
    bar.close()
    return shards


def load_shards(paths) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {"rgb": [], "depth": [], "label": [], "seeds": []}
    for path in paths:
        with np.load(path) as z:
            for k in parts:
                parts[k].append(z[k])
    data = {k: np.concatenate(v) for k, v in parts.items()}
    check_training_seeds(data["seeds"])
    return data


@dataclass
class TrainConfig:
    """Training settings. crop: (height, width) of the random crops on the working grid (pixels)."""

    epochs: int = 12
    batch: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    crop: tuple[int, int] = (128, 160)
    widths: tuple[int, ...] = (8, 24, 40, 64, 96)
    threads: int = 1
    seed: int = 0
    #: the loss of a pixel where two parts (non-background classes) meet - one of its 8 neighbours has
    #: another non-background label - counts this many times (1 = plain weighted cross-entropy): a
    #: thin part's junctions with the next part (a stem's with the foot and the bowl) are few pixels
    #: among many
    part_edge_weight: float = 1.0


def class_weights(labels: np.ndarray) -> np.ndarray:
    """Per-class loss weights: (frequency / median frequency) ** -0.5, clipped to [0.1, 10]; 1 when unseen."""
    n = len(CLASSES)
    counts = np.bincount(labels.ravel(), minlength=n).astype(np.float64)
    freq = counts / max(counts.sum(), 1.0)
    seen = counts > 0
    med = np.median(freq[seen]) if seen.any() else 1.0
    w = np.ones(n)
    w[seen] = np.clip((freq[seen] / med) ** -0.5, 0.1, 10.0)
    return w.astype(np.float32)


def part_edges(labels):
    """(B, H, W) bool torch tensor: pixels of a non-background class with an 8-neighbour of another
    non-background class (labels: (B, H, W) int64 torch tensor; 0 = background)."""
    import torch

    y = labels
    pad = torch.nn.functional.pad(y, (1, 1, 1, 1), value=0)
    H, W = y.shape[-2:]
    edge = torch.zeros_like(y, dtype=torch.bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy == 1 and dx == 1:
                continue
            nb = pad[:, dy:dy + H, dx:dx + W]
            edge |= (nb != y) & (nb > 0)
    return edge & (y > 0)


class Batches:
    """Random augmented crops from the cached scenes (numpy Generator ``rng``)."""

    def __init__(self, data: dict[str, np.ndarray], cfg: TrainConfig, rng: np.random.Generator):
        from .learned import network_input

        self.rgb, self.depth, self.label = data["rgb"], data["depth"], data["label"]
        self.cfg, self.rng = cfg, rng
        self._input = network_input

    def sample(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        rng, (ch, cw) = self.rng, self.cfg.crop
        lab = self.label[i]
        h, w = lab.shape
        ch, cw = min(ch, h), min(cw, w)
        ys, xs = np.nonzero(lab)
        if len(ys) and rng.random() < 0.85:
            k = int(rng.integers(len(ys)))
            cy, cx = ys[k] + rng.integers(-ch // 3, ch // 3 + 1), xs[k] + rng.integers(-cw // 3, cw // 3 + 1)
        else:
            cy, cx = rng.integers(h), rng.integers(w)
        y0 = int(np.clip(cy - ch // 2, 0, h - ch))
        x0 = int(np.clip(cx - cw // 2, 0, w - cw))
        x = self._input(self.rgb[i], self.depth[i].astype(np.float32))[:, y0:y0 + ch, x0:x0 + cw].copy()
        y = lab[y0:y0 + ch, x0:x0 + cw].astype(np.int64)
        # what a real camera varies: exposure, white balance, contrast, noise; depth scale
        rgb = x[:3] + 0.5
        rgb = rgb * rng.uniform(0.7, 1.3) * rng.uniform(0.9, 1.1, (3, 1, 1))
        mean = rgb.mean()
        rgb = (rgb - mean) * rng.uniform(0.8, 1.2) + mean + rng.normal(0, 0.01, rgb.shape)
        x[:3] = np.clip(rgb, 0, 1) - 0.5
        x[3] *= rng.uniform(0.9, 1.1)
        if rng.random() < 0.5:
            x, y = x[:, :, ::-1].copy(), y[:, ::-1].copy()
        return x, y

    def batch(self, idx) -> tuple[np.ndarray, np.ndarray]:
        xs, ys = zip(*(self.sample(int(i)) for i in idx))
        return np.stack(xs), np.stack(ys)


def pixel_scores(net, data: dict[str, np.ndarray], limit: int | None = None) -> dict[str, Any]:
    """Pixel accuracy and mean IoU over the classes present, full working frames of ``data``."""
    import torch

    from .learned import network_input

    n = len(CLASSES)
    conf = np.zeros((n, n), dtype=np.int64)
    net.eval()
    count = len(data["rgb"]) if limit is None else min(limit, len(data["rgb"]))
    with torch.inference_mode():
        for i in range(count):
            x = torch.from_numpy(network_input(data["rgb"][i], data["depth"][i].astype(np.float32)))[None]
            pred = net(x)[0].argmax(0).numpy().ravel()
            conf += np.bincount(data["label"][i].ravel().astype(np.int64) * n + pred, minlength=n * n).reshape(n, n)
    inter = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - np.diag(conf)
    present = conf.sum(1) > 0
    iou = np.where(union > 0, inter / np.maximum(union, 1), np.nan)
    return {"pixel_accuracy": float(inter.sum() / max(conf.sum(), 1)),
            "mean_iou": float(np.nanmean(iou[present])) if present.any() else float("nan"),
            "scenes": count}


def train(data: dict[str, np.ndarray], out_dir, cfg: TrainConfig, val: dict[str, np.ndarray] | None = None,
          resume: bool = False, progress: bool = True, meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train on cached ``data``; write ``out_dir/last.pt`` (training state) and ``out_dir/model.pt``
    (the grounder checkpoint) after every epoch. Returns the training summary."""
    import torch
    from tqdm import tqdm

    from .learned import build_network, save_checkpoint

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, int(cfg.threads)))
    net = build_network(cfg.widths)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n = len(data["rgb"])
    steps = max(1, n // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps, pct_start=0.15)
    history: list[dict[str, Any]] = []
    start = 0
    state_path = out / "last.pt"
    if resume:  # the same --epochs continues the schedule exactly; more epochs get a new one-cycle (warm restart)
        start, history, same = _resume(state_path, net, opt, sched, cfg)
        if not same and cfg.epochs > start:
            for group in opt.param_groups:
                group.pop("initial_lr", None)
                group.pop("max_lr", None)
                group.pop("min_lr", None)
            sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=(cfg.epochs - start) * steps,
                                                        pct_start=0.15)
    weights = torch.from_numpy(class_weights(data["label"]))
    edge_w = float(cfg.part_edge_weight)
    if edge_w == 1.0:
        loss_fn = torch.nn.CrossEntropyLoss(weight=weights)
    else:
        per_pixel = torch.nn.CrossEntropyLoss(weight=weights, reduction="none")

        def loss_fn(logits, y):
            # the weighted mean as CrossEntropyLoss takes it, with the part junctions' pixels counted edge_w times
            pw = 1.0 + (edge_w - 1.0) * part_edges(y).float()
            return (per_pixel(logits, y) * pw).sum() / (weights[y] * pw).sum()
    t_start = time.perf_counter() - sum(h.get("seconds", 0.0) for h in history)
    recorded_weights = [float(w) for w in weights]  # the checkpoint records them (the grounder's part prior)

    def summary_doc() -> dict[str, Any]:
        return {"config": asdict(cfg), "history": history, "train_scenes": n,
                "wall_seconds": time.perf_counter() - t_start, "class_weights": recorded_weights, **(meta or {})}

    for epoch in range(start, cfg.epochs):
        rng = np.random.default_rng([cfg.seed, epoch])
        batches = Batches(data, cfg, rng)
        order = rng.permutation(n)
        net.train()
        t0, total = time.perf_counter(), 0.0
        bar = tqdm(range(steps), desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="batch", disable=not progress)
        for s in bar:
            x, y = batches.batch(order[s * cfg.batch:(s + 1) * cfg.batch])
            loss = loss_fn(net(torch.from_numpy(x)), torch.from_numpy(y))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
            bar.set_postfix(loss=f"{total / (s + 1):.3f}")
        bar.close()
        entry = {"epoch": epoch + 1, "loss": total / steps, "seconds": time.perf_counter() - t0}
        if val is not None:
            entry["val"] = pixel_scores(net, val)
        history.append(entry)
        torch.save({"epoch": epoch + 1, "model": net.state_dict(), "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(), "history": history, "config": asdict(cfg)}, state_path)
        summary = summary_doc()
        save_checkpoint(out / "model.pt", net, summary)
        (out / "training.json").write_text(json.dumps(summary, indent=2))
    return summary_doc()


def _resume(state_path: Path, net, opt, sched, cfg: TrainConfig) -> tuple[int, list[dict[str, Any]], bool]:
    """Load the training state; returns (epochs done, history, whether --epochs is the state's own)."""
    import torch

    if not state_path.is_file():
        raise InputError(f"--resume: no training state {state_path} to resume from")
    try:
        st = torch.load(state_path, map_location="cpu", weights_only=True)
        if tuple(st["config"]["widths"]) != tuple(cfg.widths):
            raise InputError(f"--resume: {state_path} has network widths {st['config']['widths']}, "
                             f"not {list(cfg.widths)}")
        net.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        same = int(st["config"]["epochs"]) == int(cfg.epochs)
        if same:
            sched.load_state_dict(st["scheduler"])
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - a corrupt state file is a user-facing problem
        raise InputError(f"--resume: {state_path} is not a readable training state ({type(e).__name__})") from None
    return int(st["epoch"]), list(st.get("history") or []), same
