"""Writing results so that nothing is left half-written, and the on-disk caches."""
from __future__ import annotations

import os
import re
import shutil
import signal
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from toonface.errors import OutputError

_critical_depth = 0
_deferred_signals: list[int] = []


@contextmanager
def critical_section() -> Iterator[None]:
    """Hold back SIGINT / SIGTERM (as handled by ``toonface.apps.cli``, which asks
    :func:`defer_signal` first) until the block is done, then deliver them."""
    global _critical_depth
    _critical_depth += 1
    try:
        yield
    finally:
        _critical_depth -= 1
        if not _critical_depth and _deferred_signals:
            signum = _deferred_signals.pop(0)
            _deferred_signals.clear()
            signal.raise_signal(signum)


def defer_signal(signum: int) -> bool:
    """For a signal handler: True (and the signal kept for later) inside a critical section."""
    if _critical_depth:
        _deferred_signals.append(signum)
        return True
    return False


def cache_dir() -> Path:
    """``$TOONFACE_CACHE_DIR``, else ``$XDG_CACHE_HOME/toonface``, else ``~/.cache/toonface``."""
    if os.environ.get("TOONFACE_CACHE_DIR"):
        return Path(os.environ["TOONFACE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "toonface"


TEMP_NAME_CHARS = 40    # of the destination's name in a temporary sibling's (names stay < 255 bytes)
STALE_LEGACY_S = 3600   # a temporary without a PID in its name (an older toonface's) is stale after this


def _temp_stem(path: Path) -> str:
    """``.NAME`` cut to :data:`TEMP_NAME_CHARS` characters: every temporary of ``path`` starts so."""
    return f".{path.name[:TEMP_NAME_CHARS]}."


def temporary_sibling(path: str | os.PathLike, suffix: str = ".tmp", create_parent: bool = False) -> Path:
    """A new empty file beside ``path`` (hidden, named after it) to write into before
    :func:`commit_file`; ``create_parent`` makes the folder first.  OutputError names ``path``
    when its folder cannot take it."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        if create_parent:
            parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f"{_temp_stem(path)}{os.getpid()}-", suffix=suffix, dir=parent)
        os.close(fd)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from exc
    return Path(tmp)


def commit_file(tmp: Path, path: str | os.PathLike) -> Path:
    """Give ``tmp`` the user's usual permissions and rename it onto ``path`` in one step."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)
    return Path(path)


def discard_file(tmp: Path) -> None:
    """Remove a temporary sibling (gone already is fine)."""
    try:
        Path(tmp).unlink()
    except OSError:
        pass


@contextmanager
def atomic_file(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary sibling of ``path`` to write; on success it replaces ``path`` in one
    rename, on any error it is removed, so ``path`` is either complete or untouched.  Raises
    :class:`OutputError` naming ``path`` (never the temporary) when it cannot be written."""
    tmp = temporary_sibling(path, suffix)
    try:
        yield tmp
        commit_file(tmp, path)
    except OSError as exc:
        discard_file(tmp)
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from exc
    except BaseException:
        discard_file(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def _apply_umask(folder: Path) -> None:
    """mkdtemp makes 0700 folders and 0600 files; give them the user's usual permissions."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(folder, 0o777 & ~umask)
    for p in folder.iterdir():
        os.chmod(p, 0o666 & ~umask)


@contextmanager
def atomic_output_dir(outdir: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary sibling of ``outdir`` to write into; on success it replaces ``outdir``
    in one rename (an earlier folder there is moved aside first and then removed), on any error
    it is removed, so ``outdir`` is either the complete result or untouched.

    Raises :class:`OutputError` naming ``outdir`` when it cannot be created or written."""
    outdir = Path(outdir)
    parent = outdir.parent if str(outdir.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"{_temp_stem(outdir)}tmp-{os.getpid()}-", dir=parent))
    except OSError as exc:
        raise OutputError(f"{outdir}: cannot create the output directory ({exc.strerror or exc})") from exc
    try:
        try:
            yield tmp
        except OutputError as exc:  # a writer inside names its file in the temporary folder
            raise OutputError(str(exc).replace(str(tmp), str(outdir))) from exc
        _apply_umask(tmp)
        if outdir.exists():
            if not overwrite:
                raise OutputError(f"{outdir}: already exists (pass overwrite=True / --force)")
            old = Path(tempfile.mkdtemp(prefix=f"{_temp_stem(outdir)}old-{os.getpid()}-", dir=parent))
            with critical_section():  # a signal between the two renames would lose both folders
                os.replace(outdir, old / "x")
                try:
                    os.replace(tmp, outdir)
                except BaseException:
                    os.replace(old / "x", outdir)
                    raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, outdir)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"{outdir}: cannot write ({exc.strerror or exc})") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process (EPERM): alive
        return True
    try:  # a killed process nobody has reaped yet (a zombie) writes nothing any more
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[-1].split()[:1] != [b"Z"]
    except OSError:
        return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporaries of ``path`` that a killed toonface left beside it, and return them.

    A temporary of ``path`` is named ``.NAME.<pid>-*`` (files) or ``.NAME.tmp-<pid>-*`` /
    ``.NAME.old-<pid>-*`` (folders), NAME being the first :data:`TEMP_NAME_CHARS` characters of
    ``path``'s name; it is stale when no process ``pid`` runs.  A temporary an older toonface
    named without a PID (``.NAME.tmp-XXXXXXXX``) is stale once untouched for
    :data:`STALE_LEGACY_S` seconds.  Nothing else is touched; errors are ignored."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    stem = _temp_stem(path)
    ours = re.compile(re.escape(stem) + r"(?:(?:tmp|old)-)?(\d+)-[A-Za-z0-9_]+(?:\.tmp(?:\.\w+)?|\.npz)?$")
    legacy = re.compile(re.escape(stem) + r"(?:(?:tmp|old)-[A-Za-z0-9_]{8}|[A-Za-z0-9_]{8}\.tmp(?:\.\w+)?)$")
    removed = []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        if not entry.name.startswith(stem):
            continue
        m = ours.match(entry.name)
        try:
            if m:
                stale = not _pid_alive(int(m.group(1)))
            elif legacy.match(entry.name):
                stale = now - entry.stat(follow_symlinks=False).st_mtime > STALE_LEGACY_S
            else:
                continue
            if not stale:
                continue
            parked = Path(entry.path) / "x"
            if entry.name.startswith(f"{stem}old-") and parked.is_dir() and not os.path.lexists(path):
                os.replace(parked, path)  # killed between the two renames: put the earlier result back
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
        except (OSError, ValueError):
            continue
    return removed


def load_npz_cache(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays of a cache file, or None when it is missing or unreadable."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        return None


def save_npz_cache(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a cache file atomically; a read-only cache only costs a rebuild next time."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path, suffix=".npz") as tmp:
            np.savez(tmp, **arrays)
    except (OSError, OutputError):
        pass
