"""The tongue of the built-in head: a soft ellipsoid lying in the mouth cavity, appended to the
face mesh after rigging (so export, rendering and posing need nothing new).

It rests behind the lower lip, follows whatever the lower lip does in every shape (the jaw
carries it), and in tongueOut slides forward past the lips and stretches at the tip.
Sizes are fractions of the mouth width.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import mediapipe_topology as mpt
from .eyes import uv_sphere
from .types import FaceModel

TONGUE_RGB = (196, 92, 100)
RADII = (0.27, 0.08, 0.26)          # half width, half thickness, half length (x mouth width)
REST_OFFSET = (0.0, -0.10, -0.42)   # centre below and behind the inner-lip centre
OUT_LENGTH = 0.60                   # tongueOut: how far the tip moves forward
FOLLOW_LOWER_LIP = 0.8              # share of the lower lip's motion the tongue takes


@dataclass(frozen=True)
class Tongue:
    """vertices (m, 3) model frame, faces (g, 3) local indices, and each shape's (m, 3)
    displacement by ARKit name."""

    vertices: np.ndarray
    faces: np.ndarray
    expressions: dict[str, np.ndarray]


def _lower_inner_lip(model: FaceModel) -> np.ndarray:
    from .expressions_builtin import loop_arc

    return loop_arc(model.parts["mouth_opening"], 78, 308, 14)


def build_tongue(model: FaceModel, rest: np.ndarray, expressions: dict[str, np.ndarray]) -> Tongue:
    """The tongue for a rest face (n, 3) and its (n, 3) expression displacements."""
    lips = rest[mpt.INNER_LIPS]
    width = float(np.ptp(lips[:, 0]))
    centre = lips.mean(axis=0) + np.asarray(REST_OFFSET) * width
    unit, faces, _, _ = uv_sphere(rings=10, segments=16)
    # the sphere's pole axis is +z: the tip points forward
    verts = centre + unit * np.asarray(RADII) * width
    lower = _lower_inner_lip(model)
    t = (unit[:, 2] + 1) / 2                                     # 0 at the root, 1 at the tip
    shapes = {}
    for name, disp in expressions.items():
        follow = FOLLOW_LOWER_LIP * disp[lower].mean(axis=0)
        d = np.tile(follow, (len(verts), 1))
        if name == "tongueOut":
            d = d + np.column_stack([np.zeros(len(verts)), -0.05 * width * t,
                                     OUT_LENGTH * width * (0.35 + 0.65 * t)])
        shapes[name] = d
    return Tongue(verts, faces, shapes)


def append_tongue(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, expressions: dict[str, np.ndarray],
                  tongue: Tongue, tongue_uv: np.ndarray):
    """The face mesh with the tongue appended as a separate piece: vertices, faces, uv and
    expressions, all extended (the tongue's uv all point at its colour patch)."""
    n = len(vertices)
    out_v = np.vstack([vertices, tongue.vertices])
    out_f = np.vstack([faces, tongue.faces + n])
    out_uv = np.vstack([uv, np.tile(tongue_uv, (len(tongue.vertices), 1))])
    out_e = {k: np.vstack([d, tongue.expressions.get(k, np.zeros_like(tongue.vertices))]) for k, d in expressions.items()}
    return out_v, out_f, out_uv, out_e


def paint_tongue(tex: np.ndarray, patch: int = 16) -> np.ndarray:
    """Paint the tongue colour into the texture's bottom-right corner; returns its (2,) uv."""
    h, w = tex.shape[:2]
    tex[h - patch:, w - patch:] = TONGUE_RGB
    return np.array([(w - patch / 2) / w, (h - patch / 2) / h])
