"""Identity-only fits of known ICT identities, through the renderer and MediaPipe.

Two random ICT identities (fixed seeds, alpha ~ N(0, 1) clipped to +-2 std, neutral expression)
are rendered with the atlas of an avatar built from ``sample_portrait(768)`` (frontal and 20 deg
yaw, lambert, 768 x 768, mid-grey background), detected with MediaPipe and fitted with
``fit_coarse_morphable(adjust="id")``.  The face-region vertices (``parts["face"]``) are compared
with the truth after an Umeyama similarity (the fit's model frame may differ in scale / pose),
and so is the mean face: the fit should beat it.

Measured (this machine, lambert; mm = mean face-region vertex error after the similarity):

    seed yaw  fit err  mean-face err  ratio  corr(alpha_fit, alpha)
     1    0    5.15       2.57        2.00    0.02
     1   20    6.58       2.57        2.56   -0.09
     2    0    5.31       3.57        1.49    0.37
     2   20    6.34       3.57        1.78    0.31

The fit is *worse* than the mean face, so the issue's requirement (ratio < 0.6, correlation > 0.5)
is not met: ``test_identity_fit_reproduces_known_identity`` is a strict xfail that turns red once
it passes.  Where the error comes from (measured while writing this test, not asserted):

* with the truth's exact landmarks (2D and depth) the same fit gives 0.45-0.74 mm, corr 0.76-0.90,
  so the solver and the basis are fine;
* MediaPipe's points on these renders sit 2.9-3.6 mm (mean) from ICT's MediaPipe correspondences
  (``landmarks478``) already on the *mean* face: face oval 7-10 mm (the forehead points at the
  atlas' painted fringe, the jaw at the painted chin, 1-2 cm inside the mesh's), brows 2-5 mm,
  lips ~2 mm, eyes ~1 mm.  This bias is larger than the identities' own spread (~3 mm);
* the pose from MediaPipe's depth is off too: 6 deg of pitch on the frontal render, fitted yaw
  -15 deg for the 20 deg render, scale 6-10 % small;
* a plain skin texture instead of the atlas: 3.2-5.2 mm (ratio 1.2-1.6), corr -0.01..0.47;
  ``fit_face`` (id+exp, then fine): coarse 7.3-8.0 mm, fine 7.8-8.4 mm.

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


def umeyama_aligned(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``src`` (m, 3) moved by the least-squares similarity (scale, rotation, translation) onto
    ``dst`` (m, 3) (Umeyama 1991)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.ones(3)
    d[-1] = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag(d) @ vt
    scale = float((sig * d).sum() / (a ** 2).sum() * len(src))
    return scale * a @ rot.T + mu_d


def face_error(model, vertices: np.ndarray, truth: np.ndarray) -> float:
    """Mean face-region vertex distance (metres) after the Umeyama similarity onto the truth."""
    face = model.parts["face"]
    return float(np.linalg.norm(umeyama_aligned(vertices[face], truth[face]) - truth[face], axis=1).mean())


def project(view: np.ndarray, points: np.ndarray, size=SIZE) -> np.ndarray:
    """(m, 2) image px of model points under a (4, 4) orthographic model -> clip matrix."""
    clip = np.c_[points, np.ones(len(points))] @ view.T
    return np.c_[(clip[:, 0] + 1) * 0.5 * size[0], (1 - clip[:, 1]) * 0.5 * size[1]]


@pytest.fixture(scope="module")
def cases():
    """Per (seed, yaw): the truth, the render's detection and the identity-only fit."""
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.coarse_morphable import fit_coarse_morphable
    from toonface.detect import detect_faces
    from toonface.render import RenderUnavailable, orbit_view, render_meshes
    from toonface.template_ict import load_ict_template
    from toonface.types import LoadedImage

    model = load_ict_template(ICT)
    try:
        avatar = toonface.make_avatar(toonface.sample_portrait(768), template=f"ict:{ICT}", style="none")
    except RenderUnavailable as exc:
        pytest.skip(f"no GL context: {exc}")
    atlas, uv = avatar.texture.image, avatar.texture.uv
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
            faces = detect_faces(image)
            # no skip: MediaPipe missing a clean, 250 px wide rendered face is a real defect
            assert faces, f"MediaPipe found no face on {image.source}"
            fit = fit_coarse_morphable(model, faces[0], adjust="id")
            out.append(dict(seed=seed, yaw=yaw, alpha=alpha, truth=truth, view=view, obs=faces[0], fit=fit,
                            num_faces=len(faces)))
    return model, out


def test_renders_are_detected_where_the_face_is(cases):
    """The render -> detect chain itself: one face, a usable size, and MediaPipe's eye points on
    ICT's eye correspondences (the eyes are the points the atlas does not mislead: ~1-2 mm)."""
    from toonface import mediapipe_topology as mpt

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


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "identity-only fits on MediaPipe landmarks of ICT renders are worse than the mean face "
    "(measured error ratio 1.5-2.6, coefficient correlation -0.09..0.37): MediaPipe's points sit "
    "~3 mm (face oval 7-10 mm) from ICT's landmark correspondences and the depth-based pose is "
    "~6 deg off in pitch; see the module docstring"))
def test_identity_fit_reproduces_known_identity(cases):
    model, out = cases
    rows = []
    for c in out:
        err = face_error(model, c["fit"].vertices, c["truth"])
        base = face_error(model, model.vertices, c["truth"])
        corr = float(np.corrcoef(c["fit"].identity_coefficients, c["alpha"])[0, 1])
        rows.append((c["seed"], c["yaw"], round(err * 1e3, 2), round(base * 1e3, 2), round(corr, 2)))
    # (seed, yaw, fit mm, mean-face mm, correlation)
    assert all(err < 0.6 * base for _, _, err, base, _ in rows), rows
    assert all(corr > 0.5 for *_, corr in rows), rows
