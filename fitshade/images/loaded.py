"""`LoadedImage`, and how decoded samples become one (linear, clipped, coverage)."""

import dataclasses
import functools

import numpy as np

from .errors import image_error
from .srgb import srgb_decode


@dataclasses.dataclass(frozen=True, eq=False)
class LoadedImage:
    """An image as read from a file.

    **Fields:**

    - `linear`: `(H, W, 3)` float32 linear values. Greyscale files give three equal
      channels. Colour is as stored: straight (not premultiplied) for PNG, as the file
      holds it for OpenEXR (which is normally premultiplied).
    - `clipped`: `(H, W)` bool, true where any colour channel is at the file's top code
      value (255 for 8 bit, 65535 for 16 bit, `2**bits - 1` in general). Float files
      have no top code: none is clipped unless `read_image` was given a `saturation`
      level, in which case a pixel is clipped where any channel is `>= saturation`.
    - `coverage`: `(H, W)` float32 in [0, 1], the file's alpha channel (a PNG `tRNS`
      colour counts as alpha 0 for that colour); `None` when the file has no alpha.
    - `bits`: the integer sample depth (8 or 16; 1, 2 or 4 for low-depth greyscale
      PNGs; 8 for palette images), `None` for float files.
    - `colorspace`: `"srgb"` or `"linear"`, the one actually used to decode.
    - `path`: the path the image was read from, as given.
    """

    linear: np.ndarray
    clipped: np.ndarray
    coverage: np.ndarray | None
    bits: int | None
    colorspace: str
    path: str

    @property
    def shape(self) -> tuple[int, int]:
        """`(height, width)`."""
        return self.linear.shape[:2]


def _split(samples):
    """Colour `(H, W, 3)` and alpha `(H, W)` or `None` from 1 to 4 channels."""
    channels = samples.shape[-1]
    colour = samples[..., : 3 if channels >= 3 else 1]
    alpha = samples[..., -1] if channels in (2, 4) else None
    if colour.shape[-1] == 1:
        colour = np.repeat(colour, 3, axis=-1)
    return colour, alpha


def from_codes(name, samples, bits, colorspace) -> LoadedImage:
    """An image from integer samples `(H, W, C)` of depth `bits` (at most 16).

    C is 1 (grey), 2 (grey, alpha), 3 (RGB) or 4 (RGB, alpha).
    """
    top = 2**bits - 1
    colour, alpha = _split(samples)
    linear = _code_table(bits, colorspace)[colour]
    coverage = None if alpha is None else (alpha / top).astype(np.float32)
    return LoadedImage(
        linear=linear,
        clipped=_any_channel(colour, lambda channel: channel == top),
        coverage=coverage,
        bits=bits,
        colorspace=colorspace,
        path=name,
    )


def _any_channel(colour, test) -> np.ndarray:
    """`(H, W)` bool: `test` holds for any of the three channels of `colour`.

    Channel by channel: NumPy reduces a last axis of length 3 slowly.
    """
    found = test(colour[..., 0])
    found |= test(colour[..., 1])
    found |= test(colour[..., 2])
    return found


@functools.cache
def _code_table(bits, colorspace) -> np.ndarray:
    """float32 linear value of each code value: exact, and fast for large images.

    Kept (read-only) between calls: 16-bit sRGB's 65,536 powers would otherwise cost
    more than decoding a small file.
    """
    levels = np.arange(2**bits, dtype=np.float64) / (2**bits - 1)
    table = srgb_decode(levels) if colorspace == "srgb" else levels
    table = table.astype(np.float32)
    table.flags.writeable = False
    return table


def from_floats(name, values, colorspace, saturation) -> LoadedImage:
    """An image from real samples `(H, W, C)`, C as for `from_codes`.

    Any real dtype is taken (float16 and integers are converted to float32);
    complex, object and string samples are an `ImageError`.
    """
    values = np.asarray(values)
    _check_real(name, values.dtype)
    if not np.all(np.isfinite(values)):
        raise image_error(name, "contains NaN or inf")
    # A float64 beyond float32's range would silently become inf.
    with np.errstate(over="ignore"):
        values = values.astype(np.float32)
    if not np.all(np.isfinite(values)):
        raise image_error(name, "has values too large for float32")
    colour, alpha = _split(values)
    if colorspace == "srgb":
        colour = srgb_decode(colour)
    else:
        colorspace = "linear"
    if saturation is None:
        clipped = np.zeros(colour.shape[:2], dtype=bool)
    else:
        clipped = _any_channel(colour, lambda channel: channel >= saturation)
    coverage = None if alpha is None else np.clip(alpha, 0, 1)
    return LoadedImage(
        linear=np.ascontiguousarray(colour, dtype=np.float32),
        clipped=clipped,
        coverage=coverage,
        bits=None,
        colorspace=colorspace,
        path=name,
    )


def from_array(name, array, colorspace, saturation) -> LoadedImage:
    """An image from a decoder's array `(H, W)` or `(H, W, C)` of any dtype.

    bool, uint8 and uint16 are integer codes (1, 8 and 16 bits; `"auto"` means
    sRGB); floating arrays are values (`"auto"` means linear); anything else is
    an `ImageError`.
    """
    array = np.asarray(array)
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[-1] not in (1, 2, 3, 4):
        raise image_error(name, f"unsupported image layout (array shape {array.shape})")
    if 0 in array.shape[:2]:
        raise image_error(name, "image has zero width or height")
    codes = "srgb" if colorspace == "auto" else colorspace
    if array.dtype == np.bool_:
        return from_codes(name, array.astype(np.uint8), 1, codes)
    if array.dtype in (np.uint8, np.uint16):
        return from_codes(name, array, 8 * array.dtype.itemsize, codes)
    if np.issubdtype(array.dtype, np.floating):
        return from_floats(name, array, colorspace, saturation)
    raise image_error(name, f"unsupported sample type {_describe(array.dtype)}")


def _check_real(name, dtype) -> None:
    if not (np.issubdtype(dtype, np.floating) or np.issubdtype(dtype, np.integer)):
        raise image_error(name, f"unsupported sample type {_describe(dtype)}")


def _describe(dtype) -> str:
    if dtype.kind == "c":
        return f"{dtype} (complex values)"
    if dtype.kind in "OSUV":
        return f"{dtype} (not numbers)"
    return str(dtype)
