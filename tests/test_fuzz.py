"""Fuzzing damaged image files through `read_image` and `fitshade fit`.

Real PNG and OpenEXR files of a small sphere are damaged the ways files get damaged
(bytes flipped, cut short, a header claiming a huge size, a wrong CRC) and fed to the
reader, where only an `ImageError` may escape, and to the command line, which must
answer with exit status 0, 2 or 3, at most one line on stderr and no traceback, and
leave an `-o` file only if it is whole. Hypothesis runs derandomized, so every run
tries the same files.
"""

import json
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

import data_synth as ds
from fitshade import cli
from fitshade.images import ImageError, opencv_png, png, read_image, write_image
from fitshade.images.limits import check_pixels

SIZE = 24  # every fitted image has this size, so the fit compiles once
# Given, not detected: damage elsewhere in the file should not move the sphere (nor
# change the compiled shapes); the default radius data_synth draws.
SPHERE = f"{SIZE / 2},{SIZE / 2},{0.4 * SIZE}"
# And the sampling data_synth renders with (the blur is still read from the outline):
# a damaged outline read as another sampling would be another compiled program.
GIVEN = ["--sphere", SPHERE, "--supersample", "4"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FUZZ = dict(
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def sphere() -> np.ndarray:
    """Linear values of one sphere."""
    case = ds.make_case("sphere", size=SIZE, alpha=20, specular=0.5, ambient=0.02,
                        light=(-0.3, 0.4, 1))
    return case.linear


@pytest.fixture(scope="module")
def originals(tmp_path_factory, sphere) -> dict[str, bytes]:
    """Undamaged files of the sphere, by file name."""
    folder = tmp_path_factory.mktemp("originals")
    for name, bits in [("sphere8.png", 8), ("sphere16.png", 16), ("sphere.exr", 8)]:
        write_image(folder / name, sphere, bits=bits)
    codes = np.rint(ds.srgb_encode(np.clip(sphere, 0, 1)) * 255).astype(np.uint8)
    for name in ("sphere.jpg", "sphere.tif"):
        Image.fromarray(codes).save(folder / name)
    return {path.name: path.read_bytes() for path in folder.iterdir()}


def _with_fixed_crcs(data: bytearray) -> bytearray:
    """A PNG's bytes with every CRC recomputed, as far as its framing holds."""
    pos = len(PNG_SIGNATURE)
    while pos + 12 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        end = pos + 8 + length
        if end + 4 > len(data):
            break
        data[end : end + 4] = struct.pack(">I", zlib.crc32(data[pos + 4 : end]))
        pos = end + 4
    return data


def _huge_size(kind, data, width, height) -> bytearray:
    """The header's image size replaced by `width` x `height`."""
    if kind.endswith("png"):
        data[16:24] = struct.pack(">II", width, height)
        return _with_fixed_crcs(data)
    key = b"dataWindow\0box2i\0" + struct.pack("<i", 16)
    pos = bytes(data).find(key) + len(key)
    if pos >= len(key):
        window = struct.pack("<4i", 0, 0, (width - 1) % 2**31, (height - 1) % 2**31)
        data[pos : pos + 16] = window
    return data


@st.composite
def damaged(draw, originals, kinds):
    """`(kind, bytes)`: one of the original files, damaged one way."""
    kind = draw(st.sampled_from(kinds))
    data = bytearray(originals[kind])
    how = draw(st.sampled_from(["flip", "flip_keep_crc", "cut", "huge", "crc"]))
    # Past the first bytes, which decide the format (and have tests of their own).
    start = draw(st.sampled_from([8, 8, 8, 0]))
    if how.startswith("flip"):
        for _ in range(draw(st.integers(1, 8))):
            pos = draw(st.integers(start, len(data) - 1))
            data[pos] ^= draw(st.integers(1, 255))
        if how == "flip_keep_crc" and kind.endswith("png"):
            # Past the CRC check, the damage reaches the decoder itself.
            data = _with_fixed_crcs(data)
    elif how == "cut":
        data = data[: draw(st.integers(start, len(data) - 1))]
    elif how == "huge":
        side = st.integers(0, 2**31 - 1) | st.integers(2**14, 2**16)
        data = _huge_size(kind, data, draw(side), draw(side))
    else:
        pos = draw(st.integers(start, len(data) - 4))
        data[pos : pos + 4] = draw(st.binary(min_size=4, max_size=4))
    return kind, bytes(data)


@st.composite
def painted(draw, sphere, kinds, folder):
    """`(kind, bytes)`: a well-formed file of the sphere with a rectangle painted over
    it (black, white, over-bright, negative or grey), so the damage reaches the fit."""
    kind = draw(st.sampled_from(kinds))
    image = sphere.copy()
    top, left = draw(st.integers(0, SIZE - 1)), draw(st.integers(0, SIZE - 1))
    height, width = draw(st.integers(1, SIZE)), draw(st.integers(1, SIZE))
    value = draw(st.sampled_from([0.0, 1.0, 1e6, -1.0]) | st.floats(0, 1))
    image[top : top + height, left : left + width] = value
    path = folder / f"painted_{kind}"
    write_image(path, image, bits=16 if "16" in kind else 8)
    return kind, path.read_bytes()


def _write(folder, kind, data):
    path = folder / f"damaged_{kind}"
    path.write_bytes(data)
    return path


@pytest.fixture(scope="module")
def fuzz_folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def test_read_image_raises_only_image_error(originals, fuzz_folder, capfd):
    @settings(max_examples=300, **FUZZ)
    @given(damaged(originals, sorted(originals)))
    def check(damage):
        path = _write(fuzz_folder, *damage)
        try:
            image = read_image(path)
        except ImageError as exc:
            message = str(exc)
            assert "\n" not in message and message.startswith(f"{path}: ")
            return
        height, width = image.shape
        assert image.linear.shape == (height, width, 3)
        assert image.linear.dtype == np.float32
        assert np.all(np.isfinite(image.linear))
        assert image.clipped.shape == (height, width)

    check()
    # Native libraries' own messages must not reach the terminal either.
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_fit_survives_damaged_files(originals, sphere, fuzz_folder, capsys):
    results = fuzz_folder / "results.jsonl"
    kinds = ["sphere8.png", "sphere16.png", "sphere.exr"]

    @settings(max_examples=30, **FUZZ)
    @given(damaged(originals, kinds) | painted(sphere, kinds, fuzz_folder))
    def check(damage):
        path = _write(fuzz_folder, *damage)
        results.unlink(missing_ok=True)
        status = cli.main(["fit", str(path), *GIVEN, "--json", "-o", str(results)])
        out, err = capsys.readouterr()
        assert status in (0, 2, 3), err
        assert "Traceback" not in err
        assert len(err.splitlines()) <= 1, err
        lines = out.splitlines()
        if results.exists():
            lines = results.read_text().splitlines()
        records = [json.loads(line) for line in lines]
        if status == 2:
            assert records == [] and err.startswith(f"fitshade: {path}: "), err
        else:
            assert [record["image"] for record in records] == [str(path)]

    # The undamaged files fit; one of them is the first compilation.
    for kind in kinds:
        path = _write(fuzz_folder, kind, originals[kind])
        assert cli.main(["fit", str(path), *GIVEN, "--json"]) in (0, 3)
        capsys.readouterr()
    check()


@pytest.mark.skipif(not opencv_png.available(), reason="needs OpenCV")
def test_opencv_and_pypng_decode_damaged_files_alike(originals):
    kinds = ["sphere8.png", "sphere16.png"]

    @settings(max_examples=200, **FUZZ)
    @given(damaged(originals, kinds))
    def check(damage):
        _, data = damage
        try:
            width, height = png.header_size("x.png", data[: png.IHDR_END])
            check_pixels("x.png", width, height, 10**6)
            chunks = png.chunks_of("x.png", data)
        except ImageError:
            return  # refused before either decoder runs
        if width == 0 or height == 0:
            return
        fast = png.decode_fast(data, chunks)
        try:
            reference = png.decode_pure("x.png", data, width, height)
        except ImageError:
            # Only damage past the last row, which libpng never reads, may differ.
            return
        if fast is not None:
            np.testing.assert_array_equal(fast[0], reference[0])
            assert fast[1] == reference[1]

    check()
