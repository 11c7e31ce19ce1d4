"""Point-cloud operators for PointNet++-style networks, in plain torch / scipy.

Written for :mod:`affordgrasp.grasping.contact_graspnet`; no compiled
extension (torch-cluster, pyg-lib) is needed. All points are (N, 3) float
tensors in metres; indices are int64.
"""

from __future__ import annotations

from itertools import chain

import numpy as np
import torch


def farthest_point_sample(points, num_samples: int, start_index: int = 0) -> np.ndarray:
    """Iterative farthest-point sampling.

    points: (N, 3) array or tensor. Returns (min(num_samples, N),) int64
    indices into ``points``, the first being ``start_index``; each next one is
    the point farthest (Euclidean) from all chosen so far. Deterministic.
    """
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    p = np.asarray(points, dtype=np.float32)
    n = len(p)
    m = min(int(num_samples), n)
    out = np.empty(m, dtype=np.int64)
    if m == 0:
        return out
    xs, ys, zs = (np.ascontiguousarray(p[:, i]) for i in range(3))
    min_d2 = np.full(n, np.inf, dtype=np.float32)
    d2 = np.empty(n, dtype=np.float32)
    tmp = np.empty(n, dtype=np.float32)
    idx = int(start_index)
    for i in range(m):
        out[i] = idx
        np.subtract(xs, xs[idx], out=d2)
        np.multiply(d2, d2, out=d2)
        np.subtract(ys, ys[idx], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d2, tmp, out=d2)
        np.subtract(zs, zs[idx], out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(d2, tmp, out=d2)
        np.minimum(min_d2, d2, out=min_d2)
        idx = int(np.argmax(min_d2))
    return out


def ball_query_first(points: np.ndarray, centers: np.ndarray, radii: list[float], max_neighbors: int,
                     num_blocks: int = 8) -> list[tuple[np.ndarray, np.ndarray]]:
    """Radius neighbourhoods, keeping the first ``max_neighbors`` in index order.

    For each centre and each radius r the neighbours are the points with
    ``|p - c| < r``, of which the ``max_neighbors`` with the smallest indices
    are kept (the rule of torch-cluster's ``radius`` on GPU, which the trained
    Contact-GraspNet weights expect; it is not the k nearest). On a shuffled
    cloud this is a uniform random subset of the ball.

    The cloud is searched in ``num_blocks`` consecutive index ranges (one k-d
    tree each), and a centre stops once it has ``max_neighbors``: the result is
    the same as one full search, at a fraction of the cost for large balls.

    points: (N, 3); centers: (M, 3). Returns one ``(center_index, point_index)``
    pair of equal-length int64 arrays, sorted by centre then point index, per radius.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    centers = np.asarray(centers, dtype=np.float64)
    n, m = len(points), len(centers)
    bounds = np.unique(np.linspace(0, n, max(1, min(num_blocks, n // 256)) + 1).astype(np.int64))
    trees = [(lo, cKDTree(points[lo:hi])) for lo, hi in zip(bounds[:-1], bounds[1:])]
    out = []
    for r in radii:
        found_owner, found_idx = [], []
        count = np.zeros(m, dtype=np.int64)
        active = np.arange(m)
        for lo, tree in trees:
            if len(active) == 0:
                break
            lists = tree.query_ball_point(centers[active], float(r), return_sorted=True)
            lengths = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
            if lengths.sum():
                flat = np.fromiter(chain.from_iterable(lists), dtype=np.int64, count=int(lengths.sum())) + lo
                owner = np.repeat(active, lengths)
                starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
                rank = np.arange(len(flat)) - np.repeat(starts, lengths) + np.repeat(count[active], lengths)
                keep = rank < max_neighbors
                found_owner.append(owner[keep])
                found_idx.append(flat[keep])
                count[active] += lengths
            active = active[count[active] < max_neighbors]
        if found_owner:
            owner = np.concatenate(found_owner)
            idx = np.concatenate(found_idx)
            order = np.lexsort((idx, owner))
            out.append((owner[order], idx[order]))
        else:
            empty = np.zeros(0, dtype=np.int64)
            out.append((empty, empty))
    return out


def knn_interpolate(features: torch.Tensor, pos_from: torch.Tensor, pos_to: torch.Tensor, k: int = 3,
                    ) -> torch.Tensor:
    """Inverse-squared-distance weighted average of the k nearest source features.

    features: (N, C) at pos_from (N, 3); pos_to: (M, 3). Returns (M, C).
    Weights ``1 / max(d^2, 1e-16)`` (a coincident source point dominates).
    """
    k = min(int(k), int(pos_from.shape[0]))
    d2 = torch.cdist(pos_to.to(torch.float64), pos_from.to(torch.float64)) ** 2
    d2_k, idx = torch.topk(d2, k, dim=1, largest=False)
    w = 1.0 / torch.clamp(d2_k, min=1e-16)
    w = (w / w.sum(dim=1, keepdim=True)).to(features.dtype)
    return (features[idx] * w.unsqueeze(-1)).sum(dim=1)
