"""Fast PNG decoding through OpenCV's libpng, where OpenCV is installed.

pypng (pure Python) stays the reference and the fallback. This path takes only the
files it decodes exactly as pypng's `read` does: 8- and 16-bit greyscale, grey with
alpha, RGB and RGBA, without a `tRNS` chunk (palettes, low bit depths and tRNS go to
pypng). Any file it cannot decode also goes to pypng, whose message is the one
reported. So the two paths accept the same files, but for one kind of damage: libpng
stops reading once it has the last row, so it does not see a damaged stream past it
where pypng, which inflates whole chunks, does.
"""

import functools

import numpy as np

from .native_output import quiet_native_output

# PNG colour type -> samples per pixel.
_PLANES = {0: 1, 2: 3, 4: 2, 6: 4}


@functools.cache
def _opencv():
    try:
        import cv2
    except ImportError:
        return None
    return cv2


def available() -> bool:
    """Whether OpenCV can be imported."""
    return _opencv() is not None


def decode(data, width, height, bits, colour_type) -> np.ndarray | None:
    """Samples `(H, W, C)` in the file's channel order, as pypng reads them.

    **Returns:**

    A uint8 (8-bit) or uint16 (16-bit) array (a view, possibly not contiguous), or
    `None` where this path does not apply
    (no OpenCV, a layout it does not take) or the file does not decode.
    """
    cv2 = _opencv()
    if cv2 is None or bits not in (8, 16) or colour_type not in _PLANES:
        return None
    planes = _PLANES[colour_type]
    # libpng prints its warnings and errors to stderr itself.
    with quiet_native_output():
        try:
            array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            return None
    if array is None:
        return None
    if array.ndim == 2:
        array = array[..., None]
    elif array.shape[-1] == 3:
        array = array[..., ::-1]  # OpenCV's BGR
    elif array.shape[-1] == 4:
        # BGRA; grey with alpha comes back expanded to it, B = G = R.
        array = array[..., [0, 3] if planes == 2 else [2, 1, 0, 3]]
    dtype = np.uint8 if bits == 8 else np.uint16
    if array.shape != (height, width, planes) or array.dtype != dtype:
        return None
    return array
