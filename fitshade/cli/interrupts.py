"""SIGINT and SIGTERM during a command that keeps results: stop, keep what is done.

While `interruptible()` runs, the first SIGINT or SIGTERM raises `Interrupted` in
the main thread, so the command can write the results finished so far and exit
with 128 + the signal's number. From then on a further signal ends the process at
once with that status (`os._exit`), as soon as the results finished before the
first are written: waiting for a fit that runs in native code, or unwinding the
interpreter around it, is what the user asked to skip. Writing the results runs
with the signals held back (`signals_held`), so a file is never left half
replaced; the command enters that block after an interruption whether or not it
has a file to write. (Holding is a flag the handlers read rather than a signal mask: in
a process with threads, a masked main thread would only pass the signal to
another thread, whose arrival Python still hands to the main thread's handler.)

An exception raised by a handler inside `threading`'s own code (a wait on another
thread's result, a lock taken to print) can leave a lock released twice, and the
command would end in "cannot release un-acquired lock" instead of keeping its
results. So the main thread waits for other threads through `wait_for` and prints
inside `deferred()`: a first signal that comes there is raised when the block ends.
"""

import concurrent.futures
import contextlib
import os
import signal
import sys
import threading

from .errors import Interrupted

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_holding = False  # inside `signals_held`
_pending: list[int] = []  # signals that came meanwhile
_deferring = 0  # inside `deferred` (nested)
_deferred: list[int] = []  # the first signal, which came inside `deferred`
# How long a wait on another thread runs between looks at a deferred signal.
WAIT_SLICE = 0.05


def _exit_now(signum, frame) -> None:
    if _holding:
        _pending.append(signum)
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(128 + signum)


def _raise_interrupted(signum, frame) -> None:
    global _holding
    for each in SIGNALS:
        signal.signal(each, _exit_now)
    if _holding:
        _pending.append(signum)
        return
    # Further signals wait for the finished records to be written (the command's
    # `signals_held` block), then exit.
    _holding = True
    if _deferring:
        _deferred.append(signum)  # raised where the `deferred` block ends
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def deferred():
    """A first SIGINT or SIGTERM that comes while the block runs raises
    `Interrupted` when the block ends, not inside it (in the main thread, which
    Python's handlers run in; elsewhere this does nothing)."""
    global _deferring
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
    if not _deferring and _deferred:
        signum = _deferred.pop()
        raise Interrupted(signum)


def wait_for(future: concurrent.futures.Future):
    """`future.result()`, waited for in slices of `WAIT_SLICE` seconds, each
    `deferred`: a signal is raised between them."""
    while True:
        with deferred():
            try:
                return future.result(timeout=WAIT_SLICE)
            except concurrent.futures.TimeoutError:
                pass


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
    """SIGINT and SIGTERM wait until the block is done: then the first of them
    that came exits at once, or, where none had come before, raises
    `Interrupted`."""
    global _holding
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.getsignal(SIGNALS[0])  # _exit_now once interrupted
    _holding = True
    try:
        yield
    finally:
        _holding = False
        if _pending:
            signum = _pending[0]
            _pending.clear()
            if before is _exit_now:
                _exit_now(signum, None)
            raise Interrupted(signum)
