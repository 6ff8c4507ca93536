"""The one interface every template sits behind (docs/ARCHITECTURE.md, "Templates").

A template is a head model plus the stages that depend on it: its coarse fit (paper 3.1), fine
fit (3.2.2), texture (3.2.3), rig (3.3) and the parts that finish the avatar (eyeballs, tongue).
The pipeline calls these in order and never asks which template it holds; adding a template is
adding a subpackage with one class that satisfies :class:`Template` and one line in
:mod:`toonface.templates.registry`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol, runtime_checkable

import numpy as np

from toonface.types import (
    CoarseFit,
    Eyeball,
    FaceModel,
    FaceObservation,
    FineFit,
    Hair,
    Pose,
    Skeleton,
    Skin,
    Texture,
)

# progress(text) for long one-off work inside a stage (measuring a detector response, ...)
NoteFn = Callable[[str], None]


@dataclass(frozen=True)
class CoarseResult:
    """A template's coarse stage: the fit and any warnings for the report."""

    fit: CoarseFit
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class TextureResult:
    """A template's texture stage: the texture and the triangles to draw (a template may hide
    helper geometry, ICT's occlusion shells for instance)."""

    texture: Texture
    faces: np.ndarray


@dataclass(frozen=True)
class RigOutput:
    """A template's rig stage.

    neutral : (n, 3) the rest face (the input's expression removed unless kept).
    expressions : ARKit name -> (n, 3) displacement (the 52 in ARKit order; empty when not rigged).
    removed : the expression weights taken out of the input.
    corrections : the named correction steps that ran after the solve, each a plain dict
        (``{"step": name, ...what it changed}``), for report.json.
    """

    neutral: np.ndarray
    expressions: Mapping[str, np.ndarray]
    removed: Mapping[str, float]
    corrections: tuple[dict, ...] = ()


@dataclass(frozen=True)
class AvatarParts:
    """What the last stage hands the Avatar: the final mesh (parts appended), its texture, the
    morph targets on it and the separate eyeball meshes."""

    vertices: np.ndarray
    faces: np.ndarray
    texture: Texture
    expressions: Mapping[str, np.ndarray]
    eyeballs: tuple[Eyeball, ...] = field(default_factory=tuple)
    skeleton: Skeleton | None = None      # full-avatar templates: the joints and the mesh's skin
    skin: Skin | None = None
    credits: tuple[str, ...] = ()         # the data's authors and licences (glb asset.copyright)


@runtime_checkable
class Template(Protocol):
    """A head model and the stages that depend on it."""

    @property
    def model(self) -> FaceModel:
        """The template's FaceModel (topology, rest shape, correspondences)."""

    def fit_coarse(self, obs: FaceObservation, *, detector_response: bool = True,
                   note: NoteFn | None = None) -> CoarseResult:
        """Paper 3.1: pose and shape from the detected landmarks."""

    def fit_fine(self, coarse: CoarseFit, targets2d: np.ndarray, eye_snapped: np.ndarray) -> FineFit:
        """Paper 3.2.2: the coarse shape deformed onto the (478, 2) pixel targets."""

    def build_texture(self, pose: Pose, vertices: np.ndarray, image: np.ndarray,
                      obs: FaceObservation, look: str = "cartoon") -> TextureResult:
        """Paper 3.2.3: the texture seen through ``pose`` in ``image``; ``look`` "cartoon"
        colours the unseen skin flat from the image's skin, "photo" as the paper does."""

    def mirror_map(self) -> np.ndarray:
        """(n,) int: each vertex's left-right mirror on the rest mesh (itself for parts whose
        texture is not mirrored), for the texture stage's hidden-half step (fit/mirror.py)."""

    def rig(self, vertices: np.ndarray, obs: FaceObservation, coarse: CoarseFit,
            keep_expression: bool) -> RigOutput:
        """Paper 3.3: the expression shapes on this face and its rest pose."""

    def finish(self, rig: RigOutput, texture: TextureResult, coarse: CoarseFit, image: np.ndarray,
               obs: FaceObservation, landmarks2d: np.ndarray) -> AvatarParts:
        """Paper 4.3: the parts that complete the avatar (eyeballs, tongue) on the rest face."""

    def hair(self, parts: AvatarParts, pose: Pose, image: np.ndarray, obs: FaceObservation) -> Hair | None:
        """Issue 14: a hair mesh over the finished head for the hair ``image`` shows, or None
        (no hair in the photo, or a template without a scalp: the face mask)."""
