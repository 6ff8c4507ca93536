"""geom/spatial_field.py and its use by the MakeHuman rig's settle_contacts step
(templates/makehuman/contacts.py): a smooth field of space moves coincident points alike."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from toonface.geom.spatial_field import (
    SpatialField,
    active_second_differences,
    damp_in_balls,
    trilinear_weights,
)
from toonface.templates.makehuman.contacts import ContactRegion, settle_residual


def grid_second_differences(shape: tuple[int, int, int]) -> sp.csr_matrix:
    """Reference: the whole grid's second differences along each axis at its inner nodes
    (rows: x, then y, then z), built from 1-D operators by Kronecker products."""
    def second(m: int) -> sp.csr_matrix:
        return sp.diags([np.ones(m - 2), -2.0 * np.ones(m - 2), np.ones(m - 2)], [0, 1, 2], shape=(m - 2, m))

    eye = [sp.identity(m) for m in shape]
    return sp.vstack([sp.kron(sp.kron(second(shape[0]), eye[1]), eye[2]),
                      sp.kron(sp.kron(eye[0], second(shape[1])), eye[2]),
                      sp.kron(sp.kron(eye[0], eye[1]), second(shape[2]))]).tocsr()


def smooth_field(points, values, spacing):
    return SpatialField(points, spacing).fit(values)


def test_trilinear_weights_reproduce_positions():
    rng = np.random.default_rng(0)
    p = rng.uniform(0.0, 0.03, (200, 3))
    shape = (5, 5, 5)
    w = trilinear_weights(p, np.zeros(3), 0.01, shape)
    nodes = np.stack(np.meshgrid(*[np.arange(s) * 0.01 for s in shape], indexing="ij"), axis=-1).reshape(-1, 3)
    assert np.allclose(w.sum(axis=1), 1.0)
    assert np.allclose(w @ nodes, p)


def test_second_differences_vanish_on_linear_fields():
    shape = (4, 5, 6)
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), axis=-1).reshape(-1, 3)
    d = active_second_differences(shape, np.ones(int(np.prod(shape)), bool))
    assert d.shape == (2 * 5 * 6 + 4 * 3 * 6 + 4 * 5 * 4, idx.shape[0])
    assert np.allclose(d @ (idx @ np.array([0.3, -1.0, 2.0])), 0.0)
    assert not np.allclose(d @ (idx[:, 1] ** 2.0), 0.0)


def test_smooth_field_keeps_a_linear_field_and_smooths_fine_detail():
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.02, 0.02, (3000, 3))
    linear = p @ np.array([[0.1, 0.0, 0.0], [0.0, -0.2, 0.05], [0.0, 0.0, 0.1]])
    assert np.abs(smooth_field(p, linear, 0.006) - linear).max() < 1e-8
    # a jump at y = 0 (two sheets that meet there, moved apart by a mesh deformation) is
    # averaged: points on either side of it, 0.2 mm apart, move alike
    jump = np.where(p[:, 1:2] > 0, 1e-3, -1e-3) * np.array([[0.0, 1.0, 0.0]])
    out = smooth_field(p, jump, 0.006)
    near = np.abs(p[:, 1]) < 1e-4
    assert near.sum() > 5
    assert np.abs(out[near, 1]).max() < 0.35e-3


def test_settle_residual_keeps_contacts_and_leaves_the_rest():
    """Two sheets touching along y = 0 (lips), residual pulling them 2 mm apart: within the
    region's core the sheets stay touching (coincident points move alike), beyond its rim the
    residual is untouched."""
    x, z = np.meshgrid(np.linspace(-0.06, 0.06, 61), np.linspace(-0.01, 0.01, 5))
    sheet = np.column_stack([x.ravel(), np.zeros(x.size), z.ravel()])
    base = np.vstack([sheet, sheet])                  # upper sheet, then lower sheet, coincident
    n = len(sheet)
    residual = np.zeros_like(base)
    residual[:n, 1], residual[n:, 1] = 1e-3, -1e-3
    region = ContactRegion("mouth", np.zeros(3), core=0.03, rim=0.045, spacing=0.008)
    out = settle_residual(base, residual, region)
    d = np.linalg.norm(base - region.centre, axis=1)
    core = d[:n] < region.core
    assert np.abs(out[:n][core] - out[n:][core]).max() < 1e-9
    outside = d >= region.rim
    assert np.array_equal(out[outside], residual[outside])


def test_active_second_differences_match_the_full_grid_inside():
    """On a fully active grid, the active operator is the full one (same rows up to order)."""
    shape = (4, 5, 3)
    full = grid_second_differences(shape)
    act = active_second_differences(shape, np.ones(int(np.prod(shape)), bool))
    assert act.shape == full.shape
    assert np.allclose((act.T @ act).toarray(), (full.T @ full).toarray())


def test_damp_in_balls_scales_the_core_and_leaves_beyond_the_rim():
    """A displacement damped about a point: scaled by the factor within the core, its own past
    the rim, in between a smooth blend (never outside the two); ``where`` points only, and
    every field of a stack alike."""
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.02, 0.02, (4000, 3))
    values = rng.normal(0.0, 1e-3, (2, 4000, 3))
    centre = np.zeros(3)
    where = p[:, 0] < 0.01
    out = damp_in_balls(p, values, centre, 0.004, 0.012, 0.25, where=where)
    d = np.linalg.norm(p, axis=1)
    core, beyond, blend = (d < 0.004) & where, (d >= 0.012) | ~where, (d >= 0.004) & (d < 0.012) & where
    assert core.sum() > 10 and blend.sum() > 100
    assert np.allclose(out[:, core], 0.25 * values[:, core])
    assert np.array_equal(out[:, beyond], values[:, beyond])
    ratio = out[:, blend] / values[:, blend]
    assert np.all((ratio > 0.25 - 1e-12) & (ratio < 1 + 1e-12))
    assert np.allclose(ratio[0], ratio[1])              # one scale per point, every field alike
    # nearer the centre, damped more
    order = np.argsort(d[blend])
    assert np.all(np.diff(ratio[0, order, 0]) >= -1e-12)
    zero = damp_in_balls(p, values[0], centre, 0.004, 0.012, 0.0)
    assert np.array_equal(zero[d < 0.004], np.zeros(((d < 0.004).sum(), 3)))
