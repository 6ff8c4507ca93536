"""Deformation transfer (Sumner and Popovic 2004; paper Sec. 3.3, Eq. 14-16).

Moves the template's expression shapes ``S_i`` (deformations of the template neutral ``S_0``)
onto a new neutral face ``S_0'`` with the same topology, by copying per-triangle deformation
gradients.  Both neutrals are first aligned by a similarity, so the transfer commutes with any
rigid motion and uniform scaling of ``S_0'``.  The normal equations are factored once per face
and all shapes' right-hand sides are back-substituted together.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numba import njit

from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.memo import IdentityCache
from toonface.geom.sparse_solve import factor_spd, solve_columns
from toonface.geom.threads import CORES, worker_pool

# V4 = V1 + (V2 - V1) x (V3 - V1) / sqrt(|(V2 - V1) x (V3 - V1)|)   (Eq. 14)
REGULARISATION = 1e-8   # weight tying vertices to the target neutral (removes the translation null space)


def fourth_vertices(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Paper Eq. 14: per-triangle fourth vertex ``v1 + n / sqrt(|n|)`` with ``n = e1 x e2``,
    which makes the triangle's frame invertible and scales its normal direction like its edges.
    (f, 3) result."""
    v1, v2, v3 = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(v2 - v1, v3 - v1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return v1 + n / np.sqrt(np.maximum(length, 1e-30))


def frames(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f, 3, 3) matrices ``[v2 - v1, v3 - v1, v4 - v1]`` (columns) of each triangle."""
    v1 = vertices[faces[:, 0]]
    v4 = fourth_vertices(vertices, faces)
    return np.stack([vertices[faces[:, 1]] - v1, vertices[faces[:, 2]] - v1, v4 - v1], axis=2)


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, faces: np.ndarray,
                          rest_inverse: np.ndarray | None = None) -> np.ndarray:
    """Paper Eq. 15: source gradients ``Q_j = V~_j V_j^-1`` from rest to deformed, (f, 3, 3).
    ``rest_inverse`` may pass precomputed ``V_j^-1``."""
    inv = np.linalg.inv(frames(rest, faces)) if rest_inverse is None else rest_inverse
    return frames(deformed, faces) @ inv


@dataclass(frozen=True)
class TransferSystem:
    """The factored least-squares system of Eq. 16 for one target neutral.

    Unknowns are the target's vertices and one fourth vertex per triangle.  Each triangle's
    target gradient ``T_j = X_j C V'_j^-1`` is linear in them (``C`` maps the four corners to
    edge vectors), so ``sum_j ||T_j - Q_j||_F^2`` is ``||A x - b||^2`` with one ``A`` for x, y, z.
    Each fourth vertex is in one triangle only, so it is eliminated triangle by triangle
    (``triangle_terms``): the factored matrix is the Schur complement on the n vertices.
    """

    corner_map: np.ndarray         # (f, 4, 3) M_j: T_j = X_j M_j (the rows of A, triangle by triangle)
    lu: object                     # factorisation of the Schur complement on the n vertices
    inv_diag4: np.ndarray          # (f,) inverse of the (diagonal) N_44 block of A^T A + eps I
    reduced_blocks: np.ndarray     # (f, 3, 3) the reduced operator's entries, triangle by triangle
    n_vertices: int
    target_rest: np.ndarray        # (n + f, 3) target neutral with its fourth vertices (aligned frame)
    faces: np.ndarray
    align: tuple                   # (rotation, scale, translation) target -> source frame

    @cached_property
    def matrix(self) -> sp.csr_matrix:
        """A: (3f, n + f), built on first use (the many-shape solves do without it)."""
        return gradient_operator_from(self.corner_map, self.faces, self.n_vertices)

    @cached_property
    def coupling(self) -> sp.csr_matrix:
        """N_v4: (n, f) block of A^T A + eps I (triangle j's vertices with its fourth vertex)."""
        m, f = self.corner_map, len(self.faces)
        k_v4 = np.einsum("jac,jc->ja", m[:, :3], m[:, 3])
        return sp.csr_matrix((k_v4.ravel(), (self.faces.ravel(), np.repeat(np.arange(f), 3))),
                             shape=(self.n_vertices, f))

    def solve(self, gradients: np.ndarray) -> np.ndarray:
        """(k, f, 3, 3) source gradients -> (k, n, 3) target vertices (aligned frame)."""
        k, f = gradients.shape[:2]
        # rows of A are (triangle j, column c); b for coordinate d is Q_j[d, c]
        b = gradients.transpose(1, 3, 0, 2).reshape(3 * f, k * 3)      # [(j, c), (shape, d)]
        rhs = self.matrix.T @ b + REGULARISATION * np.tile(self.target_rest, (1, k))
        n = self.n_vertices
        reduced = rhs[:n] - self.coupling @ (self.inv_diag4[:, None] * rhs[n:])
        x = solve_columns(self.lu, reduced)
        return x.reshape(n, k, 3).transpose(1, 0, 2)

    def reduced_rhs(self, gradients: "SourceGradients") -> np.ndarray:
        """(n, 3m) ``A^T (b - b_I)`` with the fourth vertices eliminated, for the m shapes of
        ``gradients`` that move something (columns: shape, coordinate d), triangle by
        triangle: the moved triangle j adds ``R_j (Q_j - I)^T`` (``reduced_blocks``) on its three
        vertices (``_scatter_changes``, compiled).  The same sums as the sparse product of the
        reduced operator ``A_v^T - N_v4 N_44^-1 A_4^T`` with the gradients' change ``b - b_I``."""
        ptr, tri, change_t = gradients.moved_flat
        m = len(ptr) - 1
        out = np.zeros((3 * m, self.n_vertices))
        # the shapes in two halves side by side (the compiled loop lets go of the GIL)
        half = m // 2 if CORES > 1 and m >= 8 else m
        rest = worker_pool().submit(_scatter_changes, out, half, m, self.reduced_blocks, self.faces, ptr, tri,
                                    change_t) if half < m else None
        _scatter_changes(out, 0, half, self.reduced_blocks, self.faces, ptr, tri, change_t)
        if rest is not None:
            rest.result()
        return out.T

    def solve_changes(self, gradients: "SourceGradients") -> np.ndarray:
        """(k, n, 3) displacements of the target's vertices from its rest (aligned frame) for
        source gradients that differ from the identity on ``gradients.triangles`` only.  The
        target rest meets every identity gradient exactly (``A x_rest = b_I``), so the normal
        equations give ``x = x_rest + (A^T A + eps I)^-1 A^T (b - b_I)``, and ``b - b_I`` is
        nonzero on the moved triangles' rows alone: the right-hand side is a sparse product,
        with no dense (3f, 3k) gradient matrix built."""
        k, n = len(gradients.triangles), self.n_vertices
        moving = gradients.moving
        out = np.zeros((k, n, 3))
        if len(moving) == 0:
            return out
        x = solve_columns(self.lu, self.reduced_rhs(gradients))
        # x (n, 3m), column (shape, coordinate): its transpose read as (m, 3, n); shapes that move
        # nothing stay 0
        out[moving] = np.asarray(x).T.reshape(len(moving), 3, n).transpose(0, 2, 1)
        return out


@njit(cache=True, nogil=True)
def _scatter_changes(out, first, last, reduced_blocks, faces, ptr, tri, change_t):
    """``TransferSystem.reduced_rhs`` for shapes ``first`` to ``last`` (rows 3s..3s+2 of ``out``
    (3m, n), zeroed): for each triangle j that shape s moves, ``sum_c R_j[a, c] (Q_j - I)[d, c]``
    added to row 3s + d at the triangle's vertex a."""
    for s in range(first, last):
        for r in range(ptr[s], ptr[s + 1]):
            j = tri[r]
            for a in range(3):
                vert = faces[j, a]
                for d in range(3):
                    acc = 0.0
                    for c in range(3):
                        acc += reduced_blocks[j, a, c] * change_t[r, c, d]
                    out[3 * s + d, vert] += acc


def triangle_terms(corner_map: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 16's normal equations ``(A^T A + eps I) x = A^T b`` with each triangle's fourth vertex
    eliminated (a Schur complement), triangle by triangle.  With ``K_j = M_j M_j^T`` (4 x 4,
    ``corner_map`` M_j (4, 3)) and ``d_j = K_j[3, 3] + eps``, triangle j adds to the n x n
    matrix ``K_j[:3, :3] - K_j[:3, 3] K_j[3, :3] / d_j`` on its three vertices, and to the
    reduced right-hand side operator ``M_j[:3] - K_j[:3, 3] M_j[3] / d_j`` (3 vertices x 3
    columns).  Returns those (f, 3, 3) blocks and the (f,) ``1 / d_j`` (``_triangle_terms``,
    compiled)."""
    return _triangle_terms(np.ascontiguousarray(corner_map, np.float64), REGULARISATION)


@njit(cache=True, nogil=True)
def _triangle_terms(m, eps):
    f = m.shape[0]
    schur = np.empty((f, 3, 3))
    reduced = np.empty((f, 3, 3))
    inv4 = np.empty(f)
    k = np.empty((4, 4))
    for j in range(f):
        for a in range(4):
            for b in range(4):
                k[a, b] = m[j, a, 0] * m[j, b, 0] + m[j, a, 1] * m[j, b, 1] + m[j, a, 2] * m[j, b, 2]
        d = 1.0 / (k[3, 3] + eps)
        inv4[j] = d
        for a in range(3):
            kv = k[a, 3] * d
            for b in range(3):
                schur[j, a, b] = k[a, b] - kv * k[3, b]
                reduced[j, a, b] = m[j, a, b] - kv * m[j, 3, b]
    return schur, reduced, inv4


_PATTERNS = IdentityCache(4)      # the Schur complement's pattern, per triangle array


def _schur_pattern(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The n x n matrix's CSC pattern (``indptr``, ``indices``) for ``faces``, with each
    triangle block entry's (9f,) and each diagonal's (n,) position in its data."""
    def build():
        f = np.asarray(faces, np.int64)
        rows = np.concatenate([np.repeat(f, 3, axis=1).ravel(), np.arange(n)])
        cols = np.concatenate([np.tile(f, (1, 3)).ravel(), np.arange(n)])
        key = cols * n + rows                       # column-major order
        uniq, slot = np.unique(key, return_inverse=True)
        counts = np.bincount(uniq // n, minlength=n)
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        return indptr, (uniq % n).astype(np.int32), slot[:9 * len(f)], slot[9 * len(f):]
    return _PATTERNS.get([faces], build, extra=n)


def schur_matrix(blocks: np.ndarray, faces: np.ndarray, n: int) -> sp.csc_matrix:
    """The n x n factored matrix from ``triangle_terms``' (f, 3, 3) blocks, plus eps I."""
    indptr, indices, slot, diag = _schur_pattern(faces, n)
    data = np.bincount(slot, weights=blocks.ravel(), minlength=len(indices))
    data[diag] += REGULARISATION
    return sp.csc_matrix((data, indices, indptr), shape=(n, n))


def corner_maps(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(f, 4, 3) ``M_j = C V_j^-1``: triangle j's gradient ``T_j = X_j M_j`` from its four
    corners ``X_j`` (its three vertices and its fourth, Eq. 14); ``C`` maps corners to edges.
    ``V_j^-1`` by cofactors: its rows are e2 x e3, e3 x e1, e1 x e2 over det V
    (``_corner_maps``, compiled)."""
    return _corner_maps(np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(faces, np.int64))


@njit(cache=True, nogil=True)
def _corner_maps(v, faces):
    f = faces.shape[0]
    m = np.empty((f, 4, 3))
    for j in range(f):
        a, b, c = faces[j, 0], faces[j, 1], faces[j, 2]
        e10, e11, e12 = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        e20, e21, e22 = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        n0 = e11 * e22 - e12 * e21
        n1 = e12 * e20 - e10 * e22
        n2 = e10 * e21 - e11 * e20
        s = np.sqrt(max(np.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-30))
        # the fourth vertex (Eq. 14) less the first, rounded as frames() rounds it
        e30, e31, e32 = (v[a, 0] + n0 / s) - v[a, 0], (v[a, 1] + n1 / s) - v[a, 1], (v[a, 2] + n2 / s) - v[a, 2]
        r00, r01, r02 = e21 * e32 - e22 * e31, e22 * e30 - e20 * e32, e20 * e31 - e21 * e30   # e2 x e3
        r10, r11, r12 = e31 * e12 - e32 * e11, e32 * e10 - e30 * e12, e30 * e11 - e31 * e10   # e3 x e1
        r20, r21, r22 = e11 * e22 - e12 * e21, e12 * e20 - e10 * e22, e10 * e21 - e11 * e20   # e1 x e2
        det = e10 * r00 + e11 * r01 + e12 * r02
        m[j, 1, 0], m[j, 1, 1], m[j, 1, 2] = r00 / det, r01 / det, r02 / det
        m[j, 2, 0], m[j, 2, 1], m[j, 2, 2] = r10 / det, r11 / det, r12 / det
        m[j, 3, 0], m[j, 3, 1], m[j, 3, 2] = r20 / det, r21 / det, r22 / det
        for cc in range(3):                                     # C = [-1 -1 -1; I]
            m[j, 0, cc] = -(m[j, 1, cc] + m[j, 2, cc] + m[j, 3, cc])
    return m


def gradient_operator_from(corner_map: np.ndarray, faces: np.ndarray, n: int) -> sp.csr_matrix:
    """A (3f, n + f) from ``corner_maps``: per triangle ``j`` and column ``c``, the row giving
    ``T_j[:, c]`` from the unknowns ``X`` (the n vertices, then one fourth vertex per triangle)."""
    f = len(faces)
    corners = np.column_stack([faces, n + np.arange(f)])                # (f, 4) unknown ids
    rows = (3 * np.arange(f)[:, None, None] + np.arange(3)[None, None, :]).repeat(4, axis=1)
    cols = np.broadcast_to(corners[:, :, None], (f, 4, 3))
    return sp.csr_matrix((corner_map.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * f, n + f))


def gradient_operator(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """A (3f, n + f): per triangle ``j`` and column ``c``, the row giving ``T_j[:, c]`` of the
    gradient ``T_j = X_j C V_j^-1`` that takes ``vertices`` to the unknowns ``X`` (the n
    vertices, then one fourth vertex per triangle); ``C`` maps the four corners to edges."""
    return gradient_operator_from(corner_maps(vertices, faces), faces, len(vertices))


def transfer_system(target_neutral: np.ndarray, faces: np.ndarray, source_neutral: np.ndarray) -> TransferSystem:
    """Factor Eq. 16 for ``target_neutral`` (n, 3) after aligning it to ``source_neutral``:
    the normal equations assembled triangle by triangle (``triangle_terms``) on the mesh's
    pattern, kept from one face to the next."""
    pose = estimate_similarity_weighted(target_neutral, source_neutral)
    aligned = pose.to_camera(target_neutral)
    n = len(aligned)
    m = corner_maps(aligned, faces)
    schur_blocks, reduced_blocks, inv4 = triangle_terms(m)
    lu = factor_spd(schur_matrix(schur_blocks, faces, n))
    rest = np.vstack([aligned, fourth_vertices(aligned, faces)])
    return TransferSystem(m, lu, inv4, reduced_blocks, n, rest, faces, (pose.rotation, pose.scale, pose.translation))


@dataclass(frozen=True)
class SourceGradients:
    """The source side of Eq. 15 for k shapes, which depends on the source (template) only, so
    a caller transferring the same shapes onto many faces computes it once: per shape the
    triangles it moves and their gradients (the others keep the identity)."""

    triangles: tuple[np.ndarray, ...]     # per shape: (t_k,) triangle rows it moves
    gradients: tuple[np.ndarray, ...]     # per shape: (t_k, 3, 3) Q_j on those triangles
    n_faces: int
    still: np.ndarray                     # (k, n) bool: the vertices each shape leaves where they are
    mean_motion: np.ndarray               # (k, 3) each shape's mean vertex displacement

    @cached_property
    def moving(self) -> np.ndarray:
        """Indices of the shapes that move some triangle (the others transfer to zero)."""
        return np.array([k for k, tri in enumerate(self.triangles) if len(tri)], dtype=np.int64)

    @cached_property
    def moved_flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The moving shapes' triangles and ``(Q_j - I)^T`` ([j, c, d]) end to end: (m + 1,)
        offsets, (T,) triangle rows, (T, 3, 3) blocks; built once (template side)."""
        parts = [self.triangles[k] for k in self.moving]
        ptr = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
        tri = np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)
        blocks = [(self.gradients[k] - np.eye(3)).transpose(0, 2, 1) for k in self.moving]
        change_t = np.ascontiguousarray(np.concatenate(blocks)) if blocks else np.zeros((0, 3, 3))
        return ptr, tri, change_t

    def dense(self) -> np.ndarray:
        """(k, f, 3, 3) every triangle's gradient."""
        q = np.broadcast_to(np.eye(3), (len(self.triangles), self.n_faces, 3, 3)).copy()
        for k, (tri, g) in enumerate(zip(self.triangles, self.gradients)):
            q[k, tri] = g
        return q


def source_gradients(source_neutral: np.ndarray, source_shapes: np.ndarray, faces: np.ndarray,
                     inverse: np.ndarray | None = None) -> SourceGradients:
    """Paper Eq. 15 for (k, n, 3) source shapes (absolute positions) on ``source_neutral``;
    ``inverse``: ``np.linalg.inv(frames(source_neutral, faces))`` when the caller keeps it."""
    inv = np.linalg.inv(frames(source_neutral, faces)) if inverse is None else inverse
    tris, grads, still, mean = [], [], [], []
    for shape in source_shapes:
        # triangles the shape does not move keep the identity gradient
        moved = np.any(shape != source_neutral, axis=1)
        tri = np.flatnonzero(moved[faces].any(axis=1))
        tris.append(tri)
        grads.append(frames(shape, faces[tri]) @ inv[tri] if len(tri) else np.zeros((0, 3, 3)))
        still.append(~moved)
        mean.append((shape - source_neutral).mean(axis=0))
    n = len(source_neutral)
    return SourceGradients(tuple(tris), tuple(grads), len(faces), np.array(still, bool).reshape(-1, n),
                           np.array(mean, np.float64).reshape(-1, 3))


def transfer(source_neutral: np.ndarray, source_shapes: np.ndarray | None, target_neutral: np.ndarray,
             faces: np.ndarray, system: TransferSystem | None = None,
             gradients: SourceGradients | None = None) -> np.ndarray:
    """Deformation transfer of (k, n, 3) source shapes (absolute positions) onto
    ``target_neutral``; returns (k, n, 3) target displacements from ``target_neutral``.
    ``system``: ``transfer_system(target_neutral, faces, source_neutral)`` when the caller has
    it; ``gradients``: ``source_gradients(source_neutral, source_shapes, faces)``, likewise
    (``source_shapes`` is then not needed: None will do)."""
    system = system or transfer_system(target_neutral, faces, source_neutral)
    gradients = gradients or source_gradients(source_neutral, source_shapes, faces)
    rot, scale, trans = system.align
    # displacements in the aligned frame, turned back to the target's (a similarity's linear part)
    disp = (system.solve_changes(gradients) @ rot) / scale
    # the solve fixes each shape up to a translation: anchor it where the source does not move
    # (zero displacement there on average), or by the source's mean motion for a global shape
    count = gradients.still.sum(axis=1)
    anchored = count >= 3
    shift = np.einsum("kn,knd->kd", gradients.still.astype(np.float64), disp) / np.maximum(count, 1)[:, None]
    # a global shape (fewer than 3 still vertices) keeps the source's mean motion instead
    shift[~anchored] = disp[~anchored].mean(axis=1) - (gradients.mean_motion[~anchored] @ rot) / scale
    disp -= shift[:, None, :]
    return disp


class EqualityRows:
    """Exact equality rows ``C x = d`` on a least-squares solution of a factored system ``S``
    (Lagrange multipliers by the capacitance matrix ``C S^-1 C^T``): ``S^-1 C^T`` and the
    capacitance are computed once (``C``: (r, n) sparse, on the system's unknowns), then
    :meth:`correction` gives the change that makes any solution meet the rows, for all rows
    or an active subset of them.  Used by :func:`transfer_with_handles` and by the rigs'
    contact rows (templates/ict/rig.py ``keep_lips_apart``)."""

    def __init__(self, lu, c: sp.spmatrix):
        self.c = sp.csr_matrix(c)
        self.y = solve_columns(lu, self.c.T.toarray())                     # S^-1 C^T
        self.cap = np.asarray(self.c @ self.y)                             # C S^-1 C^T

    def correction(self, violation: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """(n, ...) what to subtract from a solution whose rows miss their values by
        ``violation`` ((r, ...) ``C x - d``, or only the ``rows`` given: a bool or index subset),
        the least change in the system's norm that makes them exact."""
        if rows is None:
            return self.y @ np.linalg.solve(self.cap, violation)
        return self.y[:, rows] @ np.linalg.solve(self.cap[np.ix_(rows, rows)], violation)


def transfer_with_handles(source_neutral: np.ndarray, source_shapes: np.ndarray, target_neutral: np.ndarray,
                          faces: np.ndarray, fixed: np.ndarray, fixed_disp: np.ndarray,
                          equal: sp.spmatrix | None = None, offsets: np.ndarray | None = None,
                          axes: tuple[int, ...] = (0, 1, 2), align=None) -> np.ndarray:
    """Eq. 16 with equality constraints: deformation transfer of (k, n, 3) source shapes
    (absolute positions) onto ``target_neutral`` (n, 3), the least-squares fit to the source
    gradients subject to

    * the ``fixed`` vertices (m,) taking the displacements ``fixed_disp`` (k, m, 3), and
    * the rows ``equal`` (r, n) of vertex positions (e.g. a vertex minus a point interpolated on
      an edge), holding ``equal @ X[:, a] = offsets[..., a]`` ((k, r) each) on the shape's vertex
      positions ``X`` for each coordinate ``a`` in ``axes``.

    The rows are exact (Lagrange multipliers, by the capacitance matrix ``C S^-1 C^T`` on the one
    factorisation of the normal equations ``S``, their fourth vertices eliminated).  The coordinates are those of the target's
    frame, so the similarity ``align`` (rotation, scale, translation) taking the target to the
    source frame (a ``TransferSystem.align``; default: estimated from the two neutrals) turns the
    source gradients into it (``R^T Q R``) instead of turning the target.  Every connected part of
    the mesh needs a fixed vertex.  One factorisation for all k shapes.  Returns (k, n, 3)
    displacements from ``target_neutral``."""
    if align is None:
        pose = estimate_similarity_weighted(target_neutral, source_neutral)
        align = (pose.rotation, pose.scale, pose.translation)
    rot = align[0]
    n, f, k = len(target_neutral), len(faces), len(source_shapes)
    a = gradient_operator(target_neutral, faces).tocsc()
    is_fixed = np.zeros(n, bool)
    is_fixed[fixed] = True
    free = np.flatnonzero(~is_fixed)
    m = len(free)
    q = rot.T @ source_gradients(source_neutral, source_shapes, faces).dense() @ rot    # target frame
    b = q.transpose(1, 3, 0, 2).reshape(3 * f, k * 3)                # [(j, c), (shape, d)]
    pinned = (target_neutral[fixed][None] + fixed_disp).transpose(1, 0, 2).reshape(len(fixed), k * 3)
    b = b - a[:, fixed] @ pinned
    a_free = a[:, np.concatenate([free, n + np.arange(f)])]          # free vertices, then fourth vertices
    rest = np.vstack([target_neutral[free], fourth_vertices(target_neutral, faces)])
    normal = (a_free.T @ a_free + REGULARISATION * sp.identity(m + f)).tocsr()
    rhs = np.asarray(a_free.T @ b) + REGULARISATION * np.tile(rest, (1, k))
    # each fourth vertex belongs to one triangle: eliminate them exactly (as transfer_system)
    n_v4 = normal[:m, m:]
    inv4 = 1.0 / normal[m:, m:].diagonal()
    schur = (normal[:m, :m] - n_v4 @ sp.diags(inv4) @ n_v4.T).tocsc()
    reduced = rhs[:m] - n_v4 @ (inv4[:, None] * rhs[m:])
    lu = factor_spd(schur)
    sol = solve_columns(lu, reduced)
    if equal is not None and equal.shape[0]:
        c = sp.csc_matrix(equal)
        rows = EqualityRows(lu, c[:, free])
        cols = [3 * shape + ax for shape in range(k) for ax in axes]
        d = np.asarray(offsets)[..., list(axes)].transpose(1, 0, 2).reshape(equal.shape[0], -1)
        d = d - c[:, fixed] @ pinned[:, cols]
        sol[:, cols] -= rows.correction(rows.c @ sol[:, cols] - d)
    x = np.empty((n, k * 3))
    x[free] = sol
    x[fixed] = pinned
    return x[:n].reshape(n, k, 3).transpose(1, 0, 2) - target_neutral[None]
