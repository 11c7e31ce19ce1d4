"""Point-cloud helpers for the analytic grasp generator: validation, voxel
subsampling and surface normals.

All clouds are (N, 3) float arrays in metres, in the camera frame unless the
name says otherwise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..cloud import voxel_downsample  # noqa: F401 - re-exported: the generators import it from here
from ..errors import InputError


def as_cloud(points, name: str = "points", allow_empty: bool = True) -> np.ndarray:
    """Validate and return an (N, 3) float64 cloud.

    Raises InputError for a wrong shape or any non-finite coordinate (NaN/inf).
    """
    if points is None:
        if allow_empty:
            return np.zeros((0, 3))
        raise InputError(f"{name}: no points given")
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must be an (N, 3) array of metres, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int((~np.isfinite(arr)).any(axis=1).sum())
        raise InputError(f"{name}: {bad} of {len(arr)} points are NaN or infinite; drop invalid depth first")
    return arr


def estimate_normals(points: np.ndarray, k: int = 12, viewpoint: np.ndarray | None = None,
                     tree: cKDTree | None = None, query: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals by PCA of the ``k`` nearest neighbours, oriented towards ``viewpoint``.

    With ``query`` (Q, 3) the normals are computed at those locations only
    (neighbours taken from ``points``); otherwise at every point.

    points: (N, 3). viewpoint: (3,) in the same frame, default the origin (the
    camera centre for camera-frame clouds): every normal is flipped so that it
    points towards it (visible surfaces face the camera, so these are outward
    normals). Returns (normals (N, 3), curvature (N,)) where curvature is the
    smallest eigenvalue over the eigenvalue sum (0 = flat, 1/3 = isotropic).
    """
    pts = np.asarray(points, dtype=float)
    q = pts if query is None else np.asarray(query, dtype=float).reshape(-1, 3)
    n = len(pts)
    if n == 0 or len(q) == 0:
        return np.zeros((len(q), 3)), np.zeros(len(q))
    if n < 3:
        return np.tile([0.0, 0.0, -1.0], (len(q), 1)), np.zeros(len(q))
    k_eff = int(min(max(k, 3), n))
    tree = tree if tree is not None else cKDTree(pts)
    _, idx = tree.query(q, k=k_eff)
    nb = pts[idx]  # (N, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / k_eff
    evals, evecs = np.linalg.eigh(cov)  # ascending
    normals = evecs[:, :, 0]
    curvature = evals[:, 0] / np.maximum(evals.sum(axis=1), 1e-18)
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=float)
    flip = np.einsum("ni,ni->n", normals, vp - q) < 0
    normals[flip] *= -1.0
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return normals, curvature
