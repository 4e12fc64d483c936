"""A lens's blur in the pixel model: the response's samples, the blurred render and
the fit of blurred images, against data_synth's float64 reference."""

import json
import math

import numpy as np
import pytest
from helpers import run_cli

import data_synth
import fitshade as fs
from fitshade import disc
from fitshade.cli import arguments
from fitshade.images import read_image
from fitshade.response import MAX_BLUR, PixelResponse

_LIGHT = (-0.3, 0.4, 1.0)
_SHADING = dict(specular=0.6, diffuse=(0.5, 0.3, 0.2), ambient=0.02)


def _blurred_reference(size, sphere, sigma, alpha, *, fine=4, supersample=2,
                       background=0.05, shading=None):
    """data_synth's render at `fine` times the resolution, blurred by `fine·sigma`
    and averaged over `fine×fine` blocks: each pixel is `box(1 px) ⊛
    Gaussian(sigma)` of the radiance, from `(fine·supersample)²` samples."""
    big = data_synth.render_sphere(
        size * fine, size * fine, sphere=tuple(c * fine for c in sphere),
        model="phong", alpha=alpha, light=_LIGHT, background=background,
        supersample=supersample, **(shading or _SHADING))
    big = data_synth.gaussian_blur(big, sigma * fine)
    return big.reshape(size, fine, size, fine, 3).mean(axis=(1, 3))


def _scene(size, sphere, background=0.05):
    return fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(_LIGHT),
                    background=(background,) * 3)


# ------------------------------------------------------------- the response's samples


@pytest.mark.parametrize("k", range(1, 9))
def test_without_blur_the_samples_are_the_pixel_grid(k):
    response = PixelResponse(k)
    assert np.array_equal(response.offsets(), (np.arange(k) + 0.5) / k)
    assert response.reach() == 0
    # The normals at those offsets, written out from DESIGN.md's mapping.
    width, sphere = 40, (19.3, 20.6, 15.0)
    index = np.flatnonzero(disc.wholly_inside(40, width, sphere))
    rows, columns = np.divmod(index, width)
    grid = (np.arange(k) + 0.5) / k
    x = columns[None, None, :] + grid[None, :, None]
    y = rows[None, None, :] + grid[:, None, None]
    dx, dy = np.broadcast_arrays(x - sphere[0], sphere[1] - y)
    z = np.sqrt(np.maximum(sphere[2] ** 2 - dx**2 - dy**2, 0))
    expected = (np.stack([dx, dy, z], axis=-1) / sphere[2]).reshape(k * k, -1, 3)
    got = disc.sample_normals(index, width, sphere, response.offsets())
    assert np.array_equal(got, expected)
    assert np.array_equal(disc.wholly_inside(40, width, sphere, response.reach()),
                          disc.wholly_inside(40, width, sphere))


@pytest.mark.parametrize("sigma", [0.3, 0.7, 1.5, 4.0])
def test_blurred_samples_are_quantiles_of_the_footprint(sigma):
    response = PixelResponse(2, blur=sigma)
    offsets = response.offsets()
    n = offsets.size
    assert n == response.per_side() and 2 <= n and n * n <= 64
    # box(1 px) ⊛ Gaussian(sigma) integrated numerically: its distribution
    # function at each offset is (i + 0.5)/n.
    # The density is Φ(x/σ) − Φ((x − 1)/σ); its running integral is taken here.
    x = np.linspace(-10 * sigma, 1 + 10 * sigma, 400001)
    normal = np.vectorize(lambda z: 0.5 * (1 + math.erf(z / math.sqrt(2))))
    density = normal(x / sigma) - normal((x - 1) / sigma)
    cdf = np.concatenate([[0], np.cumsum((density[1:] + density[:-1]) / 2
                                         * np.diff(x))])
    np.testing.assert_allclose(np.interp(offsets, x, cdf), (np.arange(n) + 0.5) / n,
                               atol=2e-6)
    np.testing.assert_allclose(offsets + offsets[::-1], 1, atol=1e-9)
    # The footprint reaches past every sample.
    assert response.reach() >= max(offsets[-1] - 1, -offsets[0])


@pytest.mark.parametrize("kwargs, error", [
    (dict(blur=-0.1), ValueError), (dict(blur=MAX_BLUR + 0.5), ValueError),
    (dict(blur=float("nan")), ValueError), (dict(blur=float("inf")), ValueError),
    (dict(blur="1"), TypeError), (dict(blur=True), TypeError),
    (dict(blur=1.0, blur_stderr=-0.1), ValueError),
    (dict(blur=1.0, blur_stderr=float("nan")), ValueError),
])
def test_response_refuses_a_bad_blur(kwargs, error):
    with pytest.raises(error, match="blur"):
        PixelResponse(2, **kwargs)


def test_response_modes_and_their_other_sampling():
    given, found = PixelResponse(1, blur=0.7), PixelResponse(1, blur=0.7,
                                                             blur_stderr=0.2)
    assumed = PixelResponse(1, known=False)
    assert (assumed.mode, given.mode, found.mode) == (0, 1, 2)
    other = found.other()
    assert (other.supersample, other.known, other.blur_stderr) == (1, True, 0.2)
    assert other.blur == pytest.approx(0.9)
    assert assumed.other().supersample == 2 and assumed.other().blur == 0
    assert PixelResponse(4, blur=MAX_BLUR, blur_stderr=1).other().blur == MAX_BLUR
    np.testing.assert_allclose(found.as_array(), [1, 2, 0.7], rtol=1e-7)
    # The command line's bound is the library's.
    assert arguments.MAX_BLUR == MAX_BLUR


# ----------------------------------------------------------------------- rendering


@pytest.mark.parametrize("sigma", [0.7, 1.5])
def test_blurred_render_matches_reference(sigma):
    size, sphere, alpha = 64, (31.3, 32.6, 24.0), 80.0
    scene = _scene(size, sphere)
    ours = np.asarray(fs.render(scene, fs.Material(alpha, **_SHADING), fs.Phong(),
                                supersample=16, blur=sigma))
    reference = _blurred_reference(size, sphere, sigma, alpha, fine=8)
    error = np.abs(ours - reference).max(axis=-1)
    centre = np.hypot(np.arange(size)[None] + 0.5 - sphere[0],
                      np.arange(size)[:, None] + 0.5 - sphere[1])
    outline = np.abs(centre - sphere[2]) < 3 * sigma
    highlight = reference.max(axis=-1) > 0.5 * reference.max()
    assert outline.sum() > 100 and highlight.sum() > 10
    assert error[highlight].max() < 1e-3
    assert error[outline].max() < 1e-3
    # The outline is blurred into the background: outside the sphere the render
    # is no longer the background alone.
    beyond = (centre > sphere[2] + 0.5 * sigma) & (centre < sphere[2] + sigma)
    assert beyond.sum() > 40
    assert np.all(np.abs(ours[beyond] - 0.05).max(axis=-1) > 1e-3)


def test_render_refuses_a_bad_blur():
    scene = _scene(16, (8.0, 8.0, 6.0))
    for blur in (-1.0, MAX_BLUR * 2, float("nan")):
        with pytest.raises(ValueError, match="blur"):
            fs.render(scene, fs.Material(10.0), fs.Phong(), blur=blur)


# ------------------------------------------------------------------------- fitting

_SIZE, _SPHERE = 128, (63.4, 64.7, 52.0)
_NOISE = 0.02
# blur: (alpha, the model's own bias allowed). Equal-weight quantiles gather each
# tail of the footprint into one point, so the model blurs a little less than the
# lens; at σ = 1.5 alpha comes out about 2-3 % low (`fitshade.response`).
_CASES = {0.7: (200.0, 0.01), 1.5: (100.0, 0.03)}


@pytest.fixture(scope="module")
def blurred_images():
    return {sigma: data_synth.add_noise(
        _blurred_reference(_SIZE, _SPHERE, sigma, alpha), _NOISE, seed=7)
        for sigma, (alpha, _) in _CASES.items()}


@pytest.mark.parametrize("sigma", sorted(_CASES))
def test_fit_with_the_known_blur_recovers_alpha(blurred_images, sigma):
    alpha, bias = _CASES[sigma]
    image, scene = blurred_images[sigma], _scene(_SIZE, _SPHERE)
    result = fs.fit(image, scene, fs.Phong(),
                    response=PixelResponse(1, blur=sigma))
    fitted, stderr = float(result.material.alpha), float(result.stderr.alpha)
    assert fs.reason_name(result.reason) == "converged"
    assert float(result.blur) == pytest.approx(sigma, rel=1e-6)
    assert abs(fitted - alpha) < 3 * stderr + bias * alpha
    assert abs(fitted / alpha - 1) < 0.05
    # Not modelling the blur leaves alpha far too low: the effect is real.
    sharp = fs.fit(image, scene, fs.Phong(), response=PixelResponse(1))
    off = float(sharp.material.alpha)
    assert alpha - off > 10 * float(sharp.stderr.alpha)
    assert off / alpha < 0.9


def test_found_blur_converges_only_where_alpha_holds_across_its_error(
        blurred_images):
    image, scene = blurred_images[0.7], _scene(_SIZE, _SPHERE)

    def reason(stderr):
        result = fs.fit(image, scene, fs.Phong(),
                        response=PixelResponse(1, blur=0.7, blur_stderr=stderr))
        return fs.reason_name(result.reason)

    # alpha moves by about a third of a per cent per 0.01 px of blur here, its
    # own standard error is about 1.5 %.
    assert reason(0.01) == "converged"
    assert reason(0.2) == "sampling_dependent"


# ---------------------------------------------------------------- the command line


def test_render_blur_round_trip(tmp_path, capsys):
    out = tmp_path / "blurred.exr"
    status, said, err = run_cli(capsys, "render", "--size", "64", "--alpha", "80",
                                "--sphere", "31.3,32.6,24", "--light", "-0.3,0.4,1",
                                "--specular", "0.6", "--diffuse", "0.5,0.3,0.2",
                                "--ambient", "0.04", "--background", "0.05,0.05,0.05",
                                "--supersample", "8", "--blur", "0.7", "-o", out)
    assert status == 0, err
    assert "blur 0.7 px" in said
    image = read_image(str(out)).linear
    # The command line's ambient is a multiple of kd; data_synth's is radiance.
    kd = np.array([0.5, 0.3, 0.2])
    reference = _blurred_reference(
        64, (31.3, 32.6, 24.0), 0.7, 80.0, fine=8, supersample=1,
        shading=dict(specular=0.6, diffuse=kd, ambient=0.04 * kd))
    # The same 8×8 samples per pixel: edges included, to the file's precision.
    np.testing.assert_allclose(image, reference, atol=2e-3)
    status, out_json, err = run_cli(capsys, "fit", out, "--sphere", "31.3,32.6,24",
                                    "--light", "-0.3,0.4,1", "--blur", "0.7",
                                    "--json")
    assert status == 0, err
    record = json.loads(out_json)
    assert record["blur"] == 0.7
    # A highlight about 2σ wide: the model's own bias is a few per cent here.
    assert abs(record["alpha"] / 80 - 1) < 0.05


def test_fit_refuses_a_bad_blur(tmp_path, capsys):
    status, _, err = run_cli(capsys, "fit", tmp_path / "missing.png", "--blur", "9")
    assert status == 2
    assert "--blur" in err and len(err.strip().splitlines()) == 1
