"""Hostile input, every class the probe found (docs: README "Limits"): each case's exit code,
its message, and that nothing is left behind.  Fast: no pipeline run (``make`` is given a tiny
avatar where the case needs its write phase)."""
from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_gl
from hardening_helpers import (
    corrupted_video,
    dead_pid,
    env_with_src,
    flat_png,
    leftovers,
    tiny_avatar,
    truncated_video,
    write_tiny_glb,
    write_video,
)
from PIL import Image

import toonface.apps.cli as cli
import toonface.avatar as avatar_module
from toonface.apps import validate
from toonface.apps.animate import VideoDriver, read_weights
from toonface.apps.cli import main
from toonface.errors import InputNotFoundError, InvalidImageError, InvalidWeightsError, OutputError
from toonface.io import files
from toonface.io.files import (
    TEMP_NAME_CHARS,
    atomic_output_dir,
    atomic_write_bytes,
    critical_section,
    defer_signal,
    remove_stale_temporaries,
    temporary_sibling,
)
from toonface.io.image import load_image


@pytest.fixture
def portrait(tmp_path) -> Path:
    p = tmp_path / "in.png"
    Image.fromarray(np.full((64, 64, 3), 120, np.uint8)).save(p)
    return p


@pytest.fixture(scope="module")
def glb(tmp_path_factory) -> Path:
    return write_tiny_glb(tmp_path_factory.mktemp("glb") / "avatar.glb")


@pytest.fixture
def weights(tmp_path) -> Path:
    p = tmp_path / "w.csv"
    p.write_text("jawOpen\n0\n0.5\n1\n")
    return p


@pytest.fixture
def no_pipeline(monkeypatch):
    """``make`` without the pipeline: the tiny avatar; a test may still fail on its call."""
    calls = []

    def fake(source, options=None, progress=None):
        calls.append(source)
        return tiny_avatar()

    monkeypatch.setattr(cli, "make_avatar", fake)
    return calls


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("toonface")]
    assert len(lines) == 1, err
    return lines[0]


# --------------------------------------------------------------------------- options: exit 2
BAD_OPTIONS = [
    (["make", "IMG", "-o", "OUT", "--max-side", "0"], "--max-side", "0", "32 <= PX <= 16384"),
    (["make", "IMG", "-o", "OUT", "--max-side", "-5"], "--max-side", "-5", "32 <= PX"),
    (["make", "IMG", "-o", "OUT", "--max-side", "big"], "--max-side", "'big'", "not a whole number"),
    (["make", "IMG", "-o", "OUT", "--max-side", "1e9"], "--max-side", "'1e9'", "not a whole number"),
    (["make", "IMG", "-o", "OUT", "--exaggerate", "5"], "--exaggerate", "5", "0 <= X <= 1"),
    (["make", "IMG", "-o", "OUT", "--exaggerate", "nan"], "--exaggerate", "'nan'", "not a finite number"),
    (["make", "IMG", "-o", "OUT", "--exaggerate=-inf"], "--exaggerate", "'-inf'", "not a finite number"),
    (["make", "IMG", "-o", "OUT", "--face-index", "-1"], "--face-index", "-1", "0 <= N <= 1000"),
    (["make", "--sample", "-o", "OUT", "--sample-size", "0"], "--sample-size", "0", "64 <= PX"),
    (["stylize", "IMG", "-o", "OUT.png", "--max-side", "0"], "--max-side", "0", "32 <= PX"),
    (["stylize", "IMG", "-o", "OUT.png", "--exaggerate", "nan"], "--exaggerate", "'nan'", "finite"),
    (["stylize", "IMG", "-o", "OUT.png", "--exaggerate", "5"], "--exaggerate", "5", "0 <= X <= 1"),
    (["eval", "DIR", "-o", "OUT", "--max-side", "0"], "--max-side", "0", "32 <= PX"),
    (["eval", "DIR", "-o", "OUT", "--limit", "0"], "--limit", "0", "1 <= N"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--fps", "nan"], "--fps", "'nan'", "0.1 <= FPS <= 1000"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--fps", "inf"], "--fps", "'inf'", "not a finite"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--fps", "1e6"], "--fps", "1e6", "0.1 <= FPS <= 1000"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--fps", "0"], "--fps", "0", "0.1 <= FPS"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--fps", "-30"], "--fps", "-30", "0.1 <= FPS"),
    (["animate", "A.glb", "--video", "V", "-o", "O.mp4", "--min-cutoff", "nan"], "--min-cutoff", "'nan'", "0 < HZ"),
    (["animate", "A.glb", "--video", "V", "-o", "O.mp4", "--min-cutoff", "0"], "--min-cutoff", "0", "0 < HZ <= 1000"),
    (["animate", "A.glb", "--video", "V", "-o", "O.mp4", "--beta", "inf"], "--beta", "'inf'", "0 <= BETA <= 1000"),
    (["animate", "A.glb", "--video", "V", "-o", "O.mp4", "--beta", "-1"], "--beta", "-1", "0 <= BETA"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--size", "8"], "--size", "8", "16 <= PX <= 4096"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--size", "nan"], "--size", "'nan'", "whole number"),
    (["animate", "A.glb", "--weights", "W", "-o", "O.mp4", "--max-frames", "0"], "--max-frames", "0", "1 <= N"),
]


@pytest.mark.parametrize("argv, flag, value, allowed", BAD_OPTIONS, ids=[" ".join(c[0][:1] + c[0][-2:]) for c in BAD_OPTIONS])
def test_bad_option_is_exit_2_naming_flag_value_and_range(tmp_path, capsys, no_pipeline, argv, flag, value, allowed):
    argv = [str(tmp_path / a) if a in ("IMG", "OUT", "OUT.png", "DIR", "A.glb", "W", "V", "O.mp4") else a for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    line = _error_line(capsys.readouterr().err)
    assert f"argument {flag}: {value}" in line and allowed in line, line
    assert "Traceback" not in line and no_pipeline == []
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, message", [
    (["make", "-o", "OUT"], "give an IMAGE or --sample"),
    (["make", "IMG", "--sample", "-o", "OUT"], "not both"),
])
def test_make_command_line_errors_are_exit_2(tmp_path, capsys, portrait, argv, message):
    argv = [str(portrait) if a == "IMG" else str(tmp_path / a) if a == "OUT" else a for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_python_api_checks_the_same_values(tmp_path):
    from toonface.apps.animate import OneEuroFilter, WeightsPlayer, animate

    with pytest.raises(ValueError, match="max_side"):
        load_image(np.zeros((64, 64, 3), np.uint8), max_side=0)
    with pytest.raises(ValueError, match="max_side"):
        load_image(np.zeros((64, 64, 3), np.uint8), max_side=float("nan"))
    for bad in ((float("nan"), 0.05), (1.0, float("inf")), (0.0, 0.05)):
        with pytest.raises(ValueError, match="OneEuroFilter"):
            OneEuroFilter(*bad)
    for fps in (float("inf"), float("nan"), 1e6, 0.0, -1.0):
        with pytest.raises(ValueError, match="fps"):
            WeightsPlayer(["jawOpen"], np.zeros((2, 1)), ["jawOpen"], fps)
        with pytest.raises(ValueError, match="fps"):
            animate(tiny_avatar(), [], tmp_path / "o.mp4", fps=fps)
    assert not list(tmp_path.iterdir())


# --------------------------------------------------------------------------- outputs: exit 7 up front
def _argv_for(command: str, out: str, portrait: Path, glb: Path, weights: Path, tmp_path: Path) -> list[str]:
    return {"make": ["make", str(portrait), "-o", out],
            "stylize": ["stylize", str(portrait), "-o", out, "--style", "none"],
            "animate": ["animate", str(glb), "--weights", str(weights), "-o", out],
            "eval": ["eval", str(tmp_path), "-o", out]}[command]


@pytest.mark.parametrize("command", ["make", "stylize", "animate", "eval"])
@pytest.mark.parametrize("where, message", [
    ("/proc/toonface-x/out", "cannot be written"),
    ("FILE/out", "is not a directory"),
    ("LONG", "300 bytes long; the file system allows 255"),
])
def test_unwritable_output_fails_before_any_work(tmp_path, capsys, no_pipeline, portrait, glb, weights,
                                                  command, where, message):
    (tmp_path / "FILE").write_text("x")
    out = {"FILE/out": str(tmp_path / "FILE" / "out"), "LONG": str(tmp_path / ("a" * 300))}.get(where, where)
    t0 = time.perf_counter()
    rc = main(_argv_for(command, out, portrait, glb, weights, tmp_path))
    line = _error_line(capsys.readouterr().err)
    assert rc == OutputError.exit_code and message in line and out.split("/")[-1][:20] in line, line
    assert time.perf_counter() - t0 < 5 and no_pipeline == []
    assert leftovers(tmp_path) == []


def test_read_only_file_system_is_named(tmp_path, capsys, no_pipeline, portrait, monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(validate.tempfile, "mkstemp", refuse)
    rc = main(["make", str(portrait), "-o", str(tmp_path / "out")])
    line = _error_line(capsys.readouterr().err)
    assert rc == 7 and "read-only file system" in line and no_pipeline == []


@pytest.mark.parametrize("command", ["make", "stylize"])
def test_a_250_character_output_name_works(tmp_path, capsys, no_pipeline, portrait, glb, weights, command):
    out = tmp_path / (("r" * 246) + (".png" if command == "stylize" else "rrrr"))
    assert len(out.name) == 250
    rc = main(_argv_for(command, str(out), portrait, glb, weights, tmp_path) + ["--quiet"]
              + (["--no-preview"] if command == "make" else []))
    assert rc == 0, capsys.readouterr().err
    assert out.exists() and leftovers(tmp_path) == []


def test_temporary_names_stay_short(tmp_path):
    name = "é" * 250  # 500 bytes in UTF-8 would not fit; the temporary keeps 40 characters of it
    tmp = temporary_sibling(tmp_path / "x" / name, create_parent=True)
    assert len(os.fsencode(tmp.name)) <= 2 * TEMP_NAME_CHARS + 40 and tmp.name.startswith("." + name[:TEMP_NAME_CHARS])
    assert f".{os.getpid()}-" in tmp.name
    tmp.unlink()
    long_name = "d" * 250
    with atomic_output_dir(tmp_path / long_name) as d:
        assert len(d.name) < 80 and f"tmp-{os.getpid()}-" in d.name
        (d / "f").write_text("x")
    atomic_write_bytes(tmp_path / ("f" * 250), b"x")
    assert (tmp_path / long_name / "f").exists() and (tmp_path / ("f" * 250)).read_bytes() == b"x"
    assert leftovers(tmp_path) == []


def test_full_disk_message_names_the_output_not_the_temporary(tmp_path, capsys, no_pipeline, portrait, monkeypatch):
    def full_glb(avatar, path):
        raise OutputError(f"{path}: cannot write (No space left on device)")

    def full_obj(avatar, path):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    out = tmp_path / "out"
    for name, fake in (("write_glb", full_glb), ("write_obj", full_obj)):
        monkeypatch.setattr(avatar_module, name, fake)
        rc = main(["make", str(portrait), "-o", str(out), "--no-preview"])
        line = _error_line(capsys.readouterr().err)
        assert rc == 7 and str(out) in line and "No space left" in line and ".tmp-" not in line, line
        assert not out.exists() and leftovers(tmp_path) == []


# --------------------------------------------------------------------------- weights: API and files
@pytest.mark.parametrize("weights, message", [
    ({"jawOpen": float("nan")}, "weight 'jawOpen' is nan, not a finite number"),
    ({"jawOpen": float("inf")}, "weight 'jawOpen' is inf"),
    ({"jawOpen": None}, "weight 'jawOpen' is None, not a number"),
    ({"jawOpen": "0.5"}, r"weight 'jawOpen' is '0\.5' \(str\), not a number"),
    ({"jawOpen": True}, r"weight 'jawOpen' is True \(bool\), not a number"),
    (np.array([0.2, np.nan]), r"weights\[1\] \('eyeBlinkLeft'\) is nan"),
    (np.array([np.inf, 0.0]), r"weights\[0\] \('jawOpen'\) is inf"),
    (np.array([None, 0.1], dtype=object), r"weights\[0\] is None, not a number"),
    (np.array(["a", "b"]), "must hold numbers"),
])
def test_pose_refuses_non_finite_weights(weights, message):
    a = tiny_avatar()
    for call in (a.pose, a.pose_eyes, a.weights_array):
        with pytest.raises(ValueError, match=message):
            call(weights)


def test_pose_batch_refuses_non_finite_rows_and_still_clamps():
    a = tiny_avatar()
    rows = np.zeros((3, 2))
    rows[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"row 2, 'jawOpen'.*nan"):
        a.pose_batch(rows)
    with pytest.raises(ValueError, match=r"\(m, 2\)"):
        a.pose_batch(np.zeros(2))
    np.testing.assert_allclose(a.pose({"jawOpen": 7.0}), a.pose({"jawOpen": 1.0}))  # clamped, as before
    assert np.isfinite(a.pose_batch(np.full((2, 2), 1e300))).all()


DEEP = "[" * 100_000 + "]" * 100_000
WEIGHT_FILES = [
    ("nan.json", '[{"jawOpen": NaN}]', "frame 0, 'jawOpen': nan is not a finite number"),
    ("inf.json", '[{"jawOpen": Infinity}]', "'jawOpen': inf is not a finite number"),
    ("null.json", '[{"jawOpen": null}]', "'jawOpen': None is not a number"),
    ("bool.json", '[{"jawOpen": true}]', "'jawOpen': True is not a number"),
    ("fps.json", '{"fps": 1e300, "frames": [{"jawOpen": 0.1}]}', '"fps" 1e+300 is out of range (allowed: 0.1 <= FPS <= 1000)'),
    ("fps0.json", '{"fps": 0, "frames": [{"jawOpen": 0.1}]}', '"fps" 0 is out of range'),
    ("fpsstr.json", '{"fps": "fast", "frames": [{"jawOpen": 0.1}]}', "'fast' is not a number"),
    ("deep.json", DEEP, "JSON nested 100000 levels deep"),
    ("deepvalue.json", '[{"jawOpen": ' + "[" * 50 + "]" * 50 + "}]", "nested 52 levels"),
    ("digits.json", '[{"jawOpen": ' + "9" * 5000 + "}]", "not valid JSON"),
    ("bigint.json", '[{"jawOpen": ' + "9" * 400 + "}]", "is not a number"),
    ("nan.csv", "jawOpen\n0.1\nnan\n", "line 3, column 'jawOpen': 'nan' is not a finite number"),
    ("inf.csv", "jawOpen,headYaw\n0.1,inf\n", "'inf' is not a finite number"),
    ("fast.csv", "time,jawOpen\n0,0\n0.000001,0\n", "'time' column gives 1e+06 frames per second"),
    ("nul.csv", "jawOpen\n0.1\x00\n", "line 2, column 'jawOpen': '0.1"),
    ("field.csv", "jawOpen\n" + '"' + "1" * 200_000 + '"\n', "not a readable CSV file (field larger than field limit"),
]


@pytest.mark.parametrize("name, text, message", WEIGHT_FILES, ids=[w[0] for w in WEIGHT_FILES])
def test_bad_weights_files_are_exit_10_naming_the_value(tmp_path, capsys, glb, name, text, message):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InvalidWeightsError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("+", r"\+")):
        read_weights(p)
    out = tmp_path / "o.mp4"
    rc = main(["animate", str(glb), "--weights", str(p), "-o", str(out)])
    line = _error_line(capsys.readouterr().err)
    assert rc == InvalidWeightsError.exit_code and name in line and "Traceback" not in line
    assert not out.exists() and leftovers(tmp_path) == []


def test_weights_file_size_is_bounded(tmp_path, monkeypatch):
    import toonface.apps.animate as animate_module

    monkeypatch.setattr(animate_module, "MAX_WEIGHTS_BYTES", 1000)
    p = tmp_path / "big.csv"
    p.write_text("jawOpen\n" + "0.5\n" * 1000)
    with pytest.raises(InvalidWeightsError, match="big.csv: 0 MiB is more than a weights file may hold"):
        read_weights(p)


# --------------------------------------------------------------------------- video input
def test_truncated_video_counts_the_lost_frames(tmp_path):
    driver = VideoDriver(truncated_video(tmp_path / "cut.avi"), ["jawOpen"])
    assert len(driver) == 29
    frames = list(driver)
    assert 5 < len(frames) < 25 and driver.frames_damaged == 29 - len(frames)


def test_corrupted_video_reads_on_past_the_damage(tmp_path):
    driver = VideoDriver(corrupted_video(tmp_path / "bad.mp4"), ["jawOpen"])
    frames = list(driver)
    assert driver.frames_damaged >= 1 and len(frames) + driver.frames_damaged == 29
    assert len(frames) >= 26  # the frames after the damage are used (the old reader stopped there)
    clean = VideoDriver(write_video(tmp_path / "ok.avi"), ["jawOpen"])
    assert len(list(clean)) == 29 and clean.frames_damaged == 0




@needs_gl
def test_damaged_video_exits_4_unless_accepted(tmp_path, capfd, glb):
    clip = truncated_video(tmp_path / "cut.avi")
    out = tmp_path / "o.mp4"
    rc = main(["animate", str(glb), "--video", str(clip), "-o", str(out), "--size", "32"])
    err = capfd.readouterr().err
    line = _error_line(err)
    assert rc == InvalidImageError.exit_code and "cut.avi" in line and "of 29 frames could not be decoded" in line
    assert "--accept-damaged" in line and not out.exists() and leftovers(tmp_path) == []
    rc = main(["animate", str(glb), "--video", str(clip), "-o", str(out), "--size", "32", "--accept-damaged",
               "--json"])
    captured = capfd.readouterr()
    assert rc == 0 and out.exists()
    summary = json.loads(captured.out[captured.out.index("{"):])
    assert summary["frames"] + summary["frames_damaged"] == 29 and summary["frames_damaged"] > 3
    assert f"{summary['frames_damaged']} of 29 frames could not be decoded" in captured.err
    assert all(ln.startswith(("toonface", "wrote")) for ln in captured.err.splitlines()), captured.err  # no ffmpeg log


@needs_gl
def test_slightly_damaged_video_warns_and_succeeds(tmp_path, capfd, glb):
    clip = corrupted_video(tmp_path / "bad.mp4")
    out = tmp_path / "o.mp4"
    rc = main(["animate", str(glb), "--video", str(clip), "-o", str(out), "--size", "32"])
    err = capfd.readouterr().err
    assert rc == 0 and out.exists() and "of 29 frames could not be decoded; they were skipped" in err
    assert all(ln.startswith("toonface") for ln in err.splitlines()), err


# --------------------------------------------------------------------------- images: resources
def test_fifo_and_devices_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    result = {}

    def load(src):
        try:
            load_image(src)
        except InputNotFoundError as exc:
            result[src] = str(exc)

    for src in (str(fifo), "/dev/zero"):
        t = threading.Thread(target=load, args=(src,), daemon=True)
        t.start()
        t.join(10)
        assert not t.is_alive(), f"{src}: load_image blocked"
    assert "is a FIFO (named pipe), not an image file" in result[str(fifo)]
    assert "is a character device" in result["/dev/zero"]


@pytest.mark.parametrize("command", ["make", "stylize"])
def test_fifo_input_is_exit_3(tmp_path, capsys, no_pipeline, command):
    fifo = tmp_path / "pipe.jpg"
    os.mkfifo(fifo)
    argv = [command, str(fifo), "-o", str(tmp_path / ("out.png" if command == "stylize" else "out"))]
    assert main(argv) == InputNotFoundError.exit_code
    assert "pipe.jpg: is a FIFO" in _error_line(capsys.readouterr().err) and no_pipeline == []


def test_animate_refuses_fifo_inputs(tmp_path, capsys, glb):
    fifo = tmp_path / "w.csv"
    os.mkfifo(fifo)
    assert main(["animate", str(glb), "--weights", str(fifo), "-o", str(tmp_path / "o.mp4")]) == 3
    assert "w.csv: is a FIFO" in capsys.readouterr().err
    assert main(["animate", str(fifo), "--weights", str(fifo), "-o", str(tmp_path / "o.mp4")]) == 3


MEASURE = """
import resource, sys
from toonface.io.image import load_image
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
li = load_image(sys.argv[1])
print(li.pixels.shape[1], li.pixels.shape[0], li.original_size[0], li.original_size[1],
      (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) // 1024)
"""


def test_large_png_decodes_with_one_full_size_copy(tmp_path):
    """8000 x 8000 RGB: Pillow holds 256 MB; the old path made four such copies (1 GB+)."""
    p = flat_png(tmp_path / "big.png", 8000, 8000)
    assert p.stat().st_size < 400_000
    r = subprocess.run([sys.executable, "-c", MEASURE, str(p)], capture_output=True, text=True, env=env_with_src(),
                       timeout=120)
    w, h, ow, oh, extra_mb = (int(x) for x in r.stdout.split())
    assert (w, h, ow, oh) == (2048, 2048, 8000, 8000)
    assert extra_mb < 400, f"{extra_mb} MB above the imports"


def test_large_jpeg_is_decoded_at_a_reduced_scale(tmp_path):
    y, x = np.mgrid[0:3000, 0:5000]
    arr = np.dstack([x * 255 // 5000, y * 255 // 3000, (x + y) * 255 // 8000]).astype(np.uint8)
    p = tmp_path / "big.jpg"
    exif = Image.Exif()
    exif[0x0112] = 6  # turned a quarter: the loaded image is 3000 wide, 5000 high
    Image.fromarray(arr).save(p, quality=95, exif=exif)
    li = load_image(p, max_side=1000)
    assert li.original_size == (3000, 5000) and li.pixels.shape == (1000, 600, 3)
    assert li.scale == pytest.approx(0.2)
    reference = np.asarray(Image.fromarray(np.rot90(arr, -1).copy()).resize((600, 1000), Image.Resampling.LANCZOS))
    assert np.abs(li.pixels.astype(int) - reference.astype(int)).mean() < 2.0


def test_decoded_bytes_budget(tmp_path, monkeypatch):
    import toonface.io.image as io_image

    monkeypatch.setattr(io_image, "MAX_DECODED_BYTES", 1_000_000)
    p = flat_png(tmp_path / "wide.png", 1000, 400)
    with pytest.raises(InvalidImageError, match=r"wide.png: image is too large to decode \(1000x400 RGB needs 2 MiB"):
        load_image(p)


# --------------------------------------------------------------------------- signals and leftovers
def _fake_writer_that_signals(signum):
    def write(avatar, path):
        path.write_text("half")
        os.kill(os.getpid(), signum)
        time.sleep(5)  # the handler raises before this ends
        raise AssertionError("the signal did not interrupt the write")

    return write


@pytest.mark.parametrize("signum, code, word", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                                (signal.SIGINT, 130, "interrupted (SIGINT)")])
def test_signal_during_the_write_phase_cleans_up(tmp_path, capsys, no_pipeline, portrait, monkeypatch,
                                                 signum, code, word):
    monkeypatch.setattr(avatar_module, "write_obj", _fake_writer_that_signals(signum))
    out = tmp_path / "out"
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert main(["make", str(portrait), "-o", str(out), "--no-preview"]) == code
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"toonface: {word}: stopped, temporary files removed"]
    assert not out.exists() and leftovers(tmp_path) == []
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before  # main restores them


@needs_gl
def test_sigterm_while_animate_writes_the_video(tmp_path, capsys, glb, weights, monkeypatch):
    import toonface.apps.animate as animate_module

    real_write = animate_module._Writer.write

    def write(self, rgb):
        real_write(self, rgb)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)

    monkeypatch.setattr(animate_module._Writer, "write", write)
    out = tmp_path / "o.mp4"
    assert main(["animate", str(glb), "--weights", str(weights), "-o", str(out), "--size", "32"]) == 143
    assert capsys.readouterr().err.strip() == "toonface: terminated (SIGTERM): stopped, temporary files removed"
    assert not out.exists() and leftovers(tmp_path) == []


KILLED = """
import sys, time
import toonface.apps.cli as cli, toonface.avatar as av
from hardening_helpers import tiny_avatar
cli.make_avatar = lambda *a, **k: tiny_avatar()
real = av.write_obj
def slow(avatar, path):
    real(avatar, path)
    time.sleep(60)
av.write_obj = slow
sys.exit(cli.main(sys.argv[1:]))
"""


def test_a_real_sigterm_from_outside(tmp_path, portrait):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", KILLED, "make", str(portrait), "-o", str(out), "--no-preview"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env_with_src())
    deadline = time.time() + 60
    while not list(tmp_path.glob(".out.tmp-*/avatar.obj")) and time.time() < deadline:
        time.sleep(0.05)
    assert list(tmp_path.glob(f".out.tmp-{proc.pid}-*")), "the write phase never started"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143
    assert err.strip() == "toonface: terminated (SIGTERM): stopped, temporary files removed"
    assert not out.exists() and leftovers(tmp_path) == []


def test_leftovers_of_a_killed_run_are_removed_by_the_next(tmp_path, capsys, no_pipeline, portrait):
    dead = dead_pid()
    out = tmp_path / "out"
    stale = [tmp_path / f".out.tmp-{dead}-abcd1234", tmp_path / f".out.old-{dead}-abcd1234"]
    for d in stale:
        (d / "x").mkdir(parents=True)
    stale_file = tmp_path / f".o.mp4.{dead}-abcd1234.tmp.mp4"
    stale_file.write_bytes(b"half")
    legacy = tmp_path / ".out.tmp-zz9_abcd"
    legacy.mkdir()
    os.utime(legacy, (time.time() - 7200, time.time() - 7200))
    alive = tmp_path / f".out.tmp-{os.getppid()}-abcd1234"  # a live process's: not ours to remove
    alive.mkdir()
    unrelated = tmp_path / ".out.notes"
    unrelated.write_text("mine")
    assert main(["make", str(portrait), "-o", str(out), "--no-preview", "--quiet"]) == 0
    assert not any(p.exists() for p in stale + [legacy]) and alive.exists() and unrelated.exists()
    assert stale_file.exists()  # another output's temporaries are left to that output's next run
    remove_stale_temporaries(tmp_path / "o.mp4")
    assert not stale_file.exists()


def test_killed_between_the_two_renames_restores_the_earlier_result(tmp_path):
    dead = dead_pid()
    parked = tmp_path / f".out.old-{dead}-abcd1234" / "x"
    parked.mkdir(parents=True)
    (parked / "report.json").write_text("{}")
    remove_stale_temporaries(tmp_path / "out")
    assert (tmp_path / "out" / "report.json").exists() and leftovers(tmp_path) == []


def test_a_signal_inside_the_commit_waits_for_it(tmp_path):
    seen = []

    def handler(signum, frame):
        if defer_signal(signum):
            seen.append("deferred")
            return
        seen.append("delivered")

    saved = signal.signal(signal.SIGTERM, handler)
    try:
        with critical_section():
            signal.raise_signal(signal.SIGTERM)
            seen.append("committed")
        assert seen == ["deferred", "committed", "delivered"]
    finally:
        signal.signal(signal.SIGTERM, saved)
    assert files.defer_signal(signal.SIGTERM) is False
