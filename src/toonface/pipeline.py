"""The whole pipeline as one call: image in, :class:`Avatar` out (paper Fig. 2).

    load -> detect -> stylize -> template -> coarse (3.1) -> eye refinement (3.2.1) -> fine (3.2.2)
         -> texture (3.2.3) -> rig (3.3) -> eyes and parts (4.3) -> Avatar

Each stage is a plain function or a method of the template (templates/base.py: one interface for
every template); this file only sequences them, times them and collects warnings, and never asks
which template it holds.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable, Iterator

import numpy as np

from toonface.avatar import Avatar
from toonface.fit.coarse import project_orthographic
from toonface.fit.exaggerate import exaggerate_coarse
from toonface.fit.eyes import refine_eye_landmarks
from toonface.fit.mirror import head_yaw_deg, mirror_hidden_half, turned_away
from toonface.io.assets import FACE_LANDMARKER, SELFIE_SEGMENTER, load_model
from toonface.io.image import load_image
from toonface.landmarks.detect import detect_face
from toonface.stylize.styles import stylize
from toonface.templates.base import RigOutput, Template
from toonface.templates.makehuman.neutral import CREDITS as MAKEHUMAN_CREDITS, REST_POSE, neutral_parts
from toonface.templates.registry import DEFAULT_TEMPLATE, get_template, template_spec
from toonface.types import CoarseFit, FaceModel, FaceObservation, FineFit, LoadedImage, Pose
from toonface.version import __version__

ProgressFn = Callable[[str, int, int], None]
STAGES = ("load", "detect", "stylize", "template", "coarse", "fine", "texture", "rig", "eyes", "hair")


@dataclass
class Options:
    """Everything ``make`` can be told.  Mirrors the CLI flags of ``toonface make``."""

    face_index: int = 0
    style: str = "toon"
    exaggerate: float = 0.5
    rig: bool = True
    keep_expression: bool = False
    template: str = DEFAULT_TEMPLATE
    body: str | None = None    # body-kind templates (makehuman): head, bust or full; None: the template's default
    eye_refine: bool = False   # measured: helps only some cartoon eyes (docs/EVALUATION.md)
    max_side: int = 2048
    landmarker_model: str | None = None
    segmenter_model: str | None = None
    person_mask: bool = True
    detector_response: bool = True   # morphable templates: fit MediaPipe's measured response (detector_response.py)
    look: str = "cartoon"     # texture: "cartoon" (unseen skin flat from the image's skin) or "photo" (the paper's)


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

    def note(self, text: str) -> None:
        """Progress inside a stage (long one-off work), through the same callback."""
        if self.progress:
            self.progress(text, 0, 0)


def mesh_landmarks(model: FaceModel, fine: FineFit, coarse: CoarseFit, obs: FaceObservation) -> tuple[np.ndarray, np.ndarray]:
    """The final mesh's iBUG-68 and MediaPipe-478 points projected into the working image (px).

    Landmarks that are mesh vertices come from the mesh; the 10 iris points of the built-in
    template (no vertex) are the detected ones."""
    lm68 = landmarks68_px(model, fine.vertices, coarse.pose)
    lm478 = obs.landmarks[:, :2].copy()
    has = model.landmark_vertices >= 0
    lm478[has] = project_orthographic(coarse.pose, fine.vertices[model.landmark_vertices[has]])
    return lm68, lm478


@dataclass(frozen=True)
class FitResult:
    """The geometric stages' outputs for one image (what ``toonface eval`` compares)."""

    model: FaceModel
    observation: FaceObservation
    coarse: CoarseFit
    fine: FineFit
    warnings: tuple[str, ...]
    pixels: np.ndarray | None = None     # the image fitted: the stylized one when a style is used
    template: Template | None = None     # the template that fitted it (its texture and rig stages follow)
    exaggerated: dict | None = None      # what fit/exaggerate.py changed in the coarse shape


def landmarks68_px(model: FaceModel, vertices: np.ndarray, pose) -> np.ndarray:
    """(68, 2) image pixels of the template's iBUG-68 surface points on ``vertices``."""
    return project_orthographic(pose, model.landmarks68.evaluate(vertices, model.faces))


def fit_face(image: LoadedImage, options: Options | None = None, timer: Timer | None = None) -> FitResult:
    """detect -> stylize -> coarse -> eye refinement -> fine on a loaded image."""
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
            styled = stylize(image.pixels, obs.landmarks, opt.style, exaggerate=opt.exaggerate,
                             person_mask=obs.person_mask)
            pixels = styled.image
            warnings += list(styled.notes)
            if styled.landmarks is not None:
                obs = replace(obs, landmarks=styled.landmarks)
            if styled.person_mask is not None and obs.person_mask is not None:
                obs = replace(obs, person_mask=styled.person_mask)   # moved with the image by the warp
            if styled.hair_mask is not None:
                obs = replace(obs, hair_mask=styled.hair_mask)       # the drawn hair: the 3D hair follows it
    with timer.stage("template"):
        template = get_template(template_spec(opt.template, opt.body))
    with timer.stage("coarse"):
        result = template.fit_coarse(obs, detector_response=opt.detector_response, note=timer.note)
        coarse = result.fit
        warnings += list(result.warnings)
        shaped = None
        if opt.style == "toon":   # --exaggerate on the shape too (fit/exaggerate.py)
            coarse, shaped = exaggerate_coarse(template.model, coarse, opt.exaggerate)
    with timer.stage("fine"):
        targets = obs.landmarks[:, :2]
        snapped = np.zeros(0, np.int64)
        if opt.eye_refine:
            targets, snapped, notes = refine_eye_landmarks(pixels, targets)
            warnings += notes
        fine = template.fit_fine(coarse, targets, snapped)
    return FitResult(template.model, obs, coarse, fine, tuple(warnings), pixels, template, shaped)


def reconstruct(image: LoadedImage, options: Options | None = None, timer: Timer | None = None) -> Avatar:
    """Run detect..eyes on a loaded image."""
    opt = options or Options()
    timer = timer or Timer()
    fit = fit_face(image, opt, timer)
    template, model, obs, coarse, fine = fit.template, fit.model, fit.observation, fit.coarse, fit.fine
    warnings = list(fit.warnings)
    pixels = fit.pixels if fit.pixels is not None else image.pixels
    with timer.stage("texture"):
        texture = template.build_texture(coarse.pose, fine.vertices, pixels, obs, look=opt.look)
        turned, mirrored = turned_away(obs, coarse.pose), None
        if turned is not None:   # yaw beyond fit/mirror.YAW_WARN_DEG: the hidden half mirrored
            tex, mirrored = mirror_hidden_half(texture.texture, model.vertices, template.mirror_map(), turned)
            texture = replace(texture, texture=tex)
            warnings.append(turned.warning)
    lm68, lm478 = mesh_landmarks(model, fine, coarse, obs)
    with timer.stage("rig"):
        if opt.rig:
            rig = template.rig(fine.vertices, obs, coarse, opt.keep_expression)
        else:
            rig = RigOutput(fine.vertices, {}, {})
    with timer.stage("eyes"):
        parts = template.finish(rig, texture, coarse, pixels, obs, lm478)
    with timer.stage("hair"):
        hair = template.hair(parts, coarse.pose, pixels, obs)
    removed = rig.removed
    inv = 1.0 / image.scale
    report = {
        "toonface_version": __version__,
        "input": {"source": image.source, "original_size": list(image.original_size),
                  "working_size": list(image.size), "scale": image.scale},
        "template": {"name": model.name, "version": model.version, "vertices": int(len(model.vertices)),
                     "faces": int(len(model.faces))},
        "face": {"index": obs.face_index, "faces_found": obs.num_faces,
                 "bbox_px": [round(v * inv, 2) for v in obs.bbox]},
        "pose": {"rotation": np.round(coarse.pose.rotation, 6).tolist(), "scale_px_per_m": coarse.pose.scale * inv,
                 "translation_px": np.round(coarse.pose.translation * inv, 3).tolist(),
                 "yaw_deg": round(head_yaw_deg(obs, coarse.pose), 2), "texture_mirrored": mirrored},
        "fit": {"coarse_residual_px": coarse.residual_px * inv, "fine_residual_px": fine.residual_px * inv,
                "eye_landmarks_snapped": int(len(fine.eye_snapped))},
        "expression_scores": {k: round(v, 4) for k, v in obs.blendshapes.items()},
        "style": {"name": opt.style, "exaggerate": opt.exaggerate if opt.style == "toon" else None,
                  "look": opt.look, "shape": fit.exaggerated},
        "rig": {"morph_targets": len(parts.expressions),
                "expression_removed": {k: round(v, 4) for k, v in removed.items()},
                "kept_expression": bool(opt.keep_expression), "corrections": list(rig.corrections)},
        "models": [load_model(FACE_LANDMARKER, opt.landmarker_model).describe()]
        + ([load_model(SELFIE_SEGMENTER, opt.segmenter_model).describe()] if opt.person_mask else []),
        "hair": None if hair is None else {"vertices": int(len(hair.vertices)), "faces": int(len(hair.faces)),
                                           "colour_rgb": np.round(hair.colour, 1).tolist(), "joint": hair.joint},
        "timings_s": timer.timings,
        "warnings": warnings,
        "landmark_units": "pixels of the original input image (x right, y down)",
    }
    return Avatar(name="toonface_head", vertices=parts.vertices, faces=parts.faces, texture=parts.texture,
                  eyeballs=parts.eyeballs, camera=coarse.pose, input_image=pixels,
                  landmarks68=lm68 * inv, landmarks478=lm478 * inv, expressions=dict(parts.expressions),
                  report=report, skeleton=parts.skeleton, skin=parts.skin, credits=parts.credits, hair=hair)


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


def neutral_avatar(kind: str = "bust") -> Avatar:
    """MakeHuman's mean body as an :class:`Avatar` of ``kind`` ("head", "bust", "full"), no
    photo involved (``templates.makehuman.neutral.neutral_parts``: plain skin texture, 52 ARKit
    face units + 15 visemes, eyeballs, Mixamo skeleton and skin, A-pose rest).

    Placeholders, there being no photo: ``camera`` is the identity Pose (scale 1),
    ``input_image`` an empty (0, 0, 3) image, ``landmarks68`` / ``landmarks478`` empty (0, 2)
    arrays.  ``credits`` name MakeHuman's CC0 data and TalkingHead's MIT rig facts."""
    parts = neutral_parts(kind)
    return Avatar(
        name=f"makehuman-{kind}", vertices=parts.vertices, faces=parts.faces, texture=parts.texture,
        eyeballs=parts.eyeballs, camera=Pose(rotation=np.eye(3), scale=1.0, translation=np.zeros(3)),
        input_image=np.zeros((0, 0, 3), np.uint8), landmarks68=np.zeros((0, 2)), landmarks478=np.zeros((0, 2)),
        expressions=dict(parts.expressions),
        report={"template": "makehuman", "kind": kind, "rest_pose": REST_POSE, "version": __version__,
                "placeholders": ["camera", "input_image", "landmarks68", "landmarks478"], "warnings": []},
        skeleton=parts.skeleton, skin=parts.skin, credits=MAKEHUMAN_CREDITS)
