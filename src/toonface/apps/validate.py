"""The command line's one validation layer: every numeric and path option of every command is
checked here, before any model loads or any work starts.

* numbers: argparse ``type=`` factories (:func:`real`, :func:`integer`) that accept only finite
  values of the right type inside a stated range; argparse turns their complaint into
  ``toonface CMD: error: argument --fps: 'nan' is not a finite number (allowed: 0.1 <= FPS <= 1000)``
  and exit 2.
* inputs: :func:`check_input_file` / :func:`check_input_dir` (exit 3: missing, a folder, a FIFO
  or device, unreadable) and :func:`check_model_file` (exit 6).
* outputs: :func:`check_output` (exit 7): the name fits the file system (bytes per name, per
  path), the nearest existing ancestor is a folder that takes a new file (a probe file is
  created and removed there), and whatever a killed earlier run left beside the output
  (``.NAME.tmp-<pid>-*``) is removed.

The ranges are constants here so that the help texts, the README and the tests quote one place.
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import stat
import tempfile
from pathlib import Path
from typing import Callable

from toonface.errors import InputNotFoundError, ModelFileError, OutputError
from toonface.io.files import remove_stale_temporaries
from toonface.io.image import MIN_SIDE

__all__ = [
    "MAX_SIDE_RANGE", "FPS_RANGE", "SIZE_RANGE", "MIN_CUTOFF_RANGE", "BETA_RANGE", "EXAGGERATE_RANGE",
    "FACE_INDEX_RANGE", "MAX_FRAMES_RANGE", "LIMIT_RANGE", "SAMPLE_SIZE_RANGE", "DAMAGED_FRAMES_MAX",
    "real", "integer", "range_text", "check_input_file", "check_input_dir", "check_model_file", "check_output",
]

#: (low, high), both allowed, unless the name says otherwise.
MAX_SIDE_RANGE = (MIN_SIDE, 16384)        # px, --max-side (make, stylize, eval)
SAMPLE_SIZE_RANGE = (64, 4096)            # px, make --sample-size
EXAGGERATE_RANGE = (0.0, 1.0)             # make / stylize --exaggerate
FACE_INDEX_RANGE = (0, 1000)              # make --face-index
FPS_RANGE = (0.1, 1000.0)                 # animate --fps and a weights file's fps (the MP4 writer's limits)
SIZE_RANGE = (16, 4096)                   # px, animate --size
MIN_CUTOFF_RANGE = (0.0, 1000.0)          # Hz, animate --min-cutoff: low end excluded
BETA_RANGE = (0.0, 1000.0)                # animate --beta
MAX_FRAMES_RANGE = (1, 10_000_000)        # animate --max-frames
LIMIT_RANGE = (1, 10_000_000)             # eval --limit
#: a video losing more than this fraction of its frames to decode errors is refused (animate)
DAMAGED_FRAMES_MAX = 0.10


def _num(x) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def range_text(lo, hi, name: str = "X", lo_open: bool = False, hi_open: bool = False) -> str:
    """``0.1 <= FPS <= 1000``, ``0 < HZ <= 1000``."""
    return f"{_num(lo)} {'<' if lo_open else '<='} {name} {'<' if hi_open else '<='} {_num(hi)}"


def real(lo: float, hi: float, name: str = "X", *, lo_open: bool = False,
         hi_open: bool = False) -> Callable[[str], float]:
    """argparse ``type=``: a finite float in ``lo..hi`` (ends excluded when ``*_open``)."""
    allowed = range_text(lo, hi, name, lo_open, hi_open)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not a number (allowed: {allowed})") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number (allowed: {allowed})")
        if value < lo or value > hi or (lo_open and value == lo) or (hi_open and value == hi):
            raise argparse.ArgumentTypeError(f"{text} is out of range (allowed: {allowed})")
        return value

    parse.__name__ = "number"  # argparse names the type in its own messages
    return parse


def integer(lo: int, hi: int, name: str = "N") -> Callable[[str], int]:
    """argparse ``type=``: a whole number in ``lo..hi``."""
    allowed = range_text(lo, hi, name)

    def parse(text: str) -> int:
        try:
            value = int(text.strip(), 10)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number (allowed: {allowed})") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text} is out of range (allowed: {allowed})")
        return value

    parse.__name__ = "integer"
    return parse


# --------------------------------------------------------------------------- inputs
def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


def _stat_input(path, what: str, error) -> os.stat_result:
    try:
        return os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except NotADirectoryError:
        raise error(f"{path}: no such {what} (a part of the path is a file)") from None
    except PermissionError:
        raise error(f"{path}: permission denied") from None
    except (OSError, ValueError) as exc:
        raise error(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None


def check_input_file(path, what: str = "file", error=InputNotFoundError) -> Path:
    """``path`` is a readable regular file, else ``error`` (exit 3) naming it and the problem
    (a FIFO would block the reader forever; a device never ends)."""
    st = _stat_input(path, what, error)
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: is {_kind(st.st_mode)}, not {'an' if what[:1] in 'aeiou' else 'a'} {what}")
    if not os.access(path, os.R_OK):
        raise error(f"{path}: permission denied")
    return Path(path)


def check_input_dir(path, what: str = "folder") -> Path:
    st = _stat_input(path, what, InputNotFoundError)
    if not stat.S_ISDIR(st.st_mode):
        raise InputNotFoundError(f"{path}: is not {'an' if what[:1] in 'aeiou' else 'a'} {what}")
    return Path(path)


def check_model_file(path, flag: str) -> Path | None:
    """A ``--*-model PATH`` (exit 6 when unusable); None passes."""
    if path is None:
        return None
    return check_input_file(path, f"model file ({flag})", ModelFileError)


# --------------------------------------------------------------------------- outputs
_WHY = {errno.EROFS: "read-only file system", errno.EACCES: "permission denied", errno.EPERM: "permission denied",
        errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
        errno.ENOENT: "the folder takes no new files", errno.ENAMETOOLONG: "name too long"}


def _limit(folder: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(folder, name))
    except (OSError, ValueError):
        return default


def check_output(path, kind: str = "file") -> Path:
    """Can ``path`` (a ``file`` or a ``dir``) be written?  Checked before any work starts;
    raises :class:`OutputError` (exit 7) naming ``path`` and the problem.  Leftover
    temporaries of ``path`` from killed runs are removed here."""
    out = Path(path)
    if not str(path):
        raise OutputError("the output path is empty")
    ancestor = out.absolute().parent
    while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{path}: cannot be created: {ancestor} is not a directory")
    name_max = _limit(ancestor, "PC_NAME_MAX", 255)
    path_max = _limit(ancestor, "PC_PATH_MAX", 4096)
    for part in out.absolute().relative_to(ancestor).parts:
        if len(os.fsencode(part)) > name_max:
            raise OutputError(f"{path}: the name {part[:24]}... is {len(os.fsencode(part))} bytes long; "
                              f"the file system allows {name_max}")
    if len(os.fsencode(str(out.absolute()))) >= path_max:
        raise OutputError(f"{path}: the path is longer than the file system allows ({path_max} bytes)")
    if os.path.lexists(out):
        if kind == "file" and out.is_dir():
            raise OutputError(f"{path}: is a directory")
        if kind == "dir" and not out.is_dir():
            raise OutputError(f"{path}: exists and is not a directory")
        if kind == "file" and not out.is_file():
            st = os.stat(out)
            raise OutputError(f"{path}: is {_kind(st.st_mode)}, not a file to replace")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".toonface-probe-{os.getpid()}-", dir=ancestor)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        why = _WHY.get(exc.errno, exc.strerror or str(exc))
        raise OutputError(f"{path}: cannot be written ({why} in {ancestor})") from None
    remove_stale_temporaries(out)
    return out
