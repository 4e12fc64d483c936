"""Images fitshade did not shade: data_synth's renders with other pixel sampling
and other reflectance models, fitted with the default (found) pixel sampling.

The flags must hold up: an exact model with a found sampling converges to the
truth; a highlight-free sphere, Lambertian or not, is never `identifiable`; a
microfacet lobe is fitted by Blinn near the Beckmann-Blinn relation and is said not
to be `adequate`.
"""

import numpy as np
import pytest

import data_synth as ds
import fitshade as fs
from fitshade.selection import select

LIGHT = (0.3, 0.4, 1.0)
DIFFUSE = (0.3, 0.2, 0.25)


def _scene(size, sphere, light=LIGHT):
    return fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(light))


def _sixteen_bit(linear):
    return (ds.quantise(np.clip(linear, 0, 1), 16) / 65535.0).astype(np.float32)


@pytest.mark.parametrize("size,alpha,model", [
    (64, 120.0, "phong"), (64, 600.0, "blinn"), (96, 300.0, "phong"),
    (128, 600.0, "phong"), (128, 40.0, "blinn")])
def test_point_sampled_renders_are_fitted_at_pixel_centres(size, alpha, model):
    sphere = (size / 2 + 0.3, size / 2 - 0.2, 0.45 * size)
    image = _sixteen_bit(ds.render_sphere(
        size, size, sphere=sphere, model=model, alpha=alpha, specular=(0.6, 0.5, 0.4),
        diffuse=DIFFUSE, ambient=0.02, light=LIGHT, supersample=1))
    result = fs.fit(image, _scene(size, sphere), fs.models.model_named(model),
                    supersample="auto")
    assert int(result.supersample) == 1
    assert abs(float(result.material.alpha) / alpha - 1) < 0.005
    assert bool(result.converged) and bool(result.adequate)


@pytest.mark.parametrize("sampling", [2, 3, "box"])
def test_anti_aliased_renders_are_fitted_with_their_sampling(sampling):
    size, alpha = 96, 200.0
    sphere = (48.2, 47.7, 43.0)
    image = _sixteen_bit(ds.render_sphere(
        size, size, sphere=sphere, model="phong", alpha=alpha, specular=0.5,
        diffuse=DIFFUSE, ambient=0.02, light=LIGHT, supersample=sampling))
    result = fs.fit(image, _scene(size, sphere), fs.Phong(), supersample="auto")
    expected = {2: 2, 3: 3, "box": 4}[sampling]
    assert int(result.supersample) == expected
    # A box filter is modelled by 4×4 samples: close, not exact.
    tolerance = 0.02 if sampling == "box" else 0.005
    assert abs(float(result.material.alpha) / alpha - 1) < tolerance


@pytest.mark.parametrize("diffuse_model,roughness", [
    ("lambert", 0.0), ("oren-nayar", 0.4), ("fresnel-lambert", 0.0)])
def test_highlight_free_spheres_are_not_identifiable(diffuse_model, roughness):
    size, sphere = 96, (48.0, 48.0, 43.0)
    linear = ds.render_foreign(size, size, sphere=sphere, diffuse=DIFFUSE,
                               diffuse_model=diffuse_model,
                               diffuse_roughness=roughness, ambient=0.02,
                               light=LIGHT)
    image = ds.add_noise(linear, 0.004, seed=7).astype(np.float32)
    for light_free in (False, True):
        start = (0.33, 0.37, 1.0) if light_free else LIGHT
        s = select(image, _scene(size, sphere, start), models=(fs.Phong(), fs.Blinn()),
                   free=fs.Free(light=light_free), supersample=1)
        for c in s.candidates:
            assert not c.identifiable, (diffuse_model, light_free, c.describe(),
                                        c.alpha, c.alpha_stderr)
            assert not c.converged
        assert not s.distinguishable


@pytest.mark.parametrize("roughness", [0.07, 0.1])
def test_beckmann_lobe_fitted_by_blinn(roughness):
    # Over a Lambertian diffuse a narrow Beckmann lobe is a Blinn lobe of
    # α ≈ 2/m² − 2 (Walter et al. 2007).
    size, sphere = 128, (64.0, 64.0, 57.0)
    linear = ds.render_foreign(size, size, sphere=sphere, diffuse=DIFFUSE,
                               specular=0.3, specular_model="beckmann",
                               specular_roughness=roughness, ambient=0.02,
                               light=LIGHT, supersample=1)
    result = fs.fit(_sixteen_bit(linear), _scene(size, sphere), fs.Blinn(),
                    supersample=1)
    law = 2 / roughness**2 - 2
    assert abs(float(result.material.alpha) / law - 1) < 0.05
    assert bool(result.converged)


def test_rough_plastic_is_fitted_but_not_explained():
    # A Beckmann highlight over a Fresnel-weighted diffuse, as a rough plastic
    # has: Blinn finds the lobe, and says it does not explain the image.
    size, sphere = 128, (64.0, 64.0, 57.0)
    linear = ds.render_foreign(size, size, sphere=sphere, diffuse=(0.6, 0.35, 0.2),
                               diffuse_model="fresnel-lambert", specular=1.0,
                               specular_model="beckmann", specular_roughness=0.1,
                               ambient=0.02, light=LIGHT, supersample=1)
    result = fs.fit(_sixteen_bit(linear), _scene(size, sphere), fs.Blinn(),
                    supersample=1)
    assert abs(float(result.material.alpha) / 198 - 1) < 0.05
    assert bool(result.converged)
    assert not bool(result.adequate) and float(result.misfit) > 1.5
