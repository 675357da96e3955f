"""A one-line progress bar on stderr (no dependency): redrawn in place on a terminal, a line per change
(at most every few seconds) elsewhere, so logs of a CI run stay short."""

from __future__ import annotations

import sys
import time
from typing import TextIO


def duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}m{seconds:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


class ProgressBar:
    WIDTH = 24

    def __init__(self, label: str, *, stream: TextIO | None = None, min_interval_s: float = 5.0) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval_s = min_interval_s
        self._last_text = ""
        self._last_write = 0.0
        self._width = 0

    def line(self, fraction: float | None, text: str) -> str:
        if fraction is None:
            return f"{self.label} {text}"
        fraction = min(1.0, max(0.0, fraction))
        filled = round(fraction * self.WIDTH)
        return f"{self.label} [{'#' * filled}{'.' * (self.WIDTH - filled)}] {fraction:4.0%} {text}"

    def update(self, fraction: float | None, text: str, *, force: bool = False) -> None:
        line = self.line(fraction, text)
        now = time.monotonic()
        if line == self._last_text and not force:
            return
        if self.tty:
            self.stream.write("\r" + line.ljust(self._width))
            self._width = len(line)
        elif force or now - self._last_write >= self.min_interval_s:
            self.stream.write(line + "\n")
        else:
            return
        self.stream.flush()
        self._last_text, self._last_write = line, now

    def close(self, fraction: float | None, text: str) -> None:
        self.update(fraction, text, force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
