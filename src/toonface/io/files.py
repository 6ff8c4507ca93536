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
        tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.tmp-", dir=parent))
    except OSError as exc:
        raise OutputError(f"{outdir}: cannot create the output directory ({exc.strerror or exc})") from exc
    try:
        yield tmp
        _apply_umask(tmp)
        if outdir.exists():
            if not overwrite:
                raise OutputError(f"{outdir}: already exists (pass overwrite=True / --force)")
            old = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.old-", dir=parent))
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
        tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except OSError:
        pass
