"""Write an :class:`~toonface.avatar.Avatar` as Wavefront OBJ + MTL + PNG textures.

For ``write_obj(avatar, "dir/avatar.obj")`` the files are::

    dir/avatar.obj           o face / o eye_left / o eye_right, each with usemtl
    dir/avatar.mtl           materials face, eye_left, eye_right (map_Kd -> the PNGs)
    dir/avatar_texture.png   the face texture
    dir/eye_left.png, dir/eye_right.png

Vertices are in the model frame (metres, eyeballs at their place, not relative), ``vt`` has
``v`` flipped (OBJ's texture origin is bottom-left, glTF's top-left) and every vertex has its
own ``v``/``vt``/``vn`` triple, so faces are ``f i/i/i`` with 1-based indices shared across
the objects.  The neutral face only: OBJ has no morph targets.  Each file is written
atomically.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from toonface.geom.mesh import seam_weld, vertex_normals
from toonface.io.files import atomic_write_bytes
from toonface.io.gltf_write import png_bytes, toonface_version


def _rows(prefix: str, array: np.ndarray, fmt: str) -> str:
    """``prefix`` + formatted row per line for a (m, k) array; "" for m == 0."""
    arr = np.asarray(array, dtype=np.float64)
    if arr.shape[0] == 0:
        return ""
    line = prefix + " " + " ".join([fmt] * arr.shape[1]) + "\n"
    return (line * arr.shape[0]) % tuple(arr.ravel().tolist())      # one formatting pass, in C


def _face_rows(faces: np.ndarray, offset: int) -> str:
    """``f a/a/a b/b/b c/c/c`` lines for (g, 3) 0-based triangles, shifted by ``offset`` + 1."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3) + (offset + 1)
    if f.shape[0] == 0:
        return ""
    return ("f %d/%d/%d %d/%d/%d %d/%d/%d\n" * f.shape[0]) % tuple(np.repeat(f, 3, axis=1).ravel().tolist())


def _object_block(name: str, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, offset: int,
                  weld: np.ndarray | None = None) -> str:
    """One ``o`` group: vertices (m, 3), faces (g, 3) local indices, uv (m, 2) top-left origin;
    weld: geom.mesh.seam_weld's representatives (UV-seam copies share a normal) or None."""
    uv = np.asarray(uv, dtype=np.float64)
    flipped = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
    return "".join(
        [
            f"o {name}\n",
            _rows("v", vertices, "%.7g"),
            _rows("vt", flipped, "%.7g"),
            _rows("vn", vertex_normals(vertices, faces, weld), "%.6f"),
            f"usemtl {name}\ns 1\n",
            _face_rows(faces, offset),
        ]
    )


def _parts(avatar: Any) -> Iterable[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]]:
    """(object/material name, vertices, faces, uv, texture image, png file name) per object."""
    yield "face", avatar.vertices, avatar.faces, avatar.texture.uv, avatar.texture.image, None
    for eye in avatar.eyeballs:
        yield f"eye_{eye.side}", eye.vertices, eye.faces, eye.uv, eye.texture, f"eye_{eye.side}.png"
    hair = getattr(avatar, "hair", None)
    if hair is not None:
        yield "Hair", hair.vertices, hair.faces, hair.uv, hair.texture, "hair.png"


def _mtl_block(name: str, texture_file: str) -> str:
    specular = "0.3 0.3 0.3\nNs 200" if name.startswith("eye_") else "0 0 0\nNs 10"
    return f"newmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs {specular}\nd 1\nillum 2\nmap_Kd {texture_file}\n\n"


def write_obj(avatar: Any, path: str | os.PathLike) -> Path:
    """Write ``avatar`` (neutral face + eyeballs) as OBJ at ``path``, with its MTL and PNGs beside it.

    ``<stem>.mtl`` and ``<stem>_texture.png`` take ``path``'s stem (``avatar.obj`` ->
    ``avatar.mtl``, ``avatar_texture.png``); eyeball textures are ``eye_<side>.png``.
    Returns ``path``.  Raises :class:`~toonface.errors.OutputError` naming the file that
    cannot be written.
    """
    path = Path(path)
    directory = path.parent
    mtl_name = f"{path.stem}.mtl"
    obj = [f"# toonface {toonface_version()}\nmtllib {mtl_name}\n"]
    mtl = [f"# toonface {toonface_version()}\n\n"]
    offset = 0
    for name, vertices, faces, uv, image, png_name in _parts(avatar):
        png_name = png_name or f"{path.stem}_texture.png"
        atomic_write_bytes(directory / png_name, png_bytes(image))
        mtl.append(_mtl_block(name, png_name))
        weld = seam_weld(vertices, faces, avatar.expressions.values()) if name == "face" else None
        obj.append(_object_block(name, vertices, faces, uv, offset, weld))
        offset += int(np.asarray(vertices).shape[0])
    atomic_write_bytes(directory / mtl_name, "".join(mtl).encode("utf-8"))
    return atomic_write_bytes(path, "".join(obj).encode("utf-8"))
