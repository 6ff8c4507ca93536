"""The whole pipeline as one call: image in, :class:`Avatar` out (paper Fig. 2).

    load -> detect -> coarse (3.1) -> eye refinement (3.2.1) -> fine (3.2.2) -> texture (3.2.3)
         -> eyeballs (4.3) -> Avatar

Each stage is a plain function in its own module; this file only sequences them, times them
and collects warnings.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Iterator

import numpy as np

from . import mediapipe_topology as mpt
from .assets import FACE_LANDMARKER, SELFIE_SEGMENTER, load_model
from .avatar import Avatar
from .coarse import fit_coarse, project_orthographic
from .detect import detect_face
from .eyes import build_eyeball, refine_eye_landmarks
from .fine import fit_fine
from .io_image import load_image
from .texture import build_texture
from .types import CoarseFit, FaceModel, FaceObservation, FineFit, LoadedImage, Texture

ProgressFn = Callable[[str, int, int], None]
STAGES = ("load", "detect", "stylize", "template", "coarse", "fine", "texture", "rig", "eyes")


@dataclass
class Options:
    """Everything ``make`` can be told.  Mirrors the CLI flags of ``toonface make``."""

    face_index: int = 0
    style: str = "toon"
    exaggerate: float = 0.5
    rig: bool = True
    keep_expression: bool = False
    template: str = "builtin"
    eye_refine: bool = False   # measured: helps only some cartoon eyes (docs/EVALUATION.md)
    max_side: int = 2048
    landmarker_model: str | None = None
    segmenter_model: str | None = None
    person_mask: bool = True
    detector_response: bool = True   # morphable templates: fit MediaPipe's measured response (detector_response.py)


@dataclass
class Timer:
    """Wall-clock seconds per stage, and a progress callback called as each stage starts."""

    progress: ProgressFn | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self.progress:
            self.progress(name, list(STAGES).index(name) + 1 if name in STAGES else 0, len(STAGES))
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def get_template(name: str) -> FaceModel:
    """A FaceModel by name: ``builtin`` (MediaPipe canonical mesh) or ``ict:PATH`` (an
    ICT-FaceKit checkout, see template_ict.py)."""
    from .errors import TemplateError

    if name == "builtin":
        from .template_builtin import builtin_template

        return builtin_template()
    # --- ICT-FaceKit template (template_ict.py) ---
    if name.startswith("ict:"):
        from .template_ict import load_ict_template

        return load_ict_template(name[4:])
    # --- end ICT-FaceKit ---
    raise TemplateError(f"{name}: unknown template (available: builtin, ict:PATH)")


def mesh_landmarks(model: FaceModel, fine: FineFit, coarse: CoarseFit, obs: FaceObservation) -> tuple[np.ndarray, np.ndarray]:
    """The final mesh's iBUG-68 and MediaPipe-478 points projected into the working image (px).

    Landmarks that are mesh vertices come from the mesh; the 10 iris points of the built-in
    template (no vertex) are the detected ones."""
    lm68 = landmarks68_px(model, fine.vertices, coarse.pose)
    lm478 = obs.landmarks[:, :2].copy()
    has = model.landmark_vertices >= 0
    lm478[has] = project_orthographic(coarse.pose, fine.vertices[model.landmark_vertices[has]])
    return lm68, lm478


def build_eyeballs(model: FaceModel, vertices: np.ndarray, coarse: CoarseFit, image: np.ndarray,
                   obs: FaceObservation, lm2d: np.ndarray):
    """Both eyeballs behind the fitted eye openings, textured from the detected irises."""
    eyes = []
    for side, opening, contour, centre, ring in (
        ("right", "right_eye_opening", mpt.RIGHT_EYE, mpt.RIGHT_IRIS_CENTER, mpt.RIGHT_IRIS),
        ("left", "left_eye_opening", mpt.LEFT_EYE, mpt.LEFT_IRIS_CENTER, mpt.LEFT_IRIS),
    ):
        width = float(np.linalg.norm(vertices[contour[0]] - vertices[contour[8]]))
        eyes.append(build_eyeball(side, vertices[model.parts[opening]], width, coarse.pose, image,
                                  obs.landmarks[centre, :2], obs.landmarks[ring, :2], lm2d[contour]))
    return tuple(eyes)


@dataclass(frozen=True)
class FitResult:
    """The geometric stages' outputs for one image (what ``toonface eval`` compares)."""

    model: FaceModel
    observation: FaceObservation
    coarse: CoarseFit
    fine: FineFit
    warnings: tuple[str, ...]
    pixels: np.ndarray | None = None     # the image fitted: the stylized one when a style is used


def landmarks68_px(model: FaceModel, vertices: np.ndarray, pose) -> np.ndarray:
    """(68, 2) image pixels of the template's iBUG-68 surface points on ``vertices``."""
    return project_orthographic(pose, model.landmarks68.evaluate(vertices, model.faces))


def detector_landmarks68(landmarks2d: np.ndarray, mixes: list | None = None) -> np.ndarray:
    """The raw-detector baseline: the iBUG-68 definitions (data/ibug68_mediapipe.json mixes, or
    ``mixes``) evaluated directly on detected MediaPipe points.  (478, >=2) -> (68, 2)."""
    pts = np.asarray(landmarks2d, float)[:, :2]
    return ibug68_mixing_matrix(mixes, len(pts)) @ pts


@lru_cache(maxsize=1)
def _packaged_mixes() -> tuple:
    import json
    from importlib import resources

    table = json.loads(resources.files("toonface").joinpath("data/ibug68_mediapipe.json").read_text())
    return tuple(tuple((int(i), float(w)) for i, w in mix) for mix in table["points"])


def ibug68_mixing_matrix(mixes: list | None = None, n_points: int = 478) -> np.ndarray:
    """(68, n_points) weights: each iBUG-68 point as a normalised mix of MediaPipe landmarks."""
    entries = _packaged_mixes() if mixes is None else mixes
    mix = np.zeros((len(entries), n_points))
    for k, row in enumerate(entries):
        for idx, w in row:
            mix[k, int(idx)] += float(w)
    return mix / mix.sum(axis=1, keepdims=True)


def _response_for(model: FaceModel, timer: Timer):
    """The model's DetectorResponse (measured once per template and cached; progress reported
    through the timer's callback) and warnings; None and a warning where it cannot be measured."""
    from .detector_response import detector_response
    from .render import RenderUnavailable

    def progress(done: int, total: int) -> None:
        if timer.progress and (done == 1 or done % 20 == 0 or done == total):
            timer.progress(f"coarse: measuring MediaPipe's response to the template (once) {done}/{total}", 0, 0)

    try:
        return detector_response(model, progress), []
    except (RenderUnavailable, RuntimeError) as exc:
        return None, [f"MediaPipe's response to the template could not be measured ({exc}); "
                      "the fit uses the geometric landmark correspondence"]


def fit_face(image: LoadedImage, options: Options | None = None, timer: Timer | None = None) -> FitResult:
    """detect -> coarse -> eye refinement -> fine on a loaded image."""
    opt = options or Options()
    timer = timer or Timer()
    warnings = list(image.warnings)
    with timer.stage("detect"):
        obs, notes = detect_face(image, face_index=opt.face_index, model_path=opt.landmarker_model,
                                 segmenter_path=opt.segmenter_model, with_mask=opt.person_mask)
        warnings += notes
    pixels = image.pixels
    with timer.stage("stylize"):
        if opt.style != "none":
            from dataclasses import replace

            from .stylize import stylize

            styled = stylize(image.pixels, obs.landmarks, opt.style, exaggerate=opt.exaggerate)
            pixels = styled.image
            warnings += list(styled.notes)
            if styled.landmarks is not None:
                obs = replace(obs, landmarks=styled.landmarks)
    with timer.stage("template"):
        model = get_template(opt.template)
    with timer.stage("coarse"):
        if model.identity_basis is not None:  # --- morphable model (coarse_morphable.py) ---
            from .coarse_morphable import fit_coarse_morphable

            response, notes = _response_for(model, timer) if opt.detector_response else (None, [])
            warnings += notes
            coarse = fit_coarse_morphable(model, obs, response=response)
        else:
            coarse = fit_coarse(model, obs)
    with timer.stage("fine"):
        targets = obs.landmarks[:, :2]
        snapped = np.zeros(0, np.int64)
        if opt.eye_refine:
            targets, snapped, notes = refine_eye_landmarks(pixels, targets)
            warnings += notes
        if model.weld is not None or model.identity_basis is not None:  # --- full head (fine_head.py) ---
            from .fine_head import fit_fine_head

            fine = fit_fine_head(model, coarse, targets, snapped)
        else:
            fine = fit_fine(model, coarse, targets, snapped)
    return FitResult(model, obs, coarse, fine, tuple(warnings), pixels)


def reconstruct(image: LoadedImage, options: Options | None = None, timer: Timer | None = None) -> Avatar:
    """Run detect..eyes on a loaded image."""
    opt = options or Options()
    timer = timer or Timer()
    fit = fit_face(image, opt, timer)
    model, obs, coarse, fine = fit.model, fit.observation, fit.coarse, fit.fine
    warnings = list(fit.warnings)
    pixels = fit.pixels if fit.pixels is not None else image.pixels
    with timer.stage("texture"):
        if model.identity_basis is not None:  # --- ICT: texture in ICT's UV atlas (texture_ict.py) ---
            from .texture_ict import build_texture_ict, drawn_faces

            texture = build_texture_ict(model, coarse.pose, fine.vertices, pixels, obs)
            avatar_faces = drawn_faces(model)
        else:
            texture = build_texture(model, coarse.pose, fine.vertices, pixels, obs)
            avatar_faces = model.faces
    lm68, lm478 = mesh_landmarks(model, fine, coarse, obs)
    neutral, expressions, removed = fine.vertices, {}, {}
    with timer.stage("rig"):
        if opt.rig and model.identity_basis is None:
            from .rig import rig_face

            rigged = rig_face(model, fine.vertices, obs.blendshapes, keep_expression=opt.keep_expression)
            neutral, expressions, removed = rigged.neutral, rigged.expressions, rigged.removed
        elif opt.rig:  # --- ICT: its own shapes by deformation transfer (rig_ict.py) ---
            from .rig_ict import rig_ict

            rigged = rig_ict(model, fine.vertices, obs.blendshapes, keep_expression=opt.keep_expression,
                             expression_coefficients=coarse.expression_coefficients)
            neutral, expressions, removed = rigged.neutral, rigged.expressions, rigged.removed
    with timer.stage("eyes"):
        if model.identity_basis is not None:  # --- ICT: the eyeballs are part of the head mesh ---
            eyeballs = ()
        else:
            eyeballs = build_eyeballs(model, neutral, coarse, pixels, obs, lm478)
            if expressions:
                from .rig import rig_eyeballs
                from .tongue import append_tongue, build_tongue, paint_tongue

                eyeballs = rig_eyeballs(eyeballs)
                tex_image = texture.image.copy()
                tongue_uv = paint_tongue(tex_image)
                neutral, avatar_faces, uv, expressions = append_tongue(
                    neutral, avatar_faces, texture.uv, expressions, build_tongue(model, neutral, expressions), tongue_uv)
                texture = Texture(uv=uv, image=tex_image)
    inv = 1.0 / image.scale
    report = {
        "toonface_version": _version(),
        "input": {"source": image.source, "original_size": list(image.original_size),
                  "working_size": list(image.size), "scale": image.scale},
        "template": {"name": model.name, "version": model.version, "vertices": int(len(model.vertices)),
                     "faces": int(len(model.faces))},
        "face": {"index": obs.face_index, "faces_found": obs.num_faces,
                 "bbox_px": [round(v * inv, 2) for v in obs.bbox]},
        "pose": {"rotation": np.round(coarse.pose.rotation, 6).tolist(), "scale_px_per_m": coarse.pose.scale * inv,
                 "translation_px": np.round(coarse.pose.translation * inv, 3).tolist()},
        "fit": {"coarse_residual_px": coarse.residual_px * inv, "fine_residual_px": fine.residual_px * inv,
                "eye_landmarks_snapped": int(len(fine.eye_snapped))},
        "expression_scores": {k: round(v, 4) for k, v in obs.blendshapes.items()},
        "style": {"name": opt.style, "exaggerate": opt.exaggerate if opt.style == "toon" else None},
        "rig": {"morph_targets": len(expressions), "expression_removed": {k: round(v, 4) for k, v in removed.items()},
                "kept_expression": bool(opt.keep_expression)},
        "models": [load_model(FACE_LANDMARKER, opt.landmarker_model).describe()]
        + ([load_model(SELFIE_SEGMENTER, opt.segmenter_model).describe()] if opt.person_mask else []),
        "timings_s": timer.timings,
        "warnings": warnings,
        "landmark_units": "pixels of the original input image (x right, y down)",
    }
    return Avatar(name="toonface_head", vertices=neutral, faces=avatar_faces, texture=texture,
                  eyeballs=eyeballs, camera=coarse.pose, input_image=pixels,
                  landmarks68=lm68 * inv, landmarks478=lm478 * inv, expressions=expressions, report=report)


def _version() -> str:
    from . import __version__

    return __version__


def make_avatar(image, *, options: Options | None = None, progress: ProgressFn | None = None, **kwargs) -> Avatar:
    """Portrait -> :class:`Avatar`.

    image : a path, bytes, a PIL image, an (h, w[, c]) array, or a :class:`LoadedImage`.
    options / kwargs : :class:`Options` fields (``face_index=1``, ``eye_refine=False``, ...).
    progress : called as ``progress(stage, index, total)`` when each stage starts.
    """
    opt = options or Options(**kwargs)
    timer = Timer(progress)
    if isinstance(image, LoadedImage):
        loaded = image
        timer.timings["load"] = 0.0
    else:
        with timer.stage("load"):
            loaded = load_image(image, max_side=opt.max_side)
    return reconstruct(loaded, opt, timer)
