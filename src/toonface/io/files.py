"""Writing results so that nothing is left half-written, and the on-disk caches."""
from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from toonface.errors import OutputError


def cache_dir() -> Path:
    """``$TOONFACE_CACHE_DIR``, else ``$XDG_CACHE_HOME/toonface``, else ``~/.cache/toonface``."""
    if os.environ.get("TOONFACE_CACHE_DIR"):
        return Path(os.environ["TOONFACE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "toonface"


TEMP_NAME_CHARS = 40    # of the destination's name in a temporary sibling's (names stay < 255 bytes)


def temporary_sibling(path: str | os.PathLike, suffix: str = ".tmp", create_parent: bool = False) -> Path:
    """A new empty file beside ``path`` (hidden, named after it) to write into before
    :func:`commit_file`; ``create_parent`` makes the folder first.  OutputError names ``path``
    when its folder cannot take it."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        if create_parent:
            parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:TEMP_NAME_CHARS]}.", suffix=suffix, dir=parent)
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
        tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name[:TEMP_NAME_CHARS]}.tmp-", dir=parent))
    except OSError as exc:
        raise OutputError(f"{outdir}: cannot create the output directory ({exc.strerror or exc})") from exc
    try:
        yield tmp
        _apply_umask(tmp)
        if outdir.exists():
            if not overwrite:
                raise OutputError(f"{outdir}: already exists (pass overwrite=True / --force)")
            old = Path(tempfile.mkdtemp(prefix=f".{outdir.name[:TEMP_NAME_CHARS]}.old-", dir=parent))
            os.replace(outdir, old / "x")
            os.replace(tmp, outdir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, outdir)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"{outdir}: cannot write ({exc.strerror or exc})") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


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
