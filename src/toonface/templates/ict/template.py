"""The ICT-FaceKit template (``--template ict:PATH``): a full head with eyes, teeth and ICT's
own sculpted shapes, fitted as a morphable model on MediaPipe's measured response."""
from __future__ import annotations

import numpy as np

from toonface.fit.coarse_morphable import fit_coarse_morphable
from toonface.fit.fine_head import fit_fine_head
from toonface.fit.mirror import mirror_vertex_map
from toonface.templates.base import AvatarParts, CoarseResult, NoteFn, RigOutput, TextureResult
from toonface.templates.ict.hair import ict_hair
from toonface.templates.ict.mesh import load_ict_template
from toonface.templates.ict.rig import rig_ict
from toonface.templates.ict.texture import build_texture_ict, drawn_faces
from toonface.templates.response import measured_response
from toonface.types import CoarseFit, FaceModel, FaceObservation, FineFit, Hair, Pose


class IctTemplate:
    """``--template ict:PATH`` (PATH: the user's ICT-FaceKit checkout)."""

    def __init__(self, model: FaceModel):
        self._model = model

    @classmethod
    def load(cls, argument: str) -> "IctTemplate":
        return cls(load_ict_template(argument))

    @property
    def model(self) -> FaceModel:
        return self._model

    def measured_response(self, note: NoteFn | None):
        """MediaPipe's response to the identity modes (measured once and cached) and warnings."""
        return measured_response(self._model, note)

    def fit_coarse(self, obs: FaceObservation, *, detector_response: bool = True,
                   note: NoteFn | None = None) -> CoarseResult:
        response, warnings = self.measured_response(note) if detector_response else (None, ())
        return CoarseResult(fit_coarse_morphable(self._model, obs, response=response), warnings)

    def fit_fine(self, coarse: CoarseFit, targets2d: np.ndarray, eye_snapped: np.ndarray) -> FineFit:
        return fit_fine_head(self._model, coarse, targets2d, eye_snapped)

    def build_texture(self, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                      obs: FaceObservation, look: str = "cartoon") -> TextureResult:
        return TextureResult(build_texture_ict(self._model, pose, vertices, image, obs, look=look),
                             drawn_faces(self._model))

    def mirror_map(self) -> np.ndarray:
        """The rest mesh's left-right map (fit/mirror.py), the eyeballs and lashes kept: both
        eyeballs share one painted cell (mirrored, the catchlight would flip), and the lashes'
        overlapping strands have no one-to-one mirror (their colour is flat anyway)."""
        keep = ("eyeball_left", "eyeball_right", "eyelashes_left", "eyelashes_right")
        ids = [self._model.parts[p] for p in keep if p in self._model.parts]
        return mirror_vertex_map(self._model, np.concatenate(ids) if ids else None)

    def rig(self, vertices: np.ndarray, obs: FaceObservation, coarse: CoarseFit,
            keep_expression: bool) -> RigOutput:
        rigged = rig_ict(self._model, vertices, obs.blendshapes, keep_expression=keep_expression,
                         expression_coefficients=coarse.expression_coefficients)
        return RigOutput(rigged.neutral, rigged.expressions, rigged.removed)

    def finish(self, rig: RigOutput, texture: TextureResult, coarse: CoarseFit, image: np.ndarray,
               obs: FaceObservation, landmarks2d: np.ndarray) -> AvatarParts:
        """ICT's eyeballs, teeth and tongue are part of its head mesh: nothing to add."""
        return AvatarParts(rig.neutral, texture.faces, texture.texture, dict(rig.expressions), ())

    def hair(self, parts: AvatarParts, pose: Pose, image: np.ndarray, obs: FaceObservation) -> Hair | None:
        """The photo's hair as a shell over the finished head (hair.py), over the painted scalp."""
        return ict_hair(self._model, parts, pose, image, obs)
