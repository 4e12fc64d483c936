"""A one-line progress bar on stderr for work on many images, only on a terminal."""

import os
import sys
import time

from .errors import escaped


class Progress:
    """`[#####.....] 12/40  3.1 images/s  ETA 9 s  name.png` on stderr.

    Shown only when `enabled` (the caller decides: stderr is a terminal, and
    `--json` does not go to a pipe) and for more than one image. `clear` before
    writing anything else to the terminal.
    """

    WIDTH = 24

    def __init__(self, total: int, enabled: bool):
        self.total = total
        self.enabled = enabled and total > 1
        self.done = 0
        self.shown = False
        self.started = time.perf_counter()

    def advance(self, count: int = 1) -> None:
        self.done += count

    def show(self, label: str) -> None:
        if not self.enabled:
            return
        filled = round(self.WIDTH * self.done / self.total)
        bar = "#" * filled + "." * (self.WIDTH - filled)
        elapsed = time.perf_counter() - self.started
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
