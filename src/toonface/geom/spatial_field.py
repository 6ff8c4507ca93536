"""A displacement field defined in space rather than on a mesh: values given at scattered points,
fitted by a trilinear grid with a bending penalty, then read back at those points.

A deformation computed on a mesh (a Laplacian fit, a morph target) sees only the mesh's
connectivity: two sheets that touch in space but are far apart along the surface (closed lips,
the lids at an eye's corner) may move apart or through each other.  A field that is a smooth
function of position moves points that coincide alike, so contacts are kept as they were; and
where its gradient stays well below one, the map ``x -> x + u(x)`` stays one-to-one, so no new
crossings appear.  templates/makehuman/contacts.py uses it to settle the fine fit's residual
where the template's surfaces touch.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def trilinear_weights(points: np.ndarray, origin: np.ndarray, spacing: float,
                      shape: tuple[int, int, int]) -> sp.csr_matrix:
    """(n, prod(shape)) sparse: the trilinear weights of each point on the grid's nodes (node
    ``(i, j, k)`` at ``origin + spacing * (i, j, k)``, flattened C-order).  Points must lie
    inside the grid."""
    g = (np.asarray(points, np.float64) - origin) / spacing
    i0 = np.clip(np.floor(g).astype(np.int64), 0, np.asarray(shape) - 2)
    f = g - i0
    rows, cols, vals = [], [], []
    n = len(g)
    for corner in np.ndindex(2, 2, 2):
        c = np.asarray(corner)
        w = np.prod(np.where(c, f, 1.0 - f), axis=1)
        idx = np.ravel_multi_index(tuple((i0 + c).T), shape)
        rows.append(np.arange(n))
        cols.append(idx)
        vals.append(w)
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n, int(np.prod(shape))))


def grid_second_differences(shape: tuple[int, int, int]) -> sp.csr_matrix:
    """The grid's second differences along each axis at its inner nodes, stacked (rows: x, then
    y, then z): zero on any linear field, so a penalty on them bends nothing that is linear."""
    def second(m: int) -> sp.csr_matrix:
        return sp.diags([np.ones(m - 2), -2.0 * np.ones(m - 2), np.ones(m - 2)], [0, 1, 2], shape=(m - 2, m))

    eye = [sp.identity(m) for m in shape]
    return sp.vstack([sp.kron(sp.kron(second(shape[0]), eye[1]), eye[2]),
                      sp.kron(sp.kron(eye[0], second(shape[1])), eye[2]),
                      sp.kron(sp.kron(eye[0], eye[1]), second(shape[2]))]).tocsr()


def smooth_field(points: np.ndarray, values: np.ndarray, spacing: float, smoothness: float = 1.0) -> np.ndarray:
    """(n, d) the values of a smooth field of space at ``points`` (n, 3), fitted to ``values``
    (n, d): a trilinear grid of node spacing ``spacing`` over the points' box, its nodes ``g``
    minimising ``|W g - values|^2 + smoothness |D g|^2`` (``W`` the trilinear weights, ``D``
    the grid's second differences), one sparse factorisation for all ``d`` columns.  A linear
    field is kept exactly, detail finer than about the spacing is smoothed away, and points at
    one place get one value."""
    p = np.asarray(points, np.float64)
    v = np.asarray(values, np.float64)
    if len(p) == 0:
        return v.copy()
    origin = p.min(axis=0) - spacing
    shape = tuple(int(s) for s in np.ceil((p.max(axis=0) + spacing - origin) / spacing).astype(int) + 1)
    w = trilinear_weights(p, origin, spacing, shape)
    bend = grid_second_differences(shape)
    n = w.shape[1]
    system = (w.T @ w + smoothness * (bend.T @ bend) + 1e-9 * sp.identity(n)).tocsc()
    solve = spla.factorized(system)
    rhs = np.asarray(w.T @ v)
    nodes = np.column_stack([solve(rhs[:, c]) for c in range(rhs.shape[1])])
    return np.asarray(w @ nodes)
