"""Highlights the image does not resolve: narrower than the pixel response, or with
their core clipped. alpha is then not identifiable, and the fit says the smallest
alpha the image does not rule out. Against data_synth renders."""

import numpy as np
import pytest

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


@pytest.fixture(scope="module")
def clipped_core():
    """A point-sampled Phong render whose highlight core is all at the top code."""
    alpha = 200.0
    image = data_synth.add_noise(data_synth.render_sphere(
        width=SIZE, height=SIZE, sphere=SPHERE, model="phong", alpha=alpha,
        light=LIGHT, **COLOURS), 1e-3, 1)
    spec = data_synth.render_sphere(
        width=SIZE, height=SIZE, sphere=SPHERE, model="phong", alpha=alpha,
        light=LIGHT, specular=1.0, diffuse=0.0)[..., 0]
    # The clip level: a tenth of the way down the highlight, so that everything
    # above 0.1 of its peak (the core and most of its flanks) is clipped.
    level = float(np.min(image.max(-1)[spec > 0.1]))
    return alpha, (np.minimum(image, level) / level).astype(np.float32)


def test_a_clipped_core_is_a_bound(clipped_core):
    alpha, image = clipped_core
    result = fs.fit(image, SCENE, fs.Phong(), supersample=1)
    assert int(result.clipped) > 10
    assert not bool(result.identifiable) and not bool(result.converged)
    bound = float(result.alpha_lower_bound)
    assert np.isfinite(bound) and bound <= 1.02 * alpha


def test_a_batch_finds_the_bound_as_fit_does(clipped_core):
    """`fit_batch` leaves the bound out of its vmapped program and finds it one
    image at a time: the same verdict and bound as `fit`."""
    alpha, image = clipped_core
    single = fs.fit(image, SCENE, fs.Phong(), supersample=1)
    batch = fs.fit_batch(np.stack([image, image]), SCENE, fs.Phong(), supersample=1)
    assert not np.any(np.asarray(batch.identifiable))
    bounds = np.asarray(batch.alpha_lower_bound)
    assert np.all(np.isfinite(bounds))
    np.testing.assert_allclose(bounds, float(single.alpha_lower_bound), rtol=2e-3)
