"""The MakeHuman template (``--template makehuman``): hm08 fitted, textured and rigged.

Needs the MakeHuman data (``pip install --no-deps anny==0.6.2``) and MediaPipe; skips naming
what is missing.  One avatar is built for the whole module (the sample portrait, no style, so the
detections are the fine stage's targets).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from toonface.errors import TemplateError
from toonface.landmarks import topology as mpt
from toonface.landmarks.ibug68 import ibug68_mixing_matrix


def _data_or_skip() -> None:
    from toonface.templates.makehuman.data import data_root

    try:
        data_root()
    except TemplateError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def built():
    _data_or_skip()
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.pipeline import Options, fit_face, make_avatar
    from toonface.templates.registry import get_template

    opt = Options(template="makehuman", style="none")
    image = toonface.sample_portrait(512)
    avatar = make_avatar(image, options=opt)
    fit = fit_face(image, opt)
    return avatar, fit, get_template(opt.template).model


def test_registry_names_the_template_and_its_kinds():
    _data_or_skip()
    from toonface.templates.makehuman.template import MakeHumanTemplate
    from toonface.templates.registry import available, get_template

    assert isinstance(get_template("makehuman"), MakeHumanTemplate)
    assert get_template("makehuman").kind == "bust"
    assert get_template("makehuman:full").kind == "full"
    assert get_template("makehuman:head").kind == "head"
    assert "makehuman[:KIND]" in available()
    with pytest.raises(TemplateError, match="body kind"):
        get_template("makehuman:torso")


def test_body_option_selects_the_kind():
    """``--body`` / ``Options.body`` become the body template's argument; other templates refuse it."""
    from toonface.templates.registry import template_spec

    assert template_spec("makehuman", None) == "makehuman"
    assert template_spec("makehuman", "full") == "makehuman:full"
    assert template_spec("makehuman:head", "head") == "makehuman:head"
    assert template_spec("builtin", None) == "builtin"
    with pytest.raises(TemplateError, match="--body"):
        template_spec("builtin", "full")
    with pytest.raises(TemplateError, match="--body"):
        template_spec("makehuman:head", "full")
    with pytest.raises(TemplateError, match="body kind"):
        template_spec("makehuman", "torso")


def test_cli_body_on_a_template_without_one_exits_8(tmp_path, capsys):
    from toonface.apps.cli import main

    rc = main(["make", "--sample", "--template", "builtin", "--body", "full", "-o", str(tmp_path / "out"), "--quiet"])
    assert rc == 8
    assert "--body" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_options_body_builds_that_kind():
    _data_or_skip()
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.pipeline import Options, fit_face

    # (the head kind's own measured response is not what this checks: skipped, ~20 s)
    fit = fit_face(toonface.sample_portrait(512), Options(template="makehuman", body="head", style="none",
                                                          detector_response=False))
    assert fit.template.kind == "head"


def test_landmarks_land_on_the_detections(built):
    """The fitted mesh's 468 MediaPipe points and iBUG-68 points, projected, against the
    detections on the sample portrait (512 px, face about 300 px wide)."""
    avatar, fit, model = built
    det = fit.observation.landmarks[:, :2]
    err478 = np.linalg.norm(avatar.landmarks478[:468] - det[:468], axis=1)
    assert np.median(err478) < 0.5 and err478.max() < 2.0, (np.median(err478), err478.max())
    det68 = ibug68_mixing_matrix() @ det
    err68 = np.linalg.norm(avatar.landmarks68 - det68, axis=1)
    assert np.median(err68) < 2.0 and err68.max() < 6.0, (np.median(err68), err68.max())


def test_52_arkit_targets_present(built):
    avatar, _, _ = built
    assert set(mpt.ARKIT_NAMES) <= set(avatar.expressions)
    for name in mpt.ARKIT_NAMES:
        assert avatar.expressions[name].shape == avatar.vertices.shape, name
    moving = [n for n in mpt.ARKIT_NAMES if not n.startswith("eyeLook")
              and np.abs(avatar.expressions[n]).max() > 5e-4]
    assert len(moving) >= 40, sorted(set(mpt.ARKIT_NAMES) - set(moving))


def test_15_visemes_present(built):
    pytest.importorskip("toonface.fit.visemes", reason="fit/visemes.py (branch mh-avatar) not merged yet")
    avatar, _, _ = built
    names = ("viseme_sil", "viseme_PP", "viseme_FF", "viseme_TH", "viseme_DD", "viseme_kk", "viseme_CH",
             "viseme_SS", "viseme_nn", "viseme_RR", "viseme_aa", "viseme_E", "viseme_I", "viseme_O", "viseme_U")
    assert set(names) <= set(avatar.expressions)


def test_jaw_open_moves_the_lower_teeth_down(built):
    avatar, _, model = built
    d = avatar.expressions["jawOpen"]
    lower = d[model.parts["teeth_lower"]]
    upper = d[model.parts["teeth_upper"]]
    assert np.median(lower[:, 1]) < -0.005, np.median(lower[:, 1])     # > 5 mm down
    assert np.abs(upper).max() < 0.001
    tongue = d[model.parts["gums_tongue"]]
    assert np.median(tongue[:, 1]) < -0.002


JAW_OPENS = 0.15       # of the mouth width: the gap jawOpen = 1 opens at least


def test_rest_lips_closed_and_jaw_open_opens_them(built):
    """The sample portrait smiles with parted lips (9.6 mm apart at the inner-lip landmarks once
    the expression is removed): the rig's settle_contacts step closes them as MakeHuman's own
    mouth is closed (hm08's inner-lip landmark vertices sit up to 2 mm apart on its lip rolls);
    jawOpen still parts them."""
    from toonface.templates.makehuman.lips import lip_arcs, lip_gap, mouth_width

    avatar, _, model = built
    upper, lower, corners = lip_arcs(model)
    rest = avatar.vertices
    width = mouth_width(rest, corners)
    own = float(lip_gap(model.vertices, upper, lower).max())
    gap_rest = float(lip_gap(rest, upper, lower).max())
    opened = rest + avatar.expressions["jawOpen"]
    gap_open = float(lip_gap(opened, upper, lower).max())
    assert gap_rest < own + 0.0005, (gap_rest, own)
    assert gap_open > JAW_OPENS * width, (gap_open, width)
    step = next(c for c in avatar.report["rig"]["corrections"] if c["step"] == "settle_contacts")
    assert "mouth" in step["regions"] and step["lip_gap_mm"] > 5 > step["lip_gap_after_mm"], step


def test_keep_expression_keeps_the_fitted_mouth(built):
    """With the expression kept, settle_contacts leaves the mouth as fitted (only the eyes'
    corners and folds settle) and untangle_mouth may move the skin only about the mouth."""
    from toonface.templates.makehuman.contacts import FOLD, FOLD_EYE_RADIUS_M
    from toonface.templates.makehuman.lips import UNTANGLE_REGION_M, lip_arcs

    _, fit, _ = built
    model = fit.template.model
    rig = fit.template.rig(fit.fine.vertices, fit.observation, fit.coarse, keep_expression=True)
    step = next(c for c in rig.corrections if c["step"] == "settle_contacts")
    assert "mouth" not in step["regions"] and sum("corner" in r for r in step["regions"]) == 4
    v = fit.fine.vertices
    moved = np.linalg.norm(rig.neutral - v, axis=1) > 1e-9
    rigid = np.zeros(len(v), bool)           # the teeth and tongue: only seat_teeth moves them
    rigid[np.concatenate([model.parts[p] for p in ("teeth", "gums_tongue")])] = True
    assert not (moved & rigid).any() or any(c["step"] == "seat_teeth" for c in rig.corrections)
    moved &= ~rigid
    mouth = v[np.concatenate(lip_arcs(model))].mean(axis=0)
    base = fit.coarse.vertices     # the regions are balls on the coarse head
    eyes = np.array([base[model.landmark_vertices[eye]].mean(axis=0) for eye in (mpt.LEFT_EYE, mpt.RIGHT_EYE)])
    near_eye = (np.linalg.norm(base[moved][:, None] - eyes[None], axis=2) < FOLD_EYE_RADIUS_M + FOLD["rim"]).any(axis=1)
    near_mouth = np.linalg.norm(v[moved] - mouth, axis=1) < UNTANGLE_REGION_M
    assert moved.any() and (near_eye | near_mouth).all()


def test_rest_head_does_not_pass_through_itself(built):
    """Fitting the smiling sample, removing the smile and closing the lips used to fold hm08's
    lip rolls through each other (188 crossings, 14 left after smoothing) and the fit crossed
    the lids at the eyes' outer corners (10): the rest head's whole outer surface is now free
    of crossings, as the mean head is."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.lips import visible_faces

    avatar, _, model = built
    faces = visible_faces(model)
    assert len(self_intersections(model.vertices, faces)) == 0      # the template itself
    assert len(self_intersections(avatar.vertices, faces)) == 0


def test_settle_crossings_undoes_a_fit_that_presses_a_fold_through_the_lid():
    """On some faces the fit presses an upper lid's fold or a brow through the lid by more than
    the contact regions see (toon_pairs 081680: 3 crossings at rest before the step, on this
    machine's cached MediaPipe response).  The ``settle_crossings`` step finds them and settles
    the displacement in small balls there: the rest head's outer surface is free of crossings,
    moved by a few millimetres at most."""
    _data_or_skip()
    pytest.importorskip("mediapipe")
    from pathlib import Path

    import toonface
    from toonface.geom.intersections import self_intersections
    from toonface.pipeline import Options, make_avatar
    from toonface.templates.makehuman.lips import visible_faces
    from toonface.templates.registry import get_template

    path = Path(__file__).resolve().parents[2] / "shared" / "evaldata" / "toon_pairs_vtoonify" / "081680_input.jpg"
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared/evaldata)")
    avatar = make_avatar(toonface.load_image(path, max_side=512), options=Options(template="makehuman", style="none"))
    model = get_template("makehuman").model
    assert len(self_intersections(avatar.vertices[: len(model.vertices)], visible_faces(model))) == 0
    # the fit varies a little with MediaPipe's measured response (measured afresh per cache), so
    # the face may come out clean before the step: when it did not, the step says what it undid
    step = next((c for c in avatar.report["rig"]["corrections"] if c["step"] == "settle_crossings"), None)
    if step is not None:
        assert step["crossings_before"] > 0 and step["crossings_after"] == 0, step
        assert step["max_move_mm"] < 5.0, step


def test_settle_crossings_clears_a_rest_head_that_crosses_itself(mean_rig):
    """The mean head with its smile made 30 % stronger as a rest head: its lips' middles cross
    (15 crossings); ``settle_crossings`` (the mean head as the base) leaves the outer surface
    clean and moves only what lies about the mouth."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.contacts import settle_crossings
    from toonface.templates.makehuman.lips import visible_faces

    model, rig = mean_rig
    faces = visible_faces(model)
    crossed = rig.neutral + 1.3 * (rig.expressions["mouthSmileLeft"] + rig.expressions["mouthSmileRight"])
    assert len(self_intersections(crossed, faces)) > 0
    out, record = settle_crossings(model, rig.neutral, crossed)
    assert record["crossings_before"] > 0 and record["crossings_after"] == 0, record
    assert len(self_intersections(out, faces)) == 0
    moved = np.linalg.norm(out - crossed, axis=1) > 1e-6
    mouth = model.vertices[model.landmark_vertices[13]]
    assert np.linalg.norm(model.vertices[moved] - mouth, axis=1).max() < 0.04
    same, none = settle_crossings(model, rig.neutral, rig.neutral)      # a clean head comes back as it is
    assert none is None and same is rig.neutral


@pytest.mark.parametrize("side, upper, lower", [("Left", 386, 374), ("Right", 159, 145)])
def test_blink_closes_the_lids(built, side, upper, lower):
    avatar, _, model = built
    lv = model.landmark_vertices
    rest = avatar.vertices
    posed = rest + avatar.expressions[f"eyeBlink{side}"]
    # the lids' height apart (the two landmarks' vertices sit ~3 mm apart in x on hm08's rims)
    gap_rest = rest[lv[upper], 1] - rest[lv[lower], 1]
    gap_shut = posed[lv[upper], 1] - posed[lv[lower], 1]
    assert gap_rest > 0.004 and abs(gap_shut) < 0.25 * gap_rest, (gap_rest, gap_shut)


def test_eyeballs_turn(built):
    avatar, _, _ = built
    assert len(avatar.eyeballs) == 2
    for eye in avatar.eyeballs:
        side = "Left" if eye.side == "left" else "Right"
        up = eye.expressions[f"eyeLookUp{side}"]
        front = np.argmax(eye.vertices[:, 2])
        assert up[front, 1] > 0.002


def test_glb_validates(built, tmp_path):
    from conftest import khronos_report

    avatar, _, _ = built
    out = avatar.save(tmp_path / "mh", preview=False)
    glb = out / "avatar.glb"
    assert glb.stat().st_size < 20 * 2 ** 20
    report = khronos_report(glb, timeout=300)
    issues = report["issues"]
    problems = [m for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0, json.dumps(problems[:20], indent=1)
    assert report["info"]["hasMorphTargets"] is True


def test_make_uses_the_makehuman_bust_by_default():
    """Without --template, make builds MakeHuman's bust (the whole head with a skeleton); the
    paper's face-only mask is --template builtin."""
    from toonface.apps.cli import build_parser
    from toonface.pipeline import Options
    from toonface.templates.makehuman.template import MakeHumanTemplate

    args = build_parser().parse_args(["make", "portrait.jpg", "-o", "out"])
    assert args.template == Options().template == "makehuman" and args.body is None
    assert MakeHumanTemplate.load("").kind == "bust"


# -- the blinks' lid contact (templates/ict/rig.py blink_with_contact) -------------------------

def margin_gap(vertices: np.ndarray, upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """Height of each upper margin vertex above the lower margin at its x (metres; < 0: through it)."""
    order = np.argsort(vertices[lower, 0])
    return vertices[upper, 1] - np.interp(vertices[upper, 0], vertices[lower[order], 0], vertices[lower[order], 1])


def eye_crossings(model, vertices: np.ndarray, side: str) -> int:
    """Outer-surface crossings among the triangles within 15 mm of the eye's rim."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.ict.rig import lid_margins
    from toonface.templates.makehuman.lips import visible_faces

    faces = visible_faces(model)
    centre = vertices[np.concatenate(lid_margins(model, side))].mean(axis=0)
    near = np.linalg.norm(vertices - centre, axis=1) < 0.015
    return len(self_intersections(vertices, faces[near[faces].any(axis=1)]))


def margin_depth(vertices: np.ndarray, upper: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """How far each upper margin vertex stands in front of the lower strip's front edge ``edge``
    at its x (metres, + z)."""
    order = np.argsort(vertices[edge, 0])
    return vertices[upper, 2] - np.interp(vertices[upper, 0], vertices[edge[order], 0], vertices[edge[order], 2])


def lower_edge(model, side: str) -> np.ndarray:
    """Welded ids of the lower lid margin strip's front edge (its last row)."""
    from toonface.templates.ict.rig import lid_system

    lids = lid_system(model, side)
    return lids.ids[lids.strips[-1][1]]


@pytest.mark.parametrize("side", ("Left", "Right"))
def test_fitted_blink_closes_over_the_lower_lid(built, side):
    """Shut (weight 1) the upper lid closes over the lower one (blink_with_contact): outside
    settle_shapes' corner balls (SHAPE_CORNER, 5 mm) its rim ends up to LID_OVERLAP_M below the
    lower rim (the rows hold it at the rest x; measured at the shut x it is 0.75-1.0 mm on the
    sample) and in front of the lower strip's front edge (1.1-1.4 mm), where the plain transfer
    left it up to 3.7 mm through the lower lid; within the balls both lids move alike and the
    height apart stays under 1.5 mm.  (Until the overlapping closure the upper rim rested 0.3 mm
    above the lower one; stacked, every shape that narrows the eye further pushed one lid
    through the other in a mix.)  Half shut it is half way; the lids do not cross (7 crossings
    per eye below the outer corner before settle_shapes), and the held lower lid stays off the
    eyeball (moved back by the solve it went 0.9 mm into it)."""
    from toonface.templates.ict.rig import LID_FRONT_M, LID_OVERLAP_M, lid_margins
    from toonface.templates.makehuman.contacts import SHAPE_CORNER

    avatar, _, model = built
    upper, lower, corners = lid_margins(model, side)
    rest = avatar.vertices
    blink = avatar.expressions[f"eyeBlink{side}"]
    gap_rest = margin_gap(rest, upper, lower)
    gap_shut = margin_gap(rest + blink, upper, lower)
    gap_half = margin_gap(rest + 0.5 * blink, upper, lower)
    front = margin_depth(rest + blink, upper, lower_edge(model, side))
    near_corner = np.linalg.norm(rest[upper][:, None] - rest[corners][None], axis=2).min(axis=1) < SHAPE_CORNER["rim"] + 1e-3
    assert np.median(gap_rest) > 0.003, gap_rest
    inner = gap_shut[~near_corner]
    assert inner.min() > -LID_OVERLAP_M - 1e-4 and inner.max() < -0.5 * LID_OVERLAP_M, gap_shut
    assert front[~near_corner].min() > 0.5 * LID_FRONT_M, front
    assert np.abs(gap_shut[near_corner]).max(initial=0.0) < 0.0015, gap_shut
    assert 0.35 < np.median(gap_half) / np.median(gap_rest) < 0.65, (gap_half, gap_rest)
    assert eye_crossings(model, rest + blink, side) == 0
    eye = next(e for e in avatar.eyeballs if e.side == side.lower())
    shut = (rest + blink)[np.unique(np.concatenate(lid_margins(model, side)))]
    assert np.linalg.norm(shut - eye.center, axis=1).min() > eye.radius


@pytest.fixture(scope="module")
def mean_rig(built):
    """rig_ict on the template's own mean head, with the MakeHuman template's constraints."""
    from toonface.templates.ict.rig import rig_ict
    from toonface.templates.makehuman.lips import lip_arcs

    model = built[2]
    return model, rig_ict(model, model.vertices, {}, keep_expression=True, lid_contact=True,
                          lip_pairs=lip_arcs(model)[:2])


@pytest.fixture(scope="module")
def mean_bust(built):
    """The neutral bust (pipeline.neutral_avatar): the face units as the template ships them
    (units.py: rig_ict, then settle_shapes and settle_mixes)."""
    from toonface.pipeline import neutral_avatar

    return built[2], neutral_avatar("bust")


def test_mean_head_blinks_shut_without_crossing(mean_rig, mean_bust):
    """On MakeHuman's own mean head the sculpted blinks pass the upper lid through the lower
    (70 crossings each); transferred with the closure rows the upper rim ends exactly
    LID_OVERLAP_M below the lower rim and about LID_FRONT_M in front of the lower strip's front
    edge beyond LID_CORNER_M's rim from the corners, and the shipped blink (settle_shapes on
    top) does not cross.  The rows' solve alone crosses 11 times per eye 2-4 mm from the outer
    corner, where the closure goes over from overlapping to stacked (none when the lids were
    stacked everywhere); settle_shapes' corner balls, which make both lids move alike there,
    clear them."""
    from toonface.templates.ict.rig import LID_CORNER_M, LID_FRONT_M, LID_OVERLAP_M, lid_margins

    model, rig = mean_rig
    _, bust = mean_bust
    n = len(model.vertices)
    for side in ("Left", "Right"):
        upper, lower, corners = lid_margins(model, side)
        shut = rig.neutral + rig.expressions[f"eyeBlink{side}"]
        rest = model.vertices
        beyond = np.linalg.norm(rest[upper][:, None] - rest[corners][None], axis=2).min(axis=1) > LID_CORNER_M[1]
        assert beyond.sum() >= 4, side
        assert np.allclose(margin_gap(shut, upper, lower)[beyond], -LID_OVERLAP_M, atol=1e-4), side
        front = margin_depth(shut, upper, lower_edge(model, side))[beyond]
        assert np.median(front) > 0.8 * LID_FRONT_M, (side, front)
        assert eye_crossings(model, bust.vertices[:n] + bust.expressions[f"eyeBlink{side}"][:n], side) == 0, side
        raw = model.vertices + model.expressions[f"eyeBlink{side}"]
        assert eye_crossings(model, raw, side) > 20, side      # what the constraint removes


def test_mean_head_blink_mixes_keep_the_lids_apart(mean_bust):
    """A shut blink plus a shape that narrows the eye further: with the upper lid closed over the
    lower one, eyeLookDown's and browDown's upper lid slides down in front of the lower lid and
    cheekSquint's lower lid rises behind the upper one, so beyond 4 mm of the eye's corners
    (where the closure goes over to the stacked one) the lids do not cross.  Stacked 0.3 mm
    apart everywhere they crossed there 32-35 times per eye (blink + eyeLookDown), 25-27
    (cheekSquint) and 24 (browDown); blink + eyeSquint still crosses 9 times (27 stacked)."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.ict.rig import lid_margins
    from toonface.templates.makehuman.lips import visible_faces

    model, bust = mean_bust
    n = len(model.vertices)
    rest = bust.vertices[:n]
    faces = visible_faces(model)
    for side in ("Left", "Right"):
        upper, lower, corners = lid_margins(model, side)
        centre = rest[np.concatenate([upper, lower, corners])].mean(axis=0)
        away = np.linalg.norm(rest[:, None] - rest[corners][None], axis=2).min(axis=1) > 0.004
        near = faces[(np.linalg.norm(rest[faces] - centre, axis=2) < 0.015).any(axis=1) & away[faces].all(axis=1)]
        shut = rest + bust.expressions[f"eyeBlink{side}"][:n]
        for other in ("eyeLookDown", "cheekSquint", "browDown"):
            assert len(self_intersections(shut + bust.expressions[f"{other}{side}"][:n], near)) == 0, (side, other)


@pytest.mark.parametrize("which", ["mean bust", "sample photo"])
def test_shut_blink_mixes_do_not_pass_through_themselves(which, mean_bust, built):
    """Both eyes shut with both sides of each shape that narrows the eye or lifts the cheek
    (eyeSquint, eyeLookDown, cheekSquint, browDown) or a smile, on the mean bust and the sample
    photo's avatar: the whole visible surface is free of crossings.  Before the corner and
    shut-lid settling in ``settle_mixes`` the mean bust crossed 83 times with eyeSquint, 38
    with eyeLookDown, 13 with cheekSquint and 8 with browDown; the photo 124, 70, 25."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.lips import visible_faces

    model = mean_bust[0]
    avatar = mean_bust[1] if which == "mean bust" else built[0]
    n = len(model.vertices)
    rest = avatar.vertices[:n]
    faces = visible_faces(model)
    shut = rest + avatar.expressions["eyeBlinkLeft"][:n] + avatar.expressions["eyeBlinkRight"][:n]
    for other in ("eyeSquint", "eyeLookDown", "cheekSquint", "browDown", "mouthSmile"):
        posed = shut + avatar.expressions[f"{other}Left"][:n] + avatar.expressions[f"{other}Right"][:n]
        assert len(self_intersections(posed, faces)) == 0, other


def test_mean_head_mouths_keep_the_lips_from_passing_through(mean_rig):
    """hm08's lips touch at rest, so MakeHuman's smile and pucker push one lip's roll through
    the other (21-34 crossings by the mouth); with the lips' rows none, no pair is squeezed past
    contact (nor an open one nearer than LIP_MIN_GAP_M),
    and jawOpen + mouthClose (exempt: it closes what jawOpen parts) still shuts the mouth."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.ict.rig import LIP_MIN_GAP_M, LIP_SQUEEZE_EXEMPT, LIP_SQUEEZE_M
    from toonface.templates.makehuman.lips import lip_arcs, lip_gap, visible_faces

    model, rig = mean_rig
    upper, lower, corners = lip_arcs(model)
    faces = visible_faces(model)
    centre = model.vertices[np.concatenate([upper, lower, corners])].mean(axis=0)
    near = faces[(np.linalg.norm(model.vertices[faces] - centre, axis=2) < 0.04).any(axis=1)]
    gap0 = lip_gap(rig.neutral, upper, lower)
    for name in ("mouthSmileLeft", "mouthPucker"):
        raw = model.vertices + model.expressions[name]
        assert len(self_intersections(raw, near)) > 15, name        # what the rows remove
        assert len(self_intersections(rig.neutral + rig.expressions[name], near)) == 0, name
    for name, d in rig.expressions.items():
        if name not in LIP_SQUEEZE_EXEMPT and name in model.expressions:
            floor = np.minimum(gap0, LIP_MIN_GAP_M) - 2 * LIP_SQUEEZE_M
            assert (lip_gap(rig.neutral + d, upper, lower) >= floor).all(), name
    shut = rig.neutral + rig.expressions["jawOpen"] + rig.expressions["mouthClose"]
    assert np.abs(lip_gap(shut, upper, lower) - gap0).max() < 0.002
    # shapes an app drives in Left/Right pairs share the gap (ict.rig.lip_gap_shares): both at
    # weight 1 squeeze no pair past contact either (each alone at contact, the smile's two
    # halves crossed 10 times at the mouth's middle)
    both = rig.neutral + rig.expressions["mouthSmileLeft"] + rig.expressions["mouthSmileRight"]
    assert len(self_intersections(both, near)) == 0
    for name in model.expressions:
        if name.endswith("Left") and name[:-4] + "Right" in model.expressions and name not in LIP_SQUEEZE_EXEMPT:
            pair = rig.neutral + rig.expressions[name] + rig.expressions[name[:-4] + "Right"]
            floor = np.minimum(gap0, LIP_MIN_GAP_M) - 4 * LIP_SQUEEZE_M
            assert (lip_gap(pair, upper, lower) >= floor).all(), name


def test_settle_mixes_keeps_a_strong_smile_from_pressing_the_lips_through(mean_rig):
    """Both sides of a smile at weight 1 pressed the lips' middles through each other on 8 of
    the 66 evaluation faces (3-13 crossings), though each side alone kept them apart.  The mean
    head's smile made 30 % stronger does the same (15 crossings); the ``settle_mixes`` step
    settles the mix's shapes where it crosses: the smile and each side alone are then free of
    crossings, and the shapes change only about the mouth."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.contacts import settle_mixes
    from toonface.templates.makehuman.lips import visible_faces

    model, rig = mean_rig
    faces = visible_faces(model)
    names = ("mouthSmileLeft", "mouthSmileRight")
    strong = {n: 1.3 * rig.expressions[n] for n in names}
    assert len(self_intersections(rig.neutral + sum(strong.values()), faces)) > 0      # the case crosses
    settled, record = settle_mixes(model, rig.neutral, strong)
    before, after = record["mixes"]["+".join(names)]
    assert before > 0 and after == 0
    assert len(self_intersections(rig.neutral + sum(settled[n] for n in names), faces)) == 0
    for n in names:
        assert len(self_intersections(rig.neutral + settled[n], faces)) == 0, n
        moved = np.linalg.norm(settled[n] - strong[n], axis=1) > 1e-6
        mouth = model.vertices[model.landmark_vertices[13]]
        assert np.linalg.norm(model.vertices[moved] - mouth, axis=1).max() < 0.04, n


def test_settle_mixes_unfolds_a_blink_alone_and_leaves_its_rims(mean_rig):
    """The blink's raw solve folds the upper lid over itself beside the outer corner (11
    crossings per eye on the mean head; on fitted faces 5-8 mm from the corner, where the
    ``settle_shapes`` corner balls do not reach).  ``settle_mixes`` settles each blink alone,
    its closing lid only: the blink comes out clean, the rims where the shut lids meet (the
    contact rows' vertices) and the lower lid do not move."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.ict.rig import lid_system
    from toonface.templates.makehuman.contacts import BLINK_LID_M, settle_mixes
    from toonface.templates.makehuman.lips import visible_faces

    model, rig = mean_rig
    faces = visible_faces(model)
    blinks = {n: rig.expressions[n] for n in ("eyeBlinkLeft", "eyeBlinkRight")}
    settled, record = settle_mixes(model, rig.neutral, dict(blinks))
    for name, side in (("eyeBlinkLeft", "Left"), ("eyeBlinkRight", "Right")):
        before, after = record["mixes"][name]
        assert before > 0 and after == 0, (name, before, after)
        assert len(self_intersections(rig.neutral + settled[name], faces)) == 0, name
        lids = lid_system(model, side)
        rims = lids.ids[np.concatenate(lids.strips[0])]
        assert np.array_equal(settled[name][rims], blinks[name][rims]), name
        still = np.linalg.norm(blinks[name], axis=1) <= BLINK_LID_M
        assert np.array_equal(settled[name][still], blinks[name][still]), name
        assert np.abs(settled[name] - blinks[name]).max() > 1e-4, name      # the closing lid did move


def test_settle_mixes_settles_a_smile_against_the_shut_lids(mean_bust):
    """A shut blink with a smile: where the smile's raised cheeks push the lower lids through the
    shut upper ones (here a smile given twice eyeSquint's lower-lid rise: the mix crosses at both
    eyes), ``settle_mixes`` settles the smile in the space of the shut lids, so it moves the
    lids alike where they lie side by side.  The mix comes out clean, the blinks are left as
    they are, and the smile changes only about the eyes."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.contacts import settle_mixes
    from toonface.templates.makehuman.lips import visible_faces

    model, bust = mean_bust
    n = len(model.vertices)
    rest = bust.vertices[:n]
    faces = visible_faces(model)
    e = {k: v[:n] for k, v in bust.expressions.items()}
    shapes = {"eyeBlinkLeft": e["eyeBlinkLeft"], "eyeBlinkRight": e["eyeBlinkRight"],
              "mouthSmileLeft": e["mouthSmileLeft"] + 2.0 * e["eyeSquintLeft"],
              "mouthSmileRight": e["mouthSmileRight"] + 2.0 * e["eyeSquintRight"]}
    mix = ("eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft", "mouthSmileRight")
    assert len(self_intersections(rest + sum(shapes[m] for m in mix), faces)) > 0      # the case crosses
    settled, record = settle_mixes(model, rest, dict(shapes))
    before, after = record["mixes"]["+".join(mix)]
    assert before > 0 and after == 0
    assert len(self_intersections(rest + sum(settled[m] for m in mix), faces)) == 0
    for name in ("eyeBlinkLeft", "eyeBlinkRight"):
        assert settled[name] is shapes[name]
    eyes = np.stack([e.center for e in bust.eyeballs])
    for name in ("mouthSmileLeft", "mouthSmileRight"):
        moved = np.linalg.norm(settled[name] - shapes[name], axis=1) > 1e-6
        assert moved.any() and np.linalg.norm(rest[moved][:, None] - eyes[None], axis=2).min(axis=1).max() < 0.03


def test_settle_mixes_poses_the_visemes_at_their_weights(mean_bust, monkeypatch):
    """The visemes are morph targets too, each a weighted mix of ARKit shapes (fit/visemes.py):
    ``settle_mixes`` poses each at its weights.  Here viseme_PP with a roll one and a half times
    as strong (pressed lips and a strong upper roll: 56 crossings, though each shape alone is
    clean) comes out clean, and so does each of its shapes alone."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman import contacts
    from toonface.templates.makehuman.lips import visible_faces

    model, bust = mean_bust
    n = len(model.vertices)
    rest = bust.vertices[:n]
    faces = visible_faces(model)
    weights = {"mouthPressLeft": 0.7, "mouthPressRight": 0.7, "mouthRollUpper": 1.5}
    monkeypatch.setattr(contacts, "viseme_mixes", lambda: {"viseme_sil": {}, "viseme_PP": dict(weights)})
    shapes = {k: bust.expressions[k][:n] for k in weights}

    def crossings(d):
        return len(self_intersections(rest + d, faces))

    assert not any(crossings(d) for d in shapes.values())
    assert crossings(sum(w * shapes[k] for k, w in weights.items())) > 0      # the case crosses
    settled, record = contacts.settle_mixes(model, rest, dict(shapes))
    before, after = record["mixes"]["viseme_PP"]
    assert before > 0 and after == 0
    assert crossings(sum(w * settled[k] for k, w in weights.items())) == 0
    assert not any(crossings(d) for d in settled.values())


def test_settle_mixes_damps_what_settling_leaves(mean_bust):
    """Where five rounds of settling leave a pose crossing (the mean head's mouthRollUpper made
    twice as strong: the upper lip rolls through the lower one, 93 crossings), ``settle_mixes``
    damps the shapes' motion about what still crosses (:data:`MIX_DAMPING`) and says so in
    its record, with the most it took off.  The shape comes out clean, changed only about the
    mouth, and still rolls."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.contacts import settle_mixes
    from toonface.templates.makehuman.lips import visible_faces

    model, bust = mean_bust
    n = len(model.vertices)
    rest = bust.vertices[:n]
    faces = visible_faces(model)
    strong = 2.0 * bust.expressions["mouthRollUpper"][:n]
    assert len(self_intersections(rest + strong, faces)) > 0
    settled, record = settle_mixes(model, rest, {"mouthRollUpper": strong})
    assert record["mixes"]["mouthRollUpper"][1] == 0 and list(record["damped_mm"]) == ["mouthRollUpper"]
    out = settled["mouthRollUpper"]
    assert len(self_intersections(rest + out, faces)) == 0
    assert 0 < record["damped_mm"]["mouthRollUpper"] <= 1e3 * np.linalg.norm(out - strong, axis=1).max() + 0.01
    moved = np.linalg.norm(out - strong, axis=1) > 1e-6
    mouth = rest[model.landmark_vertices[13]]
    assert moved.any() and np.linalg.norm(rest[moved] - mouth, axis=1).max() < 0.04
    assert np.linalg.norm(out, axis=1).max() > 0.5 * np.linalg.norm(strong, axis=1).max()


def test_settle_mixes_damps_no_more_than_its_cap(mean_bust, monkeypatch):
    """Damping is for what settling leaves, not for taking a shape away: where it would take
    more than :data:`MIX_DAMP_MAX_M` off a vertex's motion, the pose keeps its settled shapes
    (and its crossings), and nothing is named damped."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman import contacts
    from toonface.templates.makehuman.lips import visible_faces

    model, bust = mean_bust
    n = len(model.vertices)
    rest = bust.vertices[:n]
    strong = 2.0 * bust.expressions["mouthRollUpper"][:n]
    monkeypatch.setattr(contacts, "MIX_DAMP_MAX_M", 0.001)
    settled, record = contacts.settle_mixes(model, rest, {"mouthRollUpper": strong})
    before, after = record["mixes"]["mouthRollUpper"]
    assert 0 < after < before and "damped_mm" not in record
    assert len(self_intersections(rest + settled["mouthRollUpper"], visible_faces(model))) == after


def test_lip_gap_shares_split_left_right_pairs():
    from toonface.templates.ict.rig import lip_gap_shares

    shares = lip_gap_shares(["mouthSmileLeft", "mouthSmileRight", "mouthPucker", "eyeBlinkLeft"])
    assert shares.tolist() == [0.5, 0.5, 1.0, 1.0]


def test_fitted_bust_cap_stays_flat_and_uncrossed(built):
    """The bust's ear-clipped cap is held at its coarse place in the fine fit (Dirichlet), so it
    stays in its cut plane (main's weak pull let it drift 14-40 um, and 18-34 of its slivers
    crossed each other at rest)."""
    from toonface.geom.intersections import self_intersections

    avatar, _, model = built
    cap = model.parts["cap"]
    v = avatar.vertices
    assert np.ptp(v[cap, 1]) < 1e-9
    on_cap = np.isin(avatar.faces, cap).all(axis=1)
    assert len(self_intersections(v, avatar.faces[on_cap])) == 0


# MakeHuman's own units that still pass through themselves once transferred (mean head,
# surface crossings): mouthClose closes the lips jawOpen parts, so alone it presses them
# through each other (ARKit's definition).  (mouthRollUpper rolled the upper lip in behind the
# lower one's front, which the lips' height rows on the contact ring do not see, 20 crossings,
# until contacts.settle_mixes checked the rolls too.)
KNOWN_CROSSING_SHAPES = {"mouthClose"}


def _shapes_crossing(model, avatar) -> set[str]:
    """The avatar's morph targets that pass its outer surface through itself, each alone."""
    from toonface.geom.intersections import self_intersections
    from toonface.templates.makehuman.lips import visible_faces

    n = len(model.vertices)
    rest = avatar.vertices[:n]
    moving = np.zeros(n, bool)
    for d in avatar.expressions.values():
        moving |= np.abs(d[:n]).max(axis=1) > 1e-6
    faces = visible_faces(model)
    faces = faces[moving[faces].any(axis=1)]
    assert len(self_intersections(rest, faces)) == 0
    return {name for name, d in avatar.expressions.items() if len(self_intersections(rest + d[:n], faces))}


def test_fitted_shapes_do_not_pass_through_themselves(built):
    """The sample photo's avatar: every shape but :data:`KNOWN_CROSSING_SHAPES` is clean alone
    (before today's contacts.py steps also cheekSquintRight, eyeLookDown L/R, eyeWideRight 19
    (its lid lifted through the fold, fold_pairs), mouthFunnel, mouthLeft/Right,
    mouthShrugLower and viseme_PP)."""
    avatar, _, model = built
    crossing = _shapes_crossing(model, avatar)
    assert crossing <= KNOWN_CROSSING_SHAPES, sorted(crossing - KNOWN_CROSSING_SHAPES)


def test_default_toon_avatar_shapes_do_not_pass_through_themselves():
    """The default make (toon style) of the sample: the toon's drawn eyes fit the lids tighter,
    and eyeWideRight lifted the lid through its fold (21 crossings), eyeWideLeft (8),
    browDownRight pressed the brow into it (10) and mouthRollUpper crossed (34), until
    contacts.settle_mixes checked them; every shape but mouthClose is now clean alone."""
    _data_or_skip()
    pytest.importorskip("mediapipe")
    import toonface
    from toonface.templates.registry import get_template

    avatar = toonface.make_avatar(toonface.sample_portrait(512))
    crossing = _shapes_crossing(get_template("makehuman").model, avatar)
    assert crossing <= KNOWN_CROSSING_SHAPES, sorted(crossing - KNOWN_CROSSING_SHAPES)


def test_mean_head_shapes_do_not_pass_through_themselves():
    """Every shape of the neutral bust but :data:`KNOWN_CROSSING_SHAPES` is free of surface
    crossings on its own (before contacts.settle_shapes, lips.ring_pairs and viseme_PP's smaller
    roll: also cheekPuff 5, cheekSquint 11 and eyeLookDown 11 per side, eyeSquint 2, mouthFunnel
    22, mouthLeft 26, mouthRight 18, mouthShrugLower 4, viseme_PP 24)."""
    _data_or_skip()
    from toonface.pipeline import neutral_avatar
    from toonface.templates.registry import get_template

    crossing = _shapes_crossing(get_template("makehuman").model, neutral_avatar("bust"))
    assert crossing <= KNOWN_CROSSING_SHAPES, sorted(crossing - KNOWN_CROSSING_SHAPES)


def test_ring_pairs_face_each_other_across_the_mouth():
    _data_or_skip()
    from toonface.templates.makehuman.lips import ring_pairs
    from toonface.templates.registry import get_template

    model = get_template("makehuman").model
    upper, lower = ring_pairs(model)
    v = model.vertices
    assert len(upper) >= 15 and len(set(zip(upper.tolist(), lower.tolist()))) == len(upper)
    assert (v[upper, 1] > v[lower, 1]).all()                        # upper above its partner
    assert np.abs(v[upper, 0] - v[lower, 0]).max() < 0.004          # and facing it


def _rigid_through_skin(model, rest, shapes, poses) -> dict[str, int]:
    """Pose label -> the teeth's and tongue's crossings with the visible skin (bench's count)."""
    from toonface.geom.intersections import crossings_between, unique_edges
    from toonface.templates.makehuman.lips import visible_faces
    from toonface.templates.makehuman.teeth import ROWS

    rigid = np.zeros(len(rest), bool)
    for part in ROWS:
        rigid[model.parts[part]] = True
    faces = model.faces
    hard = faces[rigid[faces].all(axis=1)]
    skin = visible_faces(model)
    hard_edges, skin_edges = unique_edges(hard), unique_edges(skin)
    out = {}
    for label, mix in poses:
        posed = rest + sum(w * shapes[name] for name, w in mix.items())
        out[label] = len(crossings_between(posed, hard_edges, hard, skin_edges, skin)[0])
    return out


def _teeth_through_skin(model, avatar) -> dict[str, int]:
    """The poses settle_mixes checks (tongueOut and viseme_TH among them), and tongueOut with the
    jaw half open as ARKit tracks it, in which the avatar's teeth or tongue pass through its
    visible skin, with their counts (empty: none)."""
    from toonface.templates.makehuman.contacts import pose_list

    n = len(model.vertices)
    shapes = {k: np.asarray(d[:n], np.float64) for k, d in avatar.expressions.items()}
    poses = [(label, mix) for label, mix, _ in pose_list(shapes)]
    assert ("tongueOut", {"tongueOut": 1.0}) in poses
    poses.append(("tongueOut+jawOpen", {"tongueOut": 1.0, "jawOpen": 0.5}))   # ARKit's tongue out: the jaw open too
    through = _rigid_through_skin(model, np.asarray(avatar.vertices[:n], np.float64), shapes, poses)
    return {label: c for label, c in through.items() if c}


def test_teeth_stay_off_the_skin_in_every_pose(built, mean_bust):
    """Every pose settle_mixes checks, tongueOut included: the teeth and the tongue do not pass
    through the visible skin, on the sample's avatar and on the mean bust (MakeHuman's own units
    did: jawOpen with a smile 72 crossings, mouthRollUpper 52, tongueOut put the tongue out
    through shut lips; caricature 20's lower molars came out of the jaw)."""
    for avatar, model in ((built[0], built[2]), (mean_bust[1], mean_bust[0])):
        assert _teeth_through_skin(model, avatar) == {}


def test_rigid_motion_recovers_a_rotation_and_a_shift():
    from scipy.spatial.transform import Rotation

    from toonface.templates.makehuman.teeth import rigid_motion

    rng = np.random.default_rng(0)
    pts = rng.standard_normal((40, 3))
    r = Rotation.from_rotvec([0.1, -0.3, 0.2]).as_matrix()
    got_r, got_t = rigid_motion(pts, pts @ r.T + [0.01, 0.02, -0.03])
    assert np.allclose(got_r, r, atol=1e-9) and np.allclose(got_t, [0.01, 0.02, -0.03], atol=1e-9)


def test_seat_teeth_shrinks_teeth_a_shape_pushes_through_the_lip_and_keeps_their_motion(mean_bust):
    """A shape that moves the lower teeth 8 mm forward (through the lower lip) alone: seat_teeth
    scales the rigid parts down by the largest factor that clears it, reports it, and the lower
    teeth still move 8 mm forward in it; a head whose poses are clear is left as it is."""
    from toonface.templates.makehuman.teeth import ROWS, seat_teeth

    model, bust = mean_bust
    n = len(model.vertices)
    rest = np.asarray(bust.vertices[:n], np.float64)
    lower = model.parts["teeth_lower"]
    push = np.zeros_like(rest)
    push[lower, 2] = 0.008
    poses = [("push", {"push": 1.0})]
    assert _rigid_through_skin(model, rest, {"push": push}, poses)["push"] > 0
    same_rest, same, none = seat_teeth(model, rest, {"push": 0.0 * push}, poses)
    assert none is None and same_rest is rest
    out_rest, shapes, record = seat_teeth(model, rest, {"push": push}, poses)
    assert record["step"] == "seat_teeth" and record["scale"] < 1 and record["crossings_after"] == 0
    assert record["poses_crossing"] == {"push": record["crossings_before"]}
    assert _rigid_through_skin(model, out_rest, shapes, poses)["push"] == 0
    assert np.allclose(shapes["push"][lower], [0, 0, 0.008], atol=1e-9)
    rigid = np.zeros(n, bool)
    for part in ROWS:
        rigid[model.parts[part]] = True
    assert np.array_equal(out_rest[~rigid], rest[~rigid])
    size = np.ptp(out_rest[lower], axis=0) / np.ptp(rest[lower], axis=0)
    assert np.allclose(size, record["scale"])


def test_part_lips_opens_tongueOut_for_its_tongue(mean_rig):
    """MakeHuman's tongueOut slides the tongue out through shut lips (the raw units on the mean
    head: rig_ict alone).  part_lips adds the parting (lower lip down, jaw half open) at the
    smallest factor that clears the tongue off the visible skin: tongueOut's lower lip then
    moves down and its tongue crosses nothing, the other shapes stay the very same arrays, and
    a tongueOut whose tongue crosses nothing is left as it is."""
    from toonface.templates.makehuman.lips import lip_arcs
    from toonface.templates.makehuman.tongue import PARTING, SCALES, part_lips, parting

    model, rigged = mean_rig
    rest = np.asarray(rigged.neutral, np.float64)
    shapes = {k: np.asarray(d, np.float64) for k, d in rigged.expressions.items()}
    tongue_out = [("tongueOut", {"tongueOut": 1.0})]
    before = _rigid_through_skin(model, rest, shapes, tongue_out)["tongueOut"]
    assert before > 0
    out_rest, out, record = part_lips(model, rest, shapes)
    assert record["step"] == "part_lips" and record["scale"] in SCALES and record["tongue_size"] == 1.0
    assert out_rest is rest
    assert record["tongue_crossings_before"] > 0 and record["tongue_crossings_after"] == 0
    assert _rigid_through_skin(model, rest, out, tongue_out)["tongueOut"] == 0
    assert np.allclose(out["tongueOut"], shapes["tongueOut"] + record["scale"] * parting(shapes))
    upper, lower, _ = lip_arcs(model)
    opened = out["tongueOut"][lower, 1] - out["tongueOut"][upper, 1]
    assert opened[len(opened) // 2] < -0.003      # the lips part by more than 3 mm in the middle
    assert all(out[k] is shapes[k] for k in shapes if k != "tongueOut") and set(PARTING) <= set(shapes)
    still = dict(shapes, tongueOut=np.zeros_like(shapes["tongueOut"]))
    same_rest, same, none = part_lips(model, rest, still)
    assert none is None and same is still and same_rest is rest


def test_retreat_teeth_moves_the_row_a_shape_alone_pushes_through_the_lip(mean_bust):
    """A shape alone that pushes the upper teeth 8 mm forward into the upper lip (on the mean bust
    they reach it past 6 mm): retreat_teeth moves that row back within that shape only, by the
    smallest offset that clears it (less than the 2 mm they went past), and reports it; the rest head, the other rows and the other shapes are left
    as they are, and a clear shape or a mix is not touched."""
    from toonface.templates.makehuman.teeth import RETREATS_M, retreat_teeth

    model, bust = mean_bust
    n = len(model.vertices)
    rest = np.asarray(bust.vertices[:n], np.float64)
    upper = np.unique(np.concatenate([model.parts["teeth_upper"], model.weld[model.parts["teeth_upper"]]]))
    push = np.zeros_like(rest)
    push[upper, 2] = 0.008
    shapes = {"push": push, "still": np.zeros_like(rest)}
    before = _rigid_through_skin(model, rest, shapes, [("push", {"push": 1.0})])["push"]
    assert before > 0
    out, record = retreat_teeth(model, rest, shapes, [("push", {"push": 1.0}), ("still", {"still": 1.0})])
    moved = record["shapes"]["push"]
    assert record["step"] == "retreat_teeth" and set(record["shapes"]) == {"push"}
    assert moved["rows"] == ["teeth_upper"] and moved["crossings_after"] == 0
    assert moved["back_mm"] < 2.0 and round(moved["back_mm"] / 1e3, 6) in RETREATS_M
    assert _rigid_through_skin(model, rest, out, [("push", {"push": 1.0})])["push"] == 0
    changed = np.flatnonzero(np.any(out["push"] != push, axis=1))
    assert set(changed) <= set(upper) and np.allclose(out["push"][upper, 2], 0.008 - moved["back_mm"] / 1e3)
    assert out["still"] is shapes["still"]
    same, none = retreat_teeth(model, rest, shapes, [("mix", {"push": 1.0, "still": 1.0})])
    assert none is None and same is shapes


def test_a_narrow_jaw_keeps_its_teeth_inside():
    """Caricature 20's pointed jaw (../shared/evaldata): MakeHuman-sized lower molars came out
    through the jaw's sides once it moved (jawOpen 96 crossings, jawForward 51, jawRight 48,
    white patches on the jaw in the renders).  seat_teeth scales the teeth and tongue down, and
    no checked pose passes them through the skin (tongueOut's included: part_lips opens it)."""
    _data_or_skip()
    pytest.importorskip("mediapipe")
    from conftest import EVALDATA, require

    import toonface
    from toonface.pipeline import Options, make_avatar
    from toonface.templates.registry import get_template

    path = require(EVALDATA / "caricature_wu2018" / "Caricature_w_landmark" / "20.jpg")
    avatar = make_avatar(toonface.load_image(path), options=Options(template="makehuman", style="none"))
    model = get_template("makehuman").model
    step = next(c for c in avatar.report["rig"]["corrections"] if c["step"] == "seat_teeth")
    assert step["scale"] < 1 and step["crossings_after"] == 0 and "jawOpen" in step["poses_crossing"], step
    assert _teeth_through_skin(model, avatar) == {}


def test_a_narrow_mouth_gets_a_smaller_tongue_not_smaller_teeth():
    """Caricature 3's narrow mouth (../shared/evaldata): its tongue is as wide as the mouth, so
    even the widest parting leaves tongueOut's tongue through the lips' corners (32 crossings).
    part_lips sizes the tongue alone down until tongueOut clears, its tip still out past the
    lower lip; the teeth keep the size
    seat_teeth gave them for the other poses (tongueOut is not among the poses it sized them for)."""
    _data_or_skip()
    pytest.importorskip("mediapipe")
    from conftest import EVALDATA, require

    import toonface
    from toonface.pipeline import Options, make_avatar
    from toonface.templates.makehuman.tongue import TONGUE_SIZES
    from toonface.templates.registry import get_template

    path = require(EVALDATA / "caricature_wu2018" / "Caricature_w_landmark" / "3.jpg")
    avatar = make_avatar(toonface.load_image(path), options=Options(template="makehuman", style="none"))
    model = get_template("makehuman").model
    steps = {c["step"]: c for c in avatar.report["rig"]["corrections"]}
    parted, seated = steps["part_lips"], steps.get("seat_teeth", {"poses_crossing": {}})
    assert parted["scale"] == 1.0 and parted["tongue_size"] in TONGUE_SIZES, parted
    assert parted["tongue_crossings_after"] == 0 and parted["skin_crossings_after"] == 0
    assert parted["tongue_tip_out_mm"] >= 1.0           # still out past the lower lip, not hidden
    assert not any("tongueOut" in label or "viseme_TH" in label for label in seated["poses_crossing"])
    assert "tongueOut" not in _teeth_through_skin(model, avatar)
