"""The drawn look of the ``toon`` style: semantic regions, each one clean colour with a soft tone,
and ink lines on the features and the silhouette.

The exaggeration warp (styles.py) runs first; this module turns the warped photo, its landmarks
and the (warped) person mask into the cartoon, at a working scale of ``WORK_SIDE`` px:

1. **Regions** (:func:`label_regions`): background (off the person mask), skin, hair, clothes
   from the mask and colour (a robust skin model in CIELAB from the cheeks and forehead; hair
   and clothes seeds sampled above the face and below the chin, every other person pixel going
   to the nearer seed, hair only above the chin line or in the forehead for a fringe; a mode
   filter removes specks), then the landmark-drawn features on top: brows, eyes, lips, mouth
   interior (teeth where it is bright and grey).
2. **Colours** (:func:`region_colours`): each region's robust median colour of the photo (lips
   a little redder, brows kept darker than the skin, sclera near white, teeth off-white), times a
   *soft tone* on skin, hair and clothes: the region's own low-frequency lightness (a normalised
   Gaussian blur inside the region, so neighbours do not bleed in) relative to its median,
   compressed towards 1.  The tone varies by less than a grey level between neighbouring pixels:
   no posterization bands.  The background is a heavily blurred, paler copy of the photo.
3. **Ink** (:func:`ink_layers`): dark lines where regions meet (the silhouette, hairline,
   collar), the upper lids, the mouth line; softer lines (the region's own colour darkened) on
   the lower lids, the lip outline, the nose base and the jaw.  Landmark lines are drawn at full
   resolution, anti-aliased; flat irises with a pupil and a catch light are painted last
   (:func:`paint_irises`).

All of it is vectorised numpy / OpenCV (no per-pixel Python).
"""
from __future__ import annotations

import time

import cv2
import numpy as np

from toonface.fit.hair import segment_hair
from toonface.landmarks import topology as mpt

BACKGROUND, SKIN, HAIR, CLOTHES, BROWS, EYES, LIPS, MOUTH, TEETH = range(9)
REGION_NAMES = ("background", "skin", "hair", "clothes", "brows", "eyes", "lips", "mouth", "teeth")
CLOTHES_TONES = 3
WORK_SIDE = 448      # px: regions and fills are found at this longest side; lines are drawn at full size
INK_RGB = np.array([34.0, 26.0, 26.0])
SCLERA_RGB = np.array([240.0, 238.0, 232.0])
TEETH_RGB = np.array([238.0, 234.0, 222.0])
MOUTH_RGB = np.array([92.0, 34.0, 38.0])
TONE_STRENGTH = {SKIN: 0.55, HAIR: 0.8, CLOTHES: 0.7}   # how much of the low-frequency lightness is kept
TONE_SIGMA = {SKIN: 0.16, HAIR: 0.06, CLOTHES: 0.08}    # its blur, in face widths
SKIN_SPREAD_MAX = np.array([26.0, 12.0, 12.0])   # CIELAB: the skin model's widest tolerance
CHROMA_BOOST = 1.12
LIGHT_BOOST = 3.0
SHADOW_TOLERANCE = 2.5     # on the neck, under the jaw's shadow
BROW_MIN_CONTRAST = 28.0    # CIELAB L*: brows at least this much darker than the skin

_JAW = mpt.FACE_OVAL[10:27]             # 361 .. 132: the lower face oval, ear to ear under the chin
_NOSE_BASE = np.array([98, 97, 2, 326, 327])


def _poly(mask: np.ndarray, pts: np.ndarray, value: int = 255) -> None:
    cv2.fillPoly(mask, [np.round(pts * 8).astype(np.int32)], value, lineType=cv2.LINE_AA, shift=3)


def _line(mask: np.ndarray, pts: np.ndarray, thickness: float, closed: bool = False) -> None:
    cv2.polylines(mask, [np.round(pts * 8).astype(np.int32)], closed, 255, max(1, int(round(thickness))),
                  cv2.LINE_AA, shift=3)


def _lab(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)


def _lab_to_rgb(lab) -> np.ndarray:
    lab = np.asarray(lab, np.float32).reshape(1, 1, 3)
    return np.clip(cv2.cvtColor(lab, cv2.COLOR_LAB2RGB).reshape(3) * 255.0, 0, 255).astype(np.float64)


def _norm_blur(values: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of ``values`` (h, w[, c]) float32 over ``mask`` (h, w) float32 only
    (normalised convolution), computed at a reduced scale when ``sigma`` is large."""
    h, w = mask.shape
    f = max(1, int(sigma // 4))
    if f > 1:
        sw, sh = max(1, w // f), max(1, h // f)
        v = cv2.resize(values * (mask if values.ndim == 2 else mask[..., None]), (sw, sh), interpolation=cv2.INTER_AREA)
        m = cv2.resize(mask, (sw, sh), interpolation=cv2.INTER_AREA)
        s = sigma / f
    else:
        v, m, s = values * (mask if values.ndim == 2 else mask[..., None]), mask, sigma
    num = cv2.GaussianBlur(v, (0, 0), s)
    den = cv2.GaussianBlur(m, (0, 0), s)
    out = num / np.maximum(den if num.ndim == 2 else den[..., None], 1e-4)
    if f > 1:
        out = cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)
    return out.astype(np.float32)


def _median(img: np.ndarray, mask: np.ndarray, fallback) -> np.ndarray:
    sel = img[::2, ::2][mask[::2, ::2]] if mask.size > 65536 else img[mask]   # every 4th pixel is plenty
    if len(sel) < 64:
        sel = img[mask]
    if len(sel) < 16:
        return np.asarray(fallback, np.float64)
    if len(sel) > 20000:
        sel = sel[:: len(sel) // 20000]
    return np.median(sel.reshape(-1, img.shape[-1]), axis=0).astype(np.float64)


def feature_masks(lm: np.ndarray, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """uint8 (h, w) masks (0/255, anti-aliased edges) drawn from the landmarks ``lm`` (478, 2)
    in the working frame: ``face`` (the oval), ``brows``, ``eyes``, ``lips`` (outer minus inner
    contour), ``mouth`` (inside the inner contour)."""
    h, w = shape
    out = {k: np.zeros((h, w), np.uint8) for k in ("face", "brows", "eyes", "lips", "mouth")}
    _poly(out["face"], lm[mpt.FACE_OVAL])
    for grp in (mpt.RIGHT_BROW, mpt.LEFT_BROW):
        _poly(out["brows"], lm[grp])
    for grp in (mpt.RIGHT_EYE, mpt.LEFT_EYE):
        _poly(out["eyes"], lm[grp])
    _poly(out["lips"], lm[mpt.OUTER_LIPS])
    _poly(out["mouth"], lm[mpt.INNER_LIPS])
    out["lips"] = cv2.subtract(out["lips"], out["mouth"])
    return out


def _skin_distance(lab: np.ndarray, ref: np.ndarray, spread: np.ndarray, shadow: float = 1.0) -> np.ndarray:
    """Normalised CIELAB distance to the skin colour; with ``shadow`` > 1 skin in shadow
    (darker, same hue) counts as nearer: the lightness spread is that much wider on the dark side."""
    d = (lab - ref) / spread
    if shadow != 1.0:
        dl = d[..., 0]
        d[..., 0] = np.where(dl < 0, dl / shadow, dl)
    return np.sqrt(np.einsum("...i,...i->...", d, d))


def label_regions(small: np.ndarray, lm: np.ndarray, person: np.ndarray | None, hair: np.ndarray | None = None):
    """Region labels of the working-scale image ``small`` (h, w, 3) uint8 with landmarks ``lm``
    (478, 2), the person probability ``person`` (h, w) float or None and the hair region ``hair``
    (h, w) bool (fit/hair.py's :func:`segment_hair`) or None (no hair).

    Returns (labels (h, w) uint8 of :data:`REGION_NAMES`, clothes tones (h, w) uint8 (1 ..
    :data:`CLOTHES_TONES` on clothes, else 0), feature masks, lab image, face width px, eye width px)."""
    h, w = small.shape[:2]
    lab = _lab(small)
    feats = feature_masks(lm, (h, w))
    face = feats["face"] > 127
    fw = float(np.ptp(lm[mpt.FACE_OVAL, 0]))
    fh = float(np.ptp(lm[mpt.FACE_OVAL, 1]))
    eye_w = float(np.linalg.norm(lm[mpt.RIGHT_EYE_OUTER] - lm[mpt.RIGHT_EYE_INNER]))
    k = max(3, int(round(eye_w * 0.4)) | 1)
    any_feat = cv2.dilate(cv2.max(cv2.max(feats["brows"], feats["eyes"]), cv2.max(feats["lips"], feats["mouth"])),
                          cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    face_in = cv2.erode(feats["face"], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 127
    skin_core = face_in & ~any_feat
    if skin_core.sum() < 32:
        skin_core = face
    ref = np.median(lab[skin_core], axis=0)
    mad = np.median(np.abs(lab[skin_core] - ref), axis=0)
    spread = np.minimum(np.array([3.0 * mad[0] + 14.0, 3.0 * mad[1] + 6.0, 3.0 * mad[2] + 6.0]),
                        SKIN_SPREAD_MAX).astype(np.float32)   # a strongly shaded face: hair still differs
    dskin = _skin_distance(lab, ref.astype(np.float32), spread)
    on = np.ones((h, w), bool) if person is None else person > 0.5
    yy = np.arange(h, dtype=np.float32)[:, None]
    chin_y = float(lm[mpt.CHIN, 1])
    cx = float(lm[mpt.FACE_OVAL, 0].mean())
    xx = np.arange(w, dtype=np.float32)[None, :]
    # the clothes' seed: a block below the chin (person, not skin)
    block = (yy > chin_y + 0.35 * fh) & (np.abs(xx - cx) < 0.9 * fw)
    cloth_seed = _median(lab, block & on & (dskin > 1.5), None) if (block & on & (dskin > 1.5)).sum() >= 16 else None
    labels = np.full((h, w), BACKGROUND, np.uint8)
    labels[on] = SKIN
    # the neck: skin in the jaw's shadow is still skin
    # (an ellipse under the chin: a box's corners showed as a skin-coloured rectangle over the hair and collar)
    neck = ((xx - cx) / (0.35 * fw)) ** 2 + ((yy - chin_y - 0.15 * fh) / (0.3 * fh)) ** 2 < 1.0
    ny = np.flatnonzero(neck.any(axis=1))
    nx = np.flatnonzero(neck.any(axis=0))
    if len(ny) and len(nx):
        box = (slice(ny[0], ny[-1] + 1), slice(nx[0], nx[-1] + 1))
        dskin[box] = np.where(neck[box], _skin_distance(lab[box], ref.astype(np.float32), spread, SHADOW_TOLERANCE),
                              dskin[box])
    other = on & ~face & (dskin > 1.0)
    # the hair is fit/hair.py's region (the same one the 3D hair follows); the rest of the person
    # off the face is clothes where it rises from below the chin (a collar, high shoulders), else
    # skin (ears, the neck, a bald head: colours the hair's region did not take)
    hair = np.zeros((h, w), bool) if hair is None else hair
    rest = other & ~hair
    if cloth_seed is not None:
        n, comp = cv2.connectedComponents(rest.astype(np.uint8), connectivity=8)
        rising = np.zeros(n, bool)
        rising[np.unique(comp[rest & (yy >= chin_y)])] = True
        rising[0] = False
        labels[rest] = np.where(rising[comp], CLOTHES, SKIN)[rest]
    else:
        labels[rest] = SKIN
    labels[on & hair] = HAIR
    # skin-coloured patches off the face that do not touch it below the chin (a beige shirt)
    # are clothes (highlights in the hair are already the hair region's)
    near_face = cv2.dilate(feats["face"], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    n, comp = cv2.connectedComponents(((labels == SKIN) & ~face).astype(np.uint8), connectivity=8)
    if n > 1:
        touch = np.zeros(n, bool)
        touch[np.unique(comp[near_face])] = True
        touch[0] = True
        stray = ~touch[comp]
        if cloth_seed is not None:
            labels[stray & (yy >= chin_y)] = CLOTHES
    # mode filter: each pixel takes the label most common around it (speckle and thin strands go)
    kk = max(5, int(round(fw * 0.035)) | 1)
    votes = np.stack([cv2.boxFilter((labels == c).astype(np.float32), -1, (kk, kk)) for c in (BACKGROUND, SKIN, HAIR, CLOTHES)])
    labels = np.array([BACKGROUND, SKIN, HAIR, CLOTHES], np.uint8)[np.argmax(votes, axis=0)]
    labels[face & (labels == BACKGROUND)] = SKIN
    # clothes in up to CLOTHES_TONES flat colours (a white shirt under a dark jacket)
    tones = np.zeros((h, w), np.uint8)
    cm = labels == CLOTHES
    if cm.sum() > 400:
        sample = lab[cm][:: max(1, int(cm.sum()) // 4000)] * np.array([1.0, 1.5, 1.5], np.float32)
        cv2.setRNGSeed(0)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.5)
        _, _, centres = cv2.kmeans(np.ascontiguousarray(sample, np.float32), CLOTHES_TONES, None, crit, 1,
                                   cv2.KMEANS_PP_CENTERS)
        x = lab[cm] * np.array([1.0, 1.5, 1.5], np.float32)
        d = ((x[:, None, :] - centres[None]) ** 2).sum(-1)
        t = np.zeros((h, w), np.uint8)
        t[cm] = np.argmin(d, 1).astype(np.uint8) + 1
        votes = np.stack([cv2.boxFilter((t == c).astype(np.float32), -1, (kk, kk)) for c in range(1, CLOTHES_TONES + 1)])
        tones = np.where(cm, np.argmax(votes, axis=0).astype(np.uint8) + 1, 0).astype(np.uint8)
    # the features, drawn from the landmarks, on top
    labels[feats["brows"] > 127] = BROWS
    labels[feats["eyes"] > 127] = EYES
    labels[feats["lips"] > 127] = LIPS
    mouth = feats["mouth"] > 127
    if mouth.any():
        chroma = np.hypot(lab[..., 1], lab[..., 2])
        teeth = mouth & (lab[..., 0] > max(45.0, 0.75 * float(ref[0]))) & (chroma < 22.0)
        labels[mouth] = MOUTH
        labels[teeth] = TEETH
    tones[labels != CLOTHES] = 0
    feats["skin_core"] = (skin_core & (labels == SKIN)).astype(np.uint8) * 255
    return labels, tones, feats, lab, fw, eye_w


def _boost(rgb) -> np.ndarray:
    """A touch more colour and light, as cartoons have."""
    lab_c = cv2.cvtColor(np.asarray(rgb, np.float32).reshape(1, 1, 3) / 255.0, cv2.COLOR_RGB2LAB).reshape(3)
    lab_c[1:] *= CHROMA_BOOST
    lab_c[0] = min(100.0, lab_c[0] + LIGHT_BOOST)
    return _lab_to_rgb(lab_c)


def region_colours(small: np.ndarray, labels: np.ndarray, lab: np.ndarray,
                   skin_core: np.ndarray | None = None) -> dict[int, np.ndarray]:
    """Each region's clean RGB colour (float64 (3,)): the robust median of ``small`` with the
    adjustments of the module docstring; the skin's from ``skin_core`` (the face's own skin,
    (h, w) bool) when given, so a shadowed neck or ears do not darken it."""
    cols = {c: _median(small, labels == c, (128, 128, 128)) for c in range(len(REGION_NAMES))}
    skin_sel = labels == SKIN if skin_core is None or skin_core.sum() < 64 else skin_core
    cols[SKIN] = _median(small, skin_sel, cols[SKIN])
    skin_lab = _median(lab, skin_sel, (70, 12, 16))
    for c in (HAIR, BROWS):
        lab_c = _median(lab, labels == c, skin_lab - np.array([40, 0, 0]))
        if c == BROWS:
            # the darker half of the brow polygon is the brow itself
            m = labels == BROWS
            if m.sum() > 16:
                lv = lab[m]
                lab_c = np.median(lv[lv[:, 0] <= np.median(lv[:, 0])], axis=0)
            lab_c = lab_c.copy()
            lab_c[0] = min(lab_c[0], skin_lab[0] - BROW_MIN_CONTRAST)
        cols[c] = _lab_to_rgb(lab_c)
    lips = _median(lab, labels == LIPS, skin_lab + np.array([-8, 14, 4])).copy()
    lips[1] = max(lips[1] * 1.2, skin_lab[1] + 8.0)       # redder than the skin
    lips[0] = min(lips[0], skin_lab[0] - 6.0)
    cols[LIPS] = _lab_to_rgb(lips)
    for c in (SKIN, HAIR, CLOTHES):
        cols[c] = _boost(cols[c])
    cols[EYES] = SCLERA_RGB
    cols[TEETH] = TEETH_RGB
    cols[MOUTH] = MOUTH_RGB
    return cols


def compose(small: np.ndarray, labels: np.ndarray, tones: np.ndarray, lab: np.ndarray,
            face_w: float, skin_core: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """(h, w, 3) uint8 the filled regions with their soft tones, and the region colours."""
    h, w = labels.shape
    cols = region_colours(small, labels, lab, skin_core)
    lut = np.array([cols[c] for c in range(len(REGION_NAMES))], np.float32)
    out = lut[labels]
    for t in range(1, CLOTHES_TONES + 1):
        m = tones == t
        if m.sum() >= 16:
            out[m] = _boost(_median(small, m, cols[CLOTHES]))
    light = lab[..., 0]
    for c, k in TONE_STRENGTH.items():
        m = (labels == c).astype(np.float32)
        if m.sum() < 64:
            continue
        low = _norm_blur(light, m, max(2.0, TONE_SIGMA[c] * face_w))
        ref = skin_core if c == SKIN and skin_core is not None and skin_core.sum() >= 64 else labels == c
        med = float(_median(light[..., None], ref, (50.0,))[0])
        tone = np.clip(1.0 + k * (low / max(med, 1.0) - 1.0), 0.72, 1.22)
        sel = labels == c
        out[sel] *= tone[sel][:, None]
    bg = (labels == BACKGROUND).astype(np.float32)
    if bg.sum() > 64:
        soft = _norm_blur(small.astype(np.float32), bg, max(3.0, 0.05 * face_w))
        sel = labels == BACKGROUND
        out[sel] = 0.8 * soft[sel] + 0.2 * 245.0
    # region edges anti-aliased: a small blur of the composite only where labels change
    edge = cv2.morphologyEx(labels + tones * 16, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    blurred = cv2.GaussianBlur(out, (0, 0), 0.8)
    out[edge] = blurred[edge]
    return np.clip(out + 0.5, 0, 255).astype(np.uint8), cols


def boundary_ink(labels: np.ndarray, tones: np.ndarray | None = None) -> np.ndarray:
    """(h, w) float32 0..1: lines where the big regions (background, skin, hair, clothes and
    the clothes' tones) meet; the features have their own lines."""
    big = labels.copy()
    big[labels >= BROWS] = SKIN
    if tones is not None:
        big = big + (tones * 16).astype(np.uint8)
    k = np.ones((3, 3), np.uint8)
    edge = (cv2.dilate(big, k) != big) | (cv2.erode(big, k) != big)
    return cv2.GaussianBlur(edge.astype(np.float32), (0, 0), 0.6)


def feature_ink(lms: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution (h, w) float32 0..1 ink from the landmarks: (dark, soft).  Dark: the
    upper lids and the line where the lips meet; soft: lower lids, lip outline, nose base, jaw."""
    h, w = shape
    lm = lms[:, :2]
    dark = np.zeros((h, w), np.uint8)
    soft = np.zeros((h, w), np.uint8)
    eye_w = float(np.linalg.norm(lm[mpt.RIGHT_EYE_OUTER] - lm[mpt.RIGHT_EYE_INNER]))
    th = max(1.5, eye_w * 0.1)
    for upper, lower in ((mpt.RIGHT_EYE_UPPER, mpt.RIGHT_EYE_LOWER), (mpt.LEFT_EYE_UPPER, mpt.LEFT_EYE_LOWER)):
        _line(dark, lm[upper], th)
        _line(soft, lm[lower], th * 0.45)
    inner = mpt.INNER_LIPS
    _line(dark, lm[np.concatenate([inner[10:], inner[:1]])], th * 0.55)
    _line(soft, lm[mpt.OUTER_LIPS], th * 0.4, closed=True)
    _line(soft, lm[_NOSE_BASE], th * 0.45)
    _line(soft, lm[_JAW], th * 0.5)
    return dark.astype(np.float32) / 255.0, soft.astype(np.float32) / 255.0


def paint_irises(img: np.ndarray, lms: np.ndarray, source: np.ndarray) -> None:
    """Flat irises (colour: the median of ``source`` inside each detected iris, darkened a
    little), a pupil and a catch light, clipped to each eye opening; ``img`` in place."""
    h, w = img.shape[:2]
    if lms.shape[0] < 478:
        return
    for contour, centre, ring in ((mpt.RIGHT_EYE, mpt.RIGHT_IRIS_CENTER, mpt.RIGHT_IRIS),
                                  (mpt.LEFT_EYE, mpt.LEFT_IRIS_CENTER, mpt.LEFT_IRIS)):
        c = lms[centre, :2]
        r = float(np.linalg.norm(lms[ring, :2] - c, axis=1).mean())
        if r < 2.0:
            continue
        x0, y0 = np.floor(c - 2 * r).astype(int)
        x1, y1 = np.ceil(c + 2 * r).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        off = np.array([x0, y0], np.float64)
        shape = (y1 - y0, x1 - x0)
        eye = np.zeros(shape, np.uint8)
        _poly(eye, lms[contour, :2] - off)
        iris, pupil, glint = (np.zeros(shape, np.uint8) for _ in range(3))
        cc = tuple(np.round((c - off) * 8).astype(int))
        cv2.circle(iris, cc, int(round(r * 8)), 255, -1, cv2.LINE_AA, 3)
        cv2.circle(pupil, cc, int(round(r * 0.45 * 8)), 255, -1, cv2.LINE_AA, 3)
        gc = tuple(np.round((c - off + np.array([0.35 * r, -0.4 * r])) * 8).astype(int))
        cv2.circle(glint, gc, int(round(max(1.0, r * 0.28) * 8)), 255, -1, cv2.LINE_AA, 3)
        src = source[y0:y1, x0:x1].astype(np.float32)
        inner = np.zeros(shape, np.uint8)
        cv2.circle(inner, cc, int(round(r * 0.7 * 8)), 255, -1, cv2.LINE_AA, 3)
        sel = (inner > 127) & (eye > 127)
        base = np.median(src[sel], axis=0) if sel.sum() >= 4 else np.array([92.0, 64.0, 44.0])
        iris_col = np.clip(base * 0.85, 0, 255)
        e = eye.astype(np.float32) / 255
        p = img[y0:y1, x0:x1].astype(np.float32)
        for m, col in ((iris, iris_col), (pupil, np.array([18.0, 14.0, 14.0])), (glint, np.array([255.0] * 3))):
            a = (m.astype(np.float32) / 255 * e)[..., None]
            p = p * (1 - a) + col * a
        img[y0:y1, x0:x1] = np.clip(p + 0.5, 0, 255).astype(np.uint8)


def cartoon(warped: np.ndarray, lms: np.ndarray, person: np.ndarray | None,
            timings: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The drawn cartoon of ``warped`` (h, w, 3) uint8 with its landmarks ``lms`` (478, 2|3) and
    person probability ``person`` (h, w) float or None.  Returns (image (h, w, 3) uint8,
    labels (h, w) uint8 at full size, of :data:`REGION_NAMES`)."""
    timings = {} if timings is None else timings
    t0 = time.perf_counter()
    h, w = warped.shape[:2]
    scale = min(1.0, WORK_SIDE / max(h, w))
    sw, sh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    small = cv2.resize(warped, (sw, sh), interpolation=cv2.INTER_AREA) if scale < 1 else warped.copy()
    small = cv2.bilateralFilter(small, 7, 30, 4)
    pm = None
    if person is not None:
        pm = cv2.resize(person.astype(np.float32), (sw, sh), interpolation=cv2.INTER_AREA) if scale < 1 else person
    lm_small = lms[:, :2] * scale
    region = segment_hair(small, lm_small, pm)
    labels, tones, feats, lab, fw, eye_w = label_regions(small, lm_small, pm, None if region is None else region.mask)
    timings["regions"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    flat, cols = compose(small, labels, tones, lab, fw, feats["skin_core"] > 127)
    ink_small = boundary_ink(labels, tones)
    timings["fill"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if scale < 1:
        flat = cv2.resize(flat, (w, h), interpolation=cv2.INTER_LINEAR)
        ink_big = cv2.resize(ink_small, (w, h), interpolation=cv2.INTER_LINEAR)
        labels_full = cv2.resize(labels, (w, h), interpolation=cv2.INTER_NEAREST)
    else:
        ink_big, labels_full = ink_small, labels
    paint_irises(flat, lms, warped)
    dark, soft = feature_ink(lms, (h, w))
    dark = np.maximum(dark, np.clip(ink_big * 1.3, 0, 1))
    line_soft = cv2.convertScaleAbs(flat, alpha=0.62, beta=0.0)
    a = (0.85 * soft).astype(np.float32)
    out = cv2.blendLinear(flat, line_soft, 1.0 - a, a)
    ink = np.empty_like(out)
    ink[:] = INK_RGB.astype(np.uint8)
    a = (0.9 * dark).astype(np.float32)
    out = cv2.blendLinear(out, ink, 1.0 - a, a)
    timings["outline"] = time.perf_counter() - t0
    return out, labels_full
