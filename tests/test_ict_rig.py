"""The rigged, atlas-textured ICT-FaceKit avatar (rig_ict.py, texture_ict.py, pipeline wiring).

Reads ../shared/ict-facekit and skips (with the reason) where it is absent.  One avatar is built
for the whole module.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toonface.landmarks import topology as mpt

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "ict-facekit"

pytestmark = pytest.mark.skipif(not (ICT / "FaceXModel" / "generic_neutral_mesh.obj").is_file(),
                                reason=f"ICT-FaceKit data not found at {ICT}")


@pytest.fixture(scope="module")
def built():
    import toonface
    from toonface.pipeline import Options, make_avatar
    from toonface.templates.registry import get_template

    opt = Options(template=f"ict:{ICT}")
    image = toonface.sample_portrait(768)
    avatar = make_avatar(image, options=opt)
    return avatar, get_template(opt.template).model


def test_52_arkit_targets_on_the_head(built):
    avatar, model = built
    assert list(avatar.expressions) == list(mpt.ARKIT_NAMES)
    assert len(avatar.expressions) == 52
    for name, d in avatar.expressions.items():
        assert d.shape == avatar.vertices.shape, name
        assert np.abs(d).max() > 1e-4, f"{name} moves nothing"
    assert avatar.report["rig"]["morph_targets"] == 52
    assert not any("not transferred" in w for w in avatar.report["warnings"])


def test_seams_stay_closed_in_every_shape(built):
    avatar, model = built
    weld = model.weld
    assert np.array_equal(avatar.vertices[weld], avatar.vertices)
    for name in avatar.expression_names:
        posed = avatar.pose({name: 1.0})
        assert np.array_equal(posed[weld], posed), name


def test_jaw_open_moves_chin_and_lower_teeth(built):
    avatar, model = built
    d = avatar.expressions["jawOpen"]
    chin = model.parts["landmarks68_vertices"][8]
    assert d[chin, 1] < -0.01                       # more than a centimetre down
    lower = d[model.parts["teeth_lower"]]
    upper = d[model.parts["teeth_upper"]]
    assert lower[:, 1].mean() < -0.008
    assert 0.4 < lower[:, 1].mean() / d[chin, 1] < 1.2
    assert np.abs(upper).max() < 1e-4
    # rigid: the lower teeth keep their shape (pairwise distances) when the jaw opens
    v0 = avatar.vertices[model.parts["teeth_lower"]][::50]
    v1 = v0 + lower[::50]
    dist0 = np.linalg.norm(v0[:, None] - v0[None], axis=2)
    dist1 = np.linalg.norm(v1[:, None] - v1[None], axis=2)
    assert np.abs(dist1 - dist0).max() < 0.0015


def test_blink_left_closes_the_left_lid(built):
    avatar, model = built
    lm = model.parts["landmarks68_vertices"]
    upper, lower = lm[[43, 44]], lm[[47, 46]]       # iBUG left eye (subject's left, +x)
    assert avatar.vertices[upper, 0].mean() > 0
    rest = avatar.vertices
    blink = avatar.pose({"eyeBlinkLeft": 1.0})
    gap0 = np.linalg.norm(rest[upper] - rest[lower], axis=1)
    gap1 = np.linalg.norm(blink[upper] - blink[lower], axis=1)
    assert np.all(gap0 > 0.004)
    assert np.all(gap1 < 0.0025), (gap0, gap1)
    assert np.all(blink[upper, 1] < rest[upper, 1] - 0.003)   # the upper lid came down
    # the right eye stays open
    r_up, r_lo = lm[[37, 38]], lm[[41, 40]]
    assert np.allclose(np.linalg.norm(blink[r_up] - blink[r_lo], axis=1),
                       np.linalg.norm(rest[r_up] - rest[r_lo], axis=1), atol=5e-4)


def test_eyeballs_only_turn_for_gaze(built):
    avatar, model = built
    ball = model.parts["eyeball_left"]
    for name in ("jawOpen", "mouthSmileLeft", "eyeBlinkLeft", "browInnerUp"):
        assert np.abs(avatar.expressions[name][ball]).max() == 0.0, name
    up = avatar.expressions["eyeLookUpLeft"][ball]
    front = ball[np.argmax(avatar.vertices[ball, 2])]
    assert up[np.searchsorted(ball, front), 1] > 0.002


def test_glb_validates_and_is_small(built, tmp_path):
    from conftest import khronos_report

    avatar, _ = built
    out = avatar.save(tmp_path / "ict", preview=False)
    glb = out / "avatar.glb"
    size = glb.stat().st_size
    assert size < 25 * 2 ** 20, f"{size / 2 ** 20:.1f} MB"
    report = khronos_report(glb, timeout=300)
    issues = report["issues"]
    problems = [m for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0, json.dumps(problems[:20], indent=1)
    assert report["info"]["hasMorphTargets"] is True


def _texel(atlas: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h, w = atlas.shape[:2]
    x = np.clip((uv[..., 0] * w).astype(int), 0, w - 1)
    y = np.clip((uv[..., 1] * h).astype(int), 0, h - 1)
    return atlas[y, x].astype(float)


def test_atlas_face_cell_holds_image_colour(built):
    avatar, model = built
    atlas, uv = avatar.texture.image, avatar.texture.uv
    assert atlas.shape[1] == 2 * atlas.shape[0]
    # the nose bridge / tip region: MediaPipe 195 (bridge) and 5, well inside the face
    img = avatar.input_image
    for mp_id in (195, 5):
        v = model.landmark_vertices[mp_id]
        assert uv[v, 0] < 0.25 and uv[v, 1] < 0.5          # the face cell
        texel = _texel(atlas, uv[v])
        x, y = avatar.landmarks478[mp_id] * (img.shape[1] / avatar.report["input"]["original_size"][0])
        patch = img[int(y) - 2:int(y) + 3, int(x) - 2:int(x) + 3].reshape(-1, 3).astype(float)
        assert np.min(np.linalg.norm(patch - texel, axis=1)) < 30, (mp_id, texel, patch.mean(0))


def test_back_of_head_is_skin_or_hair_not_black(built):
    avatar, model = built
    atlas, uv = avatar.texture.image, avatar.texture.uv
    head = model.parts["head_neck"]
    v = avatar.vertices
    back = head[v[head, 2] < np.percentile(v[head, 2], 10)]
    col = _texel(atlas, uv[back])
    assert col.mean() > 80
    assert np.percentile(col.sum(axis=1), 5) > 150       # no black texels
    # warm (skin / brown hair): red >= blue
    assert np.mean(col[:, 0] >= col[:, 2]) > 0.9


def test_ict_hair_covers_the_crown_and_never_crosses_the_skin(built):
    """ICT's hair shell (fit/hair_shell.py on its outer skin, no joint): the sample's brown hair
    is there, over the crown, and no hair edge passes through the skin (nor a skin edge through
    the hair) at rest, in any of the 52 shapes at full weight, or with every brow shape on; the
    same hair sunk 2 cm towards its centre does cross (the check can fail)."""
    from hair_helpers import HairBodyCrossings

    avatar, model = built
    hair = avatar.hair
    assert hair is not None and hair.joint is None and len(hair.faces) > 500
    assert hair.colour[0] > hair.colour[2]                     # the sample's brown
    skin = np.concatenate([model.parts["face"], model.parts["head_neck"]])
    top = skin[np.argmax(avatar.vertices[skin, 1])]
    above = hair.vertices[np.linalg.norm(hair.vertices[:, [0, 2]] - avatar.vertices[top, [0, 2]], axis=1) < 0.02]
    assert len(above) and above[:, 1].max() > avatar.vertices[top, 1]
    hv, hf = np.asarray(hair.vertices, np.float64), np.asarray(hair.faces)
    lo, hi = hv.min(axis=0) - 0.05, hv.max(axis=0) + 0.05
    near = np.all((avatar.vertices > lo) & (avatar.vertices < hi), axis=1)
    body_f = avatar.faces[near[avatar.faces].all(axis=1)]
    count = HairBodyCrossings(len(avatar.vertices), body_f, hf)
    names = list(avatar.expressions)
    poses = [{}] + [{k: 1.0} for k in names] + [{k: 1.0 for k in names if k.startswith("brow")}]
    crossings = {",".join(w) or "rest": n for w in poses
                 if (n := count(np.asarray(avatar.pose(w), np.float64), hv))}
    assert not crossings, crossings
    centre = hv.mean(axis=0)
    sunk = hv - 0.02 * (hv - centre) / np.linalg.norm(hv - centre, axis=1, keepdims=True)
    assert count(np.asarray(avatar.vertices, np.float64), sunk) > 0


def test_ict_eyeballs_are_painted_clean_discs(built):
    """ICT's eyeballs take fit/eyes.paint_eye's texture in the atlas's eye cell (one front
    projection for both balls): one dark iris disc about the cell's centre, a white sclera all
    round it (no lid or lash stroke cut from the photo), the iris coloured like the photo's."""
    import cv2

    from toonface.templates.ict.texture import ATLAS_COLUMNS, ATLAS_ROWS, EYE_CELL

    avatar, model = built
    atlas = avatar.texture.image
    h, w = atlas.shape[:2]
    cw, ch = w // ATLAS_COLUMNS, h // ATLAS_ROWS
    x0, y0 = (EYE_CELL % ATLAS_COLUMNS) * cw, (EYE_CELL // ATLAS_COLUMNS) * ch
    cell = np.ascontiguousarray(atlas[y0:y0 + ch, x0:x0 + cw, :3])
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float64)
    x, y = ((xx + 0.5) / cw - 0.5) / 0.48, -((yy + 0.5) / ch - 0.5) / 0.48
    on_ball = x * x + y * y < 0.95
    rho = np.arccos(np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, 1.0)))      # angle from the gaze
    lab = cv2.cvtColor(cell.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)
    dark = on_ball & (lab[..., 0] < 80)
    assert dark.any()
    iris = float(rho[dark].max())
    assert 0.2 < iris < 0.9, np.degrees(iris)
    white = on_ball & (rho > iris + 0.05)
    assert white.sum() > 0.3 * on_ball.sum()
    assert lab[white][:, 0].min() > 85, lab[white][:, 0].min()
    ring = on_ball & (rho > 0.55 * iris) & (rho < 0.8 * iris)
    assert np.median(lab[ring][:, 0]) < np.median(lab[white][:, 0]) - 20
    # the sample's brown-grey iris, not a blue or green one
    a, b = np.median(lab[ring][:, 1]), np.median(lab[ring][:, 2])
    assert b > -5 and abs(a) < 25, (a, b)
