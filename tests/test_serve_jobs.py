"""The job manager of `toonface serve` (apps/serve/jobs.py) in-process, with a stand-in worker that
speaks worker.py's protocol in milliseconds: order, the bounded queue, crashed and slow workers,
deletes, stops and what a restart makes of the job folders it finds."""
from __future__ import annotations

import json
import sys
import time
import uuid
from pathlib import Path

import pytest

from toonface.apps.cli import build_parser
from toonface.apps.serve.jobs import RESPAWN_LIMIT, JobManager, QueueFull, UnknownJob, job_dir
from toonface.apps.serve.settings import MAX_ATTEMPTS, ServeSettings

FAKE_WORKER = r'''
import json, os, sys, time
def send(**e):
    sys.stdout.write(json.dumps(e) + "\n"); sys.stdout.flush()
mode = os.environ.get("FAKE_WORKER", "")
if mode == "die-early":
    sys.exit(3)
if mode == "never-ready":
    time.sleep(600)
send(event="ready", pid=os.getpid(), warmup_s=0.0, warmup_error=None)
for line in sys.stdin:
    task = json.loads(line)
    what = task["options"].get("fake", "done")
    send(event="progress", id=task["id"], stage="detect", progress=0.1)
    if what == "crash":
        os._exit(9)
    if what == "sleep":
        time.sleep(600)
    if what == "fail":
        send(event="failed", id=task["id"], error=task["name"] + ": no face found", code=422)
        continue
    os.makedirs(task["outdir"], exist_ok=True)
    with open(os.path.join(task["outdir"], "avatar.glb"), "wb") as fh:
        fh.write(b"glTF")
    send(event="done", id=task["id"], warnings=["fake"], timings_s={"rig": 0.0})
'''


@pytest.fixture
def fake_worker(tmp_path) -> list[str]:
    script = tmp_path / "fake_worker.py"
    script.write_text(FAKE_WORKER)
    return [sys.executable, str(script)]


@pytest.fixture
def make_manager(tmp_path, fake_worker):
    made = []

    def make(**kw) -> JobManager:
        settings = ServeSettings(data_dir=str(tmp_path / "data"), **{"workers": 1, "queue": 3, **kw})
        m = JobManager(settings, command=fake_worker)
        made.append(m)
        m.start()
        return m

    yield make
    for m in made:
        m.stop()


def submit(m: JobManager, **options):
    upload = m.store.incoming() / uuid.uuid4().hex
    upload.write_bytes(b"\xff\xd8 not really a jpeg")
    return m.submit(upload, {"name": "me.jpg", "format": "jpeg", "bytes": 20}, options).id


def wait(m: JobManager, job_id: str, statuses=("done", "failed"), timeout: float = 20) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        view = m.view(job_id)
        if view["status"] in statuses:
            return view
        time.sleep(0.02)
    raise AssertionError(f"{job_id}: still {m.view(job_id)['status']}")


def wait_ready(m: JobManager, timeout: float = 20) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        h = m.health()
        if h["workers_ready"] == h["workers"]:
            return h
        time.sleep(0.02)
    raise AssertionError(f"workers not ready: {m.health()}")


def on_disk(m: JobManager, job_id: str) -> dict:
    return json.loads((m.store.dir(job_id) / "job.json").read_text())


def test_jobs_run_in_order_and_are_written_to_disk(make_manager):
    m = make_manager()
    ids = [submit(m) for _ in range(3)]
    views = [wait(m, i) for i in ids]
    assert [v["status"] for v in views] == ["done"] * 3
    assert views[0]["finished"] <= views[1]["started"] and views[1]["finished"] <= views[2]["started"]
    for i, v in zip(ids, views):
        assert v["files"] == ["avatar.glb"] and v["progress"] == 1.0 and v["warnings"] == ["fake"]
        assert on_disk(m, i)["status"] == "done"
        assert (m.store.dir(i) / "input.jpeg").is_file()
    failed = wait(m, submit(m, fake="fail"))
    assert failed["status"] == "failed" and failed["error_code"] == 422 and failed["error"] == "me.jpg: no face found"


def test_a_full_queue_refuses_and_keeps_nothing(make_manager):
    m = make_manager(queue=2)
    wait_ready(m)
    busy = submit(m, fake="sleep")
    wait(m, busy, ("running",))
    waiting = [submit(m), submit(m)]
    assert [m.view(i)["queue_position"] for i in waiting] == [0, 1]
    with pytest.raises(QueueFull):
        submit(m)
    assert not any(m.store.incoming().iterdir())
    assert len([p for p in m.store.root.iterdir() if p.name != ".incoming"]) == 3


def test_a_crashed_worker_fails_its_job_and_is_replaced(make_manager):
    m = make_manager()
    pid = wait_ready(m)["worker_pids"][0]
    crashed = wait(m, submit(m, fake="crash"))
    assert crashed["status"] == "failed" and crashed["error_code"] == 500
    assert "stopped unexpectedly" in crashed["error"]
    after = wait(m, submit(m))
    assert after["status"] == "done" and m.health()["worker_pids"][0] != pid


def test_a_job_past_the_timeout_is_stopped(make_manager):
    m = make_manager(job_timeout_s=0.5)
    slow = wait(m, submit(m, fake="sleep"))
    assert slow["status"] == "failed" and "timeout" in slow["error"]
    assert wait(m, submit(m))["status"] == "done"


def test_deleting_a_running_job_stops_its_worker(make_manager):
    m = make_manager()
    pid = wait_ready(m)["worker_pids"][0]
    job = submit(m, fake="sleep")
    queued = submit(m)
    wait(m, job, ("running",))
    m.delete(job)
    assert not m.store.dir(job).exists()
    with pytest.raises(UnknownJob):
        m.view(job)
    assert wait(m, queued)["status"] == "done"          # the next job ran on the new worker
    assert m.health()["worker_pids"][0] != pid


def test_a_worker_that_cannot_start_is_not_restarted_forever(make_manager, monkeypatch):
    monkeypatch.setenv("FAKE_WORKER", "die-early")
    m = make_manager()
    end = time.monotonic() + 20
    while time.monotonic() < end and m.health()["status"] != "degraded":
        time.sleep(0.05)
    assert m.health()["status"] == "degraded" and m.early_deaths == [RESPAWN_LIMIT]


def test_stop_puts_a_running_job_back_in_the_queue(make_manager):
    m = make_manager()
    job = submit(m, fake="sleep")
    wait(m, job, ("running",))
    m.stop()
    saved = on_disk(m, job)
    assert saved["status"] == "queued" and saved["attempts"] == 0


def _job_folder(root: Path, status: str, attempts: int = 0, with_input: bool = True, result: bool = False) -> str:
    job_id = uuid.uuid4().hex
    folder = root / job_id
    folder.mkdir(parents=True)
    if with_input:
        (folder / "input.png").write_bytes(b"png")
    if result:
        (folder / "result").mkdir()
        (folder / "result" / "avatar.glb").write_bytes(b"glTF")
    (folder / "job.json").write_text(json.dumps({
        "id": job_id, "status": status, "created": time.time(), "options": {},
        "input": {"name": "a.png", "file": "input.png"}, "attempts": attempts}))
    return job_id


def test_a_restart_requeues_what_was_accepted_and_never_reports_a_dead_run(tmp_path, make_manager, monkeypatch):
    root = tmp_path / "data"
    queued = _job_folder(root, "queued")
    cut = _job_folder(root, "running", attempts=MAX_ATTEMPTS - 1)
    exhausted = _job_folder(root, "running", attempts=MAX_ATTEMPTS)
    no_input = _job_folder(root, "running", attempts=1, with_input=False)
    done = _job_folder(root, "done", result=True)
    lost = _job_folder(root, "done")
    half = root / uuid.uuid4().hex                   # an upload never answered: no job.json
    half.mkdir()
    (half / "input.png").write_bytes(b"png")
    other = root / "notes"                           # not ours: left alone
    other.mkdir()
    monkeypatch.setenv("FAKE_WORKER", "never-ready")
    m = make_manager()
    status = {k: m.view(v)["status"] for k, v in
              dict(queued=queued, cut=cut, exhausted=exhausted, no_input=no_input, done=done, lost=lost).items()}
    assert status == {"queued": "queued", "cut": "queued", "exhausted": "failed", "no_input": "failed",
                      "done": "done", "lost": "failed"}
    assert "server restarted" in m.view(exhausted)["error"]
    assert [m.view(i)["queue_position"] for i in (queued, cut)] == [0, 1]      # in the order they came
    assert on_disk(m, cut)["status"] == "queued"
    assert not half.exists() and other.is_dir()
    assert m.recovered == {"requeued": 1, "failed": 2}


@pytest.mark.parametrize("bad", ["..", "../etc", "A" * 32, "0" * 31, "0" * 33, "0" * 31 + "/", "", None, 7])
def test_only_server_made_ids_name_a_folder(tmp_path, bad):
    with pytest.raises(UnknownJob):
        job_dir(tmp_path, bad)
    assert job_dir(tmp_path, "0" * 32) == tmp_path / ("0" * 32)


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--port", "70000"], ["--queue", "nan"],
                                  ["--max-upload-mb", "0"], ["--preload", "ict:/somewhere"], ["--preload", "nope"]])
def test_serve_options_out_of_range_are_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["serve", *argv])
    assert exc.value.code == 2 and f"argument {argv[0]}" in capsys.readouterr().err


def test_serve_defaults():
    args = build_parser().parse_args(["serve", "--preload", "builtin", "--preload", "makehuman:full"])
    assert (args.host, args.port, args.workers, args.queue) == ("127.0.0.1", 8000, 1, 8)
    assert args.max_upload_mb == 20 and args.preload == ["builtin", "makehuman:full"]
