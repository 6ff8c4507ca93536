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


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Ordered boundary loops of a triangle mesh (each an int64 array of vertex ids, in the
    order the faces traverse them; loops start in the order their edges first appear)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(e, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    border = e[counts[inverse.ravel()] == 1]
    nxt = dict(zip(border[:, 0].tolist(), border[:, 1].tolist()))
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.asarray(loop, np.int64))
    return loops
