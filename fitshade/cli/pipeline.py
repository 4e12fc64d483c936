"""Images prepared in threads, ahead of the fits, handed out in input order.

Decoding (libpng through OpenCV, zlib) and NumPy's array work release the GIL,
and so does a JAX fit while it runs, so a few threads reading the next images keep
both cores busy while the current ones are fitted. How far ahead they read is
bounded in bytes, so that a folder of large images does not fill the memory.
"""

import collections
import concurrent.futures
import os

from .errors import Failure
from .interrupts import wait_for

# Prepared images held ahead of the fits, in bytes of pixels and in count: enough
# to fill the next batched fit while this one runs.
AHEAD_BYTES = 2**28
MOST_AHEAD = 512


def worker_count() -> int:
    """Threads that read images: the cores this process may use, at most 4 (each
    holds one decoded image; more threads than cores only take memory)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


class Prepared:
    """`prepare(path)` for each path, run in threads, returned in the paths' order
    as `(path, result)`; `result` is what `prepare` returned or the `Failure` it
    raised. Use as a context manager: leaving it stops the reading."""

    def __init__(self, paths, prepare, workers: int | None = None):
        self._paths = iter(paths)
        self._prepare = prepare
        self._workers = workers or worker_count()
        self._pool = concurrent.futures.ThreadPoolExecutor(
            self._workers, thread_name_prefix="fitshade-read")
        self._queued: collections.deque = collections.deque()
        self._ahead = 2 * self._workers

    def __enter__(self):
        return self

    def __exit__(self, kind, value, traceback):
        # Interrupted (Ctrl-C, SIGTERM): the reads under way are not waited for.
        self.close(wait=kind is None or issubclass(kind, Exception))

    def close(self, wait: bool = True) -> None:
        for _, future in self._queued:
            future.cancel()
        self._queued.clear()
        self._pool.shutdown(wait=wait, cancel_futures=True)

    def __iter__(self):
        self._fill()
        while self._queued:
            path, future = self._queued.popleft()
            try:
                result = wait_for(future)
            except Failure as failure:
                result = failure
            self._learn_size(result)
            self._fill()
            yield path, result

    def _fill(self) -> None:
        while len(self._queued) < self._ahead:
            path = next(self._paths, None)
            if path is None:
                return
            self._queued.append((path, self._pool.submit(self._prepare, path)))

    def _learn_size(self, result) -> None:
        """Read as far ahead as `AHEAD_BYTES` of images like this one allow."""
        nbytes = getattr(result, "nbytes", 0)
        if nbytes:
            self._ahead = max(2 * self._workers,
                              min(MOST_AHEAD, AHEAD_BYTES // nbytes))
