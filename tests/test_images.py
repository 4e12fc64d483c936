"""Tests for fitshade.images: file formats at full precision, colour spaces, errors."""

import io
import os
import pathlib
import struct
import subprocess
import sys
import time
import tracemalloc
import zlib

import numpy as np
import OpenEXR
import png as pypng
import pytest
from PIL import Image

from fitshade.images import (
    ImageError,
    atomic,
    exr,
    limits,
    loaded,
    opencv_png,
    other,
    png,
    read_image,
    srgb_decode,
    srgb_encode,
    write_image,
)

# --- an independent minimal PNG writer (not pypng, not Pillow) ---


def _chunk(ctype: bytes, body: bytes) -> bytes:
    crc = zlib.crc32(body, zlib.crc32(ctype))
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", crc)


def _png_bytes(samples, bitdepth, colour_type, extra=(), size=None) -> bytes:
    """PNG bytes for integer `samples` `(H, W, C)` at bit depth 8 or 16.

    Rows cycle through filter types None, Sub and Up, so the reader's unfiltering is
    exercised too. `extra` chunks go between IHDR and IDAT; `size` overrides the IHDR
    width and height (to make malformed files).
    """
    height, width, planes = samples.shape
    dtype = ">u2" if bitdepth == 16 else "u1"
    bpp = planes * bitdepth // 8
    raw = bytearray()
    prev = np.zeros(width * bpp, dtype=np.uint8)
    for i in range(height):
        row = np.frombuffer(samples[i].astype(dtype).tobytes(), dtype=np.uint8)
        kind = i % 3
        if kind == 1:
            filtered = row.copy()
            filtered[bpp:] = row[bpp:] - row[:-bpp]
        elif kind == 2:
            filtered = row - prev
        else:
            filtered = row
        raw += bytes([kind]) + filtered.tobytes()
        prev = row
    w, h = size if size is not None else (width, height)
    ihdr = struct.pack(">IIBBBBB", w, h, bitdepth, colour_type, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr)
        + b"".join(_chunk(t, b) for t, b in extra)
        + _chunk(b"IDAT", zlib.compress(bytes(raw)))
        + _chunk(b"IEND", b"")
    )


def _chunk_types(path) -> dict[bytes, bytes]:
    data = pathlib.Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    found, pos = {}, 8
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        found[data[pos + 4 : pos + 8]] = data[pos + 8 : pos + 8 + length]
        pos += 12 + length
    return found


SRGB = (b"sRGB", b"\x00")
GAMMA_ONE = (b"gAMA", struct.pack(">I", 100000))
GAMMA_SRGB = (b"gAMA", struct.pack(">I", 45455))
ICCP = (b"iCCP", b"fake\x00\x00" + zlib.compress(b"not a real profile"))


def _codes(linear, bits, colorspace):
    """Code values back from linear ones (exact when the read was exact)."""
    encoded = srgb_encode(linear.astype(np.float64)) if colorspace == "srgb" else linear
    return np.rint(encoded * (2**bits - 1)).astype(np.int64)


# --- full precision ---


@pytest.mark.parametrize("colorspace", ["linear", "srgb"])
def test_16bit_rgb_keeps_all_65536_levels(tmp_path, colorspace):
    levels = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    samples = np.stack([levels, levels[::-1, ::-1], np.full_like(levels, 12345)], -1)
    path = tmp_path / "levels.png"
    path.write_bytes(_png_bytes(samples, 16, 2))
    image = read_image(path, colorspace)
    assert image.bits == 16 and image.colorspace == colorspace
    assert image.linear.dtype == np.float32 and image.linear.shape == (256, 256, 3)
    codes = _codes(image.linear, 16, colorspace)
    assert np.unique(codes[..., 0]).size == 65536
    np.testing.assert_array_equal(codes, samples)
    if colorspace == "linear":
        np.testing.assert_array_equal(
            image.linear, (samples / 65535).astype(np.float32)
        )


def test_8bit_rgb_from_pillow_reads_exactly(tmp_path):
    rng = np.random.default_rng(0)
    samples = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    path = tmp_path / "pillow.png"
    Image.fromarray(samples).save(path, optimize=True)
    for colorspace in ("srgb", "linear"):
        image = read_image(path, colorspace)
        assert image.bits == 8
        np.testing.assert_array_equal(_codes(image.linear, 8, colorspace), samples)
    image = read_image(path)
    np.testing.assert_allclose(
        image.linear, srgb_decode(samples / 255.0), rtol=0, atol=1e-7
    )


def test_16bit_grey_from_pillow(tmp_path):
    levels = np.arange(0, 65536, 7, dtype=np.uint16)[:9216].reshape(96, 96)
    path = tmp_path / "grey16.png"
    Image.fromarray(levels).save(path)  # mode I;16
    image = read_image(path, "linear")
    assert image.bits == 16 and image.coverage is None
    codes = _codes(image.linear, 16, "linear")
    for channel in range(3):
        np.testing.assert_array_equal(codes[..., channel], levels)


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("colorspace", ["srgb", "linear"])
def test_png_round_trip(tmp_path, bits, colorspace):
    rng = np.random.default_rng(bits)
    linear = rng.random((31, 45, 3))
    linear[0, 0] = [0.0, 1.0, 0.5]
    path = tmp_path / "round.png"
    write_image(path, linear, bits=bits, colorspace=colorspace)
    image = read_image(path)
    assert image.bits == bits and image.colorspace == colorspace
    top = 2**bits - 1
    encode = srgb_encode if colorspace == "srgb" else np.asarray
    error = np.abs(encode(image.linear.astype(np.float64)) - encode(linear)) * top
    assert error.max() <= 0.5 + 1e-3


def test_png_write_clips_and_marks_clipped(tmp_path):
    linear = np.full((4, 5, 3), 0.25)
    linear[1, 2] = [2.0, 0.1, 0.1]
    linear[3, 4] = [-1.0, 0.5, 0.5]
    path = tmp_path / "clip.png"
    write_image(path, linear, bits=16)
    image = read_image(path)
    np.testing.assert_array_equal(image.linear[1, 2, 0], 1.0)
    np.testing.assert_array_equal(image.linear[3, 4, 0], 0.0)
    expected = np.zeros((4, 5), dtype=bool)
    expected[1, 2] = True
    np.testing.assert_array_equal(image.clipped, expected)


def test_written_png_is_read_alike_by_pillow(tmp_path):
    rng = np.random.default_rng(3)
    linear = rng.random((12, 17, 3))
    path = tmp_path / "out.png"
    write_image(path, linear, bits=8)
    with Image.open(path) as pil:
        theirs = np.asarray(pil.convert("RGB"))
    np.testing.assert_array_equal(theirs, np.rint(srgb_encode(linear) * 255))


def test_written_png_chunks(tmp_path):
    write_image(tmp_path / "s.png", np.zeros((2, 3, 3)), colorspace="srgb")
    write_image(tmp_path / "l.png", np.zeros((2, 3, 3)), colorspace="linear")
    srgb = _chunk_types(tmp_path / "s.png")
    linear = _chunk_types(tmp_path / "l.png")
    assert srgb[b"sRGB"] == b"\x00"
    assert struct.unpack(">I", srgb[b"gAMA"]) == (45455,)
    assert b"sRGB" not in linear
    assert struct.unpack(">I", linear[b"gAMA"]) == (100000,)


def test_exr_float_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    linear = (rng.standard_normal((19, 23, 3)) * 10).astype(np.float32)
    linear[0, 0] = [1e-30, 3e38, -0.0]
    path = tmp_path / "float.exr"
    write_image(path, linear, bits=16, colorspace="srgb")  # both ignored for EXR
    image = read_image(path)
    assert image.colorspace == "linear" and image.bits is None
    assert image.coverage is None and not image.clipped.any()
    np.testing.assert_array_equal(image.linear, linear)
    saturated = read_image(path, saturation=5.0)
    np.testing.assert_array_equal(saturated.clipped, np.any(linear >= 5.0, axis=-1))


def _write_exr(path, channels):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, channels).write(str(path))


def test_exr_half_grey_with_alpha(tmp_path):
    rng = np.random.default_rng(2)
    grey = rng.random((6, 7)).astype(np.float16)
    alpha = np.linspace(0, 1, 42).reshape(6, 7).astype(np.float16)
    path = tmp_path / "half.exr"
    _write_exr(path, {"Y": grey, "A": alpha})
    image = read_image(path)
    for channel in range(3):
        np.testing.assert_array_equal(
            image.linear[..., channel], grey.astype(np.float32)
        )
    np.testing.assert_array_equal(image.coverage, alpha.astype(np.float32))


# --- colour spaces ---


@pytest.mark.parametrize(
    "extra, expected",
    [
        ((SRGB,), "srgb"),
        ((GAMMA_ONE,), "linear"),
        ((GAMMA_SRGB,), "srgb"),
        ((ICCP,), "srgb"),
        ((SRGB, GAMMA_ONE), "srgb"),  # sRGB takes precedence over gAMA
        ((), "srgb"),
    ],
)
def test_png_colorspace_detection(tmp_path, extra, expected):
    samples = np.full((2, 2, 3), 128, dtype=np.uint8)
    path = tmp_path / "cs.png"
    path.write_bytes(_png_bytes(samples, 8, 2, extra))
    image = read_image(path)
    assert image.colorspace == expected
    value = 128 / 255 if expected == "linear" else srgb_decode(128 / 255)
    np.testing.assert_allclose(image.linear, value, rtol=1e-6)


def test_colorspace_override(tmp_path):
    samples = np.full((2, 2, 3), 100, dtype=np.uint8)
    path = tmp_path / "srgb.png"
    path.write_bytes(_png_bytes(samples, 8, 2, (SRGB,)))
    image = read_image(path, "linear")
    assert image.colorspace == "linear"
    np.testing.assert_array_equal(image.linear, np.float32(100 / 255))
    linear = tmp_path / "linear.png"
    linear.write_bytes(_png_bytes(samples, 8, 2, (GAMMA_ONE,)))
    assert read_image(linear, "srgb").colorspace == "srgb"


def test_unknown_colorspace(tmp_path):
    path = tmp_path / "a.png"
    write_image(path, np.zeros((2, 2, 3)))
    with pytest.raises(ImageError, match="unknown colorspace 'gamma22'"):
        read_image(path, "gamma22")


def test_exr_is_linear_and_refuses_srgb(tmp_path):
    path = tmp_path / "a.exr"
    write_image(path, np.full((2, 2, 3), 0.5))
    assert read_image(path).colorspace == "linear"
    assert read_image(path, "linear").colorspace == "linear"
    with pytest.raises(ImageError, match="a.exr: .*linear"):
        read_image(path, "srgb")


# --- channel layouts, alpha, clipped mask ---


def test_greyscale_gives_three_equal_channels(tmp_path):
    grey = np.arange(60, dtype=np.uint8).reshape(6, 10)
    path = tmp_path / "grey.png"
    path.write_bytes(_png_bytes(grey[..., None], 8, 0))
    image = read_image(path)
    assert image.linear.shape == (6, 10, 3) and image.coverage is None
    np.testing.assert_array_equal(image.linear[..., 0], image.linear[..., 1])
    np.testing.assert_array_equal(image.linear[..., 0], image.linear[..., 2])
    np.testing.assert_array_equal(_codes(image.linear[..., 0], 8, "srgb"), grey)


@pytest.mark.parametrize("bits", [8, 16])
def test_alpha_becomes_coverage(tmp_path, bits):
    top = 2**bits - 1
    rng = np.random.default_rng(bits)
    rgba = rng.integers(0, top, (5, 8, 4)).astype(np.uint16)
    path = tmp_path / "rgba.png"
    path.write_bytes(_png_bytes(rgba, bits, 6))
    image = read_image(path, "linear")
    np.testing.assert_array_equal(image.coverage, (rgba[..., 3] / top).astype("f4"))
    np.testing.assert_array_equal(_codes(image.linear, bits, "linear"), rgba[..., :3])
    grey_alpha = rgba[..., :2]
    path.write_bytes(_png_bytes(grey_alpha, bits, 4))
    image = read_image(path, "linear")
    np.testing.assert_array_equal(image.coverage, (rgba[..., 1] / top).astype("f4"))
    np.testing.assert_array_equal(
        _codes(image.linear[..., 2], bits, "linear"), rgba[..., 0]
    )


def test_palette_and_transparent_colour(tmp_path):
    palette = np.array([[255, 0, 0], [0, 128, 255], [10, 20, 30]], dtype=np.uint8)
    index = np.array([[0, 1, 2], [2, 1, 0]], dtype=np.uint8)
    pil = Image.fromarray(index, mode="P")
    pil.putpalette(palette.ravel().tolist())
    path = tmp_path / "palette.png"
    pil.save(path, transparency=2)
    image = read_image(path, "linear")
    assert image.bits == 8
    np.testing.assert_array_equal(_codes(image.linear, 8, "linear"), palette[index])
    np.testing.assert_array_equal(image.coverage, (index != 2).astype(np.float32))
    np.testing.assert_array_equal(image.clipped, np.any(palette[index] == 255, -1))

    rgb = palette[index]
    key = (b"tRNS", struct.pack(">HHH", 0, 128, 255))
    path.write_bytes(_png_bytes(rgb, 8, 2, (key,)))
    image = read_image(path)
    np.testing.assert_array_equal(image.coverage, (index != 1).astype(np.float32))


def test_one_bit_greyscale(tmp_path):
    bits = np.array([[0, 1, 1], [1, 0, 0]], dtype=bool)
    path = tmp_path / "bilevel.png"
    Image.fromarray(bits).save(path)  # mode "1": a 1-bit PNG
    image = read_image(path)
    assert image.bits == 1
    np.testing.assert_array_equal(image.linear[..., 0], bits.astype(np.float32))
    np.testing.assert_array_equal(image.clipped, bits)


@pytest.mark.parametrize("bits", [8, 16])
def test_clipped_marks_any_channel_at_top_code(tmp_path, bits):
    top = 2**bits - 1
    samples = np.full((3, 4, 3), top - 1, dtype=np.uint16)
    samples[0, 1, 2] = top
    samples[2, 3] = top
    path = tmp_path / "clipped.png"
    path.write_bytes(_png_bytes(samples, bits, 2))
    expected = np.zeros((3, 4), dtype=bool)
    expected[0, 1] = expected[2, 3] = True
    np.testing.assert_array_equal(read_image(path).clipped, expected)


def test_other_formats_through_imageio(tmp_path):
    rng = np.random.default_rng(4)
    samples = rng.integers(0, 256, (9, 11, 3), dtype=np.uint8)
    path = tmp_path / "img.bmp"
    Image.fromarray(samples).save(path)
    image = read_image(path)
    assert image.colorspace == "srgb" and image.bits == 8
    np.testing.assert_array_equal(_codes(image.linear, 8, "srgb"), samples)
    grey16 = rng.integers(0, 65536, (9, 11), dtype=np.uint16)
    tiff = tmp_path / "img.tif"
    Image.fromarray(grey16).save(tiff)
    image = read_image(tiff, "linear")
    assert image.bits == 16
    np.testing.assert_array_equal(_codes(image.linear[..., 1], 16, "linear"), grey16)


def test_format_found_by_signature_not_name(tmp_path):
    samples = np.full((2, 3, 3), 7, dtype=np.uint16) * 1000
    path = tmp_path / "actually_png.jpg"
    path.write_bytes(_png_bytes(samples, 16, 2))
    image = read_image(path, "linear")
    assert image.bits == 16
    np.testing.assert_array_equal(_codes(image.linear, 16, "linear"), samples)


# --- bad input ---


def _good_png() -> bytes:
    rng = np.random.default_rng(5)
    return _png_bytes(rng.integers(0, 65536, (20, 30, 3)).astype(np.uint16), 16, 2)


def _bad_files(tmp_path):
    good = _good_png()
    exr = tmp_path / "source.exr"
    write_image(exr, np.random.default_rng(6).random((40, 30, 3)))
    exr_bytes = exr.read_bytes()
    corrupt = bytearray(good)
    corrupt[60] ^= 0xFF
    nan = np.ones((3, 3), dtype=np.float32)
    nan[1, 1] = np.nan
    _write_exr(tmp_path / "nan.exr", {"R": nan, "G": nan, "B": nan})
    inf = np.ones((3, 3), dtype=np.float16)
    inf[0, 2] = np.inf
    _write_exr(tmp_path / "inf.exr", {"Y": inf})

    def raw_png(colour_type, idat):
        ihdr = struct.pack(">IIBBBBB", 2, 2, 8, colour_type, 0, 0, 0)
        chunks = _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
        return b"\x89PNG\r\n\x1a\n" + chunks

    files = {
        "empty.png": b"",
        "garbage_idat.png": raw_png(2, b"garbage!"),
        "short_idat.png": raw_png(2, zlib.compress(bytes(7))),
        "no_plte.png": raw_png(3, zlib.compress(bytes(6))),
        "notes.png": b"shopping list\nmilk\n",
        "notes.exr": b"shopping list\nmilk\n",
        "notes.xyz": b"shopping list\nmilk\n",
        "cut_signature.png": good[:5],
        "cut_header.png": good[:20],
        "cut_middle.png": good[: len(good) // 2],
        "cut_end.png": good[:-1],
        "no_iend.png": good[:-12],
        "crc.png": bytes(corrupt),
        "zero.png": _png_bytes(np.zeros((1, 1, 3), np.uint8), 8, 2, size=(0, 1)),
        "cut_magic.exr": exr_bytes[:3],
        "cut_header.exr": exr_bytes[:40],
        "cut_pixels.exr": exr_bytes[: len(exr_bytes) // 2],
        "cut.jpg": b"\xff\xd8\xff\xe0\x00\x10JFIF",
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "folder.png").mkdir()
    return sorted(files) + ["nan.exr", "inf.exr", "folder.png", "missing.png"]


def test_every_bad_input_raises_one_line_naming_the_file(tmp_path, capfd):
    expected = {
        "empty.png": "empty file",
        "notes.png": "not a PNG file",
        "notes.exr": "not an OpenEXR file",
        "cut_signature.png": "truncated PNG",
        "cut_header.png": "truncated PNG",
        "cut_middle.png": "truncated PNG",
        "cut_end.png": "truncated PNG",
        "no_iend.png": "truncated PNG",
        "crc.png": "corrupt PNG",
        "garbage_idat.png": "corrupt PNG",
        "short_idat.png": "truncated PNG",
        "no_plte.png": "corrupt PNG",
        "zero.png": "zero width or height",
        "cut_magic.exr": "truncated OpenEXR",
        "cut_header.exr": "truncated OpenEXR",
        "cut_pixels.exr": "truncated or corrupt OpenEXR",
        "nan.exr": "contains NaN or inf",
        "inf.exr": "contains NaN or inf",
        "folder.png": "is a folder, not an image",
        "missing.png": "no such file",
    }
    for name in _bad_files(tmp_path):
        path = tmp_path / name
        with pytest.raises(ImageError) as info:
            read_image(path)
        message = str(info.value)
        assert "\n" not in message, message
        assert message.startswith(f"{path}: "), message
        assert expected.get(name, "") in message, message
    # The OpenEXR library prints its own errors; none of that may reach the terminal.
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_image_error_is_a_value_error():
    assert issubclass(ImageError, ValueError)


def test_write_to_missing_folder(tmp_path):
    path = tmp_path / "out" / "x.png"
    with pytest.raises(ImageError, match=r"x\.png: folder .*out does not exist"):
        write_image(path, np.zeros((2, 2, 3)))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "name, array, kwargs, match",
    [
        ("x.jpg", np.zeros((2, 2, 3)), {}, r"\.png, \.exr"),
        ("x", np.zeros((2, 2, 3)), {}, r"\.png, \.exr"),
        ("x.png", np.full((2, 2, 3), np.nan), {}, "NaN"),
        ("x.exr", np.full((2, 2, 3), np.inf), {}, "NaN or inf"),
        ("x.exr", np.full((2, 2, 3), 1e39), {}, "float32"),
        ("x.png", np.zeros((2, 2, 4)), {}, "shape"),
        ("x.png", np.zeros((0, 2, 3)), {}, "zero width"),
        ("x.png", np.zeros((2, 2, 3)), {"bits": 12}, "bits"),
        ("x.png", np.zeros((2, 2, 3)), {"colorspace": "auto"}, "colorspace"),
    ],
)
def test_bad_writes_leave_nothing(tmp_path, name, array, kwargs, match):
    with pytest.raises(ImageError, match=match) as info:
        write_image(tmp_path / name, array, **kwargs)
    assert "\n" not in str(info.value) and name in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_no_temp_file_and_keeps_old_file(tmp_path, monkeypatch):
    path = tmp_path / "keep.png"
    write_image(path, np.zeros((2, 2, 3)))
    before = path.read_bytes()

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    for target in (path, tmp_path / "new.exr"):
        with monkeypatch.context() as patch:
            patch.setattr(atomic.os, "replace", broken_replace)
            with pytest.raises(ImageError, match="No space left on device"):
                write_image(target, np.ones((2, 2, 3)))
        assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.png"]
    assert path.read_bytes() == before


def test_write_respects_umask(tmp_path):
    path = tmp_path / "perm.png"
    write_image(path, np.zeros((2, 2, 3)))
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask


# --- the sRGB curve ---


def test_srgb_known_points():
    # Reference values of the IEC 61966-2-1 curve.
    np.testing.assert_allclose(
        srgb_decode([0.0, 0.04045, 0.5, 1.0]),
        [0.0, 0.04045 / 12.92, 0.214041140, 1.0],
        rtol=1e-8,
    )
    np.testing.assert_allclose(
        srgb_encode([0.0, 0.0031308, 0.214041140, 1.0]),
        [0.0, 0.040449936, 0.5, 1.0],
        rtol=1e-7,
    )
    # Not a plain power: at 0.5 a 2.2 gamma would give 0.2176.
    assert abs(srgb_decode(0.5) - 0.5**2.2) > 3e-3


def test_srgb_round_trip_and_continuity():
    x = np.linspace(0, 1, 100001)
    np.testing.assert_allclose(srgb_decode(srgb_encode(x)), x, rtol=0, atol=1e-12)
    # The standard's two thresholds are rounded (0.04045 / 12.92 > 0.0031308), so
    # right at the decode threshold this direction is off by about 3e-8.
    np.testing.assert_allclose(srgb_encode(srgb_decode(x)), x, rtol=0, atol=5e-8)
    for f, t in ((srgb_encode, 0.0031308), (srgb_decode, 0.04045)):
        below, above = f(np.array([t - 1e-12, t + 1e-12]))
        assert abs(above - below) < 1e-7
        assert np.all(np.diff(f(x)) > 0)


def test_srgb_clipping_shape_and_dtype():
    x = np.array([[-0.5, 2.0], [0.25, 1.5]], dtype=np.float32)
    encoded = srgb_encode(x)
    assert encoded.shape == (2, 2) and encoded.dtype == np.float32
    assert encoded[0, 0] == 0 and encoded[0, 1] > 1  # only negatives are clipped
    decoded = srgb_decode(x)
    assert decoded.dtype == np.float32
    np.testing.assert_array_equal(decoded[0], [0.0, 1.0])
    assert srgb_decode(1).dtype == np.float64


# --- import cost ---


def test_package_imports_no_jax_or_format_packages():
    code = (
        "import sys, fitshade.images\n"
        "print(sorted(m for m in ('jax', 'OpenEXR', 'imageio', 'png', 'PIL')"
        " if m in sys.modules))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "[]"


# --- the OpenCV decoding path and its pypng fallback ---

LAYOUTS = [(bits, planes) for bits in (8, 16) for planes in (1, 2, 3, 4)]
COLOUR_TYPES = {1: 0, 2: 4, 3: 2, 4: 6}


def _pypng_bytes(samples, bits, interlace) -> bytes:
    height, width, planes = samples.shape
    buffer = io.BytesIO()
    writer = pypng.Writer(
        width,
        height,
        greyscale=planes < 3,
        alpha=planes in (2, 4),
        bitdepth=bits,
        interlace=interlace,
    )
    writer.write(buffer, samples.reshape(height, width * planes))
    return buffer.getvalue()


@pytest.mark.skipif(not opencv_png.available(), reason="needs OpenCV")
@pytest.mark.parametrize("bits, planes", LAYOUTS)
@pytest.mark.parametrize("writer", ["filters", "interlaced"])
def test_opencv_decodes_bit_for_bit_as_pypng(bits, planes, writer):
    rng = np.random.default_rng(bits * planes)
    samples = rng.integers(0, 2**bits, (13, 17, planes)).astype(np.uint16)
    if writer == "filters":
        data = _png_bytes(samples, bits, COLOUR_TYPES[planes])
    else:
        data = _pypng_bytes(samples, bits, interlace=True)
    fast = opencv_png.decode(data, 17, 13, bits, COLOUR_TYPES[planes])
    reference, reference_bits = png.decode_pure("x.png", data, 17, 13)
    assert fast is not None and reference_bits == bits
    assert fast.dtype == (np.uint8 if bits == 8 else np.uint16)
    np.testing.assert_array_equal(fast, reference)
    np.testing.assert_array_equal(reference, samples)


@pytest.mark.parametrize("bits, planes", LAYOUTS)
def test_pypng_fallback_reads_alike(tmp_path, monkeypatch, bits, planes):
    rng = np.random.default_rng(bits + planes)
    samples = rng.integers(0, 2**bits, (9, 11, planes)).astype(np.uint16)
    path = tmp_path / "x.png"
    path.write_bytes(_png_bytes(samples, bits, COLOUR_TYPES[planes], extra=[SRGB]))
    default = read_image(path)
    monkeypatch.setattr(opencv_png, "_opencv", lambda: None)
    fallback = read_image(path)
    for field in ("linear", "clipped", "coverage"):
        np.testing.assert_array_equal(getattr(default, field), getattr(fallback, field))
    assert (default.bits, default.colorspace) == (fallback.bits, fallback.colorspace)


def test_bad_ancillary_crc_is_refused(tmp_path):
    # libpng would only warn and drop the chunk; the colour space is read from it.
    data = bytearray(_png_bytes(np.zeros((2, 2, 3), np.uint8), 8, 2, [GAMMA_ONE]))
    data[8 + 25 + 8 + 4] ^= 1  # the gAMA chunk's CRC
    path = tmp_path / "x.png"
    path.write_bytes(bytes(data))
    with pytest.raises(ImageError, match="CRC error in the 'gAMA' chunk"):
        read_image(path)


@pytest.mark.parametrize("opencv", [True, False])
def test_extra_rows_are_ignored_and_missing_rows_refused(tmp_path, monkeypatch, opencv):
    if not opencv:
        monkeypatch.setattr(opencv_png, "_opencv", lambda: None)
    samples = np.arange(4 * 3 * 3).reshape(4, 3, 3).astype(np.uint8)
    path = tmp_path / "x.png"
    path.write_bytes(_png_bytes(samples, 8, 2, size=(3, 2)))
    codes = _codes(read_image(path, "linear").linear, 8, "linear")
    np.testing.assert_array_equal(codes, samples[:2])
    path.write_bytes(_png_bytes(samples[:2], 8, 2, size=(3, 4)))
    with pytest.raises(ImageError, match="truncated PNG"):
        read_image(path)


# --- size limits, checked before decoding ---


def _forge_exr_window(data: bytes, width: int, height: int) -> bytes:
    """OpenEXR bytes whose (first) dataWindow says `width` x `height`."""
    key = b"dataWindow\0box2i\0" + struct.pack("<i", 16)
    pos = data.index(key) + len(key)
    window = struct.pack("<4i", 0, 0, width - 1, height - 1)
    return data[:pos] + window + data[pos + 16 :]


def _bmp_header(width: int, height: int) -> bytes:
    """A 24-bit BMP header claiming `width` x `height`, with no pixels after it."""
    info = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 24, 0, 0, 0, 0, 0, 0)
    return b"BM" + struct.pack("<IHHI", 14 + len(info), 0, 0, 14 + len(info)) + info


def test_huge_png_header_is_rejected_at_once_without_allocating(tmp_path):
    path = tmp_path / "big.png"
    path.write_bytes(
        _png_bytes(np.zeros((1, 1, 3), np.uint8), 8, 2, size=(20000, 20000))
    )
    tracemalloc.start()
    started = time.perf_counter()
    with pytest.raises(ImageError) as info:
        read_image(path)
    seconds = time.perf_counter() - started
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert str(info.value) == (
        f"{path}: 20000x20000 = 400,000,000 pixels is more than --max-pixels 50,000,000"
    )
    assert seconds < 0.5 and peak < 2**20


@pytest.mark.parametrize("kind", ["png", "exr", "tif", "jpg", "webp"])
def test_max_pixels_is_a_sharp_limit_for_every_format(tmp_path, kind):
    path = tmp_path / f"image.{kind}"
    codes = np.random.default_rng(9).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    if kind in ("png", "exr"):
        write_image(path, codes / 255.0)
    else:
        Image.fromarray(codes).save(path)
    assert read_image(path, max_pixels=1200).shape == (30, 40)
    assert read_image(path, max_pixels=None).shape == (30, 40)
    message = f"{path}: 40x30 = 1,200 pixels is more than --max-pixels 1,199"
    with pytest.raises(ImageError) as info:
        read_image(path, max_pixels=1199)
    assert str(info.value) == message


def test_huge_exr_header_is_rejected_before_the_library_reads_it(tmp_path):
    source = tmp_path / "source.exr"
    write_image(source, np.ones((4, 5, 3)))
    path = tmp_path / "big.exr"
    path.write_bytes(_forge_exr_window(source.read_bytes(), 100_000, 100_000))
    started = time.perf_counter()
    with pytest.raises(ImageError, match=r"100000x100000 = 10,000,000,000 pixels"):
        read_image(path)
    assert time.perf_counter() - started < 0.5


def test_multipart_exr_counts_all_parts(tmp_path):
    plane = np.ones((10, 10), dtype=np.float32)
    parts = [
        OpenEXR.Part(
            {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
            {"Y": plane},
            name,
        )
        for name in ("left", "right")
    ]
    path = tmp_path / "parts.exr"
    OpenEXR.File(parts).write(str(path))
    assert read_image(path, max_pixels=200).shape == (10, 10)
    with pytest.raises(ImageError, match=r"2 parts = 200 pixels is more than"):
        read_image(path, max_pixels=199)


def test_huge_header_of_other_formats_is_rejected(tmp_path):
    path = tmp_path / "big.bmp"
    path.write_bytes(_bmp_header(20000, 20000))
    with pytest.raises(ImageError, match=r"big\.bmp: 400,000,000 pixels is more than"):
        read_image(path)
    # Without a limit of ours, Pillow's own refusal is an ImageError too.
    with pytest.raises(ImageError, match=r"big\.bmp: too large for Pillow to decode"):
        read_image(path, max_pixels=None)


def test_special_files_are_rejected_without_reading(tmp_path):
    with pytest.raises(ImageError, match=r"^/dev/zero: is a device, not a regular"):
        read_image("/dev/zero")
    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    # No writer: reading would block forever; the check must not.
    with pytest.raises(ImageError, match=r"pipe\.png: is a pipe, not a regular file"):
        read_image(fifo)
    with pytest.raises(ImageError, match=r"is a folder, not an image"):
        read_image(tmp_path)


def test_file_larger_than_any_image_within_the_limit(tmp_path):
    path = tmp_path / "huge.png"
    with open(path, "wb") as f:  # sparse: no disk space used
        f.truncate(limits.max_bytes(1000) + 1)
    with pytest.raises(ImageError, match=r"huge\.png: file is 64 MiB, more than"):
        read_image(path, max_pixels=1000)


@pytest.mark.parametrize("max_pixels", [0, -5, 2.5, True, "100"])
def test_bad_max_pixels(tmp_path, max_pixels):
    path = tmp_path / "x.png"
    write_image(path, np.zeros((2, 2, 3)))
    with pytest.raises(ImageError, match="max_pixels must be a positive whole number"):
        read_image(path, max_pixels=max_pixels)


@pytest.mark.parametrize(
    "name, module, function",
    [
        ("x.png", png, "from_codes"),
        ("x.exr", exr, "_read_channels"),
        ("x.tif", other, "from_array"),
    ],
)
def test_running_out_of_memory_is_an_image_error(
    tmp_path, monkeypatch, name, module, function
):
    path = tmp_path / name
    if name.endswith(".tif"):
        Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(path)
    else:
        write_image(path, np.zeros((4, 4, 3)))

    def exhausted(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(module, function, exhausted)
    with pytest.raises(ImageError) as info:
        read_image(path)
    assert str(info.value) == f"{path}: runs out of memory while decoding"


@pytest.mark.parametrize(
    "array, problem",
    [
        (np.ones((2, 3, 3), np.complex64), "complex64 (complex values)"),
        (np.full((2, 3), "a", dtype=object), "object (not numbers)"),
        (np.full((2, 3), "ab"), "<U2 (not numbers)"),
        (np.ones((2, 3), np.int32), "int32"),
    ],
)
def test_samples_that_are_not_codes_or_reals_are_rejected(array, problem):
    with pytest.raises(ImageError) as info:
        loaded.from_array("x.tif", array, "auto", None)
    assert str(info.value) == f"x.tif: unsupported sample type {problem}"


def test_half_and_double_samples_become_float32():
    half = np.linspace(0, 1, 12, dtype=np.float16).reshape(2, 2, 3)
    image = loaded.from_array("x.tif", half, "auto", None)
    assert image.linear.dtype == np.float32 and image.colorspace == "linear"
    np.testing.assert_array_equal(image.linear, half.astype(np.float32))
    with pytest.raises(ImageError, match="x.tif: has values too large for float32"):
        loaded.from_array("x.tif", np.full((2, 2), 1e300), "auto", None)
