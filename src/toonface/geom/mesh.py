"""Small mesh helpers shared by several stages: vertex normals and left/right mirroring."""
from __future__ import annotations

import numpy as np


def _cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f, 3) each triangle's edge cross product: its normal, twice its area long."""
    v, f = vertices, faces
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _slot_sums(slots: np.ndarray, cross: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) per slot the sum of the cross products of the triangles whose (f, 3) corner
    ``slots`` name it (summing the cross products weights the normals by area)."""
    idx = slots.reshape(-1)
    return np.stack([np.bincount(idx, weights=np.repeat(cross[:, k], 3), minlength=n) for k in range(3)], axis=1)


def _unit_or_up(acc: np.ndarray) -> np.ndarray:
    """Rows of ``acc`` normalised; rows of (near) zero length become (0, 0, 1)."""
    length = np.linalg.norm(acc, axis=1)
    bad = length < 1e-20
    out = np.where(bad[:, None], 0.0, acc / np.where(bad, 1.0, length)[:, None])
    out[bad] = (0.0, 0.0, 1.0)
    return out


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, weld: np.ndarray | None = None) -> np.ndarray:
    """Smooth, area-weighted unit vertex normals.

    vertices : (n, 3) float; faces : (f, 3) int, counter-clockwise seen from outside.
    weld : (n,) int or None, each vertex's representative (:func:`seam_weld`): vertices sharing one
        get one normal, summed over all their triangles (UV-seam copies show no shading line).
    Returns (n, 3) float64.  Vertices on no (or only degenerate) triangles get (0, 0, 1).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if weld is None:
        return _unit_or_up(_slot_sums(f, _cross(v, f), len(v)))
    weld = np.asarray(weld, dtype=np.int64)
    return _unit_or_up(_slot_sums(weld[f], _cross(v, f), len(v)))[weld]


DENSE_POSE_SHARE = 0.3       # PosedNormals: a pose moving more of the triangles is recomputed whole


class PosedNormals:
    """:func:`vertex_normals` of one mesh in many poses, each recomputed only where the pose moves
    it: the rest's area-weighted sums are kept, a pose's moved triangles change them, and only the
    vertices (or weld groups) on those triangles are normalised again.  ``posed(disp)`` equals
    ``vertex_normals(vertices + disp, faces, weld)`` (to float rounding) for (n, 3) ``disp``."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, weld: np.ndarray | None = None):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.weld = None if weld is None else np.asarray(weld, dtype=np.int64)
        self.slot = self.faces if self.weld is None else self.weld[self.faces]     # (f, 3) sum slots
        self.cross = _cross(self.vertices, self.faces)
        self.acc = _slot_sums(self.slot, self.cross, len(self.vertices))
        unit = _unit_or_up(self.acc)
        self.normals = unit if self.weld is None else unit[self.weld]

    def posed(self, disp: np.ndarray) -> np.ndarray:
        """(n, 3) unit normals of ``vertices + disp``."""
        disp = np.asarray(disp, dtype=np.float64)
        moved = np.any(disp != 0, axis=1)
        tri = np.flatnonzero(moved[self.faces].any(axis=1))
        if not len(tri):
            return self.normals.copy()
        if len(tri) > DENSE_POSE_SHARE * len(self.faces):     # most of the mesh moves: all at once is cheaper
            return vertex_normals(self.vertices + disp, self.faces, self.weld)
        slots = self.slot[tri]
        acc = self.acc + _slot_sums(slots, _cross(self.vertices + disp, self.faces[tri]) - self.cross[tri],
                                    len(self.vertices))
        touched = np.unique(slots)
        out = self.normals.copy()
        unit = _unit_or_up(acc[touched])
        if self.weld is None:
            out[touched] = unit
        else:
            where = np.zeros(len(self.vertices), np.int64) - 1
            where[touched] = np.arange(len(touched))
            hit = where[self.weld] >= 0
            out[hit] = unit[where[self.weld[hit]]]
        return out


SEAM_POSITION_M = 1e-7      # vertices this close count as one position
SEAM_MAX_ANGLE_DEG = 70.0   # seam copies whose one-sided normals differ more keep them (a crease: a cap, a socket)


def seam_weld(vertices: np.ndarray, faces: np.ndarray, motions=(), max_angle_deg: float = SEAM_MAX_ANGLE_DEG,
              ) -> np.ndarray | None:
    """(n,) int: each vertex's representative for :func:`vertex_normals` (the first vertex at its
    position), or None when no vertex shares its position.  A copy joins its representative only
    when it moves alike in every displacement array of ``motions`` (a UV-seam copy; not a closed
    lip over its partner) and their one-sided normals at rest differ by less than
    ``max_angle_deg`` (a smooth surface cut by the UV layout, not a crease such as a bust's cap
    edge or an eye socket's rim, which stay sharp)."""
    v = np.asarray(vertices, dtype=np.float64)
    key = np.round(v / SEAM_POSITION_M).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    rep = first[inverse.reshape(-1)]
    copy = np.flatnonzero(rep != np.arange(len(v)))
    if not len(copy):
        return None
    ok = np.ones(len(copy), bool)
    for d in motions:
        d = np.asarray(d, dtype=np.float64)
        ok &= np.all(np.abs(d[copy] - d[rep[copy]]) <= SEAM_POSITION_M, axis=1)
    n = vertex_normals(v, faces)
    ok &= (n[copy] * n[rep[copy]]).sum(axis=1) > np.cos(np.radians(max_angle_deg))
    out = np.arange(len(v))
    out[copy[ok]] = rep[copy[ok]]
    return out if ok.any() else None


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
