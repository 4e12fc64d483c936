"""Clipped highlights: censored pixels ("at least this bright"), against data_synth."""

import numpy as np
import pytest

import data_synth
import fitshade as fs
from fitshade.images import read_image, write_image

SIZE = 128
SPHERE = (64.0, 64.0, 56.0)
LIGHT = (0.3, 0.25, 1.0)
COLOURS = dict(specular=(0.9, 0.8, 0.7), diffuse=(0.3, 0.25, 0.2), ambient=0.02)
NOISE = 1e-3
SCENE = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))


def render(alpha: float, **colours) -> np.ndarray:
    return data_synth.render_sphere(width=SIZE, height=SIZE, sphere=SPHERE,
                                    model="phong", alpha=alpha, light=LIGHT,
                                    **(colours or COLOURS))


def clipped_image(alpha: float, fraction: float, noise: float = NOISE,
                  seed: int = 0):
    """A noisy render scaled so that `fraction` of its highlight's pixels (the
    specular term above a tenth of its peak) are at the top, 1.0 (with `fraction`
    0, so that its peak is 0.8): `(image, the scale it was divided by)`."""
    highlight = render(alpha, specular=1.0, diffuse=0.0, ambient=0.0)[..., 0] > 0.1
    noisy = data_synth.add_noise(render(alpha), noise, seed)
    if fraction == 0:
        level = noisy.max() / 0.8
        return (noisy / level).astype(np.float32), level
    level = float(np.quantile(noisy.max(-1)[highlight], 1 - fraction))
    return (np.minimum(noisy, level) / level).astype(np.float32), level


def through_png(image: np.ndarray, path) -> np.ndarray:
    write_image(path, image, bits=16, colorspace="linear")
    return read_image(path, "linear").linear


def top_pixels(image: np.ndarray) -> np.ndarray:
    return np.any(image == 1.0, axis=-1)


def predicted_below_top(image: np.ndarray, result) -> int:
    """How many pixels with a channel at 1.0 data_synth's render of the fitted
    material puts below 1.0 in every such channel: the ones that enter the fit."""
    m = result.material
    again = data_synth.render_sphere(
        width=SIZE, height=SIZE, sphere=SPHERE, model="phong",
        alpha=float(m.alpha), light=LIGHT, specular=np.asarray(m.specular),
        diffuse=np.asarray(m.diffuse), ambient=np.asarray(m.ambient))
    at_top = image == 1.0
    below = np.all(~at_top | (again < 1.0), axis=-1)
    return int(np.count_nonzero(top_pixels(image) & below))


CASES = (  # alpha, share of the highlight clipped, how the image reaches the fit
    (50.0, 0.05, "memory"),
    (120.0, 0.25, "png"),
    (300.0, 0.6, "memory"),
    (80.0, 0.6, "png"),
)


@pytest.fixture(scope="module")
def fits(tmp_path_factory):
    """Per case: the image, its censored fit and its fit with the clipped pixels
    dropped (given as `exclude`)."""
    folder = tmp_path_factory.mktemp("clipping")
    found = {}
    for alpha, fraction, path in CASES:
        image, _ = clipped_image(alpha, fraction)
        if path == "png":
            image = through_png(image, folder / f"a{alpha:g}-{fraction:g}.png")
        censored = fs.fit(image, SCENE, fs.Phong())
        dropped = fs.fit(image, SCENE, fs.Phong(), exclude=top_pixels(image))
        found[alpha, fraction, path] = image, censored, dropped
    return found


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]:g}-{c[1]:g}-{c[2]}")
def test_a_clipped_highlight_gives_alpha_within_its_errors(fits, case):
    alpha = case[0]
    image, result, _ = fits[case]
    error = float(result.material.alpha) - alpha
    assert abs(error) < 3 * float(result.stderr.alpha), case
    assert abs(error) / alpha < 0.02, case
    assert bool(result.converged), case


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]:g}-{c[1]:g}-{c[2]}")
def test_clipped_counts_the_censored_pixels(fits, case):
    image, result, dropped = fits[case]
    top = top_pixels(image)
    # The highlight lies well inside the outline: every clipped pixel is interior.
    assert not np.any(top & ~data_synth.interior_mask(SIZE, SIZE, SPHERE))
    assert int(result.clipped) == np.count_nonzero(top) > 1
    # Pixels a caller leaves out are not censored.
    assert int(dropped.clipped) == 0


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]:g}-{c[1]:g}-{c[2]}")
def test_the_clipped_pixels_that_enter_are_those_predicted_below_the_top(fits, case):
    # The one-sided residual: a clipped pixel enters where the fitted material
    # (rendered by data_synth) is below the clip level, and only there.
    image, result, dropped = fits[case]
    entered = int(result.pixels) - int(dropped.pixels)
    assert entered == predicted_below_top(image, result), case


def test_clipped_pixels_predicted_below_the_top_enter():
    # Noise lifts some pixels whose radiance is below the clip level to it: those
    # enter the fit (the loop puts pixels back, not only takes them out).
    image, _ = clipped_image(100.0, 0.6, noise=3e-3)
    result = fs.fit(image, SCENE, fs.Phong())
    dropped = fs.fit(image, SCENE, fs.Phong(), exclude=top_pixels(image))
    entered = int(result.pixels) - int(dropped.pixels)
    assert entered >= 1
    assert entered == predicted_below_top(image, result)
    assert int(result.clipped) == np.count_nonzero(top_pixels(image))
    assert abs(float(result.material.alpha) - 100) < 3 * float(result.stderr.alpha)


def test_censoring_is_no_worse_than_dropping(fits):
    # With the highlight's core 60 % clipped, censored alpha is at least as close
    # to the truth as alpha with the clipped pixels dropped, to within a fifth of
    # its standard error.
    for (alpha, fraction, _), (_, censored, dropped) in fits.items():
        if fraction < 0.6:
            continue
        ours = abs(float(censored.material.alpha) - alpha)
        theirs = abs(float(dropped.material.alpha) - alpha)
        assert ours <= theirs + 0.2 * float(censored.stderr.alpha)


def test_an_unclipped_image_has_no_censored_pixels():
    image, _ = clipped_image(120.0, 0.0)
    result = fs.fit(image, SCENE, fs.Phong())
    assert int(result.clipped) == 0
    # Every pixel wholly inside the outline (its four corners inside) enters.
    cx, cy, r = SPHERE
    corners = [np.hypot(np.arange(SIZE)[None, :] + dx - cx,
                        np.arange(SIZE)[:, None] + dy - cy) < r
               for dx in (0, 1) for dy in (0, 1)]
    assert int(result.pixels) == np.count_nonzero(np.logical_and.reduce(corners))
    error = float(result.material.alpha) - 120.0
    assert abs(error) < 3 * float(result.stderr.alpha)


def test_a_single_pixel_at_one_is_not_clipped():
    # One pixel at the maximum is a bright pixel, not a file's top code.
    image, _ = clipped_image(120.0, 0.0)
    image = image / image.max()
    assert np.count_nonzero(top_pixels(image)) == 1
    result = fs.fit(image, SCENE, fs.Phong())
    assert int(result.clipped) == 0


def test_fit_batch_censors_each_image_as_fit_does(fits):
    cases = [(120.0, 0.25, "png"), (300.0, 0.6, "memory")]
    unclipped, _ = clipped_image(120.0, 0.0)
    images = np.stack([unclipped] + [fits[c][0] for c in cases])
    batch = fs.fit_batch(images, SCENE, fs.Phong())
    singles = [fs.fit(unclipped, SCENE, fs.Phong())] + [fits[c][1] for c in cases]
    for i, single in enumerate(singles):
        assert int(batch.clipped[i]) == int(single.clipped)
        assert int(batch.pixels[i]) == int(single.pixels)
        np.testing.assert_allclose(float(batch.material.alpha[i]),
                                   float(single.material.alpha), rtol=2e-3)
