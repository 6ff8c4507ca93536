"""Texture for the MakeHuman template, in MakeHuman's own UV layout (one atlas: body, head
island, teeth, tongue).

Layers, rasterised in UV space (:func:`toonface.templates.ict.texture.raster_uv`):
1. **base colours per vertex**: skin (the photo's cheeks, as for ICT) on the head, ears, neck,
   forearms and hands; the scalp in the hair colour (above a line from the forehead top at the
   front down to the brows' height at the back, faded over 1.5 cm); a plain outfit so the body
   is never bare: a shirt in the colour of the garment the photo shows most of over the
   shoulders, from the neckline to the hips and down the upper arms, trousers in a darker shade
   of it, dark shoes; dark red mouth cavity, a redder tongue, off-white teeth, a dark eye
   socket, dark lashes.
   Colours are per vertex, and every UV-seam copy of a vertex has its colour, so the head
   island meets the body island without a seam.
2. **the photo where the face is seen**: skin triangles of the head that face the camera, are
   unoccluded (id-buffer render) and lie inside the detected face oval, sampled through the
   fitted camera, matched to the base at its edge (ICT's :func:`blend_into_base`: no seam) and
   feathered.  The photographed mouth's opening (teeth, tongue, the dark inside) is first
   painted in the lips' colour (:func:`paint_mouth_opening`): the rest head's lips are closed
   (contacts.py), and hm08's lip rolls, which face that opening, would otherwise wear the teeth.
"""
from __future__ import annotations

import cv2
import numpy as np

from toonface.fit.coarse import project_orthographic
from toonface.fit.texture import check_look, skin_colour
from toonface.geom.ramps import smoothstep
from toonface.landmarks import topology as mpt
from toonface.templates.ict.texture import (
    MIN_FACING,
    face_texels,
    inset_outer,
    pad_across_seams,
    paste_image_layer,
    raster_uv,
    sample_colours,
    visible_triangles,
)
from toonface.types import FaceModel, FaceObservation, Pose, Texture

ATLAS_SIZE = 2048
TEETH_RGB = (236, 230, 214)
TONGUE_RGB = (184, 86, 92)
MOUTH_RGB = (58, 18, 22)
EYE_SOCKET_RGB = (70, 40, 40)
LASH_RGB = (34, 26, 22)
SHOE_RGB = (48, 44, 44)
DEFAULT_CLOTH_RGB = (72, 92, 128)
CLOTH_SIDE = 0.4            # face widths beyond the face on each side: the shoulders' garment
CLOTH_TONES = 3             # k-means colours of the shoulders (suit, shirt, tie)
TROUSER_SHADE = 0.55            # trousers: the shirt colour darkened and desaturated
NECKLINE_BELOW_CHIN_M = 0.04
NECKLINE_DIP_M = 0.06
HIP_Y_M = 0.92                  # hm08's hips (soles at 0): the shirt's hem
SLEEVE_X_M = 0.33               # short sleeves end this far from the midline
PAD_TEXELS = 6
SKIN_PARTS_EXCLUDED = ("eye_cavity_left", "eye_cavity_right", "mouth_cavity")


def clothing_colour(image: np.ndarray, obs: FaceObservation) -> np.ndarray:
    """The colour of the garment the photo shows most of: the person's pixels over the shoulders
    (0.5 to 1.1 face heights under the chin, ``CLOTH_SIDE`` face widths beyond the face on each
    side) split into ``CLOTH_TONES`` k-means colours, the largest one's median (a dark suit over
    a white shirt is the suit; the median of the face's width took the shirt and tie); or
    :data:`DEFAULT_CLOTH_RGB` where the photo does not show them."""
    x0, y0, x1, y1 = obs.bbox
    fw, fh = x1 - x0, y1 - y0
    h, w = image.shape[:2]
    top, bottom = int(y1 + 0.5 * fh), int(min(h, y1 + 1.1 * fh))
    left, right = int(max(0, x0 - CLOTH_SIDE * fw)), int(min(w, x1 + CLOTH_SIDE * fw))
    if bottom - top < 8 or right - left < 8:
        return np.array(DEFAULT_CLOTH_RGB, float)
    block = image[top:bottom, left:right].reshape(-1, 3)
    if obs.person_mask is not None:
        on = (obs.person_mask[top:bottom, left:right] > 0.5).ravel()
        if on.sum() < 64:
            return np.array(DEFAULT_CLOTH_RGB, float)
        block = block[on]
    sample = np.ascontiguousarray(block[:: max(1, len(block) // 4000)], np.float32)
    cv2.setRNGSeed(0)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 1.0)
    _, labels, _ = cv2.kmeans(sample, min(CLOTH_TONES, len(sample)), None, criteria, 2, cv2.KMEANS_PP_CENTERS)
    labels = labels.ravel()
    largest = np.bincount(labels).argmax()
    return np.median(sample[labels == largest], axis=0).astype(float)


MOUTH_FEATHER_PX = 2.0        # the painted opening's edge blends over about this many pixels


def paint_mouth_opening(image: np.ndarray, obs: FaceObservation) -> np.ndarray:
    """``image`` with the pixels inside MediaPipe's inner-lip contour (the mouth's opening)
    painted in the lips' colour (the median of the ring between the outer and the inner lip
    contours), its edge feathered; the image itself when the mouth is closed (the contour
    encloses under 8 square pixels)."""
    lm = obs.landmarks[:, :2]
    h, w = image.shape[:2]
    opening = lm[mpt.INNER_LIPS].astype(np.float32)
    if cv2.contourArea(opening) < 8.0:
        return image
    inner = np.zeros((h, w), np.uint8)
    cv2.fillPoly(inner, [np.round(opening).astype(np.int32)], 1)
    grown = cv2.dilate(inner, np.ones((3, 3), np.uint8))
    lips = np.zeros((h, w), np.uint8)
    cv2.fillPoly(lips, [np.round(lm[mpt.OUTER_LIPS]).astype(np.int32)], 1)
    ring = lips.astype(bool) & ~grown.astype(bool)
    if ring.sum() < 8:
        return image
    colour = np.median(image[ring].reshape(-1, 3), axis=0)
    alpha = cv2.GaussianBlur(grown.astype(np.float32), (0, 0), MOUTH_FEATHER_PX)[..., None]
    return np.clip(image * (1.0 - alpha) + colour * alpha, 0, 255).astype(np.uint8)


def _mask(n: int, *ids: np.ndarray) -> np.ndarray:
    m = np.zeros(n, bool)
    for i in ids:
        m[i] = True
    return m


def _ramp(d: np.ndarray, width: float) -> np.ndarray:
    """0 for d <= 0 rising smoothly to 1 at d >= width."""
    return smoothstep(d / width)


def shirt_weight(model: FaceModel, vertices: np.ndarray) -> np.ndarray:
    """(n,) in [0, 1]: how much of the shirt each vertex wears.  A crew neckline
    ``NECKLINE_BELOW_CHIN_M`` below the chin at the sides of the neck, dipping a further
    ``NECKLINE_DIP_M`` at the front, short sleeves to ``SLEEVE_X_M``; each edge a 2 cm ramp."""
    lv = model.landmark_vertices
    x, y, z = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    chin = vertices[lv[152]]
    neck_z = vertices[model.parts["head"], 2].min()      # the back of the head, behind the neck
    front = np.clip((z - 0.5 * (chin[2] + neck_z)) / max(chin[2] - neck_z, 1e-6), 0.0, 1.0)
    neckline = chin[1] - NECKLINE_BELOW_CHIN_M - NECKLINE_DIP_M * front
    return (_ramp(neckline - y, 0.015) * _ramp(SLEEVE_X_M - np.abs(x), 0.02))


def base_colours(model: FaceModel, vertices: np.ndarray, colours: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 3) float per-vertex colours of the base layer (see the module docstring)."""
    n = len(vertices)
    p = model.parts
    col = np.tile(colours["skin"], (n, 1)).astype(np.float64)
    head = _mask(n, p["head"])
    lv = model.landmark_vertices
    y = vertices[:, 1]
    if "hair" in colours:
        y_front = vertices[lv[10], 1] - 0.02
        y_back = vertices[lv[[105, 334]], 1].mean()
        z = vertices[:, 2]
        zf, zb = vertices[lv[10], 2], z[head].min()
        t = np.clip((z - zb) / max(zf - zb, 1e-9), 0.0, 1.0)
        line = y_back + (y_front - y_back) * t ** 2
        wgt = np.clip((y - line) / 0.015, 0.0, 1.0)
        wgt[~head] = 0.0
        col = (1 - wgt[:, None]) * col + wgt[:, None] * colours["hair"]
    cloth = np.asarray(colours.get("cloth", DEFAULT_CLOTH_RGB), float)
    trousers = TROUSER_SHADE * (0.5 * cloth + 0.5 * cloth.mean())
    body = _mask(n, p["body"]) & ~head & ~_mask(n, p["hand_left"], p["hand_right"], p["foot_left"], p["foot_right"])
    shirt = np.where(body, shirt_weight(model, vertices), 0.0)[:, None]
    col = (1 - shirt) * col + shirt * cloth
    legs = np.where(body, _ramp(HIP_Y_M - vertices[:, 1], 0.02), 0.0)[:, None]
    col = (1 - legs) * col + legs * trousers
    col[_mask(n, p["foot_left"], p["foot_right"])] = SHOE_RGB
    for names, rgb in ((("mouth_cavity",), MOUTH_RGB), (("eye_cavity_left", "eye_cavity_right"), EYE_SOCKET_RGB),
                       (("teeth",), TEETH_RGB), (("gums_tongue",), TONGUE_RGB),
                       (("eyelashes_left", "eyelashes_right"), LASH_RGB)):
        col[_mask(n, *[p[k] for k in names if k in p])] = rgb
    return col


def base_atlas(model: FaceModel, vertices: np.ndarray, colours: dict[str, np.ndarray], size: int) -> np.ndarray:
    """(size, size, 3) uint8: layer 1, :func:`base_colours` rasterised in MakeHuman's UV layout
    and padded across the islands' seams."""
    base = base_colours(model, vertices, colours)
    attr = np.column_stack([base / 255.0, np.ones(len(base))])
    img = raster_uv(model.uv, model.faces, attr, (size, size), dtype="f1")
    return pad_across_seams(img[..., :3], img[..., 3] > 127, PAD_TEXELS)


def image_layer(model: FaceModel, pose: Pose, vertices: np.ndarray, obs: FaceObservation,
                image_size: tuple[int, int], size: int):
    """``mapx``, ``mapy`` (size, size) float32: the input pixel each atlas texel samples, and
    ``inside`` (size, size) bool: the texels of visible, front-facing head skin inside the
    detected face oval."""
    w, h = image_size
    faces = model.faces
    n = len(vertices)
    skin = _mask(n, model.parts["head"]) & ~_mask(n, *[model.parts[k] for k in SKIN_PARTS_EXCLUDED])
    cand = np.flatnonzero(np.all(skin[faces], axis=1))
    cam = pose.to_camera(vertices)
    nrm = np.cross(cam[faces[cand, 1]] - cam[faces[cand, 0]], cam[faces[cand, 2]] - cam[faces[cand, 0]])
    facing = nrm[:, 2] / np.maximum(np.linalg.norm(nrm, axis=1), 1e-30)
    vis = visible_triangles(vertices, faces, pose, (w, h))
    sel = cand[(facing > MIN_FACING) & vis[cand]]
    px = project_orthographic(pose, vertices)
    attr = np.column_stack([px, np.ones((n, 2))]).astype(np.float32)
    lookup = raster_uv(model.uv, faces[sel], attr, (size, size))
    has = lookup[..., 3] > 0.5
    mapx = np.where(has, lookup[..., 0] - 0.5, -1.0).astype(np.float32)
    mapy = np.where(has, lookup[..., 1] - 0.5, -1.0).astype(np.float32)
    return mapx, mapy, face_texels(model, obs, (h, w), mapx, mapy, has)


# hm08's eyelashes are strips made for an alpha-tested lash texture: drawn opaque they read as
# thick black rings round the eyes (seen on the sample's renders), so they are not drawn (their
# vertices stay, and move with the lids)
HIDDEN_PARTS = ("eyelashes_left", "eyelashes_right")


def drawn_faces(model: FaceModel) -> np.ndarray:
    """The model's triangles minus those of :data:`HIDDEN_PARTS` (vertices are kept)."""
    hide = _mask(len(model.vertices), *[model.parts[k] for k in HIDDEN_PARTS if k in model.parts])
    return model.faces[~np.any(hide[model.faces], axis=1)]


def build_texture_makehuman(model: FaceModel, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                            obs: FaceObservation, size: int = ATLAS_SIZE, look: str = "photo") -> Texture:
    """The atlas for the fitted ``vertices`` (model frame) seen in ``image`` through ``pose``:
    ``Texture(model.uv, (size, size, 3) uint8)``.  ``look`` "cartoon": the skin everywhere
    else is the image's flat skin colour (fit.texture.skin_colour: the cartoon's skin region)
    and the image layer stops short of the face oval's outline (ICT's ``inset_outer``)."""
    check_look(look)
    h, w = image.shape[:2]
    image = paint_mouth_opening(image, obs)
    colours = sample_colours(image, obs)
    colours["cloth"] = clothing_colour(image, obs)
    mapx, mapy, inside = image_layer(model, pose, vertices, obs, (w, h), size)
    flat = skin_colour(image, obs) if look == "cartoon" else None
    if flat is not None:
        colours["skin"] = flat
        inside = inset_outer(inside)
    elif inside.sum() > 100:
        # the skin elsewhere is the face's own median colour as the atlas shows it (the cheek
        # sample alone left the image layer's edge far from the base: a seam where the head's
        # UV island meets the body's, which the edge matching cannot reach)
        seen = cv2.remap(image, mapx, mapy, cv2.INTER_LINEAR)[inside].astype(np.float64)
        colours["skin"] = 0.5 * colours["skin"] + 0.5 * np.median(seen, axis=0)
    atlas = base_atlas(model, vertices, colours, size)
    paste_image_layer(atlas, image, mapx, mapy, inside, (size, size))
    return Texture(uv=np.asarray(model.uv, np.float64), image=np.ascontiguousarray(atlas))
