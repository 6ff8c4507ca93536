"""Identity-only fits of known ICT identities, through the renderer and MediaPipe.

Two random ICT identities (fixed seeds, alpha ~ N(0, 1) clipped to +-2 std, neutral expression)
are rendered with the atlas of an avatar built from ``sample_portrait(768)`` (frontal and 20 deg
yaw, lambert, 768 x 768, mid-grey background), detected as ``make`` detects (``detect_face``)
and fitted with ``fit_coarse_morphable(adjust="id")`` on MediaPipe's measured response to the
template (detector_response.py).  The face-region vertices (``parts["face"]``) are compared with
the truth after an Umeyama similarity (the fit's model frame may differ in scale / pose), and so
is the mean face: the fit should beat it.

Measured (this machine; ratio = fit error / mean-face error, corr = corr(alpha_fit, alpha)):

* on the response: ratio 0.52-0.80 (mean 0.69), corr 0.53-0.75 (mean 0.66) on seeds 1-2; over
  seeds 1-6 at both yaws (bench/bench_ict_identity.py) median ratio 0.74, max 0.90, median
  corr 0.50.  These renders are not the calibration's:
  other identities, another size (768 against 512 px), another yaw (20 deg against +-25), and a
  texture built by ``make`` on the response-fitted head rather than on the geometric one;
* through the geometric correspondence (``landmarks478``, what the fit used before): ratio
  1.4-2.5, corr -0.09..0.37: MediaPipe's points sit 6.5 mm (mean) from it on renders of the
  mean head, and the depth-based pose is ~6 deg off in pitch;
* with the truth's exact landmarks (2D and depth) the same solver gives 0.45-0.74 mm, corr
  0.76-0.90: what the detector loses is the rest.

Reads ../shared/ict-facekit and skips (with the reason) where it is absent; needs a GL context and
MediaPipe.  A render on which MediaPipe finds no face fails (that is a defect, not a skip).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "ict-facekit"

pytestmark = pytest.mark.skipif(not (ICT / "FaceXModel" / "generic_neutral_mesh.obj").is_file(),
                                reason=f"ICT-FaceKit data not found at {ICT}")

SIZE = (768, 768)
BACKGROUND = (128, 128, 128)
SEEDS = (1, 2)
YAWS = (0.0, 20.0)


def face_error(model, vertices: np.ndarray, truth: np.ndarray) -> float:
    """Mean face-region vertex distance (metres) after the least-squares similarity (Umeyama)
    onto the truth."""
    from toonface.geom.align import estimate_similarity_weighted

    face = model.parts["face"]
    aligned = estimate_similarity_weighted(vertices[face], truth[face]).to_camera(vertices[face])
    return float(np.linalg.norm(aligned - truth[face], axis=1).mean())


def project(view: np.ndarray, points: np.ndarray, size=SIZE) -> np.ndarray:
    """(m, 2) image px of model points under a (4, 4) orthographic model -> clip matrix."""
    from toonface.templates.response import view_camera

    a, b = view_camera(view, size)
    return points @ a.T + b


@pytest.fixture(scope="module")
def cases():
    """Per (seed, yaw): the truth, the render's detection and the identity-only fit."""
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.fit.coarse_morphable import fit_coarse_morphable
    from toonface.landmarks.detect import detect_face, detect_faces
    from toonface.render.gl import RenderUnavailable, orbit_view, render_meshes
    from toonface.templates.ict.mesh import load_ict_template
    from toonface.templates.response import detector_response
    from toonface.types import LoadedImage

    model = load_ict_template(ICT)
    try:
        avatar = toonface.make_avatar(toonface.sample_portrait(768), template=f"ict:{ICT}", style="none")
    except RenderUnavailable as exc:
        pytest.skip(f"no GL context: {exc}")
    atlas, uv = avatar.texture.image, avatar.texture.uv
    response = detector_response(model)
    k = len(model.identity_basis)
    out = []
    for seed in SEEDS:
        alpha = np.clip(np.random.default_rng(seed).normal(size=k), -2.0, 2.0)
        truth = model.vertices + np.tensordot(alpha, model.identity_basis, axes=1)
        for yaw in YAWS:
            view = orbit_view(truth, yaw, 0.0, size=SIZE, margin=0.1)
            rgb, _ = render_meshes([(truth, avatar.faces, uv, atlas)], view, SIZE,
                                   background=BACKGROUND, shading="lambert")
            image = LoadedImage(rgb, f"<ICT identity seed={seed} yaw={yaw:g}>", SIZE)
            # no skip: MediaPipe missing a clean, 250 px wide rendered face is a real defect
            num_faces = len(detect_faces(image))
            obs, _ = detect_face(image, with_mask=False)
            fit = fit_coarse_morphable(model, obs, adjust="id", response=response)
            geometric = fit_coarse_morphable(model, obs, adjust="id")
            out.append(dict(seed=seed, yaw=yaw, alpha=alpha, truth=truth, view=view, obs=obs, fit=fit,
                            geometric=geometric, num_faces=num_faces))
    return model, out


def test_renders_are_detected_where_the_face_is(cases):
    """The render -> detect chain itself: one face, a usable size, and MediaPipe's eye points on
    ICT's eye correspondences (the eyes are the points the atlas does not mislead: ~1-2 mm)."""
    from toonface.landmarks import topology as mpt

    model, out = cases
    eyes = np.unique(np.concatenate([np.ravel(mpt.LEFT_EYE), np.ravel(mpt.RIGHT_EYE)]))
    for c in out:
        obs, view = c["obs"], c["view"]
        assert c["num_faces"] == 1, (c["seed"], c["yaw"], c["num_faces"])
        assert np.ptp(obs.landmarks[:, 0]) > 200, (c["seed"], c["yaw"])
        px_per_m = view[0, 0] * SIZE[0] / 2
        truth_px = project(view, model.landmarks478.evaluate(c["truth"], model.faces))
        eye_mm = np.linalg.norm(obs.landmarks[eyes, :2] - truth_px[eyes], axis=1).mean() / px_per_m * 1e3
        assert eye_mm < 3.0, (c["seed"], c["yaw"], eye_mm)      # measured 0.8-1.9 mm
    # the fitted head turns with the render (camera yaw +20 deg = the head turned -20 deg)
    from scipy.spatial.transform import Rotation

    for seed in SEEDS:
        front, side = (Rotation.from_matrix(c["fit"].pose.rotation).as_euler("yxz", degrees=True)[0]
                       for c in out if c["seed"] == seed)
        assert 10.0 < front - side < 30.0, (seed, front, side)  # measured 15.5-16.1


def test_identity_fit_reproduces_known_identity(cases):
    """Fitted on the detector's response, every identity-only fit beats the mean face and its
    coefficients follow the truth's; through the geometric correspondence it did neither."""
    model, out = cases
    rows = []
    for c in out:
        base = face_error(model, model.vertices, c["truth"])
        err = face_error(model, c["fit"].vertices, c["truth"])
        geo = face_error(model, c["geometric"].vertices, c["truth"])
        corr = float(np.corrcoef(c["fit"].identity_coefficients, c["alpha"])[0, 1])
        rows.append((c["seed"], c["yaw"], round(err / base, 2), round(geo / base, 2), round(corr, 2)))
    # (seed, yaw, ratio on the response, ratio on the geometric correspondence, correlation)
    print("identity fits (seed, yaw, ratio, geometric ratio, corr):", rows)
    ratio = np.array([r[2] for r in rows])
    corr = np.array([r[4] for r in rows])
    assert np.all(ratio < 0.9) and ratio.mean() < 0.75, rows           # measured 0.52-0.80, mean 0.69
    assert np.all(corr > 0.3) and corr.mean() > 0.45, rows             # measured 0.53-0.75, mean 0.66
    assert all(r[2] < r[3] for r in rows), rows                        # geometric: 1.4-2.5
