"""toonface batch: a folder of portraits -> one make folder each, the manifest, reruns, killed
drivers and workers, the Ray engine.  The runs use the fastest make options (the built-in
template, no rig, no style, no preview, 512 px): these tests are about the bookkeeping;
test_cli / test_pipeline check the avatars."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from conftest import EVALDATA, REPO, missing_tool, require
from PIL import Image

import toonface
from toonface.apps.batch import MANIFEST, OutDirLock, collect_items
from toonface.apps.cli import main
from toonface.errors import BatchFailedError, OutputError

HELEN = EVALDATA / "real_300w_helen_test"
# six HELEN test portraits under 1000 px (one or two faces: the largest is made)
PORTRAITS = ["296814969_3", "3038488195_1", "30427236_2", "3052817324_1", "3213270807_4", "3214115970_3"]
FAST = dict(max_side=512, rig=False, style="none", template="builtin", preview=False)
FAST_CLI = ["--max-side", "512", "--no-rig", "--style", "none", "--template", "builtin", "--no-preview"]
VICTIM = "30427236_2"          # its first worker is killed while it makes it
MADE_FILES = {"avatar.glb", "avatar.obj", "avatar.mtl", "avatar_texture.png", "report.json"}


def lines(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / MANIFEST).read_text().splitlines() if x.strip()]


def hidden_leftovers(out: Path) -> list[str]:
    """Temporaries anywhere under ``out`` (the lock file is the driver's own)."""
    return sorted(str(p.relative_to(out)) for p in out.rglob(".*") if p.name != ".toonface-batch.lock")


def copy_portraits(dest: Path, names, sub: int = 3) -> None:
    """The portraits into ``dest`` (from the ``sub``-th on into ``dest/sub/``)."""
    require(HELEN)
    (dest / "sub").mkdir(parents=True, exist_ok=True)
    for i, n in enumerate(names):
        shutil.copy(require(HELEN / f"{n}.jpg"), dest / ("sub" if i >= sub else "") / f"{n}.jpg")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """6 portraits (3 in a subfolder), a text file named .jpg, a faceless picture, a note."""
    d = tmp_path_factory.mktemp("batch-in")
    copy_portraits(d, PORTRAITS)
    (d / "broken.jpg").write_text("I am not a picture\n")
    y, x = np.mgrid[0:256, 0:256]
    Image.fromarray(np.stack([x, y, (x + y) // 2], -1).astype(np.uint8)).save(d / "sub" / "blank.png")
    (d / "notes.txt").write_text("not an image, not an item\n")
    return d


@pytest.fixture(scope="module")
def first_run(folder, tmp_path_factory):
    """One batch on 2 local workers; the worker given VICTIM is SIGKILLed as it is handed the
    item (0.3 s later, as this was, a quick machine made the item first, and nothing died)."""
    out = tmp_path_factory.mktemp("batch-out") / "avatars"
    events, killed = [], []

    def on_event(ev):
        events.append(ev)
        if ev["event"] == "start" and ev["item"] == VICTIM and ev["attempt"] == 1:
            os.kill(ev["pid"], signal.SIGKILL)
            killed.append(ev["pid"])

    summary = toonface.batch(folder, out, workers=2, retries=1, on_event=on_event, **FAST)
    return summary, out, events, killed


def final_status(out: Path) -> dict[str, dict]:
    last = {}
    for rec in lines(out):
        last[rec["item"]] = rec
    return last


def test_six_done_two_failed_with_reasons(first_run, folder):
    summary, out, _, _ = first_run
    assert (summary.made, summary.failed, summary.done_earlier) == (6, 2, 0)
    assert not summary.ok and summary.exit_code == BatchFailedError.exit_code
    status = final_status(out)
    names = {"broken", "sub/blank"} | {n if i < 3 else f"sub/{n}" for i, n in enumerate(PORTRAITS)}
    assert set(status) == names                      # notes.txt is no item
    assert status["broken"]["status"] == "failed" and status["broken"]["error"]["class"] == "InvalidImageError"
    assert "broken.jpg" in status["broken"]["error"]["message"]
    assert status["sub/blank"]["error"]["class"] == "NoFaceError"
    assert "no face" in status["sub/blank"]["error"]["message"]
    for name in names - {"broken", "sub/blank"}:
        rec = status[name]
        assert rec["status"] == "done", rec
        assert MADE_FILES <= {p.name for p in (out / name).iterdir()}      # what make writes
        report = json.loads((out / name / "report.json").read_text())
        assert report["batch"]["key"] == rec["key"] and report["input"]["source"] == rec["input"]
        assert {"detect", "coarse", "texture", "export", "total"} <= set(rec["seconds"])
        assert rec["toonface_version"] == toonface.__version__ and rec["options"]["max_side"] == 512
        assert rec["worker"].startswith("local-")
    assert not (out / "broken").exists() and not (out / "sub" / "blank").exists()
    table = summary.table()
    assert "broken: InvalidImageError" in table and "sub/blank: NoFaceError" in table


def test_killed_worker_item_is_retried(first_run):
    summary, out, events, killed = first_run
    assert killed, "the victim's worker was not killed"
    tries = [r for r in lines(out) if r["item"] == VICTIM]
    assert [(r["status"], r["attempt"]) for r in tries] == [("failed", 1), ("done", 2)]
    assert tries[0]["error"]["class"] == "WorkerDied" and "SIGKILL" in tries[0]["error"]["message"]
    assert summary.retried == 1 and summary.workers_started == 3      # the pool got a fresh worker
    starts = Counter(e["item"] for e in events if e["event"] == "start")
    assert starts[VICTIM] == 2 and all(n == 1 for k, n in starts.items() if k != VICTIM)
    assert hidden_leftovers(out) == []          # the dead worker's half-written folder went too


def test_reruns_retry_failures_then_do_nothing(first_run, folder):
    _, out, _, _ = first_run
    made = {p: p.stat().st_mtime_ns for p in out.rglob("report.json")}
    # the same command: done items skipped, the two failures tried a second (last) time
    again = toonface.batch(folder, out, workers=1, retries=1, **FAST)
    assert (again.made, again.failed, again.done_earlier, again.failed_earlier) == (0, 2, 6, 0)
    status = final_status(out)
    assert status["broken"]["attempt"] == 2 and status["sub/blank"]["attempt"] == 2
    # and once more: nothing to do, no worker started, and it says so
    third = toonface.batch(folder, out, workers=1, retries=1, **FAST)
    assert third.nothing_to_do and third.workers_started == 0
    assert (third.done_earlier, third.failed_earlier) == (6, 2)
    assert third.table().startswith("nothing to do: all 8 items")
    assert {p: p.stat().st_mtime_ns for p in out.rglob("report.json")} == made
    done = Counter(r["item"] for r in lines(out) if r["status"] == "done")
    assert set(done.values()) == {1} and len(done) == 6
    # a folder made but never recorded (the driver died between the rename and its line) is
    # recorded as done from its report.json's key, not made again
    kept = [x for x in (out / MANIFEST).read_text().splitlines() if json.loads(x)["item"] != "sub/3213270807_4"]
    (out / MANIFEST).write_text("\n".join(kept) + "\n")
    fourth = toonface.batch(folder, out, workers=1, retries=1, **FAST)
    assert fourth.workers_started == 0 and fourth.done_earlier == 6
    rec = final_status(out)["sub/3213270807_4"]
    assert rec["status"] == "done" and rec["recovered"] and "detect" in rec["seconds"]


def run_cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    return subprocess.Popen([sys.executable, "-m", "toonface", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_driver_killed_then_rerun_makes_each_item_once(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    copy_portraits(src, PORTRAITS[:3], sub=3)
    proc = run_cli("batch", str(src), "-o", str(out), "--workers", "1", *FAST_CLI)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / MANIFEST).exists() and sum(r["status"] == "done" for r in lines(out)) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    time.sleep(0.5)                 # the worker dies with its driver (PR_SET_PDEATHSIG)
    for d in out.iterdir():         # no partial output folder (hidden temporaries aside)
        if d.is_dir() and not d.name.startswith("."):
            assert (d / "report.json").is_file() and (d / "avatar.glb").is_file()
    rerun = run_cli("batch", str(src), "-o", str(out), "--workers", "1", *FAST_CLI)
    stdout, stderr = rerun.communicate(timeout=240)
    assert rerun.returncode == 0, stderr
    assert "3 items" in stdout
    done = Counter(r["item"] for r in lines(out) if r["status"] == "done")
    assert done == Counter(PORTRAITS[:3])           # each made (or recovered) exactly once
    assert hidden_leftovers(out) == []
    assert all((out / n / "avatar.glb").is_file() for n in PORTRAITS[:3])


def test_ray_engine_on_a_private_local_ray(tmp_path):
    try:
        import ray
    except ImportError:
        missing_tool("ray is not installed (pip install 'toonface[ray]'; the test extra has it)")
    src, out = tmp_path / "in", tmp_path / "out"
    copy_portraits(src, PORTRAITS[:2])
    summary = toonface.batch(src, out, engine="ray", workers=2, retries=0, **FAST)
    assert not ray.is_initialized()                 # started for the batch, shut down after it
    assert summary.ok and summary.made == 2 and summary.workers_started == 2
    for rec in final_status(out).values():
        assert rec["status"] == "done" and rec["worker"].startswith("ray-")
        assert MADE_FILES <= {p.name for p in (out / rec["item"]).iterdir()}   # written by the driver
    assert hidden_leftovers(out) == []


def test_list_file_names_and_bad_arguments(tmp_path, capsys):
    a = tmp_path / "a"
    a.mkdir()
    for name in ("x.jpg", "x.png"):
        (a / name).write_bytes(b"")
    listing = tmp_path / "list.txt"
    listing.write_text(f"# portraits\na/x.jpg\n\n{a / 'x.jpg'}\n/elsewhere/y.jpg\n")
    items = collect_items(listing, tmp_path / "out")
    assert [(i.name, str(i.path)) for i in items] == [("a/x", str(a / "x.jpg")), ("elsewhere/y", "/elsewhere/y.jpg")]
    with pytest.raises(OutputError, match="both"):
        collect_items(a, tmp_path / "out")            # a/x.jpg and a/x.png -> one folder
    # a listed file that is missing fails by itself, before any worker starts
    missing = tmp_path / "missing.txt"
    missing.write_text("/elsewhere/y.jpg\n")
    summary = toonface.batch(missing, tmp_path / "out", workers=1, **FAST)
    assert summary.workers_started == 0 and summary.failed == 1
    assert summary.items[0]["error"]["class"] == "InputNotFoundError"
    assert "/elsewhere/y.jpg" in summary.items[0]["error"]["message"]
    # a second driver on the same OUT_DIR is refused while the first holds it
    held = OutDirLock(tmp_path / "out")
    try:
        with pytest.raises(OutputError, match="another toonface batch"):
            toonface.batch(missing, tmp_path / "out", workers=1, **FAST)
    finally:
        held.release()
    with pytest.raises(SystemExit) as exc:
        main(["batch", str(listing), "--ray-address", "x:1"])
    assert exc.value.code == 2
    assert "--ray-address needs --engine ray" in capsys.readouterr().err


def test_ray_engine_without_ray_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)       # import ray now fails
    with pytest.raises(SystemExit) as exc:
        main(["batch", str(tmp_path), "--engine", "ray"])
    assert exc.value.code == 2 and "pip install 'toonface[ray]'" in capsys.readouterr().err
    with pytest.raises(ImportError, match=r"toonface\[ray\]"):
        toonface.batch(tmp_path, tmp_path / "out", engine="ray")
    assert not (tmp_path / "out").exists()              # refused before anything was written
