"""Hair as geometry (issue 14): the photo's hair region (fit/hair.py) as a shell over the
MakeHuman head (fit/hair_shell.py, templates/makehuman/hair.py), in the glb, obj and renders.

One MakeHuman avatar of the sample portrait (512 px, the default toon style) is made for the
whole module; the checks reuse it.  Needs the MakeHuman data and MediaPipe; skips naming what
is missing.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import khronos_report, needs_gl
from hair_helpers import HairBodyCrossings, makehuman_avatar

from toonface.fit.hair import segment_hair
from toonface.landmarks import topology as mpt

IOU_MIN = 0.75          # the sample's visible hair vs its segmented region (measured 0.88)


@pytest.fixture(scope="module")
def built():
    import toonface
    from toonface.pipeline import Options, fit_face

    image = toonface.sample_portrait(512)
    avatar, model = makehuman_avatar(image)
    opt = Options(template="makehuman")
    fit = fit_face(image, opt)        # the observation the hair was segmented on (warped landmarks)
    return avatar, fit, model


def _ray_hits(origins: np.ndarray, targets: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k,) bool: whether the ray from each origin through its target meets a triangle beyond
    the target (Moller-Trumbore, all rays against all triangles in chunks)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    e1, e2 = b - a, c - a
    hit = np.zeros(len(origins), bool)
    for s in range(0, len(origins), 64):
        o = origins[s:s + 64, None, :]
        d = targets[s:s + 64, None, :] - o                       # t = 1 at the target
        p = np.cross(d, e2[None])
        det = np.einsum("rfk,fk->rf", p, e1)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = o - a[None]
        u = np.einsum("rfk,rfk->rf", tv, p) * inv
        q = np.cross(tv, e1[None])
        v = np.einsum("rk,rfk->rf", d[:, 0], q) * inv
        t = np.einsum("fk,rfk->rf", e2, q) * inv
        hit[s:s + 64] = (ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1.0)).any(axis=1)
    return hit


def _scalp(avatar, model) -> np.ndarray:
    """Head-skin vertex ids of the scalp: above the forehead's top landmark at the front, above
    the brows' height at the back (the region any haircut but a bald head covers)."""
    v = avatar.vertices
    head = np.zeros(len(v), bool)
    head[model.parts["head"]] = True
    lv = model.landmark_vertices
    forehead_y = v[lv[10], 1]
    brow_y = v[lv[np.concatenate([mpt.RIGHT_BROW, mpt.LEFT_BROW])], 1].max()
    z = v[:, 2]
    zf, zb = v[lv[10], 2], z[head].min()
    t = np.clip((z - zb) / (zf - zb), 0.0, 1.0)
    line = brow_y + 0.02 + (forehead_y + 0.01 - brow_y - 0.02) * t
    return np.flatnonzero(head & (v[:, 1] > line))


def test_hair_covers_the_scalp(built):
    avatar, fit, model = built
    hair = avatar.hair
    assert hair is not None and len(hair.faces) > 1000
    assert hair.joint == "Head"
    sk = avatar.skeleton
    eyes = np.array([sk.positions[sk.index(n)] for n in ("LeftEye", "RightEye")])
    centre = np.array([0.0, eyes[:, 1].mean(), avatar.vertices[model.parts["head"], 2].mean()])
    scalp = _scalp(avatar, model)
    assert len(scalp) > 100
    covered = _ray_hits(np.tile(centre, (len(scalp), 1)), avatar.vertices[scalp], hair.vertices, hair.faces)
    assert covered.mean() > 0.97, f"{(~covered).sum()} of {len(scalp)} scalp vertices bare"
    # the face stays bare: no hair in front of the eyes, nose or mouth
    lv = model.landmark_vertices
    face = lv[[1, 4, 13, 14, 159, 386, 152]]
    assert not _ray_hits(np.tile(centre, (len(face), 1)), avatar.vertices[face], hair.vertices, hair.faces).any()
    # the photo's brown, a little shaded
    assert np.abs(np.median(hair.texture.reshape(-1, 3), axis=0) - hair.colour).max() < 40
    assert 60 < hair.colour[0] < 200 and hair.colour[0] > hair.colour[2]


@needs_gl
def test_front_outline_follows_the_photo(built):
    from toonface.render.gl import image_view, render_meshes

    avatar, fit, model = built
    region = segment_hair(fit.pixels, fit.observation.landmarks, fit.observation.person_mask)
    assert region is not None
    h, w = fit.pixels.shape[:2]
    black, white = np.zeros((2, 2, 3), np.uint8), np.full((2, 2, 3), 255, np.uint8)
    hair = avatar.hair
    rgb, _ = render_meshes([(avatar.vertices, avatar.faces, avatar.texture.uv, black),
                            (hair.vertices, hair.faces, hair.uv, white)],
                           image_view(avatar.camera, (w, h)), (w, h), background=(0, 0, 0), samples=1)
    seen = rgb[..., 0] > 127
    iou = (seen & region.mask).sum() / (seen | region.mask).sum()
    assert iou > IOU_MIN, iou


def test_bald_portrait_gets_no_hair(built):
    """The same portrait with its hair painted in its skin colour: no region, no hair mesh; and
    the hair mesh follows the cartoon's drawn hair (none drawn, none made)."""
    from toonface.templates.base import AvatarParts
    from toonface.templates.makehuman.hair import makehuman_hair

    avatar, fit, model = built
    region = segment_hair(fit.pixels, fit.observation.landmarks, fit.observation.person_mask)
    lm = fit.observation.landmarks[:, :2]
    x0, y0 = lm[mpt.RIGHT_EYE_LOWER].min(axis=0)
    cheek = fit.pixels[int(y0) + 12:int(y0) + 30, int(x0):int(x0) + 20].reshape(-1, 3)
    bald = fit.pixels.copy()
    bald[region.mask] = np.median(cheek, axis=0).astype(np.uint8)
    assert segment_hair(bald, fit.observation.landmarks, fit.observation.person_mask) is None
    parts = AvatarParts(avatar.vertices, avatar.faces, avatar.texture, avatar.expressions, avatar.eyeballs,
                        skeleton=avatar.skeleton, skin=avatar.skin)
    # the segmentation of the bald image (as --style none has it), and a cartoon that drew no hair
    assert fit.observation.hair_mask is not None and fit.observation.hair_mask.any()
    assert makehuman_hair(model, parts, avatar.camera, bald, replace(fit.observation, hair_mask=None)) is None
    no_hair = replace(fit.observation, hair_mask=np.zeros_like(fit.observation.hair_mask))
    assert makehuman_hair(model, parts, avatar.camera, fit.pixels, no_hair) is None
    assert makehuman_hair(model, parts, avatar.camera, fit.pixels, fit.observation) is not None


def test_hair_never_crosses_the_face_in_any_shape(built):
    """Rest, each of the 52 ARKit shapes and 15 visemes at full weight, and the brows all raised
    at once: no edge of the hair passes through the body's triangles, nor one of the body's
    through the hair's; the same hair pulled 2 cm towards the head's centre does cross (the
    check can fail)."""
    avatar, fit, model = built
    hair = avatar.hair
    hv, hf = np.asarray(hair.vertices, np.float64), np.asarray(hair.faces)
    lo, hi = hv.min(axis=0) - 0.05, hv.max(axis=0) + 0.05
    near = np.all((avatar.vertices > lo) & (avatar.vertices < hi), axis=1)
    body_f = avatar.faces[near[avatar.faces].all(axis=1)]
    names = list(avatar.expressions)
    assert len(names) == 67
    poses = [{}] + [{k: 1.0} for k in names] + [{k: 1.0 for k in names if k.startswith("brow")}]
    count = HairBodyCrossings(len(avatar.vertices), body_f, hf)
    crossings = {}
    for weights in poses:
        n = count(np.asarray(avatar.pose(weights), np.float64), hv)
        if n:
            crossings[",".join(weights) or "rest"] = n
    assert not crossings, crossings
    centre = hv.mean(axis=0)
    sunk = hv - 0.02 * (hv - centre) / np.linalg.norm(hv - centre, axis=1, keepdims=True)
    assert count(np.asarray(avatar.vertices, np.float64), sunk) > 0


def test_glb_has_a_valid_skinned_hair_node_and_obj_a_hair_object(built, tmp_path):
    import pygltflib

    avatar, fit, model = built
    avatar.save(tmp_path / "out", preview=False)
    glb = tmp_path / "out" / "avatar.glb"
    g = pygltflib.GLTF2().load_binary(str(glb))
    node = next(n for n in g.nodes if n.name == "Hair")
    mesh = g.meshes[node.mesh]
    assert node.skin == 0 and not mesh.primitives[0].targets
    joints = g.skins[0].joints
    head = next(i for i, n in enumerate(g.nodes) if n.name == "Head")
    assert mesh.primitives[0].attributes.JOINTS_0 is not None
    assert head in joints
    assert g.accessors[mesh.primitives[0].attributes.POSITION].count == len(avatar.hair.vertices)
    root = g.nodes[g.scenes[0].nodes[0]]
    assert g.nodes.index(node) in root.children
    report = khronos_report(glb, timeout=120)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    from toonface.avatar_import import load_glb

    back = load_glb(glb).hair
    assert back is not None and back.joint == "Head"
    np.testing.assert_allclose(back.vertices, avatar.hair.vertices, atol=1e-6)
    obj = (tmp_path / "out" / "avatar.obj").read_text()
    assert "o Hair" in obj and (tmp_path / "out" / "hair.png").is_file()


@needs_gl
def test_preview_and_animate_frames_show_the_hair(built):
    """The hair is in every render: the preview's front panel and an animate frame with the head
    turned (the hair turning with it) differ from the same avatar without hair, in its colour."""
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from toonface.apps.animate import head_turn, render_turned
    from toonface.render.gl import orbit_view, preview_frame, render_avatar

    avatar, fit, model = built
    bald = replace(avatar, hair=None)
    view = orbit_view(preview_frame(avatar), 0.0, 0.0, size=(128, 128), margin=0.06)
    with_hair = render_avatar(avatar, view, (128, 128), samples=1)[1]
    without = render_avatar(bald, view, (128, 128), samples=1)[1]
    assert with_hair.sum() > without.sum() * 1.05       # the hair adds to the silhouette
    turn = head_turn(avatar)
    assert len(turn.framed) >= len(avatar.hair.vertices)
    rot = Rotation.from_euler("y", 30, degrees=True).as_matrix()
    frame = render_turned(avatar, turn, view, 128, avatar.weights_array(None), rot, (255, 255, 255), 1)
    plain = render_turned(bald, head_turn(bald), view, 128, bald.weights_array(None), rot, (255, 255, 255), 1)
    changed = np.abs(frame.astype(int) - plain.astype(int)).sum(axis=2) > 30
    assert changed.sum() > 200
    colour = np.median(frame[changed].reshape(-1, 3), axis=0)
    assert np.abs(colour - avatar.hair.colour).max() < 60
