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

import numpy as np
import pytest
from conftest import EVALDATA, khronos_report, require
from hair_helpers import LONG, LONG_BELOW_CHIN, NECK_HAIR_MAX, SHORT, SIZE, hair_length, makehuman_avatar

from toonface.io.image import load_image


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
