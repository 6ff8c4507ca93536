"""Small mesh helpers shared by several stages: vertex normals and left/right mirroring."""
from __future__ import annotations

import numpy as np


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Smooth, area-weighted unit vertex normals.

    vertices : (n, 3) float; faces : (f, 3) int, counter-clockwise seen from outside.
    Returns (n, 3) float64.  Vertices on no (or only degenerate) triangles get (0, 0, 1).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = v.shape[0]
    # the cross product's length is twice the triangle area: summing it weights by area
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (f, 3)
    idx = f.reshape(-1)  # (3f,)
    acc = np.stack(
        [np.bincount(idx, weights=np.repeat(cross[:, k], 3), minlength=n) for k in range(3)], axis=1
    )  # (n, 3)
    length = np.linalg.norm(acc, axis=1)
    bad = length < 1e-20
    out = np.where(bad[:, None], 0.0, acc / np.where(bad, 1.0, length)[:, None])
    out[bad] = (0.0, 0.0, 1.0)
    return out


def mirror_map(vertices: np.ndarray) -> np.ndarray:
    """(n,) index of each vertex's mirror image across x = 0 (nearest vertex)."""
    from scipy.spatial import cKDTree

    mirrored = np.asarray(vertices, dtype=np.float64) * np.array([-1.0, 1.0, 1.0])
    _, idx = cKDTree(vertices).query(mirrored)
    return idx
