"""Keeping what native libraries print to file descriptors 1 and 2 off the terminal.

The OpenEXR library prints its errors to stderr and a warning to stdout, where they
would break the CLI's one-line messages and its JSON Lines output.

Descriptors belong to the process, not to a thread: while one thread collects,
whatever another writes would be collected too. So collecting holds `OUTPUT_LOCK`,
and a program that reads images in threads holds it to write its own output.
"""

import contextlib
import functools
import io
import os
import sys
import threading

OUTPUT_LOCK = threading.RLock()
"""Held while native output is collected; hold it to write to stdout or stderr
while other threads may be reading images."""


@functools.cache
def _c_library():
    """The process's C library (for `fflush`), or `None` where it cannot be loaded."""
    try:
        import ctypes

        return ctypes.CDLL(None)
    except (OSError, AttributeError, TypeError):
        return None


def _flush_output() -> None:
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    library = _c_library()
    if library is not None:
        try:
            library.fflush(None)
        except (AttributeError, TypeError):
            pass


def _sink():
    """An anonymous file to collect the output in: in memory where Linux allows."""
    if hasattr(os, "memfd_create"):
        try:
            return os.fdopen(os.memfd_create("fitshade-output"), "w+b")
        except OSError:
            pass
    import tempfile

    return tempfile.TemporaryFile()


@functools.cache
def _shared_sink():
    """One sink for every collection (they take turns under `OUTPUT_LOCK`):
    making a file per decoded image would cost more than decoding a small one."""
    return _sink()


@contextlib.contextmanager
def captured_output():
    """Collect what native code writes to file descriptors 1 and 2 meanwhile.

    Yields a list that holds the collected text once the block has ended.
    """
    with OUTPUT_LOCK:
        with _collected() as collected:
            yield collected


@contextlib.contextmanager
def _collected():
    collected = []
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no such descriptors (a detached process): nothing to guard
        yield collected
        return
    sink = _shared_sink()
    sink.seek(0)
    sink.truncate()
    python_level = io.StringIO()
    _flush_output()
    try:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        # pybind11 prints through sys.stdout, which need not be descriptor 1.
        with (
            contextlib.redirect_stdout(python_level),
            contextlib.redirect_stderr(python_level),
        ):
            yield collected
    finally:
        _flush_output()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        sink.seek(0)
        collected.append(sink.read().decode(errors="replace"))
        collected.append(python_level.getvalue())
