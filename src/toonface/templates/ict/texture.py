"""Texture for the ICT-FaceKit template, in ICT's own UV atlas (``model.uv``: ICT's UDIM tiles
packed into 4 x 2 cells, :data:`toonface.templates.ict.mesh.ATLAS_CELLS`).

Two layers, both rasterised in UV space on the GPU context of :mod:`toonface.render.gl`
(positions = uv, Gouraud-interpolated attributes):
1. **base colours per vertex**: skin (the median colour of the detected face's cheeks) on the
   head and neck, blended into hair colour on the scalp (the image's colour in a band above the
   face oval, when that band is on the person and differs from the skin; else skin), dark red in
   the mouth socket, dark pink in the eye sockets and lacrimal strips, pink gums, a redder
   tongue, off-white teeth, dark lashes; eyeballs: painted by fit.eyes.paint_eye from the
   detected irises' colour and size (sclera, fibred iris, limbal ring, pupil, catchlight).
2. **image colours**: for every triangle of the skin that is front-facing (normal towards the
   camera by more than ``MIN_FACING``) and unoccluded (its id is seen in an id-buffer render of
   the fitted head in the input camera) and lies inside the detected face oval, the per-pixel
   interpolation of its corners' image positions: one raster gives, per atlas texel, the input
   pixel to sample (exactly the per-triangle affine map UV -> image), then one ``cv2.remap``.

The image layer is matched to the base at its outer edge (:func:`blend_into_base`: the two meet
half way and the difference fades over a few dozen texels either side, so there is no seam
around the face; bench/bench_ict_atlas.py), skin inside the face the camera did not see (under
the lids, nostrils) is inpainted from around it, the edge is feathered (a few texels), and
texels no triangle covers are padded from their neighbours (so mipmaps do not bleed black
across UV seams).  The hair colour reaches full strength just under the image layer's top edge,
so a fringe meets hair, not a band of skin.  A near-black iris (drawn, or stylized) is lifted to
a readable lightness (:func:`iris_colour`) and gets a catchlight.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from toonface.fit.coarse import project_orthographic
from toonface.fit.eyes import iris_angle_on_ball, iris_colour, measure_iris, paint_eye
from toonface.fit.texture import check_look, face_region_mask, skin_colour
from toonface.geom.ramps import smoothstep
from toonface.landmarks import topology as mpt
from toonface.render.gl import get_context, gl_lock, image_view
from toonface.templates.ict.mesh import ATLAS_COLUMNS, ATLAS_ROWS
from toonface.templates.ict.rig import rig_system, sphere_centre
from toonface.types import FaceModel, FaceObservation, Pose, Texture

ATLAS_HEIGHT = 2048            # texels; the atlas is twice as wide (4 x 2 cells of ATLAS_HEIGHT / 2)
MIN_FACING = 0.2               # cos of the steepest view angle a triangle may take image colour at
FEATHER_TEXELS = 4
BLEND_REACH_TEXELS = 24        # how far in (texels of a 2048-high atlas) the image layer is matched to the base
PAD_TEXELS = 6
TEETH_RGB = (236, 230, 214)
GUMS_RGB = (196, 104, 106)
TONGUE_RGB = (184, 86, 92)
MOUTH_SOCKET_RGB = (58, 18, 22)
EYE_SOCKET_RGB = (214, 196, 190)   # near-white: a fitted eye opening wider than ICT's shows it
LACRIMAL_RGB = (196, 132, 126)
LASH_RGB = (34, 26, 22)
SCLERA_RGB = (238, 236, 230)
DEFAULT_IRIS_RGB = (92, 64, 44)
SKIN_PARTS = ("face", "head_neck")

_VS = """
#version 330
in vec2 in_uv;
in vec4 in_attr;
out vec4 v_attr;
void main() {
    gl_Position = vec4(in_uv.x * 2.0 - 1.0, in_uv.y * 2.0 - 1.0, 0.0, 1.0);
    v_attr = in_attr;
}
"""
_FS = """
#version 330
in vec4 v_attr;
out vec4 f_out;
void main() { f_out = v_attr; }
"""
_VS_ID = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in float in_id;
flat out float v_id;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); v_id = in_id; }
"""
_FS_ID = """
#version 330
flat in float v_id;
out vec4 f_out;
void main() { f_out = vec4(v_id, 0.0, 0.0, 1.0); }
"""
_programs: dict = {}


def _program(ctx, name: str):
    key = (id(ctx), name)
    if key not in _programs:
        _programs[key] = (ctx.program(vertex_shader=_VS, fragment_shader=_FS) if name == "uv"
                          else ctx.program(vertex_shader=_VS_ID, fragment_shader=_FS_ID))
    return _programs[key]


def raster_uv(uv: np.ndarray, faces: np.ndarray, attr: np.ndarray, size: tuple[int, int],
              flat: bool = False, window: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0),
              dtype: str = "f4") -> np.ndarray:
    """Rasterise triangles in UV space: (h, w, 4) of the interpolated per-vertex ``attr``
    (n, 4) (or per-triangle (f, 4) with ``flat``); texels no triangle covers have alpha 0 when
    every attribute row has alpha 1.  Row 0 is ``v = 0`` (glTF top).  ``window`` (u0, v0, u1, v1)
    is the part of UV space the (w, h) raster covers; ``dtype`` "f4" (float32) or "f1" (uint8,
    attributes in [0, 1])."""

    w, h = size
    u0, v0, u1, v1 = window
    corners = ((np.asarray(uv, np.float64)[faces].reshape(-1, 2) - (u0, v0)) / (u1 - u0, v1 - v0)).astype(np.float32)
    a = np.repeat(np.asarray(attr, np.float32), 3, axis=0) if flat else np.asarray(attr, np.float32)[faces].reshape(-1, 4)
    data = np.ascontiguousarray(np.hstack([corners, a]), dtype=np.float32)
    with gl_lock:
        ctx = get_context()
        with ctx:
            prog = _program(ctx, "uv")
            res = []
            try:
                tex = ctx.texture((w, h), 4, dtype=dtype)
                fbo = ctx.framebuffer(color_attachments=[tex])
                vbo = ctx.buffer(data.tobytes())
                vao = ctx.vertex_array(prog, [(vbo, "2f 4f", "in_uv", "in_attr")])
                res += [vao, vbo, fbo, tex]
                fbo.use()
                ctx.viewport = (0, 0, w, h)
                ctx.disable(ctx.DEPTH_TEST | ctx.CULL_FACE | ctx.BLEND)
                fbo.clear(0.0, 0.0, 0.0, 0.0)
                vao.render(ctx.TRIANGLES)
                raw = fbo.read(components=4, dtype=dtype)
            finally:
                _release(res)
    return np.frombuffer(raw, np.float32 if dtype == "f4" else np.uint8).reshape(h, w, 4).copy()


def _release(resources: list) -> None:
    """Free moderngl objects, ignoring those already gone."""
    for r in resources:
        try:
            r.release()
        except Exception:
            pass


def visible_triangles(vertices: np.ndarray, faces: np.ndarray, pose: Pose, image_size: tuple[int, int]) -> np.ndarray:
    """(f,) bool: triangles whose id survives a depth-tested render in the input camera."""

    w, h = image_size
    m = image_view(pose, (w, h))
    pos = np.asarray(vertices, np.float32)[faces].reshape(-1, 3)
    ids = np.repeat(np.arange(1, len(faces) + 1, dtype=np.float32), 3)
    data = np.ascontiguousarray(np.column_stack([pos, ids]), dtype=np.float32)
    with gl_lock:
        ctx = get_context()
        with ctx:
            prog = _program(ctx, "id")
            prog["mvp"].write(np.ascontiguousarray(m.T, dtype=np.float32).tobytes())
            res = []
            try:
                tex = ctx.texture((w, h), 1, dtype="f4")
                depth = ctx.depth_renderbuffer((w, h))
                fbo = ctx.framebuffer(color_attachments=[tex], depth_attachment=depth)
                vbo = ctx.buffer(data.tobytes())
                vao = ctx.vertex_array(prog, [(vbo, "3f 1f", "in_pos", "in_id")])
                res += [vao, vbo, fbo, depth, tex]
                fbo.use()
                ctx.viewport = (0, 0, w, h)
                ctx.enable(ctx.DEPTH_TEST)
                ctx.disable(ctx.CULL_FACE | ctx.BLEND)
                ctx.depth_func = "<"
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                vao.render(ctx.TRIANGLES)
                raw = fbo.read(components=1, dtype="f4")
            finally:
                _release(res)
    seen = np.frombuffer(raw, np.float32).astype(np.int64)
    vis = np.zeros(len(faces) + 1, bool)
    vis[np.unique(seen)] = True
    return vis[1:]


def _median_in_polygon(image: np.ndarray, poly: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray | None:
    m = np.zeros(image.shape[:2], np.uint8)
    cv2.fillPoly(m, [np.round(poly).astype(np.int32)], 1)
    sel = m.astype(bool) if mask is None else (m.astype(bool) & mask)
    if sel.sum() < 8:
        return None
    return np.median(image[sel].reshape(-1, 3), axis=0)


def sample_colours(image: np.ndarray, obs: FaceObservation) -> dict[str, np.ndarray]:
    """Skin (cheeks), hair (band above the face oval, when it is hair) and iris colours."""
    lm = obs.landmarks[:, :2]
    x0, y0, x1, y1 = obs.bbox
    fw, fh = x1 - x0, y1 - y0
    out: dict[str, np.ndarray] = {}
    # cheeks: quads between the eye's lower lid, the nose side and the mouth corner
    cheeks = []
    for eye_low, nose, mouth in ((mpt.RIGHT_EYE_LOWER, 129, 61), (mpt.LEFT_EYE_LOWER, 358, 291)):
        e = lm[eye_low]
        cx = 0.5 * (e[:, 0].mean() + lm[mouth, 0])
        top, bottom = e[:, 1].max() + 0.06 * fh, lm[nose, 1] + 0.05 * fh
        half = 0.07 * fw
        cheeks.append(np.array([[cx - half, top], [cx + half, top], [cx + half, bottom], [cx - half, bottom]]))
    skin = [c for c in (_median_in_polygon(image, q) for q in cheeks) if c is not None]
    out["skin"] = np.mean(skin, axis=0) if skin else np.median(image[int(y0):int(y1), int(x0):int(x1)].reshape(-1, 3), axis=0)
    # hair: a band above the top of the face oval, the middle half of the face's width
    top = lm[mpt.FACE_OVAL, 1].min()
    cx = 0.5 * (x0 + x1)
    band = np.array([[cx - 0.25 * fw, top - 0.22 * fh], [cx + 0.25 * fw, top - 0.22 * fh],
                     [cx + 0.25 * fw, top - 0.04 * fh], [cx - 0.25 * fw, top - 0.04 * fh]])
    person = obs.person_mask > 0.5 if obs.person_mask is not None else None
    hair = _median_in_polygon(image, band, person)
    if hair is not None and np.linalg.norm(hair - out["skin"]) > 30.0:
        out["hair"] = hair
    iris, radii = [], []
    for centre, ring in ((mpt.RIGHT_IRIS_CENTER, mpt.RIGHT_IRIS), (mpt.LEFT_IRIS_CENTER, mpt.LEFT_IRIS)):
        if obs.landmarks.shape[0] <= max(ring):
            continue
        med, radius = measure_iris(image, lm[centre], lm[ring])
        radii.append(radius)
        if med is not None:
            iris.append(med)
    if radii:
        out["iris_radius_px"] = np.array(np.mean(radii))
    out["iris"] = np.mean(iris, axis=0) if iris else np.array(DEFAULT_IRIS_RGB, float)
    return out


def _ids(model: FaceModel, *names: str) -> np.ndarray:
    parts = [model.parts[n] for n in names if n in model.parts]
    return np.concatenate(parts) if parts else np.zeros(0, np.int64)


def base_colours(model: FaceModel, vertices: np.ndarray, colours: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 3) float per-vertex colours of the base layer (see the module docstring)."""
    n = len(vertices)
    skin = colours["skin"]
    col = np.tile(skin, (n, 1)).astype(np.float64)
    lv = model.landmark_vertices
    if "hair" in colours:
        # the scalp: above a line from the forehead top (MediaPipe 10) at the front down to the
        # eyebrows' height at the back of the head, faded over 1.5 cm, the fade ending under the
        # image layer's top edge (which the hair above the face then meets: no band of skin)
        y_front = vertices[lv[10], 1] - 0.02
        y_back = vertices[lv[[105, 334]], 1].mean()
        z = vertices[:, 2]
        zf, zb = vertices[lv[10], 2], z.min()
        t = np.clip((z - zb) / max(zf - zb, 1e-9), 0.0, 1.0)
        line = y_back + (y_front - y_back) * t ** 2
        w = np.clip((vertices[:, 1] - line) / 0.015, 0.0, 1.0)[:, None]
        head = np.zeros(n, bool)
        head[_ids(model, *SKIN_PARTS)] = True
        w[~head] = 0.0
        col = (1 - w) * col + w * colours["hair"]
    for names, rgb in ((("mouth_socket",), MOUTH_SOCKET_RGB), (("eye_socket_left", "eye_socket_right"), EYE_SOCKET_RGB),
                       (("lacrimal_left", "lacrimal_right", "eye_blend_left", "eye_blend_right",
                         "eye_occlusion_left", "eye_occlusion_right"), LACRIMAL_RGB),
                       (("gums_tongue",), GUMS_RGB), (("teeth",), TEETH_RGB),
                       (("eyelashes_left", "eyelashes_right"), LASH_RGB),
                       (("eyeball_left", "eyeball_right"), SCLERA_RGB)):
        col[_ids(model, *names)] = rgb
    # the tongue: the part of the gums-and-tongue mesh inside the lower arch (as rig_ict defines it)

    weld = model.weld if model.weld is not None else np.arange(n)
    tongue = np.zeros(n, bool)
    tongue[rig_system(model).tongue[0]] = True
    col[tongue[weld]] = TONGUE_RGB
    return col


EYE_CELL = 4
IRIS_FRACTION = 0.52     # iris radius / eyeball radius in the eyeballs' front projection


def eyeball_uv(model: FaceModel) -> np.ndarray:
    """``model.uv`` with the eyeballs re-mapped: ICT's sclera and iris meshes share overlapping
    UV islands (they use separate materials in ICT), so each eyeball gets a front (x, y) planar
    projection about its centre into the eyeball cell instead; its texture is painted radially
    (:func:`_paint_eyes`).  Both eyeballs share the cell, as in ICT."""

    uv = np.array(model.uv, dtype=np.float64, copy=True)
    cu = (EYE_CELL % ATLAS_COLUMNS + 0.5) / ATLAS_COLUMNS
    cv = (EYE_CELL // ATLAS_COLUMNS + 0.5) / ATLAS_ROWS
    for ball, sclera in (("eyeball_left", "sclera_left"), ("eyeball_right", "sclera_right")):
        if ball not in model.parts:
            continue

        ids = model.parts[ball]
        centre, radius = sphere_centre(model.vertices[model.parts.get(sclera, ids)])
        d = (model.vertices[ids] - centre) / max(radius, 1e-9)
        uv[ids, 0] = cu + 0.48 / ATLAS_COLUMNS * np.clip(d[:, 0], -1, 1)
        uv[ids, 1] = cv - 0.48 / ATLAS_ROWS * np.clip(d[:, 1], -1, 1)
    return uv


def _paint_eyes(atlas: np.ndarray, iris_rgb: np.ndarray, iris_angle: float) -> None:
    """Paint the eyeball cell in place with fit.eyes.paint_eye (sclera, iris with fibres and a
    limbal ring, pupil, catchlight; one cell for both eyes): each texel's direction is the
    front-projected point of the unit ball under it (:func:`eyeball_uv`)."""

    h, w = atlas.shape[:2]
    cw, ch = w // ATLAS_COLUMNS, h // ATLAS_ROWS
    x0, y0 = (EYE_CELL % ATLAS_COLUMNS) * cw, (EYE_CELL // ATLAS_COLUMNS) * ch
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float64)
    x = ((xx + 0.5) / cw - 0.5) / 0.48
    y = -((yy + 0.5) / ch - 0.5) / 0.48
    z = np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, 1.0))
    d = np.stack([x, y, z], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    atlas[y0:y0 + ch, x0:x0 + cw] = paint_eye(d, iris_rgb, iris_angle)


def eye_iris_angle(model: FaceModel, vertices: np.ndarray, pose: Pose, radius_px: float | None) -> float:
    """The iris's half-angle on the fitted eyeballs: the detected iris radius over the fitted
    sclera's sphere radius (:func:`toonface.fit.eyes.iris_angle_on_ball`); ICT's own
    ``IRIS_FRACTION`` when no iris was detected."""
    radii = [sphere_centre(vertices[model.parts[p]])[1] for p in ("sclera_left", "sclera_right") if p in model.parts]
    if radius_px is None or not radii:
        return float(np.arcsin(IRIS_FRACTION))
    return iris_angle_on_ball(float(radius_px), pose, float(np.mean(radii)))


def pad_across_seams(img: np.ndarray, covered: np.ndarray, texels: int) -> np.ndarray:
    """uint8 image with uncovered texels within ``texels`` of covered ones set to the mean of
    the covered texels around them (one normalised box filter), so mipmaps do not bleed the
    background across UV seams."""
    k = (2 * texels + 1, 2 * texels + 1)
    known = covered.astype(np.float32)
    s = cv2.boxFilter(img.astype(np.float32) * known[..., None], -1, k, normalize=False)
    c = cv2.boxFilter(known, -1, k, normalize=False)
    out = np.ascontiguousarray(img[..., :3]).copy()
    grow = (c > 0.5) & ~covered
    out[grow] = np.clip(np.rint(s[grow] / c[grow][:, None]), 0, 255).astype(np.uint8)
    return out


def image_layer(model: FaceModel, pose: Pose, vertices: np.ndarray, uv: np.ndarray, obs: FaceObservation,
                image_size: tuple[int, int], atlas_size: tuple[int, int]):
    """Where the atlas takes the image's colour: for the atlas's top-left quarter (cells 0-1,
    where all skin triangles lie), the input pixel each texel samples, ``mapx``, ``mapy``
    (qh, qw) float32 for ``cv2.remap``, and ``inside`` (qh, qw) bool: the texels of visible,
    front-facing skin triangles inside the detected face region."""
    w, h = image_size
    faces = model.faces
    n = len(vertices)
    skin = np.zeros(n, bool)
    skin[_ids(model, *SKIN_PARTS)] = True
    cand = np.flatnonzero(np.all(skin[faces], axis=1))
    cam = pose.to_camera(vertices)
    e1 = cam[faces[cand, 1]] - cam[faces[cand, 0]]
    e2 = cam[faces[cand, 2]] - cam[faces[cand, 0]]
    nrm = np.cross(e1, e2)
    facing = nrm[:, 2] / np.maximum(np.linalg.norm(nrm, axis=1), 1e-30)
    vis = visible_triangles(vertices, faces, pose, (w, h))
    sel = cand[(facing > MIN_FACING) & vis[cand]]
    sel = sel[np.all(uv[faces[sel]] <= 0.5, axis=(1, 2))]
    px = project_orthographic(pose, vertices)
    attr = np.column_stack([px, np.ones((n, 2))]).astype(np.float32)
    qw, qh = atlas_size[0] // 2, atlas_size[1] // 2
    lookup = raster_uv(uv, faces[sel], attr, (qw, qh), window=(0.0, 0.0, 0.5, 0.5))
    has = lookup[..., 3] > 0.5
    mapx = np.where(has, lookup[..., 0] - 0.5, -1.0).astype(np.float32)  # pixel centres
    mapy = np.where(has, lookup[..., 1] - 0.5, -1.0).astype(np.float32)
    return mapx, mapy, face_texels(model, obs, (h, w), mapx, mapy, has)


def build_texture_ict(model: FaceModel, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                      obs: FaceObservation, height: int = ATLAS_HEIGHT, look: str = "photo") -> Texture:
    """The ICT atlas texture for the fitted head ``vertices`` (model frame) seen in ``image``
    through ``pose``.  Returns ``Texture(uv, image=(height, 2 * height, 3) uint8)`` with ``uv`` =
    ``model.uv`` except the eyeballs (:func:`eyeball_uv`).  ``look`` "cartoon": the base skin is
    the image's flat skin colour (fit.texture.skin_colour) and the image layer stops short of
    the face oval's outline (:func:`inset_outer`)."""
    check_look(look)
    h, w = image.shape[:2]
    size = (2 * height, height)
    uv = eyeball_uv(model)
    faces = model.faces
    colours = sample_colours(image, obs)
    flat = skin_colour(image, obs) if look == "cartoon" else None
    if flat is not None:
        colours["skin"] = flat
    base = base_colours(model, vertices, colours)
    attr = np.column_stack([base / 255.0, np.ones(len(base))])
    base_img = raster_uv(uv, faces, attr, size, dtype="f1")
    covered = base_img[..., 3] > 127
    atlas = pad_across_seams(base_img[..., :3], covered, PAD_TEXELS)

    mapx, mapy, inside = image_layer(model, pose, vertices, uv, obs, (w, h), size)
    if look == "cartoon":
        inside = inset_outer(inside)
    paste_image_layer(atlas, image, mapx, mapy, inside, (size[0] // 2, size[1] // 2))
    _paint_eyes(atlas, iris_colour(colours["iris"]),
                eye_iris_angle(model, vertices, pose, colours.get("iris_radius_px")))
    return Texture(uv=uv, image=np.ascontiguousarray(atlas))


def blend_into_base(base: np.ndarray, image: np.ndarray, inside: np.ndarray,
                    reach: int | None = None, feather: int | None = None) -> np.ndarray:
    """The image layer ``image`` (h, w, 3) float laid over ``base`` (h, w, 3) float where
    ``inside`` (h, w) bool, with no seam where it ends.  On the region's outer rim (holes such as
    the eye and mouth openings do not count) the colour difference base - image is measured, and
    each texel takes that of its nearest rim texel (smoothed); half of it is added to the image,
    fading to nothing ``2 * reach`` texels in, and half taken from the base, fading over
    ``4 * reach`` out, so the two layers meet at the edge and each is untouched far from it.
    Then a ``feather``-texel alpha ramp, and the holes are inpainted from around them (Telea).
    This is the smooth, low-frequency part of a Poisson blend (Perez et al. 2003) without its
    solve.  Laid over the base unmatched, the image's light and
    the toon palette left a hard band around the face and across the forehead.  Returns uint8."""
    reach = BLEND_REACH_TEXELS if reach is None else reach
    feather = FEATHER_TEXELS if feather is None else feather
    k3 = np.ones((3, 3), np.uint8)
    img, bas = image, base
    holes = np.zeros(inside.shape, bool)
    if reach > 0:
        filled = ndimage.binary_fill_holes(inside)
        f8 = filled.astype(np.uint8)
        # the rim band a few texels in: the toon style's outlines run along the face oval itself
        rim = inside & cv2.erode(f8, k3, iterations=3).astype(bool) & ~cv2.erode(f8, k3, iterations=7).astype(bool)
        # the difference on the rim, smoothed a little along it, then carried to every texel
        # from its nearest rim texel and smoothed again (no creases between rim texels)
        num = cv2.GaussianBlur((base - image) * rim[..., None], (9, 9), 2.0)
        den = cv2.GaussianBlur(rim.astype(np.float32), (9, 9), 2.0)
        diff = (num / np.maximum(den, 1e-6)[..., None]).reshape(-1, 3)
        src = (~rim).astype(np.uint8)
        _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
        rim_ids = np.flatnonzero(src.ravel() == 0)
        spread = diff[rim_ids[np.clip(labels.ravel() - 1, 0, len(rim_ids) - 1)]].reshape(base.shape)
        spread = cv2.GaussianBlur(spread, (0, 0), reach / 4.0)
        d_in = cv2.distanceTransform(f8, cv2.DIST_L2, 5)
        d_out = cv2.distanceTransform(1 - f8, cv2.DIST_L2, 5)
        img = image + 0.5 * (_fade(d_in, 2 * reach) * inside)[..., None] * spread
        holes = filled & ~inside
        # d_out = 0 inside, so the base under the feather is matched too (the holes are inpainted)
        bas = base - 0.5 * (_fade(d_out, 4 * reach) * ~holes)[..., None] * spread
    cover = inside | holes             # the holes are inpainted: only the outer edge is feathered
    alpha = cover.astype(np.float32)
    if feather:
        alpha = cv2.erode(alpha, k3, iterations=feather // 2)
        k = 2 * feather + 1
        alpha = cv2.GaussianBlur(alpha, (k, k), feather / 2.0) * cover
    a = alpha[..., None]
    out = np.clip(np.rint(bas * (1 - a) + img * a), 0, 255).astype(np.uint8)
    if holes.any():
        # skin the input camera did not see inside the face (under the lids, in the nostrils and
        # lip corners): coloured from around it, not the flat base colour (it shows in a blink)
        out = cv2.inpaint(np.ascontiguousarray(out), holes.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    return out


CARTOON_INSET = 0.03    # look cartoon: the image layer's outer edge moves in this fraction of its width


def inset_outer(inside: np.ndarray, fraction: float = CARTOON_INSET) -> np.ndarray:
    """``inside`` (h, w) bool eroded from its outer edge only (by ``fraction`` of its bounding
    box width; its holes, the eye and mouth openings, keep their size): the cartoon's jaw line and
    hairline ink stay off the head, whose skin there is the flat base colour."""
    if not inside.any():
        return inside
    xs = np.flatnonzero(inside.any(axis=0))
    n = int(round(fraction * (xs[-1] - xs[0] + 1)))
    if n < 1:
        return inside
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * n + 1, 2 * n + 1))
    return inside & cv2.erode(ndimage.binary_fill_holes(inside).astype(np.uint8), k).astype(bool)


def _fade(d: np.ndarray, length: float) -> np.ndarray:
    """1 at distance 0, 0 from ``length`` on, smooth (1 - smoothstep)."""
    return 1.0 - smoothstep(d / length)


# ICT's helper meshes that only make sense with translucent / alpha-tested shading (Unreal's eye
# occlusion and eye blend shells over the eyeball, the eyelash poly strips): opaque they would
# hide the eyes or show as black slabs, so they are not drawn (their vertices stay, and move).
HIDDEN_PARTS = ("eye_occlusion_left", "eye_occlusion_right", "eye_blend_left", "eye_blend_right",
                "eyelashes_left", "eyelashes_right")


def drawn_faces(model: FaceModel) -> np.ndarray:
    """The model's triangles minus those of :data:`HIDDEN_PARTS` (vertices are kept)."""
    hide = np.zeros(len(model.vertices), bool)
    hide[_ids(model, *HIDDEN_PARTS)] = True
    return model.faces[~np.any(hide[model.faces], axis=1)]


def paste_image_layer(atlas: np.ndarray, image: np.ndarray, mapx: np.ndarray, mapy: np.ndarray,
                      inside: np.ndarray, limit: tuple[int, int]) -> None:
    """Sample ``image`` through the texel -> pixel maps (``mapx``/``mapy``, as from an
    ``image_layer``) where ``inside`` and blend it into ``atlas`` in place
    (:func:`blend_into_base`), working on the bounding block of ``inside`` padded for the blend's
    reach and clipped to ``limit`` (width, height) texels."""
    if not inside.any():
        return
    ys, xs = np.nonzero(inside)
    pad = max(2 * FEATHER_TEXELS, 4 * BLEND_REACH_TEXELS) + 2
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, limit[1])
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, limit[0])
    sampled = cv2.remap(image, mapx[y0:y1, x0:x1], mapy[y0:y1, x0:x1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT).astype(np.float32)
    block = atlas[y0:y1, x0:x1].astype(np.float32)
    atlas[y0:y1, x0:x1] = blend_into_base(block, sampled, inside[y0:y1, x0:x1])


def face_texels(model: FaceModel, obs: FaceObservation, image_hw: tuple[int, int], mapx: np.ndarray,
                mapy: np.ndarray, has: np.ndarray) -> np.ndarray:
    """(rows, cols) bool: the texels whose image pixel (``mapx``/``mapy``) lies inside the
    face region (the detected oval, eroded a pixel), among those that have one (``has``),
    opened by 3 texels so the visibility and facing tests leave no single-triangle slivers at
    the silhouette."""
    region = face_region_mask(obs, model.parts["lm_face_oval"], image_hw).astype(np.uint8)
    region = cv2.erode(region, np.ones((3, 3), np.uint8))
    inside = cv2.remap(region, mapx, mapy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT).astype(bool) & has
    k = np.ones((3, 3), np.uint8)
    return cv2.dilate(cv2.erode(inside.astype(np.uint8), k, iterations=3), k, iterations=3).astype(bool) & has
