"""Errors the user can act on, each with its own process exit code.

The CLI prints ``toonface: error: <message>`` and exits with ``exit_code``; the Python API
raises these.  Every message names the input it is about.
"""
from __future__ import annotations


class ToonfaceError(Exception):
    """Base class. ``exit_code`` is what the CLI returns."""

    exit_code = 1


class InputNotFoundError(ToonfaceError):
    """The input path does not exist or cannot be opened."""

    exit_code = 3


class InvalidImageError(ToonfaceError):
    """The input exists but is not a decodable image (empty, truncated, another format)."""

    exit_code = 4


class NoFaceError(ToonfaceError):
    """No usable face: none detected, the requested index is missing, or it is too small."""

    exit_code = 5


class ModelFileError(ToonfaceError):
    """A model file is missing, unreadable or fails its checksum."""

    exit_code = 6


class OutputError(ToonfaceError):
    """The output location cannot be written."""

    exit_code = 7


class TemplateError(ToonfaceError):
    """A template path or name is not usable."""

    exit_code = 8


class InvalidAvatarError(ToonfaceError):
    """An avatar file (.glb) is not one toonface wrote: not glTF, no 'face' node, no morph targets..."""

    exit_code = 9


class InvalidWeightsError(ToonfaceError):
    """A recorded expression-weights file (CSV / JSON) is malformed: the message names file, row, column."""

    exit_code = 10


class BatchFailedError(ToonfaceError):
    """``toonface batch`` finished, but some items failed (OUT_DIR/manifest.jsonl says why)."""

    exit_code = 11


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (the CLI turns them into this): temporaries are removed on the
    way out and the process exits ``128 + signal`` (130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, signum: int, name: str):
        super().__init__(name)
        self.signum = signum
        self.name = name
        self.exit_code = 128 + signum


EXIT_CODES = {
    0: "success",
    1: "unexpected internal error",
    2: "bad command line",
    InputNotFoundError.exit_code: "input file not found or unreadable",
    InvalidImageError.exit_code: "input is not a decodable image",
    NoFaceError.exit_code: "no usable face in the input",
    ModelFileError.exit_code: "model file missing or corrupt",
    OutputError.exit_code: "output cannot be written",
    TemplateError.exit_code: "template not usable",
    InvalidAvatarError.exit_code: "avatar file (.glb) not usable",
    InvalidWeightsError.exit_code: "weights file (CSV / JSON) not usable",
    BatchFailedError.exit_code: "batch: some items failed (OUT_DIR/manifest.jsonl says which and why)",
    130: "interrupted (SIGINT, Ctrl-C); nothing left behind",
    143: "terminated (SIGTERM); nothing left behind",
}


def exit_codes_text() -> str:
    """The exit-code table for a command's ``--help`` epilog."""
    return "exit codes:\n" + "\n".join(f"  {k:<3} {v}" for k, v in sorted(EXIT_CODES.items()))
