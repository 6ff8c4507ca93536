"""Plain data passed between the pipeline stages.

Every stage is a function from these frozen dataclasses to others, so each stage can be
tested, timed and swapped on its own.  Arrays are numpy; shapes use the shorthand
``(n, 3) float``.

Coordinate frames
-----------------
image
    ``x`` to the right and ``y`` down, in pixels of the (possibly downscaled) working image;
    ``z`` is MediaPipe's relative depth multiplied by the image width (same unit as ``x``),
    smaller = closer to the camera.
camera
    ``(x, -y, -z)`` of the image frame: right-handed, ``y`` up, ``+z`` towards the viewer.
    Scaled orthographic projection (paper Eq. 4) maps camera to image by dropping ``z`` and
    flipping ``y``.
model
    The template's own frame, glTF convention: metres, ``+y`` up, the face looks along ``+z``,
    the subject's left is ``+x``.  ``camera = scale * R @ model + t``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np


@dataclass(frozen=True)
class LoadedImage:
    """An RGB image ready for the pipeline.

    pixels : (h, w, 3) uint8, EXIF orientation applied, converted to sRGB RGB.
    source : the path or a description ("<bytes>", "<array>").
    original_size : (w, h) of the decoded file before any downscaling.
    scale : working size / original size (1.0 when not downscaled).
    warnings : human readable notes (downscaled, converted from CMYK, ...).
    """

    pixels: np.ndarray
    source: str
    original_size: tuple[int, int]
    scale: float = 1.0
    warnings: tuple[str, ...] = ()

    @property
    def size(self) -> tuple[int, int]:
        """(w, h) of the working image."""
        return int(self.pixels.shape[1]), int(self.pixels.shape[0])


def landmarks_bbox(landmarks: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of (k, 2|3) image landmarks, in pixels."""
    p = np.asarray(landmarks)[:, :2]
    return (float(p[:, 0].min()), float(p[:, 1].min()), float(p[:, 0].max()), float(p[:, 1].max()))


@dataclass(frozen=True)
class FaceObservation:
    """What the detector saw of one face.

    landmarks : (478, 3) float, image frame (pixels; z = relative depth * width).
    blendshapes : ARKit name -> score in [0, 1] (MediaPipe's 52 including ``_neutral``).
    transform : (4, 4) float, MediaPipe's facial transformation matrix (canonical face ->
        its metric camera space, centimetres).
    image_size : (w, h) of the image the landmarks refer to.
    face_index : which of the detected faces this is (sorted largest first).
    num_faces : how many faces the detector found.
    person_mask : (h, w) float32 in [0, 1] from the selfie segmenter, or None.
    hair_mask : (h, w) bool, the hair region the stylizer drew (the cartoon's), or None: then the
        hair stage segments the image itself (fit/hair.py).
    """

    landmarks: np.ndarray
    blendshapes: Mapping[str, float]
    transform: np.ndarray
    image_size: tuple[int, int]
    face_index: int = 0
    num_faces: int = 1
    person_mask: np.ndarray | None = None
    hair_mask: np.ndarray | None = None

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the landmarks, in pixels."""
        return landmarks_bbox(self.landmarks)


@dataclass(frozen=True)
class SurfacePoints:
    """Points on a triangle mesh as a face index plus barycentric weights.

    faces : (k,) int, triangle index of each point.
    bary : (k, 3) float, barycentric weights (rows sum to 1).
    """

    faces: np.ndarray
    bary: np.ndarray

    def evaluate(self, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """(k, d) positions of the points on a mesh with the same topology."""
        corners = vertices[triangles[self.faces]]  # (k, 3, d)
        return np.einsum("kj,kjd->kd", self.bary, corners)


@dataclass(frozen=True)
class FaceModel:
    """A template head: topology, rest shape and its correspondences.

    vertices : (n, 3) float, model frame (metres).
    faces : (f, 3) int triangles, counter-clockwise seen from outside.
    uv : (n, 2) float, the template's own texture coordinates in [0, 1].
    landmark_vertices : (478,) int, vertex index of each MediaPipe landmark, -1 where the
        landmark is not a mesh vertex (the 10 iris points of the built-in template).
    landmarks68 : the iBUG-68 points on the surface.
    parts : named vertex index groups ("face_oval", "left_eye_opening", ...), ordered loops
        where the name says opening/oval/lips.
    expressions : ARKit name -> (n, 3) float displacement (empty until rigged).
    identity_basis : (k, n, 3) float or None.
    pose_landmarks : (m,) int MediaPipe landmark ids that are stable under expression, used to
        estimate the rigid pose; pose_weights : (m,) float their weights.
    weld : (n,) int or None.  Templates whose UV seams split vertices (ICT-FaceKit): the
        representative vertex of each vertex's position, with ``vertices[weld] == vertices``;
        ``weld[faces]`` is the seamless topology (build Laplacians on it, then copy
        ``V[weld]``).  None when no vertex is split.
    landmarks478 : MediaPipe's landmarks as surface points (a dense correspondence), or None
        where ``landmark_vertices`` is exact (the built-in template).
    ict_expressions : ICT-FaceKit's own shape names (``_L``/``_R`` halves) -> (n, 3) float
        displacement; empty for other templates.
    version : a string naming the source and its checksum, for reports.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    landmark_vertices: np.ndarray
    landmarks68: SurfacePoints
    parts: Mapping[str, np.ndarray]
    expressions: Mapping[str, np.ndarray] = field(default_factory=dict)
    identity_basis: np.ndarray | None = None
    pose_landmarks: np.ndarray | None = None
    pose_weights: np.ndarray | None = None
    version: str = ""
    # --- added for the ICT-FaceKit template (optional, defaults keep the built-in unchanged) ---
    weld: np.ndarray | None = None
    landmarks478: SurfacePoints | None = None
    ict_expressions: Mapping[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Pose:
    """Similarity from model to camera frame: ``camera = scale * rotation @ model + translation``."""

    rotation: np.ndarray
    scale: float
    translation: np.ndarray

    def to_camera(self, model_points: np.ndarray) -> np.ndarray:
        return self.scale * model_points @ self.rotation.T + self.translation

    def to_model(self, camera_points: np.ndarray) -> np.ndarray:
        return ((camera_points - self.translation) @ self.rotation) / self.scale


@dataclass(frozen=True)
class CoarseFit:
    """Result of the coarse stage (paper 3.1).

    pose : model -> camera similarity.
    vertices : (n, 3) float, the fitted shape in the model frame (metres).
    expression : the detected expression scores, kept so the rig can neutralise the face.
    residual_px : RMS 2D distance of the landmark vertices to the detections, pixels.
    identity_coefficients : (k,) float, morphable fits: the identity PCA coefficients (~N(0, 1)).
    expression_coefficients : morphable fits: ARKit name -> fitted weight of the model's shape.
    """

    pose: Pose
    vertices: np.ndarray
    expression: Mapping[str, float]
    residual_px: float
    # --- morphable-model fits only (coarse_morphable.py); None for the built-in template ---
    identity_coefficients: np.ndarray | None = None
    expression_coefficients: Mapping[str, float] | None = None


@dataclass(frozen=True)
class FineFit:
    """Result of the fine stage (paper 3.2).

    vertices : (n, 3) float, refined shape in the model frame.
    targets2d : (478, 2) float, the 2D landmark targets used (after eye refinement), pixels.
    eye_snapped : (k,) int, MediaPipe landmark ids that eye refinement moved.
    residual_px : RMS 2D distance of the anchored vertices to their targets, pixels.
    """

    vertices: np.ndarray
    targets2d: np.ndarray
    eye_snapped: np.ndarray
    residual_px: float


@dataclass(frozen=True)
class Eyeball:
    """One eyeball mesh, model frame.

    side : "left" or "right" (the subject's).
    center : (3,) float; radius : float (metres).
    vertices (m, 3), faces (g, 3), uv (m, 2); texture (h, w, 3) uint8.
    expressions : ARKit name -> (m, 3) displacement (the eyeLook* turns), empty until rigged.
    """

    side: str
    center: np.ndarray
    radius: float
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    expressions: Mapping[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Hair:
    """A hair mesh over the scalp, model frame (issue 14).

    vertices (m, 3), faces (g, 3), uv (m, 2) into ``texture`` (h, w, 3) uint8 (the hair colour
    with a soft shading); colour : (3,) float, the photo's hair colour (RGB).
    joint : the skeleton joint the mesh hangs from (``"Head"``), or None (no skeleton).
    skin : per-vertex :class:`Skin` weights into the skeleton (long hair's ends follow the neck
        and chest, not only the head), or None: skinned rigidly to ``joint``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    colour: np.ndarray
    joint: str | None = None
    skin: "Skin | None" = None


@dataclass(frozen=True)
class Texture:
    """Face texture: per-vertex coordinates into an image.

    uv : (n, 2) float in [0, 1], glTF convention (origin at the image's top-left).
    image : (h, w, 3) uint8.
    """

    uv: np.ndarray
    image: np.ndarray


@dataclass(frozen=True)
class Skeleton:
    """A joint hierarchy at rest, model frame (metres, +y up, looking along +z).

    names : joint names, parents before children (Ready Player Me / Mixamo names without a
        prefix: Hips, Spine, ..., Head, LeftEye, RightEye, LeftArm, ...).
    parents : (j,) int, index of each joint's parent, -1 for the root.
    positions : (j, 3) float, each joint's rest position (world, model frame).
    rotations : (j, 3, 3) float, each joint's rest orientation (world; columns are the joint's
        local x, y, z axes), the bone rest frames an animation's rotations are relative to.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    positions: np.ndarray
    rotations: np.ndarray

    def index(self, name: str) -> int:
        return self.names.index(name)


@dataclass(frozen=True)
class Skin:
    """Linear-blend skinning of a mesh to a :class:`Skeleton`.

    joints : (n, 4) int, the joints influencing each vertex (index into Skeleton.names).
    weights : (n, 4) float, their weights (rows sum to 1; unused slots 0).
    """

    joints: np.ndarray
    weights: np.ndarray
