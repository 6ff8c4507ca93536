"""The rig's shared solves: the deformation transfer's sparse right-hand side against the
dense one, and the topology cache's factorisations (built once, right answers)."""
import numpy as np
import scipy.sparse as sp
import trimesh

from toonface.geom.deformation_transfer import (
    REGULARISATION,
    corner_maps,
    gradient_operator,
    schur_matrix,
    source_gradients,
    transfer_system,
    triangle_terms,
)
from toonface.geom.folds import moved_turned_over, turned_over
from toonface.geom.laplacian import (
    cached_bilaplacian,
    cached_bilaplacian_solver,
    solve_with_fixed,
    uniform_laplacian,
)


def sphere():
    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def test_sparse_right_hand_side_solves_as_the_dense_one():
    """solve_changes (only the moved triangles' gradient change) gives the dense solve's
    vertices less the target rest, for local and global shapes on a squashed target."""
    v, f = sphere()
    rng = np.random.default_rng(3)
    local = v.copy()
    near = v[:, 2] > 0.6
    local[near] += 0.1 * rng.normal(size=(near.sum(), 3))
    twisted = v @ np.array([[1.0, 0.2, 0], [0, 1, 0], [0, 0, 0.8]])
    shapes = np.stack([local, twisted, v])            # the last one does not move at all
    target = v * [1.3, 0.9, 1.1] + [0.2, 0, 0]
    system = transfer_system(target, f, v)
    grads = source_gradients(v, shapes, f)
    assert len(grads.triangles[2]) == 0 and 0 < len(grads.triangles[0]) < len(f)
    dense = system.solve(grads.dense()) - system.target_rest[None, :len(v)]
    sparse = system.solve_changes(grads)
    # the dense solve carries rounding in the (weakly regularised) translation null space,
    # which the transfer's anchoring removes: the two agree up to one translation per shape
    diff = sparse - dense
    assert np.abs(diff - diff.mean(axis=1, keepdims=True)).max() < 1e-9 * np.abs(dense).max()
    assert np.abs(diff).max() < 1e-6 * np.abs(dense).max()
    assert np.abs(sparse[2]).max() < 1e-12
    assert np.abs(sparse[0]).max() > 1e-3


def sparse_change(grads) -> sp.csr_matrix:
    """(3f, 3m) ``b - b_I`` of the moving shapes as a sparse matrix: row (triangle j, column c),
    column (shape, coordinate d) holds ``Q_j[d, c] - I[d, c]`` (the product reduced_rhs must equal)."""
    rows, cols, vals = [], [], []
    c, d = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    for s, k in enumerate(grads.moving):
        tri = grads.triangles[k]
        delta = grads.gradients[k] - np.eye(3)                          # (t, d, c)
        rows.append((3 * tri[:, None, None] + c[None]).ravel())
        cols.append(np.broadcast_to(3 * s + d[None], (len(tri), 3, 3)).ravel())
        vals.append(delta.transpose(0, 2, 1).ravel())
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * grads.n_faces, 3 * len(grads.moving)))


def test_triangle_by_triangle_right_hand_side_is_the_sparse_product():
    """solve_changes' right-hand side (``reduced_rhs``: each moved triangle's block added on its
    three vertices) equals the two-step sparse product ``A^T (b - b_I)`` with the fourth
    vertices eliminated through the coupling block, for ten local shapes and one that moves
    nothing."""
    v, f = sphere()
    rng = np.random.default_rng(5)
    shapes = []
    for k in range(10):
        s = v.copy()
        near = v @ rng.normal(size=3) > 0.3
        s[near] += 0.05 * rng.normal(size=(near.sum(), 3))
        shapes.append(s)
    shapes.append(v.copy())
    shapes = np.stack(shapes)
    target = v * [1.2, 0.95, 1.05]
    system = transfer_system(target, f, v)
    grads = source_gradients(v, shapes, f)
    assert list(grads.moving) == list(range(10))
    n = len(v)
    rhs = (system.matrix.T @ sparse_change(grads)).toarray()
    two_step = rhs[:n] - system.coupling @ (system.inv_diag4[:, None] * rhs[n:])
    blockwise = system.reduced_rhs(grads)
    assert blockwise.shape == two_step.shape and np.abs(two_step).max() > 1.0
    assert np.abs(blockwise - two_step).max() < 1e-10 * np.abs(two_step).max()
    changes = system.solve_changes(grads)
    assert np.abs(changes[10]).max() == 0 and np.abs(changes[:10]).max() > 1e-3


def test_bilaplacian_solver_is_factored_once_per_fixed_set():
    v, f = sphere()
    fixed = np.flatnonzero(v[:, 2] < 0.2)
    a = cached_bilaplacian_solver(len(v), f, fixed)
    assert cached_bilaplacian_solver(len(v), f.copy(), fixed.copy()) is a      # same content, same factorisation
    assert cached_bilaplacian_solver(len(v), f, fixed[1:]) is not a
    lap = uniform_laplacian(len(v), f)
    assert abs(cached_bilaplacian(len(v), f) - (lap.T @ lap)).max() < 1e-12
    values = np.random.default_rng(0).normal(size=(len(fixed), 3))
    want = solve_with_fixed((lap.T @ lap).tocsr(), fixed, values)
    assert np.allclose(a.solve(values), want)


def test_turned_over_matches_numpy():
    """geom/folds.turned_over (the rig's unfolding check) finds the triangles numpy's cross
    products call turned over, the invalid rows left out."""
    v, f = sphere()
    rng = np.random.default_rng(5)
    n0 = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    posed = v + rng.normal(0, 0.15, v.shape)
    n1 = np.cross(posed[f[:, 1]] - posed[f[:, 0]], posed[f[:, 2]] - posed[f[:, 0]])
    valid = rng.random(len(f)) > 0.2
    want = np.flatnonzero((np.einsum("ij,ij->i", n0, n1) <= 0) & valid)
    assert len(want) > 5
    assert np.array_equal(turned_over(n0, valid, posed, f), want)


def test_moved_turned_over_is_turned_over_on_the_moved_triangles():
    """folds.moved_turned_over (the unfolding's first check) finds, among the triangles a
    displacement moves, those turned_over finds on the moved subset; a displacement that moves
    nothing turns nothing over, and a fold where nothing moves is not its concern."""
    v, f = sphere()
    rng = np.random.default_rng(7)
    n0 = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    valid = rng.random(len(f)) > 0.1
    disp = np.where((v[:, 2] > 0.3)[:, None], rng.normal(0, 0.2, v.shape), 0.0)
    moved = np.flatnonzero(np.any(disp[f] != 0, axis=(1, 2)))
    want = moved[turned_over(n0[moved], valid[moved], v + disp, f[moved])]
    assert len(want) > 3 and len(moved) < len(f)
    assert np.array_equal(moved_turned_over(n0, valid, v, disp, f), want)
    assert len(moved_turned_over(n0, valid, v, np.zeros_like(v), f)) == 0
    flipped = -n0                                            # every rest normal reversed
    assert len(moved_turned_over(flipped, valid, v, np.zeros_like(v), f)) == 0


def test_triangle_by_triangle_assembly_is_the_normal_equations():
    """transfer_system assembles the Schur complement and the reduced operator per triangle on
    a cached pattern: they equal the products of the gradient operator A built whole
    (A^T A + eps I with the fourth vertices eliminated), on a squashed target."""
    v, f = sphere()
    target = v * [1.3, 0.9, 1.1] + np.random.default_rng(1).normal(scale=0.02, size=v.shape)
    n = len(v)
    a = gradient_operator(target, f)
    normal = (a.T @ a + REGULARISATION * sp.identity(n + len(f))).tocsr()
    n_v4, inv4 = normal[:n, n:], 1.0 / normal[n:, n:].diagonal()
    schur = (normal[:n, :n] - n_v4 @ sp.diags(inv4) @ n_v4.T).toarray()
    at = a.T.tocsr()
    reduced = (at[:n] - n_v4 @ sp.diags(inv4) @ at[n:]).toarray()
    blocks, reduced_blocks, inv4_t = triangle_terms(corner_maps(target, f))
    scale = np.abs(schur).max()
    assert np.abs(schur_matrix(blocks, f, n).toarray() - schur).max() < 1e-12 * scale
    assert np.abs(inv4_t - inv4).max() < 1e-12 * np.abs(inv4).max()
    system = transfer_system(target, f, target)           # aligned to itself: the same frame
    # the reduced right-hand side operator, column by column of A^T's (triangle j, c) rows
    cols = np.zeros((3 * len(f), 3))
    probe = np.zeros((len(f), 3, 3))
    probe[:, 0, 0] = 1.0                                 # (Q_j - I)[d=0, c=0] = 1 on every triangle
    blocks_rhs = np.einsum("jac,jdc->jad", reduced_blocks, probe)
    via_blocks = np.zeros(n)
    np.add.at(via_blocks, f.ravel(), blocks_rhs[:, :, 0].ravel())
    cols[0::3, 0] = 1.0
    assert np.abs(via_blocks - (reduced @ cols)[:, 0]).max() < 1e-12 * np.abs(reduced).max()
    assert np.abs(system.matrix.toarray() - a.toarray()).max() < 1e-12 * np.abs(a.toarray()).max()
    assert np.abs(system.coupling.toarray() - n_v4.toarray()).max() < 1e-12 * np.abs(n_v4.toarray()).max()
