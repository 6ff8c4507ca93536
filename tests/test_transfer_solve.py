"""The rig's shared solves: the deformation transfer's sparse right-hand side against the
dense one, and the topology cache's factorisations (built once, right answers)."""
import numpy as np
import trimesh

from toonface.geom.deformation_transfer import source_gradients, transfer_system
from toonface.geom.folds import turned_over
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


def test_reduced_operator_gives_the_same_changes_for_many_shapes(monkeypatch):
    """solve_changes with the system's reduced operator (the fourth vertices eliminated from
    the right-hand side once: taken from REDUCED_FROM shapes on) solves as the two-step product,
    up to the translation rounding leaves in the null space."""
    from toonface.geom import deformation_transfer

    v, f = sphere()
    rng = np.random.default_rng(5)
    shapes = []
    for k in range(10):
        s = v.copy()
        near = v @ rng.normal(size=3) > 0.3
        s[near] += 0.05 * rng.normal(size=(near.sum(), 3))
        shapes.append(s)
    shapes = np.stack(shapes)
    target = v * [1.2, 0.95, 1.05]
    system = transfer_system(target, f, v)
    grads = source_gradients(v, shapes, f)
    monkeypatch.setattr(deformation_transfer, "REDUCED_FROM", 10 ** 9)
    two_step = system.solve_changes(grads)
    assert "reduced_operator" not in vars(system)
    monkeypatch.setattr(deformation_transfer, "REDUCED_FROM", 8)
    reduced = system.solve_changes(grads)
    assert "reduced_operator" in vars(system)         # built on first use, kept for the next
    assert np.abs(two_step).max() > 1e-3
    # rounding moves each shape along the weakly regularised translation null space (which the
    # transfer's anchoring removes): the two agree up to one tiny translation per shape
    diff = reduced - two_step
    assert np.abs(diff - diff.mean(axis=1, keepdims=True)).max() < 1e-9 * np.abs(two_step).max()
    assert np.abs(diff).max() < 1e-6 * np.abs(two_step).max()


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
