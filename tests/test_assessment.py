"""The flags and uncertainties a fit reports, on images of data_synth's reference
renderer, including images the model cannot explain: another lobe, a wrong sphere, a
wrong light, no highlight at all.

All images share one shape (128×128) and the default `Free`, so the fits share
compiled code.
"""

import numpy as np
import pytest

import data_synth as ds
import fitshade as fs

SIZE = 128
SPHERE = (64.0, 64.0, 57.0)
LIGHT = (0.3, 0.4, 1.0)
MATERIAL = dict(diffuse=(0.3, 0.2, 0.25), ambient=(0.02, 0.02, 0.03))


def _render(model="phong", alpha=30.0, specular=(0.6, 0.5, 0.4), light=LIGHT,
            sigma=0.0, seed=0):
    """A 16-bit linear image (quantised) of the reference render, with noise."""
    linear = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, model=model, alpha=alpha,
                              specular=specular, light=light, **MATERIAL)
    if sigma:
        linear = ds.add_noise(linear, sigma, seed)
    return (ds.quantise(np.clip(linear, 0, 1), 16) / 65535.0).astype(np.float32)


def _fit(image, model=fs.Phong(), sphere=SPHERE, light=LIGHT, **options):
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*sphere), light=fs.Directional(light))
    return fs.fit(image, scene, model, supersample=1, **options)


def test_right_model_is_adequate_and_noise_is_measured():
    for sigma in (0.0, 0.005, 0.02):
        result = _fit(_render(sigma=sigma, seed=3))
        assert bool(result.converged) and bool(result.adequate)
        # The noise is the added σ, or the 16-bit step's σ (1/65535/√12).
        expected = max(sigma, 1 / 65535 / np.sqrt(12))
        assert float(result.noise) == pytest.approx(expected, rel=0.1)
        # Over the noise, or over a thousandth of the level for a noiseless one.
        if sigma:
            assert 0.85 < float(result.misfit) < 1.15
        else:
            assert float(result.misfit) < 0.1


def test_blinn_on_a_noiseless_phong_image_is_an_approximation():
    # The mission's question: the best Blinn lobe is found and trusted, and the
    # result says that Blinn does not explain a noiseless Phong image whose broad
    # lobe differs in shape by more than a thousandth of the image's level.
    result = _fit(_render(alpha=5.0), fs.Blinn())
    assert bool(result.converged) and bool(result.identifiable)
    assert not bool(result.adequate) and float(result.misfit) > 2
    # With noise well above the lobes' difference, Blinn explains the image.
    noisy = _fit(_render(alpha=5.0, sigma=0.02, seed=4), fs.Blinn())
    assert bool(noisy.adequate)


def test_wrong_sphere_is_not_confident():
    result = _fit(_render(), sphere=(66.0, 63.0, 55.0))
    assert not bool(result.converged) and not bool(result.adequate)
    # The robust error owns up to the model error the classical one hides.
    assert float(result.stderr.alpha) > 0.02 * float(result.material.alpha)


def test_wrong_light_is_not_confident():
    result = _fit(_render(), light=(0.4, 0.3, 1.0))
    assert not bool(result.converged) and not bool(result.adequate)


@pytest.mark.parametrize("light_free", [False, True])
def test_no_highlight_is_not_identifiable(light_free):
    image = _render(specular=0.0, sigma=0.005, seed=5)
    start = (0.35, 0.35, 1.0) if light_free else LIGHT
    for model in (fs.Phong(), fs.Blinn()):
        result = _fit(image, model, light=start, free=fs.Free(light=light_free))
        assert not bool(result.identifiable) and not bool(result.converged)


def test_robust_error_matches_scatter_under_white_noise():
    # With white noise the robust standard error is the classical one: the scatter
    # of alpha over noise realisations is what it says.
    alphas, errors = [], []
    for seed in range(8):
        result = _fit(_render(model="blinn", alpha=60.0, sigma=0.02, seed=10 + seed),
                      fs.Blinn())
        alphas.append(float(result.material.alpha))
        errors.append(float(result.stderr.alpha))
    ratio = np.std(alphas, ddof=1) / np.mean(errors)
    assert 0.4 < ratio < 1.6
