"""The accuracy figures of the README, on the cases of `tests/test_fit.py`.

    python benchmarks/accuracy.py

Noiseless 16-bit images (α from 1 to 5000, both models): the worst α and specular
errors. Noisy 8-bit sRGB images (σ = 0.01, 2×2 supersampled, fitted with
`supersample=2`): the median and worst α errors. The tests assert bounds on the same
fits; this prints the figures.
"""

import pathlib
import sys

import numpy as np

import data_synth
import fitshade as fs
from fitshade.models import model_named

# The cases and helpers are the tests' own.
sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "tests"))
from test_fit import (  # noqa: E402
    SPECULAR,
    _noisy_cases,
    eight_bit_srgb,
    reference,
    scene,
)


def main():
    alpha_errors, specular_errors = [], []
    for model in ("phong", "blinn"):
        for alpha in (1, 3, 10, 30, 100, 300, 1000, 3000, 5000):
            codes = data_synth.quantise(reference(model, alpha), 16)
            result = fs.fit((codes / 65535).astype(np.float32), scene(),
                            model_named(model))
            alpha_errors.append(abs(float(result.material.alpha) / alpha - 1))
            specular_errors.append(
                np.abs(np.asarray(result.material.specular) - SPECULAR).max())
    print(f"noiseless 16-bit, {len(alpha_errors)} fits: worst alpha error "
          f"{max(alpha_errors):.1e}, worst specular error {max(specular_errors):.1e}")
    errors = []
    for case in _noisy_cases():
        linear = reference(case["model"], case["alpha"], light=case["light"],
                           specular=case["specular"], supersample=2)
        image, clipped = eight_bit_srgb(linear, 0.01, case["seed"])
        result = fs.fit(image, scene(case["light"]), model_named(case["model"]),
                        exclude=clipped, supersample=2)
        errors.append(abs(float(result.material.alpha) / case["alpha"] - 1))
    print(f"noisy 8-bit sRGB, {len(errors)} fits: median alpha error "
          f"{100 * np.median(errors):.2f} %, worst {100 * max(errors):.2f} %")


if __name__ == "__main__":
    main()
