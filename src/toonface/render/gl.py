"""Off-screen rendering of textured meshes with moderngl (headless EGL where available).

Two uses:

* photometric comparison: :func:`image_view` reproduces the input image's scaled
  orthographic camera, so ``render_avatar(avatar, image_view(avatar.camera, (w, h)), (w, h))``
  overlays the input image pixel for pixel (``shading="unlit"`` = the plain texture);
* previews: :func:`orbit_view` frames the head from any yaw / pitch and :func:`make_preview`
  puts the input image beside a front and a three-quarter render (``shading="lambert"``).

A *view* is a plain ``(4, 4)`` float array mapping homogeneous model coordinates to GL clip
space (orthographic, ``w = 1``).  Clip ``x`` / ``y`` in ``[-1, 1]`` cover the output image from
left to right and from bottom to top; clip ``z`` in ``[-1, 1]`` is depth, smaller = nearer.

Textures follow glTF: ``uv = (0, 0)`` is the image's top-left pixel.  The image rows are
uploaded top row first, which GL stores at ``t = 0``, so ``v`` is used unchanged.  The
framebuffer is read bottom-up and flipped, so row 0 of every returned image is its top.
"""
from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import Iterable, Sequence

import numpy as np

from toonface.geom.mesh import vertex_normals

__all__ = [
    "RenderUnavailable",
    "get_context",
    "render_meshes",
    "orbit_view",
    "image_view",
    "render_avatar",
    "make_preview",
    "vertex_normals",
]

AMBIENT = 0.55
DIFFUSE = 0.45
PREVIEW_BACKGROUND = (232, 232, 232)
PREVIEW_GAP_COLOUR = (255, 255, 255)


class RenderUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created (no EGL / GPU / display)."""


# --------------------------------------------------------------------------- context
gl_lock = threading.RLock()
_ctx = None
_ctx_error: str | None = None
_programs: dict = {}


def get_context():
    """The process-wide moderngl context, created on first use (EGL standalone, then the
    platform's default standalone context).  Raises :class:`RenderUnavailable` with the reasons
    when neither works; the failure is remembered, so later calls fail fast."""
    global _ctx, _ctx_error
    with gl_lock:
        if _ctx is not None:
            return _ctx
        if _ctx_error is not None:
            raise RenderUnavailable(_ctx_error)
        try:
            import moderngl
        except Exception as exc:  # ImportError, or a broken binary wheel
            _ctx_error = f"cannot render: moderngl is not importable ({type(exc).__name__}: {exc})"
            raise RenderUnavailable(_ctx_error) from exc
        reasons = []
        attempts = [("EGL standalone", dict(standalone=True, backend="egl")), ("default standalone", dict(standalone=True))]
        for label, kwargs in attempts:
            try:
                ctx = moderngl.create_context(require=330, **kwargs)
            except BaseException as exc:  # glcontext raises plain Exception; be defensive
                if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                    raise
                reasons.append(f"{label}: {type(exc).__name__}: {str(exc).strip() or 'failed'}")
                continue
            _ctx = ctx
            return ctx
        _ctx_error = "cannot create an OpenGL 3.3 context for rendering (" + "; ".join(reasons) + ")"
        raise RenderUnavailable(_ctx_error)


_VS_UNLIT = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec2 in_uv;
out vec2 v_uv;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_uv = in_uv;
}
"""

_FS_UNLIT = """
#version 330
uniform sampler2D tex;
in vec2 v_uv;
out vec4 f_color;
void main() {
    f_color = vec4(texture(tex, v_uv).rgb, 1.0);
}
"""

_VS_LAMBERT = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec2 in_uv;
in vec3 in_normal;
out vec2 v_uv;
out vec3 v_normal;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_uv = in_uv;
    v_normal = in_normal;
}
"""

_FS_LAMBERT = """
#version 330
uniform sampler2D tex;
uniform vec3 light_dir;     // model frame, unit, towards the light
uniform float facing_sign;  // +1 when window-CCW triangles face the viewer
uniform float ambient;
uniform float diffuse;
in vec2 v_uv;
in vec3 v_normal;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_normal);
    // two-sided: the open face surface may show its inside
    n *= (gl_FrontFacing ? 1.0 : -1.0) * facing_sign;
    float shade = ambient + diffuse * max(0.0, dot(n, light_dir));
    f_color = vec4(clamp(texture(tex, v_uv).rgb * shade, 0.0, 1.0), 1.0);
}
"""


def _program(ctx, shading: str):
    key = (id(ctx), shading)
    prog = _programs.get(key)
    if prog is None:
        if shading == "unlit":
            prog = ctx.program(vertex_shader=_VS_UNLIT, fragment_shader=_FS_UNLIT)
        else:
            prog = ctx.program(vertex_shader=_VS_LAMBERT, fragment_shader=_FS_LAMBERT)
        _programs[key] = prog
    return prog


_limits_cache: dict = {}


def _limits(ctx) -> tuple[int, int]:
    """(largest render side, MSAA samples) of ``ctx``; queried once."""
    key = id(ctx)
    if key not in _limits_cache:
        info = ctx.info
        size = int(info.get("GL_MAX_RENDERBUFFER_SIZE", 0) or info.get("GL_MAX_TEXTURE_SIZE", 0) or 4096)
        try:
            samples = int(ctx.max_samples or 0)
        except Exception:
            samples = 0
        _limits_cache[key] = (size, samples)
    return _limits_cache[key]


_TEXTURE_CACHE_ENTRIES = 8
_TEXTURE_CACHE_BYTES = 256 << 20
_textures: "OrderedDict[tuple, object]" = OrderedDict()


def _texture(ctx, img: np.ndarray):
    """A mipmapped GL texture for ``img``, reused while the same pixels are rendered again
    (content-addressed, so editing an array in place is safe).  Caller holds ``gl_lock``."""
    digest = hashlib.sha1(memoryview(img).cast("B"), usedforsecurity=False).digest()
    key = (id(ctx), img.shape, digest)
    tex = _textures.get(key)
    if tex is not None:
        _textures.move_to_end(key)
        return tex
    tex = ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), alignment=1)
    tex.repeat_x = False
    tex.repeat_y = False
    tex.build_mipmaps()
    tex.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
    _textures[key] = tex
    while len(_textures) > _TEXTURE_CACHE_ENTRIES or (
        len(_textures) > 1 and sum(k[1][0] * k[1][1] * 4 for k in _textures) > _TEXTURE_CACHE_BYTES
    ):
        _, old = _textures.popitem(last=False)
        old.release()
    return tex


# --------------------------------------------------------------------------- geometry
def _as_size(size) -> tuple[int, int]:
    w, h = (int(round(float(s))) for s in size)
    if w <= 0 or h <= 0:
        raise ValueError(f"render size must be positive, got {size!r}")
    return w, h


def _as_view(view) -> np.ndarray:
    m = np.asarray(getattr(view, "matrix", view), dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"view must be a finite (4, 4) matrix, got shape {m.shape}")
    return m


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def orbit_view(
    vertices: np.ndarray,
    yaw_deg: float,
    pitch_deg: float = 0.0,
    size: tuple[int, int] = (512, 512),
    margin: float = 0.1,
) -> np.ndarray:
    """Orthographic view of ``vertices`` from the ``+z`` side, orbited about the bounding box centre.

    yaw_deg : the camera turns about ``+y``; positive yaw moves it towards ``+x`` (the
        subject's left), so the render shows more of the subject's left cheek.
    pitch_deg : positive raises the camera (looks down on the head).
    size : (w, h) of the render, for the aspect ratio (square pixels).
    margin : fraction of the width / height left free on each side.
    Returns the (4, 4) model -> clip matrix.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    w, h = _as_size(size)
    if len(v) == 0:
        raise ValueError("orbit_view needs at least one vertex")
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    cam = _rot_y(yaw_deg) @ _rot_x(-pitch_deg)  # columns: camera right, up, backwards in model frame
    world_to_view = cam.T
    p = (v - centre) @ world_to_view.T
    hx = max(float(np.abs(p[:, 0]).max()), 1e-12)
    hy = max(float(np.abs(p[:, 1]).max()), 1e-12)
    radius = max(float(np.linalg.norm(v - centre, axis=1).max()), 1e-12)
    free = max(1.0 - 2.0 * float(margin), 1e-3)
    px_per_unit = min(free * w / (2.0 * hx), free * h / (2.0 * hy))
    sx, sy = 2.0 * px_per_unit / w, 2.0 * px_per_unit / h
    sz = -1.0 / (2.0 * radius)  # view z towards the viewer -> smaller clip z; room for eyeballs etc.
    scale = np.diag([sx, sy, sz])
    m = np.eye(4)
    m[:3, :3] = scale @ world_to_view
    m[:3, 3] = -m[:3, :3] @ centre
    return m


def image_view(pose, image_size: tuple[int, int], depth_range: float | None = None) -> np.ndarray:
    """The input image's camera as a (4, 4) model -> clip matrix.

    model -> camera by ``pose`` (``camera = scale * R @ model + t``), then camera ``x`` in
    ``[0, w]`` px -> clip ``[-1, 1]`` and camera ``y = -y_px`` so a model point whose image
    position is ``(x_px, y_px)`` lands on the render's pixel ``(row, col) = (floor(y_px),
    floor(x_px))`` (pixel ``j`` spans ``[j, j + 1)``, like MediaPipe's landmarks).  Depth comes
    from camera ``z`` (larger = closer), mapped linearly around ``t_z`` over
    ``+- depth_range`` pixels (default ``4 * max(w, h)``).
    """
    w, h = _as_size(image_size)
    R = np.asarray(pose.rotation, dtype=np.float64).reshape(3, 3)
    s = float(pose.scale)
    t = np.asarray(pose.translation, dtype=np.float64).reshape(3)
    model_to_cam = np.eye(4)
    model_to_cam[:3, :3] = s * R
    model_to_cam[:3, 3] = t
    d = float(depth_range) if depth_range else 4.0 * max(w, h)
    cam_to_clip = np.array(
        [
            [2.0 / w, 0.0, 0.0, -1.0],
            [0.0, 2.0 / h, 0.0, 1.0],
            [0.0, 0.0, -1.0 / d, t[2] / d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    return cam_to_clip @ model_to_cam


def _light_and_facing(m: np.ndarray) -> tuple[np.ndarray, float]:
    """Light from the viewer's front-top, in the model frame, and the facing sign for ``m``."""
    a = m[:3, :3]
    det = float(np.linalg.det(a))
    try:
        inv = np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return np.array([0.0, 0.447, 0.894]), 1.0
    towards_viewer = inv @ np.array([0.0, 0.0, -1.0])
    up = inv @ np.array([0.0, 1.0, 0.0])
    towards_viewer /= np.linalg.norm(towards_viewer) or 1.0
    up /= np.linalg.norm(up) or 1.0
    light = towards_viewer + 0.5 * up
    light /= np.linalg.norm(light) or 1.0
    # A triangle with outward normal n is counter-clockwise in the window iff -det(A) * (n . viewer) > 0.
    return light, (1.0 if det < 0 else -1.0)


def _prepare_texture(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.stack([img] * 3, axis=-1)
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4) or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"texture must be (h, w, 3) uint8, got shape {img.shape}")
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.size and float(np.nanmax(img)) <= 1.0:
            img = img * 255.0
        img = np.clip(np.nan_to_num(img), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def render_meshes(
    meshes: Iterable[Sequence],
    view,
    size: tuple[int, int],
    background: Sequence[int] = (255, 255, 255),
    shading: str = "unlit",
    samples: int = 4,
) -> tuple[np.ndarray, np.ndarray]:
    """Render textured triangle meshes.

    meshes : list of ``(vertices (n, 3), faces (f, 3), uv (n, 2), texture (h, w, 3) uint8)``;
        uv in glTF convention (``v = 0`` is the texture's top row).
    view : (4, 4) model -> clip matrix (:func:`orbit_view`, :func:`image_view`).
    size : (w, h) of the output.
    background : RGB of uncovered pixels.
    shading : ``"unlit"`` (pure texture, for photometric comparison) or ``"lambert"``
        (texture * (0.55 + 0.45 * max(0, n . l)), light from the viewer's front-top,
        two-sided).
    samples : anti-aliasing samples per pixel (MSAA; 2x2 supersampling where the driver has
        no MSAA); 1 = none, every pixel shaded and covered at its centre.
    Depth test on, no back-face culling.  Textures are mipmapped, trilinear, clamped.
    Returns ``(rgb (h, w, 3) uint8, mask (h, w) bool)``; the mask is True where at least half of
    a pixel is covered; edge pixels of ``rgb`` blend with ``background``.
    """
    if shading not in ("unlit", "lambert"):
        raise ValueError(f"shading must be 'unlit' or 'lambert', got {shading!r}")
    m = _as_view(view)
    w, h = _as_size(size)
    bg = np.clip(np.asarray(background, dtype=np.float64).reshape(-1), 0, 255)
    if bg.shape != (3,):
        raise ValueError(f"background must be an RGB triple, got {background!r}")

    prepared = []
    for mesh in meshes:
        verts, faces, uv, tex = mesh
        verts = np.asarray(verts, dtype=np.float32).reshape(-1, 3)
        faces = np.asarray(faces).reshape(-1, 3)
        uv = np.asarray(uv, dtype=np.float32).reshape(-1, 2)
        if len(uv) != len(verts):
            raise ValueError(f"uv has {len(uv)} rows but the mesh has {len(verts)} vertices")
        if len(faces) == 0 or len(verts) == 0:
            continue
        if faces.min() < 0 or faces.max() >= len(verts):
            raise ValueError("face indices out of range")
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        cols = [verts, uv]
        if shading == "lambert":
            cols.append(vertex_normals(verts, faces).astype(np.float32))
        data = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype=np.float32)
        prepared.append((data, faces, _prepare_texture(tex)))

    with gl_lock:
        ctx = get_context()
        with ctx:
            max_size, max_samples = _limits(ctx)
            if max(w, h) > max_size:
                raise ValueError(f"render size {w}x{h} exceeds the GL limit {max_size}")
            samples = max(1, int(samples))
            msaa = min(samples, max_samples) if samples > 1 else 0
            ss = 2 if (samples > 1 and msaa < 2 and 2 * max(w, h) <= max_size) else 1
            if msaa < 2:
                msaa = 0
            W, H = w * ss, h * ss
            prog = _program(ctx, shading)
            prog["mvp"].write(np.ascontiguousarray(m.T, dtype=np.float32).tobytes())
            if shading == "lambert":
                light, facing = _light_and_facing(m)
                prog["light_dir"].value = tuple(float(x) for x in light)
                prog["facing_sign"].value = facing
                prog["ambient"].value = AMBIENT
                prog["diffuse"].value = DIFFUSE
            if prog.get("tex", None) is not None:
                prog["tex"].value = 0

            resources = []
            try:
                colour = ctx.renderbuffer((W, H), components=4, samples=msaa)
                depth = ctx.depth_renderbuffer((W, H), samples=msaa)
                fbo = ctx.framebuffer(color_attachments=[colour], depth_attachment=depth)
                resources += [fbo, colour, depth]
                fbo.use()
                ctx.viewport = (0, 0, W, H)
                ctx.enable(ctx.DEPTH_TEST)
                ctx.disable(ctx.CULL_FACE | ctx.BLEND)
                ctx.depth_func = "<"
                fbo.clear(*(bg / 255.0), 0.0, depth=1.0)
                attrs = ("in_pos", "in_uv") + (("in_normal",) if shading == "lambert" else ())
                fmt = "3f 2f" + (" 3f" if shading == "lambert" else "")
                for data, faces, img in prepared:
                    tex = _texture(ctx, img)
                    vbo = ctx.buffer(data.tobytes())
                    ibo = ctx.buffer(faces.tobytes())
                    resources += [vbo, ibo]
                    vao = ctx.vertex_array(prog, [(vbo, fmt, *attrs)], index_buffer=ibo, index_element_size=4)
                    resources.append(vao)
                    tex.use(location=0)
                    vao.render(ctx.TRIANGLES)
                if msaa:
                    rcolour = ctx.renderbuffer((W, H), components=4)
                    resolved = ctx.framebuffer(color_attachments=[rcolour])
                    resources += [resolved, rcolour]
                    ctx.copy_framebuffer(resolved, fbo)
                    fbo = resolved
                raw = fbo.read(components=4, alignment=1)
            finally:
                for r in reversed(resources):
                    try:
                        r.release()
                    except Exception:
                        pass

    img = np.frombuffer(raw, dtype=np.uint8).reshape(H, W, 4)[::-1]
    if ss == 2:
        a = img.astype(np.uint16)
        img = ((a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2] + 2) >> 2).astype(np.uint8)
    rgb = np.ascontiguousarray(img[:, :, :3])
    mask = img[:, :, 3] >= 128
    return rgb, mask


def _avatar_meshes(avatar, vertices=None, eyes: bool = True, weights=None) -> list[tuple]:
    verts = avatar.vertices if vertices is None else vertices
    eye_verts = [e.vertices for e in avatar.eyeballs or ()]
    if weights is not None and avatar.expressions:
        verts = avatar.pose(weights) if vertices is None else vertices
        eye_verts = avatar.pose_eyes(weights)
    meshes = [(verts, avatar.faces, avatar.texture.uv, avatar.texture.image)]
    if eyes:
        for eye, ev in zip(avatar.eyeballs or (), eye_verts):
            meshes.append((ev, eye.faces, eye.uv, eye.texture))
    return meshes


def render_avatar(
    avatar,
    view,
    size: tuple[int, int],
    shading: str = "unlit",
    background: Sequence[int] = (255, 255, 255),
    samples: int = 4,
    vertices: np.ndarray | None = None,
    eyes: bool = True,
    weights=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render an :class:`~toonface.avatar.Avatar`'s face and eyeballs (see :func:`render_meshes`).

    vertices : optional (n, 3) face vertices replacing ``avatar.vertices``.
    weights : optional expression weights (ARKit name -> weight, or an array): the face and the
        eyeballs are posed with them (``avatar.pose`` / ``avatar.pose_eyes``).
    """
    return render_meshes(
        _avatar_meshes(avatar, vertices, eyes, weights), view, size, background=background, shading=shading,
        samples=samples,
    )


def _resize_to_height(image: np.ndarray, height: int) -> np.ndarray:
    from PIL import Image

    img = _prepare_texture(image)
    h, w = img.shape[:2]
    if h == height:
        return img
    new_w = max(1, int(round(w * height / h)))
    return np.asarray(Image.fromarray(img).resize((new_w, height), Image.LANCZOS))


PREVIEW_BELOW_HEAD_M = 0.18   # a skinned avatar's preview frames its head, neck and upper chest
PREVIEW_HALF_WIDTH_M = 0.16   # ... and its shoulders only this far either side of the head
STRIP_BELOW_HEAD_M = 0.06     # the expression strip frames the head alone


def preview_frame(avatar, below_head_m: float = PREVIEW_BELOW_HEAD_M,
                  half_width_m: float = PREVIEW_HALF_WIDTH_M) -> np.ndarray:
    """The vertices a preview frames: for an avatar with a skeleton that has a ``Head`` joint
    (a bust or a whole body), those above ``below_head_m`` under that joint and within
    ``half_width_m`` of it sideways (a face is a few pixels tall in a full-body frame, and a
    bust's shoulders or floor marker shrank it just as much); every vertex otherwise."""
    v = np.asarray(avatar.vertices)
    skeleton = getattr(avatar, "skeleton", None)
    if skeleton is None or "Head" not in skeleton.names:
        return v
    head = np.asarray(skeleton.positions[skeleton.names.index("Head")], dtype=np.float64)
    return v[(v[:, 1] > head[1] - below_head_m) & (np.abs(v[:, 0] - head[0]) < half_width_m)]


def make_preview(avatar, height: int = 512, yaw_deg: float = 35.0) -> np.ndarray:
    """(height, W, 3) uint8: the input image, a front render and a three-quarter render.

    Renders use lambert shading on a light grey background; panels are ``height`` tall, the
    renders square, separated by small white gaps.  Raises :class:`RenderUnavailable` when no
    GL context can be created.
    """
    height = int(height)
    if height <= 0:
        raise ValueError(f"preview height must be positive, got {height}")
    gap = max(4, height // 64)
    size = (height, height)
    panels = []
    if getattr(avatar, "input_image", None) is not None and np.asarray(avatar.input_image).size:
        panels.append(_resize_to_height(avatar.input_image, height))
    for yaw in (0.0, float(yaw_deg)):
        view = orbit_view(preview_frame(avatar), yaw, 0.0, size=size, margin=0.06)
        rgb, _ = render_avatar(avatar, view, size, shading="lambert", background=PREVIEW_BACKGROUND)
        panels.append(rgb)
    top = _hstack(panels, gap)
    if not getattr(avatar, "expressions", None):
        return top
    strip = expression_strip(avatar, top.shape[1], gap)
    out = np.empty((top.shape[0] + gap + strip.shape[0], top.shape[1], 3), dtype=np.uint8)
    out[:] = np.asarray(PREVIEW_GAP_COLOUR, dtype=np.uint8)
    out[: top.shape[0]] = top
    out[top.shape[0] + gap:, : strip.shape[1]] = strip
    return out


PREVIEW_EXPRESSIONS = (
    ("neutral", {}),
    ("eyeBlinkLeft", {"eyeBlinkLeft": 1.0}),
    ("jawOpen", {"jawOpen": 1.0}),
    ("smile", {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0}),
    ("browInnerUp", {"browInnerUp": 1.0}),
    ("mouthPucker", {"mouthPucker": 1.0}),
)


def _hstack(panels: list[np.ndarray], gap: int) -> np.ndarray:
    height = max(p.shape[0] for p in panels)
    width = sum(p.shape[1] for p in panels) + gap * (len(panels) - 1)
    out = np.empty((height, width, 3), dtype=np.uint8)
    out[:] = np.asarray(PREVIEW_GAP_COLOUR, dtype=np.uint8)
    x = 0
    for p in panels:
        out[: p.shape[0], x : x + p.shape[1]] = p
        x += p.shape[1] + gap
    return out


def expression_strip(avatar, width: int, gap: int) -> np.ndarray:
    """One row of front renders: neutral, eyeBlinkLeft, jawOpen, smile (both sides),
    browInnerUp, mouthPucker; fitted into ``width`` pixels."""
    n = len(PREVIEW_EXPRESSIONS)
    side = max(32, (width - gap * (n - 1)) // n)
    view = orbit_view(preview_frame(avatar, STRIP_BELOW_HEAD_M), 0.0, 0.0, size=(side, side), margin=0.06)
    tiles = [render_avatar(avatar, view, (side, side), shading="lambert", background=PREVIEW_BACKGROUND,
                           weights=w)[0] for _, w in PREVIEW_EXPRESSIONS]
    return _hstack(tiles, gap)
