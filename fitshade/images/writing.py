"""`write_image`: linear values to PNG or OpenEXR, written atomically."""

import os

import numpy as np

from .atomic import atomic_write, write_bytes
from .errors import image_error
from .exr import write_exr
from .png import encode_png

SUPPORTED_WRITE = (".png", ".exr")
"""The extensions `write_image` can write; the CLI checks `-o` against it early."""


def write_image(path, linear, *, bits=8, colorspace="srgb") -> None:
    """Write linear values to a PNG or OpenEXR file, chosen by the extension.

    - `.png`: 8- or 16-bit RGB. Values are clipped to [0, 1], encoded if
      `colorspace="srgb"` (with an `sRGB` chunk and the `gAMA` 45455 the PNG spec
      recommends beside it) or stored as they are with `gAMA` 1.0 if `"linear"`, and
      rounded to the nearest code.
    - `.exr`: float32 RGB, linear, ZIP-compressed. `bits` and `colorspace` apply to PNG
      only and are ignored here (they are still checked for valid values).

    The file appears whole or not at all: it is written to a temporary file in the same
    folder and renamed into place; on any failure the temporary file is removed.

    **Arguments:**

    - `path`: the file to write; its folder must exist.
    - `linear`: `(H, W, 3)` (or `(H, W)` grey) linear values, finite.
    - `bits`: 8 or 16 (PNG).
    - `colorspace`: `"srgb"` or `"linear"` (PNG).

    **Raises:**

    `ImageError` for an unsupported extension, a missing folder, a bad array (shape,
    NaN or inf, too large for float32), bad `bits`/`colorspace`, or a failed write.
    """
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    ext = os.path.splitext(name)[1].lower()
    _check_target(name, ext, bits, colorspace)
    image = _checked_array(name, linear)
    if ext == ".png":
        payload = encode_png(image, bits, colorspace)
        atomic_write(name, lambda tmp: write_bytes(tmp, payload))
    else:
        if np.max(np.abs(image)) > np.finfo(np.float32).max:
            raise image_error(name, "image to write has values too large for float32")
        atomic_write(name, lambda tmp: write_exr(tmp, image.astype(np.float32)))


def _check_target(name, ext, bits, colorspace) -> None:
    if ext not in SUPPORTED_WRITE:
        supported = ", ".join(SUPPORTED_WRITE)
        raise image_error(
            name,
            f"cannot write {ext or 'files without an extension'} "
            f"(supported: {supported})",
        )
    if bits not in (8, 16):
        raise image_error(name, f"bits must be 8 or 16, not {bits!r}")
    if colorspace not in ("srgb", "linear"):
        raise image_error(
            name, f"colorspace must be 'srgb' or 'linear', not {colorspace!r}"
        )
    folder = os.path.dirname(name) or "."
    if not os.path.exists(folder):
        raise image_error(name, f"folder {folder} does not exist")
    if not os.path.isdir(folder):
        raise image_error(name, f"{folder} is not a folder")
    if os.path.isdir(name):
        raise image_error(name, "is a folder")


def _checked_array(name, linear) -> np.ndarray:
    """`linear` as a finite float64 `(H, W, 3)` array, or an `ImageError`."""
    image = np.asarray(linear)
    if not (
        np.issubdtype(image.dtype, np.floating)
        or np.issubdtype(image.dtype, np.integer)
        or image.dtype == np.bool_
    ):
        raise image_error(name, f"cannot write an array of {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise image_error(name, f"expected an (H, W, 3) array, got shape {image.shape}")
    if 0 in image.shape:
        raise image_error(name, f"image has zero width or height (shape {image.shape})")
    image = image.astype(np.float64)
    if not np.all(np.isfinite(image)):
        raise image_error(name, "image to write contains NaN or inf")
    return image
