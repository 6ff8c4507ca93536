"""The drawn toon look (stylize/cartoon.py) and the cartoon texture look (--look cartoon).

The posterized look that came before is still what ``stylize`` draws without landmarks
(``_palette_look``): the step tests below run on it too and must flag it, so they can fail."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from toonface.errors import ModelFileError
from toonface.fit.texture import skin_colour
from toonface.landmarks import topology as mpt
from toonface.stylize.cartoon import BACKGROUND, HAIR, LIPS, SKIN, feature_ink
from toonface.stylize.styles import stylize

STEP = 6          # a neighbouring-pixel difference above this (any channel, 0..255) is a hard step


@pytest.fixture(scope="module")
def toon():
    """(photo, photo landmarks, person mask, StyleResult) of the sample portrait at 512 px."""
    from toonface.io.image import load_image
    from toonface.io.samples import sample_portrait
    from toonface.landmarks.detect import detect_faces, person_mask

    img = sample_portrait(512).pixels
    try:
        faces = detect_faces(load_image(img))
        mask = person_mask(img)
    except ModelFileError as exc:
        pytest.skip(f"MediaPipe models not available: {exc}")
    assert faces
    res = stylize(img, faces[0].landmarks, "toon", exaggerate=0.5, person_mask=mask)
    return img, faces[0].landmarks, mask, res


def _skin_core(res) -> np.ndarray:
    """The cartoon's skin region, eroded, away from every drawn line."""
    h, w = res.image.shape[:2]
    skin = cv2.erode((res.regions == SKIN).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    dark, soft = feature_ink(res.landmarks, (h, w))
    near_ink = cv2.dilate(((dark + soft) > 0.02).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    return skin & ~near_ink


def _steps(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(h, w) bool: pixels of ``mask`` whose right or lower neighbour (also in ``mask``) differs
    by more than STEP in some channel."""
    x = img.astype(np.int16)
    dx = np.zeros(mask.shape, bool)
    dy = np.zeros(mask.shape, bool)
    dx[:, :-1] = (np.abs(x[:, 1:] - x[:, :-1]).max(-1) > STEP) & mask[:, 1:] & mask[:, :-1]
    dy[:-1] = (np.abs(x[1:] - x[:-1]).max(-1) > STEP) & mask[1:] & mask[:-1]
    return dx | dy


def _plateaus(img: np.ndarray, mask: np.ndarray, min_share: float = 0.01) -> int:
    """How many patches (at least ``min_share`` of ``mask``) the hard steps cut ``mask`` into."""
    free = (mask & ~cv2.dilate(_steps(img, mask).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool))
    n, _, stats, _ = cv2.connectedComponentsWithStats(free.astype(np.uint8), connectivity=4)
    return int((stats[1:, cv2.CC_STAT_AREA] >= min_share * mask.sum()).sum())


def test_cartoon_skin_has_no_hard_colour_steps(toon):
    img, lms, _, res = toon
    core = _skin_core(res)
    assert core.sum() > 0.02 * core.size, "too little skin found to test"
    steps = _steps(res.image, core).mean()
    assert steps < 0.001, f"{steps:.4f} of the skin pixels sit on a hard colour step"
    assert _plateaus(res.image, core) <= 3
    # the shading is there but soft: the skin is not one flat colour, and it varies smoothly
    lum = cv2.cvtColor(res.image, cv2.COLOR_RGB2GRAY)[core].astype(float)
    assert 1.0 < np.percentile(lum, 95) - np.percentile(lum, 5) < 60
    # the posterized look, on the same pixels, fails both tests (measured: 0.0064 of the pixels
    # on steps, 9 plateaus; the toon look before issue 14: 0.0053 and 10; this one: 0 and 2)
    # (no landmarks: no warp, so the same mask on the unwarped image is close enough)
    poster = stylize(img, None, "toon").image
    assert _steps(poster, core).mean() > 0.003, "the step test would not catch posterization"
    assert _plateaus(poster, core) > 4
    # and so does the photo itself (the skin's pores and light are no clean region)
    assert _steps(img, core).mean() > 0.003


def test_regions_take_the_expected_colours(toon):
    _, _, _, res = toon
    lab = cv2.cvtColor(res.image.astype(np.float32) / 255, cv2.COLOR_RGB2LAB)
    med = {c: np.median(lab[res.regions == c], axis=0) for c in (SKIN, HAIR, LIPS, BACKGROUND)}
    assert all((res.regions == c).sum() > 200 for c in med), "a region is missing on the sample"
    assert med[LIPS][1] > med[SKIN][1] + 5, "lips not redder than the skin"
    assert np.linalg.norm(med[HAIR] - med[SKIN]) > 15 and med[HAIR][0] < med[SKIN][0], "hair not darker than skin"
    # every region is one clean colour: its pixels stay close to its median (tone included)
    for c in (SKIN, HAIR, LIPS):
        px = lab[cv2.erode((res.regions == c).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)]
        assert np.percentile(np.abs(px - med[c]).max(1), 80) < 14, c
    # the hair sits above the face, the background off the person
    ys = np.nonzero(res.regions == HAIR)[0]
    assert np.median(ys) < res.landmarks[mpt.NOSE_TIP, 1]
    assert (res.person_mask[res.regions == BACKGROUND] < 0.5).mean() > 0.95


def test_outlines_on_the_features_and_the_silhouette(toon):
    _, _, _, res = toon
    g = cv2.cvtColor(res.image, cv2.COLOR_RGB2GRAY).astype(float)
    skin_l = np.median(g[res.regions == SKIN])
    # upper eyelids and the line between the lips: dark ink under the landmark polylines
    for grp in (mpt.RIGHT_EYE_UPPER[2:-2], mpt.LEFT_EYE_UPPER[2:-2], mpt.INNER_LIPS[12:19]):
        p = np.round(res.landmarks[grp, :2]).astype(int)
        vals = [g[y - 1:y + 2, x - 1:x + 2].min() for x, y in p]
        assert np.median(vals) < 0.45 * skin_l, (grp, np.median(vals), skin_l)
    # the silhouette: where the person meets the background, a dark line
    person = (res.regions != BACKGROUND).astype(np.uint8)
    edge = cv2.morphologyEx(person, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)).astype(bool)
    edge[:4] = edge[-4:] = False
    edge[:, :4] = edge[:, -4:] = False
    darkest = cv2.erode(g.astype(np.uint8), np.ones((5, 5), np.uint8))
    assert edge.sum() > 100
    assert (darkest[edge] < 0.5 * skin_l).mean() > 0.8
    # lower lids, nose and jaw get softer lines: darker than the skin, not black
    p = np.round(res.landmarks[[98, 97, 2, 326, 327], :2]).astype(int)
    nose = np.median([g[y - 1:y + 2, x - 1:x + 2].min() for x, y in p])
    assert 0.3 * skin_l < nose < 0.9 * skin_l


def test_identity_kept_on_the_cartoon(toon):
    """Landmarks re-detected on the cartoon lie within 5 % (outer-eye-corner distance, mean
    over the 468 mesh points) of the warped ones."""
    from toonface.io.image import load_image
    from toonface.landmarks.detect import detect_faces

    _, _, _, res = toon
    again = detect_faces(load_image(res.image))
    assert again, "no face re-detected on the cartoon"
    iod = np.linalg.norm(res.landmarks[mpt.RIGHT_EYE_OUTER, :2] - res.landmarks[mpt.LEFT_EYE_OUTER, :2])
    err = np.linalg.norm(again[0].landmarks[:468, :2] - res.landmarks[:468, :2], axis=1).mean() / iod
    assert err < 0.05, err


# --------------------------------------------------------------------------- texture look


@pytest.fixture(scope="module")
def fitted():
    """(FitResult) of the sample at 512 px on the builtin template and on MakeHuman."""
    from toonface.io.samples import sample_portrait
    from toonface.pipeline import Options, fit_face

    img = sample_portrait(512)
    try:
        return {name: fit_face(img, Options(template=name, detector_response=False))
                for name in ("builtin", "makehuman")}
    except ModelFileError as exc:
        pytest.skip(f"MediaPipe models not available: {exc}")


def test_builtin_unseen_skin_is_flat_and_meets_the_face_without_a_seam(fitted):
    fit = fitted["builtin"]
    args = (fit.coarse.pose, fit.fine.vertices, fit.pixels, fit.observation)
    cartoon = fit.template.build_texture(*args, look="cartoon").texture.image.astype(float)
    photo = fit.template.build_texture(*args, look="photo").texture.image.astype(float)
    flat = skin_colour(fit.pixels, fit.observation)
    # texels far from the face (the unseen part of the mask) are exactly the flat skin colour
    corner = cartoon[:40, :40].reshape(-1, 3)
    assert np.abs(corner - flat).max() <= 1.0
    # across the edge of the projected face: no step (neighbouring texels close) in the band
    g = cv2.cvtColor(cartoon.astype(np.uint8), cv2.COLOR_RGB2GRAY).astype(float)
    row = g[g.shape[0] // 2]
    assert np.abs(np.diff(row[:g.shape[1] // 5])).max() < 8
    # the photo look diffuses the face's edge outwards (streaks), not one colour
    assert photo[:40, :40].reshape(-1, 3).std(0).max() > cartoon[:40, :40].reshape(-1, 3).std(0).max()
    with pytest.raises(ValueError, match="look"):
        fit.template.build_texture(*args, look="glossy")


def test_makehuman_unseen_skin_is_the_cartoon_skin(fitted):
    """Ears, neck and the back of the head below the hair take the cartoon's flat skin colour,
    which is also what the face shows next to them: no seam, no blotches."""
    fit = fitted["makehuman"]
    model = fit.model
    tex = fit.template.build_texture(fit.coarse.pose, fit.fine.vertices, fit.pixels, fit.observation,
                                     look="cartoon").texture
    flat = skin_colour(fit.pixels, fit.observation)
    v = fit.fine.vertices
    lv = model.landmark_vertices
    head = np.zeros(len(v), bool)
    head[model.parts["head"]] = True
    chin, brow = v[lv[152]], v[lv[[105, 334]]].mean(0)
    back = head & (v[:, 2] < v[head, 2].min() + 0.03) & (v[:, 1] < brow[1] - 0.03) & (v[:, 1] > chin[1])
    neck = (v[:, 1] < chin[1] - 0.01) & (v[:, 1] > chin[1] - 0.03) & (np.abs(v[:, 0] - chin[0]) < 0.03)
    h, w = tex.image.shape[:2]

    def colours(ids):
        uv = tex.uv[ids]
        return tex.image[np.clip((uv[:, 1] * h).astype(int), 0, h - 1), np.clip((uv[:, 0] * w).astype(int), 0, w - 1)].astype(float)

    for name, ids in (("back of the head", np.flatnonzero(back)), ("neck", np.flatnonzero(neck))):
        assert len(ids) > 5, name
        c = colours(ids)
        # exactly the flat colour, one tone (measured 0 and 0; the photo look's blend of the
        # cheeks and the seen face: 2 and 1.4 on this sample)
        assert np.median(np.abs(c - flat).max(1)) <= 1.0, (name, np.median(c, 0), flat)
        assert c.std(0).max() < 1.0, name
    # the cheeks (seen, image layer) are the same skin as the unseen side
    cheek = colours(lv[[50, 280, 205, 425]])
    assert np.abs(np.median(cheek, 0) - flat).max() < 20


def test_make_takes_look_cartoon_or_photo():
    from toonface.apps.cli import build_parser
    from toonface.pipeline import Options

    parser = build_parser()
    assert parser.parse_args(["make", "in.png", "-o", "out"]).look == "cartoon" == Options().look
    assert parser.parse_args(["make", "in.png", "-o", "out", "--look", "photo"]).look == "photo"
    with pytest.raises(SystemExit):
        parser.parse_args(["make", "in.png", "-o", "out", "--look", "glossy"])
