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

from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.sparse_solve import factor_spd, solve_columns

# V4 = V1 + (V2 - V1) x (V3 - V1) / sqrt(|(V2 - V1) x (V3 - V1)|)   (Eq. 14)
REGULARISATION = 1e-8   # weight tying vertices to the target neutral (removes the translation null space)
REDUCED_FROM = 8        # shapes from which solve_changes builds the system's reduced operator once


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
    """

    matrix: sp.csr_matrix          # A: (3f, n + f)
    lu: object                     # factorisation of the Schur complement on the n vertices
    coupling: sp.csr_matrix        # N_v4: (n, f) block of A^T A + eps I
    inv_diag4: np.ndarray          # (f,) inverse of the (diagonal) N_44 block
    n_vertices: int
    target_rest: np.ndarray        # (n + f, 3) target neutral with its fourth vertices (aligned frame)
    faces: np.ndarray
    align: tuple                   # (rotation, scale, translation) target -> source frame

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

    @cached_property
    def reduced_operator(self) -> sp.csr_matrix:
        """(n, 3f) ``A_v^T - N_v4 N_44^-1 A_4^T``: the right-hand side ``A^T b`` with the fourth
        vertices eliminated in one sparse product, for a system solved for many shapes (the
        (n + f, 3k) intermediate and the coupling product are not built per call)."""
        n = self.n_vertices
        at = self.matrix.T.tocsr()
        return (at[:n] - self.coupling @ sp.diags(self.inv_diag4) @ at[n:]).tocsr()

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
        if len(moving) >= REDUCED_FROM:
            reduced = (self.reduced_operator @ gradients.change).toarray()
        else:
            rhs = (self.matrix.T @ gradients.change).toarray()
            reduced = rhs[:n] - self.coupling @ (self.inv_diag4[:, None] * rhs[n:])
        x = solve_columns(self.lu, reduced)
        out[moving] = x.reshape(n, len(moving), 3).transpose(1, 0, 2)   # shapes that move nothing stay 0
        return out


def gradient_operator(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """A (3f, n + f): per triangle ``j`` and column ``c``, the row giving ``T_j[:, c]`` of the
    gradient ``T_j = X_j C V_j^-1`` that takes ``vertices`` to the unknowns ``X`` (the n
    vertices, then one fourth vertex per triangle); ``C`` maps the four corners to edges."""
    n, f = len(vertices), len(faces)
    inv = np.linalg.inv(frames(vertices, faces))                       # (f, 3, 3)
    c = np.array([[-1.0, -1.0, -1.0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])  # corners -> edges
    m = c @ inv                                                         # (f, 4, 3): T_j = X_j M_j
    corners = np.column_stack([faces, n + np.arange(f)])                # (f, 4) unknown ids
    rows = (3 * np.arange(f)[:, None, None] + np.arange(3)[None, None, :]).repeat(4, axis=1)
    cols = np.broadcast_to(corners[:, :, None], (f, 4, 3))
    return sp.csr_matrix((m.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * f, n + f))


def transfer_system(target_neutral: np.ndarray, faces: np.ndarray, source_neutral: np.ndarray) -> TransferSystem:
    """Factor Eq. 16 for ``target_neutral`` (n, 3) after aligning it to ``source_neutral``."""
    pose = estimate_similarity_weighted(target_neutral, source_neutral)
    aligned = pose.to_camera(target_neutral)
    n, f = len(aligned), len(faces)
    a = gradient_operator(aligned, faces)
    normal = (a.T @ a + REGULARISATION * sp.identity(n + f)).tocsr()
    # each fourth vertex belongs to one triangle only, so N_44 is diagonal and can be eliminated
    # exactly (Schur complement): the factorised system is n x n instead of (n + f) x (n + f)
    n_vv, n_v4 = normal[:n, :n], normal[:n, n:]
    inv4 = 1.0 / normal[n:, n:].diagonal()
    schur = (n_vv - n_v4 @ sp.diags(inv4) @ n_v4.T).tocsc()
    lu = factor_spd(schur)
    rest = np.vstack([aligned, fourth_vertices(aligned, faces)])
    return TransferSystem(a, lu, n_v4.tocsr(), inv4, n, rest, faces, (pose.rotation, pose.scale, pose.translation))


@dataclass(frozen=True)
class SourceGradients:
    """The source side of Eq. 15 for k shapes, which depends on the source (template) only, so
    a caller transferring the same shapes onto many faces computes it once: per shape the
    triangles it moves and their gradients (the others keep the identity)."""

    triangles: tuple[np.ndarray, ...]     # per shape: (t_k,) triangle rows it moves
    gradients: tuple[np.ndarray, ...]     # per shape: (t_k, 3, 3) Q_j on those triangles
    n_faces: int

    @cached_property
    def moving(self) -> np.ndarray:
        """Indices of the shapes that move some triangle (the others transfer to zero)."""
        return np.array([k for k, tri in enumerate(self.triangles) if len(tri)], dtype=np.int64)

    @cached_property
    def change(self) -> sp.csr_matrix:
        """(3f, 3m) sparse ``b - b_I`` of the moving shapes: row (triangle j, column c), column
        (shape, coordinate d) holds ``Q_j[d, c] - I[d, c]``; built once (template side)."""
        rows, cols, vals = [], [], []
        c, d = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")      # (c, d) grids
        for s, k in enumerate(self.moving):
            tri = self.triangles[k]
            delta = self.gradients[k] - np.eye(3)                          # (t, d, c)
            rows.append((3 * tri[:, None, None] + c[None]).ravel())        # row (j, c)
            cols.append(np.broadcast_to(3 * s + d[None], (len(tri), 3, 3)).ravel())   # column (shape, d)
            vals.append(delta.transpose(0, 2, 1).ravel())                  # Q_j[d, c] at [(c, d)]
        if not rows:
            return sp.csr_matrix((3 * self.n_faces, 0))
        # rows-major: the product with the system's reduced operator (csr) takes it as it is
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(3 * self.n_faces, 3 * len(self.moving)))

    def dense(self) -> np.ndarray:
        """(k, f, 3, 3) every triangle's gradient."""
        q = np.broadcast_to(np.eye(3), (len(self.triangles), self.n_faces, 3, 3)).copy()
        for k, (tri, g) in enumerate(zip(self.triangles, self.gradients)):
            q[k, tri] = g
        return q


def source_gradients(source_neutral: np.ndarray, source_shapes: np.ndarray, faces: np.ndarray) -> SourceGradients:
    """Paper Eq. 15 for (k, n, 3) source shapes (absolute positions) on ``source_neutral``."""
    inv = np.linalg.inv(frames(source_neutral, faces))
    tris, grads = [], []
    for shape in source_shapes:
        # triangles the shape does not move keep the identity gradient
        moved = np.any(shape != source_neutral, axis=1)
        tri = np.flatnonzero(moved[faces].any(axis=1))
        tris.append(tri)
        grads.append(frames(shape, faces[tri]) @ inv[tri] if len(tri) else np.zeros((0, 3, 3)))
    return SourceGradients(tuple(tris), tuple(grads), len(faces))


def transfer(source_neutral: np.ndarray, source_shapes: np.ndarray, target_neutral: np.ndarray,
             faces: np.ndarray, system: TransferSystem | None = None,
             gradients: SourceGradients | None = None) -> np.ndarray:
    """Deformation transfer of (k, n, 3) source shapes (absolute positions) onto
    ``target_neutral``; returns (k, n, 3) target displacements from ``target_neutral``.
    ``system``: ``transfer_system(target_neutral, faces, source_neutral)`` when the caller has
    it; ``gradients``: ``source_gradients(source_neutral, source_shapes, faces)``, likewise."""
    system = system or transfer_system(target_neutral, faces, source_neutral)
    gradients = gradients or source_gradients(source_neutral, source_shapes, faces)
    rot, scale, trans = system.align
    # displacements in the aligned frame, turned back to the target's (a similarity's linear part)
    disp = (system.solve_changes(gradients) @ rot) / scale
    # the solve fixes each shape up to a translation: anchor it where the source does not move
    # (zero displacement there on average), or by the source's mean motion for a global shape
    src_disp = source_shapes - source_neutral[None]
    for k in range(len(disp)):
        still = ~np.any(src_disp[k] != 0, axis=1)
        if still.sum() >= 3:
            disp[k] -= disp[k][still].mean(axis=0)
        else:
            disp[k] += (src_disp[k].mean(axis=0) @ rot) / scale - disp[k].mean(axis=0)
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
