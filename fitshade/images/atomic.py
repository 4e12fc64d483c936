"""Atomic writes: a file appears whole under its name, or not at all."""

import os
import secrets

from .errors import image_error


def atomic_write(name, write) -> None:
    """Call `write(tmp)` on a new file beside `name`, then rename it to `name`.

    On any failure the temporary file is removed and an `ImageError` naming `name`
    is raised; a file already at `name` is left as it was. A symbolic link at
    `name` is kept: its target is the file replaced.
    """
    folder, base = os.path.split(os.path.realpath(name))
    tmp = None
    try:
        tmp = _new_file(folder, base)
        write(tmp)
        os.replace(tmp, os.path.join(folder, base))
        tmp = None
    except OSError as exc:
        raise image_error(name, f"cannot write ({exc.strerror or exc})") from None
    except Exception as exc:  # the OpenEXR bindings raise RuntimeError
        raise image_error(name, f"cannot write ({exc})") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _new_file(folder, base) -> str:
    # O_EXCL with mode 0o666 gives the usual umask-based permissions, which
    # tempfile.mkstemp (0o600) would not.
    for _ in range(100):
        candidate = os.path.join(folder, f".{base}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return candidate
    raise OSError("could not create a temporary file")


def write_bytes(tmp, payload) -> None:
    """Write `payload` to the file `tmp`."""
    with open(tmp, "wb") as f:
        f.write(payload)
