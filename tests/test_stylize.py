"""Tests for toonface.stylize.styles: spec parsing, the exaggeration warp, the toon look, ONNX models."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from toonface.apps.stylize_cmd import add_stylize_command
from toonface.errors import ModelFileError, ToonfaceError
from toonface.landmarks import topology as mpt
from toonface.stylize.styles import StyleResult, StyleSpec, exaggeration_warp, parse_style, stylize

EVALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "evaldata"
VTOONIFY = EVALDATA / "toon_pairs_vtoonify"


# --------------------------------------------------------------------------- helpers


def _detect(pixels):
    from toonface.io.image import load_image
    from toonface.landmarks.detect import detect_faces

    try:
        faces = detect_faces(load_image(pixels))
    except ModelFileError as exc:
        pytest.skip(f"face landmarker model not available: {exc}")
    return faces


@pytest.fixture(scope="module")
def portrait():
    """(pixels, landmarks) of the bundled sample portrait at 512 px."""
    from toonface.io.samples import sample_portrait

    img = sample_portrait(512).pixels
    faces = _detect(img)
    assert faces, "MediaPipe found no face on the bundled sample portrait"
    return img, faces[0].landmarks


def _face_mask(lms, shape, erode=0):
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(lms[mpt.FACE_OVAL, :2]).astype(np.int32)], 1)
    if erode:
        m = cv2.erode(m, np.ones((erode, erode), np.uint8))
    return m.astype(bool)


def _colours_covering(img, mask, share=0.9):
    """How many distinct RGB colours together cover ``share`` of the masked pixels."""
    px = img[mask].astype(np.int64)
    codes = (px[:, 0] << 16) | (px[:, 1] << 8) | px[:, 2]
    counts = np.sort(np.unique(codes, return_counts=True)[1])[::-1]
    return int(np.searchsorted(np.cumsum(counts), share * counts.sum()) + 1)


def _ink(img):
    """Pixels clearly darker than their neighbourhood (outline pixels)."""
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    local = cv2.medianBlur(g.astype(np.uint8), 15).astype(np.float32)
    return (g < 0.55 * local) & (local > 40)


def _iod(lms):
    return float(np.linalg.norm(lms[mpt.RIGHT_EYE_OUTER, :2] - lms[mpt.LEFT_EYE_OUTER, :2]))


# --------------------------------------------------------------------------- spec parsing


def test_parse_style_accepts_the_documented_forms():
    assert parse_style("toon") == StyleSpec("toon", text="toon")
    assert parse_style(" None ").kind == "none"
    s = parse_style("onnx:models/anime.onnx")
    assert (s.kind, s.path, s.size, s.order, s.value_range, s.layout) == (
        "onnx", "models/anime.onnx", None, "rgb", "-1..1", "nchw")
    s = parse_style("onnx:/a,b/m.onnx,size=256x128,order=BGR,range=0..255,layout=nhwc")
    assert (s.path, s.size, s.order, s.value_range, s.layout) == ("/a,b/m.onnx", (256, 128), "bgr", "0..255", "nhwc")
    assert parse_style("onnx:m.onnx,size=512").size == (512, 512)
    assert parse_style(s) is s


@pytest.mark.parametrize("spec", ["cartoon", "onnx:", "onnx:m.onnx,size=big", "onnx:m.onnx,order=rbg",
                                  "onnx:m.onnx,range=0..2", "onnx:m.onnx,layout=chw",
                                  "onnx:m.onnx,size=2,size=3", "onnx:m.onnx,size=4"])
def test_parse_style_rejects_bad_specs_naming_them(spec):
    with pytest.raises(ValueError) as info:
        parse_style(spec)
    assert isinstance(info.value, ToonfaceError)
    assert repr(spec) in str(info.value)


# --------------------------------------------------------------------------- exaggeration warp


def test_warp_moves_the_image_with_the_landmarks(portrait):
    """Dots drawn at landmark positions end up at the warped landmark positions."""
    img, lms = portrait
    h, w = img.shape[:2]
    warp = exaggeration_warp(lms, 1.0)
    moved = warp.forward(lms)
    # a well separated subset of landmarks (at least 10 px apart) as dots on white
    chosen = []
    for i in np.concatenate([mpt.RIGHT_EYE, mpt.LEFT_EYE, mpt.FACE_OVAL, mpt.OUTER_LIPS,
                             mpt.RIGHT_BROW, mpt.LEFT_BROW, [4, 1, 129, 358, 152]]):
        if all(np.linalg.norm(lms[i, :2] - lms[j, :2]) >= 10 for j in chosen):
            chosen.append(int(i))
    assert len(chosen) > 40
    canvas = np.full((h, w, 3), 255, np.uint8)
    for i in chosen:
        cv2.circle(canvas, tuple(np.round(lms[i, :2] * 16).astype(int)), 2 * 16, (0, 0, 0), -1, cv2.LINE_AA, 4)
    out = warp.apply(canvas)
    dark = 255.0 - out[..., 0].astype(np.float64)
    errors = []
    for i in chosen:
        px, py = moved[i, :2]
        x0, x1, y0, y1 = int(px) - 5, int(px) + 6, int(py) - 5, int(py) + 6
        win = dark[y0:y1, x0:x1]
        yy, xx = np.mgrid[y0:y1, x0:x1]
        centroid = np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()
        errors.append(np.linalg.norm(centroid - moved[i, :2]))
    assert np.max(errors) < 1.5, f"dot off its warped landmark by {np.max(errors):.2f} px"
    # and the warp did move things: eye corners by several pixels
    assert np.linalg.norm(moved[33, :2] - lms[33, :2]) > 3


def test_warp_exaggerates_eyes_nose_and_chin(portrait):
    img, lms = portrait
    for e in (0.5, 1.0):
        moved = exaggeration_warp(lms, e).forward(lms)
        for contour in (mpt.RIGHT_EYE, mpt.LEFT_EYE):
            c = lms[contour, :2].mean(0)
            ratio = np.linalg.norm(moved[contour, :2] - c, axis=1).sum() / np.linalg.norm(lms[contour, :2] - c, axis=1).sum()
            assert abs(ratio - (1 + 0.35 * e)) < 0.07 * e + 0.02, ratio
        nose_w = lambda p: np.linalg.norm(p[129, :2] - p[358, :2])  # noqa: E731
        assert nose_w(moved) < nose_w(lms) * (1 - 0.05 * e)
        assert moved[mpt.CHIN, 1] < lms[mpt.CHIN, 1] - 0.01 * e * _iod(lms)   # chin up
        # z: eye depth relief scales like the eye; the shape stays finite
        assert np.all(np.isfinite(moved))
    # the background does not move: image corners and the border
    warp = exaggeration_warp(lms, 1.0)
    h, w = img.shape[:2]
    border = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [w / 2, h - 1], [w / 2, 0]], float)
    assert np.abs(warp.displacement(border)).max() == 0.0


def test_warp_has_no_folds_at_full_strength(portrait):
    img, lms = portrait
    warp = exaggeration_warp(lms, 1.0)
    x0, y0 = lms[:, :2].min(0) - 40
    x1, y1 = lms[:, :2].max(0) + 40
    yy, xx = np.mgrid[y0:y1:2.0, x0:x1:2.0]
    p = np.stack([xx, yy], -1)
    eps = 0.5
    fx = lambda q: q + warp.displacement(q)  # noqa: E731
    jx = (fx(p + [eps, 0]) - fx(p - [eps, 0])) / (2 * eps)
    jy = (fx(p + [0, eps]) - fx(p - [0, eps])) / (2 * eps)
    det = jx[..., 0] * jy[..., 1] - jx[..., 1] * jy[..., 0]
    assert det.min() > 0.3, f"the warp nearly folds (min Jacobian determinant {det.min():.2f})"
    # the inverse used for the image agrees with the forward map
    q = lms[:, :2]
    assert np.abs(warp.inverse(warp.forward(lms)[:, :2]) - q).max() < 0.01


def test_exaggerate_zero_keeps_the_geometry(portrait):
    img, lms = portrait
    assert exaggeration_warp(lms, 0.0) is None
    res = stylize(img, lms, "toon", exaggerate=0.0)
    assert np.array_equal(res.landmarks, lms)
    # landmarks re-detected on the stylized image are where they were on the photo
    faces = _detect(res.image)
    assert faces
    err = np.linalg.norm(faces[0].landmarks[:468, :2] - lms[:468, :2], axis=1).mean() / _iod(lms)
    assert err < 0.05


# --------------------------------------------------------------------------- the toon look


def test_toon_reads_as_a_cartoon(portrait):
    img, lms = portrait
    res = stylize(img, lms, "toon", exaggerate=0.5)
    assert isinstance(res, StyleResult) and res.style == "toon"
    assert res.image.shape == img.shape and res.image.dtype == np.uint8
    assert res.landmarks.shape == (478, 3)
    face_photo = _face_mask(lms, img.shape[:2])
    face_toon = _face_mask(res.landmarks, img.shape[:2])
    n_photo = _colours_covering(img, face_photo)
    n_toon = _colours_covering(res.image, face_toon)
    assert n_toon * 10 <= n_photo, (n_toon, n_photo)
    # outlines: dark lines exist on the face, but not as speckle over the skin
    ink = _ink(res.image)
    assert 0.003 < ink[face_toon].mean() < 0.2
    skin = _face_mask(res.landmarks, img.shape[:2], erode=25)
    feats = np.zeros(img.shape[:2], np.uint8)
    for grp in (mpt.RIGHT_EYE, mpt.LEFT_EYE, mpt.OUTER_LIPS, mpt.RIGHT_BROW, mpt.LEFT_BROW):
        cv2.fillPoly(feats, [cv2.convexHull(np.round(res.landmarks[grp, :2]).astype(np.int32))], 1)
    feats = cv2.dilate(feats, np.ones((31, 31), np.uint8)).astype(bool)
    assert ink[skin & ~feats].mean() < 0.01
    # the photo itself is not "inked"
    assert ink[face_toon].mean() > 3 * _ink(img)[face_photo].mean()


def test_toon_without_landmarks_still_stylizes(portrait):
    img, _ = portrait
    res = stylize(img, None, "toon")
    assert res.landmarks is None and res.image.shape == img.shape
    assert any("no landmarks" in n for n in res.notes)


def test_none_is_a_passthrough(portrait):
    img, lms = portrait
    res = stylize(img, lms, "none")
    assert np.array_equal(res.image, img) and np.array_equal(res.landmarks, lms)
    assert res.image is not img


def test_bad_inputs_are_refused(portrait):
    img, lms = portrait
    with pytest.raises(ValueError):
        stylize(img.astype(np.float32), lms)
    with pytest.raises(ValueError):
        stylize(img, lms, exaggerate=1.5)
    with pytest.raises(ValueError):
        stylize(img, lms[:10])


# --------------------------------------------------------------------------- ONNX models


def _onnx_model(path, node, in_shape, out_shape, initializers=()):
    onnx = pytest.importorskip("onnx", reason="the onnx package builds the test models (pip install onnx)")
    from onnx import TensorProto, helper

    graph = helper.make_graph([node], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, in_shape)],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)],
                              initializer=list(initializers))
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return str(path)


@pytest.fixture(scope="module")
def ort():
    return pytest.importorskip("onnxruntime", reason="onnxruntime runs ONNX styles (pip install onnxruntime)")


def _blocks(h=96, w=80):
    """Flat colour blocks, so resizing to the model size and back keeps the values."""
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2, : w // 2] = (200, 40, 10)
    img[: h // 2, w // 2:] = (10, 180, 60)
    img[h // 2:, : w // 2] = (30, 60, 250)
    img[h // 2:, w // 2:] = (128, 128, 128)
    return img


def _block_values(img):
    h, w = img.shape[:2]
    return np.array([img[h // 4, w // 4], img[h // 4, 3 * w // 4], img[3 * h // 4, w // 4],
                     img[3 * h // 4, 3 * w // 4]], np.int32)


def test_onnx_negation_in_minus_one_to_one_inverts_colours(tmp_path, ort):
    from onnx import helper

    path = _onnx_model(tmp_path / "neg.onnx", helper.make_node("Neg", ["x"], ["y"]),
                       [1, 3, "h", "w"], [1, 3, "h", "w"])
    img = _blocks()
    lms = np.zeros((478, 3))
    res = stylize(img, lms, f"onnx:{path},size=64,range=-1..1")
    assert res.image.shape == img.shape
    assert np.abs(_block_values(res.image) - (255 - _block_values(img))).max() <= 2
    assert np.array_equal(res.landmarks, lms)
    assert any("unchanged" in n for n in res.notes) and any("64x64" in n for n in res.notes)


def test_onnx_channel_swap_conv_with_bgr_order_and_static_size(tmp_path, ort):
    from onnx import helper, numpy_helper

    # 1x1 conv swapping channels 0 and 2, times 0.5 (so the value range is checked too)
    wts = np.zeros((3, 3, 1, 1), np.float32)
    wts[0, 2] = wts[1, 1] = wts[2, 0] = 0.5
    init = numpy_helper.from_array(wts, "W")
    path = _onnx_model(tmp_path / "swap.onnx", helper.make_node("Conv", ["x", "W"], ["y"]),
                       [1, 3, 48, 40], [1, 3, 48, 40], [init])
    img = _blocks()
    res = stylize(img, None, f"onnx:{path},order=bgr,range=0..255")
    assert any("40x48" in n for n in res.notes)            # the model's static size was used
    # model sees BGR, swaps to RGB, halves; we read its output as BGR and flip back
    expected = _block_values(img)[:, ::-1] * 0.5
    assert np.abs(_block_values(res.image) - expected).max() <= 2


def test_onnx_nhwc_identity_round_trips(tmp_path, ort):
    from onnx import helper

    path = _onnx_model(tmp_path / "id.onnx", helper.make_node("Identity", ["x"], ["y"]),
                       [1, "h", "w", 3], [1, "h", "w", 3])
    img = _blocks()
    res = stylize(img, None, f"onnx:{path},size=80x96,layout=nhwc,range=0..1")
    assert np.abs(res.image.astype(int) - img.astype(int)).max() <= 1


def test_onnx_missing_or_bad_model_names_the_path(tmp_path, ort):
    img = _blocks()
    missing = tmp_path / "nope.onnx"
    with pytest.raises(ModelFileError, match="nope.onnx"):
        stylize(img, None, f"onnx:{missing}")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"this is not an onnx model")
    with pytest.raises(ModelFileError, match="bad.onnx"):
        stylize(img, None, f"onnx:{bad}")


def test_onnx_without_onnxruntime_says_how_to_install(tmp_path, monkeypatch):
    from toonface.stylize import styles as st

    model = tmp_path / "m.onnx"
    model.write_bytes(b"x")
    st._session.cache_clear()
    monkeypatch.setitem(sys.modules, "onnxruntime", None)   # import fails
    with pytest.raises(ModelFileError, match="pip install onnxruntime"):
        stylize(_blocks(), None, f"onnx:{model}")
    st._session.cache_clear()


# --------------------------------------------------------------------------- command line


def test_stylize_command_writes_a_png(tmp_path, portrait):
    from toonface.io.image import load_image, save_png_atomic

    img, _ = portrait
    src = save_png_atomic(tmp_path / "in.png", img)
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    add_stylize_command(sub)
    out = tmp_path / "out.png"
    args = parser.parse_args(["stylize", str(src), "-o", str(out), "--exaggerate", "0.7", "--quiet"])
    assert args.func(args) == 0
    li = load_image(out)
    assert li.size == (img.shape[1], img.shape[0])
    assert not np.array_equal(li.pixels, img)


# --------------------------------------------------------------------------- real photos


def test_vtoonify_photos_keep_identity_and_look_cartoon():
    """On the VToonify example photos: landmarks re-detected on the stylized image stay within
    5 % (outer-eye-corner distance, mean over the 468 mesh points) of the warped photo landmarks,
    and far fewer colours cover the face."""
    if not VTOONIFY.is_dir():
        pytest.skip(f"{VTOONIFY} is absent (the ../shared evaluation data is not on this machine)")
    from toonface.io.image import load_image

    photos = sorted(VTOONIFY.glob("*_input.jpg"))
    if not photos:
        pytest.skip(f"no *_input.jpg in {VTOONIFY}")
    errors = {}
    for path in photos:
        img = load_image(path).pixels
        faces = _detect(img)
        assert faces, f"{path.name}: no face on the photo"
        lms = faces[0].landmarks
        res = stylize(img, lms, "toon", exaggerate=0.5)
        again = _detect(res.image)
        assert again, f"{path.name}: no face re-detected on the stylized image"
        errors[path.name] = np.linalg.norm(again[0].landmarks[:468, :2] - res.landmarks[:468, :2],
                                           axis=1).mean() / _iod(res.landmarks)
        n_photo = _colours_covering(img, _face_mask(lms, img.shape[:2]))
        n_toon = _colours_covering(res.image, _face_mask(res.landmarks, img.shape[:2]))
        assert n_toon * 5 <= n_photo, (path.name, n_toon, n_photo)
    assert max(errors.values()) < 0.05, errors


def test_stylized_photo_is_at_least_as_well_aligned_in_3d():
    """The issue's check: the 3D result of a stylized photo lines up with the cartoon at least
    as well as the photo's result lines up with the photo.  Hand labels of HELEN portraits are
    moved by the same exaggeration warp the stylizer applied (built from the same detections),
    then compared with the final mesh's 68 points of each avatar."""
    root = Path(__file__).resolve().parents[1].parent / "shared" / "evaldata" / "real_300w_helen_test"
    if not root.exists():
        pytest.skip(f"{root} is absent (the ../shared evaluation data is not on this machine)")
    import toonface
    from toonface.io.image import load_image
    from toonface.landmarks.detect import detect_faces

    photo_err, toon_err = [], []
    for pts in sorted(root.glob("*.pts"))[:4]:
        gt = np.loadtxt(pts).reshape(-1, 2) - 1.0
        image = load_image(pts.with_suffix(".jpg"))
        scale = image.scale
        iod = np.linalg.norm(gt[36] - gt[45])
        photo = toonface.make_avatar(image, style="none", rig=False)
        toon = toonface.make_avatar(image, style="toon", exaggerate=0.5, rig=False)
        obs = detect_faces(image)[0]          # what the pipeline stylized with (largest face)
        warped = exaggeration_warp(obs.landmarks, 0.5).forward(gt * scale)[:, :2] / scale
        photo_err.append(np.linalg.norm(photo.landmarks68 - gt, axis=1).mean() / iod)
        toon_err.append(np.linalg.norm(toon.landmarks68 - warped, axis=1).mean() / iod)
    assert np.mean(toon_err) <= np.mean(photo_err) + 0.005, (toon_err, photo_err)
