"""Rigid and similarity alignment of corresponding point sets."""
from __future__ import annotations

import numpy as np

from toonface.types import Pose


def estimate_similarity_weighted(model_points: np.ndarray, camera_points: np.ndarray,
                                 weights: np.ndarray | None = None) -> Pose:
    """Weighted least-squares similarity (Umeyama 1991) taking (k, 3) model points to (k, 3)
    camera points: minimises ``sum_i w_i ||s R m_i + t - c_i||^2`` with R a proper rotation."""
    w = np.ones(len(model_points)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mu_m = w @ model_points
    mu_c = w @ camera_points
    dm, dc = model_points - mu_m, camera_points - mu_c
    cov = (dc * w[:, None]).T @ dm
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rot = u @ np.diag(d) @ vt
    var_m = w @ (dm ** 2).sum(axis=1)
    scale = float((sig * d).sum() / var_m)
    return Pose(rot, scale, mu_c - scale * rot @ mu_m)
