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
from scipy.spatial import cKDTree

from toonface.geom.ramps import smoothstep
from toonface.geom.sparse_solve import factor_spd, solve_columns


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


def active_second_differences(shape: tuple[int, int, int], active: np.ndarray) -> sp.csr_matrix:
    """(rows, m) the grid's second differences along each axis at the stencils whose three nodes
    are all ``active`` ((prod(shape),) bool; columns: the active nodes in order; rows: x, then y,
    then z).  Zero on any linear field, so a penalty on them bends nothing that is linear."""
    index = np.full(active.size, -1, np.int64)
    index[active] = np.arange(int(active.sum()))
    coords = np.stack(np.unravel_index(np.flatnonzero(active), shape), axis=1)
    rows, cols, vals, r = [], [], [], 0
    for axis in range(3):
        lo, hi = coords.copy(), coords.copy()
        lo[:, axis] -= 1
        hi[:, axis] += 1
        inside = (lo[:, axis] >= 0) & (hi[:, axis] < shape[axis])
        mid = np.flatnonzero(active)[inside]
        a = index[np.ravel_multi_index(tuple(lo[inside].T), shape)]
        c = index[np.ravel_multi_index(tuple(hi[inside].T), shape)]
        ok = (a >= 0) & (c >= 0)
        k = int(ok.sum())
        rid = r + np.arange(k)
        rows += [rid, rid, rid]
        cols += [a[ok], index[mid[ok]], c[ok]]
        vals += [np.ones(k), -2.0 * np.ones(k), np.ones(k)]
        r += k
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(r, int(active.sum())))


class SpatialField:
    """The smooth fields of space through fixed ``points`` (n, 3): a trilinear grid of node spacing
    ``spacing`` over the points' box, whose nodes ``g`` minimise ``|W g - values|^2 +
    smoothness |D g|^2`` (``W`` the trilinear weights, ``D`` the grid's second differences).
    Only the nodes the points touch and their neighbours are unknowns (the points lie on a
    surface: most of the box's nodes would be empty), so the system is small; it depends on the
    points only, so it is factored once and :meth:`fit` serves any number of value columns.
    A linear field is kept exactly, detail finer than about the spacing is smoothed away, and
    points at one place get one value."""

    def __init__(self, points: np.ndarray, spacing: float, smoothness: float = 1.0):
        p = np.asarray(points, np.float64)
        origin = p.min(axis=0) - 2 * spacing
        shape = tuple(int(s) for s in np.ceil((p.max(axis=0) + 2 * spacing - origin) / spacing).astype(int) + 1)
        weights = trilinear_weights(p, origin, spacing, shape)
        touched = np.zeros(int(np.prod(shape)), bool)
        touched[weights.indices] = True
        active = touched.reshape(shape).copy()
        for axis in range(3):        # one node more each way, so every touched node has its stencils
            active |= np.roll(touched.reshape(shape), 1, axis) | np.roll(touched.reshape(shape), -1, axis)
        active = active.ravel()
        self.weights = weights[:, np.flatnonzero(active)].tocsr()
        bend = active_second_differences(shape, active)
        m = self.weights.shape[1]
        system = self.weights.T @ self.weights + smoothness * (bend.T @ bend) + 1e-9 * sp.identity(m)
        self._lu = factor_spd(system)

    def fit(self, values: np.ndarray) -> np.ndarray:
        """(n, d) the field's values at the points, fitted to ``values`` (n, d)."""
        v = np.asarray(values, np.float64)
        nodes = solve_columns(self._lu, self.weights.T @ v.reshape(len(v), -1))
        return np.asarray(self.weights @ nodes).reshape(v.shape)


def ball_weights(points: np.ndarray, centres: np.ndarray, core: float, rim: float,
                 where: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The points (n, 3) within ``rim`` of the nearest of ``centres`` ((3,) or (c, 3)), and
    ``where`` (n,) bool among them if given, as ids, and each one's weight: 1 within ``core``,
    0 at ``rim``, smoothstep in the distance between."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    d = np.linalg.norm(points - c[0], axis=1) if len(c) == 1 else cKDTree(c).query(points)[0]
    take = d < rim
    if where is not None:
        take &= np.asarray(where, bool)
    inside = np.flatnonzero(take)
    return inside, smoothstep((rim - d[inside]) / (rim - core))


def settle_in_balls(points: np.ndarray, values: np.ndarray, centres: np.ndarray, core: float, rim: float,
                    spacing: float, where: np.ndarray | None = None, still: float = 1e-5) -> np.ndarray:
    """``values`` ((n, d) at ``points`` (n, 3), or (k, n, 3): k displacement fields) with those
    within ``core`` of the nearest of ``centres`` ((3,) or (c, 3)) replaced by their smooth
    field of space (:class:`SpatialField`, one factorisation for all), blended back to their
    own by ``rim`` (smoothstep in the distance).  ``where`` (n,) bool: the points that take part
    (others keep their values and do not enter the fit).  Of k fields, those that move less
    than ``still`` (metres, any coordinate) within the balls are returned as they are.  Where
    two sheets of a surface meet at a point (an eye's or the mouth's corner), their
    displacements then agree there."""
    p = np.asarray(points, np.float64)
    out = np.array(values, dtype=np.float64, copy=True)
    inside, s = ball_weights(p, centres, core, rim, where)
    if len(inside) == 0:
        return out
    if out.ndim == 2:
        field = SpatialField(p[inside], spacing)
        out[inside] = (1.0 - s[:, None]) * out[inside] + s[:, None] * field.fit(out[inside])
        return out
    moving = np.flatnonzero(np.abs(out[:, inside]).max(axis=(1, 2)) > still)
    if len(moving) == 0:
        return out
    field = SpatialField(p[inside], spacing)
    block = out[np.ix_(moving, inside)]
    smooth = field.fit(block.transpose(1, 0, 2).reshape(len(inside), -1))
    smooth = smooth.reshape(len(inside), len(moving), 3).transpose(1, 0, 2)
    out[np.ix_(moving, inside)] = (1.0 - s[None, :, None]) * block + s[None, :, None] * smooth
    return out


def damp_in_balls(points: np.ndarray, values: np.ndarray, centres: np.ndarray, core: float, rim: float,
                  factor: float, where: np.ndarray | None = None) -> np.ndarray:
    """``values`` ((n, d) at ``points`` (n, 3), or (k, n, d)) scaled by ``factor`` within ``core``
    of the nearest of ``centres`` ((3,) or (c, 3)), blended back to their own by ``rim``
    (smoothstep in the distance, as :func:`settle_in_balls`); ``where`` (n,) bool: the points
    that take part.  A displacement damped to ``factor`` 0 leaves the points in the core where
    they were."""
    out = np.array(values, dtype=np.float64, copy=True)
    inside, s = ball_weights(np.asarray(points, np.float64), centres, core, rim, where)
    out[..., inside, :] *= (1.0 - (1.0 - factor) * s)[:, None]
    return out
