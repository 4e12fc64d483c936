"""Image files: reading and writing, the sRGB curve, the clipped-pixel mask.

NumPy only: the CLI uses this module before JAX is needed, so it imports neither JAX
nor the file-format packages at module level (`png`, `OpenEXR` and `imageio` are
imported inside the functions that use them).

- PNG (found by its signature, whatever the file's name) is read with pypng at the
  file's full precision: 1/2/4/8/16-bit greyscale, 8/16-bit RGB, with or without alpha,
  and palette images. (imageio/Pillow would quietly turn 16-bit RGB into 8 bits.)
- OpenEXR (found by its magic number) is read with the `OpenEXR` package; half and
  float channels come back as float32 and are linear.
- Anything else goes through `imageio.v3.imread`.

Every problem with a file is an `ImageError` whose one-line message starts with the
file's name, so the CLI can print it as it is.
"""

import contextlib
import dataclasses
import io
import os
import re
import secrets
import struct
import sys
import warnings
import zlib

import numpy as np

SUPPORTED_WRITE = (".png", ".exr")
"""The extensions `write_image` can write; the CLI checks `-o` against it early."""

COLORSPACES = ("auto", "srgb", "linear")
"""The values `read_image` takes for `colorspace`."""

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_EXR_MAGIC = b"\x76\x2f\x31\x01"
# gAMA stores gamma x 100000; PNG writers round 1.0 differently, so allow a little.
_GAMMA_ONE = 100000
_GAMMA_TOLERANCE = 100


class ImageError(ValueError):
    """A file could not be read or written; the message is one line naming the file."""


def _fail(path, problem) -> ImageError:
    # Library messages can span lines; the CLI contract wants one.
    problem = " ".join(str(problem).split())
    return ImageError(f"{path}: {problem}")


def _float_array(x) -> np.ndarray:
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    return x


def srgb_encode(linear) -> np.ndarray:
    """Linear values to sRGB-encoded ones (IEC 61966-2-1, the exact piecewise curve).

    **Arguments:**

    - `linear`: an array of any shape. Negative values are clipped to 0; values above 1
      are not clipped (the curve simply continues).

    **Returns:**

    An array of the same shape; floating input keeps its dtype, anything else becomes
    float64.
    """
    x = np.maximum(_float_array(linear), 0)
    # The power is taken of max(x, threshold) so that no branch sees a value it
    # should not (np.where evaluates both).
    power = 1.055 * np.maximum(x, 0.0031308) ** (1 / 2.4) - 0.055
    return np.where(x <= 0.0031308, 12.92 * x, power).astype(x.dtype, copy=False)


def srgb_decode(encoded) -> np.ndarray:
    """sRGB-encoded values to linear ones (IEC 61966-2-1, the exact piecewise curve).

    **Arguments:**

    - `encoded`: an array of any shape, code values scaled to [0, 1]; values outside
      [0, 1] are clipped to it first.

    **Returns:**

    An array of the same shape in [0, 1]; floating input keeps its dtype, anything
    else becomes float64.
    """
    x = np.clip(_float_array(encoded), 0, 1)
    power = ((np.maximum(x, 0.04045) + 0.055) / 1.055) ** 2.4
    return np.where(x <= 0.04045, x / 12.92, power).astype(x.dtype, copy=False)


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


def read_image(path, colorspace="auto", *, saturation=None) -> LoadedImage:
    """Read an image file into linear float32 RGB.

    **Arguments:**

    - `path`: the file. Its format is found from its first bytes, not its name.
    - `colorspace`: `"auto"`, `"srgb"` or `"linear"`, how integer code values map to
      linear ones. `"auto"` decides from the file: for PNG an `sRGB` or `iCCP` chunk
      means sRGB, a `gAMA` chunk of 1.0 means linear and any other `gAMA` sRGB (the
      exact sRGB curve is used, not the stated power), no such chunk sRGB; OpenEXR and
      other float data are linear; other integer formats are sRGB. OpenEXR is always
      linear, and asking for `"srgb"` there is an error.
    - `saturation`: for float files only, the level at or above which a channel counts
      as clipped; `None` marks nothing clipped.

    **Returns:**

    A `LoadedImage`.

    **Raises:**

    `ImageError` for an unknown `colorspace` and for every problem with the file: it
    does not exist, is a folder, is empty, truncated or corrupt, is not the format its
    name says, has zero width or height, holds NaN or inf, or cannot be decoded.
    """
    if colorspace not in COLORSPACES:
        choices = ", ".join(COLORSPACES)
        raise ImageError(f"unknown colorspace {colorspace!r} (choose one of {choices})")
    name = os.fspath(path)
    if isinstance(name, bytes):
        name = os.fsdecode(name)
    data = _read_bytes(name)
    ext = os.path.splitext(name)[1].lower()
    if data.startswith(_PNG_SIGNATURE):
        return _read_png(name, data, colorspace)
    # A lone first byte proves little; from two on, a cut-off signature is a cut file.
    if len(data) >= 2 and _PNG_SIGNATURE.startswith(data):
        raise _fail(name, "truncated PNG (unexpected end of data)")
    if len(data) >= 2 and _EXR_MAGIC.startswith(data):
        raise _fail(name, "truncated OpenEXR file (unexpected end of data)")
    if data.startswith(_EXR_MAGIC):
        if len(data) < 8:
            raise _fail(name, "truncated OpenEXR file (unexpected end of data)")
        return _read_exr(name, colorspace, saturation)
    if ext == ".png":
        raise _fail(name, "not a PNG file")
    if ext == ".exr":
        raise _fail(name, "not an OpenEXR file")
    return _read_other(name, colorspace, saturation)


def _read_bytes(name) -> bytes:
    if os.path.isdir(name):
        raise _fail(name, "is a folder, not an image")
    try:
        with open(name, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise _fail(name, "no such file") from None
    except OSError as exc:
        raise _fail(name, f"cannot read ({exc.strerror or exc})") from None
    if not data:
        raise _fail(name, "empty file")
    return data


def _png_chunks(name, data) -> list[tuple[bytes, bytes]]:
    """The `(type, body)` chunks of a PNG up to IEND, checking only their framing."""
    chunks = []
    pos = len(_PNG_SIGNATURE)
    while True:
        if pos + 8 > len(data):
            raise _fail(name, "truncated PNG (unexpected end of data)")
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        if length > 2**31 - 1:
            raise _fail(name, f"corrupt PNG (chunk length {length} too large)")
        end = pos + 8 + length + 4
        if end > len(data):
            raise _fail(name, "truncated PNG (unexpected end of data)")
        chunks.append((ctype, data[pos + 8 : pos + 8 + length]))
        pos = end
        if ctype == b"IEND":
            return chunks


def _png_colorspace(chunks) -> str:
    types = {ctype for ctype, _ in chunks}
    # sRGB and iCCP take precedence over gAMA (PNG spec, 11.3.3).
    if b"sRGB" in types or b"iCCP" in types:
        return "srgb"
    for ctype, body in chunks:
        if ctype == b"gAMA" and len(body) == 4:
            (gamma,) = struct.unpack(">I", body)
            if abs(gamma - _GAMMA_ONE) <= _GAMMA_TOLERANCE:
                return "linear"
            return "srgb"
    return "srgb"


def _read_png(name, data, colorspace) -> LoadedImage:
    import png

    chunks = _png_chunks(name, data)
    if chunks[0][0] != b"IHDR" or len(chunks[0][1]) != 13:
        raise _fail(name, "corrupt PNG (no IHDR chunk first)")
    width, height = struct.unpack(">II", chunks[0][1][:8])
    if width == 0 or height == 0:
        raise _fail(name, f"image has zero width or height ({width}x{height})")
    if colorspace == "auto":
        colorspace = _png_colorspace(chunks)

    # `read`, not `asDirect`: asDirect shifts samples down to an sBIT depth, which
    # would change the top code value; palettes and tRNS are handled below instead.
    reader = png.Reader(bytes=data)
    try:
        # pypng warns (e.g. of a missing PLTE) before it fails; the failure is what
        # gets reported.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, _, rows, info = reader.read()
            rows = [np.asarray(row, dtype=np.uint16) for row in rows]
    except (png.Error, zlib.error, struct.error, ValueError, IndexError) as exc:
        raise _fail(name, f"corrupt PNG ({exc})") from None
    planes = info["planes"]
    if len(rows) != height or any(row.size != width * planes for row in rows):
        raise _fail(name, "truncated PNG (image data ends early)")
    samples = np.stack(rows).reshape(height, width, planes)
    bits = info["bitdepth"]

    if reader.colormap:
        if "palette" not in info:
            raise _fail(name, "corrupt PNG (palette image without a PLTE chunk)")
        palette = np.asarray(info["palette"], dtype=np.uint16)
        if samples.max() >= len(palette):
            raise _fail(name, "corrupt PNG (palette index out of range)")
        samples = palette[samples[..., 0]]
        bits = 8
    elif "transparent" in info and not info["alpha"]:
        key = np.asarray(info["transparent"], dtype=np.uint16)
        opaque = np.any(samples != key, axis=-1, keepdims=True)
        samples = np.concatenate([samples, opaque * np.uint16(2**bits - 1)], axis=-1)
    return _from_codes(name, samples, bits, colorspace)


def _from_codes(name, samples, bits, colorspace) -> LoadedImage:
    """Integer samples `(H, W, C)`, C = 1 (grey), 2 (grey, alpha), 3 or 4 (+ alpha)."""
    top = 2**bits - 1
    channels = samples.shape[-1]
    colour = samples[..., : 3 if channels >= 3 else 1]
    alpha = samples[..., -1] if channels in (2, 4) else None
    if colour.shape[-1] == 1:
        colour = np.repeat(colour, 3, axis=-1)
    # One table entry per code value: exact, and fast for large images.
    levels = np.arange(top + 1, dtype=np.float64) / top
    table = srgb_decode(levels) if colorspace == "srgb" else levels
    linear = table.astype(np.float32)[colour]
    coverage = None if alpha is None else (alpha / top).astype(np.float32)
    return LoadedImage(
        linear=linear,
        clipped=np.any(colour == top, axis=-1),
        coverage=coverage,
        bits=bits,
        colorspace=colorspace,
        path=name,
    )


def _from_floats(name, values, colorspace, saturation) -> LoadedImage:
    """Float samples `(H, W, C)`, C as for `_from_codes`."""
    values = np.asarray(values, dtype=np.float32)
    if not np.all(np.isfinite(values)):
        raise _fail(name, "contains NaN or inf")
    channels = values.shape[-1]
    colour = values[..., : 3 if channels >= 3 else 1]
    alpha = values[..., -1] if channels in (2, 4) else None
    if colour.shape[-1] == 1:
        colour = np.repeat(colour, 3, axis=-1)
    if colorspace == "srgb":
        colour = srgb_decode(colour)
    else:
        colorspace = "linear"
    if saturation is None:
        clipped = np.zeros(colour.shape[:2], dtype=bool)
    else:
        clipped = np.any(colour >= saturation, axis=-1)
    coverage = None if alpha is None else np.clip(alpha, 0, 1)
    return LoadedImage(
        linear=np.ascontiguousarray(colour, dtype=np.float32),
        clipped=clipped,
        coverage=coverage,
        bits=None,
        colorspace=colorspace,
        path=name,
    )


def _flush_output() -> None:
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):
        pass


@contextlib.contextmanager
def _captured_output():
    """Collect what native code writes to file descriptors 1 and 2 meanwhile.

    The OpenEXR library prints its errors to stderr and a warning to stdout, where
    they would break the CLI's one-line messages and its JSON Lines output.
    Yields a list that holds the collected text once the block has ended.
    """
    import tempfile

    collected = []
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no such descriptors (a detached process): nothing to guard
        yield collected
        return
    sink = tempfile.TemporaryFile()
    python_level = io.StringIO()
    _flush_output()
    try:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        # pybind11 prints through sys.stdout, which need not be descriptor 1.
        with (
            contextlib.redirect_stdout(python_level),
            contextlib.redirect_stderr(python_level),
        ):
            yield collected
    finally:
        _flush_output()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        sink.seek(0)
        collected.append(sink.read().decode(errors="replace"))
        collected.append(python_level.getvalue())
        sink.close()


def _read_exr(name, colorspace, saturation) -> LoadedImage:
    if colorspace == "srgb":
        raise _fail(name, "OpenEXR files are linear; colorspace 'srgb' does not apply")
    try:
        import OpenEXR
    except ImportError:
        raise _fail(name, "reading OpenEXR needs the OpenEXR package") from None
    try:
        with (
            _captured_output() as output,
            OpenEXR.File(name, separate_channels=True) as exr,
        ):
            # A damaged file can open with no parts, the error only printed.
            channels = {} if not exr.parts else exr.channels()
            channels = {key: ch.pixels for key, ch in channels.items()}
        problem = None if channels else "no pixel data"
    except Exception as exc:  # the bindings raise bare RuntimeError and others
        problem = str(exc)
    if problem is not None:
        code = re.search(r"\bEXR_ERR_\w+", "".join(output))
        detail = code.group(0) if code else problem
        if detail.startswith("Unable to open"):  # it names the file again
            detail = "cannot read its header"
        raise _fail(name, f"truncated or corrupt OpenEXR file ({detail})")
    if all(key in channels for key in "RGB"):
        keys = ["R", "G", "B"]
    elif "Y" in channels:
        keys = ["Y"]
    else:
        found = ", ".join(sorted(channels)) or "none"
        raise _fail(name, f"no R, G, B or Y channels (found: {found})")
    if "A" in channels:
        keys.append("A")
    planes = [np.asarray(channels[key]) for key in keys]
    if len({plane.shape for plane in planes}) != 1 or planes[0].ndim != 2:
        raise _fail(name, "subsampled channels are not supported")
    if 0 in planes[0].shape:
        raise _fail(name, "image has zero width or height")
    return _from_floats(name, np.stack(planes, axis=-1), "linear", saturation)


def _read_other(name, colorspace, saturation) -> LoadedImage:
    import imageio.v3 as iio

    try:
        # Plugin deprecation notices and the like are not the user's business, and
        # would break the CLI's one-line error contract on stderr.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            array = np.asarray(iio.imread(name, index=0))
    except Exception as exc:  # imageio's plugins raise many kinds
        message = str(exc)
        if message.startswith("Could not find a backend"):
            # imageio's text goes on about plugins to install; the point is this:
            message = "not an image format that can be read here"
        raise _fail(name, f"unreadable image ({message})") from None
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[-1] not in (1, 2, 3, 4):
        raise _fail(name, f"unsupported image layout (array shape {array.shape})")
    if 0 in array.shape[:2]:
        raise _fail(name, "image has zero width or height")
    if array.dtype == np.bool_:
        return _from_codes(name, array.astype(np.uint8), 1, _auto_srgb(colorspace))
    if array.dtype in (np.uint8, np.uint16):
        bits = 8 * array.dtype.itemsize
        return _from_codes(name, array, bits, _auto_srgb(colorspace))
    if np.issubdtype(array.dtype, np.floating):
        return _from_floats(name, array, colorspace, saturation)
    raise _fail(name, f"unsupported sample type {array.dtype}")


def _auto_srgb(colorspace) -> str:
    return "srgb" if colorspace == "auto" else colorspace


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
    if ext not in SUPPORTED_WRITE:
        supported = ", ".join(SUPPORTED_WRITE)
        raise _fail(
            name,
            f"cannot write {ext or 'files without an extension'} "
            f"(supported: {supported})",
        )
    if bits not in (8, 16):
        raise _fail(name, f"bits must be 8 or 16, not {bits!r}")
    if colorspace not in ("srgb", "linear"):
        raise _fail(name, f"colorspace must be 'srgb' or 'linear', not {colorspace!r}")
    folder = os.path.dirname(name) or "."
    if not os.path.exists(folder):
        raise _fail(name, f"folder {folder} does not exist")
    if not os.path.isdir(folder):
        raise _fail(name, f"{folder} is not a folder")
    if os.path.isdir(name):
        raise _fail(name, "is a folder")

    image = np.asarray(linear)
    if not (
        np.issubdtype(image.dtype, np.floating)
        or np.issubdtype(image.dtype, np.integer)
        or image.dtype == np.bool_
    ):
        raise _fail(name, f"cannot write an array of {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise _fail(name, f"expected an (H, W, 3) array, got shape {image.shape}")
    if 0 in image.shape:
        raise _fail(name, f"image has zero width or height (shape {image.shape})")
    image = image.astype(np.float64)
    if not np.all(np.isfinite(image)):
        raise _fail(name, "image to write contains NaN or inf")

    if ext == ".png":
        payload = _encode_png(image, bits, colorspace)
        _atomic_write(name, lambda tmp: _write_bytes(tmp, payload))
    else:
        if np.max(np.abs(image)) > np.finfo(np.float32).max:
            raise _fail(name, "image to write has values too large for float32")
        _atomic_write(name, lambda tmp: _write_exr(tmp, image.astype(np.float32)))


def _chunk(ctype, body) -> bytes:
    crc = zlib.crc32(body, zlib.crc32(ctype))
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", crc)


def _encode_png(image, bits, colorspace) -> bytes:
    import png

    top = 2**bits - 1
    values = np.clip(image, 0, 1)
    if colorspace == "srgb":
        values = srgb_encode(values)
    codes = np.rint(values * top).astype(np.uint8 if bits == 8 else np.uint16)
    height, width, _ = codes.shape
    buffer = io.BytesIO()
    writer = png.Writer(width, height, greyscale=False, bitdepth=bits)
    writer.write(buffer, codes.reshape(height, width * 3))
    # pypng can write gAMA but not sRGB, so both colour chunks are spliced in here,
    # right after IHDR (they must come before IDAT).
    data = buffer.getvalue()
    pos = len(_PNG_SIGNATURE) + 8 + 13 + 4
    gamma = 45455 if colorspace == "srgb" else _GAMMA_ONE
    extra = _chunk(b"gAMA", struct.pack(">I", gamma))
    if colorspace == "srgb":
        # Rendering intent 0, perceptual.
        extra = _chunk(b"sRGB", b"\x00") + extra
    return data[:pos] + extra + data[pos:]


def _write_bytes(tmp, payload) -> None:
    with open(tmp, "wb") as f:
        f.write(payload)


def _write_exr(tmp, image) -> None:
    import OpenEXR

    channels = {key: np.ascontiguousarray(image[..., i]) for i, key in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    # As when reading, keep the library's own messages off the terminal.
    with _captured_output(), OpenEXR.File(header, channels) as exr:
        exr.write(tmp)


def _atomic_write(name, write) -> None:
    folder, base = os.path.split(name)
    tmp = None
    try:
        # O_EXCL with mode 0o666 gives the usual umask-based permissions, which
        # tempfile.mkstemp (0o600) would not.
        for _ in range(100):
            candidate = os.path.join(folder, f".{base}.{secrets.token_hex(4)}.tmp")
            try:
                fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                continue
            os.close(fd)
            tmp = candidate
            break
        else:
            raise OSError("could not create a temporary file")
        write(tmp)
        os.replace(tmp, name)
        tmp = None
    except OSError as exc:
        raise _fail(name, f"cannot write ({exc.strerror or exc})") from None
    except Exception as exc:  # the OpenEXR bindings raise RuntimeError
        raise _fail(name, f"cannot write ({exc})") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
