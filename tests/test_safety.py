"""What a hostile caller of the library and the readers may try: decompression
bombs, arguments the library must refuse at the call, rendering and sampling that
would not fit in memory."""

import io
import struct
import tracemalloc
import zlib

import jax
import numpy as np
import png as pypng
import pytest

import fitshade as fs
from fitshade.images import read_image
from fitshade.images.png import SIGNATURE, chunk

# ------------------------------------------------------------------- PNG bombs


def _bomb(width, height, inflated, transparent, interlace=0) -> bytes:
    """A PNG whose header says `width` x `height` and whose image data inflates to
    `inflated` zero bytes (far more than the header allows)."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, interlace)
    key = [chunk(b"tRNS", bytes(6))] if transparent else []
    data = zlib.compress(bytes(inflated), 9)
    return b"".join([SIGNATURE, chunk(b"IHDR", header), *key, chunk(b"IDAT", data),
                     chunk(b"IEND", b"")])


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


# ------------------------------------------------------ the library's arguments

# The scale test's sphere, so that both fit through its compiled programs.
SIZE = 64
SPHERE = (32.0, 32.0, 26.0)
SCENE = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE))
IMAGE = np.full((SIZE, SIZE, 3), 0.1, np.float32)


@pytest.mark.parametrize(
    "make, error, words",
    [
        (lambda: fs.Directional((1e-30, 0, 0)), ValueError, ["Directional", "float32"]),
        (lambda: fs.Directional((1e-10, 0, 0)), ValueError, ["Directional", "float32"]),
        (lambda: fs.Directional((1e30, 1e30, 0)), ValueError, ["Directional"]),
        (lambda: fs.Scene(64.5, 64, fs.Sphere(32, 32, 20)), TypeError, ["width"]),
        (lambda: fs.Scene(64, True, fs.Sphere(32, 32, 20)), TypeError, ["height"]),
        (lambda: fs.fit_batch(IMAGE[None][:0], SCENE, fs.Phong()), ValueError,
         ["empty"]),
        (lambda: fs.fit(IMAGE, SCENE, fs.Phong(), max_steps=-1), ValueError,
         ["max_steps"]),
        (lambda: fs.fit(IMAGE, SCENE, fs.Phong(), max_steps=2.5), TypeError,
         ["max_steps"]),
        (lambda: fs.fit(IMAGE, SCENE, fs.Phong(), exclude=np.zeros((SIZE, SIZE))),
         TypeError, ["exclude", "float"]),
        (lambda: fs.fit(np.full_like(IMAGE, np.nan), SCENE, fs.Phong()), ValueError,
         ["image", "no pixel"]),
        (lambda: fs.fit(IMAGE, SCENE, fs.Phong(), exclude=np.ones((SIZE, SIZE), bool)),
         ValueError, ["image", "no pixel"]),
        (lambda: fs.fit_batch(np.stack([IMAGE, np.full_like(IMAGE, np.inf)]), SCENE,
                              fs.Phong()), ValueError, ["images[1]", "no pixel"]),
        (lambda: fs.fit(IMAGE, SCENE, fs.Phong(), supersample=1000), ValueError,
         ["supersample", "8"]),
        (lambda: fs.fit_batch(IMAGE[None], SCENE, fs.Phong(), supersample=9),
         ValueError, ["supersample", "8"]),
    ],
)
def test_the_library_refuses_at_the_call(make, error, words):
    """Each is refused before any work, naming the argument (none of these
    compiles anything)."""
    with pytest.raises(error) as raised:
        make()
    for word in words:
        assert word in str(raised.value), (word, str(raised.value))


def test_the_checks_leave_usable_images_alone():
    """NaN on part of an image, or most of it excluded, is still a fit's input."""
    image = IMAGE.copy()
    image[:40] = np.nan
    exclude = np.zeros((SIZE, SIZE), bool)
    exclude[:, :16] = True
    result = fs.fit(image, SCENE, fs.Phong(), exclude=exclude)
    assert 0 < int(result.pixels) < np.count_nonzero(~exclude)
    batch = fs.fit_batch(np.stack([image, IMAGE]), SCENE, fs.Phong(),
                         exclude=np.stack([exclude, exclude]))
    assert np.all(np.asarray(batch.pixels) > 0)
    assert fs.Directional((1e-9, 0, 0)).direction(None)[0] > 0.99


# --------------------------------------------------------------- file formats


def test_a_cmyk_jpeg_is_refused_by_name(tmp_path):
    """Its black channel is not coverage: one error naming CMYK."""
    from PIL import Image

    from fitshade.images import ImageError

    path = tmp_path / "print.jpg"
    Image.new("CMYK", (16, 16), (0, 50, 100, 20)).save(path)
    with pytest.raises(ImageError, match="CMYK"):
        read_image(path)
    Image.new("RGB", (16, 16), (10, 50, 100)).save(path)
    assert read_image(path).shape == (16, 16)


# ------------------------------------------------------------------------ scale


def test_any_scale_that_float32_holds_fits_alike():
    """data_synth's sphere times 1e-30, 1 and 1e30: the same alpha from `fit` and
    `fit_batch`, the colours and rms in the image's own units."""
    import data_synth as ds

    truth = dict(alpha=30.0, specular=0.5, diffuse=(0.3, 0.2, 0.35),
                 ambient=(0.01, 0.01, 0.01))
    light = (-0.3, 0.4, 1.0)
    image = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, light=light, model="phong",
                             **truth).astype(np.float32)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(light))
    scales = np.array([1e-30, 1.0, 1e30], np.float32)
    batch = fs.fit_batch(image * scales[:, None, None, None], scene, fs.Phong())
    for k, scale in enumerate(scales):
        one = fs.fit(image * scale, scene, fs.Phong())
        for result in (one, jax.tree_util.tree_map(lambda leaf, k=k: leaf[k], batch)):
            assert bool(result.converged)
            assert abs(float(result.material.alpha) / truth["alpha"] - 1) < 1e-3
            np.testing.assert_allclose(np.asarray(result.material.specular) / scale,
                                       truth["specular"], rtol=1e-3)
            np.testing.assert_allclose(np.asarray(result.material.diffuse) / scale,
                                       truth["diffuse"], rtol=1e-3)
            assert float(result.rms) / scale < 1e-4
