"""One-line errors and the exit codes of the command line.

Every problem a user can cause is reported as one line on stderr,
`fitshade: <file or flag>: <problem>`, never a traceback. Control characters (a
newline in a file name, say) are escaped so that the message stays one line.
"""

import sys

EXIT_OK = 0
EXIT_INTERNAL = 1  # a bug, still reported in one line
EXIT_USAGE = 2  # bad usage or bad input
EXIT_UNCONVERGED = 3  # a fit ran but did not converge, or alpha is not identifiable
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports `| head`


class Failure(Exception):
    """A problem to report as `fitshade: <where>: <problem>` (exit status 2)."""

    def __init__(self, where, problem):
        super().__init__(f"{where}: {problem}" if where else problem)


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: the command stops with status 128 + `signum`.
    (A `BaseException`, as `KeyboardInterrupt`, so that no `except Exception`
    takes it for a file's error.)"""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum

    @property
    def status(self) -> int:
        return 128 + self.signum


class ExitRequest(Exception):
    """argparse finished (`--help`, `--version`) with this status."""

    def __init__(self, status):
        super().__init__(status)
        self.status = status


def escaped(text) -> str:
    """`text` with every unprintable character escaped as `repr` would."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


def report(message) -> None:
    """Write `fitshade: message` as one line on stderr (nothing where stderr is
    closed or cannot be written: the exit status still tells)."""
    try:
        if sys.stdout is not None:
            sys.stdout.flush()
    except (OSError, ValueError):
        pass  # stdout's reader went away: the message still goes to stderr
    if sys.stderr is None:
        return
    try:
        sys.stderr.write(f"fitshade: {escaped(message)}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def exception_text(exc) -> str:
    """An exception's message on one line (its type name if it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__
