"""The ICT atlas's compositing (texture_ict.py): the image layer meets the base without a seam,
holes are filled from around them, irises keep a readable colour.  Synthetic arrays: no GL."""
from __future__ import annotations

import cv2
import numpy as np


def _scene():
    """A 200 x 200 base of one colour, an image layer of another (with some texture) inside a
    disc, a hole in the disc (an eye opening the camera did not see)."""
    yy, xx = np.mgrid[0:200, 0:200]
    inside = (np.hypot(xx - 100, yy - 100) < 70) & ~(np.hypot(xx - 120, yy - 90) < 10)
    base = np.zeros((200, 200, 3), np.float32) + (230, 190, 170)
    image = np.zeros((200, 200, 3), np.float32) + (150, 110, 80)
    image += (10 * np.sin(xx / 5.0))[..., None]
    return base, image, inside


def _jump(out: np.ndarray, disc: np.ndarray) -> float:
    """Median colour difference between the texels 1-3 in and 1-3 out of the disc's edge."""
    k = np.ones((3, 3), np.uint8)
    d8 = disc.astype(np.uint8)
    ring_in = disc & ~cv2.erode(d8, k, iterations=3).astype(bool)
    ring_out = cv2.dilate(d8, k, iterations=3).astype(bool) & ~disc
    f = out.astype(np.float32)
    mi = cv2.blur(f * ring_in[..., None], (21, 21)) / np.maximum(cv2.blur(ring_in.astype(np.float32), (21, 21)), 1e-6)[..., None]
    mo = cv2.blur(f * ring_out[..., None], (21, 21)) / np.maximum(cv2.blur(ring_out.astype(np.float32), (21, 21)), 1e-6)[..., None]
    edge = (cv2.blur(ring_in.astype(np.float32), (21, 21)) > 0.05) & (cv2.blur(ring_out.astype(np.float32), (21, 21)) > 0.05)
    return float(np.median(np.linalg.norm(mi[edge] - mo[edge], axis=1)))


def test_image_layer_meets_the_base_without_a_seam():
    from scipy import ndimage

    from toonface.templates.ict.texture import blend_into_base

    base, image, inside = _scene()
    disc = ndimage.binary_fill_holes(inside)
    # no feather: what is measured is the matching alone (a feather only blurs a seam)
    hard = blend_into_base(base, image, inside, reach=0, feather=0)
    soft = blend_into_base(base, image, inside, reach=12, feather=0)
    assert _jump(hard, disc) > 80                 # the two colours are ~140 apart
    assert _jump(soft, disc) < 8
    # far from the edge both layers are untouched
    centre = (slice(95, 105), slice(60, 70))
    assert np.abs(soft[centre].astype(float) - image[centre]).max() <= 1.0
    assert np.abs(soft[:10, :10].astype(float) - base[:10, :10]).max() <= 1.0


def test_holes_take_the_colour_around_them_not_the_base():
    from toonface.templates.ict.texture import blend_into_base

    base, image, inside = _scene()
    out = blend_into_base(base, image, inside, reach=12).astype(float)
    hole = out[88:93, 118:123].reshape(-1, 3).mean(axis=0)
    assert np.linalg.norm(hole - image[90, 120]) < 25
    assert np.linalg.norm(hole - base[90, 120]) > 80


def test_dark_irises_are_lifted_and_coloured_ones_kept():
    from toonface.fit.eyes import IRIS_MIN_LIGHTNESS, iris_colour

    def lightness(rgb):
        return cv2.cvtColor(np.asarray(rgb, np.float32).reshape(1, 1, 3) / 255.0, cv2.COLOR_RGB2LAB)[0, 0, 0]

    dark = iris_colour((12, 11, 10))
    assert lightness(dark) >= IRIS_MIN_LIGHTNESS - 0.5
    assert dark[0] > dark[2] + 20                  # no hue of its own: brown, not grey
    blue = iris_colour((60, 90, 140))
    assert np.allclose(blue, (60, 90, 140), atol=1.0)
