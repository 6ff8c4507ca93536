"""MakeHuman avatar pieces: body cuts, skeleton frames, skin, visemes, the skinned glb (validator,
round trip through load_glb)."""
from __future__ import annotations

import json

import numpy as np
import pygltflib as gl
import pytest
from conftest import khronos_report

from toonface.avatar_import import load_glb
from toonface.fit.visemes import VISEME_NAMES, VISEMES, viseme_mixes, viseme_shapes
from toonface.io.gltf_write import write_glb
from toonface.landmarks.topology import ARKIT_NAMES
from toonface.pipeline import neutral_avatar
from toonface.templates.makehuman.body import HIPS_POSE_HEIGHT_M, KINDS, build_body, hm08_to_metres
from toonface.templates.makehuman.data import base_mesh, face_unit
from toonface.templates.makehuman.skeleton import build_skeleton, build_skin, joint_names

TALKINGHEAD_BONES = (
    ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftEye", "RightEye"]
    + [f"{s}{b}" for s in ("Left", "Right") for b in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot",
                                                       "ToeBase")]
    + [f"{s}Hand{f}{i}" for s in ("Left", "Right") for f in ("Thumb", "Index", "Middle", "Ring", "Pinky")
       for i in (1, 2, 3)])


def _welded_boundary_edges(body, face_ids) -> int:
    """Boundary edges of the given faces once split uv-seam copies are welded by source."""
    key = np.where(body.source >= 0, body.source, 10**6 + np.arange(len(body.source)))
    f = key[body.faces[face_ids]]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts == 1).sum())


@pytest.mark.parametrize("kind", KINDS)
def test_body_is_closed_metric_and_on_the_floor(kind):
    body = build_body(kind)
    if kind == "full":
        assert body.vertices.min(axis=0)[1] == pytest.approx(0.0, abs=3e-3)   # feet at y = 0
    else:  # the floor marker: 1 m under the hips, where TalkingHead's poses put its floor
        hips_y = body.vertices[body.parts["floor"], 1].max() + HIPS_POSE_HEIGHT_M
        assert body.vertices.min(axis=0)[1] == body.vertices[body.parts["floor"], 1].min()
        assert 0.85 < hips_y < 1.0
        assert body.vertices[body.parts["skin"], 1].min() > 1.0              # the bust itself is above the hips
    assert 1.6 < body.vertices[:, 1].max() < 1.75                             # MakeHuman's mean height, metres
    assert _welded_boundary_edges(body, body.face_parts["skin"]) == 0          # the cut is capped
    assert ((body.uv >= 0) & (body.uv <= 1)).all()
    for part in ("skin", "eye_left", "eye_right", "eyes", "lower_teeth", "upper_teeth", "tongue", "eyelashes"):
        assert len(body.parts[part]), part
    assert np.allclose(body.place(hm08_to_metres(base_mesh().vertices)), body.vertices)
    left = body.vertices[body.parts["eye_left"]]
    assert left[:, 0].min() > 0 and np.linalg.norm(left - body.eye_centres["left"], axis=1) == pytest.approx(
        body.eye_radius["left"])
    assert 0.010 < body.eye_radius["left"] < 0.014
    if kind != "full":
        assert len(body.cap_loops) >= 1
        cut = body.vertices[body.parts["cap"], 1]
        assert cut.max() - cut.min() < 1e-9                                   # flat cut on the mean body


def test_body_offsets_follow_face_units():
    body = build_body("bust")
    jaw = face_unit("jawOpen") * 0.1
    d = body.offsets(jaw)
    skin = body.parts["skin"]
    src = body.source[skin]
    assert np.allclose(d[skin][src >= 0], jaw[src[src >= 0]])
    assert np.abs(d[body.parts["lower_teeth"]]).max() > 0.005                 # the teeth open with the jaw


def test_skeleton_frames_and_skin():
    hm = hm08_to_metres(base_mesh().vertices)
    sk = build_skeleton(hm)
    assert set(TALKINGHEAD_BONES) <= set(sk.names) and sk.names == joint_names() and len(sk.names) == 54
    assert all(p < i for i, p in enumerate(sk.parents))
    r = sk.rotations
    assert np.allclose(np.einsum("jab,jac->jbc", r, r), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1.0)
    # local +y runs towards the child (Blender / Ready Player Me convention)
    forearm, hand = sk.index("LeftForeArm"), sk.index("LeftHand")
    along = sk.positions[hand] - sk.positions[forearm]
    assert np.dot(r[forearm][:, 1], along / np.linalg.norm(along)) > 0.99
    assert r[sk.index("Head")][1, 1] > 0.95 and r[sk.index("Head")][2, 2] > 0.9   # head: y up, z forward
    assert sk.positions[sk.index("LeftEye")][0] > 0.02 > -0.02 > sk.positions[sk.index("RightEye")][0]
    # a fitted (here: moved) body moves its joints with it; the frames stay
    moved = build_skeleton(hm + [0.01, 0.0, 0.05])
    assert np.allclose(moved.positions, sk.positions + [0.01, 0.0, 0.05], atol=1e-9)
    assert np.allclose(moved.rotations, sk.rotations, atol=1e-9)

    body = build_body("bust")
    skin = build_skin(body, sk)
    assert skin.joints.shape == (len(body.vertices), 4)
    assert np.allclose(skin.weights.sum(axis=1), 1.0)
    assert (skin.joints[body.parts["eye_left"], 0] == sk.index("LeftEye")).all()
    assert (skin.weights[body.parts["eye_left"], 0] == 1.0).all()
    assert (skin.joints[body.parts["floor"], 0] == sk.index("Hips")).all()
    head_top = body.parts["skin"][np.argmax(body.vertices[body.parts["skin"], 1])]
    assert sk.names[skin.joints[head_top, 0]] == "Head"


def test_visemes_are_documented_strong_mixes():
    mixes = viseme_mixes()
    assert tuple(mixes) == VISEME_NAMES and len(VISEME_NAMES) == 15
    assert all(VISEMES[n][1] for n in VISEME_NAMES)
    assert mixes["viseme_aa"]["jawOpen"] >= 0.8 and mixes["viseme_sil"] == {}
    for mix in mixes.values():
        assert set(mix) <= set(ARKIT_NAMES)
    exprs = {n: np.full((5, 3), i, float) for i, n in enumerate(ARKIT_NAMES)}
    shapes = viseme_shapes(exprs)
    jaw = ARKIT_NAMES.index("jawOpen")
    assert np.allclose(shapes["viseme_O"], sum(w * ARKIT_NAMES.index(n) for n, w in mixes["viseme_O"].items()))
    assert np.allclose(shapes["viseme_sil"], 0) and jaw >= 0
    with pytest.raises(KeyError, match="which the expressions lack"):
        viseme_shapes({"mouthFunnel": np.zeros((5, 3))})


@pytest.fixture(scope="module")
def bust_glb(tmp_path_factory):
    return write_glb(neutral_avatar("bust"), tmp_path_factory.mktemp("mh") / "bust.glb")


def test_skinned_glb_layout(bust_glb):
    assert bust_glb.stat().st_size < 15e6
    g = gl.GLTF2().load_binary(str(bust_glb))
    root = g.nodes[g.scenes[0].nodes[0]]
    assert root.name == "Armature" and len(g.scenes[0].nodes) == 1
    names = [g.nodes[i].name for i in root.children]
    assert names[0] == "Hips" and set(names[1:]) == {"body", "eye_left", "eye_right"}
    assert [g.nodes[j].name for j in g.skins[0].joints] == list(joint_names())
    body = next(n for n in g.nodes if n.name == "body")
    assert body.skin == 0 and body.translation is None and body.rotation is None
    assert g.meshes[body.mesh].extras["targetNames"] == list(ARKIT_NAMES) + list(VISEME_NAMES)
    assert "MakeHuman" in g.asset.copyright and "CC0" in g.asset.copyright


def test_skinned_glb_validates(bust_glb):
    report = khronos_report(bust_glb, timeout=120)
    issues = report["issues"]
    assert issues["numErrors"] == 0, json.dumps(issues["messages"][:20], indent=1)
    # the only warning: skinned meshes under Armature (as TalkingHead's own samples)
    assert {m["code"] for m in issues["messages"] if m["severity"] == 1} <= {"NODE_SKINNED_MESH_NON_ROOT"}


def test_skinned_glb_round_trip(bust_glb):
    a = neutral_avatar("bust")
    b = load_glb(bust_glb)
    assert np.allclose(b.vertices, a.vertices, atol=1e-6)
    assert list(b.expressions) == list(a.expressions)
    w = {"jawOpen": 0.7, "viseme_O": 0.5, "eyeBlinkLeft": 1.0}
    assert np.allclose(b.pose(w), a.pose(w), atol=1e-5)
    assert [e.side for e in b.eyeballs] == [e.side for e in a.eyeballs]
    for ea, eb in zip(a.eyeballs, b.eyeballs):
        assert np.allclose(eb.center, ea.center) and np.allclose(eb.vertices, ea.vertices, atol=1e-6)
        assert eb.radius == pytest.approx(ea.radius)
        assert set(eb.expressions) == set(ea.expressions)
    assert b.skeleton.names == a.skeleton.names
    assert np.array_equal(b.skeleton.parents, a.skeleton.parents)
    assert np.allclose(b.skeleton.positions, a.skeleton.positions, atol=1e-5)
    assert np.allclose(b.skeleton.rotations, a.skeleton.rotations, atol=1e-5)
    used = a.skin.weights > 0
    assert np.array_equal(b.skin.joints[used], a.skin.joints[used])
    assert np.allclose(b.skin.weights, a.skin.weights, atol=1e-6)
    assert b.credits == a.credits


def test_neutral_full_body_wears_the_plain_outfit():
    """MakeHuman's mean body is never bare: chest and thighs are textured in the outfit's
    colours (shirt, darker trousers), the face and hands in skin."""
    from toonface.templates.makehuman.neutral import NEUTRAL_SKIN_RGB
    from toonface.templates.makehuman.texture import DEFAULT_CLOTH_RGB

    a = neutral_avatar("full")
    img = a.texture.image.astype(float)
    h, w = img.shape[:2]

    def colour_at(ids):
        uv = a.texture.uv[ids]
        px = np.clip((uv * [w, h]).astype(int), 0, [w - 1, h - 1])
        return np.median(img[px[:, 1], px[:, 0]], axis=0)

    v = a.vertices
    chest = np.flatnonzero((np.abs(v[:, 1] - 1.25) < 0.03) & (np.abs(v[:, 0]) < 0.08) & (v[:, 2] > 0.05))
    thigh = np.flatnonzero((np.abs(v[:, 1] - 0.6) < 0.03) & (np.abs(v[:, 0]) < 0.2) & (v[:, 2] > 0.0))
    face = np.flatnonzero((v[:, 1] > 1.5) & (v[:, 2] > 0.1))
    skin = np.asarray(NEUTRAL_SKIN_RGB, float)
    assert np.linalg.norm(colour_at(chest) - np.asarray(DEFAULT_CLOTH_RGB)) < 25, colour_at(chest)
    assert np.linalg.norm(colour_at(thigh) - skin) > 80 and colour_at(thigh).mean() < colour_at(chest).mean()
    assert np.linalg.norm(colour_at(face) - skin) < 25, colour_at(face)


def test_uv_seams_shade_smooth_and_creases_stay_sharp(bust_glb):
    """In the glb, the UV-seam copies of one surface point carry one normal (no shading line
    down the head and neck: geom/mesh.seam_weld), while the bust's cap edge keeps two (a
    crease): measured on the NORMAL accessor three.js and Blender read."""
    g = gl.GLTF2().load_binary(str(bust_glb))
    node = next(n for n in g.nodes if n.name == "body")
    attrs = g.meshes[node.mesh].primitives[0].attributes

    def read(i):
        acc, blob = g.accessors[i], g.binary_blob()
        view = g.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        return np.frombuffer(blob, np.float32, acc.count * 3, start).reshape(-1, 3)

    pos, nrm = read(attrs.POSITION), read(attrs.NORMAL)
    _, first, inverse = np.unique(np.round(pos / 1e-6), axis=0, return_index=True, return_inverse=True)
    rep = first[inverse.reshape(-1)]
    copy = np.flatnonzero(rep != np.arange(len(pos)))
    assert len(copy) > 100
    angle = np.degrees(np.arccos(np.clip((nrm[copy] * nrm[rep[copy]]).sum(axis=1), -1, 1)))
    smooth, crease = angle < 0.5, angle > 45
    assert smooth.sum() > 0.4 * len(copy), f"{smooth.sum()} of {len(copy)} seam copies share a normal"
    assert crease.sum() > 20                      # the cap's rim and the sockets' rims stay sharp
    assert np.all(smooth | crease)                # nothing half-way: copies are joined or kept


def test_outfit_takes_the_garment_the_photo_shows_most_of():
    """templates/makehuman/texture.clothing_colour: a dark suit over a white shirt and tie gives a
    dark outfit (the shoulders are mostly suit; the median of the face's width under the chin,
    which the old code took, is the shirt); a plain jumper gives its own colour; no person below
    the chin gives the default."""
    from toonface.templates.makehuman.texture import DEFAULT_CLOTH_RGB, clothing_colour
    from toonface.types import FaceObservation

    h, w = 400, 400
    lm = np.zeros((478, 3))
    lm[:, 0] = np.linspace(160, 240, 478)          # a face 80 px wide, 100 px tall
    lm[:, 1] = np.linspace(60, 160, 478)
    obs = FaceObservation(landmarks=lm, blendshapes={}, transform=np.eye(4), image_size=(w, h),
                          person_mask=np.ones((h, w), np.float32))
    img = np.full((h, w, 3), 230, np.uint8)
    img[210:, :] = (25, 25, 30)                    # the suit over the shoulders
    img[210:, 170:230] = (245, 245, 245)           # the shirt, three quarters of the face's width
    img[210:, 195:205] = (120, 20, 30)             # the tie
    got = clothing_colour(img, obs)
    assert np.abs(got - (25, 25, 30)).max() < 8, got
    jumper = img.copy()
    jumper[210:] = (40, 120, 60)
    assert np.abs(clothing_colour(jumper, obs) - (40, 120, 60)).max() < 8
    bare = FaceObservation(landmarks=lm, blendshapes={}, transform=np.eye(4), image_size=(w, h),
                           person_mask=np.where(np.arange(h)[:, None] < 200, 1.0, 0.0).repeat(w, 1).astype(np.float32))
    np.testing.assert_allclose(clothing_colour(img, bare), DEFAULT_CLOTH_RGB)


def test_the_photographed_mouth_opening_takes_the_lips_colour():
    """templates/makehuman/texture.paint_mouth_opening: the teeth inside the inner-lip contour of
    a smiling photo become the lips' colour before projection (the rest head's lips are closed,
    and hm08's lip rolls, which face the opening, wore the teeth as a white band); the skin
    around and a closed mouth are left alone."""
    from toonface.landmarks import topology as mpt
    from toonface.templates.makehuman.texture import paint_mouth_opening
    from toonface.types import FaceObservation

    h, w = 200, 200
    t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    lm = np.zeros((478, 3))
    lm[mpt.OUTER_LIPS, 0], lm[mpt.OUTER_LIPS, 1] = 100 + 40 * np.cos(t), 100 + 20 * np.sin(t)
    lm[mpt.INNER_LIPS, 0], lm[mpt.INNER_LIPS, 1] = 100 + 30 * np.cos(t), 100 + 8 * np.sin(t)
    obs = FaceObservation(landmarks=lm, blendshapes={}, transform=np.eye(4), image_size=(w, h))
    img = np.full((h, w, 3), (220, 180, 160), np.uint8)                 # skin
    yy, xx = np.mgrid[:h, :w]
    img[((xx - 100) / 40) ** 2 + ((yy - 100) / 20) ** 2 < 1] = (170, 60, 70)   # lips
    img[((xx - 100) / 30) ** 2 + ((yy - 100) / 8) ** 2 < 1] = (240, 240, 235)  # teeth
    out = paint_mouth_opening(img, obs)
    assert np.abs(out[100, 90:111].astype(int) - (170, 60, 70)).max() < 6     # the teeth are gone
    assert np.array_equal(out[:70], img[:70]) and np.array_equal(out[100, :50], img[100, :50])
    closed = lm.copy()
    closed[mpt.INNER_LIPS, 1] = 100.0
    assert np.array_equal(paint_mouth_opening(img, FaceObservation(closed, {}, np.eye(4), (w, h))), img)
