"""Write an :class:`~toonface.avatar.Avatar` as binary glTF 2.0 (``.glb``).

Layout of the file::

    scene 0
      node "toonface_head"
        node "face"       mesh: POSITION, NORMAL, TEXCOORD_0, indices, PBR material with the
                          face texture; one morph target per expression (POSITION + NORMAL
                          deltas, sparse where that is smaller), names in extras.targetNames
        node "eye_left"   translation = eyeball centre, mesh vertices relative to it
        node "eye_right"  (so rotating the node turns the eye about its centre); its
                          eyeLook* morph targets turn it too, under the same ARKit names
        node "Hair"       (when the avatar has hair) the hair mesh, its own texture, no morph targets

With a skeleton (``avatar.skeleton`` and ``avatar.skin`` set: the MakeHuman avatars) the layout
is the one apps made for Ready Player Me avatars expect (TalkingHead, three.js, Unity)::

    scene 0
      node "Armature"           the root, identity transform
        node "Hips"             the joint hierarchy, node names = joint names (no prefix),
          node "Spine" ...      each with its rest translation + rotation relative to its parent
        node "body"             mesh skinned by skin 0 (JOINTS_0 / WEIGHTS_0, 4 influences),
                                no transform of its own; morph targets: the expressions (52
                                ARKit + 15 visemes), names in mesh.extras.targetNames
        node "eye_left"         eyeball meshes in model coordinates, skinned with weight 1 to
        node "eye_right"        LeftEye / RightEye; eyeLook* morph targets; extras.center and
                                extras.radius give the eyeball sphere
        node "Hair"             (when the avatar has hair) skinned with weight 1 to its joint
                                (``Head``), so it follows head rotations; no morph targets
    skin 0 "Armature"           joints = every joint node, inverseBindMatrices = the inverse of
                                each joint's rest world matrix

``asset.copyright`` and ``asset.extras.credits`` carry ``avatar.credits`` (the data's authors
and licences).  The Khronos validator warns that a skinned mesh is not a root node; TalkingHead's
own sample avatars are laid out the same way.

Everything lives in the single binary chunk (textures as PNG), every bufferView starts on a
4-byte boundary and the file is written atomically (temporary sibling, then ``os.replace``).
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pygltflib as gl
from scipy.spatial.transform import Rotation

from toonface.geom.mesh import PosedNormals, seam_weld, vertex_normals  # noqa: F401  (tests use vertex_normals from here)
from toonface.io.files import atomic_write_bytes
from toonface.io.image import encode_png
from toonface.version import __version__

FACE_ROUGHNESS = 0.8
EYE_ROUGHNESS = 0.3  # eyes are wet: a little glossier than skin
HAIR_ROUGHNESS = 0.9
HAIR_NODE = "Hair"
_NORMAL_DELTA_EPS = 1e-6  # normal-delta components below this count as zero (float noise)


# -- geometry helpers (also used by export_obj) -----------------------------------------------
_PNG_MEMO: dict[bytes, bytes] = {}
PNG_MEMO_ENTRIES = 8     # an avatar's textures: atlas, two eyes, hair, with room to spare


def png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of an (h, w), (h, w, 3) or (h, w, 4) uint8 image.  The last
    ``PNG_MEMO_ENTRIES`` encodings are remembered by the pixels' digest: ``Avatar.save`` writes
    the same textures (atlas, eyes, hair) into the glb and beside the obj, and a 4096 x 2048
    atlas takes most of a second to encode."""
    import hashlib

    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        arr = np.clip(arr, 0, 255).astype(np.uint8)
    arr = np.ascontiguousarray(arr)
    key = hashlib.sha1(arr.tobytes()).digest() + repr(arr.shape).encode()
    hit = _PNG_MEMO.get(key)
    if hit is not None:
        return hit
    encoded = encode_png(arr)
    while len(_PNG_MEMO) >= PNG_MEMO_ENTRIES:
        del _PNG_MEMO[next(iter(_PNG_MEMO))]     # the oldest (dicts keep insertion order)
    _PNG_MEMO[key] = encoded
    return _PNG_MEMO[key]


def toonface_version() -> str:
    """The package version written into every file's ``asset.generator``."""
    return __version__


# -- binary buffer + accessors ------------------------------------------------------------------
class _Builder:
    """Accumulates the binary chunk and the glTF objects that point into it."""

    def __init__(self) -> None:
        self.gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator=f"toonface {toonface_version()}"))
        self.blob = bytearray()

    def view(self, data: bytes, target: int | None = None) -> int:
        """Append ``data`` on a 4-byte boundary as a new bufferView; returns its index."""
        self.blob += b"\x00" * (-len(self.blob) % 4)
        self.gltf.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(data), target=target)
        )
        self.blob += data
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array: np.ndarray, *, target: int | None = gl.ARRAY_BUFFER, bounds: bool = False) -> int:
        """Dense accessor for a (count, k) float32 / (count,) uint array; returns its index."""
        arr = np.ascontiguousarray(array)
        acc = gl.Accessor(
            bufferView=self.view(arr.tobytes(), target),
            componentType=_component_type(arr.dtype),
            count=int(arr.shape[0]),
            type=_accessor_type(arr),
            min=None,
            max=None,
        )
        if bounds:
            acc.min, acc.max = _bounds(arr)
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def sparse_accessor(self, values: np.ndarray, rows: np.ndarray, *, bounds: bool = False) -> int:
        """Sparse (zero-initialised) accessor equal to ``values`` (n, 3) float32.

        rows : (k,) strictly increasing indices of the rows that are stored (k >= 1).
        """
        index_dtype = np.uint8 if values.shape[0] <= 256 else np.uint16 if values.shape[0] <= 65536 else np.uint32
        idx = np.ascontiguousarray(rows, dtype=index_dtype)
        vals = np.ascontiguousarray(values[rows], dtype=np.float32)
        sparse = gl.Sparse(
            count=int(idx.shape[0]),
            indices=gl.AccessorSparseIndices(
                bufferView=self.view(idx.tobytes()), componentType=_component_type(idx.dtype)
            ),
            values=gl.AccessorSparseValues(bufferView=self.view(vals.tobytes())),
        )
        # no bufferView (the base is all zeros), so no byteOffset either (the validator insists)
        acc = gl.Accessor(
            byteOffset=None,
            componentType=gl.FLOAT,
            count=int(values.shape[0]),
            type=gl.VEC3,
            sparse=sparse,
            min=None,
            max=None,
        )
        if bounds:
            acc.min, acc.max = _bounds(values)
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def delta_accessor(self, delta: np.ndarray, nonzero: np.ndarray, *, bounds: bool) -> int:
        """Morph-target accessor for ``delta`` (n, 3) float32: sparse when that is smaller.

        nonzero : (n,) bool, the rows to store in the sparse form.
        """
        n = delta.shape[0]
        rows = np.flatnonzero(nonzero)
        if rows.size == 0:
            rows = np.zeros(1, dtype=np.int64)  # glTF requires sparse.count >= 1
        index_size = 1 if n <= 256 else 2 if n <= 65536 else 4
        sparse_size = _pad4(rows.size * index_size) + rows.size * 12
        if sparse_size < n * 12:
            return self.sparse_accessor(delta, rows, bounds=bounds)
        return self.accessor(delta, bounds=bounds)

    def texture(self, image: np.ndarray, name: str) -> int:
        """Embed ``image`` (h, w, c) uint8 as PNG; returns the glTF texture index."""
        g = self.gltf
        g.images.append(gl.Image(bufferView=self.view(png_bytes(image)), mimeType="image/png", name=name))
        if not g.samplers:
            g.samplers.append(
                gl.Sampler(
                    magFilter=gl.LINEAR,
                    minFilter=gl.LINEAR_MIPMAP_LINEAR,
                    wrapS=gl.CLAMP_TO_EDGE,
                    wrapT=gl.CLAMP_TO_EDGE,
                )
            )
        g.textures.append(gl.Texture(sampler=0, source=len(g.images) - 1, name=name))
        return len(g.textures) - 1

    def material(self, image: np.ndarray, name: str, roughness: float) -> int:
        """PBR material (metallic 0) whose base colour is ``image``; returns its index."""
        tex = self.texture(image, name)
        self.gltf.materials.append(
            gl.Material(
                name=name,
                pbrMetallicRoughness=gl.PbrMetallicRoughness(
                    baseColorTexture=gl.TextureInfo(index=tex),
                    metallicFactor=0.0,
                    roughnessFactor=float(roughness),
                ),
                doubleSided=False,
            )
        )
        return len(self.gltf.materials) - 1

    def to_glb(self) -> bytes:
        """The finished file's bytes."""
        self.blob += b"\x00" * (-len(self.blob) % 4)
        self.gltf.buffers = [gl.Buffer(byteLength=len(self.blob))]
        self.gltf.set_binary_blob(bytes(self.blob))
        return b"".join(self.gltf.save_to_bytes())


def _pad4(nbytes: int) -> int:
    return nbytes + (-nbytes % 4)


def _component_type(dtype: np.dtype) -> int:
    return {
        np.dtype(np.float32): gl.FLOAT,
        np.dtype(np.uint8): gl.UNSIGNED_BYTE,
        np.dtype(np.uint16): gl.UNSIGNED_SHORT,
        np.dtype(np.uint32): gl.UNSIGNED_INT,
    }[np.dtype(dtype)]


def _accessor_type(arr: np.ndarray) -> str:
    return gl.SCALAR if arr.ndim == 1 else {2: gl.VEC2, 3: gl.VEC3, 4: gl.VEC4}[arr.shape[1]]


def _bounds(arr: np.ndarray) -> tuple[list[float], list[float]]:
    """Per-component (min, max) of a (count, k) float32 array, as the exact float32 values."""
    a = np.asarray(arr, dtype=np.float32)
    return a.min(axis=0).astype(float).tolist(), a.max(axis=0).astype(float).tolist()


# -- meshes ------------------------------------------------------------------------------------
def _indices(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """(3f,) uint16 when every index fits below the primitive-restart value 65535, else uint32."""
    dtype = np.uint16 if num_vertices <= 65535 else np.uint32
    return np.asarray(faces).reshape(-1).astype(dtype)


def _add_primitive(
    b: _Builder, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, material: int,
    weld: np.ndarray | None = None,
) -> tuple[gl.Primitive, np.ndarray]:
    """Primitive with POSITION / NORMAL / TEXCOORD_0 / indices.

    vertices (n, 3), faces (f, 3), uv (n, 2) top-left origin; weld: geom.mesh.seam_weld's
    representatives (UV-seam copies share a normal) or None.  Returns the primitive and its
    (n, 3) float64 normals.
    """
    pos = np.asarray(vertices, dtype=np.float32)
    normals = vertex_normals(vertices, faces, weld)
    attributes = gl.Attributes(
        POSITION=b.accessor(pos, bounds=True),
        NORMAL=b.accessor(normals.astype(np.float32)),
        TEXCOORD_0=b.accessor(np.asarray(uv, dtype=np.float32)),
    )
    indices = b.accessor(_indices(faces, pos.shape[0]), target=gl.ELEMENT_ARRAY_BUFFER)
    return gl.Primitive(attributes=attributes, indices=indices, material=material, mode=gl.TRIANGLES), normals


def _add_morph_targets(
    b: _Builder,
    prim: gl.Primitive,
    vertices: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray,
    expressions: Mapping[str, np.ndarray],
    weld: np.ndarray | None = None,
) -> list[str]:
    """One target per expression (dict order) with POSITION and NORMAL deltas.

    vertices (n, 3) neutral; normals (n, 3) its vertex normals; expressions name -> (n, 3);
    weld as for :func:`_add_primitive`.  Returns the target names.
    """
    base = np.asarray(vertices, dtype=np.float64)
    posed = PosedNormals(base, faces, weld)          # each shape's normals recomputed where it moves
    for name, disp in expressions.items():
        if np.shape(disp) != base.shape:
            raise ValueError(f"expression {name!r}: displacement shape {np.shape(disp)} != vertices {base.shape}")

    def normal_delta(disp: np.ndarray) -> np.ndarray:
        dnrm = (posed.posed(np.asarray(disp, dtype=np.float64)) - normals).astype(np.float32)
        dnrm[np.abs(dnrm) < _NORMAL_DELTA_EPS] = 0.0
        return dnrm

    with ThreadPoolExecutor(max_workers=2) as pool:    # numpy lets go of the GIL in the big products
        deltas = list(pool.map(normal_delta, expressions.values()))
    for (name, disp), dnrm in zip(expressions.items(), deltas):
        dpos = np.asarray(disp, dtype=np.float64).astype(np.float32)
        prim.targets.append(
            gl.Attributes(
                POSITION=b.delta_accessor(dpos, np.any(dpos != 0, axis=1), bounds=True),
                NORMAL=b.delta_accessor(dnrm, np.any(dnrm != 0, axis=1), bounds=False),
            )
        )
    names = list(expressions)
    prim.extras = {"targetNames": names}
    return names


def _add_mesh(b: _Builder, name: str, primitive: gl.Primitive, target_names: Sequence[str] = ()) -> int:
    mesh = gl.Mesh(name=name, primitives=[primitive])
    if target_names:
        mesh.weights = [0.0] * len(target_names)
        mesh.extras = {"targetNames": list(target_names)}
    else:
        mesh.weights = None
    b.gltf.meshes.append(mesh)
    return len(b.gltf.meshes) - 1


def _add_node(b: _Builder, **kwargs: Any) -> int:
    b.gltf.nodes.append(gl.Node(**kwargs))
    return len(b.gltf.nodes) - 1


def _face_node(b: _Builder, avatar: Any) -> int:
    """The face: mesh, texture material and morph targets."""
    material = b.material(avatar.texture.image, "face", FACE_ROUGHNESS)
    weld = seam_weld(avatar.vertices, avatar.faces, avatar.expressions.values())
    prim, normals = _add_primitive(b, avatar.vertices, avatar.faces, avatar.texture.uv, material, weld)
    names: list[str] = []
    if avatar.expressions:
        names = _add_morph_targets(b, prim, avatar.vertices, avatar.faces, normals, avatar.expressions, weld)
    return _add_node(b, name="face", mesh=_add_mesh(b, "face", prim, names))


def _eye_node(b: _Builder, eye: Any) -> int:
    """An eyeball node translated to its centre, mesh vertices relative to the centre."""
    name = f"eye_{eye.side}"
    center = np.asarray(eye.center, dtype=np.float64).reshape(3)
    material = b.material(eye.texture, name, EYE_ROUGHNESS)
    local = np.asarray(eye.vertices, dtype=np.float64) - center
    prim, normals = _add_primitive(b, local, eye.faces, eye.uv, material)
    names: list[str] = []
    shapes = getattr(eye, "expressions", None) or {}
    if shapes:  # eyeLook* turns: morph targets, played by three.js, Blender and Unity alike
        names = _add_morph_targets(b, prim, local, eye.faces, normals, shapes)
    return _add_node(b, name=name, mesh=_add_mesh(b, name, prim, names), translation=center.astype(float).tolist())


def _hair_node(b: _Builder, hair: Any, skeleton: Any = None) -> int:
    """The ``Hair`` node: its mesh and texture; with a skeleton, skinned by ``hair.skin`` or,
    without one, rigidly to ``hair.joint`` (``Head`` when it names none the skeleton has)."""
    verts = np.asarray(hair.vertices, np.float64)
    material = b.material(hair.texture, HAIR_NODE, HAIR_ROUGHNESS)
    b.gltf.materials[material].doubleSided = True     # one sheet: its inside shows under long hair
    prim, _ = _add_primitive(b, verts, hair.faces, hair.uv, material)
    if skeleton is None:
        return _add_node(b, name=HAIR_NODE, mesh=_add_mesh(b, HAIR_NODE, prim, []))
    names = list(skeleton.names)
    skin = getattr(hair, "skin", None)
    if skin is not None:
        _skin_attributes(b, prim, np.asarray(skin.joints), np.asarray(skin.weights), len(names))
    else:
        joint = names.index(hair.joint) if hair.joint in names else names.index("Head")
        m = len(verts)
        _skin_attributes(b, prim, np.tile([joint, 0, 0, 0], (m, 1)), np.tile([1.0, 0.0, 0.0, 0.0], (m, 1)), len(names))
    return _add_node(b, name=HAIR_NODE, mesh=_add_mesh(b, HAIR_NODE, prim, []), skin=0)


SKIN_ROOT = "Armature"
BODY_NODE = "body"


def _joint_nodes(b: _Builder, skeleton: Any) -> list[int]:
    """One node per joint (names, local rest transforms, children); returns their node ids."""
    rot = np.asarray(skeleton.rotations, np.float64)
    pos = np.asarray(skeleton.positions, np.float64)
    parents = np.asarray(skeleton.parents)
    ids = []
    for i, name in enumerate(skeleton.names):
        p = int(parents[i])
        if p >= 0:
            local_r = rot[p].T @ rot[i]
            local_t = rot[p].T @ (pos[i] - pos[p])
        else:
            local_r, local_t = rot[i], pos[i]
        quat = Rotation.from_matrix(local_r).as_quat()  # x, y, z, w as glTF stores it
        ids.append(_add_node(b, name=str(name), translation=local_t.tolist(), rotation=quat.tolist()))
    for i, p in enumerate(parents):
        if p >= 0:
            node = b.gltf.nodes[ids[int(p)]]
            node.children = (node.children or []) + [ids[i]]
    return ids


def _inverse_bind_matrices(skeleton: Any) -> np.ndarray:
    """(j, 16) float32 column-major inverses of the joints' rest world matrices."""
    rot = np.asarray(skeleton.rotations, np.float64)
    pos = np.asarray(skeleton.positions, np.float64)
    inv = np.zeros((len(rot), 4, 4))
    inv[:, :3, :3] = np.transpose(rot, (0, 2, 1))
    inv[:, :3, 3] = -np.einsum("jba,jb->ja", rot, pos)
    inv[:, 3, 3] = 1.0
    return np.ascontiguousarray(np.transpose(inv, (0, 2, 1)).reshape(-1, 16), dtype=np.float32)


def _skin_attributes(b: _Builder, prim: gl.Primitive, joints: np.ndarray, weights: np.ndarray, n_joints: int) -> None:
    """JOINTS_0 (uint8 / uint16) and WEIGHTS_0 (float32, rows summing to 1 in float32)."""
    dtype = np.uint8 if n_joints <= 256 else np.uint16
    w = np.asarray(weights, np.float32).copy()
    w /= w.sum(axis=1, keepdims=True)
    w[:, 0] += np.float32(1.0) - w.sum(axis=1, dtype=np.float32)  # the float32 rounding goes to the largest
    j = np.where(w > 0, np.asarray(joints), 0)  # unused slots name joint 0, as the validator asks
    prim.attributes.JOINTS_0 = b.accessor(j.astype(dtype))
    prim.attributes.WEIGHTS_0 = b.accessor(w)


def _build_skinned(b: _Builder, avatar: Any) -> None:
    """The Armature layout of the module docstring."""
    skeleton, skin = avatar.skeleton, avatar.skin
    n_joints = len(skeleton.names)
    if np.asarray(skin.joints).shape[0] != np.asarray(avatar.vertices).shape[0]:
        raise ValueError(f"skin has {np.asarray(skin.joints).shape[0]} rows, the mesh {len(avatar.vertices)} vertices")
    root = _add_node(b, name=SKIN_ROOT, children=[])
    joint_ids = _joint_nodes(b, skeleton)
    b.gltf.accessors.append(gl.Accessor(bufferView=b.view(_inverse_bind_matrices(skeleton).tobytes()),
                                        componentType=gl.FLOAT, count=n_joints, type=gl.MAT4))
    ibm = len(b.gltf.accessors) - 1
    b.gltf.skins.append(gl.Skin(name=SKIN_ROOT, inverseBindMatrices=ibm, joints=joint_ids, skeleton=joint_ids[0]))

    material = b.material(avatar.texture.image, BODY_NODE, FACE_ROUGHNESS)
    weld = seam_weld(avatar.vertices, avatar.faces, avatar.expressions.values())
    prim, normals = _add_primitive(b, avatar.vertices, avatar.faces, avatar.texture.uv, material, weld)
    _skin_attributes(b, prim, skin.joints, skin.weights, n_joints)
    names: list[str] = []
    if avatar.expressions:
        names = _add_morph_targets(b, prim, avatar.vertices, avatar.faces, normals, avatar.expressions, weld)
    children = [joint_ids[i] for i, p in enumerate(skeleton.parents) if p < 0]
    children.append(_add_node(b, name=BODY_NODE, mesh=_add_mesh(b, BODY_NODE, prim, names), skin=0))

    for eye in avatar.eyeballs:
        name = f"eye_{eye.side}"
        bone = "LeftEye" if eye.side == "left" else "RightEye"
        joint = skeleton.names.index(bone) if bone in skeleton.names else skeleton.names.index("Head")
        verts = np.asarray(eye.vertices, np.float64)
        emat = b.material(eye.texture, name, EYE_ROUGHNESS)
        eprim, enormals = _add_primitive(b, verts, eye.faces, eye.uv, emat)
        m = len(verts)
        _skin_attributes(b, eprim, np.tile([joint, 0, 0, 0], (m, 1)), np.tile([1.0, 0.0, 0.0, 0.0], (m, 1)), n_joints)
        enames: list[str] = []
        shapes = getattr(eye, "expressions", None) or {}
        if shapes:
            enames = _add_morph_targets(b, eprim, verts, eye.faces, enormals, shapes)
        children.append(_add_node(b, name=name, mesh=_add_mesh(b, name, eprim, enames), skin=0,
                                  extras={"center": np.asarray(eye.center, float).reshape(3).tolist(),
                                          "radius": float(eye.radius)}))
    if getattr(avatar, "hair", None) is not None:
        children.append(_hair_node(b, avatar.hair, skeleton))
    b.gltf.nodes[root].children = children
    b.gltf.scenes = [gl.Scene(name="toonface", nodes=[root])]
    b.gltf.scene = 0


def _credit(b: _Builder, avatar: Any) -> None:
    credits = [str(c) for c in (getattr(avatar, "credits", None) or ())]
    if credits:
        b.gltf.asset.copyright = "; ".join(credits)
        b.gltf.asset.extras = {"credits": credits}


def build_glb(avatar: Any) -> bytes:
    """The ``.glb`` bytes for ``avatar`` (see the module docstring for the layout)."""
    b = _Builder()
    _credit(b, avatar)
    if getattr(avatar, "skeleton", None) is not None and getattr(avatar, "skin", None) is not None:
        _build_skinned(b, avatar)
        return b.to_glb()
    root = _add_node(b, name="toonface_head", children=[])
    children = [_face_node(b, avatar)] + [_eye_node(b, eye) for eye in avatar.eyeballs]
    if getattr(avatar, "hair", None) is not None:
        children.append(_hair_node(b, avatar.hair))
    b.gltf.nodes[root].children = children
    b.gltf.scenes = [gl.Scene(name="toonface", nodes=[root])]
    b.gltf.scene = 0
    return b.to_glb()


def write_glb(avatar: Any, path: str | os.PathLike) -> Path:
    """Write ``avatar`` as binary glTF 2.0 to ``path`` atomically; returns the path.

    Raises :class:`~toonface.errors.OutputError` naming ``path`` when it cannot be written.
    """
    return atomic_write_bytes(path, build_glb(avatar))


# -- reading back (tests, reports) -------------------------------------------------------------
def read_glb_summary(path: str | os.PathLike) -> dict[str, Any]:
    """Facts about a ``.glb`` written by :func:`write_glb`.

    Returns {"generator", "nodes": [names], "children": [names of the root's children],
    "target_names": face (or skinned body) mesh extras.targetNames, "vertex_count": its POSITION count,
    "eye_translations": {node name: [x, y, z]}}.
    """
    g = gl.GLTF2().load_binary(str(path))
    nodes = g.nodes
    root = nodes[g.scenes[g.scene or 0].nodes[0]]
    face = next(n for n in nodes if n.name in ("face", BODY_NODE))
    mesh = g.meshes[face.mesh]
    return {
        "generator": g.asset.generator,
        "nodes": [n.name for n in nodes],
        "children": [nodes[i].name for i in (root.children or [])],
        "target_names": list((mesh.extras or {}).get("targetNames", [])),
        "vertex_count": int(g.accessors[mesh.primitives[0].attributes.POSITION].count),
        "eye_translations": {n.name: list(n.translation or [0.0, 0.0, 0.0]) for n in nodes
                             if (n.name or "").startswith("eye_")},
        "skins": len(g.skins or []),
    }
