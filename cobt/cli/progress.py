"""The progress line of long commands (``cobt record``, ``eval``, ``bench``): one line on stderr,
updated in place, saying what runs, how far it is, the time elapsed and an estimate of the time
left — only when stderr is a terminal. Piped, redirected or asked for ``--json``, a command
prints exactly what it printed without it: the line never reaches stdout.

The line is tqdm's; the domain functions only report through a hook ``advance(what, done,
total)`` and never print. A clock redraws the line every second, so elapsed time moves during a
long step (a recording, a trial) that reports nothing until it ends.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable
from typing import TextIO

from tqdm import tqdm

from ..closing import Closing

# The bar takes the width the rest of the line leaves (tqdm sizes an unsized {bar}).
BAR_FORMAT = "{desc} {n_fmt}/{total_fmt} {unit} {bar} {elapsed} elapsed, ETA {remaining}"
NO_TOTAL_FORMAT = "{desc}, {elapsed} elapsed"  # before the first step says how many there are
REDRAW_S = 1.0
# A terminal that does not say its size (a new pty says 0 × 0, and tqdm then draws nothing).
FALLBACK_SIZE = (80, 24)


def wanted(stream: TextIO, json_output: bool = False) -> bool:
    """Whether a progress line belongs on ``stream``: a terminal, and no ``--json`` asked for."""
    if json_output:
        return False
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except ValueError:  # a closed stream
        return False


def _sized(stream: TextIO) -> bool:
    """Whether the terminal ``stream`` writes to says how big it is."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):  # no file descriptor, not a terminal, closed
        return False
    return size.columns > 0 and size.lines > 0


class Progress(Closing):
    """A progress line on ``stream`` (default stderr) for ``total`` steps counted in ``unit``;
    silent (nothing written, not even a line feed) unless ``enabled`` — by default, whether
    ``stream`` is a terminal. Use as a context manager; :meth:`say` prints a line of the
    command's own output (stdout) above it without tearing it."""

    def __init__(
        self,
        what: str,
        total: int | None = None,
        unit: str = "steps",
        enabled: bool | None = None,
        stream: TextIO | None = None,
        out: TextIO | None = None,
    ):
        self.stream = stream if stream is not None else sys.stderr
        self.out = out
        self.enabled = wanted(self.stream) if enabled is None else enabled
        self._bar = tqdm(
            total=total,
            desc=what,
            unit=unit,
            file=self.stream,
            disable=not self.enabled,
            leave=False,
            # follow the terminal's width as it changes, unless it gives none
            dynamic_ncols=_sized(self.stream),
            ncols=None if _sized(self.stream) else FALLBACK_SIZE[0],
            nrows=None if _sized(self.stream) else FALLBACK_SIZE[1],
            smoothing=0,  # the average rate since the start: steps differ, the ETA should not jump
            mininterval=0.2,
            bar_format=BAR_FORMAT if total else NO_TOTAL_FORMAT,
        )
        self._stop = threading.Event()
        self._clock: threading.Thread | None = None
        if self.enabled:
            self._clock = threading.Thread(target=self._tick, name="progress", daemon=True)
            self._clock.start()

    def _tick(self) -> None:
        while not self._stop.wait(REDRAW_S):
            self._bar.refresh()

    def advance(self, what: str, done: int, total: int | None = None) -> None:
        """The hook the domain functions call: ``what`` runs now, ``done`` of ``total`` steps are
        done (``total`` None: unchanged)."""
        if not self.enabled:
            return
        with self._bar.get_lock():
            if total is not None and total != self._bar.total:
                self._bar.total = total
                self._bar.bar_format = BAR_FORMAT if total else NO_TOTAL_FORMAT
            self._bar.set_description_str(what, refresh=False)
            self._bar.n = done
            self._bar.refresh(nolock=True)

    def hook(self, prefix: str, offset: int | None = None) -> Callable[[str, int, int], None]:
        """An ``advance`` hook for a domain function, its ``what`` shown after ``prefix``. With
        ``offset`` it is one part of a longer run: its ``done`` counts from ``offset`` and its
        ``total`` is its own, not the line's."""

        def advance(what: str, done: int, total: int) -> None:
            if offset is None:
                self.advance(f"{prefix}: {what}", done, total)
            else:
                self.advance(f"{prefix}: {what}", offset + done)

        return advance

    def say(self, line: str) -> None:
        """Print ``line`` on stdout (or ``out``), the progress line cleared first and drawn again
        below it."""
        out = self.out if self.out is not None else sys.stdout
        if not self.enabled:
            print(line, file=out, flush=True)
            return
        with self._bar.get_lock():
            self._bar.clear(nolock=True)
            self.stream.flush()
            print(line, file=out, flush=True)
            self._bar.refresh(nolock=True)

    def close(self) -> None:
        """Stop the clock and remove the line (the terminal is left as it was before)."""
        self._stop.set()
        if self._clock is not None:
            self._clock.join()
        self._bar.close()
