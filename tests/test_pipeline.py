"""End-to-end behaviour on real images: the sample portrait and ../shared/evaldata."""
import json

import numpy as np
import pytest
from conftest import EVALDATA, read_xy_txt, require

import toonface
from toonface.errors import NoFaceError
from toonface.io.image import load_image
from toonface.landmarks.detect import detect_face
from toonface.pipeline import Options, fit_face, landmarks68_px
from toonface.templates.builtin.mesh import builtin_template
from toonface.types import LoadedImage


def nme(pred, gt):
    """Mean point error over the outer-eye-corner distance (iBUG 36, 45)."""
    return float(np.linalg.norm(pred - gt, axis=1).mean() / np.linalg.norm(gt[36] - gt[45]))


def test_sample_avatar_lines_up_with_the_image(sample_avatar):
    """The final mesh, projected through the fitted camera, lands on the face in the image it
    was fitted to: MediaPipe run afresh on that (stylized) image finds its 468 points within 3 %
    of the eye-corner distance of the mesh's (median; 95th percentile within 6 %)."""
    a = sample_avatar
    lm = a.landmarks478
    redetected, _ = detect_face(LoadedImage(a.input_image, "<fitted image>", a.input_image.shape[1::-1]))
    eye_corners = np.linalg.norm(a.landmarks68[36] - a.landmarks68[45])
    err = np.linalg.norm(lm[:468] - redetected.landmarks[:468, :2], axis=1) / eye_corners
    assert np.median(err) < 0.03 and np.percentile(err, 95) < 0.06, (np.median(err), np.percentile(err, 95))
    # texture coordinates are the projection of the vertices (Eq. 12): inside [0, 1]
    assert a.texture.uv.min() > -0.01 and a.texture.uv.max() < 1.01
    # the model frame is upright and faces +z: chin below the eyes, nose tip in front
    v = a.vertices
    assert v[152, 1] < v[33, 1] and v[4, 2] > v[33, 2]
    # subject's left eye (263) is at +x in the model and on the image's right
    assert v[263, 0] > v[33, 0] and lm[263, 0] > lm[33, 0]
    assert len(a.eyeballs) == 2 and {e.side for e in a.eyeballs} == {"left", "right"}


def test_eyeballs_sit_behind_the_lids(sample_avatar):
    a = sample_avatar
    model = builtin_template()
    for eye in a.eyeballs:
        loop = a.vertices[model.parts[f"{eye.side}_eye_opening"]]
        d = np.linalg.norm(loop - eye.center, axis=1)
        assert (d > eye.radius).all()                  # lid vertices outside the sphere
        assert eye.radius > 0.005                       # a plausible eyeball, metres
        # iris in the texture: darker than the sclera
        tex = eye.texture.astype(float)
        assert tex[:8].mean() < tex[-8:].mean()


def test_texture_background_is_replaced(sample_avatar):
    """The photo's light studio background no longer shows in the texture: the crop's corners
    (background in the photo) now hold colour diffused from the face."""
    a = sample_avatar
    tex = a.texture.image.astype(float)
    photo_bg = a.input_image[:20, :20].reshape(-1, 3).astype(float).mean(0)
    corners = np.stack([tex[:8, :8], tex[:8, -8:]]).reshape(-1, 3).mean(0)
    assert np.linalg.norm(corners - photo_bg) > 40


def test_save_writes_every_output(sample_avatar, tmp_path):
    out = sample_avatar.save(tmp_path / "av")
    names = {p.name for p in out.iterdir()}
    assert {"avatar.glb", "avatar.obj", "avatar.mtl", "preview.png", "report.json"} <= names
    report = json.loads((out / "report.json").read_text())
    assert len(report["landmarks68"]) == 68 and len(report["landmarks478"]) == 478
    assert {"detect", "coarse", "fine", "texture"} <= set(report["timings_s"])
    assert report["models"][0]["sha256"].startswith("64184e22")
    assert not list(tmp_path.glob(".av.tmp-*"))


def test_no_face_is_a_clear_error(tmp_path):
    img = np.full((256, 256, 3), 128, np.uint8)
    with pytest.raises(NoFaceError, match="no face"):
        toonface.make_avatar(img)


def test_face_index_out_of_range_names_the_count():
    with pytest.raises(NoFaceError, match=r"only 1 face"):
        toonface.make_avatar(toonface.sample_portrait(512), face_index=3)


def test_face_index_chooses_among_several_faces():
    """Two portraits side by side: index 0 is the larger face, index 1 the other."""
    import cv2

    big = toonface.sample_portrait(512).pixels
    small = cv2.resize(big, (384, 384))
    canvas = np.full((512, 900, 3), 200, np.uint8)
    canvas[:, :512] = big
    canvas[64:448, 516:900] = small
    a0 = toonface.make_avatar(canvas, face_index=0)
    a1 = toonface.make_avatar(canvas, face_index=1)
    assert a0.landmarks68[:, 0].mean() < 512 < a1.landmarks68[:, 0].mean()
    assert any("2 faces" in w for w in a0.report["warnings"])


def _caricatures(n):
    root = require(EVALDATA / "caricature_wu2018" / "Caricature_w_landmark")
    return [(root / f"{i}.jpg", root / f"{i}.txt") for i in range(1, n + 1)]


def test_fine_mesh_landmarks_not_worse_than_detector_on_caricatures():
    """The regression guard for the fine stage: the final mesh's 68 points are no farther from
    the hand labels than the raw detector's (same 68 definitions on the detections)."""
    from toonface.landmarks.ibug68 import detector_landmarks68

    det, fin = [], []
    for img_path, txt in _caricatures(10):
        gt = read_xy_txt(txt)
        try:
            fit = fit_face(load_image(img_path), Options(style="none", eye_refine=True))
        except NoFaceError:
            continue
        det.append(nme(detector_landmarks68(fit.observation.landmarks), gt))
        fin.append(nme(landmarks68_px(fit.model, fit.fine.vertices, fit.coarse.pose), gt))
    assert len(fin) >= 7
    assert np.mean(fin) <= np.mean(det) + 1e-3, (np.mean(fin), np.mean(det))
    assert np.mean(fin) < 0.15


def test_real_portraits_are_accurate():
    """HELEN portraits (hand-labelled 68 points): the final mesh is within 8 % NME on average."""
    root = require(EVALDATA / "real_300w_helen_test")
    errs = []
    for pts in sorted(root.glob("*.pts"))[:6]:
        gt = np.loadtxt(pts).reshape(-1, 2)
        fit = fit_face(load_image(pts.with_suffix(".jpg")), Options(style="none"))
        errs.append(nme(landmarks68_px(fit.model, fit.fine.vertices, fit.coarse.pose) / 1.0 / 1.0
                        / _scale(pts.with_suffix(".jpg")), gt))
    assert np.mean(errs) < 0.08, errs


def _scale(path):
    """Working-image scale of a file (landmarks come in working pixels)."""
    return load_image(path).scale


def test_without_a_gl_context_the_other_outputs_are_still_written(sample_avatar, tmp_path, monkeypatch):
    from toonface.render import gl as render

    def no_gl():
        raise render.RenderUnavailable("cannot create an OpenGL 3.3 context (test)")

    monkeypatch.setattr(render, "get_context", no_gl)
    out = sample_avatar.save(tmp_path / "nogl")
    names = {p.name for p in out.iterdir()}
    assert {"avatar.glb", "avatar.obj", "report.json"} <= names and "preview.png" not in names
    report = json.loads((out / "report.json").read_text())
    assert any("preview.png not written" in w and "OpenGL" in w for w in report["warnings"])


def test_grayscale_and_palette_portraits_work(tmp_path):
    from PIL import Image

    rgb = toonface.sample_portrait(512).pixels
    for mode in ("L", "P"):
        path = tmp_path / f"portrait_{mode}.png"
        Image.fromarray(rgb).convert(mode).save(path)
        a = toonface.make_avatar(path, style="none", rig=False)
        assert a.texture.image.shape[2] == 3
        assert np.ptp(a.landmarks68[:, 0]) > 100


def test_tiny_face_is_refused_with_a_clear_message(tmp_path):
    import cv2
    from PIL import Image

    small = cv2.resize(toonface.sample_portrait(512).pixels, (48, 48), interpolation=cv2.INTER_AREA)
    canvas = np.full((640, 640, 3), 180, np.uint8)
    canvas[300:348, 300:348] = small
    path = tmp_path / "tiny.png"
    Image.fromarray(canvas).save(path)
    with pytest.raises(NoFaceError, match=r"tiny\.png: (no face found|the face is only \d+ px wide)"):
        toonface.make_avatar(path)
