"""The semantic rig: authored ARKit templates, deformation transfer (Eq. 14-16), neutralisation,
the 52 morph targets in the glb, and Avatar.pose (Eq. 13)."""
import json
import os

import numpy as np
import pytest
from conftest import EVALDATA, require
from scipy.spatial.transform import Rotation

import toonface
from toonface.geom.deformation_transfer import transfer
from toonface.landmarks import topology as mpt
from toonface.templates.builtin.expressions import (
    Context,
    _shape_specs,
    cavity_follows_lips,
    mirror_displacement,
    right_name,
)
from toonface.templates.builtin.mesh import builtin_template
from toonface.templates.builtin.rig import template_expressions


@pytest.fixture(scope="module")
def shapes(builtin_model):
    return template_expressions(builtin_model)


@pytest.fixture(scope="module")
def ctx(builtin_model):
    return Context(builtin_model)


def test_all_52_arkit_names_in_order(shapes, sample_avatar):
    assert list(shapes) == list(mpt.ARKIT_NAMES) and len(shapes) == 52
    assert sample_avatar.expression_names == list(mpt.ARKIT_NAMES)


def test_left_right_shapes_mirror(shapes, ctx):
    fw = ctx.face_width
    for name in shapes:
        other = right_name(name)
        if other is None:
            continue
        err = np.linalg.norm(mirror_displacement(shapes[name], ctx.mirror) - shapes[other], axis=1).max()
        assert err <= 0.01 * fw, (name, err / fw)
    # unsided shapes are their own mirror image
    for name in ("jawOpen", "mouthPucker", "browInnerUp", "cheekPuff"):
        err = np.linalg.norm(mirror_displacement(shapes[name], ctx.mirror) - shapes[name], axis=1).max()
        assert err <= 0.01 * fw, name


def test_shapes_are_local(shapes, ctx):
    """Outside each shape's region, vertices move less than 1 % of the face width."""
    fw = ctx.face_width
    for spec in _shape_specs():
        ids, disp, region = spec.build(ctx)
        ids, _ = cavity_follows_lips(ctx, ids, disp)   # the mouth cavity hangs from the lips
        region = region.copy()
        region[ids] = True
        outside = ~region
        for name in (spec.name, right_name(spec.name)):
            if name is None:
                continue
            reg = region if name == spec.name else region[ctx.mirror]
            move = np.linalg.norm(shapes[name][~reg], axis=1)
            assert move.size == 0 or move.max() < 0.01 * fw, (name, move.max() / fw)
        assert outside.any() or spec.name.startswith("eyeLook")


def _lid_gap(avatar, side, vertices):
    """Largest distance from an upper-lid vertex to the lower-lid polyline, and the open height."""
    model = builtin_template()
    c = Context(model)
    up, lo = c.lids(side)
    lower = vertices[lo]
    segs_a, segs_b = lower[:-1], lower[1:]

    def dist_to_polyline(p):
        ab = segs_b - segs_a
        t = np.clip(((p - segs_a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18), 0, 1)
        return np.linalg.norm(segs_a + t[:, None] * ab - p, axis=1).min()

    gap = max(dist_to_polyline(p) for p in vertices[up])
    rest = avatar.vertices
    height = np.ptp(rest[np.concatenate([up, lo]), 1])
    return gap, height


@pytest.mark.parametrize("side", ["left", "right"])
def test_blink_closes_the_lid_in_front_of_the_eyeball(sample_avatar, side):
    name = "eyeBlinkLeft" if side == "left" else "eyeBlinkRight"
    posed = sample_avatar.pose({name: 1.0}).astype(float)
    gap, height = _lid_gap(sample_avatar, side, posed)
    assert gap <= 0.05 * height, (gap, height)
    open_gap, _ = _lid_gap(sample_avatar, side, sample_avatar.vertices)
    assert open_gap > 0.3 * height
    eye = next(e for e in sample_avatar.eyeballs if e.side == side)
    model = builtin_template()
    lid = posed[model.parts[f"{side}_eye_opening"]]
    assert (np.linalg.norm(lid - eye.center, axis=1) > eye.radius).all()


def test_jaw_open_shows_the_mouth_interior(sample_avatar):
    """Every pixel inside the opened lips is covered by the mesh and dark: the cavity, never
    the background."""
    import cv2

    from toonface.render.gl import RenderUnavailable, orbit_view, render_avatar

    a = sample_avatar
    model = builtin_template()
    size = (400, 400)
    view = orbit_view(a.vertices, 0, 0, size=size)
    try:
        rgb, mask = render_avatar(a, view, size, shading="unlit", weights={"jawOpen": 1.0}, samples=1)
    except RenderUnavailable as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(str(exc))
    posed = a.pose({"jawOpen": 1.0}).astype(float)
    clip = np.c_[posed, np.ones(len(posed))] @ np.asarray(view).T
    px = np.c_[(clip[:, 0] + 1) * size[0] / 2, (1 - clip[:, 1]) * size[1] / 2]
    poly = np.zeros(size[::-1], np.uint8)
    cv2.fillPoly(poly, [np.round(px[model.parts["mouth_opening"]]).astype(np.int32)], 1)
    inside = cv2.erode(poly, np.ones((5, 5), np.uint8)).astype(bool)
    assert inside.sum() > 200                                   # the mouth really opened
    assert mask[inside].all()                                   # never the background
    assert rgb[inside].mean() < 110                             # a dark cavity


def _flipped(rest, posed, faces):
    """Triangles folded over from rest to posed (slivers ignored), as rig.unfold sees them."""
    from toonface.templates.builtin.rig import flipped_triangles

    return flipped_triangles(rest, posed, faces)


COMBOS = [   # the common combinations
    {"eyeBlinkLeft": 1, "eyeBlinkRight": 1, "jawOpen": 1, "mouthSmileLeft": 1, "mouthSmileRight": 1},
    {"mouthPucker": 1, "browInnerUp": 1},
]
CORNERS = [mpt.RIGHT_EYE_OUTER, mpt.RIGHT_EYE_INNER, mpt.LEFT_EYE_OUTER, mpt.LEFT_EYE_INNER, 78, 308, 61, 291]


def _lips_in_order(posed, up, lo):
    mid_up = posed[up][np.argmin(np.abs(posed[up, 0] - posed[up, 0].mean()))]
    mid_lo = posed[lo][np.argmin(np.abs(posed[lo, 0] - posed[lo, 0].mean()))]
    return mid_up[1] >= mid_lo[1] - 1e-4


def test_combinations_stay_clean_on_the_sample(sample_avatar):
    """No triangle folds over in the common combinations, and the upper lip stays above."""
    c = Context(builtin_template())
    up, lo = c.lips()
    a = sample_avatar
    for combo in COMBOS:
        posed = a.pose(combo).astype(float)
        assert len(_flipped(a.vertices, posed, a.faces)) == 0, combo
        assert _lips_in_order(posed, up, lo), combo


def test_combinations_on_caricatures_fold_at_most_a_few_corner_triangles():
    """On hand-drawn caricatures (extreme eye shapes) the visible surface folds at most a
    handful of tiny triangles, all at an eye or lip corner (measured after the per-shape
    unfolding: none on caricatures 3 and 12)."""
    root = require(EVALDATA / "caricature_wu2018" / "Caricature_w_landmark")
    c = Context(builtin_template())
    up, lo = c.lips()
    for i in (3, 12):
        a = toonface.make_avatar(root / f"{i}.jpg", style="none", template="builtin")
        corner_pts = a.vertices[CORNERS]
        cavity = np.isin(a.faces, builtin_template().parts["mouth_bag"]).all(axis=1)
        for combo in COMBOS:
            posed = a.pose(combo).astype(float)
            bad = _flipped(a.vertices, posed, a.faces)
            # a triangle deep in the mouth cavity (hidden behind the lips) may fold when jawOpen
            # and a smile pull its rim two ways; it is not part of the visible surface
            bad = bad[~cavity[bad]]
            assert len(bad) <= 0.0005 * len(a.faces), (i, combo, len(bad))
            centres = a.vertices[a.faces[bad]].mean(axis=1)
            dist = np.linalg.norm(centres[:, None, :] - corner_pts[None], axis=2).min(axis=1)
            assert (dist < 0.008).all(), (i, combo, dist)
            assert _lips_in_order(posed, up, lo), (i, combo)


# -- deformation transfer --------------------------------------------------------------------

@pytest.fixture(scope="module")
def some_shapes(builtin_model, shapes):
    names = ["jawOpen", "eyeBlinkLeft", "mouthSmileRight", "browInnerUp"]
    return names, np.stack([builtin_model.vertices + shapes[n] for n in names])


def test_transfer_onto_the_source_reproduces_it(builtin_model, shapes, some_shapes):
    names, src = some_shapes
    d = transfer(builtin_model.vertices, src, builtin_model.vertices, builtin_model.faces)
    for k, n in enumerate(names):
        assert np.abs(d[k] - shapes[n]).max() < 1e-9


def test_transfer_follows_rigid_motion_and_scale(builtin_model, some_shapes):
    names, src = some_shapes
    v, f = builtin_model.vertices, builtin_model.faces
    rot = Rotation.from_euler("xyz", [15, -40, 25], degrees=True).as_matrix()
    base = transfer(v, src, v, f)
    moved = transfer(v, src, 1.7 * v @ rot.T + [0.3, -0.1, 2.0], f)
    assert np.abs(moved - 1.7 * base @ rot.T).max() < 1e-9


def test_transfer_onto_a_sheared_face_is_bounded_and_smooth(builtin_model, shapes, some_shapes):
    names, src = some_shapes
    v, f = builtin_model.vertices, builtin_model.faces
    shear = np.array([[1.0, 0.3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.2, 1.0]])
    d = transfer(v, src, v @ shear.T, f)
    for k, n in enumerate(names):
        src_d = np.linalg.norm(shapes[n], axis=1)
        out = np.linalg.norm(d[k], axis=1)
        assert out.max() < 2.0 * src_d.max()              # bounded
        # smooth: vertices the source does not move stay (nearly) still
        still = src_d == 0
        assert np.percentile(out[still], 99) < 0.1 * src_d.max()


# -- neutralisation and pose -----------------------------------------------------------------

def test_smiling_portrait_gets_a_neutral_rest_pose(sample_avatar):
    kept = toonface.make_avatar(toonface.sample_portrait(512), keep_expression=True, template="builtin")
    removed = sample_avatar.report["rig"]["expression_removed"]
    assert removed.get("mouthSmileLeft", 0) > 0.3 and removed.get("mouthSmileRight", 0) > 0.3

    def corner_lift(v):
        return 0.5 * (v[61, 1] + v[291, 1]) - v[[13, 14], 1].mean()

    assert corner_lift(sample_avatar.vertices) < corner_lift(kept.vertices) - 0.001
    assert kept.report["rig"]["expression_removed"] == {}


def test_pose_is_eq13_with_clamping(sample_avatar):
    a = sample_avatar
    w = {"jawOpen": 0.5, "eyeBlinkLeft": 2.0}
    expect = a.vertices + 0.5 * a.expressions["jawOpen"] + 1.0 * a.expressions["eyeBlinkLeft"]
    assert np.abs(a.pose(w) - expect).max() < 1e-6
    arr = np.zeros(52)
    arr[mpt.ARKIT_NAMES.index("jawOpen")] = 0.5
    arr[mpt.ARKIT_NAMES.index("eyeBlinkLeft")] = 1.0
    assert np.abs(a.pose(arr) - a.pose(w)).max() < 1e-7
    assert np.abs(a.pose_batch(np.stack([arr, np.zeros(52)]))[0] - a.pose(w)).max() < 1e-6
    assert np.abs(a.pose() - a.vertices).max() < 1e-6
    with pytest.raises(KeyError, match="smirk"):
        a.pose({"smirk": 1.0})
    with pytest.raises(ValueError, match="52"):
        a.pose(np.zeros(3))


def test_gaze_turns_the_eyeballs(sample_avatar):
    a = sample_avatar
    left = next(i for i, e in enumerate(a.eyeballs) if e.side == "left")
    eye = a.eyeballs[left]
    front = np.argmax((eye.vertices - eye.center) @ np.array([0, 0, 1.0]))
    up = a.pose_eyes({"eyeLookUpLeft": 1.0})[left][front]
    inward = a.pose_eyes({"eyeLookInLeft": 1.0})[left][front]
    assert up[1] > eye.vertices[front, 1] + 0.2 * eye.radius
    assert inward[0] < eye.vertices[front, 0] - 0.2 * eye.radius   # the left eye looks in towards -x
    # the other eye does not move
    right = 1 - left
    assert np.allclose(a.pose_eyes({"eyeLookUpLeft": 1.0})[right], a.eyeballs[right].vertices)


def test_rigged_glb_is_valid_and_small(sample_avatar, tmp_path):
    from conftest import khronos_report

    from toonface.io.gltf_write import read_glb_summary

    out = sample_avatar.save(tmp_path / "rigged", preview=False)
    glb = out / "avatar.glb"
    assert glb.stat().st_size <= 10 * 1024 * 1024
    summary = read_glb_summary(glb)
    assert summary["target_names"] == list(mpt.ARKIT_NAMES)
    import pygltflib

    g = pygltflib.GLTF2().load_binary(str(glb))
    eye_mesh = next(m for m in g.meshes if m.name == "eye_left")
    assert set(eye_mesh.extras["targetNames"]) == {"eyeLookUpLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft"}
    report = khronos_report(glb, timeout=120)
    assert report["issues"]["numErrors"] == 0, report["issues"]["messages"][:5]
    assert report["info"]["hasMorphTargets"]


def test_mediapipe_reads_our_shapes_on_the_same_side():
    """Render the avatar with one sided shape, run MediaPipe on the render: it scores that
    shape above its mirror twin, so our Left/Right agree with MediaPipe's (and ARKit's: the
    subject's side), which is what video driving relies on."""
    from toonface.landmarks.detect import detect_faces
    from toonface.render.gl import RenderUnavailable, orbit_view, render_avatar
    from toonface.types import LoadedImage

    a = toonface.make_avatar(toonface.sample_portrait(512), style="none", template="builtin")   # photo texture: easiest to read
    view = orbit_view(a.vertices, 0, 0, size=(512, 512))
    for name, twin in (("eyeBlinkLeft", "eyeBlinkRight"), ("eyeBlinkRight", "eyeBlinkLeft"),
                       ("mouthSmileLeft", "mouthSmileRight"), ("mouthLeft", "mouthRight")):
        try:
            rgb, _ = render_avatar(a, view, (512, 512), shading="unlit", weights={name: 1.0}, background=(200, 200, 200))
        except RenderUnavailable as exc:
            if os.environ.get("CI"):
                raise
            pytest.skip(str(exc))
        faces = detect_faces(LoadedImage(rgb, name, (512, 512)))
        assert faces, name
        s = faces[0].blendshapes
        assert s[name] > s[twin] + 0.05, (name, s[name], s[twin])


def test_tongue_rests_hidden_and_comes_out_for_tongueOut(sample_avatar):
    a = sample_avatar
    n_face = len(builtin_template().vertices)
    tongue = np.arange(n_face, len(a.vertices))
    assert len(tongue) > 50
    lips = a.vertices[mpt.INNER_LIPS]
    width = np.ptp(lips[:, 0])
    assert a.vertices[tongue, 2].max() < a.vertices[[13, 14], 2].min()   # behind the lips' middle
    out = a.pose({"tongueOut": 1.0}).astype(float)
    assert out[tongue, 2].max() > out[mpt.INNER_LIPS, 2].max() + 0.1 * width   # past the lips
    jaw = a.pose({"jawOpen": 1.0}).astype(float)
    assert jaw[tongue, 1].mean() < a.vertices[tongue, 1].mean() - 0.1 * width  # the jaw carries it
    # its texture is the tongue colour, not skin or the dark cavity
    from toonface.templates.builtin.tongue import TONGUE_RGB

    h, w = a.texture.image.shape[:2]
    u, v = a.texture.uv[tongue[0]]
    assert tuple(a.texture.image[int(v * h), int(u * w)]) == TONGUE_RGB
    # seen from the front: hidden at rest, shown by tongueOut
    from toonface.render.gl import RenderUnavailable, orbit_view, render_avatar

    view = orbit_view(a.vertices, 0, 0, size=(400, 400))
    try:
        shown = [render_avatar(a, view, (400, 400), shading="unlit", samples=1, weights=wts)[0]
                 for wts in ({}, {"tongueOut": 1.0})]
    except RenderUnavailable as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(str(exc))
    pink = [int((np.abs(img.astype(int) - TONGUE_RGB).max(axis=2) < 12).sum()) for img in shown]
    assert pink[0] == 0 and pink[1] > 100, pink


def test_rest_face_surface_does_not_pass_through_itself(sample_avatar):
    """After the smile is taken off and the lips closed, the visible surface crosses itself
    nowhere (the mouth is untangled); crossings inside the hidden cavity are not counted."""
    from toonface.geom.intersections import self_intersections

    a = sample_avatar
    model = builtin_template()
    hidden = np.zeros(len(a.vertices), bool)
    hidden[model.parts["mouth_bag"]] = True
    hidden[len(model.vertices):] = True            # the tongue
    surface = a.faces[~hidden[a.faces].any(axis=1)]
    assert len(self_intersections(a.vertices, surface)) == 0


def _crossings(avatar, weights):
    """(surface, cavity) crossing counts of a posed avatar: those touching the mouth cavity or
    the tongue (hidden behind the lips) apart from the visible surface's."""
    from toonface.geom.intersections import self_intersections, unique_edges

    model = builtin_template()
    hidden = np.zeros(len(avatar.vertices), bool)
    hidden[model.parts["mouth_bag"]] = True
    hidden[len(model.vertices):] = True
    edges = unique_edges(np.asarray(avatar.faces))
    hits = self_intersections(avatar.pose(weights), avatar.faces)
    inner = hidden[edges[hits[:, 0]]].any(axis=1) | hidden[avatar.faces[hits[:, 1]]].any(axis=1)
    return int((~inner).sum()), int(inner.sum())


def test_tongue_stays_inside_the_mouth_cavity(sample_avatar):
    """The tongue is made from the cavity's floor and moves with it: it passes through nothing
    at rest, with the jaw open, or in the common combinations."""
    from toonface.geom.intersections import self_intersections, unique_edges

    a = sample_avatar
    n_face = len(builtin_template().vertices)
    edges = unique_edges(np.asarray(a.faces))
    for w in ({}, {"jawOpen": 1.0}, *COMBOS):
        hits = self_intersections(a.pose(w), a.faces)
        tongue = (edges[hits[:, 0]] >= n_face).any(axis=1) | (a.faces[hits[:, 1]] >= n_face).any(axis=1)
        assert int(tongue.sum()) == 0, w


def test_no_shape_brings_the_lips_closer_than_at_rest(sample_avatar):
    """On closed rest lips any shape that lowers the upper contour below the lower one passes
    a lip through the other; every shape but the ones built to (mouthClose, the rolls) keeps
    or opens the gap, so every mix of them does too."""
    from toonface.templates.builtin.rig import LIP_ORDER_EXEMPT, lip_gap_change

    a = sample_avatar
    c = Context(builtin_template())
    up, lo = c.lips()
    up, lo = up[1:-1], lo[1:-1]
    rest = np.asarray(a.vertices, float)
    worst = {}
    for name, d in a.expressions.items():
        if name in LIP_ORDER_EXEMPT:
            continue
        at_up, at_lo = lip_gap_change(up, lo, rest, np.asarray(d, float))
        worst[name] = min(at_up.min(), at_lo.min())
    closing = {n: round(w * 1000, 2) for n, w in worst.items() if w < -2e-4}
    assert not closing, closing                       # millimetres


_COMBO_FACES = {"helen": "real_300w_helen_test/296814969_3.jpg",
                "caricature": "caricature_wu2018/Caricature_w_landmark/3.jpg"}


@pytest.fixture(scope="module")
def combo_avatars(sample_avatar):
    made = {"sample": sample_avatar}

    def get(which):
        if which not in made:
            made[which] = toonface.make_avatar(require(EVALDATA / _COMBO_FACES[which]), style="none", template="builtin")
        return made[which]
    return get


# the combinations, a smile and jawOpen alone, ARKit's closed lips on an open jaw and
# the "oo" of speech
_COMBO_POSES = [*COMBOS, {"mouthSmileLeft": 1, "mouthSmileRight": 1}, {"jawOpen": 1},
                {"jawOpen": 1, "mouthClose": 1}, {"jawOpen": 1, "mouthFunnel": 1}, {}]


@pytest.mark.parametrize("which", ["sample", "helen", "caricature"])
def test_common_combinations_keep_the_visible_surface_clean(combo_avatars, which):
    """The issue's combinations (and a smile, jawOpen alone, jawOpen+mouthClose and
    jawOpen+mouthFunnel) make no self-intersections of the visible surface: on the sample
    portrait, a HELEN photograph and a drawn caricature (the first ones the intersection
    benchmark used).  Without rig.untangle_shapes the sample crosses at the lip corners (2
    crossings in blink+jawOpen+smile, 7 in jawOpen)."""
    a = combo_avatars(which)
    found = {json.dumps(w): _crossings(a, w)[0] for w in _COMBO_POSES}
    assert all(c == 0 for c in found.values()), found


@pytest.mark.parametrize("which", ["sample", "helen", "caricature"])
def test_common_combinations_keep_the_cavity_behind_the_lips(combo_avatars, which):
    """Nor does the mouth cavity (or the tongue in it) pass through the lips or itself.  On the
    caricature, before the lips' seam could give way (rig.smooth_apart), a smile pulled the
    cavity's first ring through a lip corner (5 crossings)."""
    a = combo_avatars(which)
    found = {json.dumps(w): _crossings(a, w)[1] for w in _COMBO_POSES}
    assert all(c == 0 for c in found.values()), found


def test_mending_clears_the_checked_mixes_and_keeps_the_smile(sample_avatar, monkeypatch):
    """rig.untangle_shapes on the sample's rig as transferred (rig.MEND_SHAPES off): the mixes
    in rig.CHECKED_COMBOS cross before and are free of crossings after, cavity included; the
    shapes change only near the mouth, and the smile's lip corners move as before (within
    0.3 mm), so the expression keeps its look."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.builtin import rig
    from toonface.templates.builtin.rig import CHECKED_COMBOS, untangle_shapes

    model = builtin_template()
    n = len(model.vertices)
    monkeypatch.setattr(rig, "MEND_SHAPES", False)
    a = toonface.make_avatar(toonface.sample_portrait(512), style="none", template="builtin")
    rest = np.asarray(a.vertices[:n], float)
    basis = {k: np.asarray(d[:n], float) for k, d in a.expressions.items()}
    before = {c: len(self_intersections(rest + sum(basis[k] for k in c), model.faces)) for c in CHECKED_COMBOS}
    assert sum(before.values()) > 0, before
    out = untangle_shapes(model, rest, basis, template_expressions(model))
    after = {c: len(self_intersections(rest + sum(out[k] for k in c), model.faces)) for c in CHECKED_COMBOS}
    assert all(v == 0 for v in after.values()), (before, after)
    lips = rest[mpt.INNER_LIPS]
    far = np.linalg.norm(rest - lips.mean(axis=0), axis=1) > 2.0 * np.ptp(lips[:, 0])
    assert all(np.allclose(out[k][far], basis[k][far]) for k in basis)
    for k in ("mouthSmileLeft", "mouthSmileRight"):
        assert np.linalg.norm(out[k][[61, 291]] - basis[k][[61, 291]], axis=1).max() < 3e-4, k


def test_correction_steps_are_reported_in_order_as_plain_data(sample_avatar):
    """report.json's rig.corrections: the named passes that changed the sample's rig, in the
    order of rig.CORRECTION_STEPS, as plain JSON; each entry says what it moved."""
    from toonface.templates.builtin.rig import CORRECTION_STEPS, correction_record, shape_corrections

    entries = sample_avatar.report["rig"]["corrections"]
    json.dumps(entries)
    steps = [e["step"] for e in entries]
    assert steps and set(steps) <= set(CORRECTION_STEPS)
    ranks = [CORRECTION_STEPS.index(s) for s in steps]
    # close_lips / untangle_rest may repeat (up to rig.CLOSE_ATTEMPTS rounds); otherwise in order
    assert all(b >= a or (steps[i + 1] == "close_lips") for i, (a, b) in enumerate(zip(ranks, ranks[1:])))
    for e in entries:
        assert e.get("vertices_moved", 1) > 0 and (e.get("shapes") is None or e["shapes"])
    rest = np.zeros((10, 3))
    moved = rest.copy()
    moved[[1, 4, 7]] += [0.0, 0.002, 0.0]
    assert correction_record("x", rest, moved) == {"step": "x", "vertices_moved": 3, "max_move_mm": 2.0}
    assert correction_record("x", rest, rest.copy()) is None
    same = {"a": rest}
    assert shape_corrections("y", same, dict(same)) is None
    assert shape_corrections("y", same, {"a": moved})["shapes"] == {"a": {"vertices_moved": 3, "max_move_mm": 2.0}}


def test_mouth_corners_settle_inside_the_transfer(sample_avatar):
    """rig.settle_mouth_corners: the transferred shapes pass one lip through the other beside
    the mouth's corners (the sample: jawForward, mouthPressRight, mouthRollUpper 53-106
    crossings, left to the mending); with the corners settled in the transfer they do not, and
    the lips' order rows still hold (they run after it)."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.builtin.rig import CORNER_RIM_MW, template_gradients, transfer_expressions

    model = builtin_template()
    rest = np.asarray(sample_avatar.vertices, float)[: len(model.vertices)]
    names = ("jawForward", "mouthPressRight", "mouthRollUpper")
    shapes = template_expressions(model)
    shapes = {n: shapes[n] for n in names}
    corners = rest[mpt.INNER_LIPS[[0, 10]]]
    width = np.linalg.norm(corners[0] - corners[1])
    near = np.linalg.norm(rest[:, None] - corners[None], axis=2).min(axis=1) < 2 * CORNER_RIM_MW * width
    faces = model.faces[near[model.faces].all(axis=1)]
    raw = transfer_expressions(model, rest, shapes, template_gradients(model, shapes))
    settled = transfer_expressions(model, rest, shapes, template_gradients(model, shapes), corners=True)
    before = {n: len(self_intersections(rest + raw[n], faces)) for n in names}
    after = {n: len(self_intersections(rest + settled[n], faces)) for n in names}
    assert sum(before.values()) > 30, before
    assert sum(after.values()) <= 0.1 * sum(before.values()), (before, after)


def test_locality_masks_grow_from_each_shapes_support(builtin_model):
    """rig.locality_masks, all shapes in one ring growth: full weight within LOCAL_RINGS[0]
    rings of what the template shape moves, fading linearly to none over LOCAL_RINGS[1] more;
    a shape moving everything keeps everything, one moving nothing keeps nothing."""
    from scipy.sparse.csgraph import shortest_path

    from toonface.geom.laplacian import cached_adjacency
    from toonface.templates.builtin.rig import LOCAL_RINGS, locality_masks

    model = builtin_model
    n = len(model.vertices)
    one = np.zeros((n, 3))
    seed = int(model.landmark_vertices[1])          # the nose tip
    one[seed] = 1e-3
    masks = locality_masks(model, [one, np.full((n, 3), 1e-3), np.zeros((n, 3))])
    rings = shortest_path(cached_adjacency(n, model.faces), unweighted=True, indices=seed)
    full, fade = LOCAL_RINGS
    want = np.where(rings <= full, 1.0, np.clip(1.0 - (rings - full) / (fade + 1), 0.0, 1.0))
    want[rings > full + fade] = 0.0
    assert np.allclose(masks[0], want)
    assert (masks[0] == 1).sum() > 1 and (masks[0] == 0).sum() > n // 2
    assert np.all(masks[1] == 1) and np.all(masks[2] == 0)
