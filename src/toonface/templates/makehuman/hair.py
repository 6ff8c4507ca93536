"""Hair on the MakeHuman template (issue 14): the photo's hair region (fit/hair.py) as a shell
over the fitted head (fit/hair_shell.py), skinned to the ``Head`` joint.

The head frame the shell needs, from the finished parts: the centre midway between the eyes'
joints in x/y and between the face and the back of the skull at that height in z; the skin is
the whole mesh (triangles within ``HEAD_REACH_M`` of the centre: not the bust's floor marker)
with every morph target of the rig (52 ARKit + 15 visemes), so the shell clears the forehead in
any expression; a fringe stops above the brows' landmark vertices; the back's hair reaches the
nose tip's height at least, and a region reaching below the chin is long hair; nothing hangs
lower than ``BELOW_NECK_M`` under the ``Neck`` joint (the shoulders).  Hair hanging below the
chin is skinned partly to ``Neck`` and ``Spine2`` (:func:`hanging_skin`), the rest rigidly to
``Head``."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from toonface.fit.hair import hair_region
from toonface.fit.hair_shell import HeadFrame, build_hair_shell
from toonface.geom.ramps import smoothstep
from toonface.landmarks import topology as mpt
from toonface.templates.base import AvatarParts
from toonface.types import FaceModel, FaceObservation, Hair, Pose, Skeleton, Skin

HEAD_REACH_M = 0.32       # skin triangles further than this from the head centre are not the head
BELOW_NECK_M = 0.02       # long hair ends this far under the Neck joint (the shoulders' top)
EYE_LEVEL_BAND_M = 0.015  # the skull's depth is measured on the skin this close to the eyes' height
BROW_MARGIN_M = 0.0       # the fringe keeps clear of the brows over their own width
HAIR_JOINT = "Head"


def head_frame(model: FaceModel, parts: AvatarParts) -> HeadFrame:
    """The :class:`HeadFrame` of a finished MakeHuman avatar (module docstring)."""
    v = np.asarray(parts.vertices, np.float64)
    f = np.asarray(parts.faces, np.int64)
    sk = parts.skeleton
    eyes = np.array([sk.positions[sk.index(n)] for n in ("LeftEye", "RightEye")])
    eye_y = float(eyes[:, 1].mean())
    band = np.abs(v[:, 1] - eye_y) < EYE_LEVEL_BAND_M
    z = v[band, 2]
    centre = np.array([float(eyes[:, 0].mean()), eye_y, 0.5 * float(z.min() + z.max())])
    near = np.linalg.norm(v - centre, axis=1) < HEAD_REACH_M
    faces = f[near[f].all(axis=1)]
    names = list(parts.expressions)
    shapes = np.stack([np.asarray(parts.expressions[n], np.float64) for n in names]) if names \
        else np.zeros((0,) + v.shape)
    lv = model.landmark_vertices
    brows = lv[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW])]
    return HeadFrame(centre=centre, skin=v, skin_faces=faces, shapes=shapes,
                     brow_top_y=float(v[brows, 1].max()),
                     brow_half_width=float(np.abs(v[brows, 0] - centre[0]).max()) + BROW_MARGIN_M,
                     ear_bottom_y=float(v[lv[mpt.NOSE_TIP], 1]), chin_y=float(v[lv[mpt.CHIN], 1]),
                     floor_y=float(sk.positions[sk.index("Neck"), 1]) - BELOW_NECK_M)


def hanging_skin(vertices: np.ndarray, skeleton: Skeleton, chin_y: float) -> Skin | None:
    """Skin weights for hair that hangs below the chin: ``Head`` above the chin, blending down to
    an even share of ``Neck`` and ``Spine2`` at the neck joint's height and below, so long hair's
    ends stay with the shoulders when the head turns (rigid to ``Head`` they would pass through
    them); None when no vertex hangs below the chin (short hair: rigid to ``Head``)."""
    y = np.asarray(vertices, np.float64)[:, 1]
    if y.min() >= chin_y:
        return None
    names = list(skeleton.names)
    neck_y = float(skeleton.positions[names.index("Neck"), 1])
    head = smoothstep((y - neck_y) / max(chin_y - neck_y, 1e-6))
    joints = np.tile([names.index(HAIR_JOINT), names.index("Neck"), names.index("Spine2"), 0], (len(y), 1))
    weights = np.column_stack([head, 0.5 * (1.0 - head), 0.5 * (1.0 - head), np.zeros_like(head)])
    return Skin(joints=joints.astype(np.int64), weights=weights)


def makehuman_hair(model: FaceModel, parts: AvatarParts, pose: Pose, image: np.ndarray,
                   obs: FaceObservation) -> Hair | None:
    """The hair mesh for a finished MakeHuman avatar, or None when the photo shows no hair."""
    region = hair_region(image, obs)
    if region is None or parts.skeleton is None:
        return None
    frame = head_frame(model, parts)
    hair = build_hair_shell(frame, pose, region, joint=HAIR_JOINT)
    if hair is None:
        return None
    return replace(hair, skin=hanging_skin(hair.vertices, parts.skeleton, frame.chin_y))
