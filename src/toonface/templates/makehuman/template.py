"""The MakeHuman template (``--template makehuman[:KIND]``, KIND ``bust`` (default), ``head`` or
``full``): MakeHuman's CC0 hm08 head, neck and body with its 52 sculpted ARKit face units,
fitted as a morphable model over MakeHuman's own identity targets (mesh.py) on MediaPipe's
measured response (templates/response.py), the face then deformed onto the landmarks with the
rest of the head and body following (fit/fine_head.py), textured in MakeHuman's UV layout
(texture.py) and rigged by deformation transfer of the face units (the ICT rig's transfer,
templates/ict/rig.py, which is written for any FaceModel with sculpted ARKit shapes) plus the
15 visemes (fit/visemes.py); the skeleton and skin of skeleton.py on the fitted body.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from toonface.errors import TemplateError
from toonface.fit.coarse_morphable import fit_coarse_morphable
from toonface.fit.eyes import build_eyeball
from toonface.fit.fine_head import fit_fine_head
from toonface.fit.mirror import mirror_vertex_map
from toonface.fit.visemes import viseme_shapes
from toonface.landmarks import topology as mpt
from toonface.templates.base import AvatarParts, CoarseResult, NoteFn, RigOutput, TextureResult
from toonface.templates.builtin.rig import rig_eyeballs
from toonface.templates.ict.rig import neutralise
from toonface.templates.makehuman.body import build_body, hm08_to_metres
from toonface.templates.makehuman.contacts import settle_contacts, settle_crossings
from toonface.templates.makehuman.data import CREDIT, base_mesh
from toonface.templates.makehuman.hair import makehuman_hair
from toonface.templates.makehuman.lips import untangle_mouth
from toonface.templates.makehuman.mesh import makehuman_template
from toonface.templates.makehuman.neutral import CREDITS
from toonface.templates.makehuman.skeleton import build_skeleton, build_skin
from toonface.templates.makehuman.texture import build_texture_makehuman, drawn_faces
from toonface.templates.makehuman.units import transfer_units
from toonface.templates.response import measured_response
from toonface.types import CoarseFit, Eyeball, FaceModel, FaceObservation, FineFit, Hair, Pose, Skin

KINDS = ("bust", "head", "full")
# Eq. 6's expression prior: pulled to MediaPipe's scores with a 5 mm scale (at ICT's 2 mm towards
# zero, the face units explained identity: cheekPuff 0.8, jawForward 0.7 on the sample portrait)
LAMBDA_EXP = 5.0e-3 ** 2
EYES = (("right", "right_eye_opening", mpt.RIGHT_EYE, mpt.RIGHT_IRIS_CENTER, mpt.RIGHT_IRIS),
        ("left", "left_eye_opening", mpt.LEFT_EYE, mpt.LEFT_IRIS_CENTER, mpt.LEFT_IRIS))


class MakeHumanTemplate:
    """``--template makehuman[:KIND]``."""

    credit = CREDIT

    def __init__(self, model: FaceModel, kind: str = "bust"):
        self._model = model
        self.kind = kind

    @classmethod
    def load(cls, argument: str = "") -> "MakeHumanTemplate":
        kind = argument or "bust"
        if kind not in KINDS:
            raise TemplateError(f"makehuman:{argument}: unknown body kind (one of {', '.join(KINDS)})")
        return cls(makehuman_template(kind), kind)

    @property
    def model(self) -> FaceModel:
        return self._model

    def measured_response(self, note: NoteFn | None):
        """MediaPipe's response to the identity modes (measured once and cached) and warnings."""
        return measured_response(self._model, note, texture=self.build_texture_at)

    def fit_coarse(self, obs: FaceObservation, *, detector_response: bool = True,
                   note: NoteFn | None = None) -> CoarseResult:
        response, warnings = self.measured_response(note) if detector_response else (None, ())
        fit = fit_coarse_morphable(self._model, obs, response=response, expression_prior="detected",
                                   lambda_exp=LAMBDA_EXP)
        return CoarseResult(fit, warnings)

    def fit_fine(self, coarse: CoarseFit, targets2d: np.ndarray, eye_snapped: np.ndarray) -> FineFit:
        return fit_fine_head(self._model, coarse, targets2d, eye_snapped)

    def build_texture_at(self, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                         obs: FaceObservation, look: str = "photo") -> TextureResult:
        return TextureResult(build_texture_makehuman(self._model, pose, vertices, image, obs, look=look),
                             drawn_faces(self._model))

    def build_texture(self, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                      obs: FaceObservation, look: str = "cartoon") -> TextureResult:
        return self.build_texture_at(pose, vertices, image, obs, look=look)

    def mirror_map(self) -> np.ndarray:
        """The rest mesh's left-right map (fit/mirror.py)."""
        return mirror_vertex_map(self._model)

    def rig(self, vertices: np.ndarray, obs: FaceObservation, coarse: CoarseFit,
            keep_expression: bool) -> RigOutput:
        """The rest head: the coarse fit's expression removed (unless ``keep_expression``) from the
        fitted head and from the coarse one, then contacts.py's ``settle_contacts`` step (the
        fine residual made smooth in space where the lips and the lids' corners touch; with a kept
        expression only the corners, then lips.py's ``untangle_mouth`` step on the fitted mouth), and
        ``settle_crossings`` where the surface still passes through itself;
        the face units transferred onto it with the lids' and lips' contact in the solve
        (units.py, then their motion settled in space at the eyes' and the mouth's corners and
        where a common mix crosses, and the teeth and tongue sized to the head, teeth.py), and
        the visemes."""
        model = self._model
        removed: dict[str, float] = {}
        corrections: list[dict] = []
        rest = np.asarray(vertices, dtype=np.float64)
        base = np.asarray(coarse.vertices, dtype=np.float64)
        if not keep_expression:
            coeffs = coarse.expression_coefficients
            coeffs = coeffs if coeffs is not None else obs.blendshapes
            rest, removed = neutralise(model, rest, coeffs)
            base, _ = neutralise(model, base, coeffs)
        rest, settled = settle_contacts(model, base, rest, mouth=not keep_expression)
        if settled:
            corrections.append(settled)
        if keep_expression:
            weld = model.weld if model.weld is not None else np.arange(len(rest))
            rest, untangled = untangle_mouth(model, rest[weld])
            rest = rest[weld]
            if untangled:
                corrections.append(untangled)
        rest, crossed = settle_crossings(model, base, rest)
        if crossed:
            corrections.append(crossed)
        rigged = transfer_units(model, rest)
        corrections.extend(rigged.corrections)
        expressions = dict(rigged.expressions)
        expressions.update(viseme_shapes(expressions))
        return RigOutput(rigged.neutral, expressions, removed, tuple(corrections))

    def eyeballs(self, vertices: np.ndarray, pose: Pose, image: np.ndarray, obs: FaceObservation,
                 landmarks2d: np.ndarray) -> tuple[Eyeball, ...]:
        """Both eyeballs (right, left) behind the rims of hm08's eye cavities, textured from the
        detected irises (fit/eyes.py)."""
        lv = self._model.landmark_vertices
        out = []
        for side, opening, contour, centre, ring in EYES:
            width = float(np.linalg.norm(vertices[lv[contour[0]]] - vertices[lv[contour[8]]]))
            out.append(build_eyeball(side, vertices[self._model.parts[opening]], width, pose, image,
                                     obs.landmarks[centre, :2], obs.landmarks[ring, :2], landmarks2d[contour]))
        return tuple(out)

    def finish(self, rig: RigOutput, texture: TextureResult, coarse: CoarseFit, image: np.ndarray,
               obs: FaceObservation, landmarks2d: np.ndarray) -> AvatarParts:
        """The whole mesh, the eyeballs (turning with eyeLook* once rigged), and the Mixamo
        skeleton placed on the fitted rest body with its skin (skeleton.py)."""
        eyes = self.eyeballs(rig.neutral, coarse.pose, image, obs, landmarks2d)
        if rig.expressions:
            eyes = rig_eyeballs(eyes)
        skeleton = build_skeleton(fitted_hm08(self._model, rig.neutral))
        full = build_body(self.kind)
        skin_all = build_skin(full, skeleton)
        kept = self._model.parts["body_kept"]
        skin = Skin(joints=skin_all.joints[kept], weights=skin_all.weights[kept])
        return AvatarParts(rig.neutral, texture.faces, texture.texture, dict(rig.expressions), eyes,
                           skeleton=skeleton, skin=skin, credits=CREDITS)


    def hair(self, parts: AvatarParts, pose: Pose, image: np.ndarray, obs: FaceObservation) -> Hair | None:
        """The photo's hair as a shell over the finished head, skinned to ``Head`` (hair.py)."""
        return makehuman_hair(self._model, parts, pose, image, obs)


def fitted_hm08(model: FaceModel, vertices: np.ndarray) -> np.ndarray:
    """(19158, 3) metres: the whole hm08 mesh following a fitted ``vertices`` (n, 3) of
    ``model``: its own vertices where the mesh has them, and elsewhere (the joint cubes inside
    the head, the body below a bust's cut) the mean body moved by the displacement of the
    nearest mesh vertex, so joints placed on hm08 vertices follow the fit."""
    rest = hm08_to_metres(base_mesh().vertices)
    src = model.parts["source"]
    has = np.flatnonzero(src >= 0)
    disp = vertices[has] - model.vertices[has]
    out = rest.copy()
    missing = np.ones(len(rest), bool)
    missing[src[has]] = False
    _, nn = cKDTree(rest[src[has]]).query(rest[missing])
    out[missing] += disp[nn]
    out[src[has]] = vertices[has]
    return out
