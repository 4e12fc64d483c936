"""What a hostile caller of the library and the readers may try: decompression
bombs, arguments the library must refuse at the call, rendering and sampling that
would not fit in memory."""

import io
import struct
import tracemalloc
import zlib

import numpy as np
import png as pypng
import pytest

from fitshade.images import read_image
from fitshade.images.png import SIGNATURE, _chunk

# ------------------------------------------------------------------- PNG bombs


def _bomb(width, height, inflated, transparent, interlace=0) -> bytes:
    """A PNG whose header says `width` x `height` and whose image data inflates to
    `inflated` zero bytes (far more than the header allows)."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, interlace)
    key = [_chunk(b"tRNS", bytes(6))] if transparent else []
    data = zlib.compress(bytes(inflated), 9)
    return b"".join([SIGNATURE, _chunk(b"IHDR", header), *key, _chunk(b"IDAT", data),
                     _chunk(b"IEND", b"")])


@pytest.mark.parametrize("transparent, interlace", [(False, 0), (True, 0), (True, 1)])
def test_a_png_bomb_inflates_no_further_than_its_header(tmp_path, transparent,
                                                        interlace):
    """A 64x64 header over 64 MiB of image data: read as the header says (the
    data past it ignored, as libpng does), holding a small part of that memory."""
    path = tmp_path / "bomb.png"
    path.write_bytes(_bomb(64, 64, 2**26, transparent, interlace))
    tracemalloc.start()
    try:
        image = read_image(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert image.shape == (64, 64)
    assert peak < 2**23, peak
    np.testing.assert_array_equal(image.linear, 0)


@pytest.mark.parametrize("bits", [8, 16])
def test_interlaced_transparent_png_reads_its_samples(tmp_path, bits):
    """The pure-Python path (taken for a tRNS chunk) with Adam7 passes of odd
    sizes: the samples as written, the key colour transparent."""
    rng = np.random.default_rng(bits)
    samples = rng.integers(0, 2**bits, (13, 17, 3)).astype(np.uint16)
    key = tuple(int(v) for v in samples[5, 7])
    buffer = io.BytesIO()
    pypng.Writer(17, 13, greyscale=False, bitdepth=bits, interlace=True,
                 transparent=key).write(
        buffer, samples.reshape(13, 17 * 3))
    path = tmp_path / "keyed.png"
    path.write_bytes(buffer.getvalue())
    image = read_image(path, "linear")
    top = 2**bits - 1
    np.testing.assert_array_equal(np.rint(image.linear * top), samples)
    np.testing.assert_array_equal(image.coverage == 0,
                                  np.all(samples == key, axis=-1))
