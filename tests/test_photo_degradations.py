"""data_synth's photographic degradations: each checked against a property it must
have (no fitshade involved)."""

import numpy as np
import pytest

import data_synth as ds
from data_synth import photo

_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")


@pytest.mark.parametrize("pattern", _PATTERNS)
def test_demosaic_reproduces_a_flat_colour(pattern):
    image = np.broadcast_to([0.7, 0.25, 0.05], (17, 22, 3))
    result = photo.bayer_mosaic_demosaic(image, pattern)
    np.testing.assert_allclose(result, image, rtol=1e-15, atol=0)


@pytest.mark.parametrize("pattern", _PATTERNS)
def test_demosaic_follows_a_smooth_gradient(pattern):
    rows, columns = np.indices((40, 48), dtype=float)
    # A linear ramp per channel, different in each, is interpolated exactly away
    # from the border (bilinear interpolation of a linear function).
    ramp = np.stack([0.1 + 0.01 * columns, 0.2 + 0.008 * rows,
                     0.05 + 0.004 * (rows + columns)], axis=-1)
    result = photo.bayer_mosaic_demosaic(ramp, pattern)
    np.testing.assert_allclose(result[1:-1, 1:-1], ramp[1:-1, 1:-1], atol=1e-12)
    # A smooth curved field (a shaded sphere's scale: tens of pixels) comes back
    # within a small fraction of its range; the border only one-sided.
    curved = np.stack([0.5 + 0.4 * np.sin(columns / 9) * np.cos(rows / 11),
                       0.4 + 0.3 * np.cos((rows + columns) / 13),
                       0.3 + 0.2 * np.sin(rows / 7)], axis=-1)
    result = photo.bayer_mosaic_demosaic(curved, pattern)
    assert np.abs(result - curved)[1:-1, 1:-1].max() < 5e-3
    assert np.abs(result - curved).max() < 5e-2
    # Not a no-op: a pattern of single-pixel detail is lost.
    checker = np.where(((rows + columns) % 2 == 0)[..., None], 1.0, 0.0) * np.ones(3)
    assert np.abs(photo.bayer_mosaic_demosaic(checker, pattern) - checker).max() > 0.4


def test_demosaic_keeps_the_known_sites():
    rng = np.random.default_rng(4)
    image = rng.random((8, 10, 3))
    result = photo.bayer_mosaic_demosaic(image, "RGGB")
    assert np.array_equal(result[0::2, 0::2, 0], image[0::2, 0::2, 0])  # R sites
    assert np.array_equal(result[0::2, 1::2, 1], image[0::2, 1::2, 1])  # G sites
    assert np.array_equal(result[1::2, 1::2, 2], image[1::2, 1::2, 2])  # B sites
    # A missing red value is the mean of its known neighbours (here the four
    # diagonal ones at a blue site).
    expected = np.mean([image[i, j, 0] for i, j in ((2, 2), (2, 4), (4, 2), (4, 4))])
    np.testing.assert_allclose(result[3, 3, 0], expected, rtol=1e-14)


def test_clip_and_expose():
    image = np.array([[[-0.1, 0.5, 1.7]]])
    np.testing.assert_array_equal(photo.clip(image, 1.0), [[[0.0, 0.5, 1.0]]])
    np.testing.assert_allclose(photo.expose(image, 1.5), image * 2**1.5, rtol=1e-15)
    np.testing.assert_allclose(photo.expose(photo.expose(image, 2), -2), image,
                               rtol=1e-15)
    with pytest.raises(ValueError, match="level"):
        photo.clip(image, 0.0)


def test_poisson_variance_is_proportional_to_the_mean():
    gain = 200.0
    means = np.array([0.05, 0.2, 0.8])
    image = np.broadcast_to(means, (200, 200, 3))
    noisy = photo.poisson_gaussian(image, gain, 0.0, seed=3)
    samples = noisy.reshape(-1, 3)
    # 40,000 samples per level: the variance's relative standard error is ~0.7 %.
    np.testing.assert_allclose(samples.mean(0), means, rtol=5e-3)
    np.testing.assert_allclose(samples.var(0), means / gain, rtol=0.04)
    # Shot noise is discrete: values are whole electrons over the gain.
    electrons = samples * gain
    np.testing.assert_allclose(electrons, np.rint(electrons), atol=1e-9)
    # Read noise adds a constant variance.
    read = photo.poisson_gaussian(image, gain, 0.01, seed=3).reshape(-1, 3)
    np.testing.assert_allclose(read.var(0), means / gain + 0.01**2, rtol=0.04)
    again = photo.poisson_gaussian(image, gain, 0.01, seed=3)
    assert np.array_equal(again.reshape(-1, 3), read)


def test_perturb_light_is_exactly_the_angle_away():
    direction = np.array([-0.3, 0.4, 1.0])
    unit = direction / np.linalg.norm(direction)
    azimuths = []
    for seed in range(6):
        for degrees in (0.0, 2.5, 10.0, 90.0):
            moved = photo.perturb_light(direction, degrees, seed)
            assert abs(np.linalg.norm(moved) - 1) < 1e-15
            angle = np.degrees(np.arccos(np.clip(moved @ unit, -1, 1)))
            assert abs(angle - degrees) < 1e-6
        azimuths.append(photo.perturb_light(direction, 10.0, seed))
    # Different seeds, different azimuths; the same seed, the same vector.
    assert len({tuple(np.round(a, 9)) for a in azimuths}) == len(azimuths)
    assert np.array_equal(photo.perturb_light(direction, 10.0, 2), azimuths[2])


def test_crop_keeps_the_sphere_where_it_was():
    sphere = (30.5, 26.0, 20.0)
    image = ds.render_sphere(64, 56, sphere=sphere, model="phong", alpha=20.0,
                             specular=0.5, diffuse=0.4, light=(0.2, 0.3, 1.0))
    box = (18, 0, 64, 40)  # cuts the sphere on its left and at its bottom
    frame, circle = photo.crop(image, box, sphere=sphere)
    assert frame.shape == (40, 46, 3)
    assert circle == (12.5, 26.0, 20.0)
    # Rendering the frame itself with the circle in its coordinates gives the
    # same pixels: the two coordinate systems agree.
    again = ds.render_sphere(46, 40, sphere=circle, model="phong", alpha=20.0,
                             specular=0.5, diffuse=0.4, light=(0.2, 0.3, 1.0))
    np.testing.assert_allclose(frame, again, rtol=0, atol=1e-15)
    # The frame cuts the sphere: its outline leaves the frame.
    cx, cy, r = circle
    assert cx - r < 0 and cy + r > frame.shape[0]
    with pytest.raises(ValueError, match="within"):
        photo.crop(image, (0, 0, 65, 10), sphere=sphere)


def test_jpeg_round_trip_is_close():
    sphere = (32.0, 32.0, 26.0)
    linear = ds.render_sphere(64, 64, sphere=sphere, model="blinn", alpha=40.0,
                              specular=0.4, diffuse=(0.5, 0.3, 0.2), ambient=0.03,
                              light=(-0.3, 0.4, 1.0), supersample=2)
    encoded = ds.srgb_encode(np.clip(linear, 0, 1))
    high = photo.jpeg(encoded, 95)
    low = photo.jpeg(encoded, 20)
    assert high.shape == encoded.shape and high.dtype == np.float64
    # Decoded values are 8-bit codes.
    np.testing.assert_allclose(high * 255, np.rint(high * 255), atol=1e-9)
    error_high = np.sqrt(np.mean((high - encoded) ** 2))
    error_low = np.sqrt(np.mean((low - encoded) ** 2))
    assert error_high < 0.01
    # Lower quality loses more (and it is lossy at all).
    assert error_low > 1.5 * error_high > 0
