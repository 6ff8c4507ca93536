"""The built-in template made from MediaPipe's canonical mesh."""
import numpy as np

from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.landmarks import topology as mpt
from toonface.landmarks.canonical_mesh import read_canonical_mesh
from toonface.templates.builtin.mesh import builtin_template


def test_canonical_mesh_layout():
    v, uv, f = read_canonical_mesh(load_model(FACE_LANDMARKER).data)
    assert v.shape == (468, 3) and uv.shape == (468, 2) and f.shape == (898, 3)
    # subject's left eye outer corner (263) is at +x, the nose tip (4) is the most forward point
    assert v[263, 0] > 0 > v[33, 0]
    assert np.argmax(v[:, 2]) == 4


def test_subdivided_keeps_landmarks_and_opens_eyes_and_mouth(builtin_model):
    m = builtin_model
    base, _, _ = read_canonical_mesh(load_model(FACE_LANDMARKER).data)
    assert 4000 < len(m.vertices) < 12000
    assert np.allclose(m.vertices[:468], base * 0.01)          # correspondence is exact
    assert (m.landmark_vertices[:468] == np.arange(468)).all()
    assert (m.landmark_vertices[468:] == -1).all()              # irises are not mesh vertices
    for name, ids in (("right_eye_opening", mpt.RIGHT_EYE), ("left_eye_opening", mpt.LEFT_EYE),
                      ("mouth_opening", mpt.INNER_LIPS), ("face_oval", mpt.FACE_OVAL)):
        loop = m.parts[name]
        assert np.isin(ids, loop).all(), name
    # the boundary is the face oval and the two eye openings; the mouth opening is closed by
    # the mouth cavity behind it (so jawOpen never shows the background)
    e = np.sort(np.vstack([m.faces[:, [0, 1]], m.faces[:, [1, 2]], m.faces[:, [2, 0]]]), axis=1)
    uniq, cnt = np.unique(e, axis=0, return_counts=True)
    assert cnt.max() == 2                                          # manifold
    bverts = np.unique(uniq[cnt == 1])
    loops = np.concatenate([m.parts[k] for k in ("right_eye_opening", "left_eye_opening", "face_oval")])
    assert set(bverts.tolist()) == set(loops.tolist())
    bag = m.parts["mouth_bag"]
    lips = m.vertices[m.parts["mouth_opening"]]
    assert m.vertices[bag, 2].mean() < lips[:, 2].mean() - 0.01            # 1 cm behind the lips
    assert np.abs(m.vertices[bag, 0]).max() <= np.abs(lips[:, 0]).max()    # and no wider


def test_subdivision_is_smooth(builtin_model):
    """New vertices leave the flat (midpoint) subdivision by a small fraction of the local edge
    length: the surface bulges smoothly between the landmarks and has no spikes."""
    from toonface.templates.builtin.mesh import open_eyes_and_mouth, subdivide_keep_vertices

    m = builtin_model
    v0, uv0, f0 = read_canonical_mesh(load_model(FACE_LANDMARKER).data)
    flat, f, _ = subdivide_keep_vertices(v0 * 0.01, open_eyes_and_mouth(f0), uv0, 2, smooth=False)
    assert np.array_equal(f, m.faces[: len(f)])   # the mouth cavity's triangles follow
    local = np.zeros(len(flat))
    for a, b in ((0, 1), (1, 2), (2, 0)):
        np.maximum.at(local, f[:, a], np.linalg.norm(flat[f[:, a]] - flat[f[:, b]], axis=1))
    offset = np.linalg.norm(m.vertices[: len(flat)] - flat, axis=1)
    assert offset[:468].max() == 0
    # no spikes: at most 4 mm off the flat surface on a 15 cm face (a biharmonic fill we tried
    # first bulged 6.3 mm at the cheek border)
    assert offset.max() < 0.004
    assert np.median(offset[468:] / local[468:]) < 0.2
    assert (offset[468:] > 1e-5).mean() > 0.5   # and it is not just the flat subdivision


def test_landmarks68_lie_on_features(builtin_model):
    m = builtin_model
    p = m.landmarks68.evaluate(m.vertices, m.faces)
    assert p.shape == (68, 3)
    assert np.allclose(m.landmarks68.bary.sum(axis=1), 1.0)
    assert p[8, 1] == p[:, 1].min()                     # chin lowest
    assert p[36, 0] < p[39, 0] < 0 < p[42, 0] < p[45, 0]  # eye corners, subject right (-x) to left
    assert p[30, 2] == p[:, 2].max()                     # nose tip most forward


def test_cache_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("TOONFACE_CACHE_DIR", str(tmp_path))
    a = builtin_template()
    assert list(tmp_path.glob("builtin-*.npz"))
    b = builtin_template()
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
