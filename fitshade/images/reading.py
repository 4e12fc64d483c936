"""`read_image`: find a file's format from its first bytes and read it."""

import operator
import os

from . import exr, png
from .errors import ImageError, image_error
from .limits import DEFAULT_MAX_PIXELS, open_regular_file
from .loaded import LoadedImage
from .other import read_other

COLORSPACES = ("auto", "srgb", "linear")
"""The values `read_image` takes for `colorspace`."""


def read_image(
    path, colorspace="auto", *, saturation=None, max_pixels=DEFAULT_MAX_PIXELS
) -> LoadedImage:
    """Read an image file into linear float32 RGB.

    **Arguments:**

    - `path`: the file. Its format is found from its first bytes, not its name: PNG
      and OpenEXR by their signatures, anything else through imageio's Pillow plugin
      (JPEG, TIFF, WebP, BMP, ...).
    - `colorspace`: `"auto"`, `"srgb"` or `"linear"`, how integer code values map to
      linear ones. `"auto"` decides from the file: for PNG an `sRGB` or `iCCP` chunk
      means sRGB, a `gAMA` chunk of 1.0 means linear and any other `gAMA` sRGB (the
      exact sRGB curve is used, not the stated power), no such chunk sRGB; OpenEXR and
      other float data are linear; other integer formats are sRGB. OpenEXR is always
      linear, and asking for `"srgb"` there is an error.
    - `saturation`: for float files only, the level at or above which a channel counts
      as clipped; `None` marks nothing clipped.
    - `max_pixels`: the most pixels (width x height, all parts of a multi-part
      OpenEXR together) a file may hold, checked from its header before any pixel
      is decoded; it also bounds the file's size in bytes (see `limits.max_bytes`).
      `None` means no limit.

    **Returns:**

    A `LoadedImage`.

    **Raises:**

    `ImageError` for an unknown `colorspace` or a bad `max_pixels`, and for every
    problem with the file: it does not exist, is a folder, a device or a pipe, is
    empty, too large, truncated or corrupt, is not the format its name says, has zero
    width or height, holds NaN or inf or samples that are not real numbers, or cannot
    be decoded (running out of memory included).
    """
    if colorspace not in COLORSPACES:
        choices = ", ".join(COLORSPACES)
        raise ImageError(f"unknown colorspace {colorspace!r} (choose one of {choices})")
    max_pixels = _checked_limit(max_pixels)
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    file, size = open_regular_file(name, max_pixels)
    with file:
        head = file.read(8)
        if head.startswith(png.SIGNATURE):
            return png.read_png(name, file, size, colorspace, max_pixels)
        if head.startswith(exr.MAGIC) and len(head) == 8:
            return exr.read_exr(name, file, size, colorspace, saturation, max_pixels)
    # A lone first byte proves little; from two on, a cut-off signature is a cut file.
    if len(head) >= 2 and png.SIGNATURE.startswith(head):
        raise image_error(name, "truncated PNG (unexpected end of data)")
    if len(head) >= 2 and (exr.MAGIC.startswith(head) or head.startswith(exr.MAGIC)):
        raise image_error(name, "truncated OpenEXR file (unexpected end of data)")
    ext = os.path.splitext(name)[1].lower()
    if ext == ".png":
        raise image_error(name, "not a PNG file")
    if ext == ".exr":
        raise image_error(name, "not an OpenEXR file")
    return read_other(name, colorspace, saturation, max_pixels)


def _checked_limit(max_pixels) -> int | None:
    if max_pixels is None:
        return None
    try:
        limit = operator.index(max_pixels)
    except TypeError:
        limit = 0
    if isinstance(max_pixels, bool) or limit < 1:
        raise ImageError(
            f"max_pixels must be a positive whole number, not {max_pixels!r}"
        )
    return limit
