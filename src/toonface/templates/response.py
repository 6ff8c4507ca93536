"""MediaPipe's response to a morphable model's identity modes, measured on renders (ICT-FaceKit,
MakeHuman).

The morphable fit (coarse_morphable.py, paper Eq. 5) needs to know where on the model each
detected landmark lies.  A geometric correspondence (``FaceModel.landmarks478``: MediaPipe's
canonical mesh registered onto the neutral head) is not what MediaPipe reports on a face:
* on renders of ICT's own mean head, MediaPipe's points sit 6.5 mm (mean) from that
  correspondence, 7-10 mm on the face oval, more than the identities' own spread;
* when the identity changes, the points move less than the surface does and partly in other
  directions (per identity mode, the cosine between the two motions is 0.1-0.9).

Fitting identity coefficients through the geometric correspondence explained that bias with
identity, and the fits came out worse than the mean face (tests/test_ict_identity_render.py:
1.5-2.6 times its error).  So the fit uses the detector's own linear model instead: the point
that MediaPipe reports as landmark ``i`` of a face with identity ``alpha`` is, in the model frame,

    y_i(alpha) = y_i + sum_k alpha_k G_ik                                          (response)

with ``y`` and ``G`` measured once per template:
1. a reference texture: the built-in sample portrait fitted with the geometric correspondence
   and textured into the template's atlas by the template's own texture stage
   (``reference_texture``; ICT-FaceKit's atlas where no texture stage is given);
2. the mean head, and the mean head plus and minus ``DELTA`` standard deviations of each identity
   mode, rendered with that texture from the ``VIEWS`` (orthographic, known cameras) and detected
   with the same detector settings as ``make`` (mirror averaging, no person mask);
3. each point triangulated from its views by linear least squares (``triangulate``); ``y`` from
   the mean head's views, ``G[:, :, k]`` the central difference along mode ``k``.

It is cached in :func:`~toonface.io.files.cache_dir`, keyed by the model's geometry and
basis, the detector model's checksum and ``RESPONSE_VERSION``.  Measuring takes 123 renders
(about a minute on a 2-core CPU, once); it needs a GL context, and where there is none the fit
falls back to the geometric correspondence with a warning.

What it does not know: textures other than the reference one move MediaPipe's points differently
(a real photo is not an ICT render), and the expressions still use the geometric correspondence.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from toonface.fit.coarse_morphable import fit_coarse_morphable
from toonface.fit.fine_head import fit_fine_head
from toonface.io.assets import FACE_LANDMARKER, load_model
from toonface.io.files import cache_dir, save_npz_cache
from toonface.io.samples import sample_portrait
from toonface.landmarks.detect import detect_face
from toonface.render.gl import RenderUnavailable, orbit_view, render_meshes
from toonface.templates.base import TextureResult
from toonface.templates.ict.texture import build_texture_ict, drawn_faces
from toonface.types import FaceModel, FaceObservation, LoadedImage, Pose
from toonface.version import __version__

# part of the cache key with the package version: bump it when the calibration's reference texture
# (reference_texture: the sample portrait fitted and textured by the template's own stages) or
# the renders change, since the key hashes the model, not that code (2: the measured response
# of 2026-12-16 20:32 on the development machine, made before the outfit colour and the painted
# mouth opening changed the MakeHuman texture, still served a day later: its mean lay up to
# 0.44 mm from a fresh measurement)
RESPONSE_VERSION = 2
VIEWS = ((-25.0, 0.0), (0.0, 0.0), (25.0, 0.0))   # (yaw, pitch) degrees of the calibration renders
DELTA = 2.0                                        # identity standard deviations either side
RENDER_SIZE = (512, 512)
BACKGROUND = (128, 128, 128)
FRAME_PART = "head"                                # what the renders frame, where the model names it
N_POINTS = 468                                     # the mesh points (the irises are the eyeballs')


@dataclass(frozen=True)
class DetectorResponse:
    """``mean`` (468, 3): where MediaPipe's points lie on the mean head (model frame, metres);
    ``basis`` (468, 3, K): how they move per unit of each identity mode;
    ``residual`` (468,): RMS distance (metres) between the linear model and the calibration
    detections, per point (how noisy the detector is there)."""

    mean: np.ndarray
    basis: np.ndarray
    residual: np.ndarray


def triangulate(cameras: list[tuple[np.ndarray, np.ndarray]], points2d: list[np.ndarray]) -> np.ndarray:
    """(m, 3) model points seen at ``points2d[v]`` (m, 2) px through affine cameras
    ``px = A_v @ p + b_v`` (``cameras[v] = (A_v (2, 3), b_v (2,))``): linear least squares over
    the views, all points at once."""
    a = np.concatenate([cam[0] for cam in cameras])                               # (2V, 3)
    rhs = np.concatenate([(p - cam[1]).T for cam, p in zip(cameras, points2d)])  # (2V, m)
    return np.linalg.lstsq(a, rhs, rcond=None)[0].T


def view_camera(view: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The (2, 3) matrix and (2,) offset taking model points to image px under an orthographic
    (4, 4) model -> clip ``view`` (render.orbit_view) for an image of ``size`` (w, h)."""
    w, h = size
    a = np.stack([view[0, :3] * w / 2, -view[1, :3] * h / 2])
    b = np.array([(view[0, 3] + 1) * w / 2, (1 - view[1, 3]) * h / 2])
    return a, b


def response_key(model: FaceModel) -> str:
    """Content key: the model's rest shape, triangles, identity basis and UVs, the detector's
    checksum, the calibration settings, the package version and :data:`RESPONSE_VERSION`."""

    h = hashlib.sha256()
    for arr in (model.vertices, model.faces, model.identity_basis, model.uv):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(load_model(FACE_LANDMARKER).sha256.encode())
    h.update(repr((RESPONSE_VERSION, __version__, VIEWS, DELTA, RENDER_SIZE, BACKGROUND)).encode())
    return h.hexdigest()[:20]


# texture(pose, vertices, image, obs) -> TextureResult: a template's texture stage
TextureFn = Callable[[Pose, np.ndarray, np.ndarray, FaceObservation], TextureResult]


def ict_texture(model: FaceModel) -> TextureFn:
    """ICT-FaceKit's atlas as a texture stage (the default reference for ``ict`` models)."""
    def build(pose: Pose, vertices: np.ndarray, image: np.ndarray, obs: FaceObservation) -> TextureResult:
        return TextureResult(build_texture_ict(model, pose, vertices, image, obs), drawn_faces(model))
    return build


def reference_texture(model: FaceModel, texture: TextureFn | None = None):
    """The texture the calibration renders use: the built-in sample portrait (samples.py) fitted
    with the geometric correspondence (no response), fine stage, then ``texture`` (the template's
    texture stage; None: ICT's atlas).  Returns ``(faces, Texture)``: the drawn triangles and the
    texture."""

    image = sample_portrait(768)
    obs, _ = detect_face(image, with_mask=False)
    coarse = fit_coarse_morphable(model, obs, response=None)
    fine = fit_fine_head(model, coarse, obs.landmarks[:, :2], np.zeros(0, np.int64))
    result = (texture or ict_texture(model))(coarse.pose, fine.vertices, image.pixels, obs)
    return result.faces, result.texture


def measure_response(model: FaceModel, progress: Callable[[int, int], None] | None = None,
                     texture: TextureFn | None = None) -> DetectorResponse:
    """Render, detect and triangulate (see the module docstring).  Raises
    render.RenderUnavailable without a GL context; RuntimeError if MediaPipe misses a render."""

    faces, texture = reference_texture(model, texture)
    basis = model.identity_basis
    k = len(basis)
    # the renders frame the head (a full-body template's "head" part), else the whole model
    frame = model.parts[FRAME_PART] if FRAME_PART in model.parts else np.arange(len(model.vertices))
    total, done = (2 * k + 1) * len(VIEWS), 0

    def observe(vertices: np.ndarray, label: str):
        nonlocal done
        cams, pts = [], []
        for yaw, pitch in VIEWS:
            view = orbit_view(vertices[frame], yaw, pitch, size=RENDER_SIZE, margin=0.1)
            rgb, _ = render_meshes([(vertices, faces, texture.uv, texture.image)], view, RENDER_SIZE,
                                   background=BACKGROUND, shading="lambert")
            name = f"<calibration render {label} yaw={yaw:g} pitch={pitch:g}>"
            try:
                obs, _ = detect_face(LoadedImage(rgb, name, RENDER_SIZE), with_mask=False)
            except Exception as exc:  # NoFaceError and the like: the calibration cannot go on
                raise RuntimeError(f"MediaPipe found no face on {name}: {exc}") from exc
            cams.append(view_camera(view, RENDER_SIZE))
            pts.append(obs.landmarks[:N_POINTS, :2])
            done += 1
            if progress:
                progress(done, total)
        return cams, pts

    seen = {"mean": observe(model.vertices, "mean")}
    mean = triangulate(*seen["mean"])
    g = np.zeros((N_POINTS, 3, k))
    for j in range(k):
        for sign in (1, -1):
            seen[(j, sign)] = observe(model.vertices + sign * DELTA * basis[j], f"mode {j} {sign * DELTA:+g} sd")
        g[:, :, j] = (triangulate(*seen[(j, 1)]) - triangulate(*seen[(j, -1)])) / (2 * DELTA)
    return DetectorResponse(mean, g, _model_residual(mean, g, seen))


def _model_residual(mean: np.ndarray, g: np.ndarray, seen: dict) -> np.ndarray:
    """(468,) RMS distance (metres, in the image plane) between each calibration detection and
    the response model's prediction for that render."""
    sq, n = np.zeros(len(mean)), 0
    for key, (cams, pts) in seen.items():
        alpha = np.zeros(g.shape[2])
        if key != "mean":
            alpha[key[0]] = key[1] * DELTA
        y = mean + g @ alpha
        for (a, b), p in zip(cams, pts):
            px_per_m = float(np.linalg.norm(a[0]))
            sq += np.sum((y @ a.T + b - p) ** 2, axis=1) / px_per_m ** 2
            n += 1
    return np.sqrt(sq / n)


_MEMO: dict[str, DetectorResponse] = {}
_BY_MODEL: dict[int, tuple[FaceModel, DetectorResponse]] = {}


def detector_response(model: FaceModel, progress: Callable[[int, int], None] | None = None,
                      use_cache: bool = True, texture: TextureFn | None = None) -> DetectorResponse:
    """The model's DetectorResponse: from memory, from the disk cache, or measured (and cached).
    ``texture``: the template's texture stage for the calibration renders (None: ICT's atlas).
    Raises render.RenderUnavailable where there is no GL context to measure it."""

    by_id = _BY_MODEL.get(id(model))
    if use_cache and by_id is not None and by_id[0] is model:
        return by_id[1]             # the same FaceModel object: no need to hash its arrays again
    key = response_key(model)
    if use_cache and key in _MEMO:
        _BY_MODEL[id(model)] = (model, _MEMO[key])
        return _MEMO[key]
    path = cache_dir() / f"{model.name}-response-{key}.npz"
    resp = None
    if use_cache and path.is_file():
        try:
            with np.load(path) as z:
                resp = DetectorResponse(z["mean"], z["basis"], z["residual"])
        except (OSError, ValueError, KeyError):
            resp = None      # a damaged cache file: measure again
        if resp is not None and resp.basis.shape != (N_POINTS, 3, len(model.identity_basis)):
            resp = None
    if resp is None:
        resp = measure_response(model, progress, texture)
        if use_cache:
            save_npz_cache(path, {"mean": resp.mean, "basis": resp.basis, "residual": resp.residual})
    if use_cache:
        _MEMO[key] = resp
        _BY_MODEL.clear()
        _BY_MODEL[id(model)] = (model, resp)
    return resp


def measured_response(model: FaceModel, note: Callable[[str], None] | None = None,
                      texture: TextureFn | None = None) -> tuple[DetectorResponse | None, tuple[str, ...]]:
    """:func:`detector_response` for a template's coarse stage: progress through ``note``
    (every 20 renders), and where it cannot be measured (no GL context) None and a warning
    saying the fit falls back to the geometric landmark correspondence."""
    def progress(done: int, total: int) -> None:
        if note and (done == 1 or done % 20 == 0 or done == total):
            note(f"coarse: measuring MediaPipe's response to the template (once) {done}/{total}")

    try:
        return detector_response(model, progress, texture=texture), ()
    except (RenderUnavailable, RuntimeError) as exc:
        return None, (f"MediaPipe's response to the template could not be measured ({exc}); "
                      "the fit uses the geometric landmark correspondence",)
