"""From the learned segmenter's working grid to the frame: bilinear upsampling of its outputs, and the
per-pixel confidence of the asked part (``Grounding.part_confidence``)."""

from __future__ import annotations

import numpy as np

#: Off the object, the map takes the nearest object pixel's value within this many frame pixels of the
#: object's box (the pipeline's mask snapping grows the masks by a few pixels).
CONFIDENCE_GROW_PX = 16


def upsample(values: np.ndarray, shape: tuple[int, int], downsample: int) -> np.ndarray:
    """Bilinear upsampling of working-grid (h, w, C) values to the frame ``shape`` (H, W, C)."""
    import torch

    t = torch.from_numpy(np.ascontiguousarray(np.moveaxis(values.astype(np.float32), -1, 0)))[None]
    up = torch.nn.functional.interpolate(t, scale_factor=downsample, mode="bilinear", align_corners=False)[0]
    out = np.zeros(tuple(shape) + (values.shape[-1],), dtype=np.float32)
    h, w = min(shape[0], up.shape[1]), min(shape[1], up.shape[2])
    out[:h, :w] = np.moveaxis(up[:, :h, :w].numpy(), 0, -1)
    return out


def upsample_mask(mask: np.ndarray, shape: tuple[int, int], downsample: int) -> np.ndarray:
    """Bilinear upsampling of a working-grid bool mask to the frame ``shape``, threshold 0.5."""
    import torch

    if not mask.any():
        return np.zeros(shape, dtype=bool)
    t = torch.from_numpy(mask.astype(np.float32))[None, None]
    up = torch.nn.functional.interpolate(t, scale_factor=downsample, mode="bilinear", align_corners=False)[0, 0]
    out = np.zeros(shape, dtype=bool)
    h, w = min(shape[0], up.shape[0]), min(shape[1], up.shape[1])
    out[:h, :w] = up[:h, :w].numpy() >= 0.5
    return out


def part_confidence_map(part_probs: np.ndarray, j: int, object_mask: np.ndarray, downsample: int,
                        grow_px: int = CONFIDENCE_GROW_PX) -> np.ndarray:
    """(H, W) float32 confidence of part ``j`` from the object category's part probabilities on the
    working grid ((h, w, parts), not renormalised): upsampled like :func:`upsample`, then
    renormalised, so that a background pixel (whose renormalised part probabilities mean nothing)
    adds almost nothing to either sum. Only the object's box grown by ``grow_px`` is computed (0
    beyond it); there, off the object, each pixel takes the nearest object pixel's value (the masks
    the pipeline grows over the object's surface are judged as the object's)."""
    from scipy import ndimage

    mask = np.asarray(object_mask, bool)
    H, W = mask.shape
    conf = np.zeros((H, W), dtype=np.float32)
    if not mask.any():
        return conf
    d = int(downsample)
    v, u = np.nonzero(mask)
    r0, r1 = max(int(v.min()) - grow_px, 0), min(int(v.max()) + grow_px + 1, H)
    c0, c1 = max(int(u.min()) - grow_px, 0), min(int(u.max()) + grow_px + 1, W)
    # the working-grid crop, 2 cells wider than the window: its upsampling equals the whole frame's there
    h, w = part_probs.shape[:2]
    a0, a1 = max(r0 // d - 2, 0), min(-(-r1 // d) + 2, h)
    b0, b1 = max(c0 // d - 2, 0), min(-(-c1 // d) + 2, w)
    crop = np.asarray(part_probs[a0:a1, b0:b1], dtype=np.float32)
    up = upsample(crop, ((a1 - a0) * d, (b1 - b0) * d), d)[r0 - a0 * d:r1 - a0 * d, c0 - b0 * d:c1 - b0 * d]
    win = np.clip(up[..., j] / np.maximum(up.sum(-1), 1e-8), 0.0, 1.0).astype(np.float32)
    _, (r, c) = ndimage.distance_transform_edt(~mask[r0:r1, c0:c1], return_distances=True, return_indices=True)
    conf[r0:r1, c0:c1] = win[r, c]
    return conf
