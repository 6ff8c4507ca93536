"""Texture (paper Sec. 3.2.3, Eq. 12): UVs by projecting the fitted mesh into the input image,
and the background replaced by breadth-first diffusion of face colour.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from toonface.fit.coarse import project_orthographic
from toonface.geom.ramps import smoothstep
from toonface.landmarks import topology as mpt
from toonface.types import FaceModel, FaceObservation, Pose, Texture

TEXTURE_SIZE = 1024
CROP_MARGIN = 0.12
LOOKS = ("cartoon", "photo")
CARTOON_EDGE_INSET = 0.035    # look cartoon: the image layer stops this many face widths inside the oval
CARTOON_FEATHER = 0.03        # ... and fades into the flat skin over this many face widths


def project_uv(pose: Pose, vertices: np.ndarray, crop: tuple[float, float, float, float]) -> np.ndarray:
    """Paper Eq. 12: ``uv_i = (s Pi R v_i + t)`` normalised into the texture crop.

    crop : (x0, y0, x1, y1) pixels of the input that the texture covers.  Returns (n, 2) in
    glTF convention (u right, v down from the image's top-left)."""
    px = project_orthographic(pose, vertices)
    x0, y0, x1, y1 = crop
    return np.column_stack([(px[:, 0] - x0) / (x1 - x0), (px[:, 1] - y0) / (y1 - y0)])


def bfs_diffuse(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown pixels by breadth-first diffusion: pixels are visited in rings of increasing
    chessboard distance from the known region, and each takes the mean of its already-visited
    8-neighbours (the paper's background replacement).  Vectorised per ring.

    image : (h, w, c) uint8/float; known : (h, w) bool.  Returns float32 (h, w, c).
    """
    h, w = known.shape
    out = image.astype(np.float32).copy()
    if known.all() or not known.any():
        return out
    dist = ndimage.distance_transform_cdt(~known, metric="chessboard")
    order = np.argsort(dist, axis=None, kind="stable")
    dsorted = dist.ravel()[order]
    bounds = np.searchsorted(dsorted, np.arange(1, dsorted[-1] + 2))
    pad_val = np.zeros((h + 2, w + 2, out.shape[2]), np.float32)
    pad_vis = np.zeros((h + 2, w + 2), np.float32)
    pad_val[1:-1, 1:-1] = out * known[..., None]
    pad_vis[1:-1, 1:-1] = known
    offsets = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    for ring in range(len(bounds) - 1):
        idx = order[bounds[ring]:bounds[ring + 1]]
        if idx.size == 0:
            continue
        ys, xs = np.divmod(idx, w)
        ys, xs = ys + 1, xs + 1
        acc = np.zeros((idx.size, out.shape[2]), np.float32)
        cnt = np.zeros(idx.size, np.float32)
        for dy, dx in offsets:
            v = pad_vis[ys + dy, xs + dx]
            acc += pad_val[ys + dy, xs + dx] * v[:, None]
            cnt += v
        pad_val[ys, xs] = acc / np.maximum(cnt, 1.0)[:, None]
        pad_vis[ys, xs] = 1.0
    return pad_val[1:-1, 1:-1]


def face_region_mask(obs: FaceObservation, face_oval: np.ndarray, shape: tuple[int, int],
                     person_threshold: float = 0.5) -> np.ndarray:
    """(h, w) bool: inside the landmark face oval and, where a person mask exists, on the person."""
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(obs.landmarks[face_oval, :2]).astype(np.int32)], 1)
    inside = mask.astype(bool)
    if obs.person_mask is not None:
        inside &= obs.person_mask > person_threshold
    return inside


def check_look(look: str) -> str:
    """``look`` if it is one of :data:`LOOKS`, else a ValueError naming it."""
    if look not in LOOKS:
        raise ValueError(f"look {look!r}: choose one of {', '.join(LOOKS)}")
    return look


def skin_colour(image: np.ndarray, obs: FaceObservation) -> np.ndarray | None:
    """(3,) float RGB: the robust median of the face's skin in ``image`` (inside the landmark
    face oval, eroded, minus the brows, eyes and lips, dilated; then the median of the pixels
    within 2.5 MADs of a first median), or None when too little skin shows.  On the ``toon``
    cartoon this is the skin region's flat colour, shading and outlines left out."""
    lm = obs.landmarks[:, :2]
    h, w = image.shape[:2]
    x0, y0, x1, y1 = (int(v) for v in obs.bbox)
    x0, y0, x1, y1 = max(x0 - 2, 0), max(y0 - 2, 0), min(x1 + 3, w), min(y1 + 3, h)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    off = np.array([x0, y0], np.float64)
    face = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillPoly(face, [np.round(lm[mpt.FACE_OVAL] - off).astype(np.int32)], 1)
    feats = np.zeros_like(face)
    for grp in (mpt.RIGHT_EYE, mpt.LEFT_EYE, mpt.OUTER_LIPS, mpt.RIGHT_BROW, mpt.LEFT_BROW):
        cv2.fillPoly(feats, [np.round(lm[grp] - off).astype(np.int32)], 1)
    k = max(3, int(0.06 * (x1 - x0)) | 1)
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    sel = cv2.erode(face, ker).astype(bool) & ~cv2.dilate(feats, ker).astype(bool)
    if obs.person_mask is not None:
        sel &= obs.person_mask[y0:y1, x0:x1] > 0.5
    px = image[y0:y1, x0:x1][sel].reshape(-1, 3).astype(np.float64)
    if len(px) < 32:
        return None
    med = np.median(px, axis=0)
    dev = np.abs(px - med).max(axis=1)
    close = px[dev <= 2.5 * max(np.median(dev), 2.0)]
    return np.median(close, axis=0) if len(close) >= 16 else med


def texture_crop(obs: FaceObservation, margin: float = CROP_MARGIN) -> tuple[int, int, int, int]:
    """Square crop around the face, clipped to the image: (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = obs.bbox
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    w, h = obs.image_size
    return (int(max(0, np.floor(cx - side / 2))), int(max(0, np.floor(cy - side / 2))),
            int(min(w, np.ceil(cx + side / 2))), int(min(h, np.ceil(cy + side / 2))))


def build_texture(model: FaceModel, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                  obs: FaceObservation, size: int = TEXTURE_SIZE, look: str = "photo") -> Texture:
    """UVs by Eq. 12 plus the face crop with non-face pixels diffused from the face, resized to
    ``size`` x ``size`` (the crop is square unless clipped by the image border).

    look : ``"photo"`` (the paper's breadth-first diffusion of the face's edge colours) or
        ``"cartoon"``: outside the face the flat skin colour (:func:`skin_colour`), the image
        stopping a little inside the oval (the cartoon's jaw line and hairline stay off the
        unseen skin) and fading into it, so there are no streaks or blotches."""
    check_look(look)
    crop = texture_crop(obs)
    x0, y0, x1, y1 = crop
    region = face_region_mask(obs, model.parts["lm_face_oval"], image.shape[:2])
    region = ndimage.binary_erosion(region, iterations=1) | False
    patch = image[y0:y1, x0:x1]
    known = region[y0:y1, x0:x1]
    scale = size / max(patch.shape[:2])
    small = cv2.resize(patch, (max(1, round(patch.shape[1] * scale)), max(1, round(patch.shape[0] * scale))),
                       interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC)
    known_small = cv2.resize(known.astype(np.uint8), (small.shape[1], small.shape[0]),
                             interpolation=cv2.INTER_NEAREST).astype(bool)
    flat = skin_colour(image, obs) if look == "cartoon" else None
    if flat is None:
        filled = bfs_diffuse(small, known_small)
    else:
        face_w = float(np.ptp(obs.landmarks[model.parts["lm_face_oval"], 0])) * scale
        dist = cv2.distanceTransform(known_small.astype(np.uint8), cv2.DIST_L2, 5)
        a = smoothstep((dist - CARTOON_EDGE_INSET * face_w) / max(CARTOON_FEATHER * face_w, 1.0))[..., None]
        filled = small.astype(np.float32) * a + flat.astype(np.float32) * (1.0 - a)
    tex = np.clip(np.rint(filled), 0, 255).astype(np.uint8)
    uv = project_uv(pose, vertices, crop)
    if "mouth_bag" in model.parts:
        uv[model.parts["mouth_bag"]] = paint_mouth_interior(tex)
    return Texture(uv=uv, image=np.ascontiguousarray(tex))


MOUTH_INTERIOR_RGB = (58, 18, 22)


def paint_mouth_interior(tex: np.ndarray, patch: int = 16) -> np.ndarray:
    """Paint a dark mouth-interior patch into the texture's bottom-left corner (far from the
    face, which sits in the crop's centre) and return the (2,) uv of its centre."""
    h, w = tex.shape[:2]
    tex[h - patch:, :patch] = MOUTH_INTERIOR_RGB
    return np.array([(patch / 2) / w, (h - patch / 2) / h])
