"""Breadth-first background diffusion (paper Sec. 3.2.3) and projected UVs (Eq. 12)."""
import numpy as np

from toonface.fit.texture import bfs_diffuse, project_uv
from toonface.types import Pose


def naive_bfs(image, known):
    """Reference: visit unknown pixels ring by ring (chessboard distance), each the mean of its
    visited 8-neighbours, with an explicit per-pixel loop."""
    from scipy import ndimage

    out = image.astype(float).copy()
    vis = known.copy()
    dist = ndimage.distance_transform_cdt(~known, metric="chessboard")
    h, w = known.shape
    for d in range(1, dist.max() + 1):
        ring = np.argwhere(dist == d)
        new = []
        for y, x in ring:
            ys, xs = slice(max(0, y - 1), y + 2), slice(max(0, x - 1), x + 2)
            m = vis[ys, xs]
            new.append(out[ys, xs][m].mean(axis=0))
        for (y, x), v in zip(ring, new):
            out[y, x] = v
        vis[dist == d] = True
    return out


def test_bfs_matches_naive_loop():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (24, 31, 3)).astype(np.uint8)
    known = np.zeros((24, 31), bool)
    known[8:15, 10:18] = True
    known[2, 2] = True
    assert np.allclose(bfs_diffuse(img, known), naive_bfs(img, known), atol=1e-3)


def test_bfs_keeps_known_and_fills_constant():
    img = np.zeros((40, 40, 3), np.uint8)
    img[10:20, 10:20] = (200, 100, 50)
    known = np.zeros((40, 40), bool)
    known[10:20, 10:20] = True
    out = bfs_diffuse(img, known)
    assert np.allclose(out, (200, 100, 50))


def test_project_uv_is_orthographic_projection():
    pose = Pose(np.eye(3), 1000.0, np.array([200.0, -100.0, 0.0]))
    v = np.array([[0.0, 0.0, 0.0], [0.1, 0.05, 0.3]])
    uv = project_uv(pose, v, (100, 50, 300, 250))
    # camera x = 1000*x + 200 -> image x; image y = -(1000*y - 100)
    assert np.allclose(uv[0], [(200 - 100) / 200, (100 - 50) / 200])
    assert np.allclose(uv[1], [(300 - 100) / 200, (50 - 50) / 200])
