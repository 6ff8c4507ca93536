"""ICT-FaceKit template: loading, the morphable coarse fit, the full-head fine stage.

The ICT data is never part of the repository: these tests read ../shared/ict-facekit and skip
(with the reason) where it is absent.  The first run parses and caches it (about 7 s); later
runs read the cache.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from toonface.errors import TemplateError

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "ict-facekit"
EVAL = Path(__file__).resolve().parents[1].parent / "shared" / "evaldata" / "caricature_wu2018" / "Caricature_w_landmark"

needs_ict = pytest.mark.skipif(not (ICT / "FaceXModel" / "generic_neutral_mesh.obj").is_file(),
                               reason=f"ICT-FaceKit data not found at {ICT}")


@pytest.fixture(scope="module")
def ict():
    from toonface.templates.ict.mesh import load_ict_template

    return load_ict_template(ICT)


def test_bogus_dir_names_path_and_missing(tmp_path):
    from toonface.templates.ict.mesh import load_ict_template

    (tmp_path / "FaceXModel").mkdir()
    (tmp_path / "FaceXModel" / "readme.txt").write_text("not ICT")
    with pytest.raises(TemplateError) as err:
        load_ict_template(tmp_path)
    msg = str(err.value)
    assert str(tmp_path) in msg and "generic_neutral_mesh.obj" in msg and "identity000.obj" in msg
    with pytest.raises(TemplateError, match="no such directory"):
        load_ict_template(tmp_path / "absent")


def test_get_template_ict_prefix_errors(tmp_path):
    from toonface.templates.registry import get_template

    with pytest.raises(TemplateError, match=str(tmp_path)):
        get_template(f"ict:{tmp_path}")


def test_split_uv_seams_keeps_first_ids():
    from toonface.templates.ict.mesh import split_uv_seams

    tri_v = np.array([[0, 1, 2], [0, 2, 3]])
    tri_t = np.array([[0, 1, 2], [4, 2, 3]])  # vertex 0 has two uvs: a seam
    uv = np.arange(10, dtype=float).reshape(5, 2)
    faces, weld, vuv = split_uv_seams(4, tri_v, tri_t, uv)
    assert faces.tolist() == [[0, 1, 2], [4, 2, 3]]
    assert weld.tolist() == [0, 1, 2, 3, 0]
    assert np.allclose(vuv[4], uv[4]) and np.allclose(vuv[0], uv[0])


@needs_ict
def test_model_counts_and_invariants(ict):
    n = len(ict.vertices)
    assert n > 26719 and ict.weld.shape == (n,)
    assert np.array_equal(ict.vertices[ict.weld], ict.vertices)
    assert np.array_equal(ict.weld[:26719], np.arange(26719))
    assert ict.faces.max() < n and ict.faces.shape[1] == 3
    assert ict.identity_basis.shape == (20, n, 3)
    assert len(ict.ict_expressions) == 53 and len(ict.expressions) == 51
    assert "eyeBlinkLeft" in ict.expressions and "browInnerUp" in ict.expressions and "tongueOut" not in ict.expressions
    assert np.allclose(ict.expressions["browInnerUp"],
                       ict.ict_expressions["browInnerUp_L"] + ict.ict_expressions["browInnerUp_R"])
    # the subject's left is +x, ICT's _L moves the subject's left eyelid
    moved = np.linalg.norm(ict.expressions["eyeBlinkLeft"], axis=1) > 1e-3
    assert ict.vertices[moved, 0].mean() > 0.02
    # metres: the head is about 25 cm wide
    assert 0.2 < np.ptp(ict.vertices[:, 0]) < 0.3
    assert ict.landmarks68.faces.shape == (68,)
    lv = ict.landmark_vertices
    assert lv.shape == (478,) and (lv[:468] >= 0).all() and (lv[468:] == -1).all()
    assert len(np.unique(lv[:468])) == 468 and (lv[:468] < 9409).all()
    assert ict.parts["face"].size >= 9409 and ict.parts["teeth"].size >= 4412
    assert (ict.uv >= 0).all() and (ict.uv <= 1).all()
    # MediaPipe's eye corners landed on ICT's (registration sanity), within 3 mm
    from toonface.templates.ict.mesh import ICT_LANDMARKS68
    for mp, ib in ((33, 36), (263, 45), (61, 48), (291, 54)):
        assert np.linalg.norm(ict.vertices[lv[mp]] - ict.vertices[ICT_LANDMARKS68[ib]]) < 3e-3


@needs_ict
def test_cache_hit_is_fast(ict):
    from toonface.templates.ict import mesh as template_ict

    template_ict._LOADED.clear()
    t0 = time.perf_counter()
    again = template_ict.load_ict_template(ICT)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.5, f"warm load took {elapsed:.2f} s"
    assert np.array_equal(again.faces, ict.faces)
    t0 = time.perf_counter()
    assert template_ict.load_ict_template(ICT) is again  # in-process memo
    assert time.perf_counter() - t0 < 0.2


def _synthetic_observation(model, vertices, pose):
    from toonface.fit.coarse import camera_to_image
    from toonface.types import FaceObservation

    pts = model.landmarks478.evaluate(vertices, model.faces)
    return FaceObservation(camera_to_image(pose.to_camera(pts)), {}, np.eye(4), (1000, 1000))


@needs_ict
def test_identity_only_fit_recovers_identity(ict):
    from scipy.spatial.transform import Rotation

    from toonface.fit.coarse_morphable import fit_coarse_morphable
    from toonface.types import Pose

    rng = np.random.default_rng(0)
    alpha = rng.normal(size=len(ict.identity_basis))
    truth = ict.vertices + np.tensordot(alpha, ict.identity_basis, axes=1)
    pose = Pose(Rotation.from_euler("xyz", [5, 15, 2], degrees=True).as_matrix(), 3000.0, np.array([500.0, -500.0, 0.0]))
    obs = _synthetic_observation(ict, truth, pose)
    # the landmarks are the model's own surface points, so its own jaw points are the exact
    # correspondence; the silhouette matching (contour=True) is for real photos
    fit = fit_coarse_morphable(ict, obs, adjust="id", contour=False)
    face = ict.parts["face"]
    err = np.linalg.norm(fit.vertices[face] - truth[face], axis=1).mean()
    base = np.linalg.norm(ict.vertices[face] - truth[face], axis=1).mean()
    assert err < 1.5e-3 and err < 0.5 * base, (err, base)
    assert abs(fit.pose.scale / 3000.0 - 1) < 0.03
    assert np.corrcoef(fit.identity_coefficients, alpha)[0, 1] > 0.9
    assert all(v == 0 for v in fit.expression_coefficients.values())
    # the Table 2 variants run and keep their constraint
    exp_only = fit_coarse_morphable(ict, obs, adjust="exp")
    assert np.all(exp_only.identity_coefficients == 0)
    with pytest.raises(ValueError):
        fit_coarse_morphable(ict, obs, adjust="shape")


@needs_ict
def test_fine_head_no_seams_and_rigid_eyeballs(ict):
    from toonface.fit.coarse import project_orthographic
    from toonface.fit.coarse_morphable import fit_coarse_morphable
    from toonface.fit.fine_head import fit_fine_head
    from toonface.types import Pose

    pose = Pose(np.eye(3), 3000.0, np.array([500.0, -500.0, 0.0]))
    obs = _synthetic_observation(ict, ict.vertices, pose)
    coarse = fit_coarse_morphable(ict, obs)
    targets = obs.landmarks[:, :2].copy()
    targets[:468, 0] += 3.0 * np.sin(obs.landmarks[:468, 1] / 40.0)  # a non-rigid push of ~1 mm
    fine = fit_fine_head(ict, coarse, targets)
    v = fine.vertices
    assert np.array_equal(v[ict.weld], v)
    lv = ict.landmark_vertices[:468]
    assert np.abs(project_orthographic(coarse.pose, v[lv]) - targets[:468]).max() < 0.5
    eye = ict.parts["eyeball_left"]
    d0 = np.linalg.norm(coarse.vertices[eye] - coarse.vertices[eye].mean(0), axis=1)
    d1 = np.linalg.norm(v[eye] - v[eye].mean(0), axis=1)
    ratio = d1 / d0
    assert np.ptp(ratio) < 1e-6  # a similarity: all distances scale alike
    back = ict.parts["head_neck"]
    assert np.linalg.norm(v[back] - coarse.vertices[back], axis=1).max() < 3e-3


def _labels(i: int, scale: float) -> np.ndarray:
    return np.loadtxt(EVAL / f"{i}.txt") * scale


@needs_ict
@pytest.mark.skipif(not EVAL.is_dir(), reason=f"evaluation data not found at {EVAL}")
def test_ict_fine_68_not_worse_than_builtin():
    pytest.importorskip("mediapipe")
    from toonface.io.image import load_image
    from toonface.pipeline import Options, fit_face, landmarks68_px

    errs = {"builtin": [], "ict": []}
    for i in (1, 3, 4):
        image = load_image(EVAL / f"{i}.jpg")
        gt = _labels(i, image.scale)
        iod = np.linalg.norm(gt[36] - gt[45])
        for key, tpl in (("builtin", "builtin"), ("ict", f"ict:{ICT}")):
            fit = fit_face(image, Options(template=tpl, style="none"))
            lm = landmarks68_px(fit.model, fit.fine.vertices, fit.coarse.pose)
            errs[key].append(np.linalg.norm(lm - gt, axis=1).mean() / iod)
    b, c = np.mean(errs["builtin"]), np.mean(errs["ict"])
    assert c <= b * 1.02 + 1e-3, errs
