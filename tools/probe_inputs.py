#!/usr/bin/env python
"""Re-run the hostile-input probe: every case of make, stylize, eval, animate and the Python API
that the hardening issue lists (and their neighbours), each in a fresh folder, and print one
table row per case:

    case | exit code | message (the first 'toonface' line of stderr; argparse's usage lines skipped) | leftovers

"leftovers" lists hidden temporaries left in the case's folder and an output written by a
failing case; "-" is clean.  Cases that need make's write phase give it a tiny avatar (an
icosphere with two morph targets) instead of running the pipeline, so the probe takes about a
minute; ``--full`` adds a real ``make --sample`` killed by SIGTERM while it writes.

    .venv/bin/python tools/probe_inputs.py [--full] [--only SUBSTRING]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO / "src"), str(REPO / "tests")]

from hardening_helpers import (  # noqa: E402
    corrupted_video,
    dead_pid,
    flat_png,
    leftovers,
    truncated_video,
    write_tiny_glb,
)

ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "src"), str(REPO / "tests")]))
PY = sys.executable

# a driver that gives make the tiny avatar (no pipeline) and can slow or fail its writers
TINY_MAKE = """
import errno, os, sys, time
import toonface.apps.cli as cli, toonface.avatar as av
from hardening_helpers import tiny_avatar
cli.make_avatar = lambda *a, **k: tiny_avatar()
mode = os.environ.get("PROBE_MODE", "")
real = av.write_obj
def write_obj(avatar, path):
    real(avatar, path)
    if mode == "slow":
        time.sleep(60)
    if mode == "full":
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
av.write_obj = write_obj
sys.exit(cli.main(sys.argv[1:]))
"""
SLOW_ANIMATE = """
import sys, time
import toonface.apps.animate as an, toonface.apps.cli as cli
real = an._Writer.write
def write(self, rgb):
    real(self, rgb)
    time.sleep(60)
an._Writer.write = write
sys.exit(cli.main(sys.argv[1:]))
"""
MEASURED = """
import resource, sys
import toonface.apps.cli as cli
rc = cli.main(sys.argv[1:])
print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024} MB", file=sys.stderr)
sys.exit(rc)
"""


def toon(*args) -> list[str]:
    return [PY, "-m", "toonface", *args]


def run(cmd, cwd: Path, env=None, kill=None, timeout=300):
    """(exit code, stderr).  ``kill`` = (signal, glob): send it once the glob matches in ``cwd``."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=env or ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if kill:
        signum, pattern = kill
        deadline = time.time() + timeout
        while not list(cwd.glob(pattern)) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
        proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return "hung", err
    return proc.returncode, err


def api(code: str, cwd: Path):
    """A Python API case: the exception it raises (or 'ok')."""
    script = ("import numpy as np, sys\nfrom hardening_helpers import tiny_avatar\nimport toonface\n"
              "a = tiny_avatar()\ntry:\n    " + code + "\n    print('ok', file=sys.stderr)\n"
              "except Exception as exc:\n    print(f'{type(exc).__name__}: {exc}', file=sys.stderr)\n")
    return run([PY, "-c", script], cwd)


def cases(full: bool):
    """(name, setup(folder) -> (cmd, env, kill) or ('api', code))."""
    c = []

    def add(name, fn):
        c.append((name, fn))

    def img(d: Path) -> Path:
        import numpy as np
        from PIL import Image

        p = d / "in.png"
        Image.fromarray(np.full((64, 64, 3), 120, np.uint8)).save(p)
        return p

    def glb(d: Path) -> Path:
        return write_tiny_glb(d / "avatar.glb")

    def wfile(d: Path, name="w.csv", text="jawOpen\n0\n0.5\n1\n") -> Path:
        p = d / name
        p.write_text(text)
        return p

    def fifo(d: Path, name: str) -> Path:
        p = d / name
        os.mkfifo(p)
        return p

    def simple(*args, setup=None, env=None, kill=None, driver=None):
        def fn(d: Path):
            extra = setup(d) if setup else {}
            argv = [str(a).format(d=d, **extra) for a in args]
            cmd = [PY, "-c", driver, *argv] if driver else toon(*argv)
            return cmd, (dict(ENV, **env) if env else None), kill
        return fn

    mk = {"img": lambda d: {"img": img(d)}}
    # ---------------------------------------------------------------- make
    for flag, value in (("--max-side", "0"), ("--max-side", "-1"), ("--max-side", "abc"), ("--exaggerate", "5"),
                        ("--exaggerate", "nan"), ("--exaggerate=inf", None), ("--face-index", "-1"),
                        ("--sample-size", "0")):
        add(f"make {flag} {value or ''}".strip(),
            simple("make", "{img}", "-o", "{d}/out", flag, *([value] if value else []), setup=mk["img"]))
    add("make (no image)", simple("make", "-o", "{d}/out"))
    add("make missing.jpg", simple("make", "{d}/missing.jpg", "-o", "{d}/out"))
    add("make empty.jpg", simple("make", "{d}/e.jpg", "-o", "{d}/out", setup=lambda d: {"x": wfile(d, "e.jpg", "")}))
    add("make text named .jpg", simple("make", "{d}/t.jpg", "-o", "{d}/out",
                                       setup=lambda d: {"x": wfile(d, "t.jpg", "not an image")}))
    add("make a directory", simple("make", "{d}", "-o", "{d}/out"))
    add("make FIFO", simple("make", "{d}/p.jpg", "-o", "{d}/out", setup=lambda d: {"x": fifo(d, "p.jpg")}))
    add("make /dev/zero", simple("make", "/dev/zero", "-o", "{d}/out"))
    add("make -o /proc/x", simple("make", "{img}", "-o", "/proc/x", setup=mk["img"]))
    add("make -o FILE/out", simple("make", "{img}", "-o", "{img}/out", setup=mk["img"]))
    add("make -o 300-char name", simple("make", "{img}", "-o", "{d}/" + "a" * 300, setup=mk["img"]))
    add("make --landmarker-model missing", simple("make", "{img}", "-o", "{d}/out", "--landmarker-model",
                                                  "{d}/no.task", setup=mk["img"]))
    add("make --style bogus", simple("make", "{img}", "-o", "{d}/out", "--style", "bogus", setup=mk["img"]))

    def foreign(d):
        (d / "mine").mkdir()
        (d / "mine" / "thesis.tex").write_text("x")
        return {"img": img(d)}
    add("make -o foreign folder", simple("make", "{img}", "-o", "{d}/mine", setup=foreign))
    add("make 250-char output (tiny avatar)", simple("make", "{img}", "-o", "{d}/" + "r" * 250, "--no-preview", "-q",
                                                     setup=mk["img"], driver=TINY_MAKE))
    add("make SIGTERM in write phase (tiny)", simple("make", "{img}", "-o", "{d}/out", "--no-preview", setup=mk["img"],
                                                     driver=TINY_MAKE, env={"PROBE_MODE": "slow"},
                                                     kill=(signal.SIGTERM, ".out.tmp-*/avatar.obj")))
    add("make SIGINT in write phase (tiny)", simple("make", "{img}", "-o", "{d}/out", "--no-preview", setup=mk["img"],
                                                    driver=TINY_MAKE, env={"PROBE_MODE": "slow"},
                                                    kill=(signal.SIGINT, ".out.tmp-*/avatar.obj")))

    def stale(d):
        pid = dead_pid()
        (d / f".out.tmp-{pid}-abcd1234").mkdir()
        (d / f".out.tmp-{pid}-abcd1234" / "avatar.glb").write_text("half")
        return {"img": img(d)}
    add("make after a killed run's .out.tmp-PID-*", simple("make", "{img}", "-o", "{d}/out", "--no-preview", "-q",
                                                           setup=stale, driver=TINY_MAKE))
    add("make full disk in write phase (ENOSPC)", simple("make", "{img}", "-o", "{d}/out", "--no-preview",
                                                         setup=mk["img"], driver=TINY_MAKE, env={"PROBE_MODE": "full"}))
    if full:
        add("make --sample SIGTERM in write phase (real pipeline)",
            simple("make", "--sample", "--sample-size", "512", "-o", "{d}/out",
                   kill=(signal.SIGTERM, ".out.tmp-*")))
    # ---------------------------------------------------------------- stylize
    add("stylize --max-side 0", simple("stylize", "{img}", "-o", "{d}/o.png", "--max-side", "0", setup=mk["img"]))
    add("stylize --exaggerate nan", simple("stylize", "{img}", "-o", "{d}/o.png", "--exaggerate", "nan",
                                           setup=mk["img"]))
    add("stylize --exaggerate 5", simple("stylize", "{img}", "-o", "{d}/o.png", "--exaggerate", "5", setup=mk["img"]))
    add("stylize -o /proc/x.png", simple("stylize", "{img}", "-o", "/proc/x.png", setup=mk["img"]))
    add("stylize FIFO", simple("stylize", "{d}/p.png", "-o", "{d}/o.png", setup=lambda d: {"x": fifo(d, "p.png")}))
    add("stylize 250-char output", simple("stylize", "{img}", "-o", "{d}/" + "s" * 246 + ".png", "--style", "none",
                                          setup=mk["img"]))
    add("stylize 14000x14000 PNG (600 KB)", simple("stylize", "{d}/big.png", "-o", "{d}/o.png", "--style", "none",
                                                         setup=lambda d: {"x": flat_png(d / "big.png", 14000, 14000)},
                                                         driver=MEASURED))
    # ---------------------------------------------------------------- eval
    add("eval --max-side 0", simple("eval", "{d}", "-o", "{d}/r", "--max-side", "0"))
    add("eval --limit 0", simple("eval", "{d}", "-o", "{d}/r", "--limit", "0"))
    add("eval missing folder", simple("eval", "{d}/nope", "-o", "{d}/r"))
    add("eval -o /proc/x", simple("eval", "{d}", "-o", "/proc/x"))
    # ---------------------------------------------------------------- animate
    an = lambda d: {"glb": glb(d), "w": wfile(d)}  # noqa: E731
    for flag, value in (("--fps", "nan"), ("--fps", "inf"), ("--fps", "1e6"), ("--fps", "0"), ("--min-cutoff", "nan"),
                        ("--beta", "inf"), ("--size", "8"), ("--max-frames", "0")):
        add(f"animate {flag} {value}", simple("animate", "{glb}", "--weights", "{w}", "-o", "{d}/o.mp4", flag, value,
                                              setup=an))
    add("animate --side-by-side with --weights", simple("animate", "{glb}", "--weights", "{w}", "-o", "{d}/o.mp4",
                                                        "--side-by-side", setup=an))
    for name, text in (("fps.json", '{"fps": 1e300, "frames": [{"jawOpen": 0.1}]}'),
                       ("nan.json", '[{"jawOpen": NaN}]'), ("null.json", '[{"jawOpen": null}]'),
                       ("deep.json", "[" * 100000 + "]" * 100000), ("nan.csv", "jawOpen\n0.1\nnan\n"),
                       ("fast.csv", "time,jawOpen\n0,0\n0.000001,0\n"), ("empty.csv", "")):
        add(f"animate --weights {name}", simple("animate", "{glb}", "--weights", "{d}/" + name, "-o", "{d}/o.mp4",
                                                setup=lambda d, n=name, t=text: {"glb": glb(d), "x": wfile(d, n, t)}))
    add("animate --weights FIFO", simple("animate", "{glb}", "--weights", "{d}/w.csv", "-o", "{d}/o.mp4",
                                         setup=lambda d: {"glb": glb(d), "x": fifo(d, "w.csv")}))
    add("animate missing avatar", simple("animate", "{d}/no.glb", "--weights", "{w}", "-o", "{d}/o.mp4",
                                         setup=lambda d: {"w": wfile(d)}))
    add("animate text as avatar", simple("animate", "{d}/t.glb", "--weights", "{w}", "-o", "{d}/o.mp4",
                                         setup=lambda d: {"w": wfile(d), "x": wfile(d, "t.glb", "hello")}))

    def damaged_glb(d):
        import struct

        data = glb(d).read_bytes()
        n = struct.unpack_from("<I", data, 12)[0]
        doc = json.loads(data[20:20 + n])
        doc["accessors"][0]["count"] = 10**12
        body = json.dumps(doc).encode()
        body += b" " * (-len(body) % 4)
        rest = data[20 + n:]
        (d / "bad.glb").write_bytes(b"glTF" + struct.pack("<II", 2, 20 + len(body) + len(rest))
                                    + struct.pack("<I", len(body)) + b"JSON" + body + rest)
        return {"w": wfile(d)}
    add("animate glb with a 10^12 count", simple("animate", "{d}/bad.glb", "--weights", "{w}", "-o", "{d}/o.mp4",
                                                 setup=damaged_glb))
    vid = {"cut": lambda d: {"glb": glb(d), "x": truncated_video(d / "cut.avi")},
           "bad": lambda d: {"glb": glb(d), "x": corrupted_video(d / "bad.mp4")}}
    add("animate --video truncated (29 in header)", simple("animate", "{glb}", "--video", "{d}/cut.avi", "-o",
                                                           "{d}/o.mp4", "--size", "64", setup=vid["cut"]))
    add("animate --video truncated --accept-damaged", simple("animate", "{glb}", "--video", "{d}/cut.avi", "-o",
                                                             "{d}/o.mp4", "--size", "64", "--accept-damaged",
                                                             setup=vid["cut"]))
    add("animate --video corrupted in the middle", simple("animate", "{glb}", "--video", "{d}/bad.mp4", "-o",
                                                          "{d}/o.mp4", "--size", "64", setup=vid["bad"]))
    add("animate --video text file", simple("animate", "{glb}", "--video", "{d}/v.mp4", "-o", "{d}/o.mp4",
                                            setup=lambda d: {"glb": glb(d), "x": wfile(d, "v.mp4", "nope")}))
    add("animate -o /proc/x.mp4", simple("animate", "{glb}", "--weights", "{w}", "-o", "/proc/x.mp4", setup=an))
    add("animate SIGTERM while writing the MP4", simple("animate", "{glb}", "--weights", "{w}", "-o", "{d}/o.mp4",
                                                        "--size", "64", setup=an, driver=SLOW_ANIMATE,
                                                        kill=(signal.SIGTERM, ".o.mp4.*.tmp.mp4")))
    # ---------------------------------------------------------------- Python API
    for code in ('a.pose({"jawOpen": float("nan")})', 'a.pose({"jawOpen": None})', 'a.pose({"jawOpen": "0.5"})',
                 "a.pose(np.array([np.nan, 0.0]))", "a.pose_batch(np.array([[0.0, 0.0], [np.inf, 0.0]]))",
                 "a.pose_eyes(np.array([0.0, np.nan]))", "toonface.load_image(np.zeros((64, 64, 3), np.uint8), max_side=0)",
                 "toonface.make_avatar(np.zeros((64, 64, 3), np.uint8), max_side=float('nan'))"):
        add(f"API {code}", lambda d, code=code: ("api", code))
    return c


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="also kill a real make --sample in its write phase (~1 min)")
    ap.add_argument("--only", help="run the cases whose name contains this")
    opts = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="probe-"))
    rows = []
    t0 = time.time()
    for i, (name, setup) in enumerate(cases(opts.full)):
        if opts.only and opts.only not in name:
            continue
        d = root / f"c{i:03d}"
        d.mkdir()
        spec = setup(d)
        if spec[0] == "api":
            code, err = api(spec[1], d)
        else:
            cmd, env, kill = spec
            code, err = run(cmd, d, env, kill)
        lines = err.splitlines()
        msg = next((ln for ln in lines if ln.startswith(("toonface", "ValueError", "TypeError", "ok"))),
                   lines[0] if lines else "")
        if any(ln.startswith("Traceback") for ln in lines):
            msg = "TRACEBACK: " + (lines[-1] if lines else "")
        peak = next((ln for ln in lines if ln.startswith("peak RSS")), "")
        msg = msg.replace(str(d), "D").replace(str(root), "R")
        if peak:
            msg += f" [{peak}]"
        left = leftovers(d)
        outs = [p.name for p in d.iterdir() if p.name in ("out", "o.mp4", "o.png", "r")] if code not in (0, "hung") else []
        msg = msg if len(msg) <= 150 else msg[:60] + " ... " + msg[-85:]
        rows.append((name, str(code), msg, ", ".join(left + [f"output {o} written" for o in outs]) or "-"))
    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}} | exit | message (first 'toonface' line of stderr) | leftovers")
    print(f"{'-' * width}-|------|{'-' * 44}|----------")
    for name, code, msg, left in rows:
        print(f"{name:<{width}} | {code:>4} | {msg} | {left}")
    print(f"\n{len(rows)} cases in {time.time() - t0:.0f} s; {sum('TRACEBACK' in r[2] for r in rows)} tracebacks, "
          f"{sum(r[1] == 'hung' for r in rows)} hung, {sum(r[3] != '-' for r in rows)} with leftovers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
