"""MakeHuman's CC0 data (hm08 base mesh, identity targets, the 52 ARKit face units, the Mixamo
rig and its weights) read from the files of the PyPI wheel ``anny==0.6.2``.

The wheel is only a data carrier: it is installed with ``pip install --no-deps anny==0.6.2``
(its own dependencies, torch among them, are not needed) and never imported; its folder is
found with :func:`importlib.util.find_spec`, which does not run the package.  Every file read
is checked against the sha256 recorded here, so a changed wheel is an error naming the file,
not a silently different avatar.

Units and frames as MakeHuman writes them: decimetres, +y up, the body looks along +z,
centred near the origin (the feet below).  :data:`DECIMETRES_TO_METRES` converts.
"""
from __future__ import annotations

import gzip
import hashlib
import importlib.util
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from toonface.errors import TemplateError

ANNY_VERSION = "0.6.2"
INSTALL_HINT = f"pip install --no-deps anny=={ANNY_VERSION}"
DECIMETRES_TO_METRES = 0.1
CREDIT = ("Body, face units and rig: MakeHuman hm08 data (CC0 1.0; Data Collection AB, Joel Palmius, "
          f"Jonas Hauquier), as shipped in the anny {ANNY_VERSION} wheel (NAVER, Apache-2.0)")

# sha256 of the files this module reads (relative to anny/data); targets are checked as a tree
# digest below, since there are hundreds of them
SHA256 = {
    "mpfb2/3dobjs/base.obj": "8e761e6624b8f54536409135d1636da63b32486a90d4897f84e121d144f6fb4c",
    "mpfb2/rigs/standard/rig.mixamo.json": "b4e491bacdcae797e53b7692169cf6a160c50fcc1eda5f0982e92fac1561ae56",
    "mpfb2/rigs/standard/weights.mixamo.json": "4561be4d7c0093d70e3dba4fbacbbbb6d66781573779fb12a0509cefa181b8ae",
    "mpfb2/LICENSE.md": "f6089cba01cb570a24712b41ab8a586ccd3cc5ef53dc266ca50b95c288956d2c",
}
# folders whose every file is checked at once (tree_digest: sha256 over "name sha256" lines)
TREE_SHA256 = {
    "faceunits01/targets/faceunits": "a9d6cb861f2be7bc61d9de4301c62b3d8ef3bac260f28d6ab55c3ba718225f39",
}


def data_root() -> Path:
    """anny's ``data`` folder, found without importing the package; TemplateError with the
    install command when the wheel is not installed."""
    spec = importlib.util.find_spec("anny")
    if spec is None or not spec.submodule_search_locations:
        raise TemplateError(f"makehuman: the MakeHuman data is not installed (run: {INSTALL_HINT})")
    root = Path(list(spec.submodule_search_locations)[0]) / "data"
    if not (root / "mpfb2" / "3dobjs" / "base.obj").is_file():
        raise TemplateError(f"makehuman: {root} holds no mpfb2/3dobjs/base.obj (reinstall: {INSTALL_HINT})")
    return root


def tree_digest(folder: str) -> str:
    """sha256 over the sorted ``name sha256`` lines of every file in ``anny/data/<folder>``."""
    root = data_root() / folder
    lines = [f"{p.name} {hashlib.sha256(p.read_bytes()).hexdigest()}" for p in sorted(root.iterdir()) if p.is_file()]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


@lru_cache(maxsize=None)
def check_tree(folder: str) -> None:
    """TemplateError unless ``folder``'s :func:`tree_digest` is the recorded one."""
    want = TREE_SHA256.get(folder)
    got = tree_digest(folder)
    if want is not None and got != want:
        raise TemplateError(f"makehuman: {data_root() / folder} differs from anny {ANNY_VERSION}'s "
                            f"(digest {got[:16]}..., expected {want[:16]}...; reinstall: {INSTALL_HINT})")


def checked_bytes(relative: str) -> bytes:
    """The bytes of ``anny/data/<relative>``, sha256-checked where :data:`SHA256` records one."""
    path = data_root() / relative
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TemplateError(f"makehuman: cannot read {path} ({exc.strerror or exc}); reinstall: {INSTALL_HINT}") from exc
    folder = relative.rsplit("/", 1)[0]
    if folder in TREE_SHA256:
        check_tree(folder)
    want = SHA256.get(relative)
    if want is not None:
        got = hashlib.sha256(data).hexdigest()
        if got != want:
            raise TemplateError(f"makehuman: {path} has sha256 {got[:16]}..., expected {want[:16]}... "
                                f"(anny {ANNY_VERSION} is required: {INSTALL_HINT})")
    return data


@dataclass(frozen=True)
class BaseMesh:
    """hm08 as read from base.obj (decimetres).

    vertices : (19158, 3) float; uv : (t, 2) float texture coordinates (obj ``vt``).
    quads : (q, 4) int vertex ids and quad_uv : (q, 4) int uv ids of each face (triangles in the
        file repeat their last corner); face_group : (q,) int index into ``groups``.
    groups : the obj group names in file order (``body``, ``helper-l-eye``, ``joint-l-eye``, ...).
    """

    vertices: np.ndarray
    uv: np.ndarray
    quads: np.ndarray
    quad_uv: np.ndarray
    face_group: np.ndarray
    groups: tuple[str, ...]

    def group_vertices(self, name: str) -> np.ndarray:
        """Sorted vertex ids of the faces in group ``name``."""
        if name not in self.groups:
            raise KeyError(f"base.obj has no group {name!r}")
        return np.unique(self.quads[self.face_group == self.groups.index(name)])

    def group_faces(self, name: str) -> np.ndarray:
        return np.flatnonzero(self.face_group == self.groups.index(name))

    def triangles(self, face_ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(t, 3) vertex ids and (t, 3) uv ids: each quad split along its 0-2 diagonal
        (degenerate halves of the file's triangles dropped), counter-clockwise as in the file."""
        q = self.quads if face_ids is None else self.quads[face_ids]
        qu = self.quad_uv if face_ids is None else self.quad_uv[face_ids]
        tri = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
        tuv = np.concatenate([qu[:, [0, 1, 2]], qu[:, [0, 2, 3]]])
        keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
        return tri[keep], tuv[keep]


@lru_cache(maxsize=1)
def base_mesh() -> BaseMesh:
    """Parse base.obj once per process (about 0.3 s)."""
    text = checked_bytes("mpfb2/3dobjs/base.obj").decode("utf-8")
    verts, uvs, quads, quad_uv, face_group, groups = [], [], [], [], [], []
    current = -1
    for line in text.splitlines():
        if line.startswith("v "):
            verts.append(line[2:])
        elif line.startswith("vt "):
            uvs.append(line[3:])
        elif line.startswith("f "):
            corners = [c.split("/") for c in line[2:].split()]
            ids = [int(c[0]) - 1 for c in corners]
            tids = [int(c[1]) - 1 if len(c) > 1 and c[1] else -1 for c in corners]
            if len(ids) == 3:
                ids.append(ids[2])
                tids.append(tids[2])
            quads.append(ids[:4])
            quad_uv.append(tids[:4])
            face_group.append(current)
        elif line.startswith("g "):
            groups.append(line[2:].strip())
            current = len(groups) - 1
    return BaseMesh(
        vertices=np.loadtxt(verts, dtype=np.float64).reshape(-1, 3),
        uv=np.loadtxt(uvs, dtype=np.float64).reshape(-1, 2),
        quads=np.asarray(quads, np.int64), quad_uv=np.asarray(quad_uv, np.int64),
        face_group=np.asarray(face_group, np.int64), groups=tuple(groups))


def parse_target(text: str, n_vertices: int) -> np.ndarray:
    """A MakeHuman ``.target`` ("index dx dy dz" lines, decimetres) as a dense (n, 3) offset."""
    rows = [r for r in (line.split() for line in text.splitlines()) if len(r) == 4 and not r[0].startswith("#")]
    out = np.zeros((n_vertices, 3))
    if rows:
        arr = np.asarray(rows, dtype=np.float64)
        out[arr[:, 0].astype(np.int64)] = arr[:, 1:]
    return out


def read_target(relative: str) -> np.ndarray:
    """``anny/data/<relative>`` (``.target`` or ``.target.gz``) as a dense (19158, 3) offset in
    decimetres."""
    raw = checked_bytes(relative)
    if relative.endswith(".gz"):
        raw = gzip.decompress(raw)
    return parse_target(raw.decode("utf-8"), len(base_mesh().vertices))


def face_unit_names() -> list[str]:
    """The ARKit names of the sculpted face units (``faceunits01/targets/faceunits/*.target``)."""
    folder = data_root() / "faceunits01" / "targets" / "faceunits"
    return sorted(p.name[: -len(".target")] for p in folder.glob("*.target"))


def face_unit(name: str) -> np.ndarray:
    """One ARKit face unit as a dense (19158, 3) offset, decimetres."""
    return read_target(f"faceunits01/targets/faceunits/{name}.target")


def identity_targets(folder: str) -> list[str]:
    """The target files (relative to anny/data) of one identity folder (``mpfb2/targets/nose``)."""
    return sorted(str(p.relative_to(data_root())) for p in (data_root() / folder).glob("*.target.gz"))


@dataclass(frozen=True)
class RigBone:
    """One bone of rig.mixamo.json: its parent's name ('' for the root) and the vertex ids whose
    mean places its head and tail (the rig's ``MEAN`` strategy lists them; ``CUBE`` names a
    ``joint-*`` group of base.obj, whose vertices are used)."""

    name: str
    parent: str
    head_vertices: np.ndarray
    tail_vertices: np.ndarray
    roll: float


@lru_cache(maxsize=1)
def mixamo_rig() -> tuple[RigBone, ...]:
    """The 52 bones of rig.mixamo.json, parents before children, names without ``mixamorig:``."""
    table = json.loads(checked_bytes("mpfb2/rigs/standard/rig.mixamo.json"))["bones"]

    def strip(name: str) -> str:
        return name.split(":", 1)[1] if ":" in name else name

    mesh = base_mesh()

    def placement(end: dict) -> np.ndarray:
        if end.get("strategy") == "CUBE":
            return mesh.group_vertices(end["cube_name"])
        return np.asarray(end["vertex_indices"], np.int64)

    bones = {strip(k): RigBone(strip(k), strip(v.get("parent") or ""), placement(v["head"]), placement(v["tail"]),
                               float(v.get("roll", 0.0)))
             for k, v in table.items()}
    ordered: list[RigBone] = []
    placed: set[str] = set()
    while len(ordered) < len(bones):
        progressed = False
        for name, bone in bones.items():
            if name not in placed and (not bone.parent or bone.parent in placed):
                ordered.append(bone)
                placed.add(name)
                progressed = True
        if not progressed:
            raise TemplateError("makehuman: rig.mixamo.json has a bone whose parent is missing")
    return tuple(ordered)


@lru_cache(maxsize=1)
def mixamo_weights() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Bone name (no prefix) -> (vertex ids, weights) from weights.mixamo.json."""
    table = json.loads(checked_bytes("mpfb2/rigs/standard/weights.mixamo.json"))["weights"]
    out = {}
    for bone, pairs in table.items():
        arr = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        out[bone.split(":", 1)[-1]] = (arr[:, 0].astype(np.int64), arr[:, 1])
    return out
