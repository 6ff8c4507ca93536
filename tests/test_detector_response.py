"""MediaPipe's measured response to a morphable template (detector_response.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "ict-facekit"
needs_ict = pytest.mark.skipif(not (ICT / "FaceXModel" / "generic_neutral_mesh.obj").is_file(),
                               reason=f"ICT-FaceKit data not found at {ICT}")


def test_triangulation_recovers_points_from_orbit_views():
    """Points seen through three orbit cameras (the calibration's) come back exactly; two views
    that differ only by an image shift cannot give depth, so a yaw spread is what makes it work."""
    from toonface.render.gl import orbit_view
    from toonface.templates.response import VIEWS, triangulate, view_camera

    rng = np.random.default_rng(0)
    pts = rng.normal(scale=0.05, size=(40, 3))
    cams, seen = [], []
    for yaw, pitch in VIEWS:
        view = orbit_view(pts, yaw, pitch, size=(512, 512))
        a, b = view_camera(view, (512, 512))
        cams.append((a, b))
        seen.append(pts @ a.T + b)
    assert np.allclose(triangulate(cams, seen), pts, atol=1e-9)
    # noise of 1 px in the detections stays below ~1 px worth of model units in the result
    noisy = [p + rng.normal(scale=1.0, size=p.shape) for p in seen]
    px_per_m = np.linalg.norm(cams[1][0][0])
    assert np.abs(triangulate(cams, noisy) - pts).max() * px_per_m < 6.0


def test_view_camera_matches_the_renderer_projection():
    """``view_camera`` maps model points to the pixels where render_meshes draws them (the
    clip -> pixel rule of the renderer: x right, y down)."""
    from toonface.render.gl import orbit_view
    from toonface.templates.response import view_camera

    pts = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.05]])
    view = orbit_view(pts, 20.0, 5.0, size=(640, 480))
    a, b = view_camera(view, (640, 480))
    clip = np.c_[pts, np.ones(4)] @ view.T
    expected = np.c_[(clip[:, 0] + 1) * 320, (1 - clip[:, 1]) * 240]
    assert np.allclose(pts @ a.T + b, expected)
    # +y in the model is up in the image, +x (the subject's left) is right in a frontal view
    assert (pts[2] @ a.T + b)[1] < (pts[0] @ a.T + b)[1]


@needs_ict
def test_response_is_measured_once_cached_and_plausible(monkeypatch):
    """Measured on renders of the mean head (or read from this run's cache): the points lie on
    the face, near but not on the geometric correspondence, they move with the identity modes
    about as much as the surface does, and a second load reads the same arrays from disk."""
    pytest.importorskip("mediapipe")
    from toonface.render.gl import RenderUnavailable
    from toonface.templates import response as dr
    from toonface.templates.ict.mesh import load_ict_template

    model = load_ict_template(ICT)
    try:
        resp = dr.detector_response(model)
    except RenderUnavailable as exc:
        pytest.skip(f"no GL context: {exc}")
    k = len(model.identity_basis)
    assert resp.mean.shape == (468, 3) and resp.basis.shape == (468, 3, k) and resp.residual.shape == (468,)
    geo = model.landmarks478.evaluate(model.vertices, model.faces)[:468]
    off = np.linalg.norm(resp.mean - geo, axis=1)
    assert 1e-3 < np.median(off) < 15e-3, np.median(off)        # measured: mean 6.5 mm
    assert np.median(resp.residual) < 1.5e-3                     # measured 0.53 mm
    geo_motion = np.linalg.norm(np.stack([model.landmarks478.evaluate(b, model.faces)[:468]
                                          for b in model.identity_basis], -1), axis=1).mean(axis=0)
    motion = np.linalg.norm(resp.basis, axis=1).mean(axis=0)
    assert 0.3 < motion[0] / geo_motion[0] < 2.0                 # the first mode: 2.7 against 2.8 mm
    dr._MEMO.clear()
    dr._BY_MODEL.clear()

    def no_renders(*args, **kwargs):
        raise AssertionError("measured again instead of reading the cache")

    monkeypatch.setattr(dr, "measure_response", no_renders)
    again = dr.detector_response(model)                          # from the disk cache
    assert np.array_equal(again.mean, resp.mean) and np.array_equal(again.basis, resp.basis)


@needs_ict
def test_fit_falls_back_to_the_geometric_correspondence_without_a_response(monkeypatch):
    """Where the response cannot be measured (no GL context), ``fit_face`` warns, names why, and
    fits through the registered canonical mesh; ``detector_response=False`` asks for that."""
    pytest.importorskip("mediapipe")
    import toonface.templates.response as response_module
    from toonface.io.samples import sample_portrait
    from toonface.pipeline import Options, fit_face
    from toonface.render.gl import RenderUnavailable

    def unavailable(*args, **kwargs):
        raise RenderUnavailable("no EGL in this test")

    monkeypatch.setattr(response_module, "detector_response", unavailable)
    image = sample_portrait(512)
    fit = fit_face(image, Options(template=f"ict:{ICT}", style="none"))
    assert any("no EGL in this test" in w and "geometric" in w for w in fit.warnings), fit.warnings
    off = fit_face(image, Options(template=f"ict:{ICT}", style="none", detector_response=False))
    assert not any("response" in w for w in off.warnings)
    assert np.allclose(fit.coarse.vertices, off.coarse.vertices)
