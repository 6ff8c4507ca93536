"""The avatar's skeleton (Mixamo / Ready Player Me bone names, rest frames as Ready Player Me's)
and its linear-blend skin, for MakeHuman's hm08 mesh.

Joints: every bone of MakeHuman's ``rig.mixamo.json`` (52, ``mixamorig:`` prefix dropped) plus
``LeftEye`` and ``RightEye``.  Each joint sits at the head of its bone, placed as TalkingHead's
MIT rig for hm08 (``toonface/data/talkinghead.mpfbskel``, Mika Suominen; licence beside it)
places it: the mean of a ``joint-*`` vertex group (CUBE), of listed vertices (MEAN) or one
vertex (VERTEX), plus the listed offset, all on the *given* hm08 vertices, so a fitted body gets
its own joints (the file's ``default_position`` belongs to another character and is not used).

Rest frames (``Skeleton.rotations``, world, columns = the joint's local x, y, z).  TalkingHead
poses a bone by setting its *local* rotation to a template value tuned on Ready Player Me
avatars, so a bone's world rotation in a pose does not depend on our frames at all; what our
frames decide is how the mesh follows (mesh rotation = posed world frame x rest frame^-1).  So
each frame must sit on the body the way Ready Player Me's sits on its body:

* the axial bones (:data:`AXIAL_BONES`: Hips, Spine, Spine1, Spine2, Neck, Head) are upright:
  x = the body's left (+x), y = up (+y), z = forward (+z), whatever direction the hm08 bone
  itself runs (Ready Player Me's spine, neck and head bones are vertical in its T-pose with
  identity-like rest rotations; hm08's run up to 15 degrees off vertical, Spine1 and Neck
  leaning back, Head forward, and following them tilted the posed head and torso by as much);
* every other bone follows Blender's bone convention as Blender's glTF exporter writes it, as
  Ready Player Me's limbs do: local +y runs from the bone's head to its tail, local +z is the
  file's ``roll_reference_z`` made perpendicular to it (``ALIGN_Z_REFERENCE_Z``), x = y cross z.

The file is in Blender's Z-up frame; ``(x, y, z)_blender -> (x, z, -y)_glTF``.

Rest pose: MakeHuman's own A-pose (arms about 45 degrees down), not a T-pose.  TalkingHead poses
bones by absolute local rotations, so the rest pose only matters to clients that play
animations made for another rest pose.
"""
from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np

from toonface.templates.makehuman.body import BodyMesh, group_vertex_ids
from toonface.templates.makehuman.data import mixamo_rig, mixamo_weights
from toonface.types import Skeleton, Skin

RIG_FILE = "data/talkinghead.mpfbskel"
EYE_BONES = ("LeftEye", "RightEye")
# bones whose rest frame is the body's upright frame (x left, y up, z forward), as Ready Player Me's
AXIAL_BONES = ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")
# parts held rigidly by one joint (the mouth's own motion is in the morph targets)
RIGID_PARTS = {"eye_left": "LeftEye", "eye_right": "RightEye", "upper_teeth": "Head",
               "lower_teeth": "Head", "tongue": "Head", "floor": "Hips"}
MAX_INFLUENCES = 4
# Blender Z-up -> glTF Y-up (rows: glTF x, y, z in Blender coordinates)
BLENDER_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@lru_cache(maxsize=1)
def rig_table() -> dict:
    """TalkingHead's hm08 rig (bone name -> MPFB bone dict), read from the package data."""
    return json.loads(resources.files("toonface").joinpath(RIG_FILE).read_text())["bones"]


def joint_names() -> tuple[str, ...]:
    """The skeleton's joints, parents before children: rig.mixamo.json's order, then the eyes."""
    return tuple(b.name for b in mixamo_rig()) + EYE_BONES


def _end_position(end: dict, hm08_m: np.ndarray) -> np.ndarray:
    """(3,) one bone end (head or tail) on the given hm08 vertices, metres, glTF frame."""
    strategy = end["strategy"]
    if strategy == "CUBE":
        p = hm08_m[group_vertex_ids(end["cube_name"])].mean(axis=0)
    elif strategy == "MEAN":
        p = hm08_m[np.asarray(end["vertex_indices"], np.int64)].mean(axis=0)
    elif strategy == "VERTEX":
        p = hm08_m[int(end["vertex_index"])].copy()
    else:
        raise ValueError(f"unknown bone placement strategy {strategy!r}")
    if "offset" in end:
        p = p + BLENDER_TO_GLTF @ np.asarray(end["offset"], np.float64)
    return p


def bone_frame(head: np.ndarray, tail: np.ndarray, reference_z: np.ndarray,
               fallback_x: np.ndarray = np.array([1.0, 0.0, 0.0])) -> np.ndarray:
    """(3, 3) rest rotation, columns x, y, z: y along head -> tail, z the reference made
    perpendicular to y.  A reference within ~17 degrees of y fixes no roll (the file's eye bones
    point forward with a forward reference): then x is ``fallback_x`` (the parent's x) made
    perpendicular to y, and z = x cross y."""
    y = tail - head
    y = y / max(np.linalg.norm(y), 1e-12)
    ref = np.asarray(reference_z, np.float64) / max(np.linalg.norm(reference_z), 1e-12)
    z = ref - np.dot(ref, y) * y
    if np.linalg.norm(z) < 0.3:
        x = fallback_x - np.dot(fallback_x, y) * y
        x = x / max(np.linalg.norm(x), 1e-12)
        return np.column_stack([x, y, np.cross(x, y)])
    z = z / np.linalg.norm(z)
    return np.column_stack([np.cross(y, z), y, z])


def build_skeleton(hm08_vertices_m: np.ndarray) -> Skeleton:
    """The skeleton of a (19158, 3) hm08 shape in metres (model frame, feet at 0): see the module
    docstring: :data:`AXIAL_BONES` upright, the others along their bone with the file's roll.
    Bones lacking ``roll_reference_z`` in the file keep their parent's z axis."""
    hm08_m = np.asarray(hm08_vertices_m, np.float64)
    if hm08_m.shape != (19158, 3):
        raise ValueError(f"expected (19158, 3) hm08 vertices, got {hm08_m.shape}")
    table = rig_table()
    names = joint_names()
    index = {n: i for i, n in enumerate(names)}
    parents = np.array([index[table[n]["parent"]] if table[n]["parent"] else -1 for n in names], np.int64)
    positions = np.zeros((len(names), 3))
    rotations = np.zeros((len(names), 3, 3))
    for i, name in enumerate(names):
        bone = table[name]
        head, tail = _end_position(bone["head"], hm08_m), _end_position(bone["tail"], hm08_m)
        if "roll_reference_z" in bone:
            ref = BLENDER_TO_GLTF @ np.asarray(bone["roll_reference_z"], np.float64)
        else:
            ref = rotations[parents[i]][:, 2] if parents[i] >= 0 else np.array([0.0, 0.0, 1.0])
        positions[i] = head
        parent_x = rotations[parents[i]][:, 0] if parents[i] >= 0 else np.array([1.0, 0.0, 0.0])
        rotations[i] = np.eye(3) if name in AXIAL_BONES else bone_frame(head, tail, ref, parent_x)
    return Skeleton(names=names, parents=parents, positions=positions, rotations=rotations)


@lru_cache(maxsize=1)
def hm08_weights(names: tuple[str, ...]) -> np.ndarray:
    """(19158, j) dense Mixamo weights of every hm08 vertex (weights.mixamo.json, columns in
    ``names`` order; bones the file does not weight stay 0)."""
    out = np.zeros((19158, len(names)))
    index = {n: i for i, n in enumerate(names)}
    for bone, (ids, w) in mixamo_weights().items():
        if bone in index:
            out[ids, index[bone]] = w
    return out


def top_influences(dense: np.ndarray, k: int = MAX_INFLUENCES) -> Skin:
    """(n, j) non-negative weights -> :class:`Skin` of the ``k`` largest per row, normalised
    (a row of zeros goes to joint 0 with weight 1); the 4 joints of a row are distinct."""
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(dense, order, axis=1)
    w = np.where(w > 0, w, 0.0)
    total = w.sum(axis=1, keepdims=True)
    empty = total[:, 0] <= 0
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    w[empty, 0] = 1.0
    return Skin(joints=order.astype(np.int64), weights=w)


def build_skin(body: BodyMesh, skeleton: Skeleton) -> Skin:
    """Skin of ``body`` on ``skeleton``: weights.mixamo.json through the body's placement (a
    split vertex has its hm08 vertex's weights; a cut-loop vertex snapped to the plane mixes its
    edge's two ends; a cap's centre the mean of its loop, so it follows the bone above the cut),
    the rigid parts of :data:`RIGID_PARTS` (eyeballs to LeftEye / RightEye, teeth and tongue to
    Head, the floor marker to Hips) set to weight 1, then the top 4 per vertex, normalised."""
    dense = np.asarray(body.placement @ hm08_weights(skeleton.names))
    for part, joint in RIGID_PARTS.items():
        ids = body.parts.get(part)
        if ids is not None and len(ids):
            dense[ids] = 0.0
            dense[ids, skeleton.index(joint)] = 1.0
    return top_influences(dense)
