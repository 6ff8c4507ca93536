"""The hair region on real portraits (issue 14): short hair stays short, long hair hangs, and
neither a suit, a dark collar nor the neck is taken for hair.

The portraits are ../shared/evaldata's (research-only: read in place, never copied); each was
labelled by looking at it: **long** when the hair falls past the chin beside the face, **short**
when it ends above the chin (short cuts, buns and tied-back hair, a bald head).  Every portrait
is checked through both paths the pipeline has: the drawn cartoon's hair (``--style toon``, the
region the 3D hair follows) and the photo segmented directly (``--style none``).

The bounds are in face heights from the chin (MediaPipe point 152).  On this list the code
before the fix (one connected colour region, columns filled down to the collar) passed 8 of
28 cartoon checks: every short-haired man in a suit or against a dark background came out with
shoulder-length hair over his neck.  Known misses, listed below and not counted as passes: the
girl looking up (3081187199) whose long hair is lit like the background; the shag cut over a
black top (3248183827), whose hair and top are one colour and touch; the bald man in a dark
jacket (breakingbad), whose lit scalp the band above the face takes for hair.
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from conftest import EVALDATA, khronos_report, require
from hair_helpers import (
    HELEN,
    LONG,
    LONG_BELOW_CHIN,
    NECK_HAIR_MAX,
    SHORT,
    SIZE,
    hair_length,
    makehuman_avatar,
)
from scipy import ndimage

from toonface.fit.hair import ear_zones, hair_region, segment_hair
from toonface.io.image import load_image
from toonface.landmarks import topology as mpt

EAR_SHORT_MAX = 0.05      # of a seen ear zone (fit/hair.ear_zones): at most this is hair under a short cut
EAR_LONG_MIN = 0.75       # ... at least this under long hair (measured 0.80 to 0.98)
# looked at, not asserted: what the ear prior cannot tell from the colours and the zone's shape
EAR_UNASSERTED = {
    HELEN + "3213143311_1.jpg": "long hair tucked behind the ear: the ear shows, taken away",
    HELEN + "3179878396_1.jpg": "a short cut over the ears to the lobes: one side kept, the narrower taken",
    HELEN + "301384259_1.jpg": "the near ear shows in front of hair reaching the arm: kept, as wide as the zone",
    HELEN + "3198136331_1.jpg": "a turned head's dark near ear with dark hair over it: kept, as wide as the zone",
}


@pytest.fixture(scope="module")
def observed():
    """rel path -> (style -> (image pixels, observation)), for the labelled portraits."""
    require(EVALDATA)
    pytest.importorskip("mediapipe")
    from toonface.landmarks.detect import detect_face
    from toonface.stylize.styles import stylize

    out = {}
    for rel in LONG + SHORT:
        image = load_image(require(EVALDATA / rel), max_side=SIZE)
        obs, _ = detect_face(image)
        styled = stylize(image.pixels, obs.landmarks, "toon", person_mask=obs.person_mask)
        assert styled.hair_mask is not None, f"{rel}: the cartoon drew no hair region"
        toon = replace(obs, landmarks=styled.landmarks, person_mask=styled.person_mask, hair_mask=styled.hair_mask)
        out[rel] = {"toon": (styled.image, toon), "none": (image.pixels, obs)}
    return out


@pytest.mark.parametrize("style", ["toon", "none"])
def test_short_hair_stays_short_and_off_the_neck(observed, style):
    bad = []
    for rel in SHORT:
        low, neck = hair_length(*observed[rel][style])
        if (low is not None and low > 0.0) or neck > NECK_HAIR_MAX:
            bad.append(f"{rel}: lowest hair {low if low is None else round(low, 2)} face heights under the chin, "
                       f"neck {neck:.2f} hair")
    assert not bad, "short hair came out long:\n" + "\n".join(bad)


@pytest.mark.parametrize("style", ["toon", "none"])
def test_long_hair_hangs_past_the_chin_beside_the_neck(observed, style):
    bad = []
    for rel in LONG:
        low, neck = hair_length(*observed[rel][style])
        if low is None or low < LONG_BELOW_CHIN or neck > NECK_HAIR_MAX:
            bad.append(f"{rel}: lowest hair {low if low is None else round(low, 2)} face heights under the chin, "
                       f"neck {neck:.2f} hair")
    assert not bad, "long hair came out short (or over the neck):\n" + "\n".join(bad)


def _ear_zone_shares(mask, landmarks):
    """The hair share of each ear zone the face shows (one per side; the far side of a turned head has none)."""
    labels, n = ndimage.label(ear_zones(landmarks[:, :2], mask.shape))
    return [float(mask[labels == i].mean()) for i in range(1, n + 1)]


@pytest.mark.parametrize("style", ["toon", "none"])
def test_ears_are_hair_only_under_long_hair(observed, style):
    """fit/hair.ear_prior: beside the face at ear height, short cuts show ears (lit, shadowed or
    dark: 077559's shadowed ear and the wall's shadow behind it gave its 3D hair a flap), long
    hair covers them (``EAR_UNASSERTED``: the exceptions looked at).  Before the prior each of
    the 13 short portraits had 14 to 87 % of an ear zone as hair on either path (077559: 48-52 %);
    the 10 asserted, all of them."""
    bad = []
    for rel in SHORT + LONG:
        if rel in EAR_UNASSERTED:
            continue
        pixels, obs = observed[rel][style]
        shares = _ear_zone_shares(hair_region(pixels, obs).mask, obs.landmarks)
        if rel in SHORT and any(s > EAR_SHORT_MAX for s in shares):
            bad.append(f"{rel} (short): ear zones {[round(s, 2) for s in shares]} hair")
        if rel in LONG and any(s < EAR_LONG_MIN for s in shares):
            bad.append(f"{rel} (long): ear zones {[round(s, 2) for s in shares]} hair")
    assert not bad, "\n".join(bad)


def _synthetic_portrait(lm: np.ndarray, hair_to: float | None, size: int = 512):
    """A flat portrait about the landmarks ``lm`` (478, 2): grey background, skin face and neck,
    a blue top, dark brown hair over the head down to the brows beside the face (``hair_to``
    None) or falling beside it to ``hair_to`` face heights below the chin, and on each side a
    shadowed ear (a dark ellipse, near the hair's colour) beside the face oval from just above
    the brows to the nose's base, its top under the hair.  Returns (image, person mask, the ears'
    visible pixels, the hair's pixels beside the face at ear height)."""
    hair_c, ear_c, skin_c, top_c = (58, 40, 30), (84, 58, 46), (212, 168, 140), (70, 90, 150)
    img = np.full((size, size, 3), 228, np.uint8)
    person = np.zeros((size, size), np.uint8)
    oval = np.round(lm[mpt.FACE_OVAL]).astype(np.int32).reshape(-1, 1, 2)
    fw, fh = np.ptp(lm[:, 0]), np.ptp(lm[:, 1])
    cx, chin = lm[:, 0].min() + 0.5 * fw, lm[mpt.CHIN, 1]
    brow = lm[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW]), 1].min()
    for box, colour in ((((cx - 0.3 * fw, chin - 0.2 * fh), (cx + 0.3 * fw, size)), skin_c),
                        (((cx - 1.2 * fw, chin + 0.35 * fh), (cx + 1.2 * fw, size)), top_c)):
        p0, p1 = (tuple(int(v) for v in p) for p in box)
        cv2.rectangle(img, p0, p1, colour, -1)
        cv2.rectangle(person, p0, p1, 1, -1)
    head = (int(cx), int(0.5 * (lm[234, 1] + lm[454, 1])))
    axes = (int(0.62 * fw), int(0.95 * fh))
    hair = np.zeros((size, size), np.uint8)
    cv2.ellipse(hair, head, axes, 0, 0, 360, 1, -1)
    hair[int(brow):] = 0
    if hair_to is not None:
        for s in (-1, 1):
            xa, xb = sorted((int(cx + s * 0.3 * fw), int(cx + s * 0.75 * fw)))
            cv2.rectangle(hair, (xa, head[1] - axes[1] // 2), (xb, int(chin + hair_to * fh)), 1, -1)
    ears = np.zeros((size, size), np.uint8)
    top, bottom = brow - 0.05 * fh, lm[2, 1]
    for i, s in ((234, -1), (454, 1)):
        cv2.ellipse(ears, (int(lm[i, 0] + s * 0.08 * fw), int(0.5 * (top + bottom))),
                    (int(0.08 * fw), int(0.5 * (bottom - top))), 0, 0, 360, 1, -1)
    img[ears > 0] = ear_c
    img[hair > 0] = hair_c
    cv2.fillPoly(img, [oval], skin_c)
    person |= hair | ears
    cv2.fillPoly(person, [oval], 1)
    face = np.zeros((size, size), np.uint8)
    cv2.fillPoly(face, [oval], 1)
    rows = np.arange(size)[:, None]
    beside = (hair > 0) & (rows > brow) & (rows < lm[2, 1]) & (face == 0)
    return img, person.astype(np.float32), (ears > 0) & (hair == 0), beside


@pytest.fixture(scope="module")
def sample_observed():
    """The sample portrait at 512 px and its observation."""
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.landmarks.detect import detect_face

    image = toonface.sample_portrait(512)
    obs, _ = detect_face(image)
    return image.pixels, obs


@pytest.fixture(scope="module")
def sample_landmarks(sample_observed):
    """The sample portrait's 478 landmarks at 512 px (pixels, x y)."""
    return sample_observed[1].landmarks[:, :2]


def test_the_samples_bob_covers_its_ears(sample_observed):
    """The sample's bob covers her ears to about the lobes (it ends above the zones' lower half):
    fit/hair.ear_prior keeps it, in the photo, in the cartoon's hair (its warp) and with
    ``--exaggerate 1``'s stronger warp (there its hair spans 0.82 of a zone's width over the ear's
    upper part, just above ``EAR_MASS``)."""
    from toonface.stylize.styles import stylize

    pixels, obs = sample_observed
    cases = {"photo": (segment_hair(pixels, obs.landmarks, obs.person_mask).mask, obs.landmarks)}
    for strength in (0.5, 1.0):
        styled = stylize(pixels, obs.landmarks, "toon", exaggerate=strength, person_mask=obs.person_mask)
        cases[f"cartoon {strength}"] = (styled.hair_mask, styled.landmarks)
    for name, (mask, landmarks) in cases.items():
        shares = _ear_zone_shares(mask, landmarks)
        assert len(shares) == 2 and min(shares) > 0.35, f"{name}: ear zones {[round(s, 2) for s in shares]} hair"


@pytest.mark.parametrize("hair_to", [None, -0.45, 0.0, 0.5], ids=["short", "lobes", "chin", "long"])
def test_a_dark_ear_is_hair_only_when_the_hair_passes_it(sample_landmarks, hair_to):
    """fit/hair.ear_prior on a drawn portrait: a shadowed ear the hair's colour beside the face,
    its top under a short cut, is not hair (without the prior 99 % of it was); hair covering the
    ears to about their lobes (kept by its width: 15 % without ``EAR_MASS``), falling to the chin
    or past it is hair beside the face at ear height."""
    img, person, ears, beside = _synthetic_portrait(sample_landmarks, hair_to)
    region = segment_hair(img, sample_landmarks, person)
    assert region is not None
    if hair_to is None:
        assert ears.sum() > 2000
        assert region.mask[ears].mean() < 0.1, f"{region.mask[ears].mean():.2f} of the ears taken as hair"
        assert region.bottom_px.max() < sample_landmarks[2, 1] - 0.1 * np.ptp(sample_landmarks[:, 1])
    else:
        assert beside.sum() > 4000
        assert region.mask[beside].mean() > 0.9, f"{region.mask[beside].mean():.2f} of the hair over the ears kept"


def test_a_turned_heads_far_ear_has_no_zone(sample_landmarks):
    """fit/hair.ear_zones: one zone each side of a frontal face, about a fifth of a face width
    beyond the oval at ear height; with the nose tip moved a fifth of the face width towards
    the image's right (the head turned that way), only the near (left) zone is left."""
    lm = sample_landmarks.copy()
    zones = ear_zones(lm, (512, 512))
    labels, n = ndimage.label(zones)
    assert n == 2
    fw = lm[454, 0] - lm[234, 0]
    sides = sorted((np.nonzero(labels == i)[1] for i in (1, 2)), key=np.mean)
    for xs, point, out in zip(sides, (234, 454), (-1, 1)):
        assert out * ((xs.min() if out < 0 else xs.max()) - lm[point, 0]) > 0.15 * fw   # out beside the face
    face = np.zeros((512, 512), np.uint8)
    cv2.fillPoly(face, [np.round(lm[mpt.FACE_OVAL]).astype(np.int32).reshape(-1, 1, 2)], 1)
    assert not (zones & cv2.erode(face, np.ones((5, 5), np.uint8)).astype(bool)).any()       # not over it
    ys = np.nonzero(zones)[0]
    assert ys.min() < lm[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW]), 1].max() and ys.max() > lm[2, 1]
    lm[mpt.NOSE_TIP, 0] += 0.2 * fw
    turned = ear_zones(lm, (512, 512))
    assert turned.any() and not turned[:, int(lm[mpt.NOSE_TIP, 0]):].any()


def test_person_masks_do_not_share_the_segmenters_buffer():
    """Each person mask is the caller's own array: MediaPipe's result is a view into a buffer its
    next segmentation overwrites (found here: every portrait of a batch got the last one's mask)."""
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.landmarks.detect import person_mask

    first_image = toonface.sample_portrait(256).pixels
    first = person_mask(first_image)
    kept = first.copy()
    person_mask(np.ascontiguousarray(first_image[:, ::-1][::-1]))     # another image
    assert np.array_equal(first, kept)


@pytest.mark.parametrize("rel, long", [("toon_pairs_vtoonify/077559_input.jpg", False),
                                       ("toon_pairs_vtoonify/077436_input.jpg", True)])
def test_the_3d_hair_is_as_long_as_the_photos(rel, long, tmp_path):
    """The avatar's hair mesh ends above the chin for the short cut over a suit and hangs below
    it for the long hair (the shell's curtain rule follows the region: fit/hair_shell.py)."""
    from toonface.landmarks import topology as mpt

    avatar, model = makehuman_avatar(load_image(require(EVALDATA / rel), max_side=SIZE))
    chin_y = float(avatar.vertices[model.landmark_vertices[mpt.CHIN], 1])
    assert avatar.hair is not None
    lowest = float(avatar.hair.vertices[:, 1].min())
    if long:
        assert lowest < chin_y - 0.02, f"long hair ends {100 * (lowest - chin_y):.1f} cm from the chin"
    else:
        assert lowest > chin_y, f"short hair hangs {100 * (chin_y - lowest):.1f} cm below the chin"
        assert avatar.hair.skin is None          # rigid to the head
        return
    # long hair's ends follow the neck and chest (templates/makehuman/hair.hanging_skin): a head
    # turn moves the crown fully and the ends at most half; the glb keeps those weights, valid
    from toonface.apps.animate import head_turn
    from toonface.avatar_import import load_glb

    hair = avatar.hair
    assert hair.skin is not None
    share = head_turn(avatar).hair_weight
    assert share[np.argmax(hair.vertices[:, 1])] == pytest.approx(1.0)
    assert share[np.argmin(hair.vertices[:, 1])] <= 0.5 + 1e-9
    avatar.save(tmp_path / "out", preview=False)
    glb = tmp_path / "out" / "avatar.glb"
    assert khronos_report(glb, timeout=120)["issues"]["numErrors"] == 0
    back = load_glb(glb).hair
    assert back.joint == "Head" and back.skin is not None
    np.testing.assert_allclose(back.skin.weights, hair.skin.weights, atol=1e-6)


def test_a_strand_across_the_forehead_is_dropped_and_a_fringe_kept():
    """fit/hair.drop_forehead_strands: inside the face oval, hair thinner than the given width
    goes (the 3D fringe could not carry it: it would be a smudge on the textured forehead);
    a thick fringe joining the hair outside stays."""
    import cv2

    from toonface.fit.hair import drop_forehead_strands

    oval = np.zeros((200, 200), np.uint8)
    cv2.ellipse(oval, (100, 120), (60, 80), 0, 0, 360, 1, -1)
    oval = oval.astype(bool)
    mask = np.zeros((200, 200), bool)
    mask[:45] = True                                  # hair over the head, outside the oval
    mask[40:90, 60:66] = True                         # a 6 px strand down the forehead
    mask[40:75, 110:150] = True                       # a 40 px wide fringe
    out = drop_forehead_strands(mask & ~(oval & ~mask), oval, width=12)
    assert not out[60:90, 60:66].any()
    assert out[50:70, 115:145].all()
    assert np.array_equal(out & ~oval, mask & ~oval)  # nothing outside the face changes
