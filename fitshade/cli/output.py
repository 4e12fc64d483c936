"""Where results go: stdout (which may be a closed pipe) and files written
atomically.

An output file is checked before any work (folder exists and is writable, not an
input) and replaced in one step (`os.replace` of a temporary file in the same
folder), so a reader never sees half a file and a failed run leaves the old one.
"""

import os
import sys

from .errors import Failure, escaped


def check_output(path, where, extensions=None) -> None:
    """Fail early, before any work, for an output file that cannot be written."""
    if extensions is not None:
        ext = os.path.splitext(path)[1].lower()
        if ext not in extensions:
            kind = ext or "files without an extension"
            raise Failure(where, f"{path}: cannot write {kind} "
                          f"(use {' or '.join(extensions)})")
    folder = os.path.dirname(path) or "."
    if os.path.isdir(path):
        raise Failure(where, f"{path} is a folder")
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
        same = os.path.realpath(name) == resolved
        if not same and exists:
            try:
                same = os.path.samefile(name, path)
            except OSError:
                same = False  # a missing input is reported when it is read
        if same:
            raise Failure(where, f"{path} is also an input ({name}); results would "
                          "overwrite it")


def write_text_atomic(path, text) -> None:
    """Replace `path` by `text` in one step."""
    folder, base = os.path.split(path)
    tmp = os.path.join(folder, f".{base}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise Failure(path, f"cannot write ({exc.strerror or exc})") from None


class Stdout:
    """Lines to stdout that survive the reader going away (`| head -1`): the rest
    is dropped, and `broken` tells the caller to exit with the broken-pipe status
    once its other work (an -o file) is done."""

    def __init__(self):
        self.broken = False

    def line(self, text: str) -> None:
        if self.broken:
            return
        try:
            print(text, flush=True)
        except BrokenPipeError:
            self.broken = True
            silence_stdout()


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
