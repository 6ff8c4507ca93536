"""Self-intersection of a triangle mesh: which edges pass through which triangles.

Two triangles that do not share a vertex intersect (in the generic, non-coplanar case) exactly
when an edge of one crosses the other, so testing every edge against the nearby triangles
finds every crossing.  Candidates come from a uniform grid with cells two median edges wide (a box touches every
cell it overlaps); the segment test is
Moller-Trumbore, vectorised over all candidate pairs.
"""
from __future__ import annotations

import numpy as np


def _cells(lo: np.ndarray, hi: np.ndarray, size: float, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner index, cell key) for every grid cell each box [lo, hi] (k, 3) touches."""
    a = np.floor((lo - origin) / size).astype(np.int64)
    b = np.floor((hi - origin) / size).astype(np.int64)
    span = int((b - a).max()) + 1
    owners, keys = [], []
    for dx in range(span):
        for dy in range(span):
            for dz in range(span):
                c = a + np.array([dx, dy, dz])
                ok = np.all(c <= b, axis=1)
                idx = np.flatnonzero(ok)
                cc = c[ok]
                owners.append(idx)
                keys.append((cc[:, 0] * 1_000_003 + cc[:, 1]) * 1_000_033 + cc[:, 2])
    return np.concatenate(owners), np.concatenate(keys)


def _pairs(edge_cells: tuple[np.ndarray, np.ndarray], tri_cells: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(m, 2) (edge, triangle) pairs that share a grid cell (a pair sharing several cells
    repeats; the caller de-duplicates the few hits)."""
    e_own, e_key = edge_cells
    t_own, t_key = tri_cells
    order = np.argsort(t_key, kind="stable")
    t_key, t_own = t_key[order], t_own[order]
    start = np.searchsorted(t_key, e_key, side="left")
    stop = np.searchsorted(t_key, e_key, side="right")
    count = stop - start
    if count.sum() == 0:
        return np.zeros((0, 2), np.int64)
    edge = np.repeat(e_own, count)
    offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    tri = t_own[np.repeat(start, count) + offset]
    return np.column_stack([edge, tri])      # may repeat a pair that shares several cells


def _segment_hits(p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray,
                  eps: float = 1e-12) -> np.ndarray:
    """(m,) bool: segment p0-p1 crosses triangle abc strictly inside (Moller-Trumbore)."""
    d = p1 - p0
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > eps
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
    s = p0 - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    margin = 1e-9
    return ok & (u > margin) & (v > margin) & (u + v < 1 - margin) & (t > margin) & (t < 1 - margin)


def _edges(faces: np.ndarray) -> np.ndarray:
    return np.unique(np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)


def _crossings(v: np.ndarray, edges: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(k, 2) (edge row, face row) crossings among ``edges`` (m, 2) and triangles ``f``."""
    lengths = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    # cells about two typical edges wide: few candidates per cell; long edges span more cells
    size = max(2.0 * float(np.median(lengths)), 1e-9)
    origin = v.min(axis=0)
    ev = v[edges]
    tv = v[f]
    pairs = _pairs(_cells(ev.min(axis=1), ev.max(axis=1), size, origin),
                   _cells(tv.min(axis=1), tv.max(axis=1), size, origin))
    if len(pairs) == 0:
        return pairs
    e, t = pairs[:, 0], pairs[:, 1]
    # quick box rejection before the exact test
    apart = np.any((ev.min(axis=1)[e] > tv.max(axis=1)[t]) | (ev.max(axis=1)[e] < tv.min(axis=1)[t]), axis=1)
    e, t = e[~apart], t[~apart]
    touches = np.any(edges[e][:, :, None] == f[t][:, None, :], axis=(1, 2))
    e, t = e[~touches], t[~touches]
    hit = _segment_hits(v[edges[e, 0]], v[edges[e, 1]], v[f[t, 0]], v[f[t, 1]], v[f[t, 2]])
    return np.unique(np.column_stack([e[hit], t[hit]]), axis=0)


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k, 2) array of (edge index, triangle index) where a mesh edge passes through a
    triangle it does not touch.  Edges are the unique sorted vertex pairs of ``faces``, in the
    order ``np.unique`` gives them."""
    f = np.asarray(faces, dtype=np.int64)
    return _crossings(np.asarray(vertices, dtype=np.float64), _edges(f), f)


def untangle(vertices: np.ndarray, faces: np.ndarray, movable: np.ndarray, rounds: int = 12,
             step: float = 0.8) -> tuple[np.ndarray, int]:
    """Smooth a mesh where it passes through itself: the vertices of every crossing edge and
    triangle (those ``movable``, (n,) bool) move ``step`` of the way to their neighbours' mean,
    round after round, until nothing crosses.  The triangles near the movable vertices are
    searched (movable or not), and after the first round only those near what moved.  Returns
    the vertices and the number of crossings left in the last region searched."""
    from .laplacian import adjacency

    v = np.asarray(vertices, dtype=np.float64).copy()
    f = np.asarray(faces, dtype=np.int64)
    if not movable.any():
        return v, 0
    # every triangle near the movable vertices, movable or not (a movable surface can cross a
    # fixed one)
    edge_len = float(np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)))
    pad = 4.0 * edge_len
    lo, hi = v[movable].min(axis=0) - pad, v[movable].max(axis=0) + pad
    local = f[np.all((v[f].min(axis=1) <= hi) & (v[f].max(axis=1) >= lo), axis=1)]
    adj = adjacency(len(v), f)
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)
    region, edges = local, _edges(local)
    hits = _crossings(v, edges, region)
    for _ in range(rounds):
        if len(hits) == 0:
            break
        involved = np.unique(np.concatenate([edges[hits[:, 0]].ravel(), region[hits[:, 1]].ravel()]))
        involved = involved[movable[involved]]
        if len(involved) == 0:
            break
        mean = (adj[involved] @ v) / deg[involved, None]
        v[involved] += step * (mean - v[involved])
        # only what moved can have made or removed a crossing: search the triangles near it
        lo, hi = v[involved].min(axis=0), v[involved].max(axis=0)
        near = np.all((v[local].min(axis=1) <= hi + pad) & (v[local].max(axis=1) >= lo - pad), axis=1)
        region = local[near]
        edges = _edges(region)
        hits = _crossings(v, edges, region)
    return v, len(hits)
