"""SIGINT and SIGTERM during a command that keeps results: stop, keep what is done.

While `interruptible()` runs, the first SIGINT or SIGTERM raises `Interrupted` in
the main thread, so the command can write the results finished so far and exit
with 128 + the signal's number. From then on a further signal ends the process at
once with that status (`os._exit`): waiting for a fit that runs in native code, or
unwinding the interpreter around it, is what the user asked to skip. Writing the
results runs with the signals held back (`signals_held`), so a file is never left
half replaced.
"""

import contextlib
import os
import signal
import sys
import threading

from .errors import Interrupted

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _exit_now(signum, frame) -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(128 + signum)


def _raise_interrupted(signum, frame) -> None:
    for each in SIGNALS:
        signal.signal(each, _exit_now)
    raise Interrupted(signum)


@contextlib.contextmanager
def interruptible():
    """SIGINT and SIGTERM raise `Interrupted` while the block runs (in the main
    thread; elsewhere this does nothing). After an interruption a further signal
    exits at once, also once the block is left; otherwise the previous handlers
    come back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {each: signal.signal(each, _raise_interrupted) for each in SIGNALS}
    try:
        yield
    finally:
        if signal.getsignal(SIGNALS[0]) is _raise_interrupted:  # no signal came
            for each, handler in previous.items():
                signal.signal(each, handler)


@contextlib.contextmanager
def signals_held():
    """SIGINT and SIGTERM wait until the block is done (where the platform can
    hold them back)."""
    if (threading.current_thread() is not threading.main_thread()
            or not hasattr(signal, "pthread_sigmask")):
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)


def exit_now_on_signal() -> None:
    """From here on, SIGINT or SIGTERM ends the process at once."""
    if threading.current_thread() is threading.main_thread():
        for each in SIGNALS:
            signal.signal(each, _exit_now)
