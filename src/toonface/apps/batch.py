"""``toonface batch``: many portraits in, one avatar folder each, resumable, on this machine's
cores (the local engine) or on a Ray cluster (``--engine ray``).

The driver (this module) lists the items, decides from OUT_DIR/manifest.jsonl what is left to
do, hands the rest to an engine (``batch_workers``: worker processes or Ray actors that load the
models once each) and appends one manifest line per finished attempt.

* An item is an image file; its output is ``OUT_DIR/<its path relative to INPUT, without the
  extension>/`` holding what ``make`` writes, written atomically (``Avatar.save``: a temporary
  sibling folder renamed into place).
* Its *key* is the sha256 of the input's bytes and of the options (``Options`` fields and
  ``preview``): a manifest ``done`` line with the same key, and the folder still there, means
  done; changed bytes or options mean redo.  A folder whose report.json carries the key
  (``batch.key``: the driver died between the rename and its manifest line) is recorded as
  done without redoing it.
* An item is tried at most ``1 + retries`` times over all runs.  Within a run only a crash
  (a worker that died, an unexpected exception) is retried at once; a ToonfaceError (not an
  image, no face) is the input's own and waits for the next run.
* Manifest lines are appended and fsynced one by one by the driver alone; a lock file keeps
  a second driver off the same OUT_DIR; temporaries that a killed run left are removed first.
* Exit code: 0 when every item is done, 11 (``BatchFailedError``) when any item is failed at
  the end (this run's or an earlier run's with no retries left), 130 / 143 when interrupted.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import statistics
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Sequence

from PIL import Image

try:
    import fcntl
except ImportError:   # not POSIX: no OUT_DIR lock
    fcntl = None

from toonface.apps.batch_workers import import_ray, run_local, run_ray
from toonface.apps.make_options import add_make_options, check_make_options, options_from_args
from toonface.apps.progress import Progress
from toonface.apps.validate import check_input_file, check_output, integer
from toonface.errors import BatchFailedError, InputNotFoundError, OutputError, exit_codes_text
from toonface.io.files import TEMP_NAME_CHARS, remove_stale_temporaries
from toonface.pipeline import Options
from toonface.version import __version__

MANIFEST = "manifest.jsonl"
LOCK = ".toonface-batch.lock"
DEFAULT_RETRIES = 1
RETRIES_RANGE = (0, 100)
WORKERS_RANGE = (1, 1024)
ENGINES = ("local", "ray")
EventFn = Callable[[dict], None]


def image_extensions() -> frozenset[str]:
    """The file name endings Pillow can open (``.jpg``, ``.png``, ``.webp``, ``.tif``, ...)."""
    Image.init()
    return frozenset(ext.lower() for ext, fmt in Image.registered_extensions().items() if fmt in Image.OPEN)


# --------------------------------------------------------------------------- items
@dataclass(frozen=True)
class Item:
    """One input: ``path`` to read, ``name`` its output folder relative to OUT_DIR (posix)."""

    path: Path
    name: str


def _strip_ext(rel: Path) -> str:
    return rel.with_suffix("").as_posix() if rel.suffix else rel.as_posix()


def folder_items(folder: Path, out_dir: Path) -> list[Item]:
    """Image files under ``folder`` (recursive; hidden files and folders and OUT_DIR skipped)."""
    exts = image_extensions()
    out = out_dir.resolve()
    items = []
    for root, dirs, files in os.walk(folder):
        rootp = Path(root)
        dirs[:] = sorted(d for d in dirs if not d.startswith(".") and (rootp / d).resolve() != out)
        for f in sorted(files):
            if f.startswith(".") or os.path.splitext(f)[1].lower() not in exts:
                continue
            p = rootp / f
            items.append(Item(p, _strip_ext(p.relative_to(folder))))
    return items


def list_items(list_file: Path) -> list[Item]:
    """The paths in a text file, one a line (blank lines and ``#`` comments skipped; relative
    paths are relative to the file's folder).  The output name is the path relative to that
    folder, or an absolute path without its root (``/data/a/b.jpg`` -> ``data/a/b``)."""
    base = list_file.parent
    try:
        text = list_file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputNotFoundError(f"{list_file}: cannot be read as a text file of image paths ({exc})") from None
    items, seen = [], set()
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        p = Path(line).expanduser()
        p = p if p.is_absolute() else base / p
        key = os.path.normpath(p.absolute())
        if key in seen:
            continue
        seen.add(key)
        norm = Path(key)
        try:
            rel = norm.relative_to(Path(os.path.normpath(base.absolute())))
        except ValueError:
            rel = Path(*norm.parts[1:])
        items.append(Item(p, _strip_ext(rel)))
    return items


def collect_items(inputs, out_dir: Path) -> list[Item]:
    """Items from a folder, a text file of paths, or (Python API) a sequence of paths (named
    by their file name).  Two inputs that would share an output folder are an OutputError."""
    if isinstance(inputs, (str, os.PathLike)):
        src = Path(inputs)
        if src.is_dir():
            items = folder_items(src, out_dir)
        else:
            check_input_file(src, "folder or list of images")
            items = list_items(src)
    else:
        items = [Item(Path(p), _strip_ext(Path(Path(p).name))) for p in inputs]
    by_name: dict[str, Item] = {}
    for it in items:
        other = by_name.setdefault(it.name, it)
        if other is not it:
            raise OutputError(f"{out_dir / it.name}: both {other.path} and {it.path} would be written there "
                              "(rename one of them)")
    if not items:
        raise InputNotFoundError(f"{inputs}: holds no image files")
    return items


# --------------------------------------------------------------------------- manifest
class Manifest:
    """OUT_DIR/manifest.jsonl: read once at the start, then appended a line at a time (each
    flushed and fsynced, so a crash loses at most the line being written; a torn last line is
    ended first and skipped when read)."""

    def __init__(self, path: Path):
        self.path = path
        self.lines: list[dict] = []
        self._by_key: dict[tuple, list[dict]] = {}   # (item, key) -> its lines, oldest first
        self.unreadable = 0
        if path.exists():
            with open(path, "rb") as f:
                for raw in f:
                    try:
                        rec = json.loads(raw)
                    except ValueError:
                        self.unreadable += 1
                        continue
                    if isinstance(rec, dict):
                        self._add(rec)
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
            size = os.fstat(self._fd).st_size
            if size:
                with open(path, "rb") as f:
                    f.seek(size - 1)
                    if f.read(1) != b"\n":
                        os.write(self._fd, b"\n")
        except OSError as exc:
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None

    def _add(self, rec: dict) -> None:
        self.lines.append(rec)
        self._by_key.setdefault((rec.get("item"), rec.get("key")), []).append(rec)

    def history(self, name: str, key: str) -> tuple[bool, int, dict | None]:
        """(whether a ``done`` line with this key exists, how many ``failed`` ones, the last
        of those)."""
        recs = self._by_key.get((name, key), [])
        failed = [r for r in recs if r.get("status") == "failed"]
        return any(r.get("status") == "done" for r in recs), len(failed), failed[-1] if failed else None

    def append(self, rec: dict) -> None:
        data = (json.dumps(rec, separators=(",", ":"), default=str) + "\n").encode()
        try:
            os.write(self._fd, data)
            os.fsync(self._fd)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        self._add(rec)

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError:
            pass


class OutDirLock:
    """An exclusive lock on OUT_DIR (``flock`` on a hidden file; the kernel drops it when the
    driver dies), so two drivers never make the same items."""

    def __init__(self, out_dir: Path):
        self.path = out_dir / LOCK
        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise OutputError(f"{out_dir}: cannot write ({exc.strerror or exc})") from None
        if fcntl is None:
            return
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(self.fd, 64, 0).decode(errors="replace").strip()
            os.close(self.fd)
            raise OutputError(f"{out_dir}: another toonface batch is writing there ({holder or 'pid unknown'})") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"pid {os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def settings_of(options: Options, preview: bool) -> dict:
    """The options an item's output depends on, as the manifest records them."""
    return {**dataclasses.asdict(options), "preview": bool(preview)}


def settings_sha256(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def _report_key(folder: Path) -> str | None:
    try:
        report = json.loads((folder / "report.json").read_text())
        return report.get("batch", {}).get("key")
    except (OSError, ValueError, AttributeError):
        return None


def _remove_stale(out_dir: Path, items: Sequence[Item]) -> int:
    """Remove what killed runs left beside the item folders (``.NAME.tmp-<pid>-*`` of dead
    processes), scanning each folder once and asking io.files only about names it saw."""
    by_parent: dict[Path, list[Path]] = {}
    for it in items:
        out = out_dir / it.name
        by_parent.setdefault(out.parent, []).append(out)
    removed = 0
    for parent, outs in by_parent.items():
        try:
            hidden = [e.name for e in os.scandir(parent) if e.name.startswith(".")]
        except OSError:
            continue
        if not hidden:
            continue
        for out in outs:
            stem = f".{out.name[:TEMP_NAME_CHARS]}."     # how io.files names a temporary of ``out``
            if any(h.startswith(stem) for h in hidden):
                removed += len(remove_stale_temporaries(out))
    return removed


# --------------------------------------------------------------------------- summary
@dataclass
class BatchSummary:
    """What a batch run did.  ``items``: each item's last manifest record (this run's, or the
    earlier one that made it skip); the counts are of items."""

    out_dir: Path
    engine: str
    workers: int
    seconds: float
    items: list[dict] = field(default_factory=list)
    made: int = 0               # done in this run
    failed: int = 0             # failed in this run (after its retries)
    done_earlier: int = 0       # skipped: done by an earlier run (or found complete on disk)
    failed_earlier: int = 0     # skipped: failed in earlier runs, no retries left
    retried: int = 0            # attempts run again in this run
    workers_started: int = 0
    stale_removed: int = 0

    @property
    def manifest(self) -> Path:
        return self.out_dir / MANIFEST

    @property
    def total(self) -> int:
        return len(self.items)

    @property
    def ok(self) -> bool:
        return self.failed == 0 and self.failed_earlier == 0

    @property
    def exit_code(self) -> int:
        return 0 if self.ok else BatchFailedError.exit_code

    @property
    def nothing_to_do(self) -> bool:
        return self.made == 0 and self.failed == 0

    def per_minute(self) -> float:
        return 60.0 * self.made / self.seconds if self.made and self.seconds > 0 else 0.0

    def table(self) -> str:
        """The summary printed at the end of ``toonface batch``."""
        rows = [("done", self.made, "made in this run"),
                ("failed", self.failed, "in this run, after retries"),
                ("skipped", self.done_earlier + self.failed_earlier,
                 f"{self.done_earlier} done earlier, {self.failed_earlier} failed earlier with no retries left")]
        lines = []
        if self.nothing_to_do:
            lines.append(f"nothing to do: all {self.total} items are in {self.manifest} "
                         f"({self.done_earlier} done, {self.failed_earlier} failed with no retries left)")
        else:
            rate = f": {self.per_minute():.1f} portraits/min" if self.made else ""
            lines.append(f"{self.total} items in {self.seconds:.1f}s on {self.workers_started} {self.engine} "
                         f"worker(s){rate}")
        lines.append(f"  {'status':<8} {'items':>6}")
        lines += [f"  {s:<8} {n:>6}  {note}" for s, n, note in rows]
        timed = [r["seconds"] for r in self.items if r.get("status") == "done" and r.get("run_made")]
        if timed:
            stages = [k for k in timed[0] if k != "total"] + ["total"]
            med = {k: statistics.median(t.get(k, 0.0) for t in timed) for k in stages}
            lines.append("  median s/item: " + "  ".join(f"{k} {v:.2f}" for k, v in med.items()))
        bad = [r for r in self.items if r.get("status") == "failed"
               or (r.get("status") == "skipped" and r.get("final") == "failed")]
        if bad:
            lines.append("failed:")
            for r in bad:
                err = r.get("error") or {}
                lines.append(f"  {r['item']}: {err.get('class', '?')}: {err.get('message', '')}")
        lines.append(f"manifest: {self.manifest}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- the driver
def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def batch(inputs, out_dir=None, *, options: Options | None = None, preview: bool = True,
          workers: int | None = None, engine: str = "local", ray_address: str | None = None,
          retries: int = DEFAULT_RETRIES, progress: Progress | None = None,
          on_event: EventFn | None = None, **option_fields) -> BatchSummary:
    """Make an avatar for every image in ``inputs``; returns a :class:`BatchSummary`.

    inputs : a folder (its image files, recursively), a text file of image paths (one a line),
        or a sequence of paths.
    out_dir : the output folder (default: ``<inputs>-avatars`` beside a folder or list file).
        Each item goes to ``out_dir/<relative path without extension>/``; ``manifest.jsonl``
        records every attempt.
    options / option_fields : :class:`Options` for every item (``max_side=512``, ``rig=False``).
    preview : write preview.png (``make --no-preview`` is False).
    workers : worker processes or Ray actors (default: this machine's cores, or the Ray
        cluster's CPUs when joining one).
    engine : ``"local"`` (processes on this machine) or ``"ray"``.
    ray_address : join this Ray cluster (None: a private local Ray on 127.0.0.1).
    retries : how many times a failed item is tried again, over all runs.
    on_event : called in the driver with ``{"event": "start", "item", "attempt", "worker",
        "pid"}`` when an item is handed to a worker and ``{"event": "finish", **record}`` with
        each manifest record.

    A rerun with the same inputs and options skips what is done.  Raises the usual
    ToonfaceErrors for unusable inputs or outputs (before any work) and ``Interrupted`` /
    ``KeyboardInterrupt`` when stopped (the items in flight are lost, nothing partial is left).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or not RETRIES_RANGE[0] <= retries <= RETRIES_RANGE[1]:
        raise ValueError(f"retries must be a whole number {RETRIES_RANGE[0]}..{RETRIES_RANGE[1]}, got {retries!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    if engine == "ray":
        import_ray()
    opt = options or Options(**option_fields)
    if out_dir is None:
        if not isinstance(inputs, (str, os.PathLike)):
            raise ValueError("out_dir is needed when inputs is a list of paths")
        src = Path(inputs)
        out_dir = src.parent / f"{src.stem if src.is_file() else src.name}-avatars"
    out_dir = Path(out_dir)
    t_start = time.perf_counter()
    items = collect_items(inputs, out_dir)
    check_output(out_dir, "dir")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out_dir}: cannot create the output directory ({exc.strerror or exc})") from None
    lock = OutDirLock(out_dir)
    try:
        manifest = Manifest(out_dir / MANIFEST)
        try:
            return _run(items, out_dir, manifest, opt, preview, workers, engine, ray_address, retries,
                        progress or Progress(False), on_event, t_start)
        finally:
            manifest.close()
    finally:
        lock.release()


def _run(items, out_dir: Path, manifest: Manifest, opt: Options, preview: bool, workers, engine: str,
         ray_address, retries: int, progress: Progress, on_event, t_start: float) -> BatchSummary:
    settings = settings_of(opt, preview)
    opt_sha = settings_sha256(settings)
    run_id = f"{datetime.now(timezone.utc):%Y%m%dT%H%M%S}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    n_workers = workers or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    summary = BatchSummary(out_dir, engine, 0, 0.0)
    summary.stale_removed = _remove_stale(out_dir, items)
    final: dict[str, dict] = {}
    base = {"toonface_version": __version__, "options": settings, "options_sha256": opt_sha}

    def record(name: str, **fields) -> dict:
        rec = {"item": name, **fields, **base, "run": run_id, "time": _now()}
        manifest.append(rec)
        final[name] = rec
        if on_event:
            on_event({"event": "finish", **rec})
        return rec

    tasks = []
    for it in items:
        common = {"input": str(it.path), "output": it.name}
        try:
            check_input_file(it.path, "image")
            in_sha = file_sha256(it.path)
        except (InputNotFoundError, OSError) as exc:
            err = {"class": type(exc).__name__, "message": str(exc), "exit_code": getattr(exc, "exit_code", 3)}
            record(it.name, **common, status="failed", attempt=1, key=None, error=err,
                   seconds={}, worker="driver")
            summary.failed += 1
            continue
        key = hashlib.sha256(f"{in_sha}:{opt_sha}".encode()).hexdigest()
        common.update(key=key, input_sha256=in_sha)
        done, failed, last = manifest.history(it.name, key)
        folder = out_dir / it.name
        if done and (folder / "report.json").is_file():
            record(it.name, **common, status="skipped", final="done", reason="done earlier (same input and options)",
                   error=None, seconds={}, worker="driver")
            summary.done_earlier += 1
        elif _report_key(folder) == key:
            record(it.name, **common, status="done", recovered=True, attempt=failed + 1, error=None,
                   seconds=_report_seconds(folder), worker="driver",
                   reason="found complete on disk (an earlier run stopped before recording it)")
            summary.done_earlier += 1
        elif failed >= 1 + retries:
            record(it.name, **common, status="skipped", final="failed", attempts=failed, error=last.get("error"),
                   reason=f"failed {failed} time(s) earlier, no retries left (--retries {retries})",
                   seconds={}, worker="driver")
            summary.failed_earlier += 1
        else:
            tasks.append({"id": len(tasks), "item": it.name, "input": str(it.path), "output": str(folder),
                          "key": key, "input_sha256": in_sha, "attempt": failed + 1, "earlier": failed})

    todo = len(tasks)
    finished = 0
    t_work = None   # the first hand-out: the rate and ETA leave the workers' start-up out

    def on_start(task: dict, worker: str, pid: int) -> None:
        nonlocal t_work
        t_work = t_work or time.perf_counter()
        if on_event:
            on_event({"event": "start", "item": task["item"], "attempt": task["attempt"], "worker": worker, "pid": pid})

    def on_result(task: dict, result: dict) -> dict | None:
        nonlocal finished
        rec = record(task["item"], input=task["input"], output=task["item"], key=task["key"],
                     input_sha256=task["input_sha256"], status=result["status"], attempt=task["attempt"],
                     error=result.get("error"), seconds=result.get("seconds", {}),
                     warnings=result.get("warnings", []), worker=result.get("worker"))
        if (result.get("error") or {}).get("class") == "WorkerDied":
            summary.stale_removed += len(remove_stale_temporaries(task["output"]))   # its half-written folder
        if result["status"] == "failed" and result.get("transient") and task["attempt"] < 1 + retries:
            summary.retried += 1
            progress.note(f"retrying {task['item']} ({rec['error']['class']}: {rec['error']['message']})")
            return {**task, "attempt": task["attempt"] + 1}
        rec["run_made"] = result["status"] == "done"
        finished += 1
        if result["status"] == "done":
            summary.made += 1
        else:
            summary.failed += 1
            progress.note(f"failed {task['item']}: {rec['error']['class']}: {rec['error']['message']}")
        elapsed = time.perf_counter() - (t_work or t_start)
        progress.count("batch", finished, todo, finished / elapsed if elapsed > 0 else 0.0, unit="img/s")
        return None

    if tasks:
        progress.note(f"batch: {todo} to make, {len(items) - todo} skipped; starting {min(n_workers, todo)} "
                      f"{engine} worker(s)")
        if engine == "local":
            summary.workers_started = run_local(tasks, settings, n_workers, on_start, on_result)
        else:
            summary.workers_started = run_ray(tasks, settings, workers, ray_address, on_start, on_result)
        progress.close()
    summary.workers = summary.workers_started
    summary.items = [final[it.name] for it in items if it.name in final]
    summary.seconds = time.perf_counter() - t_start
    return summary


def _report_seconds(folder: Path) -> dict:
    try:
        return json.loads((folder / "report.json").read_text()).get("timings_s", {})
    except (OSError, ValueError, AttributeError):
        return {}


# --------------------------------------------------------------------------- the command
EPILOG_BATCH = """\
examples:
  toonface batch photos/ -o avatars/                  # every image under photos/, all cores
  toonface batch photos/ -o avatars/ --workers 2 --no-preview --max-side 1024
  toonface batch list.txt -o avatars/                 # a text file of image paths, one a line
  toonface batch photos/ -o avatars/ --engine ray     # Ray actors on a private local Ray
  toonface batch photos/ -o /shared/avatars --engine ray --ray-address ray-head:6379

outputs:
  OUT_DIR/<path under INPUT without extension>/   what 'toonface make' writes, atomically
  OUT_DIR/manifest.jsonl   one JSON line per attempt: item, input, output, status (done,
                           failed, skipped), error class and message, seconds per stage,
                           worker, toonface version, options, key (sha256 of input + options)

rerunning the same command skips what is done, tries what failed again up to --retries times
in all, and never makes an item twice; Ctrl-C or a killed driver or worker loses only the
items in flight, and leaves no partial folder.  Exit 0 when every item is done, 11 when any
item failed (the summary and the manifest say why).
"""


def add_batch_command(subparsers) -> None:
    """Register ``toonface batch`` on the CLI's subparsers."""
    b = subparsers.add_parser(
        "batch", help="a folder or list of portraits -> one avatar folder each, resumable (local cores or Ray)",
        description="Make avatars for many portraits: worker processes (or Ray actors) that load the models "
                    "once each, a manifest that makes reruns skip what is done, atomic outputs.",
        epilog=EPILOG_BATCH + "\n" + exit_codes_text(), formatter_class=argparse.RawDescriptionHelpFormatter)
    b.add_argument("input", metavar="INPUT", help="a folder of images (recursive) or a text file of image paths")
    b.add_argument("-o", "--output", metavar="OUT_DIR", help="output folder (default: INPUT-avatars beside INPUT)")
    b.add_argument("--workers", type=integer(*WORKERS_RANGE), metavar="N",
                   help="worker processes or Ray actors (default: the cores here, or the Ray cluster's CPUs)")
    b.add_argument("--engine", choices=ENGINES, default="local",
                   help="local (default: processes on this machine) or ray (pip install 'toonface[ray]')")
    b.add_argument("--ray-address", metavar="ADDR",
                   help="join this Ray cluster (e.g. ray-head:6379 or auto); default: a private local Ray")
    b.add_argument("--retries", type=integer(*RETRIES_RANGE, "K"), default=DEFAULT_RETRIES, metavar="K",
                   help=f"try a failed item again up to K times over all runs (default {DEFAULT_RETRIES})")
    add_make_options(b)
    b.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    b.add_argument("--progress", action="store_true", help="show progress even when stderr is not a terminal")
    b.set_defaults(func=cmd_batch, _parser=b)


def cmd_batch(args: argparse.Namespace) -> int:
    if args.ray_address and args.engine != "ray":
        args._parser.error("--ray-address needs --engine ray")
    if args.engine == "ray":
        try:
            import_ray()
        except ImportError as exc:
            args._parser.error(f"argument --engine: {exc}")
    check_make_options(args)
    src = Path(args.input)
    if not src.is_dir():
        check_input_file(src, "folder or list of images")
    progress = Progress.for_command(args.quiet, args.progress)
    summary = batch(args.input, args.output, options=options_from_args(args), preview=not args.no_preview,
                    workers=args.workers, engine=args.engine, ray_address=args.ray_address,
                    retries=args.retries, progress=progress)
    if not args.quiet:
        print(summary.table())
    if not summary.ok:
        n = summary.failed + summary.failed_earlier
        raise BatchFailedError(f"{n} of {summary.total} items failed (see {summary.manifest})")
    return 0

