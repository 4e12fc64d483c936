"""A small PNG encoder, independent of pypng and Pillow.

It exists so that fitshade's reader (pypng) is tested against files from another
writer. It writes only what the tests need: 8- or 16-bit greyscale or RGB, no
interlacing, filter type 0 on every row, and the colour-space chunks sRGB and gAMA.
The module is not called `png` so that it can never shadow pypng's `png`.
"""

import os
import struct
import zlib

import numpy as np

from ._types import Codes

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# libpng splits the image data into several IDAT chunks; doing the same checks that a
# reader joins them.
_IDAT_BYTES = 1 << 16
# PNG stores gamma times 100000; 45455 is what the PNG spec pairs with an sRGB chunk.
_SRGB_GAMA = 45455


def write_png(
    path: str | os.PathLike,
    pixels: Codes,
    *,
    srgb: bool = True,
    gamma: float | None = None,
    untagged: bool = False,
) -> None:
    """Write integer codes to a PNG file, at the bit depth of their dtype.

    **Arguments:**

    - `path`: the file to write.
    - `pixels`: `uint8` or `uint16` codes of shape `(height, width)` (greyscale) or
      `(height, width, 3)` (RGB). Samples are stored big-endian, as PNG requires.
    - `srgb`: write an sRGB chunk (rendering intent 0, perceptual) and gAMA 0.45455,
      as the PNG spec recommends. When False, write only a gAMA chunk.
    - `gamma`: the gAMA value when `srgb` is False: the exponent that the encoder
      applied, so 1.0 (the default) marks the file as linear, 1/2.2 as a 2.2 power.
    - `untagged`: write neither chunk; readers then assume sRGB.
    """
    pixels = np.asarray(pixels)
    depths = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}
    if pixels.dtype not in depths:
        raise ValueError(f"pixels must be uint8 or uint16, got {pixels.dtype}")
    if pixels.ndim == 2:
        colour_type = 0
    elif pixels.ndim == 3 and pixels.shape[2] == 3:
        colour_type = 2
    else:
        raise ValueError(f"pixels must be (H, W) or (H, W, 3), got {pixels.shape}")
    if srgb and gamma is not None:
        raise ValueError(
            "an sRGB chunk fixes gAMA at 0.45455; give gamma= only with srgb=False"
        )
    height, width = pixels.shape[:2]
    if width < 1 or height < 1:
        raise ValueError(f"cannot write an empty image of shape {pixels.shape}")

    chunks = [
        (
            b"IHDR",
            struct.pack(
                ">IIBBBBB", width, height, depths[pixels.dtype], colour_type, 0, 0, 0
            ),
        )
    ]
    if untagged:
        pass
    elif srgb:
        chunks.append((b"sRGB", bytes([0])))
        chunks.append((b"gAMA", struct.pack(">I", _SRGB_GAMA)))
    else:
        value = 1.0 if gamma is None else gamma
        if not 0 < value < 42949:
            raise ValueError(f"gamma must be in (0, 42949), got {gamma!r}")
        chunks.append((b"gAMA", struct.pack(">I", round(value * 100000))))

    rows = pixels.astype(pixels.dtype.newbyteorder(">")).reshape(height, -1)
    # Each scanline starts with its filter-type byte, 0 (None).
    scanlines = np.concatenate(
        [np.zeros((height, 1), np.uint8), rows.view(np.uint8)], axis=1
    )
    data = zlib.compress(scanlines.tobytes(), 9)
    for start in range(0, len(data), _IDAT_BYTES):
        chunks.append((b"IDAT", data[start : start + _IDAT_BYTES]))
    chunks.append((b"IEND", b""))

    with open(path, "wb") as file:
        file.write(_SIGNATURE)
        for kind, body in chunks:
            file.write(struct.pack(">I", len(body)) + kind + body)
            file.write(struct.pack(">I", zlib.crc32(kind + body)))


def read_chunks(path: str | os.PathLike) -> list[tuple[str, bytes]]:
    """List the chunks of a PNG file, checking the signature and every CRC.

    Meant for tests: to see which colour-space chunks a writer put in a file.

    **Returns:**

    `(type, data)` pairs in file order, e.g. `("gAMA", b"\\x00\\x01\\x86\\xa0")`.
    """
    with open(path, "rb") as file:
        content = file.read()
    if not content.startswith(_SIGNATURE):
        raise ValueError(f"{path}: not a PNG file")
    chunks = []
    offset = len(_SIGNATURE)
    while offset < len(content):
        if offset + 12 > len(content):
            raise ValueError(f"{path}: truncated chunk at byte {offset}")
        (length,) = struct.unpack(">I", content[offset : offset + 4])
        kind = content[offset + 4 : offset + 8]
        body = content[offset + 8 : offset + 8 + length]
        crc_bytes = content[offset + 8 + length : offset + 12 + length]
        if len(crc_bytes) != 4:
            raise ValueError(f"{path}: truncated chunk at byte {offset}")
        if struct.unpack(">I", crc_bytes)[0] != zlib.crc32(kind + body):
            raise ValueError(f"{path}: bad CRC in {kind.decode('latin-1')} chunk")
        chunks.append((kind.decode("latin-1"), body))
        offset += 12 + length
    return chunks
