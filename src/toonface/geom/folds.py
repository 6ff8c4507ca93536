"""Triangles a displacement turns over, compiled with numba (nogil): the rig's unfolding checks
every shape, round after round, and numpy's cross products over the moved triangles were most
of that time."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def turned_over(rest_normals, valid, points, faces):
    """(k,) int64 rows of ``faces`` (t, 3) whose normal on ``points`` (n, 3) has a dot product
    <= 0 with ``rest_normals`` (t, 3), among the rows where ``valid`` (t,) is set; the same
    comparison as ``einsum("ij,ij->i", rest_normals, cross(p1 - p0, p2 - p0)) <= 0``."""
    out = np.empty(faces.shape[0], np.int64)
    k = 0
    for r in range(faces.shape[0]):
        if not valid[r]:
            continue
        a, b, c = faces[r, 0], faces[r, 1], faces[r, 2]
        e1x, e1y, e1z = points[b, 0] - points[a, 0], points[b, 1] - points[a, 1], points[b, 2] - points[a, 2]
        e2x, e2y, e2z = points[c, 0] - points[a, 0], points[c, 1] - points[a, 1], points[c, 2] - points[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        if rest_normals[r, 0] * nx + rest_normals[r, 1] * ny + rest_normals[r, 2] * nz <= 0:
            out[k] = r
            k += 1
    return out[:k]


@njit(cache=True, nogil=True)
def moved_turned_over(rest_normals, valid, rest, disp, faces):
    """``turned_over`` on ``rest + disp`` among the rows of ``faces`` that ``disp`` (n, 3)
    moves (a vertex with a nonzero displacement), without building the moved subset first:
    (k,) int64 rows of ``faces``."""
    out = np.empty(faces.shape[0], np.int64)
    k = 0
    for r in range(faces.shape[0]):
        if not valid[r]:
            continue
        a, b, c = faces[r, 0], faces[r, 1], faces[r, 2]
        moved = False
        for v in (a, b, c):
            if disp[v, 0] != 0 or disp[v, 1] != 0 or disp[v, 2] != 0:
                moved = True
        if not moved:
            continue
        pa0, pa1, pa2 = rest[a, 0] + disp[a, 0], rest[a, 1] + disp[a, 1], rest[a, 2] + disp[a, 2]
        e1x = rest[b, 0] + disp[b, 0] - pa0
        e1y = rest[b, 1] + disp[b, 1] - pa1
        e1z = rest[b, 2] + disp[b, 2] - pa2
        e2x = rest[c, 0] + disp[c, 0] - pa0
        e2y = rest[c, 1] + disp[c, 1] - pa1
        e2z = rest[c, 2] + disp[c, 2] - pa2
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        if rest_normals[r, 0] * nx + rest_normals[r, 1] * ny + rest_normals[r, 2] * nz <= 0:
            out[k] = r
            k += 1
    return out[:k]
