"""Coarse reconstruction (paper Sec. 3.1, Eq. 1-8): rigid pose plus the template's shape fitted
to the detected landmarks.

The paper fits a morphable model ``S = S_mean + A_id alpha + A_exp beta`` (Eq. 1-3) under a
scaled orthographic camera (Eq. 4) to 2D landmarks (Eq. 5) with a Tikhonov prior (Eq. 6),
alternating pose and coefficients (Eq. 7-8).  The built-in template has no identity basis, so its
"shape coefficients" are a per-vertex displacement field regularised by the template's own
Laplacian: the landmark vertices are pulled to the detected 3D landmarks and the rest follows
smoothly.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from toonface.geom.align import estimate_similarity_weighted
from toonface.geom.laplacian import LaplacianSystem, laplacian_system, uniform_laplacian
from toonface.types import CoarseFit, FaceModel, FaceObservation, Pose

COARSE_LANDMARK_WEIGHT = 1.0
COARSE_DEPTH_WEIGHT = 0.3      # MediaPipe's relative depth is noisier than its image positions


def image_to_camera(points: np.ndarray) -> np.ndarray:
    """Image frame (x right, y down, z away) to camera frame (x right, y up, z towards viewer)."""
    return points * np.array([1.0, -1.0, -1.0])


def camera_to_image(points: np.ndarray) -> np.ndarray:
    """Inverse of :func:`image_to_camera` (the same flip)."""
    return points * np.array([1.0, -1.0, -1.0])


def project_orthographic(pose: Pose, model_points: np.ndarray) -> np.ndarray:
    """Paper Eq. 4: ``p = s * Pi * R * v + t`` with ``Pi`` dropping z; returns (k, 2) image pixels."""
    cam = pose.to_camera(model_points)
    return np.column_stack([cam[:, 0], -cam[:, 1]])


def fit_pose(model: FaceModel, obs: FaceObservation, vertices: np.ndarray | None = None) -> Pose:
    """Rigid pose from MediaPipe's expression-stable landmarks (its own Procrustes set)."""
    verts = model.vertices if vertices is None else vertices
    ids = model.pose_landmarks if model.pose_landmarks is not None else np.flatnonzero(model.landmark_vertices >= 0)
    w = model.pose_weights if model.pose_weights is not None else None
    cam = image_to_camera(obs.landmarks[ids])
    return estimate_similarity_weighted(verts[model.landmark_vertices[ids]], cam, w)


@lru_cache(maxsize=8)
def _shape_system(model_key: int, n: int, faces_bytes: bytes, anchors_bytes: bytes, weight: float) -> LaplacianSystem:
    faces = np.frombuffer(faces_bytes, dtype=np.int64).reshape(-1, 3)
    anchors = np.frombuffer(anchors_bytes, dtype=np.int64)
    return laplacian_system(uniform_laplacian(n, faces), anchors, weight)


def shape_system(model: FaceModel, weight: float) -> LaplacianSystem:
    """The factored Laplacian system of a template with its landmark vertices as anchors (cached)."""
    anchors = model.landmark_vertices[model.landmark_vertices >= 0]
    return _shape_system(id(model.faces), len(model.vertices), model.faces.astype(np.int64).tobytes(),
                         anchors.astype(np.int64).tobytes(), float(weight))


def fit_shape_regularised(model: FaceModel, pose: Pose, obs: FaceObservation,
                          weight: float = COARSE_LANDMARK_WEIGHT) -> np.ndarray:
    """Paper Eq. 5-6 for a template without a basis: minimise
    ``||L (V - V0)||^2 + sum_i w_c^2 (v_ic - q_ic)^2`` over the landmark vertices ``i`` and the
    camera axes ``c``, in the camera frame (the posed template), where ``q_i`` are the detected
    3D landmarks; depth gets the smaller weight ``COARSE_DEPTH_WEIGHT * w`` (MediaPipe's depth
    is relative and noisy, and trusting it folds thin parts such as the nostrils).
    (n, 3) model-frame result."""
    ids = np.flatnonzero(model.landmark_vertices >= 0)
    targets = image_to_camera(obs.landmarks[ids])
    rest = pose.to_camera(model.vertices)
    flat = shape_system(model, weight)
    deep = shape_system(model, weight * COARSE_DEPTH_WEIGHT)
    xy = flat.solve(flat.laplacian @ rest[:, :2], targets[:, :2])
    z = deep.solve(deep.laplacian @ rest[:, 2:], targets[:, 2:])
    return pose.to_model(np.column_stack([xy, z]))


def fit_coarse(model: FaceModel, obs: FaceObservation, iterations: int = 2) -> CoarseFit:
    """Alternate pose and shape (paper Eq. 7-8), starting from the template's rest shape."""
    vertices = model.vertices
    pose = fit_pose(model, obs)
    for _ in range(iterations):
        vertices = fit_shape_regularised(model, pose, obs)
        pose = fit_pose(model, obs, vertices)
    ids = np.flatnonzero(model.landmark_vertices >= 0)
    proj = project_orthographic(pose, vertices[model.landmark_vertices[ids]])
    residual = float(np.sqrt(np.mean(np.sum((proj - obs.landmarks[ids, :2]) ** 2, axis=1))))
    return CoarseFit(pose, vertices, dict(obs.blendshapes), residual)
