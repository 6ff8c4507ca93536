"""A neutral MakeHuman avatar (no photo): MakeHuman's mean body in a plain outfit (the fitted
avatars' base colours), the 52 ARKit face units (as the fitted avatars get them, units.py) and the 15 visemes as morph targets, eyeballs, and the Mixamo
skeleton with its skin, as the :class:`~toonface.templates.base.AvatarParts` a template's
``finish`` returns.  For tests (``toonface.pipeline.neutral_avatar`` wraps it in an Avatar; the
layers keep templates below avatar.py) and as pieces the photo fit reuses (it swaps in its own
vertices and texture)."""
from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from toonface.fit.eyes import latlong_directions, paint_eye
from toonface.fit.visemes import viseme_shapes
from toonface.templates.base import AvatarParts
from toonface.templates.builtin.rig import gaze_shapes
from toonface.templates.makehuman.body import BodyMesh, build_body, hm08_to_metres, submesh
from toonface.templates.makehuman.data import CREDIT, base_mesh
from toonface.templates.makehuman.mesh import makehuman_template
from toonface.templates.makehuman.skeleton import build_skeleton, build_skin
from toonface.templates.makehuman.texture import base_atlas
from toonface.templates.makehuman.units import transfer_units
from toonface.types import Eyeball, Skin, Texture

RIG_CREDIT = ("Bone placement and rest frames: TalkingHead's hm08 rig (talkinghead.mpfbskel, MIT, "
              "Copyright (c) 2023-2024 Mika Suominen)")
CREDITS = (CREDIT, RIG_CREDIT)     # for Avatar.credits (the glb's asset.copyright)
REST_POSE = "A-pose (MakeHuman's)"
TEXTURE_SIZE = 512
NEUTRAL_SKIN_RGB = (224, 172, 140)
IRIS = (92, 64, 40)
IRIS_ANGLE = 0.50     # radians from the eyeball's front pole


def outfit_texture(kind: str, size: int = TEXTURE_SIZE) -> np.ndarray:
    """(size, size, 3) uint8 in MakeHuman's UV layout: the fitted avatars' base layer
    (texture.base_atlas) with no photo: :data:`NEUTRAL_SKIN_RGB` skin and the plain outfit
    in its default colour (a shirt, darker trousers, shoes), so the mean body is never bare;
    teeth, tongue, mouth and sockets in their colours."""
    model = makehuman_template(kind)
    return base_atlas(model, model.vertices, {"skin": np.asarray(NEUTRAL_SKIN_RGB, np.float64)}, size)


def eye_texture(width: int = 256, height: int = 128) -> np.ndarray:
    """(height, width, 3) uint8 lat-long eyeball texture (``fit.eyes.uv_sphere`` layout: row =
    polar angle from the front pole), painted as every template's eyes are
    (``fit.eyes.paint_eye``: sclera, fibred iris with a limbal ring, pupil, catchlight)."""
    return paint_eye(latlong_directions((width, height)), IRIS, IRIS_ANGLE)


def mean_rig(kind: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The template's mean head of ``kind`` rigged as the fitted avatars are (units.py: the lids
    and lips meet rather than pass through each other, MakeHuman's own blinks put the upper lid
    through the lower; the teeth sized to the head): the rest vertices (n, 3) and ARKit name ->
    (n, 3) metres."""
    model = makehuman_template(kind)
    rigged = transfer_units(model, model.vertices)
    return rigged.neutral, dict(rigged.expressions)


def eyeballs_of(body: BodyMesh) -> tuple[Eyeball, ...]:
    """The body's two eyeball parts as :class:`Eyeball` meshes (right, then left) with eyeLook*
    morph targets (the sphere turned about its centre)."""
    eyes = []
    for side in ("right", "left"):
        ids = body.parts[f"eye_{side}"]
        faces = body.faces[body.face_parts[f"eye_{side}"]] - ids[0]
        eye = Eyeball(side=side, center=np.asarray(body.eye_centres[side], np.float64),
                      radius=float(body.eye_radius[side]), vertices=body.vertices[ids], faces=faces,
                      uv=body.uv[ids], texture=eye_texture())
        eyes.append(replace(eye, expressions=gaze_shapes(eye)))
    return tuple(eyes)


@lru_cache(maxsize=None)
def neutral_parts(kind: str = "bust") -> AvatarParts:
    """MakeHuman's mean body of ``kind`` ("head", "bust", "full") as AvatarParts: the body
    mesh (eyeballs split off into ``eyeballs``), :func:`outfit_texture`, the 52 face units then
    the 15 visemes as expressions (metres), skeleton + skin (A-pose rest).  Credit the data with
    :data:`CREDITS`.  Cached per kind: treat the arrays as read-only."""
    full = build_body(kind)
    skeleton = build_skeleton(hm08_to_metres(base_mesh().vertices))
    skin_all = build_skin(full, skeleton)
    body, kept = submesh(full, ("eye_left", "eye_right", "eyes"))
    rest, expressions = mean_rig(kind)     # the template's mesh is this body (mesh.py)
    expressions.update(viseme_shapes(expressions))
    return AvatarParts(vertices=np.asarray(rest, body.vertices.dtype), faces=body.faces,
                       texture=Texture(uv=body.uv, image=outfit_texture(kind)), expressions=expressions,
                       eyeballs=eyeballs_of(full), skeleton=skeleton,
                       skin=Skin(joints=skin_all.joints[kept], weights=skin_all.weights[kept]))
