"""The `toonface serve` page in a real browser: headless Chromium (Debian's, software GL) driven
by Playwright.  An avatar opened from disk gets grouped sliders that change the picture, presets
and a weights file drive it, a fake webcam (a clip from ../shared/evaldata) drives its morph
targets and head through tasks-vision in the page, and with the server a photo uploaded through
the page ends in the viewer.  Every request the page makes is logged; none may leave 127.0.0.1.

Needs /usr/bin/chromium, the Python package playwright and the page's vendor/ folder (`make
web`); `make test` installs all three.  Screenshots go to a temporary folder (printed) and, if
$TOONFACE_ARTEFACTS is set, are copied there.
"""
from __future__ import annotations

import base64
import functools
import http.server
import importlib.util
import io
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import missing_tool
from PIL import Image

from toonface.io.gltf_write import write_glb
from toonface.io.samples import sample_portrait
from toonface.landmarks.topology import ARKIT_NAMES
from toonface.pipeline import neutral_avatar

REPO = Path(__file__).resolve().parents[1]
STATIC = REPO / "src" / "toonface" / "apps" / "serve" / "static"
CHROMIUM = Path("/usr/bin/chromium")
EVALDATA = REPO.parent / "shared" / "evaldata"
CLIP = EVALDATA / "video_vtoonify" / "908.mp4"   # 2.6 s at 15 fps; the mouth opens towards its end
VIEWPORT = {"width": 900, "height": 600}


def _tools_or_skip():
    missing = []
    if not CHROMIUM.is_file():
        missing.append(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    if importlib.util.find_spec("playwright") is None:
        missing.append("the playwright package is missing (pip install -e '.[test]')")
    if not (STATIC / "vendor" / "three" / "build" / "three.module.js").is_file():
        missing.append(f"{STATIC / 'vendor'} is missing (run `make web`)")
    if missing:
        missing_tool("browser test tools unavailable: " + "; ".join(missing))


# MediaPipe (Python, same model) scores 908.mp4's jawOpen 0.10-0.19 over frames 13-20 (mouth
# closed) and 0.33-0.59 over frames 28-36 (open): the fake camera shows each stretch for ~1.7 s
CLOSED, OPEN = range(13, 21), range(28, 37)
JAW_LOW, JAW_HIGH = 0.22, 0.30


def write_y4m(clip: Path, out: Path, order, repeat: int = 3) -> int:
    """The clip's frames ``order`` (each shown ``repeat`` times) as a YUV4MPEG2 (I420) file, the
    format Chromium's fake camera plays (looped); returns the frame count written."""
    cap = cv2.VideoCapture(str(clip))
    fps = cap.get(cv2.CAP_PROP_FPS) or 15
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        h, w = (bgr.shape[0] // 2) * 2, (bgr.shape[1] // 2) * 2
        frames.append(cv2.cvtColor(bgr[:h, :w], cv2.COLOR_BGR2YUV_I420).tobytes())
    cap.release()
    order = [i for i in order if i < len(frames)]
    if not order:
        return 0
    with open(out, "wb") as f:
        f.write(f"YUV4MPEG2 W{w} H{h} F{round(fps)}:1 Ip A1:1 C420jpeg\n".encode())
        for i in order:
            for _ in range(repeat):
                f.write(b"FRAME\n" + frames[i])
    return len(order) * repeat


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory):
    folder = tmp_path_factory.mktemp("serve-page-shots")
    print(f"\nserve page screenshots: {folder}")
    yield folder
    target = os.environ.get("TOONFACE_ARTEFACTS")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        for shot in folder.glob("*.png"):
            shutil.copy(shot, Path(target) / shot.name)


@pytest.fixture(scope="module")
def camera_clip(tmp_path_factory):
    """A y4m of the evaluation clip for the fake webcam, or None when evaldata is absent."""
    if not CLIP.is_file():
        return None
    out = tmp_path_factory.mktemp("camera") / "clip.y4m"
    return out if write_y4m(CLIP, out, [*CLOSED, *OPEN]) else None


@pytest.fixture(scope="module")
def browser(camera_clip):
    """One headless Chromium for the module (SwiftShader WebGL, a fake camera that plays the clip)."""
    _tools_or_skip()
    from playwright.sync_api import sync_playwright

    args = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream"]
    if camera_clip is not None:
        args.append(f"--use-file-for-fake-video-capture={camera_clip}")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=args)
        try:
            yield b
        finally:
            b.close()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def site(tmp_path_factory, sample_avatar):
    """Any static server (here Python's) serving the page's folder beside two avatars: the
    builtin avatar of the sample portrait and MakeHuman's skinned bust."""
    _tools_or_skip()
    root = tmp_path_factory.mktemp("serve-page-site")
    for entry in STATIC.iterdir():
        (root / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
    write_glb(sample_avatar, root / "builtin.glb")
    write_glb(neutral_avatar("bust"), root / "bust.glb")
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(root)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield {"root": root, "base": f"http://127.0.0.1:{server.server_address[1]}"}
    finally:
        server.shutdown()
        server.server_close()


class Page:
    """A fresh browser context on the page, with every request logged and any that is not for
    127.0.0.1 refused.  The page's own Content-Security-Policy stays on (so Playwright's
    wait_for_function, which evaluates strings, is replaced by polling ``wait``)."""

    def __init__(self, browser, url: str):
        self.context = browser.new_context(viewport=VIEWPORT)
        self.requests: list[str] = []
        self.errors: list[str] = []
        self.context.route("**/*", self._route)
        self.page = self.context.new_page()
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(url)
        self.wait("() => window.toonface && window.toonface.ready", 60)

    def wait(self, expr: str, timeout: float = 30, poll: float = 0.1):
        """Poll ``expr`` (a JS function) until it returns a truthy value; that value."""
        end = time.monotonic() + timeout
        while True:
            value = self.page.evaluate(expr)
            if value:
                return value
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {expr}; "
                                     f"status: {self.page.locator('#status').text_content()}")
            time.sleep(poll)

    def _route(self, route):
        url = route.request.url
        self.requests.append(url)
        if url.startswith(("http://127.0.0.1:", "blob:", "data:")):
            route.continue_()
        else:
            route.abort()

    def outside(self) -> list[str]:
        return [u for u in self.requests if not u.startswith(("http://127.0.0.1:", "blob:", "data:"))]

    def js(self, expr: str, arg=None):
        return self.page.evaluate(expr, arg)

    def weights(self) -> dict[str, float]:
        return self.js("() => Object.fromEntries(window.toonface.viewer.morphNames()"
                       ".map(n => [n, window.toonface.viewer.getWeight(n)]))")

    def canvas(self) -> np.ndarray:
        """The viewer's pixels after the next rendered frame (read back from the WebGL canvas)."""
        url = self.js("""() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(
                             () => r(document.querySelector('#view').toDataURL('image/png')))))""")
        png = base64.b64decode(url.split(",", 1)[1])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)

    def close(self):
        assert self.outside() == [], f"requests left 127.0.0.1: {self.outside()}"
        assert self.errors == [], f"page errors: {self.errors}"
        self.context.close()


@pytest.fixture()
def page(browser):
    pages = []

    def open_page(url):
        p = Page(browser, url)
        pages.append(p)
        return p

    yield open_page
    for p in pages:
        p.close()


def _changed(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a - b).sum(axis=2) > 24).mean())


def test_open_glb_sliders_presets_and_weights_file(page, site, artefacts, tmp_path):
    p = page(site["base"] + "/index.html")
    print(f"\npage start: {p.js('() => window.toonface.timings')}")
    assert p.js("() => window.toonface.server") is False   # a plain static server: no API here
    assert p.page.locator("#noserver").is_visible()
    p.page.set_input_files("#openglb", str(site["root"] / "builtin.glb"))
    p.wait("() => window.toonface.loaded === 1", 30)
    print(f"glb opened: {p.js('() => window.toonface.timings')}")

    # a slider per morph target, grouped by face region
    names = set(p.js("() => window.toonface.viewer.morphNames()"))
    assert set(ARKIT_NAMES) <= names
    sliders = p.page.locator("#sliders input[type=range]")
    assert sliders.count() == len(names)
    groups = p.page.locator("#sliders details").evaluate_all("els => els.map(e => e.dataset.group)")
    assert {"Eyes", "Brows", "Jaw", "Mouth", "Cheeks and nose", "Tongue"} <= set(groups)
    assert p.page.locator("details[data-group=Jaw] input[data-morph=jawOpen]").count() == 1
    assert p.page.locator("details[data-group=Brows] input[data-morph=browInnerUp]").count() == 1

    # the avatar fills a good part of the view; moving jawOpen changes the picture
    rest = p.canvas()
    background = np.median(rest[:4].reshape(-1, 3), axis=0)
    assert (np.abs(rest - background).sum(axis=2) > 30).mean() > 0.08, "the avatar is barely visible"
    p.page.locator("input[data-morph=jawOpen]").fill("1")
    assert p.weights()["jawOpen"] == pytest.approx(1.0)
    opened = p.canvas()
    assert _changed(rest, opened) > 0.003, "moving the jawOpen slider did not change the canvas"
    p.page.screenshot(path=str(artefacts / "viewer.png"))

    # a preset sets several morphs at once and the sliders follow
    p.page.locator("button[data-preset=smile]").click()
    w = p.weights()
    assert w["mouthSmileLeft"] > 0.5 and w["mouthSmileRight"] > 0.5 and w["jawOpen"] == 0
    p.wait("() => Number(document.querySelector('input[data-morph=mouthSmileLeft]').value) > 0.5")
    assert _changed(rest, p.canvas()) > 0.003

    # a weights file as `toonface animate --weights` reads it: jawOpen rises over the take
    take = tmp_path / "take.csv"
    rows = ["# a recorded take", "time,jawOpen,eyeBlinkLeft,headYaw"]
    rows += [f"{i / 30:.4f},{i / 59:.4f},0,{20 * i / 59:.2f}" for i in range(60)]
    take.write_text("\n".join(rows) + "\n")
    p.page.set_input_files("#weights", str(take))
    p.wait("() => window.toonface.player !== null")
    assert "60 frames at 30.0 fps" in p.page.locator("#weightsinfo").text_content()
    # the take lasts 2 s and loops: jawOpen is seen low and high (page-side sampling, every frame)
    p.js("""() => { window.jawSeen = []; window.toonface.viewer.onFrame(() =>
                      window.jawSeen.push(window.toonface.viewer.getWeight('jawOpen'))); }""")
    p.wait("() => window.jawSeen.some(v => v < 0.3) && window.jawSeen.some(v => v > 0.7)", 20)
    assert p.js("() => window.toonface.viewer.pivot.quaternion.y") != 0, "headYaw did not turn the head"
    p.page.locator("#stopweights").click()

    # animate's JSON forms parse to the same frames (a list, or an object with fps and times)
    parsed = p.js("""async () => { const { parseWeights } = await import('./weights.js');
        return [parseWeights('[{"jawOpen": 0.5}, {"jawOpen": 1, "eyeBlinkLeft": 0.2}]', 'a.json'),
                parseWeights('{"frames": [{"time": 0, "jawOpen": 0}, {"time": 0.04, "jawOpen": 1}]}', 'b.json'),
                parseWeights('{"fps": 12, "frames": [{"mouthSmileLeft": 1}]}', 'c.json')]; }""")
    assert parsed[0]["names"] == ["jawOpen", "eyeBlinkLeft"] and parsed[0]["fps"] == 30
    assert parsed[0]["frames"][1] == {"jawOpen": 1, "eyeBlinkLeft": 0.2}
    assert parsed[1]["fps"] == pytest.approx(25) and parsed[2]["fps"] == 12

    # a bad weights file is reported with its line, not thrown
    bad = tmp_path / "bad.csv"
    bad.write_text("jawOpen,eyeBlinkLeft\n0.1,abc\n")
    p.page.set_input_files("#weights", str(bad))
    p.wait("() => document.querySelector('#status').classList.contains('error')")
    assert "line 2" in p.page.locator("#status").text_content()


def _start_live(p: Page) -> None:
    p.page.locator("#live").click()
    p.wait("() => window.toonface.live.faces >= 3 || window.toonface.error", 60)
    assert p.js("() => window.toonface.error") is None, p.js("() => window.toonface.error")


def test_live_mode_fake_camera_drives_the_avatar(page, site, camera_clip, artefacts):
    if camera_clip is None:
        pytest.skip(f"{CLIP} is absent (../shared/evaldata)")
    p = page(site["base"] + "/index.html?avatar=builtin.glb")
    assert p.js("() => window.toonface.loaded") == 1
    _start_live(p)
    # the detections (smoothed weights as applied to the avatar) until the mouth was seen both
    # closed and open: the fake camera loops the two stretches
    p.wait(f"""() => {{ const j = window.toonface.live.history.map(h => h.weights.jawOpen ?? 0);
        return j.some(v => v < {JAW_LOW}) && j.some(v => v > {JAW_HIGH}); }}""", 45)
    p.page.screenshot(path=str(artefacts / "live.png"))
    history = p.js("() => window.toonface.live.history")
    w = np.array([[h["weights"].get(n, 0) for n in ARKIT_NAMES] for h in history])
    moving = [n for n, span in zip(ARKIT_NAMES, w.max(0) - w.min(0)) if span > 0.05]
    assert len(moving) >= 5, f"only {moving} changed while the camera ran"
    # the smoothed scores are what every morph target of that name holds
    held = p.js("""() => [...window.toonface.live.smoothed].map(([n, v]) =>
        [v, ...(window.toonface.viewer.morphs.get(n) || []).map(t => t.mesh.morphTargetInfluences[t.index])])""")
    assert all(max(abs(x - row[0]) for x in row[1:]) < 1e-6 for row in held if len(row) > 1)
    q = p.js("() => window.toonface.viewer.pivot.quaternion.toArray()")
    assert np.abs(q[:3]).max() > 1e-3, "the head never turned"
    assert p.js("() => window.toonface.live.fps") > 0 and "fps" in p.page.locator("#fps").text_content()
    span_s = (history[-1]["t"] - history[0]["t"]) / 1000
    print(f"\nlive mode: {len(history)} detections in {span_s:.1f} s, page fps {p.js('() => window.toonface.live.fps')}, "
          f"detect {p.js('() => window.toonface.live.detectMs'):.0f} ms (median)")

    # a skinned avatar (MakeHuman's bust, Mixamo bone names) opened while live: its Head bone turns
    p.page.set_input_files("#openglb", str(site["root"] / "bust.glb"))
    p.wait("() => window.toonface.loaded === 2", 30)
    assert p.js("() => window.toonface.viewer.headBone && window.toonface.viewer.headBone.bone.name") == "Head"
    rest = p.js("() => window.toonface.viewer.headBone.rest.toArray()")
    seen = p.js("() => window.toonface.live.frames")
    p.wait(f"() => window.toonface.live.frames >= {seen + 3}", 30)
    now = p.js("() => window.toonface.viewer.headBone.bone.quaternion.toArray()")
    assert 1 - abs(float(np.dot(rest, now))) > 1e-6, "the Head bone never turned"
    assert p.js("() => window.toonface.viewer.pivot.quaternion.toArray()") == [0, 0, 0, 1], \
        "a skinned avatar turned whole instead of at its head"
    # the eyeLook* shapes ride on the body and on an eyeball mesh: every mesh gets the weight
    shared = p.js("""() => [...window.toonface.viewer.morphs].filter(([, ts]) => ts.length > 1)
        .map(([n, ts]) => [n, ts.map(t => t.mesh.morphTargetInfluences[t.index])])""")
    assert any(n.startswith("eyeLook") for n, _ in shared), [n for n, _ in shared]
    assert all(max(v) - min(v) < 1e-6 for _, v in shared), shared
    p.page.screenshot(path=str(artefacts / "live-bust.png"))

    p.page.locator("#live").click()   # off again; the camera is released
    assert p.js("() => window.toonface.live.running") is False
    # closing the landmarker flushes tasks-vision's usage log (a POST to googleapis.com): the
    # page's CSP refuses it before it reaches the network, where the route would see it
    p.js("() => window.toonface.live.landmarker.close()")
    p.page.wait_for_timeout(300)
    blocked = p.js("() => window.toonface.blocked")
    assert all("googleapis.com" in u for u in blocked), blocked
    print(f"refused by the page's CSP: {blocked}")


# ------------------------------------------------------------------ with the server

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """`toonface serve` on loopback."""
    port = _free_port()
    data = tmp_path_factory.mktemp("serve-data")
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.Popen([sys.executable, "-m", "toonface", "serve", "--host", "127.0.0.1", "--port", str(port),
                             "--data", str(data), "--workers", "1", "--preload", "builtin", "-q"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(200):
            if proc.poll() is not None:
                pytest.fail("toonface serve exited: " + proc.stdout.read().decode(errors="replace")[-2000:])
            try:
                with urllib.request.urlopen(base + "/healthz", timeout=1):
                    break
            except OSError:
                time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_upload_a_photo_through_the_page_reaches_the_viewer(page, server, artefacts, tmp_path):
    photo = tmp_path / "portrait.png"
    Image.fromarray(sample_portrait(512).pixels).save(photo)
    p = page(server + "/")
    assert p.js("() => window.toonface.server") is True
    assert p.js("() => window.TOONFACE_STATIC") == "./static/"
    p.page.set_input_files("#photo", str(photo))
    assert p.page.locator("#upload").is_enabled()
    # no morph targets: the rig is most of the pipeline's time (the other tests view a rigged
    # avatar made by the same pipeline); the page sends rig=false for this checkbox
    p.page.locator("#rig").uncheck()
    p.page.locator("select[name=template]").select_option("builtin")   # the one the server preloaded
    p.page.screenshot(path=str(artefacts / "upload.png"))
    p.page.locator("#upload").click()
    p.wait("() => window.toonface.job && ['running', 'done', 'failed'].includes(window.toonface.job.status)", 60)
    p.wait("() => window.toonface.loaded === 1 || window.toonface.error", 180)
    assert p.js("() => window.toonface.error") is None, p.js("() => window.toonface.error")
    job = p.js("() => window.toonface.job")
    assert job["status"] == "done" and job["progress"] == pytest.approx(1.0)
    assert p.page.locator("#progress").evaluate("e => e.value") == pytest.approx(1.0)
    links = p.page.locator("#downloads a").evaluate_all("els => els.map(a => a.textContent)")
    assert {"avatar.glb", "preview.png", "report.json"} <= set(links)
    assert {"avatar.obj", "avatar_obj.zip"} & set(links)
    assert p.js("() => window.toonface.viewer.morphNames()") == []
    assert "no morph targets" in p.page.locator("#sliders").text_content()
    shot = p.canvas()
    background = np.median(shot[:4].reshape(-1, 3), axis=0)
    assert (np.abs(shot - background).sum(axis=2) > 30).mean() > 0.08, "the made avatar is barely visible"
    # the result links are the server's files for this job
    glb = p.page.locator("#downloads a", has_text="avatar.glb").get_attribute("href")
    with urllib.request.urlopen(urllib.parse.urljoin(server + "/", glb), timeout=10) as r:
        assert r.read(4) == b"glTF"
    p.page.screenshot(path=str(artefacts / "upload-viewer.png"))

    # the server's refusal (415: not an image, though named .png) is shown, the viewer kept
    fake = tmp_path / "notes.png"
    fake.write_text("not a picture")
    p.page.set_input_files("#photo", str(fake))
    p.page.locator("#upload").click()
    p.wait("() => window.toonface.error", 30)
    assert "not an image" in p.page.locator("#status").text_content()
    assert p.js("() => window.toonface.loaded") == 1
