"""Tests of data_synth.foreign: reflectance models other than Phong and Blinn."""

import numpy as np
import pytest

import data_synth as ds
from data_synth.foreign import (
    beckmann_distribution,
    dielectric_fresnel,
    schlick_fresnel,
)

# A sphere whose centre is the centre of pixel (16, 16), so that pixel sees N = V.
_SIZE = 33
_SPHERE = (16.5, 16.5, 12.0)
_KD = np.array([0.5, 0.3, 0.2])
_KS = np.array([0.4, 0.4, 0.4])


def _render(**options):
    scene = dict(sphere=_SPHERE, diffuse=_KD, light=(0, 0, 1)) | options
    return ds.render_foreign(_SIZE, _SIZE, **scene)


@pytest.mark.parametrize("light", [(0, 0, 1), (0.5, -0.3, 1), (-1, 0.2, 0.1)])
def test_oren_nayar_without_roughness_is_lambert(light):
    lambert = ds.render_sphere(_SIZE, _SIZE, sphere=_SPHERE, alpha=1.0, specular=0.0,
                               diffuse=_KD, light=light, supersample=2)
    oren_nayar = _render(diffuse_model="oren-nayar", diffuse_roughness=0.0,
                         light=light, supersample=2)
    np.testing.assert_allclose(oren_nayar, lambert, rtol=1e-14, atol=1e-15)
    rough = _render(diffuse_model="oren-nayar", diffuse_roughness=0.5, light=light)
    assert np.max(np.abs(rough - lambert)) > 0.02


def test_oren_nayar_known_value_with_light_at_the_viewer():
    # L = V: θi = θr = θ, φi = φr, so d = cos θ·(A + B sin θ tan θ) = A n + B (1 − n²).
    sigma = 0.4
    a = 1 - 0.5 * sigma**2 / (sigma**2 + 0.33)
    b = 0.45 * sigma**2 / (sigma**2 + 0.09)
    n_z = np.sqrt(0.75)  # pixel (16, 22): u = 0.5
    image = _render(diffuse_model="oren-nayar", diffuse_roughness=sigma)
    np.testing.assert_allclose(image[16, 22], _KD * (a * n_z + b * (1 - n_z**2)),
                               rtol=1e-13)
    # Roughness flattens the disc: towards the rim it darkens less than n_z.
    np.testing.assert_allclose(image[16, 16], _KD * a, rtol=1e-13)
    assert np.all(image[16, 22] / image[16, 16] > n_z)


@pytest.mark.parametrize("ior", [1.33, 1.5, 2.4])
def test_fresnel_limits(ior):
    f0 = ((ior - 1) / (ior + 1)) ** 2
    for fresnel in (schlick_fresnel, dielectric_fresnel):
        np.testing.assert_allclose(fresnel(1.0, ior), f0, rtol=1e-14)
        np.testing.assert_allclose(fresnel(0.0, ior), 1.0, rtol=1e-14)
    cosines = np.linspace(0, 1, 101)
    exact = dielectric_fresnel(cosines, ior)
    assert np.all(np.diff(exact) < 0)  # reflectance falls towards normal incidence
    # Schlick's approximation stays close to the exact curve for dielectrics.
    assert np.max(np.abs(schlick_fresnel(cosines, ior) - exact)) < 0.08


@pytest.mark.parametrize("roughness", [0.05, 0.2, 0.5])
def test_beckmann_is_normalised(roughness):
    # ∫ D(cos θ) cos θ dω = 2π ∫ D(cos θ) cos θ sin θ dθ over the hemisphere.
    theta = np.linspace(0, np.pi / 2, 200001)
    integrand = beckmann_distribution(np.cos(theta), roughness) * np.cos(theta)
    integral = 2 * np.pi * np.trapezoid(integrand * np.sin(theta), theta)
    np.testing.assert_allclose(integral, 1.0, rtol=1e-6)
    # Its peak is at the half vector, N·H = 1.
    assert np.argmax(integrand / np.cos(theta)) == 0


def test_microfacet_known_value_at_the_mirror_point():
    # At the centre with L = V: N = H = V, D = 1/(π m²), G = 1, F = F0, so the
    # specular term π D F G / (4 N·V) is F0 / (4 m²).
    m, ior = 0.3, 1.5
    f0 = ((ior - 1) / (ior + 1)) ** 2
    image = _render(specular_model="beckmann", specular=_KS, specular_roughness=m,
                    ior=ior)
    np.testing.assert_allclose(image[16, 16], _KD + _KS * f0 / (4 * m * m),
                               rtol=1e-13)
    exact = _render(specular_model="beckmann", specular=_KS, specular_roughness=m,
                    ior=ior, fresnel="exact")
    np.testing.assert_allclose(exact[16, 16], image[16, 16], rtol=1e-13)


def test_microfacet_highlight_is_at_the_half_vector():
    # A narrow lobe: the brightest pixel's normal is the half vector of L and V.
    size, sphere = 129, (64.5, 64.5, 60.0)
    light = np.array([0.5, 0.3, 1.0]) / np.linalg.norm([0.5, 0.3, 1.0])
    half = (light + [0, 0, 1]) / np.linalg.norm(light + [0, 0, 1])
    image = ds.render_foreign(size, size, sphere=sphere, diffuse=0.0, specular=1.0,
                              specular_model="beckmann", specular_roughness=0.05,
                              light=tuple(light))
    i, j = np.unravel_index(np.argmax(image[..., 0]), image.shape[:2])
    u, v = (j + 0.5 - 64.5) / 60.0, (64.5 - (i + 0.5)) / 60.0
    normal = np.array([u, v, np.sqrt(1 - u * u - v * v)])
    assert np.degrees(np.arccos(min(normal @ half, 1.0))) < 1.5


def test_fresnel_lambert_known_value_and_rim():
    ior = 1.5
    f0 = ((ior - 1) / (ior + 1)) ** 2
    image = _render(diffuse_model="fresnel-lambert", ior=ior)
    np.testing.assert_allclose(image[16, 16], _KD * (1 - f0) ** 2, rtol=1e-13)
    lambert = _render()
    inside = ds.interior_mask(_SIZE, _SIZE, _SPHERE)
    ratio = image[inside, 0] / lambert[inside, 0]
    # Transmission falls towards the rim, where Fresnel reflection grows.
    assert ratio.max() == pytest.approx((1 - f0) ** 2, rel=1e-9)
    assert ratio.min() < 0.9 * ratio.max()


@pytest.mark.parametrize("diffuse_model", ["lambert", "oren-nayar", "fresnel-lambert"])
@pytest.mark.parametrize("specular_model", ["none", "phong", "blinn", "beckmann"])
def test_light_below_the_horizon_leaves_only_ambient(diffuse_model, specular_model):
    ambient = np.array([0.01, 0.02, 0.03])
    image = _render(diffuse_model=diffuse_model, specular_model=specular_model,
                    diffuse_roughness=0.3, alpha=10.0, specular=_KS, ambient=ambient,
                    background=0.5, light=(0, 0, -1), supersample="box")
    inside = ds.interior_mask(_SIZE, _SIZE, _SPHERE)
    # (The box filter's weights sum to 1 up to rounding.)
    np.testing.assert_allclose(image[inside],
                               np.broadcast_to(ambient, (inside.sum(), 3)), rtol=1e-14)
    assert np.all(np.isfinite(image))


def test_phong_over_lambert_matches_the_reference():
    scene = dict(sphere=_SPHERE, alpha=12.0, specular=_KS, diffuse=_KD,
                 light=(0.3, 0.2, 1.0), supersample=3)
    for model in ("phong", "blinn"):
        reference = ds.render_sphere(_SIZE, _SIZE, model=model, **scene)
        foreign = ds.render_foreign(_SIZE, _SIZE, specular_model=model, **scene)
        np.testing.assert_allclose(foreign, reference, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize(
    "bad",
    [
        dict(diffuse_model="minnaert"),
        dict(specular_model="ggx"),
        dict(fresnel="conductor"),
        dict(specular_model="phong"),  # no alpha
        dict(diffuse_roughness=-0.1),
        dict(specular_roughness=0.0),
        dict(ior=1.0),
        dict(supersample="tent"),
        dict(light=(0, 0, 0)),
    ],
)
def test_bad_arguments_raise(bad):
    with pytest.raises(ValueError):
        _render(**bad)
