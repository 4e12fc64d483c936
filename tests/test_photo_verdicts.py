"""Verdicts on photo-like images: each of data_synth's photographic degradations
applied to its float64 render, fitted as the command line fits a photograph (the
pixel response found from the outline), and held to the verdict's two properties:

- a converged α is right: within 3 standard errors of the truth where the image is
  the model's (noise, clipping, exposure, a lamp, a frame), within 5 % where the
  degradation is a misfit the model does not describe (demosaicing, JPEG, a light
  known roughly);
- where the image clearly supports the right answer, the fit says so (converged).

Every image is 112×112 with a sphere of radius 46 (the cut sphere's frame too), so
that the fits share a few compiled programs: the unblurred response, the two blurs
and the lamp's falloff.
"""

import functools

import numpy as np
import pytest

import data_synth as ds
import fitshade as fs
from data_synth import photo

SIZE = 112
SPHERE = (56.3, 55.6, 46.0)
LIGHT = (-0.3, 0.4, 1.0)
SHADING = dict(specular=(0.55, 0.5, 0.45), diffuse=(0.35, 0.25, 0.2), ambient=0.02)
BACKGROUND = 0.03
NOISE = 0.004  # linear, before quantisation
ALPHA = 100.0
SAMPLES = 4  # a camera pixel integrates its area: 4×4 samples per pixel


def _scene(sphere=SPHERE, light=None) -> fs.Scene:
    return fs.Scene(SIZE, SIZE, fs.Sphere(*sphere),
                    light=light or fs.Directional(LIGHT),
                    background=(BACKGROUND,) * 3)


@functools.cache
def _render(alpha=ALPHA, size=SIZE, sphere=SPHERE) -> np.ndarray:
    image = ds.render_sphere(size, size, sphere=sphere, model="phong", alpha=alpha,
                             light=LIGHT, background=BACKGROUND, supersample=SAMPLES,
                             **SHADING)
    image.flags.writeable = False
    return image


def _blurred(alpha: float, sigma: float, fine: int = 4) -> np.ndarray:
    """Each pixel `box(1 px) ⊛ Gaussian(sigma)` of the radiance: rendered at `fine`
    times the resolution, blurred by `fine·sigma`, averaged over `fine×fine`."""
    big = ds.render_sphere(SIZE * fine, SIZE * fine,
                           sphere=tuple(c * fine for c in SPHERE), model="phong",
                           alpha=alpha, light=LIGHT, background=BACKGROUND,
                           supersample=2, **SHADING)
    big = ds.gaussian_blur(big, sigma * fine)
    return big.reshape(SIZE, fine, SIZE, fine, 3).mean(axis=(1, 3))


def _linear16(linear: np.ndarray) -> np.ndarray:
    """A 16-bit linear file's values: clipped to [0, 1] (1.0 is the top code)."""
    return (ds.quantise(np.clip(linear, 0, 1), 16) / 65535).astype(np.float32)


def _srgb8(linear: np.ndarray) -> np.ndarray:
    """An 8-bit sRGB file's values, decoded to linear."""
    codes = ds.quantise(ds.srgb_encode(np.clip(linear, 0, 1)), 8)
    return ds.srgb_decode(codes / 255).astype(np.float32)


def _fit(image, scene=None, response="auto") -> fs.FitResult:
    return fs.fit(image, scene or _scene(), fs.Phong(), response=response)


def _numbers(result, alpha) -> str:
    a, se = float(result.material.alpha), float(result.stderr.alpha)
    return (f"alpha {a:.4g} ± {se:.3g} (truth {alpha:g}, {100 * (a / alpha - 1):+.2f} "
            f"%, {(a - alpha) / se:+.2f} σ), converged {bool(result.converged)}, "
            f"{fs.reason_name(result.reason)}, K {int(result.supersample)}, blur "
            f"{float(result.blur):.3g}, clipped {int(result.clipped)}")


def _assert_right_if_converged(result, alpha, *, misfit=False):
    """Converged ⇒ α within 3 standard errors (or 5 % for a misfit) of the truth."""
    if not bool(result.converged):
        return
    a, se = float(result.material.alpha), float(result.stderr.alpha)
    if misfit:
        assert abs(a / alpha - 1) <= 0.05, _numbers(result, alpha)
    else:
        assert abs(a - alpha) <= 3 * se, _numbers(result, alpha)


def _assert_converged_and_right(result, alpha, *, misfit=False):
    assert bool(result.converged), _numbers(result, alpha)
    _assert_right_if_converged(result, alpha, misfit=misfit)


# ------------------------------------------------------------------- the lens


def test_blurred_image_with_the_blur_found():
    # σ = 0.7 against a highlight about 4.6 px wide. The blur is read from the
    # outline with an uncertainty of at least 10 %, and one standard error more
    # blur moves α by about its own noise: the verdict may say the response
    # decides α (sampling_dependent), so only the first property is asserted.
    image = _linear16(ds.add_noise(_blurred(ALPHA, 0.7), NOISE, 2))
    result = _fit(image)
    assert 0.6 < float(result.blur) < 0.85, _numbers(result, ALPHA)
    _assert_right_if_converged(result, ALPHA)


def test_highlight_narrower_than_the_blur_is_not_identifiable():
    # α = 4000 on radius 46: the lobe's width (r/√α ≈ 0.7 px) is under the blur's
    # σ = 1.5, so the image bounds α from below and no more.
    alpha = 4000.0
    image = _linear16(ds.add_noise(_blurred(alpha, 1.5), NOISE, 3))
    result = _fit(image)
    assert not bool(result.identifiable) and not bool(result.converged), \
        _numbers(result, alpha)
    bound = float(result.alpha_lower_bound)
    assert np.isfinite(bound) and 0 < bound <= alpha, bound


# ---------------------------------------------------------------- the sensor


def test_bayer_mosaic_and_demosaic():
    # Bilinear demosaicing smooths each channel by up to a pixel and tints edges,
    # a misfit the model has no term for (and which reads as a blur at the
    # outline): a converged α must be within 5 %; being flagged is acceptable.
    image = _linear16(photo.bayer_mosaic_demosaic(ds.add_noise(_render(), NOISE, 4)))
    _assert_right_if_converged(_fit(image), ALPHA, misfit=True)


def test_clipped_core():
    # 30 % of the highlight's pixels at the top code: censored, the rest of the
    # lobe still fixes α, so the right answer must be claimed.
    linear = ds.add_noise(_render(), NOISE, 5)
    lobe = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, model="phong", alpha=ALPHA,
                            light=LIGHT, specular=1.0, diffuse=0.0,
                            supersample=SAMPLES)[..., 0] > 0.1
    level = float(np.quantile(linear.max(-1)[lobe], 0.7))
    image = _linear16(photo.clip(linear / level, 1.0))
    result = _fit(image)
    assert int(result.clipped) > 0.2 * lobe.sum(), int(result.clipped)
    _assert_converged_and_right(result, ALPHA)


@pytest.mark.parametrize("stops", [2.0, -2.0])
def test_exposure(stops):
    # From a quarter-bright exposure (peak ≈ 0.23): +2 stops brings the peak
    # near 0.9 unclipped, −2 stops to about 0.06, which an 8-bit sRGB file still
    # holds in some 60 codes. Both images are the model's, bright enough to claim.
    base = ds.add_noise(0.25 * _render(), NOISE / 4, 6)
    image = _srgb8(photo.clip(photo.expose(base, stops), 1.0))
    _assert_converged_and_right(_fit(image), ALPHA)


def test_shot_and_read_noise():
    # Poisson noise (3000 electrons per unit) and read noise: the noise varies
    # with brightness, which the robust standard error absorbs; a clear highlight.
    linear = photo.poisson_gaussian(_render(), 3000.0, 0.002, 7)
    _assert_converged_and_right(_fit(_linear16(photo.clip(linear, 1.0))), ALPHA)


def test_jpeg():
    # 8-bit sRGB at quality 90: blocks and chroma subsampling are a misfit of
    # under one code; a converged α must be within 5 %. The highlight is clear,
    # so the right answer is expected to be claimed as well.
    encoded = ds.srgb_encode(np.clip(ds.add_noise(_render(), NOISE, 8), 0, 1))
    image = ds.srgb_decode(photo.jpeg(encoded, 90)).astype(np.float32)
    _assert_converged_and_right(_fit(image), ALPHA, misfit=True)


# ------------------------------------------------------------------ the scene


@pytest.mark.parametrize("degrees", [0.5, 1.0])
def test_light_known_roughly(degrees):
    # The given light is off the true one: the highlight sits where the model
    # cannot put it, a misfit over the whole lobe. The fit may say α is imprecise;
    # a converged α must be within 5 %.
    given = photo.perturb_light(LIGHT, degrees, 9)
    image = _linear16(ds.add_noise(_render(), NOISE, 9))
    result = _fit(image, _scene(light=fs.Directional(tuple(given))))
    _assert_right_if_converged(result, ALPHA, misfit=True)


def test_inverse_square_lamp():
    # A lamp about 5 radii away, fitted with its falloff: the model exactly, so
    # the right answer must be claimed.
    lamp = (2.0, 2.5, 4.0)
    linear = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, model="phong", alpha=ALPHA,
                              light_position=lamp, falloff="inverse-square",
                              background=BACKGROUND, supersample=SAMPLES, **SHADING)
    image = _linear16(ds.add_noise(linear, NOISE, 10))
    scene = _scene(light=fs.Point(lamp, falloff="inverse-square"))
    _assert_converged_and_right(_fit(image, scene), ALPHA)


def test_frame_that_cuts_the_sphere():
    # The frame cuts 14 px off the sphere's left and 6 px off its top; the
    # highlight (up and to the left of the centre) stays inside, so α is fixed.
    big, centre = 160, (80.3, 79.6, SPHERE[2])
    linear = ds.add_noise(_render(size=big, sphere=centre), NOISE, 11)
    frame, circle = photo.crop(_linear16(linear), (48, 40, 48 + SIZE, 40 + SIZE),
                               sphere=centre)
    assert circle[0] < circle[2] and circle[1] < circle[2]  # cut on two sides
    _assert_converged_and_right(_fit(frame, _scene(sphere=circle)), ALPHA)
