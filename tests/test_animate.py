"""toonface.avatar_import (glb -> Avatar) and toonface.apps.animate (One Euro filter, weights files,
video / weights driven MP4s, the ``animate`` command)."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_gl

cv2 = pytest.importorskip("cv2")

from toonface.apps.animate import (  # noqa: E402
    HEAD_CHANNELS,
    OneEuroFilter,
    VideoDriver,
    WeightsPlayer,
    animate,
    euler_to_matrix,
    head_turn,
    matrix_to_euler,
    read_weights,
    write_weights,
)
from toonface.avatar_import import load_glb  # noqa: E402
from toonface.errors import InputNotFoundError, InvalidAvatarError, InvalidWeightsError, OutputError  # noqa: E402

EVALDATA = Path(__file__).resolve().parents[1].parent / "shared" / "evaldata"
CLIP = EVALDATA / "video_vtoonify" / "529_2.mp4"




@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """(the avatar as made, the path of its saved glb) - built once for this module."""
    import toonface
    from toonface.io.gltf_write import write_glb

    avatar = toonface.make_avatar(toonface.sample_portrait(512), options=toonface.Options(style="none", template="builtin"))
    path = tmp_path_factory.mktemp("animate") / "avatar.glb"
    write_glb(avatar, path)
    return avatar, path


@pytest.fixture(scope="module")
def loaded(made):
    return load_glb(made[1])


def _frames(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    return out


# --------------------------------------------------------------------------- load_glb
def test_load_glb_round_trip(made, loaded):
    original, _ = made
    assert loaded.vertices.shape == original.vertices.shape
    np.testing.assert_allclose(loaded.vertices, original.vertices, atol=1e-6)
    np.testing.assert_array_equal(loaded.faces, original.faces)
    assert loaded.expression_names == original.expression_names
    assert len(loaded.expression_names) == 52
    np.testing.assert_array_equal(loaded.texture.image, original.texture.image)
    np.testing.assert_allclose(loaded.texture.uv, original.texture.uv, atol=1e-6)
    w = {"jawOpen": 0.8, "eyeBlinkLeft": 1.0, "mouthSmileRight": 0.4, "eyeLookUpLeft": 0.6, "eyeLookInRight": 0.7}
    np.testing.assert_allclose(loaded.pose(w), original.pose(w), atol=1e-6)  # float32 storage
    assert [e.side for e in loaded.eyeballs] == [e.side for e in original.eyeballs]
    for a, b in zip(loaded.eyeballs, original.eyeballs):
        np.testing.assert_allclose(a.center, b.center, atol=1e-6)
        assert sorted(a.expressions) == sorted(b.expressions)
        assert abs(a.radius - b.radius) < 1e-4
    for a, b in zip(loaded.pose_eyes(w), original.pose_eyes(w)):
        np.testing.assert_allclose(a, b, atol=1e-6)
    assert loaded.camera.scale == 1.0 and loaded.input_image.size == 0


def test_load_glb_errors(made, tmp_path):
    from toonface.io.gltf_write import write_glb

    with pytest.raises(InputNotFoundError, match="nope.glb"):
        load_glb(tmp_path / "nope.glb")
    text = tmp_path / "text.glb"
    text.write_text("hello")
    with pytest.raises(InvalidAvatarError, match="text.glb.*not a binary glTF"):
        load_glb(text)
    truncated = tmp_path / "truncated.glb"
    truncated.write_bytes(made[1].read_bytes()[:200])
    with pytest.raises(InvalidAvatarError, match="truncated.glb"):
        load_glb(truncated)
    static = tmp_path / "static.glb"
    write_glb(replace(made[0], expressions={}), static)
    with pytest.raises(InvalidAvatarError, match="no morph targets"):
        load_glb(static)
    assert load_glb(static, require_morph_targets=False).expressions == {}
    import pygltflib as gl

    other = gl.GLTF2(scenes=[gl.Scene(nodes=[0])], nodes=[gl.Node(name="cube")])
    other.set_binary_blob(b"")
    (tmp_path / "other.glb").write_bytes(b"".join(other.save_to_bytes()))
    with pytest.raises(InvalidAvatarError, match="no 'face' node"):
        load_glb(tmp_path / "other.glb")
    assert InvalidAvatarError.exit_code == 9


# --------------------------------------------------------------------------- One Euro filter
def test_one_euro_constant_input_is_constant():
    f = OneEuroFilter(1.0, 0.05)
    x = np.array([0.3, 0.0, 1.0])
    for _ in range(50):
        y = f(x, 1 / 30)
    np.testing.assert_allclose(y, x, atol=1e-12)


def test_one_euro_reduces_jitter_and_follows_a_step():
    rng = np.random.default_rng(0)
    noisy = 0.5 + 0.05 * rng.standard_normal((300, 8))  # 8 channels at once
    out = OneEuroFilter(1.0, 0.05).filter_series(noisy, 30.0)
    assert out.shape == noisy.shape
    assert noisy[30:].var(axis=0).mean() / out[30:].var(axis=0).mean() > 4.0
    assert abs(out[30:].mean() - 0.5) < 0.01

    step = np.r_[np.zeros(30), np.ones(60)]
    y = OneEuroFilter(1.0, 0.05).filter_series(step, 30.0)
    after = y[30:]
    reached = int(np.argmax(after >= 0.9))
    assert after[reached] >= 0.9 and reached <= 15  # within half a second at 30 fps
    assert y.max() <= 1.0 + 1e-9 and np.all(np.diff(y) >= -1e-12)  # no overshoot, no ringing

    # vectorised == per channel
    a = OneEuroFilter(1.0, 0.5).filter_series(noisy[:, :2], 30.0)
    b = OneEuroFilter(1.0, 0.5).filter_series(noisy[:, 1], 30.0)
    np.testing.assert_allclose(a[:, 1], b)
    with pytest.raises(ValueError):
        OneEuroFilter(min_cutoff=0.0)


def test_euler_round_trip():
    for angles in [(12.0, -20.0, 7.0), (-45.0, 30.0, -15.0), (0.0, 0.0, 0.0)]:
        r = euler_to_matrix(*angles)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(matrix_to_euler(r), angles, atol=1e-9)
    # positive yaw turns the face (+z) towards the subject's left (+x)
    assert euler_to_matrix(30, 0, 0)[0, 2] > 0


# --------------------------------------------------------------------------- weights files
def test_read_weights_csv(tmp_path):
    p = tmp_path / "w.csv"
    p.write_text("# recorded\ntime,jawOpen,eyeBlinkLeft,headYaw\n0.0,0.1,0,5\n0.04,0.2,1,-5\n\n0.08,0.3,0.5,0\n")
    names, w, fps = read_weights(p)
    assert names == ["jawOpen", "eyeBlinkLeft", "headYaw"]
    assert w.shape == (3, 3) and fps == pytest.approx(25.0)
    np.testing.assert_allclose(w[:, 0], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(w[:, 2], [5, -5, 0])  # head angles are degrees, not clamped

    p.write_text("frame,jawOpen\n0,0.5\n1,0.6\n")
    names, w, fps = read_weights(p)
    assert names == ["jawOpen"] and fps is None


@pytest.mark.parametrize("text, message", [
    ("jawOpen,jawOpn\n0.1,0.2\n", r"bad.csv.*column 2.*'jawOpn'.*did you mean 'jawOpen'"),
    ("jawOpen,eyeBlinkLeft\n0.1,0.2\n0.3,abc\n", r"bad.csv: line 3, column 'eyeBlinkLeft': 'abc' is not a number"),
    ("jawOpen,eyeBlinkLeft\n0.1\n", "line 2: 1 values for 2 columns"),
    ("jawOpen,jawOpen\n0.1,0.1\n", "twice"),
    ("", "empty"),
    ("time,jawOpen\n0.1,0\n0.1,0\n", "'time' column must increase"),
])
def test_read_weights_csv_errors(tmp_path, text, message):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InvalidWeightsError, match=message):
        read_weights(p)


def test_read_weights_missing_file(tmp_path):
    with pytest.raises(InputNotFoundError):
        read_weights(tmp_path / "missing.csv")


def test_read_weights_clamps_with_a_warning(tmp_path):
    p = tmp_path / "over.csv"
    p.write_text("jawOpen,mouthSmileLeft\n1.5,0.2\n-0.25,0.3\n")
    with pytest.warns(UserWarning, match=r"over.csv: column 'jawOpen': 2 value\(s\) outside \[0, 1\] clamped"):
        names, w, _ = read_weights(p)
    np.testing.assert_allclose(w[:, 0], [1.0, 0.0])


def test_read_weights_json(tmp_path):
    p = tmp_path / "w.json"
    p.write_text(json.dumps([{"jawOpen": 0.1}, {"jawOpen": 0.4, "eyeBlinkRight": 1.0, "_neutral": 0.2}]))
    names, w, fps = read_weights(p)
    assert names == ["jawOpen", "eyeBlinkRight"] and fps is None
    np.testing.assert_allclose(w, [[0.1, 0.0], [0.4, 1.0]])
    p.write_text(json.dumps({"fps": 24, "frames": [{"jawOpen": 0.1}, {"jawOpen": 0.2}]}))
    assert read_weights(p)[2] == 24
    p.write_text(json.dumps([{"jawOpen": 0.1}, {"smile": 0.2}]))
    with pytest.raises(InvalidWeightsError, match=r"w.json: frame 1: 'smile' is not an ARKit"):
        read_weights(p)
    p.write_text("[{\"jawOpen\": 0.1},")
    with pytest.raises(InvalidWeightsError, match="not valid JSON"):
        read_weights(p)


def test_write_weights_round_trip(tmp_path):
    names = ["jawOpen", "eyeBlinkLeft"] + list(HEAD_CHANNELS)
    values = np.array([[0.1, 0.0, 1.0, -2.0, 3.0], [0.5, 1.0, 0.0, 0.0, 0.0]])
    write_weights(tmp_path / "o.csv", names, values, 30.0)
    n, w, fps = read_weights(tmp_path / "o.csv")
    assert n == names and fps == pytest.approx(30.0)
    np.testing.assert_allclose(w, values, atol=1e-6)


# --------------------------------------------------------------------------- animate
@needs_gl
def test_animate_weights_ramp(loaded, tmp_path):
    csv_path = tmp_path / "ramp.csv"
    csv_path.write_text("jawOpen\n" + "\n".join(f"{v:.3f}" for v in np.linspace(0, 1, 10)) + "\n")
    out = tmp_path / "sub" / "ramp.mp4"
    seen = []
    summary = animate(loaded, WeightsPlayer.from_file(csv_path, loaded.expression_names), out, size=128,
                      progress=lambda i, n, fps: seen.append((i, n)))
    assert summary["frames"] == 10 and summary["frames_without_face"] == 0
    assert summary["fps_out"] == 30.0 and summary["size"] == [128, 128]
    assert seen[-1] == (10, 10)
    assert not list(out.parent.glob(".*tmp*"))  # the temporary file was renamed away
    frames = _frames(out)
    assert len(frames) == 10 and frames[0].shape == (128, 128, 3)
    cap = cv2.VideoCapture(str(out))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    cap.release()
    diff = np.abs(frames[-1].astype(int) - frames[0].astype(int)).sum(axis=2)
    rows = np.arange(128)[:, None].repeat(128, axis=1)
    changed = diff > 40
    assert changed.sum() > 50  # the mouth opened
    assert rows[changed].mean() > 64  # ... in the lower half of the face
    steps = [np.abs(frames[i + 1].astype(int) - frames[i].astype(int)).sum() for i in range(9)]
    assert min(steps) > 0  # every frame moves


@needs_gl
def test_animate_errors(loaded, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    player = WeightsPlayer(["jawOpen"], np.zeros((2, 1)), loaded.expression_names)
    with pytest.raises(OutputError, match="file"):
        animate(loaded, player, blocker / "out.mp4", size=64)
    with pytest.raises(ValueError, match="side_by_side"):
        animate(loaded, player, tmp_path / "o.mp4", side_by_side=True, size=64)
    assert not (tmp_path / "o.mp4").exists()


@needs_gl
def test_cli_animate_weights(made, tmp_path, capsys):
    from toonface.apps.cli import main

    w = tmp_path / "w.json"
    w.write_text(json.dumps({"fps": 12, "frames": [{"jawOpen": v, "headYaw": 20 * v} for v in (0, 0.5, 1)]}))
    out = tmp_path / "o.mp4"
    rc = main(["animate", str(made[1]), "--weights", str(w), "-o", str(out), "--size", "96",
               "--dump-weights", str(tmp_path / "d.csv")])
    assert rc == 0 and len(_frames(out)) == 3
    assert "wrote" in capsys.readouterr().out
    names, values, fps = read_weights(tmp_path / "d.csv")
    assert fps == pytest.approx(12.0) and "jawOpen" in names and "headYaw" in names
    np.testing.assert_allclose(values[:, names.index("jawOpen")], [0, 0.5, 1], atol=1e-6)
    assert main(["animate", str(tmp_path / "missing.glb"), "--weights", str(w), "-o", str(out)]) == 3
    bad = tmp_path / "bad.csv"
    bad.write_text("jawOpen,foo\n0,0\n")
    assert main(["animate", str(made[1]), "--weights", str(bad), "-o", str(out)]) == InvalidWeightsError.exit_code
    assert "'foo'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["animate", str(made[1]), "--weights", str(w), "-o", str(out), "--side-by-side"])
    assert exc.value.code == 2


@needs_gl
def test_animate_video_driven(loaded, tmp_path):
    if not CLIP.exists():
        pytest.skip(f"{CLIP} is absent (the ../shared evaluation data is not on this machine)")
    driver = VideoDriver(CLIP, loaded.expression_names, max_frames=20)
    assert driver.fps > 0 and len(driver) == 20
    out = tmp_path / "video.mp4"
    dump = tmp_path / "video.csv"
    summary = animate(loaded, driver, out, side_by_side=True, size=128, max_frames=20, dump_weights=dump)
    assert summary["frames"] == 20
    assert summary["frames_without_face"] <= 2
    frames = _frames(out)
    assert len(frames) == 20
    assert frames[0].shape[0] == 128 and frames[0].shape[1] > 128 + 64  # input | avatar
    names, w, fps = read_weights(dump)
    assert fps == pytest.approx(driver.fps)
    jaw = w[:, names.index("jawOpen")]
    assert np.ptp(jaw) > 0.005  # she is talking
    head = w[:, [names.index(h) for h in HEAD_CHANNELS]]
    assert np.all(np.abs(head) < 60) and np.ptp(head, axis=0).max() > 1.0  # the head moves, plausibly
    assert np.all((w[:, :52] >= 0) & (w[:, :52] <= 1))


@pytest.fixture(scope="module")
def skinned(tmp_path_factory):
    """MakeHuman's neutral bust (skinned, Mixamo skeleton) through write_glb and load_glb."""
    from toonface.errors import TemplateError
    from toonface.io.gltf_write import write_glb
    from toonface.pipeline import neutral_avatar

    try:
        avatar = neutral_avatar("bust")
    except TemplateError as exc:
        pytest.skip(str(exc))
    path = tmp_path_factory.mktemp("skinned") / "avatar.glb"
    write_glb(avatar, path)
    return load_glb(path)


def test_head_turn_of_a_skinned_avatar(skinned):
    """The head takes the whole turn about the Head joint, the shoulders none; the framing
    leaves out the floor marker and the body below the shoulders."""
    turn = head_turn(skinned)
    assert turn is not None
    v = skinned.vertices
    nose = np.argmax(v[:, 2] * (v[:, 1] > turn.centre[1]))
    assert turn.weight[nose] == pytest.approx(1.0)
    assert turn.weight[np.argmin(v[:, 1])] == pytest.approx(0.0)
    assert turn.framed[:, 1].min() > turn.centre[1] - 0.3


@needs_gl
def test_animate_weights_on_a_skinned_avatar(skinned, tmp_path):
    """A weights file on the MakeHuman bust: the mouth opens and the head turns, the shoulders
    (the bottom rows of the frame) stay where they were."""
    csv_path = tmp_path / "w.csv"
    csv_path.write_text("jawOpen,headYaw\n0,0\n0.5,15\n1,30\n")
    out = tmp_path / "skinned.mp4"
    summary = animate(skinned, WeightsPlayer.from_file(csv_path, skinned.expression_names), out, size=128)
    assert summary["frames"] == 3
    frames = _frames(out)
    diff = np.abs(frames[-1].astype(int) - frames[0].astype(int)).sum(axis=2) > 40
    top, bottom = diff[:64].sum(), diff[112:].sum()
    assert top > 200, top                    # the head turned (and the mouth opened)
    assert bottom < 0.2 * top, (top, bottom)
    face = (frames[0].astype(int).sum(axis=2) < 600)
    assert face[:64].sum() > 0.1 * 64 * 128  # the head fills the frame (not a dot above a floor marker)
