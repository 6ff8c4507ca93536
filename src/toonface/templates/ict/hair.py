"""Hair on the ICT head (issue 14): the photo's hair region (fit/hair.py) as a shell over the
fitted head (fit/hair_shell.py), the same code as the MakeHuman template's.  ICT has no skeleton:
the hair is a plain mesh on the head (no joint), over its painted scalp.

The head frame: the centre midway between the eyeballs in x/y and between the face and the back
of the skull at that height in z; the skin is ICT's outer surface (``face`` and ``head_neck``)
with every expression shape of the rig; a fringe stops above the brows' landmark vertices; the
back's hair reaches the nose tip's height at least, and a region reaching below the chin is long
hair; nothing hangs lower than ``ABOVE_NECK_CUT_M`` over
the neck's cut."""
from __future__ import annotations

import numpy as np

from toonface.fit.hair import hair_region
from toonface.fit.hair_shell import HeadFrame, build_hair_shell
from toonface.landmarks import topology as mpt
from toonface.templates.base import AvatarParts
from toonface.types import FaceModel, FaceObservation, Hair, Pose

EYE_LEVEL_BAND_M = 0.015   # the skull's depth is measured on the skin this close to the eyes' height
ABOVE_NECK_CUT_M = 0.03    # long hair ends this far above the lowest point of the neck
SKIN_PARTS = ("face", "head_neck")


def head_frame(model: FaceModel, parts: AvatarParts) -> HeadFrame:
    """The :class:`HeadFrame` of a finished ICT avatar (module docstring)."""
    v = np.asarray(parts.vertices, np.float64)
    f = np.asarray(parts.faces, np.int64)
    skin = np.zeros(len(v), bool)
    for name in SKIN_PARTS:
        skin[model.parts[name]] = True
    eyes = np.array([v[model.parts[n]].mean(axis=0) for n in ("eyeball_left", "eyeball_right")])
    eye_y = float(eyes[:, 1].mean())
    band = skin & (np.abs(v[:, 1] - eye_y) < EYE_LEVEL_BAND_M)
    z = v[band, 2]
    centre = np.array([float(eyes[:, 0].mean()), eye_y, 0.5 * float(z.min() + z.max())])
    names = list(parts.expressions)
    shapes = np.stack([np.asarray(parts.expressions[n], np.float64) for n in names]) if names \
        else np.zeros((0,) + v.shape)
    lv = model.landmark_vertices
    brows = lv[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW])]
    return HeadFrame(centre=centre, skin=v, skin_faces=f[skin[f].all(axis=1)], shapes=shapes,
                     brow_top_y=float(v[brows, 1].max()),
                     brow_half_width=float(np.abs(v[brows, 0] - centre[0]).max()),
                     ear_bottom_y=float(v[lv[mpt.NOSE_TIP], 1]), chin_y=float(v[lv[mpt.CHIN], 1]),
                     floor_y=float(v[skin, 1].min()) + ABOVE_NECK_CUT_M)


def ict_hair(model: FaceModel, parts: AvatarParts, pose: Pose, image: np.ndarray,
             obs: FaceObservation) -> Hair | None:
    """The hair mesh for a finished ICT avatar, or None when the photo shows no hair."""
    region = hair_region(image, obs)
    if region is None:
        return None
    return build_hair_shell(head_frame(model, parts), pose, region, joint=None)
