"""Standard errors that hold under misfit and with a found sphere.

The colours' standard errors are the larger of the classical and the tile sandwich
one, as alpha's: renders of another reflectance model give colour ratios within
three of them of the truth (or no `converged`), white noise on the fit's own model
leaves them near the classical ones. A sphere found from the image adds its part
(`fit(..., sphere_uncertainty=)`), so alpha's error covers the truth.
"""

import numpy as np
import pytest

import data_synth as ds
import fitshade as fs
from fitshade._fit.sums import tile_sums
from fitshade.detect import find_sphere

LIGHT = (0.3, 0.4, 1.0)
SIZE = 96
SPHERE = (48.3, 47.6, 42.0)
DIFFUSE = np.array([0.3, 0.2, 0.25])
SPECULAR = np.array([0.5, 0.4, 0.3])  # tinted


def _scene(sphere=SPHERE, size=SIZE):
    return fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(LIGHT))


def _ratio_z(value, stderr, truth):
    """Per channel, how many standard errors the colour's ratio to green lies from
    the truth's (the ratio's error from both colours' in quadrature)."""
    value, stderr = np.asarray(value, np.float64), np.asarray(stderr, np.float64)
    ratio = value / value[1]
    ratio_se = ratio * np.hypot(stderr / value, stderr[1] / value[1])
    return np.delete((ratio - truth / truth[1]) / ratio_se, 1)


@pytest.mark.parametrize("diffuse_model,specular_model,model", [
    ("fresnel-lambert", "blinn", fs.Blinn()),
    ("oren-nayar", "phong", fs.Phong()),
])
def test_foreign_renders_colour_ratios_within_their_errors(diffuse_model,
                                                           specular_model, model):
    linear = ds.render_foreign(
        SIZE, SIZE, sphere=SPHERE, diffuse=tuple(DIFFUSE), specular=tuple(SPECULAR),
        diffuse_model=diffuse_model, diffuse_roughness=0.5,
        specular_model=specular_model, alpha=80.0, ambient=0.02, light=LIGHT)
    image = ds.add_noise(linear, 0.003, seed=1).astype(np.float32)
    r = fs.fit(image, _scene(), model, supersample=1)
    if not bool(r.converged):
        return
    m, se = r.material, r.stderr
    # Both weightings of the diffuse term are grey: its colour keeps kd's ratios.
    for value, stderr, truth in ((m.specular, se.specular, SPECULAR),
                                 (m.diffuse, se.diffuse, DIFFUSE)):
        z = _ratio_z(value, stderr, truth)
        assert np.all(np.abs(z) <= 3), (diffuse_model, z, value, stderr)


def test_white_noise_robust_colour_errors_near_classical():
    linear = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, model="phong", alpha=80.0,
                              specular=tuple(SPECULAR), diffuse=tuple(DIFFUSE),
                              ambient=0.02, light=LIGHT, supersample=1)
    for seed in (0, 1):
        image = ds.add_noise(linear, 0.01, seed=seed).astype(np.float32)
        robust = fs.fit(image, _scene(), fs.Phong(), supersample=1)
        white = fs.fit(image, _scene(), fs.Phong(), supersample=1,
                       uncertainty="white")
        assert bool(robust.converged)
        for block in ("specular", "diffuse", "ambient"):
            ratio = (np.asarray(getattr(robust.stderr, block))
                     / np.asarray(getattr(white.stderr, block)))
            assert np.all((ratio >= 1 - 1e-4) & (ratio <= 1.5)), (block, ratio)


@pytest.mark.parametrize("noise,seed", [(0.0, 0), (0.0, 1), (0.01, 2), (0.01, 3)])
def test_found_sphere_alpha_error_covers_the_truth(noise, seed):
    size, alpha = 128, 30.0
    rng = np.random.default_rng(seed)
    sphere = (size / 2 + rng.uniform(-3, 3), size / 2 + rng.uniform(-3, 3),
              size * rng.uniform(0.38, 0.45))
    linear = ds.render_sphere(size, size, sphere=sphere, model="phong", alpha=alpha,
                              specular=(0.5, 0.45, 0.4), diffuse=tuple(DIFFUSE),
                              ambient=0.02, light=LIGHT, supersample=2)
    if noise:
        linear = ds.add_noise(linear, noise, seed=seed)
    image = (ds.quantise(np.clip(linear, 0, 1), 8) / 255.0).astype(np.float32)
    found, stderr = find_sphere(image, with_stderr=True)
    assert np.all(np.abs(np.subtract(found, sphere)) <= 3 * np.asarray(stderr))
    scene = _scene(found, size)
    plain = fs.fit(image, scene, fs.Phong(), supersample=2)
    r = fs.fit(image, scene, fs.Phong(), supersample=2, sphere_uncertainty=stderr)
    assert float(r.material.alpha) == float(plain.material.alpha)
    assert float(r.stderr.alpha) > float(plain.stderr.alpha)
    assert abs(float(r.material.alpha) - alpha) <= 3 * float(r.stderr.alpha)
    assert np.all(np.asarray(r.stderr.specular) >= np.asarray(plain.stderr.specular))


def test_a_held_colour_keeps_no_error_with_the_spheres_part():
    # A colour the fit holds (ambient zero, a grey specular's tie) has a NaN
    # error; the sphere's part widens the others and leaves it NaN.
    linear = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, model="phong", alpha=30.0,
                              specular=0.45, diffuse=tuple(DIFFUSE), light=LIGHT,
                              supersample=2)
    image = ds.add_noise(linear, 0.01, seed=4).astype(np.float32)
    free = fs.Free(specular="grey", ambient="zero")
    plain = fs.fit(image, _scene(), fs.Phong(), free=free, supersample=2)
    r = fs.fit(image, _scene(), fs.Phong(), free=free, supersample=2,
               sphere_uncertainty=(0.2, 0.2, 0.1))
    assert np.all(np.isnan(np.asarray(r.stderr.ambient)))
    assert float(r.stderr.alpha) >= float(plain.stderr.alpha)
    assert np.all(np.asarray(r.stderr.diffuse) >= np.asarray(plain.stderr.diffuse))
    assert abs(float(r.material.alpha) - 30.0) <= 3 * float(r.stderr.alpha)


@pytest.mark.parametrize("bad", [(0.1, 0.1), (0.1, -0.1, 0.1), np.ones((3, 3)) * 2
                                 - 3 * np.eye(3), (np.nan, 0.1, 0.1)])
def test_sphere_uncertainty_is_checked(bad):
    image = np.zeros((SIZE, SIZE, 3), np.float32)
    with pytest.raises(ValueError, match="sphere_uncertainty"):
        fs.fit(image, _scene(), fs.Phong(), sphere_uncertainty=bad)


@pytest.mark.parametrize("size", [4096, 4100])  # blocked, and a running sum
def test_tile_sums_match_float64(size):
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(3, size)).astype(np.float32)
    cuts = np.sort(rng.choice(np.arange(1, size), 9, replace=False))
    bounds = np.concatenate([[0], cuts, [size]])
    starts = np.stack([bounds[:5], bounds[5:10]]).astype(np.int32)
    ends = np.stack([bounds[1:6], bounds[6:11]]).astype(np.int32)
    starts[1, -1] = ends[1, -1] = 0  # an empty tile
    got = np.asarray(tile_sums(list(rows), starts, ends))
    want = np.zeros((3, 5))
    for g in range(2):
        for t in range(5):
            want[:, t] += rows[:, starts[g, t]:ends[g, t]].astype(np.float64).sum(1)
    np.testing.assert_allclose(got, want, atol=1e-4)
