"""The jobs of ``toonface serve``: a bounded queue, worker processes, and their state on disk.

On disk (``--data DIR``), one folder a job, named by its id (32 hex digits, uuid4, made here;
:func:`job_dir` refuses anything else, so no request can name a path outside DIR)::

    DIR/<id>/job.json        status, progress, stage, error, options, times (written atomically)
    DIR/<id>/input.<ext>     the upload as received
    DIR/<id>/result/         avatar.glb, avatar.obj (+ .mtl, textures), preview.png, report.json;
                             written by the worker into a temporary sibling and renamed into
                             place, so it is complete or absent

The server process is the only writer of job.json: the workers report progress as events on
their stdout (worker.py) and the manager applies them.  The manager's memory is the live state;
job.json is what a restart reads back.

A restart (clean or after a crash) loses nothing that was accepted: jobs found ``queued`` wait
again in the order they came; a job found ``running`` was cut off by the restart and is queued
again, unless it had already been started :data:`~toonface.apps.serve.settings.MAX_ATTEMPTS`
times (it may be what brought the server down): then it is marked failed, "server restarted".
No job is ever reported running unless a worker of this server runs it.

Workers are child processes (``python -m toonface.apps.serve.worker``), each loading the models
once; each runs one job at a time.  A worker that dies fails the job it held (error_code 500)
and is replaced; a job past ``job_timeout_s`` is stopped the same way; deleting a running job
stops its worker.  Worker processes end when the server's pipe to them closes, so even a killed
server leaves none behind.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
import uuid
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

from toonface.apps.serve.settings import MAX_ATTEMPTS, ServeSettings
from toonface.io.files import atomic_write_bytes, remove_stale_temporaries

ID_RE = re.compile(r"[0-9a-f]{32}")
#: names of result files that may be served (the listing of result/ decides which exist)
FILE_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]{0,62}\.(?:glb|obj|mtl|png|json)")
STATUSES = ("queued", "running", "done", "failed")
INCOMING = ".incoming"       # uploads being received, before they become a job
RESPAWN_LIMIT = 3            # workers that die before they are ready, in a row, before giving up
STOP_WAIT_S = 5.0


class QueueFull(Exception):
    """As many jobs wait as the queue holds."""


class UnknownJob(KeyError):
    """No job has this id (or it is not an id at all)."""


def job_dir(data_dir: Path, job_id: str) -> Path:
    """``data_dir/job_id`` for a well-formed id; :class:`UnknownJob` otherwise."""
    if not isinstance(job_id, str) or not ID_RE.fullmatch(job_id):
        raise UnknownJob(job_id)
    return Path(data_dir) / job_id


def new_id() -> str:
    return uuid.uuid4().hex


@dataclass
class Job:
    id: str
    status: str
    created: float
    options: dict
    input: dict                      # name (the upload's), file (in the job folder), bytes, format, size
    progress: float = 0.0
    stage: str = "queued"
    error: str | None = None
    error_code: int | None = None
    started: float | None = None
    finished: float | None = None
    attempts: int = 0
    warnings: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    files: list = field(default_factory=list)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "Job":
        known = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        job = cls(**known)
        if job.status not in STATUSES or not ID_RE.fullmatch(job.id):
            raise ValueError(f"bad job record {job.id!r} / {job.status!r}")
        return job


class JobStore:
    """The job folders under ``root``."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def prepare(self) -> None:
        """Create the folder; empty the uploads that were being received when the server stopped."""
        self.root.mkdir(parents=True, exist_ok=True)
        incoming = self.root / INCOMING
        shutil.rmtree(incoming, ignore_errors=True)
        incoming.mkdir()

    def incoming(self) -> Path:
        return self.root / INCOMING

    def dir(self, job_id: str) -> Path:
        return job_dir(self.root, job_id)

    def result_dir(self, job_id: str) -> Path:
        return self.dir(job_id) / "result"

    def result_files(self, job_id: str) -> list[str]:
        folder = self.result_dir(job_id)
        try:
            return sorted(p.name for p in folder.iterdir() if p.is_file() and FILE_RE.fullmatch(p.name))
        except OSError:
            return []

    def save(self, job: Job) -> None:
        atomic_write_bytes(self.dir(job.id) / "job.json", json.dumps(job.to_json(), indent=1).encode())

    def remove(self, job_id: str) -> None:
        shutil.rmtree(self.dir(job_id), ignore_errors=True)

    def load_all(self) -> list[Job]:
        """Every job on disk, oldest first.  A folder with an id's name and no readable job.json
        is an upload the server did not finish accepting (it never answered 202): removed."""
        jobs = []
        for entry in sorted(os.scandir(self.root), key=lambda e: e.name):
            if not entry.is_dir() or not ID_RE.fullmatch(entry.name):
                continue
            try:
                job = Job.from_json(json.loads((Path(entry.path) / "job.json").read_text()))
                if job.id != entry.name:
                    raise ValueError("id does not match the folder")
            except (OSError, ValueError, TypeError) as exc:
                print(f"toonface serve: removing {entry.path}: no usable job.json ({exc})", file=sys.stderr)
                shutil.rmtree(entry.path, ignore_errors=True)
                continue
            remove_stale_temporaries(Path(entry.path) / "result")
            remove_stale_temporaries(Path(entry.path) / "job.json")
            jobs.append(job)
        jobs.sort(key=lambda j: j.created)
        return jobs


class WorkerProcess:
    """One child process and what it holds."""

    def __init__(self, index: int, proc: subprocess.Popen):
        self.index = index
        self.proc = proc
        self.ready = False
        self.job_id: str | None = None
        self.warmup_error: str | None = None
        self.stopping = False


def worker_command(preload: tuple[str, ...] | None = None) -> list[str]:
    """The worker's command line; ``preload``: the template specs it loads before it is ready."""
    return [sys.executable, "-m", "toonface.apps.serve.worker", *(f"--preload={p}" for p in preload or ())]


class JobManager:
    """The queue and the workers.  Thread-safe: the HTTP handlers call :meth:`submit`,
    :meth:`view`, :meth:`delete` from a thread pool; one reader thread per worker applies its
    events; a monitor thread enforces the job timeout."""

    def __init__(self, settings: ServeSettings, store: JobStore | None = None, command: list[str] | None = None):
        self.settings = settings
        self.command = command or worker_command(settings.preload)   # or a program speaking worker.py's protocol
        self.store = store or JobStore(settings.data_dir)
        self.lock = threading.RLock()
        self.jobs: dict[str, Job] = {}
        self.waiting: deque[str] = deque()
        self.workers: list[WorkerProcess | None] = [None] * settings.workers
        self.early_deaths = [0] * settings.workers
        self.stopping = False
        self.started_at = time.time()
        self._monitor: threading.Thread | None = None
        self.recovered = {"requeued": 0, "failed": 0}

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        self.store.prepare()
        self._recover()
        for i in range(self.settings.workers):
            self._spawn(i)
        self._monitor = threading.Thread(target=self._watch, daemon=True, name="toonface-serve-monitor")
        self._monitor.start()

    def _recover(self) -> None:
        for job in self.store.load_all():
            if job.status == "running" and job.attempts >= MAX_ATTEMPTS:
                self._fail(job, f"server restarted while this job ran ({job.attempts} times); not started again", 500)
                self.recovered["failed"] += 1
            elif job.status in ("queued", "running"):
                if not (self.store.dir(job.id) / job.input.get("file", "")).is_file() or not job.input.get("file"):
                    self._fail(job, "server restarted and the upload is missing", 500)
                    self.recovered["failed"] += 1
                else:
                    if job.status == "running":
                        job.stage = "queued (server restarted)"
                        self.recovered["requeued"] += 1
                    job.status, job.progress, job.started = "queued", 0.0, None
                    self.store.save(job)
                    self.waiting.append(job.id)
            elif job.status == "done" and "avatar.glb" not in self.store.result_files(job.id):
                self._fail(job, "result files missing after a restart", 500)
            self.jobs[job.id] = job

    def stop(self) -> None:
        """Stop the workers; a job they were running goes back to the queue (not counted as an
        attempt), so the next start does it again."""
        with self.lock:
            self.stopping = True
            workers = [w for w in self.workers if w is not None]
            for w in workers:
                w.stopping = True
                if w.job_id and w.job_id in self.jobs:
                    job = self.jobs[w.job_id]
                    job.status, job.stage, job.progress, job.started = "queued", "queued (server stopped)", 0.0, None
                    job.attempts = max(job.attempts - 1, 0)
                    self.store.save(job)
                w.job_id = None
        for w in workers:
            self._end_process(w.proc)

    @staticmethod
    def _end_process(proc: subprocess.Popen) -> None:
        try:
            proc.stdin.close()          # the worker exits when its stdin ends ...
        except OSError:
            pass
        try:
            proc.wait(timeout=0.5)
        except subprocess.TimeoutExpired:
            proc.terminate()            # ... or, mid-job, on SIGTERM
            try:
                proc.wait(timeout=STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def _spawn(self, index: int) -> None:
        env = dict(os.environ, GLOG_minloglevel=os.environ.get("GLOG_minloglevel", "2"), PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                text=True, bufsize=1)
        w = WorkerProcess(index, proc)
        self.workers[index] = w
        threading.Thread(target=self._read_events, args=(w,), daemon=True,
                         name=f"toonface-serve-worker-{index}").start()

    # ------------------------------------------------------------------ requests
    def is_full(self) -> bool:
        with self.lock:
            return len(self.waiting) >= self.settings.queue

    def submit(self, upload: Path, input_info: dict, options: dict) -> Job:
        """Make a job of the upload (a file in the incoming folder, moved into the job's folder).
        :class:`QueueFull` when the queue is full (the upload is removed)."""
        with self.lock:
            if len(self.waiting) >= self.settings.queue or self.stopping:
                upload.unlink(missing_ok=True)
                raise QueueFull()
            job_id = new_id()
            folder = self.store.dir(job_id)
            folder.mkdir()
            name = "input" + (f".{input_info['format'].lower()}" if input_info.get("format") else "")
            os.replace(upload, folder / name)
            job = Job(id=job_id, status="queued", created=time.time(), options=dict(options),
                      input=dict(input_info, file=name))
            self.store.save(job)
            self.jobs[job_id] = job
            self.waiting.append(job_id)
            self._dispatch()
            return job

    def view(self, job_id: str) -> dict:
        """The job's public state (the status document); :class:`UnknownJob` when none."""
        with self.lock:
            job = self._job(job_id)
            out = {"id": job.id, "status": job.status, "progress": round(job.progress, 4), "stage": job.stage,
                   "error": job.error, "error_code": job.error_code, "files": list(job.files),
                   "created": job.created, "started": job.started, "finished": job.finished,
                   "attempts": job.attempts, "options": dict(job.options),
                   "input": {k: v for k, v in job.input.items() if k != "file"},
                   "warnings": list(job.warnings), "timings_s": dict(job.timings_s)}
            if job.status == "queued":
                out["queue_position"] = self.waiting.index(job.id) if job.id in self.waiting else None
            return out

    def job(self, job_id: str) -> Job:
        with self.lock:
            return self._job(job_id)

    def _job(self, job_id: str) -> Job:
        job_dir(self.store.root, job_id)          # refuses what is not an id
        job = self.jobs.get(job_id)
        if job is None:
            raise UnknownJob(job_id)
        return job

    def delete(self, job_id: str) -> None:
        """Forget the job and remove its folder; a running job's worker is stopped first."""
        with self.lock:
            self._job(job_id)                       # UnknownJob (404) for an id it does not hold
            del self.jobs[job_id]
            if job_id in self.waiting:
                self.waiting.remove(job_id)
            holder = next((w for w in self.workers if w is not None and w.job_id == job_id), None)
            if holder is not None:
                holder.job_id = None
                holder.stopping = True      # replaced when its reader sees it end
        if holder is not None:
            holder.proc.kill()
            holder.proc.wait()
        self.store.remove(job_id)

    def health(self) -> dict:
        with self.lock:
            live = [w for w in self.workers if w is not None]
            ready = sum(1 for w in live if w.ready)
            problems = sorted({w.warmup_error for w in live if w.warmup_error})
            gave_up = sum(1 for i, w in enumerate(self.workers) if w is None and self.early_deaths[i] >= RESPAWN_LIMIT)
            # ok: a worker takes jobs (a template it could not preload is listed in problems and
            # fails only the jobs that ask for it); degraded: no worker could be started at all
            status = "ok" if ready else ("degraded" if gave_up == len(self.workers) else "starting")
            counts = {s: 0 for s in STATUSES}
            for j in self.jobs.values():
                counts[j.status] += 1
            return {"status": status, "workers": self.settings.workers, "workers_ready": ready,
                    "workers_busy": sum(1 for w in live if w.job_id), "queue_limit": self.settings.queue,
                    "jobs": counts, "problems": problems, "recovered": dict(self.recovered),
                    "uptime_s": round(time.time() - self.started_at, 1),
                    "worker_pids": [w.proc.pid for w in live]}

    # ------------------------------------------------------------------ workers
    def _dispatch(self) -> None:
        """Hand waiting jobs to idle ready workers (call with the lock held)."""
        for w in self.workers:
            if not self.waiting:
                return
            if w is None or not w.ready or w.job_id is not None or w.stopping:
                continue
            job = self.jobs[self.waiting.popleft()]
            task = {"id": job.id, "input": str(self.store.dir(job.id) / job.input["file"]),
                    "name": job.input.get("name") or "upload", "outdir": str(self.store.result_dir(job.id)),
                    "options": job.options, "max_side": self.settings.max_side}
            try:
                w.proc.stdin.write(json.dumps(task) + "\n")
                w.proc.stdin.flush()
            except (OSError, ValueError):     # it died: its reader replaces it
                self.waiting.appendleft(job.id)
                w.ready = False
                continue
            w.job_id = job.id
            job.status, job.stage, job.progress = "running", "starting", 0.0
            job.started, job.attempts = time.time(), job.attempts + 1
            self.store.save(job)

    def _read_events(self, w: WorkerProcess) -> None:
        for line in w.proc.stdout:
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict):
                with self.lock:
                    self._on_event(w, event)
        code = w.proc.wait()
        with self.lock:
            self._on_exit(w, code)

    def _on_event(self, w: WorkerProcess, ev: dict) -> None:
        kind = ev.get("event")
        if kind == "ready":
            w.ready, w.warmup_error = True, ev.get("warmup_error")
            self.early_deaths[w.index] = 0
            self._dispatch()
            return
        job = self.jobs.get(ev.get("id"))
        if job is None or w.job_id != job.id or job.status != "running":
            return                      # a job deleted (or timed out) meanwhile
        if kind == "progress":
            job.stage, job.progress = str(ev.get("stage")), float(ev.get("progress", job.progress))
            self.store.save(job)
        elif kind in ("done", "failed"):
            w.job_id = None
            job.finished = time.time()
            job.warnings = list(ev.get("warnings", []))
            job.timings_s = dict(ev.get("timings_s", {}))
            if kind == "done":
                job.status, job.stage, job.progress = "done", "done", 1.0
                job.files = self.store.result_files(job.id)
                self.store.save(job)
            else:
                self._fail(job, str(ev.get("error")), int(ev.get("code", 500)))
            self._dispatch()

    def _on_exit(self, w: WorkerProcess, code: int) -> None:
        if self.workers[w.index] is w:
            self.workers[w.index] = None
        if w.job_id and w.job_id in self.jobs:
            self._fail(self.jobs[w.job_id], f"the worker process stopped unexpectedly (exit code {code})", 500)
        w.job_id = None
        if self.stopping:
            return
        if not w.ready and not w.stopping:
            self.early_deaths[w.index] += 1
            print(f"toonface serve: worker {w.index} exited with code {code} before it was ready", file=sys.stderr)
        if self.early_deaths[w.index] < RESPAWN_LIMIT:
            self._spawn(w.index)
        self._dispatch()

    def _fail(self, job: Job, message: str, code: int) -> None:
        job.status, job.stage, job.error, job.error_code = "failed", "failed", message, code
        job.finished = job.finished or time.time()
        self.store.save(job)

    def _watch(self) -> None:
        """Stop jobs that run past the timeout (their worker is replaced)."""
        while not self.stopping:
            time.sleep(0.5)
            late = []
            with self.lock:
                now = time.time()
                for w in self.workers:
                    if w is None or not w.job_id:
                        continue
                    job = self.jobs.get(w.job_id)
                    if job and job.started and now - job.started > self.settings.job_timeout_s:
                        self._fail(job, f"stopped after {self.settings.job_timeout_s:g} s (the server's job timeout)", 500)
                        w.job_id, w.stopping = None, True
                        late.append(w)
            for w in late:
                w.proc.kill()
