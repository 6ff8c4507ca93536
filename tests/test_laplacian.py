"""The Laplacian machinery of the fine stage (paper Eq. 9-10)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toonface.geom.laplacian import laplacian_deform, uniform_laplacian


def grid_mesh(n=12):
    ys, xs = np.mgrid[0:n, 0:n].astype(float)
    z = 0.3 * np.sin(xs / 3.0) * np.cos(ys / 4.0)
    v = np.column_stack([xs.ravel(), ys.ravel(), z.ravel()])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])
    return v, f


def test_uniform_laplacian_convention():
    v, f = grid_mesh()
    lap = uniform_laplacian(len(v), f)
    assert np.allclose(lap.diagonal(), 1.0)
    assert np.allclose(np.asarray(lap.sum(axis=1)).ravel(), 0.0)
    # an interior vertex minus the mean of its neighbours
    i = 5 * 12 + 5
    nbrs = lap[i].indices[lap[i].indices != i]
    assert np.allclose(lap[i] @ v, v[i] - v[nbrs].mean(axis=0))


def test_targets_equal_positions_leave_mesh_unchanged():
    v, f = grid_mesh()
    anchors = np.array([0, 11, 60, 100, 143])
    out = laplacian_deform(v, f, anchors, v[anchors])
    assert np.abs(out - v).max() < 1e-9


def test_reaches_anchors_and_stays_smooth():
    v, f = grid_mesh()
    anchors = np.array([0, 11, 132, 143, 66])
    targets = v[anchors].copy()
    targets[4] += [0.0, 0.0, 2.0]  # pull the middle up
    out = laplacian_deform(v, f, anchors, targets, weight=100.0)
    assert np.abs(out[anchors] - targets).max() < 0.02
    # the neighbourhood follows, the far corners do not
    assert out[67, 2] - v[67, 2] > 1.0
    assert np.abs(out[[0, 143]] - v[[0, 143]]).max() < 0.02


def test_commutes_with_rigid_motion():
    v, f = grid_mesh()
    anchors = np.array([0, 11, 132, 143, 66, 30])
    targets = v[anchors] + np.random.default_rng(0).normal(0, 0.5, (len(anchors), 3))
    rot = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()
    t = np.array([3.0, -1.0, 7.0])
    out = laplacian_deform(v, f, anchors, targets)
    out_moved = laplacian_deform(v @ rot.T + t, f, anchors, targets @ rot.T + t)
    assert np.abs(out_moved - (out @ rot.T + t)).max() < 1e-8


@pytest.mark.parametrize("weight", [1.0, 10.0])
def test_anchor_weight_trades_fit_for_shape(weight):
    v, f = grid_mesh()
    anchors = np.array([66])
    targets = v[anchors] + [0, 0, 3.0]
    out = laplacian_deform(v, f, anchors, targets, weight=weight)
    err = np.linalg.norm(out[66] - targets[0])
    assert err < (0.5 if weight == 10.0 else 3.0)
