"""--exaggerate on the 3D shape (fit/exaggerate.py): larger eyes, a rounder head, the deviation
from the template amplified, and the fitted mesh still on the cartoon image's landmarks."""
from dataclasses import replace

import numpy as np
import pytest

import toonface
from toonface.fit.exaggerate import DEVIATION_GAIN, MOUTH_KEEP, exaggerate_coarse
from toonface.landmarks import topology as mpt
from toonface.landmarks.detect import detect_face
from toonface.pipeline import Options, fit_face
from toonface.types import LoadedImage


def eye_size(model, v):
    """Mean eye opening (square root of its area in the face plane) over the face width."""
    lv = model.landmark_vertices
    areas = []
    for contour in (mpt.RIGHT_EYE, mpt.LEFT_EYE):
        x, y = v[lv[contour], 0], v[lv[contour], 1]
        areas.append(0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))
    return float(np.sqrt(np.mean(areas)) / np.ptp(v[lv[mpt.FACE_OVAL], 0]))


def roundness(model, v):
    """Spread of the face oval's radii about its centre (face plane), relative: 0 = a circle."""
    p = v[model.landmark_vertices[mpt.FACE_OVAL], :2]
    r = np.linalg.norm(p - p.mean(axis=0), axis=1)
    return float(r.std() / r.mean())


@pytest.fixture(scope="module")
def sample512():
    return toonface.sample_portrait(512)


@pytest.fixture(scope="module")
def fit0(sample512):
    return fit_face(sample512, Options(exaggerate=0.0, template="builtin"))


def test_coarse_shape_gets_cartoon_proportions(fit0, builtin_model):
    model, coarse = fit0.model, fit0.coarse
    same, report = exaggerate_coarse(model, coarse, 0.0)
    assert same is coarse and report is None
    out, report = exaggerate_coarse(model, coarse, 1.0)
    assert eye_size(model, out.vertices) > 1.08 * eye_size(model, coarse.vertices)
    assert roundness(model, out.vertices) < 0.9 * roundness(model, coarse.vertices)
    # the built-in template: its depth deviation from the template amplified
    dz0 = np.abs(coarse.vertices[:, 2] - model.vertices[:, 2])
    dz1 = np.abs(out.vertices[:, 2] - model.vertices[:, 2])
    assert np.median(dz1) > 1.2 * np.median(dz0)
    assert 0 < report["max_move_mm"] < 15
    # the mouth stays as fitted (the rig's lip steps work on it)
    lips = coarse.vertices[model.landmark_vertices[mpt.INNER_LIPS]]
    near = np.linalg.norm(coarse.vertices - lips.mean(axis=0), axis=1) < MOUTH_KEEP[0] * np.ptp(lips[:, 0])
    assert near.sum() > 20 and np.allclose(out.vertices[near], coarse.vertices[near])


def test_morphable_identity_coefficients_are_scaled(fit0, builtin_model):
    """With an identity basis the shape moves along it: coefficients x (1 + gain), and away
    from the eyes and the mouth (where only the identity step moves depth) the vertices' depth
    by gain x basis . coefficients."""
    rng = np.random.default_rng(0)
    n = len(builtin_model.vertices)
    basis = rng.normal(scale=1e-3, size=(3, n, 3))
    model = replace(builtin_model, identity_basis=basis)
    coeffs = np.array([1.0, -0.5, 2.0])
    coarse = replace(fit0.coarse, identity_coefficients=coeffs)
    out, _ = exaggerate_coarse(model, coarse, 1.0)
    assert np.allclose(out.identity_coefficients, coeffs * (1 + DEVIATION_GAIN))
    moved = out.vertices - coarse.vertices
    want = DEVIATION_GAIN * np.tensordot(coeffs, basis, axes=1)
    lv = model.landmark_vertices
    eyes = [coarse.vertices[lv[c]].mean(axis=0) for c in (mpt.RIGHT_EYE, mpt.LEFT_EYE)]
    lips = coarse.vertices[lv[mpt.INNER_LIPS]]
    mouth_reach = MOUTH_KEEP[1] * np.ptp(lips[:, 0])
    far = np.all([np.linalg.norm(coarse.vertices - e, axis=1) > 0.05 for e in eyes], axis=0)
    far &= np.linalg.norm(coarse.vertices - lips.mean(axis=0), axis=1) > mouth_reach
    assert far.sum() > 50
    assert np.allclose(moved[far, 2], want[far, 2], atol=1e-6)


def test_exaggerated_avatar_has_larger_eyes_and_lands_on_the_cartoon(sample512, fit0):
    """At --exaggerate 1 the final mesh's eyes are larger for its face width than at 0, and
    MediaPipe re-run on the fitted cartoon finds its points where the mesh's are (the bound of
    test_pipeline's sample check: median 3 %, 95th percentile 6 % of the eye-corner distance)."""
    a = toonface.make_avatar(sample512, options=Options(exaggerate=1.0, rig=False, template="builtin"))
    assert a.report["style"]["shape"]["step"] == "exaggerate_shape"
    model = fit0.model
    assert eye_size(model, a.vertices[:len(model.vertices)]) > 1.1 * eye_size(model, fit0.fine.vertices)
    redetected, _ = detect_face(LoadedImage(a.input_image, "<fitted image>", a.input_image.shape[1::-1]))
    eye_corners = np.linalg.norm(a.landmarks68[36] - a.landmarks68[45])
    err = np.linalg.norm(a.landmarks478[:468] - redetected.landmarks[:468, :2], axis=1) / eye_corners
    assert np.median(err) < 0.03 and np.percentile(err, 95) < 0.06, (np.median(err), np.percentile(err, 95))
