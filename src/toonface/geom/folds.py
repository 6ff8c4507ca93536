"""Triangles a displacement turns over, compiled with numba (nogil): the rig's unfolding checks
every shape, round after round, and numpy's cross products over the moved triangles were most
of that time."""
from __future__ import annotations

import numpy as np
from numba import njit

NO_DISPLACEMENT = np.zeros((0, 3))


@njit(cache=True, nogil=True)
def _at(base, disp, shifted, v, ax):
    """Vertex ``v``'s coordinate ``ax``: ``base``, plus ``disp`` when ``shifted``."""
    return base[v, ax] + disp[v, ax] if shifted else base[v, ax]


@njit(cache=True, nogil=True)
def _turned_rows(rest_normals, valid, base, disp, faces):
    """The rows of ``faces`` (``valid`` ones; with ``disp`` not empty, only those it moves)
    whose normal on ``base (+ disp)`` has a dot product <= 0 with ``rest_normals``."""
    shifted = disp.shape[0] > 0
    out = np.empty(faces.shape[0], np.int64)
    k = 0
    for r in range(faces.shape[0]):
        if not valid[r]:
            continue
        a, b, c = faces[r, 0], faces[r, 1], faces[r, 2]
        if shifted:
            moved = False
            for v in (a, b, c):
                if disp[v, 0] != 0 or disp[v, 1] != 0 or disp[v, 2] != 0:
                    moved = True
            if not moved:
                continue
        e1x = _at(base, disp, shifted, b, 0) - _at(base, disp, shifted, a, 0)
        e1y = _at(base, disp, shifted, b, 1) - _at(base, disp, shifted, a, 1)
        e1z = _at(base, disp, shifted, b, 2) - _at(base, disp, shifted, a, 2)
        e2x = _at(base, disp, shifted, c, 0) - _at(base, disp, shifted, a, 0)
        e2y = _at(base, disp, shifted, c, 1) - _at(base, disp, shifted, a, 1)
        e2z = _at(base, disp, shifted, c, 2) - _at(base, disp, shifted, a, 2)
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        if rest_normals[r, 0] * nx + rest_normals[r, 1] * ny + rest_normals[r, 2] * nz <= 0:
            out[k] = r
            k += 1
    return out[:k]


def turned_over(rest_normals, valid, points, faces):
    """(k,) int64 rows of ``faces`` (t, 3) whose normal on ``points`` (n, 3) has a dot product
    <= 0 with ``rest_normals`` (t, 3), among the rows where ``valid`` (t,) is set; the same
    comparison as ``einsum("ij,ij->i", rest_normals, cross(p1 - p0, p2 - p0)) <= 0``."""
    return _turned_rows(rest_normals, valid, points, NO_DISPLACEMENT, faces)


def moved_turned_over(rest_normals, valid, rest, disp, faces):
    """``turned_over`` on ``rest + disp`` among the rows of ``faces`` that ``disp`` (n, 3)
    moves (a vertex with a nonzero displacement), without building the moved subset first:
    (k,) int64 rows of ``faces``."""
    return _turned_rows(rest_normals, valid, rest, disp, faces)
