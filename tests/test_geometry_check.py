"""The geometry check: a highlight of another shape over the right sphere and light
is `converged`, the same highlight given a wrong sphere or light is not.

The foreign highlight is data_synth's GGX lobe (Smith masking, Schlick Fresnel)
over a Lambertian diffuse, fitted with Blinn: no exponent has its long tails, so
the robust error of alpha is far above the classical one, yet alpha is well
determined. All fits share one image shape (128×128) and a fixed light.
"""

import numpy as np
import pytest
from helpers import same_fit

import data_synth as ds
import fitshade as fs
from fitshade import disc
from fitshade._fit.geometry_check import moved_normals
from fitshade.bench.foreign import tilted

SIZE = 128
SPHERE = (64.3, 63.8, 57.0)
LIGHT = (0.3, 0.4, 1.0)
DIFFUSE = (0.3, 0.2, 0.25)


def _sixteen_bit(linear):
    return (ds.quantise(np.clip(linear, 0, 1), 16) / 65535.0).astype(np.float32)


@pytest.fixture(scope="module")
def ggx_image():
    return _sixteen_bit(ds.render_foreign(
        SIZE, SIZE, sphere=SPHERE, diffuse=DIFFUSE, specular=0.3,
        specular_model="trowbridge-reitz", specular_roughness=0.15, ambient=0.02,
        light=LIGHT))


def _fit(image, sphere=SPHERE, light=LIGHT, model=fs.Blinn(), **options):
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*sphere), light=fs.Directional(light))
    return fs.fit(image, scene, model, supersample=1, **options)


def test_ggx_distribution_is_normalised_and_masking_has_its_limits():
    # ∫ D(N·H) (N·H) dω_H = 1 over the hemisphere: 2π ∫₀¹ D(c) c dc.
    c = np.linspace(0, 1, 200001)
    for m in (0.05, 0.15, 0.5):
        integral = 2 * np.pi * np.trapezoid(ds.foreign.ggx_distribution(c, m) * c, c)
        assert integral == pytest.approx(1, rel=1e-4)
        masking = ds.foreign.smith_ggx_masking(np.array([0.0, 1.0]), m)
        np.testing.assert_allclose(masking, [0.0, 1.0], atol=1e-15)
    # The lobe's tails: at tan θ = 3m, D/D(1) = m⁴(1 + t²)²/(m² + t²)², which is
    # (1 + 9m²)²/100, far more than Beckmann's exp(−9)(1 + t²)².
    m = 0.15
    cos_half = np.cos(np.arctan(3 * m))
    ratio = ds.foreign.ggx_distribution(cos_half, m) / ds.foreign.ggx_distribution(1, m)
    assert ratio == pytest.approx((1 + 9 * m**2) ** 2 / 100, rel=1e-12)
    assert ratio > 50 * (ds.foreign.beckmann_distribution(cos_half, m)
                         / ds.foreign.beckmann_distribution(1.0, m))


@pytest.mark.parametrize("move", [(0.03, 0.0, 0.0), (0.0, -0.02, 0.0),
                                  (0.01, 0.02, 0.03), (0.0, 0.0, -0.04)])
def test_moved_normals_are_those_of_the_moved_sphere(move):
    # The check's normals of a moved sphere against fitshade.disc's for that sphere
    # (centre offsets in radii, eye space y up, then the log radius).
    cx, cy, r = 40.2, 39.7, 30.0
    moved = (cx + move[0] * r, cy - move[1] * r, r * np.exp(move[2]))
    inside = np.flatnonzero(disc.wholly_inside(80, 80, (cx, cy, r))
                            & disc.wholly_inside(80, 80, moved))
    normal = disc.sample_normals(inside, 80, (cx, cy, r), 2)
    expected = disc.sample_normals(inside, 80, moved, 2)
    # JAX computes in float32.
    np.testing.assert_allclose(np.asarray(moved_normals(normal, np.asarray(move))),
                               expected, atol=2e-6)


def test_ggx_highlight_is_converged_identifiable_and_not_adequate(ggx_image):
    result = _fit(ggx_image)
    # The robust error alone would fail the precision test (3 SE within 5 %).
    assert 3 * float(result.stderr.alpha) > 0.05 * float(result.material.alpha)
    assert bool(result.converged) and bool(result.identifiable)
    assert not bool(result.adequate)
    # The Blinn exponent whose lobe matches GGX's core, 2/m² − 2 = 87, and above:
    # the long tails pull it up.
    assert 80 < float(result.material.alpha) < 130


def test_fit_batch_gives_each_image_the_checked_answer_of_fit(ggx_image):
    # The batched program leaves the check out; the images that may ask it are
    # fitted one by one, so a batch mixing a GGX highlight (converged only through
    # the check) and a wrong radius (not converged) has fit's flags and alphas.
    wrong = (SPHERE[0], SPHERE[1], 0.95 * SPHERE[2])
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    small = fs.Scene(SIZE, SIZE, fs.Sphere(*wrong), light=fs.Directional(LIGHT))
    for scene_, sphere in ((scene, SPHERE), (small, wrong)):
        batch = fs.fit_batch(np.stack([ggx_image, ggx_image]), scene_, fs.Blinn(),
                             supersample=1)
        alone = _fit(ggx_image, sphere=sphere)
        assert np.all(np.asarray(batch.converged) == bool(alone.converged))
        assert same_fit(batch.material.alpha, alone.material.alpha,
                        alone.stderr.alpha)
    assert bool(_fit(ggx_image).converged)


def test_ggx_highlight_with_a_free_light_is_converged(ggx_image):
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE),
                     light=fs.Directional((0.33, 0.37, 1.0)))
    result = fs.fit(ggx_image, scene, fs.Blinn(), supersample=1,
                    free=fs.Free(light=True))
    assert bool(result.converged) and bool(result.identifiable)


@pytest.mark.parametrize("sphere,light", [
    ((SPHERE[0] + 0.05 * SPHERE[2], SPHERE[1], SPHERE[2]), LIGHT),  # centre 5 % of r
    ((SPHERE[0], SPHERE[1] + 0.02 * SPHERE[2], SPHERE[2]), LIGHT),  # centre 2 % of r
    ((SPHERE[0], SPHERE[1], 0.95 * SPHERE[2]), LIGHT),  # radius 5 % short
    ((SPHERE[0], SPHERE[1], 1.03 * SPHERE[2]), LIGHT),  # radius 3 % long
    (SPHERE, tilted(LIGHT, 10.0)),  # the light 10° off
    (SPHERE, tilted(LIGHT, -5.0)),
])
def test_ggx_highlight_given_the_wrong_geometry_is_not_converged(ggx_image, sphere,
                                                                light):
    result = _fit(ggx_image, sphere=sphere, light=light)
    assert not bool(result.converged), (float(result.material.alpha),
                                        float(result.stderr.alpha))


def test_right_model_with_the_wrong_radius_is_not_converged():
    # The exact model: the robust error grows with the misfit, and the geometry
    # explains it.
    image = _sixteen_bit(ds.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="phong", alpha=120.0, specular=0.5,
        diffuse=DIFFUSE, ambient=0.02, light=LIGHT))
    right = _fit(image, model=fs.Phong())
    assert bool(right.converged) and bool(right.adequate)
    for scale in (0.95, 0.98):
        wrong = _fit(image, sphere=(SPHERE[0], SPHERE[1], scale * SPHERE[2]),
                     model=fs.Phong())
        assert not bool(wrong.converged), scale


@pytest.mark.parametrize("model", [fs.Phong(), fs.Blinn()])
def test_highlight_free_rough_diffuse_is_not_identifiable(model):
    linear = ds.render_foreign(SIZE, SIZE, sphere=SPHERE, diffuse=DIFFUSE,
                               diffuse_model="oren-nayar", diffuse_roughness=0.4,
                               ambient=0.02, light=LIGHT)
    result = _fit(_sixteen_bit(ds.add_noise(linear, 0.004, seed=5)), model=model)
    assert not bool(result.identifiable) and not bool(result.converged)
