"""`toonface serve`'s HTTP API, with httpx against the real command on loopback (a subprocess
on a free port), one server shared by the module and a second one on the same --data for the
restart.  Jobs use the 512 px sample portrait without a rig: the output's quality is tested
elsewhere; here it is the API, the queue, the limits and the job folders."""
from __future__ import annotations

import hashlib
import io
import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
import uuid
import zipfile
from pathlib import Path

import numpy as np
import pytest

httpx = pytest.importorskip("httpx")
pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

from PIL import Image  # noqa: E402

from toonface.io.samples import sample_portrait  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MAX_UPLOAD_MB = 0.3
MAX_PIXELS = 4_000_000
QUEUE = 2
JOB_WAIT_S = 180


class Server:
    """`python -m toonface serve --port 0 ...` in a subprocess; its URL read from its first line."""

    def __init__(self, data: Path, log: Path):
        self.data, self.log = data, log
        self.start()

    def start(self) -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
        log = self.log
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "toonface", "serve", "--port", "0", "--data", str(self.data), "--workers", "1",
             "--queue", str(QUEUE), "--max-upload-mb", str(MAX_UPLOAD_MB), "--max-pixels", str(MAX_PIXELS),
             "--preload", "builtin", "-q"],
            stdout=subprocess.PIPE, stderr=open(log, "ab"), env=env, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        assert m, f"no URL in {line!r}; log: {log.read_text()[-3000:]}"
        self.url = f"http://127.0.0.1:{m.group(1)}"
        threading.Thread(target=self.proc.stdout.read, daemon=True).start()   # keep the pipe drained
        self.client = httpx.Client(base_url=self.url, timeout=60)
        try:
            self.wait_ready()
        except BaseException:    # a server that never got ready must not outlive the test run
            self.proc.kill()
            self.proc.wait(timeout=30)
            raise

    def wait_ready(self, timeout: float = 120) -> dict:
        """Until /healthz answers with every worker ready."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            assert self.proc.poll() is None, f"server exited: {self.log.read_text()[-3000:]}"
            try:
                r = self.client.get("/healthz")
                if r.status_code == 200 and r.json()["workers_ready"] == r.json()["workers"]:
                    return r.json()
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"server not ready in {timeout} s: {self.log.read_text()[-3000:]}")

    def stop(self, sig=signal.SIGINT, timeout: float = 30) -> int:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout)


def jpeg_bytes(pixels: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def png_bytes(pixels: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture(scope="module")
def portrait() -> bytes:
    return jpeg_bytes(sample_portrait(512).pixels)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("serve-data")


@pytest.fixture(scope="module")
def server(data_dir, tmp_path_factory):
    """One server for the module: the restart test kills it and starts it again in place."""
    s = Server(data_dir, tmp_path_factory.mktemp("serve-log") / "server.log")
    yield s
    if s.proc.poll() is None:
        s.stop()


def upload(s: Server, data: bytes, name: str = "portrait.jpg", **fields) -> httpx.Response:
    fields.setdefault("rig", "false")
    fields.setdefault("template", "builtin")     # the face-only template: quick to build and fit
    return s.client.post("/api/avatars", files={"image": (name, data, "application/octet-stream")}, data=fields)


def wait_for(s: Server, job_id: str, until=("done", "failed"), timeout: float = JOB_WAIT_S) -> tuple[dict, list]:
    """The job's status once it is in ``until``, and every status seen on the way."""
    seen = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r = s.client.get(f"/api/avatars/{job_id}")
        assert r.status_code == 200, r.text
        view = r.json()
        seen.append(view)
        if view["status"] in until:
            return view, seen
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} still {seen[-1]['status']} after {timeout} s")


def test_health_page_docs_and_model_are_local(server):
    h = server.client.get("/healthz").json()
    assert h["status"] == "ok" and h["workers"] == 1 and h["queue_limit"] == QUEUE
    assert server.client.get("/").status_code == 200
    docs = server.client.get("/docs")
    assert docs.status_code == 200
    # every script, style and icon of the API page comes from this server
    refs = re.findall(r'(?:src|href)="([^"]+)"', docs.text)
    assert refs and all(r.startswith("/") for r in refs), refs
    for ref in refs:
        assert server.client.get(ref).status_code == 200, ref
    assert "validatorUrl" in docs.text and "null" in docs.text      # Swagger UI's online validator is off
    spec = server.client.get("/openapi.json").json()
    assert {"/api/avatars", "/api/avatars/{job_id}", "/healthz"} <= set(spec["paths"])
    model = server.client.get("/models/face_landmarker.task")
    assert model.status_code == 200
    assert hashlib.sha256(model.content).hexdigest().startswith("64184e22")


def test_upload_poll_and_fetch_the_avatar(server, portrait, data_dir):
    r = upload(server, portrait)
    assert r.status_code == 202, r.text
    body = r.json()
    assert re.fullmatch(r"[0-9a-f]{32}", body["id"]) and body["status_url"] == f"/api/avatars/{body['id']}"
    view, seen = wait_for(server, body["id"])
    assert view["status"] == "done", view
    progress = [v["progress"] for v in seen]
    assert progress == sorted(progress) and progress[-1] == 1.0
    assert all(0.0 <= p <= 1.0 for p in progress)
    assert view["error"] is None and view["attempts"] == 1
    files = view["files"]
    assert {"avatar.glb", "avatar.obj", "preview.png", "report.json"} <= set(files)
    glb = server.client.get(files["avatar.glb"])
    assert glb.status_code == 200 and glb.headers["content-type"] == "model/gltf-binary"
    magic, version, length = struct.unpack("<4sII", glb.content[:12])
    assert magic == b"glTF" and version == 2 and length == len(glb.content)
    report = server.client.get(files["report.json"]).json()
    assert report["input"]["source"] == "portrait.jpg"          # the upload's name, not a server path
    assert str(data_dir) not in json.dumps(report)
    assert report["rig"]["morph_targets"] == 0                 # rig=false was applied
    assert server.client.get(files["preview.png"]).content[:8] == b"\x89PNG\r\n\x1a\n"
    assert server.client.get(files["avatar.obj"]).text.lstrip().startswith(("#", "mtllib", "o ", "v "))
    with zipfile.ZipFile(io.BytesIO(server.client.get(files["avatar_obj.zip"]).content)) as zf:
        names = set(zf.namelist())
        mtl = zf.read("avatar.mtl").decode()
    assert {"avatar.obj", "avatar.mtl"} <= names and "preview.png" not in names
    assert all(line.split()[1] in names for line in mtl.splitlines() if line.startswith("map_Kd"))
    on_disk = json.loads((data_dir / body["id"] / "job.json").read_text())
    assert on_disk["status"] == "done" and on_disk["id"] == body["id"]
    server.done_id = body["id"]


def test_not_an_image_is_415(server):
    for name, data in [("notes.txt", b"hello, this is text\n" * 20),
                       ("figure.eps", b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 100 100\n" + b" " * 200),
                       ("empty.jpg", b"")]:
        r = upload(server, data, name)
        assert r.status_code == 415, (name, r.status_code, r.text)
        assert "not an image" in r.json()["error"]


def test_over_the_upload_or_pixel_limit_is_413(server, data_dir):
    noise = np.random.default_rng(0).integers(0, 256, (400, 400, 3), dtype=np.uint8)
    big = png_bytes(noise)
    assert len(big) > MAX_UPLOAD_MB * 1e6 + 64 * 1024
    r = upload(server, big, "big.png")                   # Content-Length over the limit: refused unread
    assert r.status_code == 413 and "0.3 MB" in r.json()["error"]

    def chunks():                                        # no Content-Length: counted as it arrives
        head = (b"--b\r\nContent-Disposition: form-data; name=\"image\"; filename=\"big.png\"\r\n"
                b"Content-Type: image/png\r\n\r\n")
        yield head
        for i in range(0, len(big), 65536):
            yield big[i:i + 65536]
        yield b"\r\n--b--\r\n"

    with httpx.Client(base_url=server.url, timeout=60) as c:
        r = c.post("/api/avatars", content=chunks(), headers={"Content-Type": "multipart/form-data; boundary=b"})
    assert r.status_code == 413, r.text
    wide = png_bytes(np.full((1000, 4100, 3), 200, np.uint8))      # 4.1 MP, a small file
    assert len(wide) < MAX_UPLOAD_MB * 1e6
    r = upload(server, wide, "wide.png")
    assert r.status_code == 413 and "pixels" in r.json()["error"]
    assert not any((data_dir / ".incoming").iterdir())              # nothing left of refused uploads


def test_bad_options_are_400(server, portrait):
    for fields, word in [({"style": "onnx:/etc/model.onnx"}, "style"), ({"template": "ict:/home"}, "template"),
                         ({"exaggerate": "2"}, "exaggerate"), ({"exaggerate": "nan"}, "exaggerate"),
                         ({"body": "full"}, "body"), ({"rig": "maybe"}, "rig")]:
        r = upload(server, portrait, **fields)
        assert r.status_code == 400 and word in r.json()["error"], (fields, r.text)
    r = server.client.post("/api/avatars", data={"style": "toon"})
    assert r.status_code == 400 and "image" in r.json()["error"]


def test_a_faceless_image_fails_with_the_pipelines_message(server):
    y, x = np.mgrid[0:256, 0:256]
    blank = np.dstack([x, y, np.full_like(x, 128)]).astype(np.uint8)
    r = upload(server, png_bytes(blank), "blank.png")
    assert r.status_code == 202, r.text
    view, _ = wait_for(server, r.json()["id"])
    assert view["status"] == "failed" and view["error_code"] == 422
    assert view["error"].startswith("blank.png: no face found")
    glb = server.client.get(f"/api/avatars/{r.json()['id']}/avatar.glb")
    assert glb.status_code == 422 and glb.json()["error"] == view["error"]


def test_unknown_ids_and_paths_outside_data_are_404(server, data_dir):
    done = server.done_id
    for path in [f"/api/avatars/{uuid.uuid4().hex}", f"/api/avatars/{done.upper()}", f"/api/avatars/{done}x",
                 "/api/avatars/..", "/api/avatars/..%2F..%2Fetc%2Fpasswd", "/api/avatars/%2e%2e/job.json",
                 f"/api/avatars/{done}/job.json", f"/api/avatars/{done}/input.jpeg",
                 f"/api/avatars/{done}/..%2Fjob.json", f"/api/avatars/{done}/%2e%2e",
                 "/api/avatars/..%2F..%2F/avatar.glb"]:
        r = server.client.get(path)
        assert r.status_code == 404, (path, r.status_code, r.text)
        assert "error" in r.json(), path
    assert server.client.delete(f"/api/avatars/{uuid.uuid4().hex}").status_code == 404
    assert server.client.delete("/api/avatars/..%2F..").status_code in (404, 405)   # no such route
    assert (data_dir / done / "job.json").is_file()


def _fake_running_job(data_dir: Path, portrait: bytes, attempts: int) -> str:
    job_id = uuid.uuid4().hex
    folder = data_dir / job_id
    folder.mkdir()
    (folder / "input.jpeg").write_bytes(portrait)
    (folder / "job.json").write_text(json.dumps({
        "id": job_id, "status": "running", "created": time.time(), "options": {"rig": False},
        "input": {"name": "old.jpg", "file": "input.jpeg", "format": "jpeg"}, "progress": 0.5,
        "stage": "coarse", "started": time.time(), "attempts": attempts}))
    return job_id


def test_jobs_survive_a_killed_server(server, portrait, data_dir):
    r = upload(server, portrait)
    assert r.status_code == 202
    cut = r.json()["id"]
    wait_for(server, cut, until=("running",))
    pids = server.client.get("/healthz").json()["worker_pids"]
    server.stop(signal.SIGKILL)                  # no clean-up at all
    end = time.monotonic() + 20                  # its workers notice and exit
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids), "a worker outlived the killed server"
    exhausted = _fake_running_job(data_dir, portrait, attempts=2)
    ghost = data_dir / uuid.uuid4().hex          # an upload never accepted: no job.json
    ghost.mkdir()

    server.start()                               # the same --data; the rest of the module uses it
    first = server.client.get(f"/api/avatars/{cut}").json()
    assert first["status"] in ("queued", "running", "done")
    assert first["status"] != "running" or first["attempts"] == 2     # never the dead server's run
    failed = server.client.get(f"/api/avatars/{exhausted}").json()
    assert failed["status"] == "failed" and "server restarted" in failed["error"]
    old = server.client.get(f"/api/avatars/{server.done_id}").json()   # done before: still there
    assert old["status"] == "done"
    assert server.client.get(old["files"]["avatar.glb"]).content[:4] == b"glTF"
    view, _ = wait_for(server, cut)
    assert view["status"] == "done" and view["attempts"] == 2, view
    assert not ghost.exists()
    assert server.client.get("/healthz").json()["recovered"] == {"requeued": 1, "failed": 1}


def test_a_full_queue_is_503_and_delete_stops_jobs(server, portrait, data_dir):
    before = server.client.get("/healthz").json()["worker_pids"]
    answers = [upload(server, portrait) for _ in range(QUEUE + 3)]
    codes = [a.status_code for a in answers]
    accepted = [a.json()["id"] for a in answers if a.status_code == 202]
    assert set(codes) == {202, 503} and len(accepted) <= QUEUE + 1, codes
    refused = next(a for a in answers if a.status_code == 503)
    assert "queue is full" in refused.json()["error"] and refused.headers["retry-after"]
    running = wait_for(server, accepted[0], until=("running", "done"))[0]
    assert running["status"] == "running"
    for job_id in accepted:                      # the running one (its worker is stopped) and the queued
        assert server.client.delete(f"/api/avatars/{job_id}").status_code == 200
        assert server.client.get(f"/api/avatars/{job_id}").status_code == 404
        assert not (data_dir / job_id).exists()
    health = server.client.get("/healthz").json()
    assert health["jobs"]["queued"] == health["jobs"]["running"] == 0
    end = time.monotonic() + 20                  # a new worker replaces the stopped one
    while time.monotonic() < end and server.client.get("/healthz").json()["worker_pids"] in ([], before):
        time.sleep(0.05)
    assert server.client.get("/healthz").json()["worker_pids"] not in ([], before)


def test_ctrl_c_stops_the_server_and_its_workers(server):
    pids = server.client.get("/healthz").json()["worker_pids"]
    assert server.stop(signal.SIGINT) in (0, 130)     # 130: the CLI's exit code for SIGINT
    end = time.monotonic() + 10
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                                         # a zombie is gone for our purpose
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False
