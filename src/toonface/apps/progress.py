"""Progress on stderr for every command, one helper: shown when stderr is a terminal (or when
``--progress`` forces it), never with ``--quiet``; a line per stage or item, or one bar that
redraws in place on a terminal (a line every 2 s elsewhere)."""
from __future__ import annotations

import sys
import time


class Progress:
    """``make`` stages (``progress(stage, index, total)``, the pipeline's ProgressFn), notes,
    and counted work (:meth:`count`, the frames of ``animate``)."""

    def __init__(self, enabled: bool, stream=None, width: int = 28):
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._open_line = False

    @classmethod
    def for_command(cls, quiet: bool, forced: bool) -> "Progress":
        """On when stderr is a terminal or ``forced``, off when ``quiet``."""
        return cls(not quiet and (sys.stderr.isatty() or forced))

    def __call__(self, stage: str, index: int, total: int) -> None:
        """``[3/9] coarse     1.23s`` (``[+]`` for notes inside a stage)."""
        label = f"[{index}/{total}]" if index else "[+]"
        self.note(f"{label} {stage:<9} {time.perf_counter() - self.t0:6.2f}s")

    def note(self, text: str) -> None:
        if self.enabled:
            self._end_line()
            print(text, file=self.stream, flush=True)

    def count(self, label: str, done: int, total: int, rate: float, unit: str = "fps") -> None:
        """``label [#####.....] 12/300  24.1 fps  ETA 12s``, redrawn at most 10 times a second."""
        if not self.enabled:
            return
        now = time.perf_counter()
        final = bool(total) and done >= total
        if not final and now - self._last < (0.1 if self.tty else 2.0):
            return
        self._last = now
        if total:
            filled = int(self.width * min(done, total) / total)
            bar = "#" * filled + "." * (self.width - filled)
            eta = max(total - done, 0) / rate if rate > 0 else 0.0
            text = f"{label} [{bar}] {done}/{total}  {rate:5.1f} {unit}  ETA {eta:4.0f}s"
        else:
            text = f"{label} {done}  {rate:5.1f} {unit}"
        if self.tty:
            self.stream.write("\r" + text)
            self._open_line = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        self._end_line()

    def _end_line(self) -> None:
        if self._open_line:
            self.stream.write("\n")
            self.stream.flush()
            self._open_line = False
