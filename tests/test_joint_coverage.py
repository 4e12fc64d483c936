"""The joint fit's error over many noise draws: photographs of one sphere under
12 lights, with a lens blur, shot and read noise, clipping and 16-bit
quantisation (`data_synth.photo`), fitted with the blur known.

Every test uses one image size, light count and pixel response, so the joint fit
compiles once; the loop over noise seeds skips the per-image fits
(`own_fits=False`), which only the consistency tests need.
"""

import numpy as np
import pytest

import data_synth as ds
import fitshade as fs
from data_synth import photo

SIZE = 64
SPHERE = (32.0, 32.0, 27.0)
COUNT = 12
ALPHA = 80.0
BLUR = 0.8
SEEDS = 20
GAIN = 20000.0  # electrons per unit: shot noise 0.007 at 1, read noise 0.003
ODD = 7  # the image of another material
RESPONSE = fs.PixelResponse(blur=BLUR)


def _lights() -> np.ndarray:
    rng = np.random.default_rng(5)
    tilt = np.radians(rng.uniform(5, 50, COUNT))
    turn = rng.uniform(0, 2 * np.pi, COUNT)
    return np.stack([np.sin(tilt) * np.cos(turn), np.sin(tilt) * np.sin(turn),
                     np.cos(tilt)], axis=1)


LIGHTS = _lights()
SCENES = [fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(light))
          for light in LIGHTS]


def _render(alpha, light) -> np.ndarray:
    image = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, alpha=alpha, specular=0.8,
                             diffuse=(0.5, 0.3, 0.2), ambient=0.02,
                             light=tuple(light))
    return ds.gaussian_blur(image, BLUR)


@pytest.fixture(scope="module")
def clean() -> np.ndarray:
    return np.stack([_render(ALPHA, light) for light in LIGHTS])


def _photographs(clean, seed: int) -> np.ndarray:
    """Shot and read noise, the sensor's clip at 1 and a 16-bit file."""
    out = []
    for k, image in enumerate(clean):
        noisy = photo.poisson_gaussian(image, GAIN, 0.003, 1000 * seed + k)
        out.append(ds.quantise(np.clip(photo.clip(noisy, 1.0), 0, 1), 16) / 65535)
    return np.stack(out).astype(np.float32)


def test_the_joint_error_covers_the_truth(clean):
    z, clipped = [], []
    for seed in range(SEEDS):
        result = fs.fit_joint(_photographs(clean, seed), SCENES, fs.Phong(),
                              response=RESPONSE, own_fits=False)
        assert result.reason == "converged"
        z.append((float(result.alpha) - ALPHA) / float(result.alpha_stderr))
        clipped.append(int(np.sum(result.clipped)))
    z = np.array(z)
    # Two standard errors hold in 95 % of draws; 17 of 20 or more unless the
    # error is too small (for 95 %, 16 or fewer in 1.6 % of sets of 20).
    assert np.mean(np.abs(z) < 2) >= 0.85, z
    assert np.all(np.abs(z) < 4), z
    # Nor is it much too large: the draws' spread is about one error.
    assert 0.4 < np.sqrt(np.mean(z**2)) < 1.6, z
    assert min(clipped) > 0  # the highlights clip: censoring takes part


def test_images_of_one_material_agree(clean):
    result = fs.fit_joint(_photographs(clean, 0), SCENES, fs.Phong(),
                          response=RESPONSE)
    assert 0.3 < float(result.consistency) < 2.5
    assert bool(result.adequate) and result.reason == "converged"
    assert abs(float(result.alpha) - ALPHA) < 3 * float(result.alpha_stderr)


def test_one_image_of_another_material_is_flagged(clean):
    odd = clean.copy()
    odd[ODD] = _render(30.0, LIGHTS[ODD])
    result = fs.fit_joint(_photographs(odd, 1), SCENES, fs.Phong(),
                          response=RESPONSE)
    assert float(result.consistency) > 4
    assert not bool(result.converged) and not bool(result.adequate)
    assert int(np.nanargmax(np.abs(np.asarray(result.z)))) == ODD
