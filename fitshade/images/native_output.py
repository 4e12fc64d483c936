"""Keeping what native libraries print to file descriptors 1 and 2 off the terminal.

The OpenEXR library prints its errors to stderr and a warning to stdout, where they
would break the CLI's one-line messages and its JSON Lines output.

Descriptors belong to the process, not to a thread: while one thread collects,
whatever another writes would be collected too. So collecting holds `OUTPUT_LOCK`,
and a program that reads images in threads holds it to write its own output.
Collecting costs about as much as decoding a small PNG and makes the threads take
turns, so a program that owns its process (the command line) can instead discard
native output for the whole of its work (`native_output_discarded`); decoders that
only need silence (`quiet_native_output`) then do nothing per call.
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

_DISCARDING = False  # inside `native_output_discarded`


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


def quiet_native_output():
    """Keep native output off the terminal: nothing to do while it is discarded
    anyway, else `captured_output` (whose text the caller does not need)."""
    return contextlib.nullcontext() if _DISCARDING else captured_output()


@contextlib.contextmanager
def native_output_discarded():
    """Discard what native code writes to descriptors 1 and 2 while the block runs;
    `sys.stdout` and `sys.stderr` write meanwhile to copies of the original
    descriptors, so Python's own output is unchanged.

    For a program that owns its process. Where `sys.stdout` or `sys.stderr` is not
    on descriptor 1 or 2 (e.g. replaced by a test), this does nothing.
    """
    global _DISCARDING
    if _DISCARDING or _descriptors() != (1, 2):
        yield
        return
    _flush_output()
    try:
        saved = [os.dup(1), os.dup(2)]
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:
        yield
        return
    streams = sys.stdout, sys.stderr
    sys.stdout = _writing_to(saved[0], streams[0])
    sys.stderr = _writing_to(saved[1], streams[1])
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    os.close(devnull)
    _DISCARDING = True
    try:
        yield
    finally:
        _DISCARDING = False
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass  # e.g. stdout's reader went away
        os.dup2(sys.stdout.fileno(), 1)
        os.dup2(sys.stderr.fileno(), 2)
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.close()
            except (OSError, ValueError):
                pass
        sys.stdout, sys.stderr = streams


def _descriptors():
    try:
        return sys.stdout.fileno(), sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        return None


def _writing_to(fd, like):
    """A text stream on descriptor `fd` with the encoding and buffering of `like`."""
    return io.TextIOWrapper(
        io.FileIO(fd, "w"), encoding=like.encoding, errors=like.errors,
        line_buffering=like.line_buffering, write_through=like is sys.__stderr__)
