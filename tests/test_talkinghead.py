"""The MakeHuman avatar in real clients: TalkingHead 1.7.0 (three.js 0.180) in headless Chromium
lip-syncs the bust and the full body, and three.js alone binds the skin, names the morph targets
and moves the eyeball with its bone.

Needs /usr/bin/chromium (Debian's ``chromium``) and ``tools/talkinghead/node_modules``; ``make
test`` installs both.  Missing, they skip here and fail under CI.
"""
from __future__ import annotations

import functools
import http.server
import json
import re
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import missing_tool
from PIL import Image
from scipy.spatial.transform import Rotation

from toonface.fit.visemes import VISEME_NAMES
from toonface.io.gltf_write import write_glb
from toonface.io.samples import sample_portrait
from toonface.landmarks.topology import ARKIT_NAMES
from toonface.pipeline import Options, make_avatar, neutral_avatar

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / "tools" / "talkinghead"
CHROMIUM = Path("/usr/bin/chromium")
SPEECH_SECONDS = 3.0
SCREENSHOT_COPY = Path("/tmp/toonface-talkinghead.png")   # copies: toonface-talkinghead-{bust,full,fitted}.png


def _tools_or_skip() -> str:
    missing = []
    node = shutil.which("node")
    if node is None:
        missing.append("`node` is not on PATH")
    if not CHROMIUM.is_file():
        missing.append(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    if not (TOOLS / "node_modules" / "@met4citizen" / "talkinghead").is_dir():
        missing.append(f"{TOOLS / 'node_modules'} is missing (run `npm ci` in {TOOLS})")
    if missing:
        missing_tool("browser test tools unavailable: " + "; ".join(missing))
    return node


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A local web root (page.html, node_modules, bust.glb, full.glb) served on 127.0.0.1."""
    node = _tools_or_skip()
    root = tmp_path_factory.mktemp("talkinghead-site")
    shutil.copy(TOOLS / "page.html", root / "page.html")
    (root / "node_modules").symlink_to(TOOLS / "node_modules", target_is_directory=True)
    for kind in ("bust", "full"):
        write_glb(neutral_avatar(kind), root / f"{kind}.glb")
    # and what `toonface make --template makehuman` makes of the sample portrait
    write_glb(make_avatar(sample_portrait(512), options=Options(template="makehuman")), root / "fitted.glb")

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(root)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield {"node": node, "root": root, "base": f"http://127.0.0.1:{server.server_address[1]}"}
    finally:
        server.shutdown()
        server.server_close()


def _run(site, script: str, *args: str, timeout: float = 90) -> dict:
    proc = subprocess.run([site["node"], str(TOOLS / script), str(CHROMIUM), site["base"], *args],
                          capture_output=True, text=True, timeout=timeout)
    assert proc.stdout.strip(), proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert "error" not in result, result["error"] + "\n" + "\n".join(result.get("console", []))
    return result


@pytest.mark.parametrize("kind,view", [("bust", "head"), ("full", "full"), ("fitted", "head")])
def test_talkinghead_lipsyncs(site, tmp_path, kind, view):
    shot = tmp_path / f"talkinghead-{kind}.png"
    r = _run(site, "speak.mjs", f"{kind}.glb", view, str(SPEECH_SECONDS), str(shot))
    assert r["missing"] == [], f"TalkingHead found no morph target for {r['missing']}"
    frames = [f for f in r["frames"] if f["t"] >= r["t0"]]
    assert len(frames) >= 4, f"only {len(frames)} frames sampled during the speech"
    values = np.array([[f["v"][n] for n in VISEME_NAMES] for f in frames])
    peak = values.max(axis=0)
    active = [n for n, p in zip(VISEME_NAMES, peak) if p > 0.1]
    assert len(active) >= 2, f"visemes that rose above 0.1: {active} (peaks {peak.round(2).tolist()})"
    assert values.max() > 0.25, f"the strongest viseme only reached {values.max():.2f}"
    assert np.abs(np.diff(values, axis=0)).max() > 0.1, "the viseme influences did not change over time"

    bones = r["bones"]
    assert bones["LeftEye"][0] > bones["RightEye"][0], "the eyes are swapped (LeftEye should be at +x)"
    for hand in ("LeftHand", "RightHand"):
        assert bones[hand][1] < bones["LeftArm"][1] - 0.15, f"{hand} is not hanging below the shoulder"
    assert bones["LeftHand"][0] > 0.1 > -0.1 > bones["RightHand"][0], "the hands are not beside the body"
    assert bones["Head"][1] > bones["Hips"][1] + 0.4 > bones["LeftFoot"][1] + 0.4, "the avatar is not upright"

    _assert_pose_follows_bones(r, kind, view)

    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    background = np.median(np.concatenate([img[0], img[-1][:5]]), axis=0)
    covered = (np.abs(img - background).sum(axis=2) > 30).mean()
    assert covered > (0.04 if kind == "full" else 0.12), f"the avatar covers only {covered:.1%} of the view"
    shutil.copy(shot, SCREENSHOT_COPY.with_name(f"toonface-talkinghead-{kind}.png"))


AXIAL = ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")


def _frame(axes: dict) -> np.ndarray:
    return np.column_stack([axes["x"], axes["y"], axes["z"]])


def _degrees(rotation: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(rotation).magnitude()))


def _twist_degrees(rotation: np.ndarray, axis) -> float:
    """The twist part (swing-twist split) of a world rotation about the unit ``axis``."""
    q = Rotation.from_matrix(rotation).as_quat()   # x, y, z, w
    t = np.degrees(2 * np.arctan2(q[:3] @ np.asarray(axis), q[3]))
    return float((t + 180) % 360 - 180)


def _assert_pose_follows_bones(r: dict, kind: str, view: str) -> None:
    """At the end of the speech (TalkingHead's pose still applied): ``deform`` is the rotation each
    bone applies to its part of the mesh, ``axes`` the bone's posed world frame.  TalkingHead sets
    local rotations made for Ready Player Me's rest frames, so where our rest frames are Ready
    Player Me's (upright spine, neck and head) the mesh turns exactly as the bone does."""
    deform, axes = r["deform"], r["axes"]
    errors = {b: _degrees(_frame(deform[b]) @ _frame(axes[b]).T) for b in AXIAL}
    assert max(errors.values()) < 3, f"mesh vs posed bone, degrees (rest frames not upright): {errors}"
    # the face looks forward and stands upright: TalkingHead's own speaking motion (its pose
    # templates, bodyRotateX, the volume-driven nod) pitches the head 10-25 degrees down, so 30
    # here; it looked 20-30 degrees *up* while page.html spoke before the camera had settled
    fwd, up = np.asarray(deform["Head"]["z"]), np.asarray(deform["Head"]["y"])
    assert fwd[2] > np.cos(np.radians(30)), f"the face looks {np.degrees(np.arccos(fwd[2])):.0f} deg off forward"
    assert fwd[1] < np.sin(np.radians(8)), f"the face looks {np.degrees(np.arcsin(fwd[1])):.0f} deg up"
    assert up[1] > np.cos(np.radians(30)), f"the head's up is {np.degrees(np.arccos(up[1])):.0f} deg off vertical"
    # arms and hands untwisted: the hand's mesh turns about the forearm by less than 25 degrees
    for side in ("Left",):
        rel = _frame(deform[f"{side}Hand"]) @ _frame(deform[f"{side}ForeArm"]).T
        twist = _twist_degrees(rel, axes[f"{side}ForeArm"]["y"])
        assert abs(twist) < 25, f"{side}Hand twists {twist:.0f} deg about the forearm"
        rel = _frame(deform[f"{side}ForeArm"]) @ _frame(deform[f"{side}Arm"]).T
        twist = _twist_degrees(rel, axes[f"{side}Arm"]["y"])
        assert abs(twist) < 25, f"{side}ForeArm twists {twist:.0f} deg about the upper arm"
    if view == "head":
        # both eyes inside the head view (NDC -1..1).  Not centred: TalkingHead's standing poses
        # put the weight on one leg and its hip-feet balance centres the feet, so a Ready Player
        # Me skeleton's face sits 8 cm (0.45 NDC) to one side in its first pose, 'side', and the
        # speaking sway adds +-2 cm (0.25-0.59 NDC measured here).  That our skeleton lands where
        # Ready Player Me's does is test_standing_poses_place_the_face_as_ready_player_me.
        for eye in ("LeftEye", "RightEye"):
            xy = np.asarray(r["screen"][eye])
            assert np.abs(xy).max() < 0.85, f"{eye} sits at {xy.round(2)} (NDC), at the edge of the head view"


# The legs, spine, head and eyes of a Ready Player Me-style T-pose skeleton (metres): each joint's
# offset from its parent in the parent's frame and its rest rotation (quaternion x, y, z, w), the
# figures of the RPM-compatible default rig of the XREngine / ir-engine avatar system
# (packages/engine/src/avatar/DefaultSkeletonBones.ts).  TalkingHead's pose templates were tuned
# on such skeletons.
RPM_SKELETON = (  # name, parent, offset, rest rotation
    ("Hips", None, (0.0, 1.0495, 0.0251), (0, 0, 0, 1)),
    ("Spine", "Hips", (0.0, 0.1018, 0.0013), (0, 0, 0, 1)),
    ("Spine1", "Spine", (0.0, 0.1008, -0.0100), (0, 0, 0, 1)),
    ("Spine2", "Spine1", (0.0, 0.0910, -0.0137), (0, 0, 0, 1)),
    ("Neck", "Spine2", (0.0, 0.1667, -0.0252), (0, 0, 0, 1)),
    ("Head", "Neck", (0.0, 0.0962, 0.0169), (0, 0, 0, 1)),
    ("LeftEye", "Head", (0.0307, 0.0641, 0.0928), (0, 0, 0, 1)),
    ("RightEye", "Head", (-0.0307, 0.0641, 0.0928), (0, 0, 0, 1)),
    ("LeftUpLeg", "Hips", (0.0821, -0.0675, -0.0160), (-1, 0, 0, 0)),
    ("LeftLeg", "LeftUpLeg", (0.0, 0.4437, -0.0028), (0, 0, 0, 1)),
    ("LeftFoot", "LeftLeg", (0.0, 0.4443, 0.0298), (-0.7071068, 0, 0, 0.7071068)),
    ("LeftToeBase", "LeftFoot", (0.0, 0.1071, 0.0873), (0, 0, 0, 1)),
    ("RightUpLeg", "Hips", (-0.0821, -0.0675, -0.0160), (1, 0, 0, 0)),
    ("RightLeg", "RightUpLeg", (0.0, 0.4437, -0.0029), (0, 0, 0, 1)),
    ("RightFoot", "RightLeg", (0.0, 0.4443, 0.0298), (-0.7071068, 0, 0, 0.7071068)),
    ("RightToeBase", "RightFoot", (0.0, 0.1071, 0.0873), (0, 0, 0, 1)),
)
STANDING_POSES = ("side", "hip", "straight", "wide")


def _pose_templates(names: tuple[str, ...]) -> dict[str, dict[str, np.ndarray]]:
    """TalkingHead's pose templates (``'Bone.rotation'`` Euler XYZ, ``'Hips.position'``), read
    from the installed talkinghead.mjs."""
    module = TOOLS / "node_modules" / "@met4citizen" / "talkinghead" / "modules" / "talkinghead.mjs"
    if not module.is_file():
        missing_tool(f"{module} is missing (run `npm ci` in {TOOLS})")
    source = module.read_text()
    number = r"\s*(-?[\d.]+)\s*"
    out = {}
    for name in names:
        found = re.search(r"'%s'\s*:\s*\{[^{]*?props:\s*\{(.*?)\}\s*\}" % name, source, re.S)
        assert found, f"no pose template {name!r} in {module}"
        pattern = r"'([\w.]+)'\s*:\s*\{\s*x:%s,\s*y:%s,\s*z:%s\}" % (number, number, number)
        out[name] = {k: np.array([float(x), float(y), float(z)]) for k, x, y, z in re.findall(pattern, found.group(1))}
    return out


def _posed_eyes(bones: dict, pose: dict) -> np.ndarray:
    """Where TalkingHead puts the midpoint between the eyes in a pose: each bone's local rotation
    set to the template's (bones it leaves out keep their rest rotation), Hips at the template's
    position, then its hip-feet balance (Hips moved by minus a quarter of the two toes' x).
    ``bones``: name -> (parent, offset in the parent's frame, rest rotation)."""
    world, at = {}, {}
    for name, (parent, offset, rest) in bones.items():   # parents first
        key = name + ".rotation"
        local = Rotation.from_euler("xyz", pose[key]) if key in pose else rest
        if parent is None:
            world[name], at[name] = local, np.asarray(pose["Hips.position"], float)
        else:
            world[name] = world[parent] * local
            at[name] = at[parent] + world[parent].apply(offset)
    balance = -(at["LeftToeBase"][0] + at["RightToeBase"][0]) / 4
    return (at["LeftEye"] + at["RightEye"]) / 2 + np.array([balance, 0.0, 0.0])


def test_standing_poses_place_the_face_as_ready_player_me():
    """TalkingHead's head view looks at x = 0; in its standing poses the face of a Ready Player Me
    skeleton sits up to 8.5 cm to one side.  Ours must sit where that one's does (within 2 cm):
    the same sway, nothing more.  Joint offsets decide it (pose rotations are absolute), so this
    checks our spine, neck, head, eye and leg joints against Ready Player Me's proportions."""
    poses = _pose_templates(STANDING_POSES)
    rpm = {n: (p, np.asarray(o, float), Rotation.from_quat(q)) for n, p, o, q in RPM_SKELETON}
    skeleton = neutral_avatar("bust").skeleton
    names = list(skeleton.names)
    ours = {}
    for i, name in enumerate(names):
        j = int(skeleton.parents[i])
        if j < 0:
            ours[name] = (None, skeleton.positions[i], Rotation.from_matrix(skeleton.rotations[i]))
        else:
            frame = skeleton.rotations[j]
            ours[name] = (names[j], frame.T @ (skeleton.positions[i] - skeleton.positions[j]),
                          Rotation.from_matrix(frame.T @ skeleton.rotations[i]))
    for name, pose in poses.items():
        theirs, mine = _posed_eyes(rpm, pose), _posed_eyes(ours, pose)
        assert abs(mine[0] - theirs[0]) < 0.02, (
            f"pose {name!r}: our face sits at x = {mine[0]:.3f} m, Ready Player Me's at {theirs[0]:.3f}")
        assert abs(mine[1] - theirs[1]) < 0.05, f"pose {name!r}: eyes at {mine[1]:.3f} m, RPM's {theirs[1]:.3f}"


def test_threejs_import(site):
    r = _run(site, "check.mjs", "bust.glb")
    assert r["skins"] == 1
    meshes = r["meshes"]
    assert set(meshes) == {"body", "eye_left", "eye_right"}
    body = meshes["body"]
    assert body["bones"] == 54
    assert body["targets"] == list(ARKIT_NAMES) + list(VISEME_NAMES)
    assert sorted(meshes["eye_left"]["targets"]) == sorted(
        f"eyeLook{d}Left" for d in ("Up", "Down", "In", "Out"))
    # turning the LeftEye bone 0.3 rad moves the left eyeball (radius ~12 mm: ~3.5 mm) and nothing else
    assert r["moved"]["eye_left"] > 0.002
    assert r["moved"]["eye_right"] < 1e-6 and r["moved"]["body"] < 1e-6
    assert "MakeHuman" in r["copyright"] and "CC0" in r["copyright"]
