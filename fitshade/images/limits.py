"""Size limits, checked before decoding: pixels from the header, bytes from the file.

A file is opened only if it is a regular file (not a folder, a device such as
`/dev/zero`, or a pipe) no larger than a byte limit that follows from the pixel
limit; its pixel count is checked from the format's header before any pixel data is
decoded; and running out of memory while decoding is an `ImageError` like any other.
"""

import contextlib
import os
import stat

from .errors import image_error

DEFAULT_MAX_PIXELS = 50_000_000
"""`read_image`'s default limit on width x height (the CLI's `--max-pixels`)."""

# A sane bound rather than an exact one: four float64 channels a pixel is the widest
# layout that reaches the fit, with room for metadata besides. (An OpenEXR file with
# many more channels than those it uses needs a higher pixel limit.)
_BYTES_PER_PIXEL = 32
_METADATA_BYTES = 64 * 2**20


def check_pixels(name, width, height, max_pixels) -> None:
    """Raise an `ImageError` if `width * height` is more than `max_pixels`.

    `max_pixels=None` means no limit.
    """
    check_pixel_count(name, f"{width}x{height}", width * height, max_pixels)


def check_pixel_count(name, described, pixels, max_pixels) -> None:
    """As `check_pixels`, for `pixels` in all; `described` (may be empty) says what
    they are, e.g. `"3 parts"`."""
    if max_pixels is not None and pixels > max_pixels:
        count = f"{described} = {pixels:,}" if described else f"{pixels:,}"
        raise image_error(
            name, f"{count} pixels is more than --max-pixels {max_pixels:,}"
        )


def max_bytes(max_pixels) -> int | None:
    """The largest file, in bytes, accepted under `max_pixels` (`None`: no limit)."""
    if max_pixels is None:
        return None
    return _BYTES_PER_PIXEL * max_pixels + _METADATA_BYTES


def open_regular_file(name, max_pixels):
    """Open `name` for binary reading if it is a regular file of a sane size.

    **Returns:**

    `(file, size)`: the open file object (the caller closes it) and its size in bytes.

    **Raises:**

    `ImageError` if the file does not exist or cannot be opened, is a folder, a
    device, a pipe or a socket, is empty, or is larger than `max_bytes(max_pixels)`.
    """
    try:
        # O_NONBLOCK: opening a pipe with no writer would otherwise wait forever.
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise image_error(name, "no such file") from None
    except OSError as exc:
        raise image_error(name, f"cannot read ({exc.strerror or exc})") from None
    try:
        info = os.fstat(fd)
        _check_kind(name, info.st_mode)
        limit = max_bytes(max_pixels)
        if limit is not None and info.st_size > limit:
            raise image_error(
                name,
                f"file is {_mebibytes(info.st_size)}, more than the "
                f"{_mebibytes(limit)} allowed with --max-pixels {max_pixels:,}",
            )
        if info.st_size == 0:
            raise image_error(name, "empty file")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb"), info.st_size
    except BaseException:
        os.close(fd)
        raise


def _check_kind(name, mode) -> None:
    if stat.S_ISREG(mode):
        return
    if stat.S_ISDIR(mode):
        raise image_error(name, "is a folder, not an image")
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        kind = "a device"
    elif stat.S_ISFIFO(mode):
        kind = "a pipe"
    elif stat.S_ISSOCK(mode):
        kind = "a socket"
    else:
        kind = "a special file"
    raise image_error(name, f"is {kind}, not a regular file")


def _mebibytes(size) -> str:
    return f"{size / 2**20:,.0f} MiB"


def read_at_most(name, file, size) -> bytes:
    """The rest of `file`, which must be at most `size` bytes (its `fstat` size).

    A file that grows while it is read is cut off at `size + 1` bytes and refused,
    so no read is unbounded.
    """
    data = file.read(size + 1)
    if len(data) > size:
        raise image_error(name, "file grew while it was read")
    return data


@contextlib.contextmanager
def decoding(name):
    """Turn a `MemoryError` raised in the block into an `ImageError` naming `name`."""
    try:
        yield
    except MemoryError:
        raise image_error(name, "runs out of memory while decoding") from None
