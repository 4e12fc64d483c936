"""Keeping what native libraries print to file descriptors 1 and 2 off the terminal.

The OpenEXR library prints its errors to stderr and a warning to stdout, where they
would break the CLI's one-line messages and its JSON Lines output.
"""

import contextlib
import io
import os
import sys


def _flush_output() -> None:
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


@contextlib.contextmanager
def captured_output():
    """Collect what native code writes to file descriptors 1 and 2 meanwhile.

    Yields a list that holds the collected text once the block has ended.
    """
    import tempfile

    collected = []
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no such descriptors (a detached process): nothing to guard
        yield collected
        return
    sink = tempfile.TemporaryFile()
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
        sink.close()
