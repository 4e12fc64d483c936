"""Highlights the image does not resolve: narrower than the pixel response. alpha
is then not identifiable, and the fit says the smallest alpha the image does not
rule out; a clipped core whose flanks the lobe explains still tells alpha. (A core
clipped where the lobe does not explain the flanks, a lamp's disk on a mirror, is
`tests/test_real_photos.py`'s.) Against data_synth renders."""

import numpy as np

import data_synth
import fitshade as fs

SIZE = 96
SPHERE = (48.0, 48.0, 40.0)
LIGHT = (0.3, 0.25, 1.0)
COLOURS = dict(specular=0.8, diffuse=(0.4, 0.3, 0.25), ambient=0.02)
SCENE = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
FINE = 4  # the blurred render's samples per pixel side


def blurred(alpha: float, sigma: float, noise: float = 2e-3, seed: int = 0):
    """A Phong sphere seen through a Gaussian lens of `sigma` px: rendered at
    `FINE`× the resolution, blurred by data_synth, averaged back, then noise."""
    fine = data_synth.render_sphere(
        width=SIZE * FINE, height=SIZE * FINE,
        sphere=tuple(v * FINE for v in SPHERE), model="phong", alpha=alpha,
        light=LIGHT, **COLOURS)
    fine = data_synth.gaussian_blur(fine, sigma * FINE)
    image = fine.reshape(SIZE, FINE, SIZE, FINE, 3).mean(axis=(1, 3))
    return data_synth.add_noise(image, noise, seed).astype(np.float32)


def test_a_highlight_narrower_than_the_blur_is_a_bound():
    """α 5000 on a 40 px radius is a fraction of a pixel across; behind a 1.5 px
    blur the image shows the blur's shape, not the lobe's."""
    alpha = 5000.0
    image = blurred(alpha, 1.5)
    result = fs.fit(image, SCENE, fs.Phong(),
                    response=fs.PixelResponse(1, blur=1.5))
    assert not bool(result.identifiable)
    assert not bool(result.converged)
    assert fs.reason_name(result.reason) == "not_identifiable"
    bound = float(result.alpha_lower_bound)
    assert np.isfinite(bound) and 0 < bound <= 1.05 * alpha


def test_a_resolved_highlight_behind_the_same_blur_is_a_number():
    """The right answer is not flagged: α 40 is many pixels across."""
    alpha = 40.0
    result = fs.fit(blurred(alpha, 1.5), SCENE, fs.Phong(),
                    response=fs.PixelResponse(1, blur=1.5))
    assert bool(result.identifiable)
    assert np.isnan(float(result.alpha_lower_bound))
    assert abs(float(result.material.alpha) - alpha) < 0.05 * alpha


def test_a_clipped_core_that_the_lobe_explains_is_a_number():
    """The right answer is not flagged: the flanks of a Phong highlight whose core
    is clipped are Phong's, and tell alpha."""
    alpha = 200.0
    image = data_synth.add_noise(data_synth.render_sphere(
        width=SIZE, height=SIZE, sphere=SPHERE, model="phong", alpha=alpha,
        light=LIGHT, **COLOURS), 1e-3, 1)
    level = float(np.quantile(image.max(-1), 0.995))
    result = fs.fit((np.minimum(image, level) / level).astype(np.float32), SCENE,
                    fs.Phong(), supersample=1)
    assert int(result.clipped) > 10
    assert bool(result.identifiable)
    a, se = float(result.material.alpha), float(result.stderr.alpha)
    assert abs(a - alpha) < 3 * se + 0.01 * alpha


def test_a_batch_finds_the_bound_as_fit_does():
    """`fit_batch` leaves the bound out of its vmapped program and finds it one
    image at a time: the same verdict and bound as `fit`."""
    image = blurred(5000.0, 1.5)
    response = fs.PixelResponse(1, blur=1.5)
    single = fs.fit(image, SCENE, fs.Phong(), response=response)
    batch = fs.fit_batch(np.stack([image, image]), SCENE, fs.Phong(),
                         response=response)
    assert not np.any(np.asarray(batch.identifiable))
    bounds = np.asarray(batch.alpha_lower_bound)
    assert np.all(np.isfinite(bounds))
    np.testing.assert_allclose(bounds, float(single.alpha_lower_bound), rtol=2e-3)
