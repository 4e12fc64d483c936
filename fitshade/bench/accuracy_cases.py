"""The accuracy cases: the fits behind the README's accuracy figures.

One 128×128 sphere, fitted from two kinds of image rendered by `data_synth` (the
independent float64 reference, so the errors are fitshade's own):

- noiseless 16-bit linear images, α from 1 to 5000, both models (`fit_noiseless`);
- noisy 8-bit sRGB images, σ = 0.01, rendered 2×2 and fitted with `supersample=2`,
  random α, light and specular colour (`noisy_cases`, `fit_noisy`).

`tests/test_fit.py` asserts bounds on these fits and `benchmarks/accuracy.py` prints
their figures, so both measure the same thing.
"""

from collections.abc import Iterator

import numpy as np

import data_synth
import fitshade as fs
from fitshade.images import srgb_decode
from fitshade.models import model_named

SIZE = 128
SPHERE = (64.0, 64.0, 57.0)
LIGHT = (0.3, 0.4, 1.0)
SPECULAR = (0.6, 0.5, 0.4)
DIFFUSE = (0.3, 0.2, 0.25)
AMBIENT = (0.02, 0.02, 0.03)

NOISELESS_ALPHAS = (1, 3, 10, 30, 100, 300, 1000, 3000, 5000)
NOISY_SIGMA = 0.01


def scene(light=LIGHT, sphere=SPHERE, size=SIZE):
    """The fitshade scene: a square image, orthographic camera, directional light."""
    return fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(light))


def reference(model: str, alpha: float, *, light=LIGHT, specular=SPECULAR,
              sphere=SPHERE, size=SIZE, supersample=1) -> np.ndarray:
    """data_synth's linear float64 render (H, W, 3) of the scene."""
    return data_synth.render_sphere(
        size, size, sphere=sphere, model=model, alpha=alpha, specular=specular,
        diffuse=DIFFUSE, ambient=AMBIENT, light=light, supersample=supersample)


def eight_bit_srgb(linear: np.ndarray, sigma: float,
                   seed: int) -> tuple[np.ndarray, np.ndarray]:
    """What a noisy 8-bit sRGB file gives back.

    **Returns:** `(linear float32 image, clipped pixels)`: Gaussian noise `sigma` in
    linear units, the sRGB curve, 8-bit codes decoded back to linear; a pixel is
    clipped where any channel is at the top code.
    """
    noisy = data_synth.add_noise(linear, sigma, seed)
    codes = data_synth.quantise(data_synth.srgb_encode(np.clip(noisy, 0, None)), 8)
    return srgb_decode(codes / 255.0).astype(np.float32), (codes == 255).any(-1)


def fit_noiseless(model: str, alpha: float):
    """The fit of a noiseless 16-bit linear image of `model` at `alpha`."""
    codes = data_synth.quantise(reference(model, alpha), 16)
    return fs.fit((codes / 65535).astype(np.float32), scene(), model_named(model))


def noisy_cases(count: int = 24, seed: int = 1) -> Iterator[dict]:
    """`count` random noisy cases, models alternating.

    Each is a dict: `model`, `alpha` (log-uniform in [2, 500]), `light` (a unit
    vector within 50° of the viewer), `specular` (each channel in [0.2, 0.7]) and the
    noise `seed`.
    """
    rng = np.random.default_rng(seed)
    for k in range(count):
        theta, phi = np.radians(rng.uniform(0, 50)), rng.uniform(0, 2 * np.pi)
        light = (np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                 np.cos(theta))
        yield dict(model=("phong", "blinn")[k % 2],
                   alpha=float(np.exp(rng.uniform(np.log(2), np.log(500)))),
                   light=light, specular=tuple(rng.uniform(0.2, 0.7, 3)), seed=k)


def fit_noisy(case: dict):
    """The fit of a noisy 8-bit sRGB, 2×2-supersampled image of one of
    `noisy_cases`, with the clipped pixels excluded."""
    linear = reference(case["model"], case["alpha"], light=case["light"],
                       specular=case["specular"], supersample=2)
    image, clipped = eight_bit_srgb(linear, NOISY_SIGMA, case["seed"])
    return fs.fit(image, scene(case["light"]), model_named(case["model"]),
                  exclude=clipped, supersample=2)
