"""Progress of long work (eval of several recordings, a Monte Carlo, export, add-object, launch).

On a terminal: one bar redrawn in place on stderr (``ketchup.mcap  [#####-----] 12/24  0:41``).
Elsewhere (CI logs, pipes, files): one plain line per step, ``label: 12/24 (0:41) detail``, so a
log stays readable and grep-able. Results go to stdout; progress always goes to stderr, so
``--json`` output can be piped while the bar shows.

Usage::

    with Progress("Monte Carlo", total=len(jobs)) as bar:
        for job in jobs:
            run(job)
            bar.advance(detail=job.name)
"""

from __future__ import annotations

import os
import sys
import time
from types import TracebackType
from typing import TextIO

_BAR_WIDTH = 24


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Counts ``done`` of ``total`` steps and shows them (module docstring).

    ``stream`` defaults to stderr; ``interactive`` defaults to ``stream.isatty()`` (and is off when
    the environment sets ``GRASPSTATE_NO_PROGRESS``, which also silences the plain lines).
    ``enabled=False`` shows nothing (e.g. under ``--quiet``).
    """

    def __init__(self, label: str, total: int, stream: TextIO | None = None,
                 interactive: bool | None = None, enabled: bool = True) -> None:
        if total < 0:
            raise ValueError(f"Progress {label!r}: total {total} < 0")
        self.label = label
        self.total = total
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and not os.environ.get("GRASPSTATE_NO_PROGRESS")
        isatty = getattr(self.stream, "isatty", None)
        self.interactive = (bool(isatty and isatty()) if interactive is None else interactive)
        self._start = time.monotonic()
        self._drawn = False

    def __enter__(self) -> Progress:
        if self.interactive:
            self._draw("")
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def advance(self, n: int = 1, detail: str = "") -> None:
        """``n`` more steps done; ``detail`` (e.g. the recording just done) is shown with them."""
        self.done = min(self.total, self.done + n) if self.total else self.done + n
        if not self.enabled:
            return
        if self.interactive:
            self._draw(detail)
        else:
            self.stream.write(f"{self.label}: {self._count()} ({_clock(self.elapsed_s)})"
                              f"{' ' + detail if detail else ''}\n")
            self.stream.flush()

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self._start

    def _count(self) -> str:
        return f"{self.done}/{self.total}" if self.total else f"{self.done}"

    def _draw(self, detail: str) -> None:
        if not self.enabled:
            return
        frac = self.done / self.total if self.total else 0.0
        filled = round(frac * _BAR_WIDTH)
        bar = "#" * filled + "-" * (_BAR_WIDTH - filled)
        eta = ""
        if 0 < self.done < self.total:
            eta = f" eta {_clock(self.elapsed_s * (self.total - self.done) / self.done)}"
        line = (f"{self.label} [{bar}] {self._count()} {_clock(self.elapsed_s)}{eta}"
                f"{'  ' + detail if detail else ''}")
        self.stream.write("\r\x1b[2K" + line[:160])
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """End the bar's line (interactive); nothing to do for plain lines."""
        if self.enabled and self.interactive and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
