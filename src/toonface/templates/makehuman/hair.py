"""Hair on the MakeHuman template (issue 14): the photo's hair region (fit/hair.py) as a shell
over the fitted head (fit/hair_shell.py), skinned rigidly to the ``Head`` joint.

The head frame the shell needs, from the finished parts: the centre midway between the eyes'
joints in x/y and between the face and the back of the skull at that height in z; the skin is
the whole mesh (triangles within ``HEAD_REACH_M`` of the centre: not the bust's floor marker)
with every morph target of the rig (52 ARKit + 15 visemes), so the shell clears the forehead in
any expression; a fringe stops above the brows' landmark vertices; the back's hair reaches the
nose tip's height at least, and a region reaching below the chin is long hair; nothing hangs
lower than ``BELOW_NECK_M`` under the ``Neck`` joint (the shoulders)."""
from __future__ import annotations

import numpy as np

from toonface.fit.hair import hair_region
from toonface.fit.hair_shell import HeadFrame, build_hair_shell
from toonface.landmarks import topology as mpt
from toonface.templates.base import AvatarParts
from toonface.types import FaceModel, FaceObservation, Hair, Pose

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


def makehuman_hair(model: FaceModel, parts: AvatarParts, pose: Pose, image: np.ndarray,
                   obs: FaceObservation) -> Hair | None:
    """The hair mesh for a finished MakeHuman avatar, or None when the photo shows no hair."""
    region = hair_region(image, obs)
    if region is None or parts.skeleton is None:
        return None
    return build_hair_shell(head_frame(model, parts), pose, region, joint=HAIR_JOINT)
