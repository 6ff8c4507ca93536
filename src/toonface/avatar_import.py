"""Read an avatar ``.glb`` written by :func:`toonface.io.gltf_write.write_glb` back into an
:class:`~toonface.avatar.Avatar` (for ``toonface animate`` and tests).

Only *our* layout is understood (see :mod:`toonface.io.gltf_write`): a node named ``"face"``
with one triangle primitive (POSITION, TEXCOORD_0, indices, a base-colour texture) whose
morph targets are the expressions, named in ``mesh.extras.targetNames`` (or
``primitive.extras.targetNames``), and optional ``"eye_left"`` / ``"eye_right"`` nodes whose
translation is the eyeball centre and whose mesh vertices are relative to it; an optional
``"Hair"`` node becomes ``Avatar.hair`` (its joint and, unless rigid, its skin read back).

A skinned file (the MakeHuman avatars: root ``"Armature"``, see the writer) is read too: the mesh
node is ``"body"``, its eyeballs are in model coordinates with ``extras.center`` / ``extras.radius``,
and the skin gives back ``Avatar.skeleton`` (joint names, parents from the node tree, rest frames
from the inverse bind matrices) and ``Avatar.skin`` (JOINTS_0 / WEIGHTS_0).

What a glb does not hold is filled with neutral placeholders: ``camera`` is the identity
:class:`~toonface.types.Pose` (scale 1), ``input_image`` is an empty ``(0, 0, 3)`` image and
the landmark arrays are empty ``(0, 2)``; ``report`` says where the avatar came from.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from toonface.avatar import Avatar
from toonface.errors import InputNotFoundError, InvalidAvatarError
from toonface.types import Eyeball, Hair, Pose, Skeleton, Skin, Texture

__all__ = ["load_glb"]

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class _Reader:
    """Accessors and images of one loaded glTF with its binary chunk."""

    def __init__(self, gltf, blob: bytes, path: Path):
        self.g = gltf
        self.blob = blob
        self.path = path

    def fail(self, problem: str) -> InvalidAvatarError:
        return InvalidAvatarError(f"{self.path}: {problem}")

    def _view_bytes(self, index: int) -> tuple[bytes, int, int | None]:
        try:
            view = self.g.bufferViews[index]
        except (IndexError, TypeError):
            raise self.fail(f"bufferView {index} does not exist") from None
        if (view.buffer or 0) != 0:
            raise self.fail("only the embedded binary buffer is supported (external buffers found)")
        return self.blob, int(view.byteOffset or 0), view.byteStride

    def _read(self, view_index: int, offset: int, count: int, dtype, width: int) -> np.ndarray:
        blob, base, stride = self._view_bytes(view_index)
        item = np.dtype(dtype).itemsize * width
        start = base + int(offset or 0)
        if stride and stride != item:
            end = start + stride * (count - 1) + item
            if end > len(blob):
                raise self.fail(f"bufferView {view_index} runs past the end of the binary chunk")
            raw = np.frombuffer(blob, np.uint8, end - start, start)
            rows = np.lib.stride_tricks.as_strided(raw, (count, item), (stride, 1))
            return np.ascontiguousarray(rows).view(dtype).reshape(count, width)
        if start + item * count > len(blob):
            raise self.fail(f"bufferView {view_index} runs past the end of the binary chunk")
        return np.frombuffer(blob, dtype, count * width, start).reshape(count, width).copy()

    def accessor(self, index: int | None) -> np.ndarray:
        """(count, width) array of accessor ``index`` (sparse substitution applied); width 1 -> (count,)."""
        if index is None:
            raise self.fail("a required accessor is missing")
        try:
            acc = self.g.accessors[index]
        except (IndexError, TypeError):
            raise self.fail(f"accessor {index} does not exist") from None
        dtype = _COMPONENTS.get(acc.componentType)
        width = _WIDTH.get(acc.type)
        if dtype is None or width is None:
            raise self.fail(f"accessor {index} has an unsupported type {acc.type}/{acc.componentType}")
        count = int(acc.count)
        if not 0 <= count * width * np.dtype(dtype).itemsize <= len(self.blob):  # a bomb: zeros of any size
            raise self.fail(f"accessor {index} claims {count} elements, more than the file holds")
        if acc.bufferView is not None:
            out = self._read(acc.bufferView, acc.byteOffset or 0, count, dtype, width)
        else:
            out = np.zeros((count, width), dtype)
        sp = acc.sparse
        if sp is not None and sp.count:
            idx_dtype = _COMPONENTS.get(sp.indices.componentType)
            if idx_dtype is None:
                raise self.fail(f"accessor {index}: unsupported sparse index type {sp.indices.componentType}")
            rows = self._read(sp.indices.bufferView, sp.indices.byteOffset or 0, int(sp.count), idx_dtype, 1)[:, 0]
            vals = self._read(sp.values.bufferView, sp.values.byteOffset or 0, int(sp.count), dtype, width)
            if rows.size and int(rows.max()) >= count:
                raise self.fail(f"accessor {index}: sparse index {int(rows.max())} >= count {count}")
            out[rows.astype(np.int64)] = vals
        return out[:, 0] if width == 1 else out

    def image(self, material_index: int | None, what: str) -> np.ndarray:
        """(h, w, 3) uint8 base-colour texture of a material."""
        from PIL import Image

        try:
            mat = self.g.materials[material_index]
            tex = self.g.textures[mat.pbrMetallicRoughness.baseColorTexture.index]
            img = self.g.images[tex.source]
        except (IndexError, TypeError, AttributeError):
            raise self.fail(f"{what}: no base-colour texture") from None
        if img.bufferView is None:
            raise self.fail(f"{what}: the texture is not embedded in the .glb")
        blob, base, _ = self._view_bytes(img.bufferView)
        view = self.g.bufferViews[img.bufferView]
        data = blob[base: base + int(view.byteLength)]
        try:
            pil = Image.open(io.BytesIO(data))
            pil.load()
        except Exception as exc:
            raise self.fail(f"{what}: the texture cannot be decoded ({exc})") from exc
        return np.asarray(pil.convert("RGB"), dtype=np.uint8)

    def mesh(self, node, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(positions (n, 3) float64, faces (f, 3) int64, uv (n, 2) float64, texture, {name: delta (n, 3)})."""
        if node.mesh is None:
            raise self.fail(f"node {what!r} has no mesh")
        try:
            mesh = self.g.meshes[node.mesh]
            prim = mesh.primitives[0]
        except (IndexError, TypeError):
            raise self.fail(f"node {what!r}: its mesh has no primitive") from None
        if prim.mode not in (None, 4):
            raise self.fail(f"node {what!r}: the primitive is not triangles (mode {prim.mode})")
        pos = self.accessor(prim.attributes.POSITION).astype(np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
            raise self.fail(f"node {what!r}: no usable POSITION attribute")
        if prim.attributes.TEXCOORD_0 is None:
            raise self.fail(f"node {what!r}: no TEXCOORD_0 (uv) attribute")
        uv = self.accessor(prim.attributes.TEXCOORD_0).astype(np.float64)
        if prim.indices is None:
            faces = np.arange(len(pos), dtype=np.int64)
        else:
            faces = self.accessor(prim.indices).astype(np.int64)
        if faces.size % 3 or (faces.size and (faces.min() < 0 or faces.max() >= len(pos))):
            raise self.fail(f"node {what!r}: the triangle indices are not valid for {len(pos)} vertices")
        faces = faces.reshape(-1, 3)
        texture = self.image(prim.material, f"node {what!r}")
        targets = list(prim.targets or [])
        names = list((mesh.extras or {}).get("targetNames") or (prim.extras or {}).get("targetNames") or [])
        if targets and len(names) != len(targets):
            raise self.fail(f"node {what!r}: {len(targets)} morph targets but {len(names)} names in "
                            "extras.targetNames")
        shapes: dict[str, np.ndarray] = {}
        for name, target in zip(names, targets):
            # pygltflib loads targets as plain dicts; built in memory they are Attributes
            position = target.get("POSITION") if isinstance(target, dict) else getattr(target, "POSITION", None)
            if position is None:
                delta = np.zeros_like(pos)
            else:
                delta = self.accessor(position).astype(np.float64)
                if delta.shape != pos.shape:
                    raise self.fail(f"node {what!r}: morph target {name!r} has {delta.shape[0]} rows, "
                                    f"the mesh {pos.shape[0]} vertices")
            shapes[str(name)] = delta
        return pos, faces, uv, texture, shapes


def _skeleton_and_skin(r: _Reader, mesh_node) -> tuple[Skeleton | None, Skin | None]:
    """The skin of ``mesh_node`` as a Skeleton (rest world frames = inverse of the inverse bind
    matrices) and a Skin (its primitive's JOINTS_0 / WEIGHTS_0), or (None, None) without one."""
    g = r.g
    if mesh_node.skin is None or not g.skins:
        return None, None
    skin = g.skins[mesh_node.skin]
    joints = list(skin.joints or [])
    if skin.inverseBindMatrices is None:
        raise r.fail("the skin has no inverseBindMatrices")
    ibm = r.accessor(skin.inverseBindMatrices).astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
    world = np.linalg.inv(ibm)
    slot = {node: i for i, node in enumerate(joints)}
    parents = np.full(len(joints), -1, np.int64)
    for i, node in enumerate(joints):
        for child in g.nodes[node].children or []:
            if child in slot:
                parents[slot[child]] = i
    skeleton = Skeleton(names=tuple(str(g.nodes[n].name) for n in joints), parents=parents,
                        positions=world[:, :3, 3].copy(), rotations=world[:, :3, :3].copy())
    attrs = g.meshes[mesh_node.mesh].primitives[0].attributes
    if attrs.JOINTS_0 is None or attrs.WEIGHTS_0 is None:
        raise r.fail("a skinned mesh without JOINTS_0 / WEIGHTS_0")
    return skeleton, Skin(joints=r.accessor(attrs.JOINTS_0).astype(np.int64),
                          weights=r.accessor(attrs.WEIGHTS_0).astype(np.float64))


def _hair(r: _Reader, node, skeleton: Skeleton | None) -> Hair | None:
    """The ``"Hair"`` node as a :class:`Hair` (its joint read from JOINTS_0 when skinned), or None."""
    if node is None:
        return None
    vertices, faces, uv, texture, _ = r.mesh(node, "Hair")
    joint, skin = None, None
    attrs = r.g.meshes[node.mesh].primitives[0].attributes
    if skeleton is not None and node.skin is not None and attrs.JOINTS_0 is not None:
        joints = r.accessor(attrs.JOINTS_0).astype(np.int64)
        weights = r.accessor(attrs.WEIGHTS_0).astype(np.float64) if attrs.WEIGHTS_0 is not None \
            else np.tile([1.0, 0.0, 0.0, 0.0], (len(joints), 1))
        top = int(np.argmax(vertices[:, 1]))              # the crown hangs from the hair's joint
        joint = skeleton.names[int(joints[top, np.argmax(weights[top])])]
        if not np.all(weights[:, 0] == 1.0) or np.unique(joints[:, 0]).size > 1:
            skin = Skin(joints=joints, weights=weights)
    colour = np.median(np.asarray(texture).reshape(-1, np.asarray(texture).shape[-1])[:, :3], axis=0).astype(float)
    return Hair(vertices=vertices, faces=faces, uv=uv, texture=texture, colour=colour, joint=joint, skin=skin)


def load_glb(path: str | os.PathLike, *, require_morph_targets: bool = True) -> Avatar:
    """The :class:`Avatar` stored in a toonface ``.glb`` (:func:`_load_glb` says what is read);
    a file damaged in a way the reader trips over is an :class:`InvalidAvatarError` too."""
    try:
        return _load_glb(path, require_morph_targets=require_morph_targets)
    except (TypeError, ValueError, AttributeError, KeyError, IndexError, OverflowError, MemoryError,
            RecursionError) as exc:
        raise InvalidAvatarError(f"{path}: damaged glTF ({type(exc).__name__}: {exc})") from exc


def _load_glb(path: str | os.PathLike, *, require_morph_targets: bool = True) -> Avatar:
    """The :class:`Avatar` stored in a toonface ``.glb``.

    vertices / faces / texture (uv + image) and ``expressions`` (targetNames order, sparse
    accessors expanded) come from the ``"face"`` node; each ``"eye_left"`` / ``"eye_right"``
    node gives an :class:`Eyeball` with ``center`` = its translation, ``vertices`` = its mesh
    plus the translation, ``radius`` = the mean distance of those vertices from the centre and
    ``expressions`` = its eyeLook* morph targets.  The posed shapes equal the original
    avatar's within float32 rounding.

    Raises :class:`~toonface.errors.InputNotFoundError` when ``path`` is missing or unreadable,
    :class:`~toonface.errors.InvalidAvatarError` naming the file and the problem otherwise
    (not glTF, no "face" node, no morph targets when ``require_morph_targets``, ...).
    """
    import pygltflib as gl

    path = Path(path)
    if not path.is_file():
        raise InputNotFoundError(f"{path}: no such avatar file" if not path.exists() else f"{path}: not a file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise InputNotFoundError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    if head != b"glTF":
        raise InvalidAvatarError(f"{path}: not a binary glTF (.glb) file (it does not start with 'glTF')")
    try:
        g = gl.GLTF2().load_binary(str(path))
        blob = g.binary_blob() or b""
    except Exception as exc:  # pygltflib raises assorted errors on damaged files
        raise InvalidAvatarError(f"{path}: damaged glTF ({type(exc).__name__}: {exc})") from exc
    r = _Reader(g, bytes(blob), path)
    by_name = {n.name: n for n in g.nodes or [] if n.name}
    face = by_name.get("face") or by_name.get("body")
    if face is None:
        raise r.fail("no 'face' node (nor a skinned 'body'): this .glb was not written by toonface")
    vertices, faces, uv, image, expressions = r.mesh(face, "face")
    if require_morph_targets and not expressions:
        raise r.fail("the face has no morph targets (made with --no-rig?): nothing to animate")
    eyeballs = []
    for side in ("left", "right"):
        node = by_name.get(f"eye_{side}")
        if node is None:
            continue
        local, efaces, euv, etex, eshapes = r.mesh(node, f"eye_{side}")
        extras = node.extras or {}
        if node.skin is not None and "center" in extras:  # skinned: model coordinates
            center = np.asarray(extras["center"], dtype=np.float64).reshape(3)
            local = local - center
        else:
            center = np.asarray(node.translation or (0.0, 0.0, 0.0), dtype=np.float64).reshape(3)
        radius = float(extras.get("radius", np.linalg.norm(local, axis=1).mean()))
        eyeballs.append(Eyeball(side=side, center=center, radius=radius, vertices=local + center, faces=efaces,
                                uv=euv, texture=etex, expressions=eshapes))
    skeleton, skin = _skeleton_and_skin(r, face)
    hair = _hair(r, by_name.get("Hair"), skeleton)
    credits = tuple((getattr(g.asset, "extras", None) or {}).get("credits", []) or ())
    # the writer emits the eyes in the avatar's order; keep the file's node order
    order = {n.name: i for i, n in enumerate(g.nodes or [])}
    eyeballs.sort(key=lambda e: order.get(f"eye_{e.side}", 0))
    return Avatar(
        name=path.stem,
        vertices=vertices,
        faces=faces,
        texture=Texture(uv=uv, image=image),
        eyeballs=tuple(eyeballs),
        camera=Pose(rotation=np.eye(3), scale=1.0, translation=np.zeros(3)),
        input_image=np.zeros((0, 0, 3), np.uint8),
        landmarks68=np.zeros((0, 2)),
        landmarks478=np.zeros((0, 2)),
        expressions=expressions,
        report={"source": str(path), "generator": getattr(g.asset, "generator", None), "warnings": []},
        skeleton=skeleton,
        skin=skin,
        credits=credits,
        hair=hair,
    )
