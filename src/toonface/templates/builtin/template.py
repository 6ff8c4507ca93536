"""The built-in template: MediaPipe's canonical face mesh (the paper's face-only model), with
authored ARKit shapes, separate eyeballs and a tongue."""
from __future__ import annotations

import numpy as np

from toonface.fit.coarse import fit_coarse
from toonface.fit.eyes import build_eyeballs
from toonface.fit.fine import fit_fine
from toonface.fit.mirror import mirror_vertex_map
from toonface.fit.texture import build_texture
from toonface.templates.base import AvatarParts, CoarseResult, NoteFn, RigOutput, TextureResult
from toonface.templates.builtin.mesh import builtin_template
from toonface.templates.builtin.rig import rig_eyeballs, rig_face
from toonface.templates.builtin.tongue import append_tongue, build_tongue, paint_tongue
from toonface.types import CoarseFit, FaceModel, FaceObservation, FineFit, Hair, Pose, Texture


class BuiltinTemplate:
    """``--template builtin``."""

    def __init__(self, model: FaceModel):
        self._model = model

    @classmethod
    def load(cls, argument: str = "") -> "BuiltinTemplate":
        return cls(builtin_template())

    @property
    def model(self) -> FaceModel:
        return self._model

    def fit_coarse(self, obs: FaceObservation, *, detector_response: bool = True,
                   note: NoteFn | None = None) -> CoarseResult:
        return CoarseResult(fit_coarse(self._model, obs))

    def fit_fine(self, coarse: CoarseFit, targets2d: np.ndarray, eye_snapped: np.ndarray) -> FineFit:
        return fit_fine(self._model, coarse, targets2d, eye_snapped)

    def build_texture(self, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                      obs: FaceObservation, look: str = "cartoon") -> TextureResult:
        return TextureResult(build_texture(self._model, pose, vertices, image, obs, look=look), self._model.faces)

    def mirror_map(self) -> np.ndarray:
        """The rest mesh's left-right map (fit/mirror.py)."""
        return mirror_vertex_map(self._model)

    def rig(self, vertices: np.ndarray, obs: FaceObservation, coarse: CoarseFit,
            keep_expression: bool) -> RigOutput:
        rigged = rig_face(self._model, vertices, obs.blendshapes, keep_expression=keep_expression)
        return RigOutput(rigged.neutral, rigged.expressions, rigged.removed,
                         rigged.corrections)

    def finish(self, rig: RigOutput, texture: TextureResult, coarse: CoarseFit, image: np.ndarray,
               obs: FaceObservation, landmarks2d: np.ndarray) -> AvatarParts:
        """Eyeballs behind the fitted openings; once rigged, their gaze shapes and the tongue."""
        eyeballs = build_eyeballs(self._model, rig.neutral, coarse.pose, image, obs, landmarks2d)
        if not rig.expressions:
            return AvatarParts(rig.neutral, texture.faces, texture.texture, {}, eyeballs)
        tex_image = texture.texture.image.copy()
        tongue_uv = paint_tongue(tex_image)
        tongue = build_tongue(self._model, rig.neutral, rig.expressions)
        vertices, faces, uv, expressions = append_tongue(rig.neutral, texture.faces, texture.texture.uv,
                                                         dict(rig.expressions), tongue, tongue_uv)
        return AvatarParts(vertices, faces, Texture(uv=uv, image=tex_image), expressions, rig_eyeballs(eyeballs))

    def hair(self, parts: AvatarParts, pose: Pose, image: np.ndarray, obs: FaceObservation) -> Hair | None:
        """No hair mesh: a face mask has no scalp."""
        return None
