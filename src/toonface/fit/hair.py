"""The hair region of a portrait, derived without a hair segmenter (issue 14).

There is no hair model in the project; the region comes from what is already detected:

1. **person**: the selfie segmenter's mask (``FaceObservation.person_mask``, > 0.5), or, when
   the mask was not computed, an ellipse about the face three face widths wide;
2. **not face**: the face oval of the landmarks, below the brows' top, is never hair (a fringe
   above the brows is allowed);
3. **colour**: skin is the cheeks' median (CIELAB), or the forehead's where that is lit skin
   rather than a fringe; hair's seed the median of the person's non-skin pixels in a band above
   the face oval.  No seed (the band is skin or background: a bald head, a hat of skin tone)
   means no hair.  Every person pixel in a box about the head is then given to the nearer of
   the two colours (and must lie within ``HAIR_SPREAD`` times the seed's robust spread of the
   hair colour);
4. **the head** (above the nose's base): only the components touching the band above the head
   (hair is one mass on the head), columns filled down to the face, holes filled;
5. **hanging hair** (below it, :func:`hanging_hair`): only what hangs from the head's hair down
   the sides of the face, in locks, beside the neck.  A suit, a dark collar or a shadowed neck
   under a short cut is the hair's colour but starts under an ear, the jaw or the background,
   so it is never hair (the old single connected region gave short-haired men in suits
   shoulder-length hair);
6. **the ears** (:func:`ear_zones`, :func:`ear_prior`): beside the face between the brows' and
   the nose base's height the head's hair stays only where it covers the ear: hanging on below
   it, or as wide as a bob over it.  A shadowed or dark ear under a short cut is the hair's
   colour and touches the hair above it, so it came out as hair, and the 3D hair got a flap at
   ear height.

:func:`hair_region` is what the templates call: the cartoon's drawn hair when the stylizer drew
one (it is :func:`segment_hair` run on the warped photo, so the 2D and the 3D hair agree), else
:func:`segment_hair` on the image itself.
:func:`segment_hair` returns the mask, the hair colour (median RGB of the mask) and the facts
the mesh builders use (top row, lowest row at each side of the face).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from toonface.landmarks import topology as mpt
from toonface.types import FaceObservation, landmarks_bbox

MIN_SEED_FRACTION = 0.3      # of the band's person pixels that must be non-skin for any hair
MIN_SKIN_DISTANCE = 14.0     # CIELAB: a seed pixel differs from skin by at least this
HAIR_SPREAD = 3.0            # hair pixels lie within this many robust spreads of the seed colour
MIN_HAIR_DISTANCE = 22.0     # ... at least this far in CIELAB (a flat toon colour has no spread; the drawn
                             # look shades it softly: its darker sides are 15-20 away)
HAIR_CLUSTERS = 3            # k-means clusters of the seed colours
MIN_CLUSTER_SHARE = 0.08     # of the seed pixels: smaller clusters are noise
BOX_SIDE, BOX_ABOVE, BOX_BELOW = 0.9, 1.0, 1.0   # the search box about the face, in face widths/heights
FOREHEAD_KEEP = 0.2         # skin colour this close above the face oval (face heights) stays skin
MIN_AREA_FRACTION = 0.04     # of the face oval's area: less hair than this is no hair
FOREHEAD_DARKER = 8.0        # CIELAB L: a forehead sample darker than the cheeks by more is a fringe, not skin
FOREHEAD_CHROMA = 12.0       # CIELAB a/b: ... or one whose colour differs by more (a lit forehead is only lighter)
HANG_FROM = 2                # MediaPipe point under the nose: below its row hair must hang from the head's
HANG_COVER = 0.6             # of the rows from the eyes down to the split: hair there for hair to hang below
STRAND_WIDTH = 0.1           # of the face width: hair inside the face oval thinner than this is a strand, not a fringe
LOCK_WIDTH = 0.15           # of the face width: hanging hair narrower than this is an edge, not a lock
NECK_HALF_WIDTH = 0.25       # of the face width: no hair hangs in front of the neck's middle
EAR_SIDES = (mpt.FACE_OVAL[24:32], mpt.FACE_OVAL[5:13])   # the oval's sides from the brows (21, 251) to the
                             # nose's base (172, 397): the ears sit beside them
EAR_WIDTH = 0.22             # of the face width: the ear zone reaches this far out beside the oval's widest point
EAR_REACH = 0.15             # of the face height: hair over an ear continues at least this far below the zone
EAR_HIDDEN_TURN = 0.1        # of the face width: the nose tip this far from the middle towards a side hides that ear
EAR_COVER = 0.9              # of a zone column and its reach: hair there for the hair to pass the ear there
EAR_MASS = 0.78              # of the zone's width: hair this wide over the ear's upper part covers the ear (measured:
                             # ears with what lies beside them 0.20-0.76, bobs 0.80-0.98: the sample's warped, drawn)


@dataclass(frozen=True)
class HairRegion:
    """The hair seen in a portrait.

    mask : (h, w) bool, image pixels that show hair.
    colour : (3,) float, the median RGB of the mask.
    top_px : the highest hair row (pixels, y down).
    bottom_px : (2,) the lowest hair row beside the face on the image's left and right half.
    face_top_px : the face oval's top row (MediaPipe point 10), for the thickness above it.
    """

    mask: np.ndarray
    colour: np.ndarray
    top_px: float
    bottom_px: np.ndarray
    face_top_px: float


def _lab(pixels: np.ndarray) -> np.ndarray:
    """RGB uint8 -> CIELAB float32 (L in 0..100, a/b about -128..127)."""
    return cv2.cvtColor(np.ascontiguousarray(pixels, dtype=np.uint8), cv2.COLOR_RGB2LAB).astype(np.float32) \
        * np.float32([100.0 / 255.0, 1.0, 1.0]) - np.float32([0.0, 128.0, 128.0])


def _polygon_mask(shape: tuple[int, int], polygon: np.ndarray) -> np.ndarray:
    """(h, w) bool: the filled polygon (pixel coordinates)."""
    out = np.zeros(shape, np.uint8)
    cv2.fillPoly(out, [np.round(polygon).astype(np.int32).reshape(-1, 1, 2)], 1)
    return out.astype(bool)


def person_region(landmarks: np.ndarray, person_mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: the segmenter's person mask, or an ellipse about the face when it is absent."""
    if person_mask is not None and person_mask.shape == shape:
        return person_mask > 0.5
    x0, y0, x1, y1 = landmarks_bbox(landmarks)
    out = np.zeros(shape, np.uint8)
    centre = (int(round(0.5 * (x0 + x1))), int(round(0.5 * (y0 + y1))))
    axes = (int(round(1.5 * (x1 - x0))), int(round(1.4 * (y1 - y0))))
    cv2.ellipse(out, centre, axes, 0, 0, 360, 1, -1)
    return out.astype(bool)


def face_region(lm: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: the face oval below the brows' top (never hair; above it a fringe may be)."""
    oval = _polygon_mask(shape, lm[mpt.FACE_OVAL])
    brow_top = float(lm[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW]), 1].min())
    rows = np.arange(shape[0])[:, None]
    return oval & (rows >= brow_top)


def _box_median(lab: np.ndarray, x0: float, x1: float, y0: float, y1: float) -> np.ndarray | None:
    """(3,) median of ``lab`` in the box (pixels, clipped to the image), or None when empty."""
    h, w = lab.shape[:2]
    xa, xb = int(max(0, x0)), int(min(w, x1))
    ya, yb = int(max(0, y0)), int(min(h, y1))
    if xb <= xa or yb <= ya:
        return None
    return np.median(lab[ya:yb, xa:xb].reshape(-1, 3), axis=0)


def skin_colour(lab: np.ndarray, lm: np.ndarray) -> np.ndarray:
    """(3,) CIELAB median of the two cheeks (boxes under the eyes, beside the nose)."""
    fw = float(lm[:, 0].max() - lm[:, 0].min())
    samples = []
    for eye, mouth in ((mpt.RIGHT_EYE_LOWER, 61), (mpt.LEFT_EYE_LOWER, 291)):
        cx = 0.5 * (lm[eye, 0].mean() + lm[mouth, 0])
        top, bottom = lm[eye, 1].max() + 0.04 * fw, lm[mouth, 1] - 0.04 * fw
        h, w = lab.shape[:2]
        half = 0.06 * fw
        x0, x1 = int(max(0, cx - half)), int(min(w, cx + half))
        y0, y1 = int(max(0, top)), int(min(h, max(top + 2, bottom)))
        if x1 > x0 and y1 > y0:
            samples.append(lab[y0:y1, x0:x1].reshape(-1, 3))
    if not samples:
        return np.median(lab.reshape(-1, 3), axis=0)
    return np.median(np.concatenate(samples), axis=0)


def forehead_colour(lab: np.ndarray, lm: np.ndarray, cheeks: np.ndarray) -> np.ndarray | None:
    """(3,) CIELAB median of the forehead between the brows' inner ends, from the brows up to the
    face oval's top, when it is skin (not darker than the cheeks by ``FOREHEAD_DARKER`` and within
    ``FOREHEAD_CHROMA`` of their colour: a lit forehead is lighter than the cheeks, a fringe over
    it darker), else None."""
    inner = lm[[107, 336]]                     # the brows' inner ends
    brow_top = float(lm[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW]), 1].min())
    top = float(lm[10, 1])
    x0, x1 = float(inner[:, 0].min()), float(inner[:, 0].max())
    med = _box_median(lab, x0, x1, top + 0.15 * (brow_top - top), brow_top - 0.1 * (brow_top - top))
    if med is None or med[0] < cheeks[0] - FOREHEAD_DARKER or np.linalg.norm(med[1:] - cheeks[1:]) > FOREHEAD_CHROMA:
        return None
    return med


def _distance(lab: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """(h, w) float32 CIELAB distance of each pixel of ``lab`` to ``colour``."""
    diff = lab - np.asarray(colour, np.float32)
    return np.sqrt(np.einsum("hwk,hwk->hw", diff, diff))


def skin_distance(lab: np.ndarray, lm: np.ndarray) -> np.ndarray:
    """(h, w) CIELAB distance of each pixel to the nearer of the cheeks' and the forehead's skin."""
    cheeks = skin_colour(lab, lm)
    d = _distance(lab, cheeks)
    forehead = forehead_colour(lab, lm, cheeks)
    if forehead is not None:
        d = np.minimum(d, _distance(lab, forehead))
    return d


def hair_clusters(seed_lab: np.ndarray, k: int = HAIR_CLUSTERS) -> tuple[np.ndarray, np.ndarray]:
    """The hair's colours: (c, 3) CIELAB centres of ``k``-means on the seed pixels (clusters
    under ``MIN_CLUSTER_SHARE`` of them dropped; a posterized toon image splits hair into a few
    flat tones) and (c,) their acceptance radii (``HAIR_SPREAD`` robust spreads, at least
    ``MIN_HAIR_DISTANCE``)."""
    data = np.ascontiguousarray(seed_lab, np.float32)
    k = int(min(k, len(data)))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(data, k, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    out_c, out_r = [], []
    for i in range(k):
        member = data[labels == i]
        if len(member) < MIN_CLUSTER_SHARE * len(data):
            continue
        spread = 1.4826 * float(np.median(np.linalg.norm(member - centres[i], axis=1)))
        out_c.append(centres[i])
        out_r.append(max(MIN_HAIR_DISTANCE, HAIR_SPREAD * spread))
    return np.array(out_c), np.array(out_r)


def fill_columns(mask: np.ndarray, face: np.ndarray, fillable: np.ndarray) -> np.ndarray:
    """``mask`` with each column filled between its top hair pixel and the lowest pixel of hair
    or ``face`` (the whole oval: a fringe inside it is kept only where its colour is hair) below
    it, where ``fillable`` (hair on a head is one vertical run per column; the toon style's light
    highlights and a parting are skin-coloured holes at the silhouette that hole filling misses;
    the forehead under a high hairline is not ``fillable``)."""
    above = np.maximum.accumulate(mask, axis=0)
    below = np.maximum.accumulate((mask | face)[::-1], axis=0)[::-1]
    return mask | (above & below & ~face & fillable)


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with the background components that do not reach the image border filled (as
    scipy's ``binary_fill_holes``, by one labelling instead of its repeated erosions)."""
    labels, n = ndimage.label(~mask)
    if n == 0:
        return mask
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    outside = np.zeros(n + 1, bool)
    outside[border] = True
    outside[0] = True
    return mask | ~outside[labels]


def drop_forehead_strands(mask: np.ndarray, oval: np.ndarray, width: int) -> np.ndarray:
    """``mask`` without the thin hair inside the face ``oval``: what an opening ``width`` pixels
    wide removes there, and what no longer joins the hair outside it.  A strand lying across the
    forehead is kept by the colours, but the 3D hair cannot carry it (its fringe is a smooth
    mass over the grid), so the cartoon would paint it on the textured forehead as a smudge."""
    inside = mask & oval
    if not inside.any():
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (max(3, width | 1),) * 2)
    thick = cv2.morphologyEx(inside.astype(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)
    labels, n = ndimage.label(thick)
    outside = cv2.dilate((mask & ~oval).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    joined = np.unique(labels[outside & thick])
    return (mask & ~oval) | np.isin(labels, joined[joined > 0])


def hanging_hair(head_hair: np.ndarray, cand: np.ndarray, split: int, eye_row: int, neck: tuple[float, float],
                 gap: int, min_width: int) -> np.ndarray:
    """(h, w) bool: hair below row ``split`` (the nose's base), which must hang from the head's
    hair: in each column, the unbroken run of candidate pixels (``cand``, vertical gaps up to
    ``gap`` rows bridged) under a column whose ``head_hair`` covers at least ``HANG_COVER`` of
    the rows from ``eye_row`` to the split (the side of the head is hair all the way down),
    outside the neck's columns ``neck`` (x0, x1); then only what is at least ``min_width``
    columns wide and still joins the split row, widened by up to ``min_width`` into the candidates
    beside it (not the straight-down columns' hard edges).  A dark collar or a suit below a short
    haircut starts under skin (an ear, the jaw, the neck) or background, not under hair, so it
    never starts a run; long hair falling past the jaw does."""
    h, w = cand.shape
    out = np.zeros((h, w), bool)
    if split >= h or split <= 0:
        return out
    bridged = cand if gap < 2 else cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_CLOSE,
                                                    np.ones((gap, 1), np.uint8)).astype(bool)
    # a column hangs only where the head's hair runs down its side: from the eyes to the split
    start = head_hair[min(max(0, eye_row), split - 1):split].mean(axis=0) >= HANG_COVER
    cols = np.arange(w)
    start &= (cols < neck[0]) | (cols > neck[1])
    below = bridged[split:] & start[None, :]
    out[split:] = np.logical_and.accumulate(below, axis=0) & cand[split:]
    # hanging hair is a lock, not a line of pixels: runs narrower than ``min_width`` are edges
    out = cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN, np.ones((1, min_width), np.uint8)).astype(bool)
    labels, n = ndimage.label(out)
    if n:
        attached = np.unique(labels[split][labels[split] > 0])
        out = np.isin(labels, attached)
    # a lock widens below the jaw (it falls over the shoulders and in front of the neck's sides):
    # it takes the candidate pixels next to it, up to ``min_width`` away, never the neck's middle
    allowed = cand & (cols[None, :] < neck[0]) | cand & (cols[None, :] > neck[1])
    allowed[:split] = False
    if out.any():
        grown = cv2.dilate(out.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * min_width + 1,) * 2))
        out = (grown.astype(bool) & allowed) | out
    return out


def ear_zones(lm: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: where the ears sit, beside the face oval between the brows' and the nose base's
    height (:data:`EAR_SIDES`), out to :data:`EAR_WIDTH` face widths beyond the oval's widest point
    on that side (along the face's own left-right axis, so a rolled head's zones roll with it).
    A head turned so that its nose tip lies more than :data:`EAR_HIDDEN_TURN` face widths towards
    one side hides that side's ear behind the head: beside that cheek is hair or background, so
    that side has no zone."""
    axis = lm[454, :2] - lm[234, :2]
    fw = float(np.linalg.norm(axis))
    out = np.zeros(shape, bool)
    if fw < 1e-6:
        return out
    axis = axis / fw
    centre = 0.5 * (lm[454, :2] + lm[234, :2])
    turn = float((lm[mpt.NOSE_TIP, :2] - centre) @ axis) / fw     # 0 frontal, +-0.5 the nose at a side
    for side, sign in zip(EAR_SIDES, (-1.0, 1.0)):
        if sign * turn > EAR_HIDDEN_TURN:
            continue                           # the head turns away on this side: its ear is behind it
        inner = lm[side, :2]
        reach = float(np.max(sign * (inner - centre) @ axis)) + EAR_WIDTH * fw
        outer = inner + (reach - sign * (inner - centre) @ axis)[:, None] * sign * axis[None, :]
        out |= _polygon_mask(shape, np.concatenate([inner, outer[::-1]]))
    return out


def ear_prior(mask: np.ndarray, hanging: np.ndarray, zones: np.ndarray, oval: np.ndarray, reach: int,
              min_width: int) -> np.ndarray:
    """``mask`` (the head's hair, above the nose's base) without its hair in each ear zone
    (:func:`ear_zones`: a run of adjacent columns on each side) that the hair does not cover.
    A zone keeps its hair when the hair passes the ear, falling past the lobe: at least
    ``min_width`` adjacent zone columns each covered at least :data:`EAR_COVER` by ``mask`` or
    ``hanging`` (:func:`hanging_hair` of ``mask``: the locks below the nose's base) from the row
    above the zone (outside the face ``oval``) down to ``reach`` rows below it; or when the hair
    spans the zone's width (at least :data:`EAR_MASS` of it, the median row) over the second
    quarter of the zone's height (the ear's upper part), a bob covering the ears to the lobes.
    A shadowed or dark ear under a short cut, with the shadow behind it, is the hair's colour and
    touches the hair above it, but it is narrower than the zone (the zone reaches 0.22 face widths
    beyond the head's widest point) and it ends at the lobe, over the neck, a collar or the
    background, from which no hair hangs.  (A whole zone, not column by column: long hair passing
    the ear often shows the neck's skin under its inner columns.)"""
    xs = np.flatnonzero(zones.any(axis=0))
    if len(xs) == 0:
        return mask
    h, w = mask.shape
    top, bottom = np.argmax(zones[:, xs], axis=0), h - 1 - np.argmax(zones[::-1, xs], axis=0)
    r0, r1 = max(0, int(top.min()) - 1), min(h, int(bottom.max()) + reach + 1)
    rows = np.arange(r0, r1)[:, None]
    zone = zones[r0:r1, xs]
    span = (rows >= top - 1) & (rows <= bottom + reach) & ~(oval[r0:r1, xs] & ~zone)
    hair = (mask[r0:r1, xs] | hanging[r0:r1, xs]) & span
    passes = np.zeros(w, np.uint8)
    passes[xs] = hair.sum(axis=0) >= EAR_COVER * span.sum(axis=0)
    passes = cv2.morphologyEx(passes[None, :], cv2.MORPH_OPEN, np.ones((1, max(1, min_width)), np.uint8))[0]
    # the zones are the runs of adjacent columns (one a side): a run with a passed column keeps its
    # hair, and so does one whose hair spans the zone over the ear's upper half (a bob covering the
    # ear down to the lobe: an ear, with the shadow beside it, is narrower than the zone)
    run = np.cumsum(np.diff(xs, prepend=xs[0]) > 1)
    held = set(run[passes[xs] > 0].tolist())
    inside = mask[r0:r1, xs] & zone
    for j in set(run.tolist()) - held:
        widths = zone[:, run == j].sum(axis=1)
        rows_j = np.flatnonzero(widths)
        upper = rows_j[len(rows_j) // 4:max(len(rows_j) // 4 + 1, len(rows_j) // 2)]
        if len(upper) and np.median(inside[upper][:, run == j].sum(axis=1) / widths[upper]) >= EAR_MASS:
            held.add(j)
    kept = np.isin(run, list(held))
    out = mask.copy()
    out[:, xs[~kept]] &= ~zones[:, xs[~kept]]
    return out


def segment_hair(image: np.ndarray, landmarks: np.ndarray, person_mask: np.ndarray | None = None) -> HairRegion | None:
    """The hair region of ``image`` (h, w, 3 uint8) about the face whose landmarks (478, 2|3, image
    pixels) are ``landmarks``, inside ``person_mask`` (h, w float, or None: an ellipse about the
    face) (module docstring), or None when the portrait shows no hair (bald, shaved, or hidden)."""
    full_h, full_w = image.shape[:2]
    x0, y0, x1, y1 = landmarks_bbox(landmarks)
    fw, fh = x1 - x0, y1 - y0
    # everything happens in the search box about the face (a quarter of a 1024 px portrait)
    bx0, bx1 = int(max(0, x0 - BOX_SIDE * fw)), int(min(full_w, x1 + BOX_SIDE * fw))
    by0, by1 = int(max(0, y0 - BOX_ABOVE * fh)), int(min(full_h, y1 + BOX_BELOW * fh))
    image_full, image = image, image[by0:by1, bx0:bx1]
    person = person_region(landmarks, person_mask, (full_h, full_w))[by0:by1, bx0:bx1]
    h, w = image.shape[:2]
    lm = landmarks[:, :2] - np.array([bx0, by0], float)
    x0, x1, y0, y1 = x0 - bx0, x1 - bx0, y0 - by0, y1 - by0
    lab = _lab(image)
    face = face_region(lm, (h, w))
    d_skin = skin_distance(lab, lm)

    top = float(lm[mpt.FACE_OVAL, 1].min())
    cx = 0.5 * (x0 + x1)
    band = _polygon_mask((h, w), np.array([[cx - 0.3 * fw, top - 0.25 * fh], [cx + 0.3 * fw, top - 0.25 * fh],
                                           [cx + 0.3 * fw, top - 0.02 * fh], [cx - 0.3 * fw, top - 0.02 * fh]]))
    band_person = band & person
    seed = band_person & (d_skin > MIN_SKIN_DISTANCE)
    if band_person.sum() < 16 or seed.sum() < MIN_SEED_FRACTION * band_person.sum():
        return None
    centres, radii = hair_clusters(lab[seed])
    d_hair = np.min([_distance(lab, c) / np.float32(r) for c, r in zip(centres, radii)], axis=0)

    cand = person & ~face & (d_skin > MIN_SKIN_DISTANCE) & (d_hair < 1.0)
    k = max(3, int(round(0.03 * fw)) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) & person & ~face
    # the head: above the nose's base, the components that reach the band over the face
    split = int(np.clip(round(float(lm[HANG_FROM, 1])), 1, h))
    rows = np.arange(h)[:, None]
    head_cand = cand & (rows < split)
    labels, n = ndimage.label(head_cand)
    if n == 0:
        return None
    keep = np.unique(labels[band & head_cand])
    keep = keep[keep > 0]
    mask = np.isin(labels, keep)
    oval = _polygon_mask((h, w), lm[mpt.FACE_OVAL])
    # skin-coloured pixels are filled only well above the face (a highlight, not a high forehead)
    fillable = ((d_skin > MIN_SKIN_DISTANCE) | (rows < top - FOREHEAD_KEEP * fh)) & (rows < split)
    mask = fill_columns(mask, oval, fillable)
    mask = fill_holes(mask) & person & ~face
    # below it, only hair that hangs from the head's (long hair), beside the neck; beside the
    # face the ears, hair only where the head's hair passes them (hangs on below them)
    neck = (cx - NECK_HALF_WIDTH * fw, cx + NECK_HALF_WIDTH * fw)
    eye_row = int(round(float(lm[np.concatenate([mpt.RIGHT_EYE, mpt.LEFT_EYE]), 1].mean())))
    lock = max(3, int(round(LOCK_WIDTH * fw)))
    hanging = hanging_hair(mask, cand, split, eye_row, neck, gap=k, min_width=lock)
    head = ear_prior(mask, hanging, ear_zones(lm, (h, w)), oval, int(round(EAR_REACH * fh)),
                     max(3, int(round(STRAND_WIDTH * fw))))
    if not np.array_equal(head, mask):        # an ear taken away: no lock hangs from it either
        hanging = hanging_hair(head, cand, split, eye_row, neck, gap=k, min_width=lock)
    mask = head | hanging
    mask = fill_holes(mask) & person & ~face
    mask = drop_forehead_strands(mask, oval, int(round(STRAND_WIDTH * fw)))
    oval_area = float(oval.sum())
    if mask.sum() < MIN_AREA_FRACTION * oval_area:
        return None
    full = np.zeros((full_h, full_w), bool)
    full[by0:by1, bx0:bx1] = mask
    return region_from_mask(full, image_full, landmarks)


def region_from_mask(mask: np.ndarray, image: np.ndarray, landmarks: np.ndarray) -> HairRegion | None:
    """The :class:`HairRegion` of a given hair ``mask`` (h, w bool) on ``image`` about the face of
    ``landmarks``: its colour, top row and lowest rows beside the face; None when it is empty."""
    if not mask.any():
        return None
    x0, _, x1, _ = landmarks_bbox(landmarks)
    fw = x1 - x0
    cx = 0.5 * (x0 + x1)
    top = float(landmarks[mpt.FACE_OVAL, 1].min())
    ys, xs = np.nonzero(mask)
    bottoms = []
    for side in (xs < cx, xs >= cx):
        beside = side & ((xs < x0 + 0.15 * fw) | (xs > x1 - 0.15 * fw))
        bottoms.append(float(ys[beside].max()) if beside.any() else top)
    colour = np.median(image[mask].reshape(-1, 3).astype(np.float64), axis=0)
    return HairRegion(mask=mask, colour=colour, top_px=float(ys.min()), bottom_px=np.array(bottoms), face_top_px=top)


def hair_region(image: np.ndarray, obs: FaceObservation) -> HairRegion | None:
    """The hair of the portrait ``image`` seen as ``obs``: the stylizer's hair (``obs.hair_mask``,
    the cartoon's hair region, so the 3D hair and the drawn hair are one) when it drew one, else
    :func:`segment_hair` on ``image`` (``--style none``)."""
    if obs.hair_mask is not None and obs.hair_mask.shape == image.shape[:2]:
        return region_from_mask(obs.hair_mask, image, obs.landmarks)
    return segment_hair(image, obs.landmarks, obs.person_mask)
