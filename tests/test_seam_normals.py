"""geom/mesh.seam_weld and vertex_normals(weld=...): a surface cut by its UV layout shades as
one, a crease stays sharp, and copies that move apart in a shape are never joined."""
from __future__ import annotations

import numpy as np

from toonface.geom.mesh import seam_weld, vertex_normals


def _strip(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Two quads meeting along the edge x = 0 at ``angle_deg`` of fold, the shared edge's two
    vertices duplicated (a UV seam): vertices 0-3 left quad, 4-7 right quad, 1/4 and 2/7 coincide."""
    a = np.radians(angle_deg)
    left = np.array([[-1, 0, 0], [0, 0, 0], [0, 1, 0], [-1, 1, 0]], float)
    right = np.array([[0, 0, 0], [np.cos(a), 0, np.sin(a)], [np.cos(a), 1, np.sin(a)], [0, 1, 0]], float)
    v = np.concatenate([left, right])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return v, f


def test_a_gentle_seam_shades_as_one_surface():
    v, f = _strip(-20.0)
    weld = seam_weld(v, f)
    assert weld is not None and weld[4] == 1 and weld[7] == 2
    n = vertex_normals(v, f, weld)
    np.testing.assert_allclose(n[1], n[4])
    np.testing.assert_allclose(n[2], n[7])
    plain = vertex_normals(v, f)
    assert np.degrees(np.arccos(plain[1] @ plain[4])) > 15     # without the weld: a shading line


def test_a_crease_keeps_two_normals():
    v, f = _strip(-90.0)
    assert seam_weld(v, f) is None
    n = vertex_normals(v, f, seam_weld(v, f))
    assert np.degrees(np.arccos(np.clip(n[1] @ n[4], -1, 1))) > 80


def test_copies_that_move_apart_are_not_joined():
    """A closed lip over its partner: same rest position, different motion in a shape."""
    v, f = _strip(-20.0)
    moves = np.zeros_like(v)
    moves[4:] = [0, 0, 0.01]
    assert seam_weld(v, f, [moves]) is None
    assert seam_weld(v, f, [np.zeros_like(v)]) is not None


def test_posed_normals_equal_a_fresh_computation():
    """geom/mesh.PosedNormals (each pose recomputed only where it moves, what the glb writer's
    morph targets use) gives vertex_normals' result, with and without a seam weld."""
    from toonface.geom.mesh import PosedNormals

    rng = np.random.default_rng(5)
    u, w = np.meshgrid(np.linspace(0, np.pi, 14), np.linspace(0, 2 * np.pi, 21), indexing="ij")
    v = np.stack([np.sin(u) * np.cos(w), np.sin(u) * np.sin(w), np.cos(u)], axis=-1).reshape(-1, 3)
    ids = np.arange(len(v)).reshape(u.shape)
    quads = np.stack([ids[:-1, :-1], ids[1:, :-1], ids[1:, 1:], ids[:-1, 1:]], -1).reshape(-1, 4)
    f = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    weld = seam_weld(v, f)
    assert weld is not None                      # the sphere's seam column and poles coincide
    for wd in (None, weld):
        posed = PosedNormals(v, f, wd)
        np.testing.assert_allclose(posed.normals, vertex_normals(v, f, wd), atol=1e-12)
        for _ in range(4):
            disp = np.zeros_like(v)
            moved = rng.choice(len(v), 12, replace=False)
            disp[moved] = rng.normal(scale=0.05, size=(12, 3))
            np.testing.assert_allclose(posed.posed(disp), vertex_normals(v + disp, f, wd), atol=1e-9)
        np.testing.assert_array_equal(posed.posed(np.zeros_like(v)), posed.normals)
