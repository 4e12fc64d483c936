"""Wall-clock timing: steady state as the median of repeats after a warm-up call."""

import dataclasses
import statistics
import sys
import time


@dataclasses.dataclass(frozen=True)
class Repeats:
    """How many timed calls to make: at least `least`, at most `most`, and stop early
    once `budget_s` seconds have been spent (after `least` calls)."""

    least: int = 3
    most: int = 9
    budget_s: float = 1.0


def steady(call, repeats: Repeats):
    """`(median seconds, all seconds, last output)` of repeated `call()`s."""
    times, output = [], None
    while len(times) < repeats.most and (
        len(times) < repeats.least or sum(times) < repeats.budget_s
    ):
        start = time.perf_counter()
        output = call()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times, output


def once(call):
    """`(seconds, output)` of one call."""
    start = time.perf_counter()
    output = call()
    return time.perf_counter() - start, output


class Progress:
    """One line per finished step on stderr: count, elapsed time, what was done."""

    def __init__(self, total: int, start: float | None = None, done: int = 0):
        self.total = total
        self.done = done
        self.start = time.perf_counter() if start is None else start

    def step(self, message: str, count: bool = True) -> None:
        if count:
            self.done += 1
        elapsed = time.perf_counter() - self.start
        minutes, seconds = divmod(int(elapsed), 60)
        width = len(str(self.total))
        print(
            f"[{self.done:>{width}}/{self.total} {minutes:2d}:{seconds:02d}] {message}",
            file=sys.stderr,
            flush=True,
        )
