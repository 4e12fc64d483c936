"""A one-line progress bar on stderr for work on many images, only on a terminal."""

import os
import sys
import time

from .errors import escaped


def wanted(json_output: bool, stdout_is_terminal: bool,
           stderr_is_terminal: bool) -> bool:
    """A bar goes to a terminal's stderr, and not while JSON goes to a pipe or a
    file (a script is reading, and a person is not watching)."""
    return stderr_is_terminal and not (json_output and not stdout_is_terminal)


class Progress:
    """`[#####.....] 12/40  3.1 images/s  ETA 9 s  name.png` on stderr.

    Shown only when `enabled` (see `wanted`) and for more than one image, redrawn
    at most every `INTERVAL` seconds (thousands of small images a second would
    otherwise spend their time on the terminal). `clear` before writing anything
    else to the terminal.
    """

    WIDTH = 24
    INTERVAL = 0.1

    def __init__(self, total: int, enabled: bool):
        self.total = total
        self.enabled = enabled and total > 1
        self.done = 0
        self.shown = False
        self.started = time.perf_counter()
        self.drawn = -float("inf")  # when the bar was last drawn

    def advance(self, count: int = 1) -> None:
        self.done += count

    def show(self, label: str) -> None:
        now = time.perf_counter()
        if not self.enabled or (self.shown and now - self.drawn < self.INTERVAL
                                and self.done < self.total):
            return
        self.drawn = now
        filled = round(self.WIDTH * self.done / self.total)
        bar = "#" * filled + "." * (self.WIDTH - filled)
        elapsed = now - self.started
        rate = ""
        if self.done and elapsed > 0:
            per_second = self.done / elapsed
            eta = (self.total - self.done) / per_second
            rate = f"  {per_second:.3g} images/s  ETA {_duration(eta)}"
        name = escaped(os.path.basename(label))[-40:]
        sys.stderr.write(f"\r\033[K[{bar}] {self.done}/{self.total}{rate}  {name}")
        sys.stderr.flush()
        self.shown = True

    def clear(self) -> None:
        if self.shown:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()
            self.shown = False


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes}:{seconds:02d}"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{seconds:02d}"
