"""glTF / OBJ export of a synthetic Avatar: round trips, morph targets, validator, atomicity."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pygltflib as gl
import pytest
import trimesh
from conftest import validator_command

from toonface.avatar import Avatar
from toonface.errors import OutputError
from toonface.io.gltf_write import read_glb_summary, vertex_normals, write_glb
from toonface.io.obj_write import write_obj
from toonface.types import Eyeball, Pose, Texture

EXPRESSIONS = ("eyeBlinkLeft", "jawOpen", "cheekPuff")  # local (5%), global, all zero

_GLTF_DTYPES = {
    gl.FLOAT: np.float32,
    gl.UNSIGNED_BYTE: np.uint8,
    gl.UNSIGNED_SHORT: np.uint16,
    gl.UNSIGNED_INT: np.uint32,
}
_GLTF_WIDTH = {gl.SCALAR: 1, gl.VEC2: 2, gl.VEC3: 3, gl.VEC4: 4}


# -- synthetic avatar -------------------------------------------------------------------------
def _face_grid(nx: int = 40, ny: int = 36) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A spherical cap looking along +z: vertices (nx*ny, 3), faces CCW from +z, uv top-left."""
    xs = np.linspace(-0.07, 0.07, nx)
    ys = np.linspace(-0.09, 0.09, ny)
    x, y = np.meshgrid(xs, ys)  # (ny, nx), row j = y
    z = np.sqrt(0.15**2 - x**2 - y**2) - 0.1
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    a = (j * nx + i).ravel()
    b, c, d = a + 1, a + nx + 1, a + nx
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    uv = np.column_stack([(x.ravel() + 0.07) / 0.14, 1.0 - (y.ravel() + 0.09) / 0.18])  # v down
    return vertices, faces, uv


def _eyeball(side: str, center: np.ndarray, rng: np.random.Generator) -> Eyeball:
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.012)
    unit = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    uv = np.column_stack([0.5 + np.arctan2(unit[:, 0], unit[:, 2]) / (2 * np.pi), np.arccos(unit[:, 1]) / np.pi])
    return Eyeball(
        side=side,
        center=center,
        radius=0.012,
        vertices=sphere.vertices + center,
        faces=np.asarray(sphere.faces),
        uv=uv,
        texture=rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
    )


def _expressions(vertices: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = vertices.shape[0]
    local = np.zeros((n, 3))
    moved = rng.choice(n, size=n // 20, replace=False)  # 5% of the vertices
    local[moved] = rng.normal(0, 0.002, (moved.size, 3))
    jaw = np.column_stack([np.zeros(n), -0.01 * (0.09 - vertices[:, 1]), 0.001 * np.ones(n)])  # every vertex
    return {EXPRESSIONS[0]: local, EXPRESSIONS[1]: jaw, EXPRESSIONS[2]: np.zeros((n, 3))}


def make_avatar(*, expressions: bool = True, seed: int = 0) -> Avatar:
    rng = np.random.default_rng(seed)
    vertices, faces, uv = _face_grid()
    eyes = (
        _eyeball("left", np.array([0.03, 0.02, 0.04]), rng),
        _eyeball("right", np.array([-0.03, 0.02, 0.04]), rng),
    )
    return Avatar(
        name="synthetic",
        vertices=vertices,
        faces=faces,
        texture=Texture(uv=uv, image=rng.integers(0, 256, (32, 24, 3), dtype=np.uint8)),
        eyeballs=eyes,
        camera=Pose(rotation=np.eye(3), scale=1000.0, translation=np.zeros(3)),
        input_image=np.zeros((8, 8, 3), np.uint8),
        landmarks68=np.zeros((68, 2)),
        landmarks478=np.zeros((478, 2)),
        expressions=_expressions(vertices, rng) if expressions else {},
    )


# -- independent glTF accessor decoding -------------------------------------------------------
def _view_array(g: gl.GLTF2, blob: bytes, view: int, offset: int, dtype, count: int, width: int) -> np.ndarray:
    bv = g.bufferViews[view]
    assert bv.byteStride in (None, 0), "tightly packed views expected"
    start = (bv.byteOffset or 0) + (offset or 0)
    assert start % 4 == 0, "bufferView data must start on a 4-byte boundary"
    arr = np.frombuffer(blob, dtype=dtype, count=count * width, offset=start)
    return arr.reshape(count, width) if width > 1 else arr


def decode_accessor(g: gl.GLTF2, index: int) -> np.ndarray:
    """Values of accessor ``index`` (dense or sparse), written independently of the exporter."""
    acc = g.accessors[index]
    blob = g.binary_blob()
    dtype, width = _GLTF_DTYPES[acc.componentType], _GLTF_WIDTH[acc.type]
    if acc.bufferView is None:
        out = np.zeros((acc.count, width) if width > 1 else acc.count, dtype=dtype)
    else:
        out = _view_array(g, blob, acc.bufferView, acc.byteOffset, dtype, acc.count, width).copy()
    if acc.sparse is not None:
        sp = acc.sparse
        idx_dtype = _GLTF_DTYPES[sp.indices.componentType]
        idx = _view_array(g, blob, sp.indices.bufferView, sp.indices.byteOffset, idx_dtype, sp.count, 1)
        assert np.all(np.diff(idx.astype(np.int64)) > 0), "sparse indices must strictly increase"
        out[idx] = _view_array(g, blob, sp.values.bufferView, sp.values.byteOffset, dtype, sp.count, width)
    return out


@pytest.fixture(scope="module")
def avatar() -> Avatar:
    return make_avatar()


@pytest.fixture(scope="module")
def glb(avatar: Avatar, tmp_path_factory) -> Path:
    return write_glb(avatar, tmp_path_factory.mktemp("glb") / "avatar.glb")


@pytest.fixture(scope="module")
def gltf(glb: Path) -> gl.GLTF2:
    return gl.GLTF2().load_binary(str(glb))


def _node(g: gl.GLTF2, name: str) -> gl.Node:
    return next(n for n in g.nodes if n.name == name)


def _target(target, attribute: str) -> int:
    """Accessor index of a morph target attribute (pygltflib loads targets as dicts)."""
    return target[attribute] if isinstance(target, dict) else getattr(target, attribute)


def _face_primitive(g: gl.GLTF2) -> gl.Primitive:
    return g.meshes[_node(g, "face").mesh].primitives[0]


# -- glTF -------------------------------------------------------------------------------------
def test_glb_structure(gltf: gl.GLTF2, glb: Path):
    root = gltf.nodes[gltf.scenes[gltf.scene].nodes[0]]
    assert len(gltf.scenes) == 1 and root.name == "toonface_head"
    assert [gltf.nodes[i].name for i in root.children] == ["face", "eye_left", "eye_right"]
    assert gltf.asset.generator.startswith("toonface ")
    raw = glb.read_bytes()
    assert raw[:4] == b"glTF" and len(raw) % 4 == 0
    assert gltf.buffers[0].byteLength % 4 == 0
    assert all(bv.byteOffset % 4 == 0 for bv in gltf.bufferViews)
    mat = gltf.materials[_face_primitive(gltf).material]
    assert mat.pbrMetallicRoughness.metallicFactor == 0.0
    assert mat.pbrMetallicRoughness.roughnessFactor == pytest.approx(0.8)
    img = gltf.images[gltf.textures[mat.pbrMetallicRoughness.baseColorTexture.index].source]
    assert img.mimeType == "image/png" and img.bufferView is not None and img.uri is None
    sampler = gltf.samplers[gltf.textures[0].sampler]
    assert sampler.wrapS == sampler.wrapT == gl.CLAMP_TO_EDGE and sampler.magFilter == gl.LINEAR


def test_glb_face_round_trip(gltf: gl.GLTF2, avatar: Avatar):
    prim = _face_primitive(gltf)
    pos = decode_accessor(gltf, prim.attributes.POSITION)
    np.testing.assert_allclose(pos, avatar.vertices.astype(np.float32), atol=0, rtol=0)
    acc = gltf.accessors[prim.attributes.POSITION]
    np.testing.assert_array_equal(acc.min, pos.min(axis=0))
    np.testing.assert_array_equal(acc.max, pos.max(axis=0))
    np.testing.assert_allclose(decode_accessor(gltf, prim.attributes.TEXCOORD_0), avatar.texture.uv, atol=1e-7)
    normals = decode_accessor(gltf, prim.attributes.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert np.all(normals[:, 2] > 0.4), "a cap looking along +z has outward normals towards +z"
    idx = decode_accessor(gltf, prim.indices).reshape(-1, 3)
    np.testing.assert_array_equal(idx, avatar.faces)
    # the texture decodes back to the same pixels
    from io import BytesIO

    from PIL import Image

    mat = gltf.materials[prim.material]
    image = gltf.images[gltf.textures[mat.pbrMetallicRoughness.baseColorTexture.index].source]
    bv = gltf.bufferViews[image.bufferView]
    png = gltf.binary_blob()[bv.byteOffset : bv.byteOffset + bv.byteLength]
    np.testing.assert_array_equal(np.asarray(Image.open(BytesIO(png))), avatar.texture.image)


def test_glb_morph_targets(gltf: gl.GLTF2, avatar: Avatar):
    mesh = gltf.meshes[_node(gltf, "face").mesh]
    prim = mesh.primitives[0]
    assert mesh.extras["targetNames"] == list(EXPRESSIONS)
    assert prim.extras["targetNames"] == list(EXPRESSIONS)
    assert mesh.weights == [0.0] * len(EXPRESSIONS)
    assert len(prim.targets) == len(EXPRESSIONS)
    neutral_normals = vertex_normals(avatar.vertices, avatar.faces)
    for name, target in zip(EXPRESSIONS, prim.targets):
        disp = avatar.expressions[name]
        dpos = decode_accessor(gltf, _target(target, "POSITION"))
        np.testing.assert_allclose(dpos, disp.astype(np.float32), atol=0, rtol=0, err_msg=name)
        acc = gltf.accessors[_target(target, "POSITION")]
        np.testing.assert_array_equal(acc.min, dpos.min(axis=0), err_msg=name)
        np.testing.assert_array_equal(acc.max, dpos.max(axis=0), err_msg=name)
        posed_normals = vertex_normals(avatar.vertices + disp, avatar.faces)
        dnrm = decode_accessor(gltf, _target(target, "NORMAL"))
        np.testing.assert_allclose(dnrm, posed_normals - neutral_normals, atol=2e-6, err_msg=name)
    sparse = [gltf.accessors[_target(t, "POSITION")].sparse is not None for t in prim.targets]
    assert sparse == [True, False, True], "local and empty shapes sparse, the global one dense"
    local = gltf.accessors[_target(prim.targets[0], "POSITION")].sparse
    assert local.count == np.count_nonzero(np.any(avatar.expressions[EXPRESSIONS[0]] != 0, axis=1))


def test_glb_eye_nodes(gltf: gl.GLTF2, avatar: Avatar):
    for eye in avatar.eyeballs:
        node = _node(gltf, f"eye_{eye.side}")
        np.testing.assert_allclose(node.translation, eye.center)
        assert node.rotation is None and node.matrix is None
        prim = gltf.meshes[node.mesh].primitives[0]
        local = decode_accessor(gltf, prim.attributes.POSITION)
        np.testing.assert_allclose(local, eye.vertices - eye.center, atol=1e-7)
        np.testing.assert_allclose(np.linalg.norm(local, axis=1), eye.radius, rtol=1e-5)
        assert prim.material != _face_primitive(gltf).material
        assert gltf.materials[prim.material].pbrMetallicRoughness.baseColorTexture.index != 0


def test_glb_loads_in_trimesh(glb: Path, avatar: Avatar):
    scene = trimesh.load(glb, force="scene", process=False)
    assert {"face", "eye_left", "eye_right"} <= set(scene.graph.nodes)
    face_geom = scene.geometry[scene.graph["face"][1]]
    assert len(face_geom.vertices) == len(avatar.vertices)
    np.testing.assert_allclose(face_geom.vertices, avatar.vertices, atol=1e-6)
    # trimesh stores UVs with OBJ's bottom-left origin
    uv = avatar.texture.uv
    np.testing.assert_allclose(face_geom.visual.uv, np.column_stack([uv[:, 0], 1 - uv[:, 1]]), atol=1e-6)
    for eye in avatar.eyeballs:
        transform, geom_name = scene.graph[f"eye_{eye.side}"]
        np.testing.assert_allclose(transform[:3, 3], eye.center, atol=1e-7)
        world = trimesh.transform_points(scene.geometry[geom_name].vertices, transform)
        np.testing.assert_allclose(world, eye.vertices, atol=1e-6)


def test_glb_summary_and_no_expressions(tmp_path: Path, glb: Path, avatar: Avatar):
    summary = read_glb_summary(glb)
    assert summary["children"] == ["face", "eye_left", "eye_right"]
    assert summary["target_names"] == list(EXPRESSIONS)
    assert summary["vertex_count"] == len(avatar.vertices)
    np.testing.assert_allclose(summary["eye_translations"]["eye_right"], avatar.eyeballs[1].center)

    plain = write_glb(make_avatar(expressions=False), tmp_path / "plain.glb")
    g = gl.GLTF2().load_binary(str(plain))
    mesh = g.meshes[_node(g, "face").mesh]
    assert not mesh.primitives[0].targets and not mesh.weights
    assert read_glb_summary(plain)["target_names"] == []


@pytest.mark.parametrize("with_expressions", [True, False])
def test_khronos_validator(tmp_path: Path, with_expressions: bool):
    cmd = validator_command()
    path = write_glb(make_avatar(expressions=with_expressions), tmp_path / "avatar.glb")
    proc = subprocess.run(cmd + [str(path)], capture_output=True, text=True, timeout=120)
    assert proc.stdout, proc.stderr
    report = json.loads(proc.stdout)
    issues = report["issues"]
    problems = [m for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0, json.dumps(problems, indent=1)
    assert proc.returncode == 0, proc.stderr
    assert issues["numWarnings"] == 0, json.dumps(problems, indent=1)
    info = report["info"]
    assert info["animationCount"] == 0 and info["materialCount"] == 3
    assert info["hasMorphTargets"] is with_expressions


def test_validator_script_fails_on_bad_file(tmp_path: Path):
    cmd = validator_command()
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 12)
    proc = subprocess.run(cmd + [str(bad)], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0


# -- OBJ --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def obj(avatar: Avatar, tmp_path_factory) -> Path:
    return write_obj(avatar, tmp_path_factory.mktemp("obj") / "avatar.obj")


def test_obj_files(obj: Path):
    names = sorted(p.name for p in obj.parent.iterdir())
    assert names == ["avatar.mtl", "avatar.obj", "avatar_texture.png", "eye_left.png", "eye_right.png"]
    text = obj.read_text()
    assert "mtllib avatar.mtl" in text
    for keyword in ("o", "usemtl"):
        found = [line.split()[1] for line in text.splitlines() if line.startswith(keyword + " ")]
        assert found == ["face", "eye_left", "eye_right"], keyword
    mtl = obj.with_suffix(".mtl").read_text()
    assert "map_Kd avatar_texture.png" in mtl and "map_Kd eye_left.png" in mtl and "map_Kd eye_right.png" in mtl


def test_obj_contents(obj: Path, avatar: Avatar):
    lines = obj.read_text().splitlines()

    def rows(prefix: str) -> np.ndarray:
        return np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith(prefix + " ")])

    n_face = len(avatar.vertices)
    all_vertices = np.concatenate([avatar.vertices] + [e.vertices for e in avatar.eyeballs])
    all_uv = np.concatenate([avatar.texture.uv] + [e.uv for e in avatar.eyeballs])
    np.testing.assert_allclose(rows("v"), all_vertices, atol=1e-7)
    np.testing.assert_allclose(rows("vt")[:, 0], all_uv[:, 0], atol=1e-6)
    np.testing.assert_allclose(rows("vt")[:, 1], 1.0 - all_uv[:, 1], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rows("vn"), axis=1), 1.0, atol=1e-5)
    faces = [[[int(i) for i in c.split("/")] for c in ln.split()[1:]] for ln in lines if ln.startswith("f ")]
    faces = np.array(faces)  # (g, 3, 3): v/vt/vn
    assert np.all(faces[..., 0] == faces[..., 1]) and np.all(faces[..., 0] == faces[..., 2])
    np.testing.assert_array_equal(faces[: len(avatar.faces), :, 0] - 1, avatar.faces)
    left = avatar.eyeballs[0]
    left_rows = faces[len(avatar.faces) : len(avatar.faces) + len(left.faces), :, 0]
    np.testing.assert_array_equal(left_rows - 1 - n_face, left.faces)
    assert faces.min() == 1 and faces.max() == len(all_vertices)


def test_obj_loads_in_trimesh(obj: Path, avatar: Avatar):
    scene = trimesh.load(obj, force="scene", process=False)
    assert set(scene.geometry) == {"face", "eye_left", "eye_right"}
    face = scene.geometry["face"]
    assert len(face.vertices) == len(avatar.vertices)
    np.testing.assert_allclose(face.vertices, avatar.vertices, atol=1e-6)
    for eye in avatar.eyeballs:
        geom = scene.geometry[f"eye_{eye.side}"]
        np.testing.assert_allclose(geom.vertices, eye.vertices, atol=1e-6)
        np.testing.assert_allclose(geom.visual.uv[:, 1], 1.0 - eye.uv[:, 1], atol=1e-6)
    # trimesh keeps OBJ's bottom-left origin: it must read back the glTF v flipped
    np.testing.assert_allclose(face.visual.uv[:, 0], avatar.texture.uv[:, 0], atol=1e-6)
    np.testing.assert_allclose(face.visual.uv[:, 1], 1.0 - avatar.texture.uv[:, 1], atol=1e-6)
    image = face.visual.material.image
    assert image is not None and image.size == (24, 32)


# -- failures leave nothing behind ------------------------------------------------------------
def test_write_into_missing_directory_raises_output_error(tmp_path: Path, avatar: Avatar):
    target = tmp_path / "does-not-exist" / "avatar.glb"
    with pytest.raises(OutputError, match="does-not-exist"):
        write_glb(avatar, target)
    with pytest.raises(OutputError, match="does-not-exist"):
        write_obj(avatar, target.with_suffix(".obj"))
    assert not target.parent.exists()


def test_failed_export_keeps_previous_file(tmp_path: Path, avatar: Avatar):
    target = tmp_path / "avatar.glb"
    write_glb(avatar, target)
    before = target.read_bytes()
    broken = make_avatar()
    broken.expressions = {"jawOpen": np.zeros((3, 3))}  # wrong shape: building the file fails
    with pytest.raises(ValueError, match="jawOpen"):
        write_glb(broken, target)
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["avatar.glb"], "no temporary file left behind"


def test_avatar_save_writes_both_formats(tmp_path: Path, avatar: Avatar):
    out = avatar.save(tmp_path / "out", preview=False)
    names = set(os.listdir(out))
    assert {"avatar.glb", "avatar.obj", "avatar.mtl", "avatar_texture.png", "report.json"} <= names
    assert read_glb_summary(out / "avatar.glb")["target_names"] == list(EXPRESSIONS)
