"""Live mode of the `toonface serve` page: frames per second in headless Chromium (Debian's,
SwiftShader software GL, as in the tests), the webcam faked from a clip.

    PYTHONPATH=src python bench/bench_live_fps.py [--clip CLIP.mp4] [--avatar A.glb]
        [--seconds 8] [--repeats 3] [--size 960x640]

Serves the page's static folder (needs `make web`) and the avatar (default: the builtin avatar
of the sample portrait at 512 px) on 127.0.0.1, then per repeat, in a fresh page: the viewer's
render rate with the avatar idle, and with live mode on the landmarker's detections per second
(the rate the avatar follows the face, shown on the page), the render rate and the median
``detectForVideo`` time.  Prints the median over repeats.
"""
from __future__ import annotations

import argparse
import functools
import http.server
import statistics
import tempfile
import threading
import time
from pathlib import Path

import cv2
from playwright.sync_api import sync_playwright

import toonface
from toonface.io.gltf_write import write_glb

REPO = Path(__file__).resolve().parents[1]
STATIC = REPO / "src" / "toonface" / "apps" / "serve" / "static"
CHROMIUM = "/usr/bin/chromium"
DEFAULT_CLIP = REPO.parent / "shared" / "evaldata" / "video_vtoonify" / "908.mp4"


def clip_to_y4m(clip: Path, out: Path) -> None:
    """All frames of ``clip`` as YUV4MPEG2 (I420), the format Chromium's fake camera plays."""
    cap = cv2.VideoCapture(str(clip))
    fps = round(cap.get(cv2.CAP_PROP_FPS) or 15)
    with open(out, "wb") as f:
        header = False
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            h, w = (bgr.shape[0] // 2) * 2, (bgr.shape[1] // 2) * 2
            if not header:
                f.write(f"YUV4MPEG2 W{w} H{h} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
                header = True
            f.write(b"FRAME\n" + cv2.cvtColor(bgr[:h, :w], cv2.COLOR_BGR2YUV_I420).tobytes())
    cap.release()
    if not header:
        raise SystemExit(f"{clip}: no frames could be read")


def serve(root: Path):
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(root)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


def rates(page, seconds: float) -> tuple[float, float]:
    """(render frames / s, detections / s) over ``seconds``."""
    a = page.evaluate("() => [window.toonface.viewer.frames, window.toonface.live.frames, performance.now()]")
    time.sleep(seconds)
    b = page.evaluate("() => [window.toonface.viewer.frames, window.toonface.live.frames, performance.now()]")
    dt = (b[2] - a[2]) / 1000
    return (b[0] - a[0]) / dt, (b[1] - a[1]) / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clip", type=Path, default=DEFAULT_CLIP)
    ap.add_argument("--avatar", type=Path, default=None, help="a .glb (default: the sample portrait's builtin avatar)")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--size", default="960x640", help="browser viewport WxH")
    ap.add_argument("--camera", default="640x480", help="the camera size the page asks for (?camera=WxH)")
    ap.add_argument("--delegate", choices=("CPU", "GPU"), default="CPU", help="where the landmarker runs (?delegate=)")
    args = ap.parse_args()
    if not (STATIC / "vendor" / "three").is_dir():
        raise SystemExit(f"{STATIC / 'vendor'} is missing: run `make web`")
    width, height = (int(v) for v in args.size.lower().split("x"))

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for entry in STATIC.iterdir():
            (root / entry.name).symlink_to(entry, target_is_directory=entry.is_dir())
        if args.avatar:
            (root / "avatar.glb").symlink_to(args.avatar.resolve())
        else:
            write_glb(toonface.make_avatar(toonface.sample_portrait(512)), root / "avatar.glb")
        clip_to_y4m(args.clip, root / "camera.y4m")
        server, base = serve(root)
        flags = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
                 f"--use-file-for-fake-video-capture={root / 'camera.y4m'}"]
        idle, live_fps, live_render, detect_ms = [], [], [], []
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=flags)
            version = browser.version
            for _ in range(args.repeats):
                page = browser.new_page(viewport={"width": width, "height": height}, bypass_csp=True)
                page.goto(f"{base}/index.html?avatar=avatar.glb&camera={args.camera}&delegate={args.delegate}")
                page.wait_for_function("() => window.toonface && window.toonface.ready", timeout=120000)
                idle.append(rates(page, args.seconds / 2)[0])
                page.locator("#live").click()
                page.wait_for_function("() => window.toonface.live.frames >= 10 || window.toonface.error", timeout=120000)
                render, detections = rates(page, args.seconds)
                live_render.append(render)
                live_fps.append(detections)
                detect_ms.append(page.evaluate("() => window.toonface.live.detectMs"))
                video = page.evaluate("() => window.toonface.live.videoSize")
                page.close()
            browser.close()
        server.shutdown()

    med = statistics.median
    print(f"Chromium {version}, SwiftShader WebGL, viewport {width}x{height}, clip {args.clip.name}, "
          f"camera {video[0]}x{video[1]}, delegate {args.delegate}, {args.repeats} repeats of {args.seconds:g} s (median; min-max)")
    print("| measure | median | min | max |\n|---|---:|---:|---:|")
    for label, xs in [("viewer idle, render fps", idle), ("live, detections/s (page's fps)", live_fps),
                      ("live, render fps", live_render), ("live, detectForVideo ms", detect_ms)]:
        print(f"| {label} | {med(xs):.1f} | {min(xs):.1f} | {max(xs):.1f} |")


if __name__ == "__main__":
    main()
