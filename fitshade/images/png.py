"""PNG: reading at the file's full precision (pypng), writing 8/16-bit RGB.

Reading takes 1/2/4/8/16-bit greyscale, 8/16-bit RGB, with or without alpha, and
palette images. (imageio/Pillow would quietly turn 16-bit RGB into 8 bits.) The
colour space comes from the `sRGB`, `iCCP` and `gAMA` chunks.

The reader's stages are public so that they can be checked one against another:
`header_size` (the IHDR's size, read before anything is decoded), `chunks_of`
(framing and CRCs), `decode_fast` (libpng through OpenCV, where it applies) and
`decode_pure` (pypng, the reference).
"""

import io
import itertools
import struct
import warnings
import zlib

import numpy as np

from . import opencv_png
from .errors import image_error
from .limits import check_pixels, decoding, read_at_most
from .loaded import LoadedImage, from_codes
from .srgb import srgb_encode

SIGNATURE = b"\x89PNG\r\n\x1a\n"
# gAMA stores gamma x 100000; PNG writers round 1.0 differently, so allow a little.
_GAMMA_ONE = 100000
_GAMMA_TOLERANCE = 100
IHDR_END = len(SIGNATURE) + 8 + 13


def read_png(name, file, size, colorspace, max_pixels) -> LoadedImage:
    """Read the PNG open as `file` (`size` bytes); see `read_image`."""
    file.seek(0)
    width, height = header_size(name, file.read(IHDR_END))
    if width == 0 or height == 0:
        raise image_error(name, f"image has zero width or height ({width}x{height})")
    check_pixels(name, width, height, max_pixels)
    file.seek(0)
    data = read_at_most(name, file, size)
    chunks = chunks_of(name, data)
    if colorspace == "auto":
        colorspace = _colorspace(chunks)
    with decoding(name):
        samples, bits = (decode_fast(data, chunks)
                         or decode_pure(name, _bounded(name, chunks), width, height))
        return from_codes(name, samples, bits, colorspace)


def header_size(name, head) -> tuple[int, int]:
    """`(width, height)` from the IHDR chunk at the start of `head`."""
    if len(head) < IHDR_END:
        raise image_error(name, "truncated PNG (unexpected end of data)")
    length, ctype = struct.unpack(">I4s", head[8:16])
    if ctype != b"IHDR" or length != 13:
        raise image_error(name, "corrupt PNG (no IHDR chunk first)")
    return struct.unpack(">II", head[16:24])


def chunks_of(name, data) -> list[tuple[bytes, bytes]]:
    """The `(type, body)` chunks of a PNG up to IEND, checking framing and CRCs.

    Both decoders check CRCs too, but libpng only warns of a bad one in an ancillary
    chunk (and the colour space is read from those): checked here, every file is
    accepted or refused alike by both.
    """
    chunks = []
    pos = len(SIGNATURE)
    while True:
        if pos + 8 > len(data):
            raise image_error(name, "truncated PNG (unexpected end of data)")
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        if length > 2**31 - 1:
            raise image_error(name, f"corrupt PNG (chunk length {length} too large)")
        end = pos + 8 + length + 4
        if end > len(data):
            raise image_error(name, "truncated PNG (unexpected end of data)")
        body = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[end - 4 : end])
        if crc != zlib.crc32(body, zlib.crc32(ctype)):
            kind = ctype.decode("latin-1")
            raise image_error(name, f"corrupt PNG (CRC error in the {kind!r} chunk)")
        chunks.append((ctype, body))
        pos = end
        if ctype == b"IEND":
            return chunks


def _colorspace(chunks) -> str:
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


def decode_fast(data, chunks) -> tuple[np.ndarray, int] | None:
    """As `decode_pure`, through OpenCV where it applies; `None` where it does not."""
    if any(ctype == b"tRNS" for ctype, _ in chunks):
        return None
    width, height, bits, colour_type = struct.unpack(">IIBB", chunks[0][1][:10])
    samples = opencv_png.decode(data, width, height, bits, colour_type)
    return None if samples is None else (samples, bits)


_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4),
          (1, 0, 2, 2), (0, 1, 1, 2))  # x start, y start, x step, y step


def _inflated_size(header) -> int:
    """The bytes of filtered scanlines that the IHDR `header` allows."""
    width, height, bits, colour_type, _, _, interlace = struct.unpack(">IIBBBBB",
                                                                       header[:13])
    channels = _CHANNELS.get(colour_type, 4)
    passes = _ADAM7 if interlace else ((0, 0, 1, 1),)
    total = 0
    for x0, y0, dx, dy in passes:
        columns = max(0, -(-(width - x0) // dx))
        rows = max(0, -(-(height - y0) // dy))
        if columns and rows:
            total += rows * (1 + -(-(columns * channels * bits) // 8))
    return total


def _bounded(name, chunks) -> bytes:
    """The PNG of `chunks` with its image data inflated no further than the header
    allows (a small header must not let a long stream inflate: a decompression
    bomb), stored again uncompressed for the decoder."""
    limit = _inflated_size(chunks[0][1])
    inflate = zlib.decompressobj()
    parts, size = [], 0
    try:
        for ctype, body in chunks:
            if ctype != b"IDAT" or size > limit:
                continue
            # Input is fed in slices, so that the output of each call, whose size
            # is bounded, is all that a slice can produce.
            for start in range(0, len(body), 2**16):
                piece = inflate.decompress(body[start : start + 2**16],
                                           limit + 1 - size)
                parts.append(piece)
                size += len(piece)
                if size > limit:
                    break
                while inflate.unconsumed_tail and size <= limit:
                    piece = inflate.decompress(inflate.unconsumed_tail,
                                               limit + 1 - size)
                    parts.append(piece)
                    size += len(piece)
                if size > limit:
                    break
    except zlib.error as exc:
        raise image_error(name, f"corrupt PNG ({exc})") from None
    raw = b"".join(parts)[:limit]
    rest = b"".join(chunk(ctype, body) for ctype, body in chunks
                    if ctype not in (b"IDAT", b"IEND") and ctype != b"IHDR")
    return (SIGNATURE + chunk(b"IHDR", chunks[0][1]) + rest
            + chunk(b"IDAT", zlib.compress(raw, 0)) + chunk(b"IEND", b""))


def decode_pure(name, data, width, height) -> tuple[np.ndarray, int]:
    """Integer samples `(H, W, C)` and their bit depth, palettes and tRNS applied."""
    import png

    # `read`, not `asDirect`: asDirect shifts samples down to an sBIT depth, which
    # would change the top code value; palettes and tRNS are handled below instead.
    reader = png.Reader(bytes=data)
    try:
        # pypng warns (e.g. of a missing PLTE) before it fails; the failure is what
        # gets reported.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, _, rows, info = reader.read()
            # Rows past the height are not decoded: libpng (and so OpenCV) ignores
            # them too, and a small header must not let a long stream inflate.
            rows = itertools.islice(rows, height)
            rows = [np.asarray(row, dtype=np.uint16) for row in rows]
    except (png.Error, zlib.error, struct.error, ValueError, IndexError) as exc:
        raise image_error(name, f"corrupt PNG ({exc})") from None
    planes = info["planes"]
    if len(rows) < height or any(row.size != width * planes for row in rows):
        raise image_error(name, "truncated PNG (image data ends early)")
    samples = np.stack(rows).reshape(height, width, planes)
    bits = info["bitdepth"]

    if reader.colormap:
        if "palette" not in info:
            raise image_error(name, "corrupt PNG (palette image without a PLTE chunk)")
        palette = np.asarray(info["palette"], dtype=np.uint16)
        if samples.max() >= len(palette):
            raise image_error(name, "corrupt PNG (palette index out of range)")
        samples = palette[samples[..., 0]]
        bits = 8
    elif "transparent" in info and not info["alpha"]:
        key = np.asarray(info["transparent"], dtype=np.uint16)
        opaque = np.any(samples != key, axis=-1, keepdims=True)
        samples = np.concatenate([samples, opaque * np.uint16(2**bits - 1)], axis=-1)
    return samples, bits


def chunk(ctype, body) -> bytes:
    """One PNG chunk: length, type, body and CRC."""
    crc = zlib.crc32(body, zlib.crc32(ctype))
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", crc)


def encode_png(image, bits, colorspace) -> bytes:
    """PNG bytes for finite linear `(H, W, 3)` values; see `write_image`."""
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
    pos = IHDR_END + 4
    gamma = 45455 if colorspace == "srgb" else _GAMMA_ONE
    extra = chunk(b"gAMA", struct.pack(">I", gamma))
    if colorspace == "srgb":
        # Rendering intent 0, perceptual.
        extra = chunk(b"sRGB", b"\x00") + extra
    return data[:pos] + extra + data[pos:]
