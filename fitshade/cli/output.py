"""Where results go: stdout (which may be a closed pipe, a full disk or no
descriptor at all) and files written atomically.

An output file is checked before any work (folder exists and is writable, not an
input) and replaced in one step (`os.replace` of a temporary file in the same
folder), so a reader never sees half a file and a failed run leaves the old one.
A symbolic link is followed: its target is replaced and the link kept. A path that
is not a regular file (`/dev/null`, a FIFO, `/dev/stdout`) is written in place, as
a shell's `>` would, never replaced.
"""

import os
import stat
import sys

from .errors import Failure, escaped, exception_text


def check_output(path, where, extensions=None) -> None:
    """Fail early, before any work, for an output file that cannot be written."""
    if extensions is not None:
        ext = os.path.splitext(path)[1].lower()
        if ext not in extensions:
            kind = ext or "files without an extension"
            raise Failure(where, f"{path}: cannot write {kind} "
                          f"(use {' or '.join(extensions)})")
    if os.path.isdir(path):
        raise Failure(where, f"{path} is a folder")
    if is_stream(path):
        if not os.access(path, os.W_OK):
            raise Failure(where, f"{path} is not writable")
        return
    folder = os.path.dirname(os.path.realpath(path)) or "."
    if not os.path.isdir(folder):
        raise Failure(where, f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise Failure(where, f"{path}: folder {folder} is not writable")


def check_not_an_input(path, inputs, where) -> None:
    """Refuse an output that is one of the `inputs` (by resolved path, or the same
    file through another name)."""
    resolved = os.path.realpath(path)
    exists = os.path.exists(path)
    for name in inputs:
        try:
            same = os.path.realpath(name) == resolved
            if not same and exists:
                same = os.path.samefile(name, path)
        except (OSError, ValueError):
            same = False  # a missing or unusable input is reported when it is read
        if same:
            raise Failure(where, f"{path} is also an input ({name}); results would "
                          "overwrite it")


# Names of a process's own descriptors: whatever they are open on (a pipe, or a
# regular file the shell redirected them to), they are written, never replaced.
_DESCRIPTOR_NAMES = ("/dev/stdout", "/dev/stderr", "/dev/stdin")
_DESCRIPTOR_FOLDERS = ("/dev/fd/", "/proc/self/fd/")


def is_stream(path) -> bool:
    """Whether `path` exists and is not a regular file (following links): a device,
    a FIFO, a socket or a terminal, or names a descriptor (`/dev/stdout`), which
    are written to, never replaced."""
    name = os.fspath(path)
    if name in _DESCRIPTOR_NAMES or name.startswith(_DESCRIPTOR_FOLDERS):
        return os.path.exists(name)
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return False
    return not stat.S_ISREG(mode) and not stat.S_ISDIR(mode)


def write_text_atomic(path, text) -> None:
    """Write `text` to `path`: a regular file (or one not yet there) is replaced
    in one step, through a symbolic link its target; a device or FIFO is written
    as a shell's `>` would."""
    if is_stream(path):
        try:
            with open(path, "w", encoding="utf-8") as f:
                f.write(text)
        except OSError as exc:
            raise Failure(path, f"cannot write ({exc.strerror or exc})") from None
        return
    target = os.path.realpath(path)
    folder, base = os.path.split(target)
    tmp = os.path.join(folder, f".{base}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, target)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise Failure(path, f"cannot write ({exc.strerror or exc})") from None


class Stdout:
    """Lines to stdout that survive the reader going away (`| head -1`), a full
    disk or a closed descriptor: the rest is dropped. `broken` tells the caller to
    exit with the broken-pipe status once its other work (an -o file) is done;
    `error` (a message) that stdout could not be written, an exit-2 error."""

    def __init__(self):
        self.broken = False
        self.error: str | None = None

    def line(self, text: str) -> None:
        if self.broken or self.error is not None:
            return
        try:
            say(text)
        except BrokenPipeError:
            self.broken = True
            silence_stdout()
        except Failure as failure:
            self.error = str(failure)


def say(text: str) -> None:
    """Print `text` and a newline to stdout, flushed.

    **Raises:**

    `BrokenPipeError` when the reader went away; `Failure` naming stdout when it
    cannot be written (a full disk, a closed descriptor), after which stdout
    points at /dev/null so that the interpreter's last flush stays quiet.
    """
    if sys.stdout is None:
        raise Failure("stdout", "cannot write (it is closed)")
    try:
        print(text, flush=True)
    except BrokenPipeError:
        raise
    except (OSError, ValueError) as exc:
        silence_stdout()
        problem = getattr(exc, "strerror", None) or exception_text(exc)
        raise Failure("stdout", f"cannot write ({problem})") from None


def silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's last flush at exit does
    not fail again (the Python docs' note on SIGPIPE)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def shown_path(path) -> str:
    """A file name for a text line: control characters escaped."""
    return escaped(path)
