"""Painted eyeball textures (fit/eyes.paint_eye): a clean white, the detected iris's colour and
size, and no dark stroke across the white in any gaze."""
import cv2
import numpy as np
import pytest
from conftest import EVALDATA, needs_gl, require

import toonface
from toonface.fit.eyes import (
    MAX_GAZE_OFFSET_DEG,
    PUPIL_FRACTION,
    iris_angle_on_ball,
    iris_colour,
    latlong_directions,
    measure_iris,
    paint_eye,
)
from toonface.landmarks import topology as mpt
from toonface.pipeline import Options
from toonface.render.gl import orbit_view, render_meshes

IRISES = {"right": (mpt.RIGHT_IRIS_CENTER, mpt.RIGHT_IRIS), "left": (mpt.LEFT_IRIS_CENTER, mpt.LEFT_IRIS)}


def lab(rgb):
    return cv2.cvtColor(np.asarray(rgb, np.float32).reshape(-1, 1, 3) / 255.0, cv2.COLOR_RGB2LAB).reshape(-1, 3)


def iris_disc(tex):
    """The texels darker than the sclera (L* < 80) on the front hemisphere of a lat-long eye
    texture: their mean direction (each texel weighted by its solid angle), and each dark
    texel's angle from it (radians)."""
    d = latlong_directions(tex.shape[1::-1])
    dark = (lab(tex.reshape(-1, 3))[:, 0] < 80).reshape(tex.shape[:2])
    area = np.sqrt(np.clip(1 - d[..., 2] ** 2, 0, 1))       # sin(polar angle)
    centre = (d[dark] * area[dark][:, None]).sum(axis=0)
    centre /= np.linalg.norm(centre)
    return d, dark, centre, np.arccos(np.clip(d[dark] @ centre, -1, 1))


def check_eye(tex, iris_rgb, angle):
    """The texture is one clean disc (no band of lid or lash anywhere on the white), of the
    expected half-angle, its iris in the expected colour, its white near-white."""
    d, dark, centre, spread = iris_disc(tex)
    texel = np.pi / tex.shape[0]
    assert spread.max() <= angle + 2 * texel, (np.degrees(spread.max()), np.degrees(angle))
    assert spread.max() >= angle - 3 * texel, (np.degrees(spread.max()), np.degrees(angle))
    white = np.arccos(np.clip(d @ centre, -1, 1)) > angle + 2 * texel
    wl = lab(tex[white])
    assert wl[:, 0].min() > 88 and np.abs(wl[:, 1:]).max() < 6, (wl[:, 0].min(), np.abs(wl[:, 1:]).max())
    rho = np.arccos(np.clip(d @ centre, -1, 1)) / angle
    ring = (rho > PUPIL_FRACTION + 0.2) & (rho < 0.75)
    got = np.median(lab(tex[ring]), axis=0)
    want = lab(iris_rgb)[0]
    assert np.linalg.norm(got - want) < 12, (got, want)
    return centre


@pytest.mark.parametrize("rgb", [(60, 90, 140), (92, 64, 44), (10, 10, 10)])
@pytest.mark.parametrize("angle", [0.3, 0.6])
def test_painted_eye_is_a_clean_disc_of_the_given_colour_and_size(rgb, angle):
    colour = iris_colour(rgb)
    tex = paint_eye(latlong_directions(), colour, angle)
    centre = check_eye(tex, colour, angle)
    assert centre[2] > np.cos(np.radians(2))           # on the front pole (the default direction)


def test_measure_iris_reads_a_drawn_iris_not_its_pupil():
    img = np.full((100, 100, 3), 230, np.uint8)
    cv2.circle(img, (50, 50), 20, (40, 110, 60), -1)
    cv2.circle(img, (50, 50), 9, (10, 10, 10), -1)          # pupil
    cv2.circle(img, (56, 44), 4, (255, 255, 255), -1)       # drawn catchlight
    ring = np.array([[70, 50], [50, 30], [30, 50], [50, 70]], float)
    rgb, r = measure_iris(img, np.array([50.0, 50.0]), ring)
    assert abs(r - 20) < 0.5 and np.abs(rgb - (40, 110, 60)).max() < 3


def eyes_of(avatar):
    """Each eyeball with the detected iris's colour and expected half-angle on its ball."""
    lm = avatar.landmarks478 * avatar.report["input"]["scale"]   # working pixels
    out = []
    for eye in avatar.eyeballs:
        centre, ring = IRISES[eye.side]
        rgb, r_px = measure_iris(avatar.input_image, lm[centre], lm[ring])
        out.append((eye, iris_colour(rgb), iris_angle_on_ball(r_px, avatar.camera, eye.radius)))
    return out


def test_sample_eyeballs_are_painted_from_the_detected_iris(sample_avatar):
    for eye, colour, angle in eyes_of(sample_avatar):
        centre = check_eye(eye.texture, colour, angle)
        assert np.degrees(np.arccos(centre[2])) <= MAX_GAZE_OFFSET_DEG + 1


@pytest.fixture(scope="module")
def drawn_avatar():
    path = require(EVALDATA / "caricature_wu2018" / "Caricature_w_landmark" / "3.jpg")
    return toonface.make_avatar(str(path), options=Options(rig=False))


def test_drawn_portrait_eyeballs_are_painted_from_the_detected_iris(drawn_avatar):
    for eye, colour, angle in eyes_of(drawn_avatar):
        check_eye(eye.texture, colour, angle)


GAZES = ("eyeLookUp", "eyeLookDown", "eyeLookIn", "eyeLookOut")


@needs_gl
@pytest.mark.parametrize("gaze", (None,) + GAZES)
def test_gaze_shows_a_clean_white(sample_avatar, gaze):
    """Rendered close up in each gaze, the white of the eye the lids leave visible has no dark
    stroke: a second render with the eyeballs in flat label colours finds the visible white;
    there the real render (unlit) is as bright as the painted sclera.  The label's iris is the
    detected iris's disc about the texture's dark centre, so a stroke outside it counts as white."""
    a = sample_avatar
    angles = {eye.side: angle for eye, _, angle in eyes_of(a)}
    weights = {} if gaze is None else {gaze + "Left": 1.0, gaze + "Right": 1.0}
    face = a.pose(weights)
    eyes = a.pose_eyes(weights)
    ev = np.concatenate(eyes)
    c, half = ev.mean(axis=0), 0.7 * np.ptp(ev[:, 0])
    box = np.array([c + [dx, dy, 0] for dx in (-half, half) for dy in (-0.4 * half, 0.4 * half)])
    size = (480, 200)
    view = orbit_view(box, 0.0, size=size, margin=0.0)
    real = [(face, a.faces, a.texture.uv, a.texture.image)]
    label = [(face, a.faces, a.texture.uv, np.zeros((4, 4, 3), np.uint8))]
    for eye, v in zip(a.eyeballs, eyes):
        real.append((v, eye.faces, eye.uv, eye.texture))
        d, dark, centre, _ = iris_disc(eye.texture)
        flag = np.zeros_like(eye.texture)
        flag[..., 1] = 255
        flag[np.arccos(np.clip(d @ centre, -1, 1)) < angles[eye.side] + np.pi / eye.texture.shape[0]] = (0, 0, 255)
        label.append((v, eye.faces, eye.uv, flag))
    rgb, _ = render_meshes(real, view, size, shading="unlit", samples=1)
    lab_img, _ = render_meshes(label, view, size, shading="unlit", samples=1)
    white = (lab_img[..., 1] > 250) & (lab_img[..., 0] < 5) & (lab_img[..., 2] < 5)
    white = cv2.erode(white.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert white.sum() > 200, white.sum()                  # both eyes show some white
    lightness = lab(rgb[white])[:, 0]
    assert np.percentile(lightness, 0.5) > 85, np.percentile(lightness, 0.5)
