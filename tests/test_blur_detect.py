"""Tests for fitshade.detect.estimate_response: the Gaussian blur of the pixel
response, read off the sphere's outline, against data_synth renders blurred by a
float64 NumPy Gaussian of known σ."""


import numpy as np
import pytest
from helpers import SHARED

import data_synth as ds
from fitshade.detect import Response, estimate_response

FINE = 4  # the render's samples per pixel side: K = 4, blurred before averaging
REAL = SHARED / "real" / "uw_balls"


def _blurred(sigma, seed, size=160, sphere=(80.23, 79.69, 52.3), background=0.2,
             noise=0.004, **shading):
    """A 4×4-sampled render blurred by σ (on the samples, then averaged), with
    Gaussian noise, through a 16-bit linear file."""
    scene = dict(alpha=30.0, specular=0.4, diffuse=(0.6, 0.5, 0.4),
                 light=(0.3, 0.4, 1.0)) | shading
    fine = ds.render_sphere(size * FINE, size * FINE,
                            sphere=tuple(FINE * v for v in sphere),
                            background=background, supersample=1, **scene)
    fine = ds.gaussian_blur(fine, sigma * FINE)
    image = fine.reshape(size, FINE, size, FINE, 3).mean(axis=(1, 3))
    image = ds.add_noise(image, noise, seed)
    return ds.quantise(image, 16) / 65535.0


@pytest.fixture(scope="module")
def responses():
    """`{(σ, seed): Response}` for the blurs and seeds below."""
    sphere = (80.23, 79.69, 52.3)
    return {(sigma, seed): estimate_response(_blurred(sigma, seed), sphere)
            for sigma in (0.0, 0.5, 1.0, 2.0) for seed in (0, 1)}


@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0])
def test_blur_is_recovered(responses, sigma):
    for seed in (0, 1):
        found = responses[sigma, seed]
        assert found.known
        assert abs(found.blur - sigma) < 0.15, found
        assert abs(found.blur - sigma) < 3 * found.blur_stderr + 0.02, found


def test_an_unblurred_render_has_no_blur_and_keeps_its_sampling(responses):
    for seed in (0, 1):
        found = responses[0.0, seed]
        assert found.blur < 0.2 and found.blur_stderr < 0.1, found
        assert (found.supersample, found.known) == (4, True)


def test_an_unreadable_outline_has_no_blur():
    # Lit from the viewer, a dark limb on black: nothing marks the outline.
    size, sphere = 96, (48.2, 47.7, 38.0)
    image = ds.render_sphere(size, size, sphere=sphere, alpha=30.0, specular=0.3,
                             diffuse=0.05, light=(0, 0, 1), supersample=4)
    found = estimate_response(ds.add_noise(image, 0.01, 1).clip(0, 1), sphere)
    assert isinstance(found, Response)
    assert (found.known, found.blur) == (False, 0.0)


@pytest.mark.skipif(not REAL.is_dir(), reason="real photographs absent")
def test_a_photograph_has_a_finite_blur():
    # The grey ball's outline; the chrome ball's dark rim on the dark cloth is
    # not read (known False), so it says nothing here.
    name, sphere = "gray", (245.0, 145.0, 108.2)
    from fitshade.images import read_image

    image = read_image(str(REAL / f"{name}.00.png"), colorspace="srgb")
    found = estimate_response(np.asarray(image.linear, dtype=np.float64), sphere)
    assert np.isfinite(found.blur) and 0.2 < found.blur < 4.0, found
