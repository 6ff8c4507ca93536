"""Mesh Laplacians and Laplacian deformation (paper Sec. 3.2.2, Eq. 9-10).

Convention: the *uniform* Laplacian of the paper's Eq. 9, ``L = I - D^-1 A``, so that
``(L @ V)[i] = v_i - mean(neighbours of i)``: the diagonal is +1 and each row sums to 0.
Everything here is linear in the vertex positions, so a deformation commutes with any rigid
motion applied to both the mesh and its targets.
"""
from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from toonface.geom.sparse_solve import factor_spd, solve_columns


def adjacency(n_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """(n, n) symmetric 0/1 vertex adjacency of a triangle mesh."""
    f = np.asarray(faces, dtype=np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    a = sp.coo_matrix((np.ones(i.size), (i, j)), shape=(n_vertices, n_vertices)).tocsr()
    a = a + a.T
    a.data[:] = 1.0
    return a.tocsr()


def uniform_laplacian(n_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """Paper Eq. 9: ``delta_i = v_i - sum_j w_ij v_j`` with ``w_ij = 1 / deg(i)``.

    Returns the (n, n) sparse matrix ``L = I - D^-1 A`` (diagonal +1, rows sum to 0).
    Isolated vertices get a zero row.
    """
    a = adjacency(n_vertices, faces)
    deg = np.asarray(a.sum(axis=1)).ravel()
    inv = np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0)
    return (sp.diags((deg > 0).astype(float)) - sp.diags(inv) @ a).tocsr()


_LOCK = threading.RLock()     # the rig's threads share the caches (re-entrant: builds nest)
_KEYS: OrderedDict = OrderedDict()      # id(faces) -> (faces, shape, digest): a template's array hashed once


def topology_key(n_vertices: int, faces: np.ndarray) -> tuple:
    """A key naming a mesh's topology by content (vertex count, triangle array's bytes): what
    depends only on it (adjacency, Laplacians, their factorisations) is cached under it.  The
    digest of an array seen before (the same object, kept alive here so its id is not reused)
    is remembered: like the rig's earlier id-keyed cache, this assumes triangle arrays are not
    written in place (a template's never are)."""
    with _LOCK:
        seen = _KEYS.get(id(faces))
    if seen is not None and seen[0] is faces and seen[1] == faces.shape:
        digest = seen[2]
    else:
        f = np.ascontiguousarray(faces, dtype=np.int64)
        digest = hashlib.blake2b(f.tobytes(), digest_size=16).hexdigest()
        if isinstance(faces, np.ndarray):
            with _LOCK:
                _KEYS[id(faces)] = (faces, faces.shape, digest)
                while len(_KEYS) > 8:
                    _KEYS.popitem(last=False)
    return (int(n_vertices), tuple(np.shape(faces)), digest)


_TOPOLOGY_CACHE: OrderedDict = OrderedDict()
TOPOLOGY_CACHE_SIZE = 24      # entries (matrices and factorisations of the last few templates)


def _cached(key: tuple, build):
    """The cached value under ``key``, built by ``build()`` the first time (least recently used
    entries dropped past ``TOPOLOGY_CACHE_SIZE``); one thread at a time."""
    with _LOCK:
        if key in _TOPOLOGY_CACHE:
            _TOPOLOGY_CACHE.move_to_end(key)
            return _TOPOLOGY_CACHE[key]
        value = _TOPOLOGY_CACHE[key] = build()
        while len(_TOPOLOGY_CACHE) > TOPOLOGY_CACHE_SIZE:
            _TOPOLOGY_CACHE.popitem(last=False)
        return value


def cached_adjacency(n_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """``adjacency``, built once per topology (do not modify the result)."""
    return _cached(("adj",) + topology_key(n_vertices, faces), lambda: adjacency(n_vertices, faces))


def ring_weights(adjacency: sp.spmatrix, support: np.ndarray, full: int, fade: int) -> np.ndarray:
    """(n,) or (n, k) weights, as ``support`` ((n,) or (n, k) bool: per column, the vertices a
    shape moves): 1 on the support grown by ``full`` vertex rings of ``adjacency``, fading
    linearly to 0 over ``fade`` rings more (ring ``full + j`` weighs ``1 - j / (fade + 1)``),
    0 beyond.  All columns grow together: one sparse product per ring."""
    reached = np.asarray(support, bool).copy()
    weight = reached.astype(float)
    for ring in range(1, full + fade + 1):
        grown = reached | (adjacency @ reached.astype(np.float32) > 0)
        weight[grown & ~reached] = 1.0 if ring <= full else 1.0 - (ring - full) / (fade + 1)
        reached = grown
    return weight


def cached_degrees(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """Each vertex's number of neighbours (at least 1), once per topology (read-only)."""
    def build():
        deg = np.maximum(np.asarray(cached_adjacency(n_vertices, faces).sum(axis=1)).ravel(), 1)
        deg.setflags(write=False)
        return deg
    return _cached(("deg",) + topology_key(n_vertices, faces), build)


def cached_laplacian(n_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """``uniform_laplacian``, built once per topology (do not modify the result)."""
    return _cached(("lap",) + topology_key(n_vertices, faces), lambda: uniform_laplacian(n_vertices, faces))


def cached_bilaplacian(n_vertices: int, faces: np.ndarray) -> sp.csr_matrix:
    """The uniform bi-Laplacian ``L^T L``, built once per topology (do not modify the result)."""
    def build():
        lap = cached_laplacian(n_vertices, faces)
        return (lap.T @ lap).tocsr()
    return _cached(("bilap",) + topology_key(n_vertices, faces), build)


def cached_bilaplacian_solver(n_vertices: int, faces: np.ndarray, fixed: np.ndarray) -> "FixedSolver":
    """A ``FixedSolver`` of the uniform bi-Laplacian for one fixed set, factored once per
    (topology, fixed set) and shared by every caller that fixes the same vertices."""
    fixed = np.ascontiguousarray(fixed, dtype=np.int64)
    key = ("bilap-fixed",) + topology_key(n_vertices, faces) + (hashlib.blake2b(fixed.tobytes(), digest_size=16).hexdigest(),)
    return _cached(key, lambda: FixedSolver(cached_bilaplacian(n_vertices, faces), fixed))


@dataclass(frozen=True)
class LaplacianSystem:
    """Precomputed normal equations of Eq. 10 for one mesh and one anchor set.

    Minimises ``||L V' - delta||^2 + w^2 * sum_a ||v'_a - c_a||^2`` (paper Eq. 10) where the
    anchors ``a`` are vertex indices.  One factorisation serves x, y and z, and any number of
    target sets.
    """

    laplacian: sp.csr_matrix
    anchors: np.ndarray
    weight: float
    _lu: object

    def solve(self, delta: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n, d) new positions for Laplacian coordinates ``delta`` (n, d) and anchor targets (k, d)."""
        rhs = self.laplacian.T @ delta
        np.add.at(rhs, self.anchors, (self.weight ** 2) * targets)
        return solve_columns(self._lu, rhs)


def laplacian_system(laplacian: sp.csr_matrix, anchors: np.ndarray, weight: float) -> LaplacianSystem:
    """Factor ``L^T L + w^2 S^T S`` (S selects the anchor vertices) for Eq. 10."""
    anchors = np.asarray(anchors, dtype=np.int64)
    n = laplacian.shape[0]
    sel = sp.coo_matrix((np.full(anchors.size, weight ** 2), (anchors, anchors)), shape=(n, n))
    normal = (laplacian.T @ laplacian + sel).tocsc()
    return LaplacianSystem(laplacian, anchors, float(weight), factor_spd(normal))


def laplacian_deform(vertices: np.ndarray, faces: np.ndarray, anchors: np.ndarray,
                     targets: np.ndarray, weight: float = 10.0) -> np.ndarray:
    """Move ``vertices[anchors]`` towards ``targets`` keeping the uniform Laplacian coordinates
    of the rest (paper Eq. 9-10).  (n, 3) in, (n, 3) out."""
    lap = uniform_laplacian(len(vertices), faces)
    system = laplacian_system(lap, anchors, weight)
    return system.solve(lap @ vertices, targets)


class FixedSolver:
    """Minimiser of ``x^T Q x`` (Q symmetric PSD, (n, n)) with ``x[fixed]`` given, factored
    once for one fixed set: ``solve(values)`` for any number of value sets (libigl's
    min_quad_with_fixed without linear constraints: ``Q_ff x_f = -Q_fk x_k``)."""

    def __init__(self, quadratic: sp.spmatrix, fixed: np.ndarray):
        n = quadratic.shape[0]
        self.n = n
        self.fixed = np.asarray(fixed, dtype=np.int64)
        free = np.ones(n, bool)
        free[self.fixed] = False
        self.free = np.flatnonzero(free)          # np.setdiff1d(arange(n), fixed), without its sorts
        q = sp.csr_matrix(quadratic)[self.free]
        self.q_fk = q[:, self.fixed]
        self._lu = factor_spd(q[:, self.free])

    def solve(self, fixed_values: np.ndarray, free_rhs: np.ndarray | None = None) -> np.ndarray:
        values = np.asarray(fixed_values, dtype=np.float64).reshape(len(self.fixed), -1)
        rhs = -(self.q_fk @ values)
        if free_rhs is not None:
            rhs = rhs + free_rhs
        out = np.zeros((self.n, values.shape[1]))
        out[self.fixed] = values
        out[self.free] = solve_columns(self._lu, rhs).reshape(len(self.free), -1)
        return out


def solve_with_fixed(quadratic: sp.spmatrix, fixed: np.ndarray, fixed_values: np.ndarray,
                     free_rhs: np.ndarray | None = None) -> np.ndarray:
    """Minimise ``x^T Q x`` (Q symmetric PSD, (n, n)) with ``x[fixed] = fixed_values``: one
    ``FixedSolver`` used once.  (n, d) result."""
    return FixedSolver(quadratic, fixed).solve(fixed_values, free_rhs)
