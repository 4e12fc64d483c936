"""OpenEXR: reading (half, float and uint channels, as linear float32) and writing.

The image size is read from the header's `dataWindow` by a small parser of its own,
so that a file is measured against the pixel limit before the library allocates.
"""

import re
import struct

import numpy as np

from .errors import image_error
from .limits import check_pixel_count, check_pixels, decoding
from .loaded import LoadedImage, from_floats
from .native_output import captured_output

MAGIC = b"\x76\x2f\x31\x01"
_MULTIPART = 0x1000  # version-field flag: several headers, ended by an empty one
_MAX_NAME = 255  # attribute and type names, with the long-names flag
_MAX_PARTS = 10_000


def read_exr(name, file, size, colorspace, saturation, max_pixels) -> LoadedImage:
    """Read the OpenEXR file open as `file` (`size` bytes); see `read_image`."""
    if colorspace == "srgb":
        raise image_error(
            name, "OpenEXR files are linear; colorspace 'srgb' does not apply"
        )
    windows = _data_windows(name, file, size)
    if len(windows) == 1:
        check_pixels(name, *windows[0], max_pixels)
    else:
        total = sum(width * height for width, height in windows)
        check_pixel_count(name, f"{len(windows)} parts", total, max_pixels)
    try:
        import OpenEXR
    except ImportError:
        raise image_error(name, "reading OpenEXR needs the OpenEXR package") from None
    with decoding(name):
        channels = _read_channels(name, OpenEXR)
        return _from_channels(name, channels, saturation)


def _data_windows(name, file, size) -> list[tuple[int, int]]:
    """`(width, height)` of each part, from the headers' `dataWindow` attributes."""
    file.seek(0)
    start = file.read(8)
    if len(start) < 8:
        raise image_error(name, "truncated OpenEXR file (unexpected end of data)")
    (version,) = struct.unpack("<I", start[4:])
    windows = []
    while len(windows) < _MAX_PARTS:
        window = _header_window(name, file, size, first=not windows)
        if window is None:  # the empty header that ends a multi-part file
            break
        windows.append(window)
        if not version & _MULTIPART:
            break
    if not windows:
        raise image_error(name, "corrupt OpenEXR file (no header)")
    for width, height in windows:
        if width <= 0 or height <= 0:
            raise image_error(name, "image has zero width or height")
    return windows


def _header_window(name, file, size, first) -> tuple[int, int] | None:
    """The `dataWindow` size of the header at the file's position; `None` if empty."""
    window = None
    while True:
        attribute = _cstring(name, file)
        if not attribute:
            if window is None and not first:
                return None
            break
        _cstring(name, file)  # the type name
        length = file.read(4)
        if len(length) < 4:
            raise image_error(name, "truncated OpenEXR file (unexpected end of data)")
        (length,) = struct.unpack("<i", length)
        if length < 0:
            raise image_error(name, "corrupt OpenEXR file (bad header)")
        if file.tell() + length > size:
            raise image_error(name, "truncated OpenEXR file (unexpected end of data)")
        if attribute == b"dataWindow" and length == 16:
            x_min, y_min, x_max, y_max = struct.unpack("<4i", file.read(16))
            window = (x_max - x_min + 1, y_max - y_min + 1)
        else:
            file.seek(length, 1)
    if window is None:
        raise image_error(name, "corrupt OpenEXR file (no dataWindow in its header)")
    return window


def _cstring(name, file) -> bytes:
    """A NUL-terminated name from `file`, at most `_MAX_NAME` bytes."""
    text = bytearray()
    while True:
        byte = file.read(1)
        if not byte:
            raise image_error(name, "truncated OpenEXR file (unexpected end of data)")
        if byte == b"\0":
            return bytes(text)
        text += byte
        if len(text) > _MAX_NAME:
            raise image_error(name, "corrupt OpenEXR file (bad header)")


def _read_channels(name, OpenEXR) -> dict[str, np.ndarray]:
    try:
        with (
            captured_output() as output,
            OpenEXR.File(name, separate_channels=True) as exr,
        ):
            # A damaged file can open with no parts, the error only printed.
            channels = {} if not exr.parts else exr.channels()
            channels = {key: ch.pixels for key, ch in channels.items()}
        problem = None if channels else "no pixel data"
    except MemoryError:
        raise
    except Exception as exc:  # the bindings raise bare RuntimeError and others
        problem = str(exc)
    if problem is not None:
        code = re.search(r"\bEXR_ERR_\w+", "".join(output))
        detail = code.group(0) if code else problem
        if detail.startswith("Unable to open"):  # it names the file again
            detail = "cannot read its header"
        raise image_error(name, f"truncated or corrupt OpenEXR file ({detail})")
    return channels


def _from_channels(name, channels, saturation) -> LoadedImage:
    if all(key in channels for key in "RGB"):
        keys = ["R", "G", "B"]
    elif "Y" in channels:
        keys = ["Y"]
    else:
        found = ", ".join(sorted(channels)) or "none"
        raise image_error(name, f"no R, G, B or Y channels (found: {found})")
    if "A" in channels:
        keys.append("A")
    planes = [np.asarray(channels[key]) for key in keys]
    if len({plane.shape for plane in planes}) != 1 or planes[0].ndim != 2:
        raise image_error(name, "subsampled channels are not supported")
    if 0 in planes[0].shape:
        raise image_error(name, "image has zero width or height")
    return from_floats(name, np.stack(planes, axis=-1), "linear", saturation)


def write_exr(tmp, image) -> None:
    """Write float32 `(H, W, 3)` to `tmp` as ZIP-compressed scanline OpenEXR."""
    import OpenEXR

    channels = {key: np.ascontiguousarray(image[..., i]) for i, key in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    # As when reading, keep the library's own messages off the terminal.
    with captured_output(), OpenEXR.File(header, channels) as exr:
        exr.write(tmp)
