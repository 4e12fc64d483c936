"""The accuracy figures of the README, on the cases of
`fitshade.bench.accuracy_cases` (the ones `tests/test_fit.py` asserts bounds on).

    python benchmarks/accuracy.py

Noiseless 16-bit images (α from 1 to 5000, both models): the worst α and specular
errors. Noisy 8-bit sRGB images (σ = 0.01, 2×2 supersampled, fitted with
`supersample=2`): the median and worst α errors.
"""

import numpy as np

from fitshade.bench.accuracy_cases import (
    NOISELESS_ALPHAS,
    SPECULAR,
    fit_noiseless,
    fit_noisy,
    noisy_cases,
)


def main():
    alpha_errors, specular_errors = [], []
    for model in ("phong", "blinn"):
        for alpha in NOISELESS_ALPHAS:
            result = fit_noiseless(model, alpha)
            alpha_errors.append(abs(float(result.material.alpha) / alpha - 1))
            specular_errors.append(
                np.abs(np.asarray(result.material.specular) - SPECULAR).max())
    print(f"noiseless 16-bit, {len(alpha_errors)} fits: worst alpha error "
          f"{max(alpha_errors):.1e}, worst specular error {max(specular_errors):.1e}")
    errors = []
    for case in noisy_cases():
        result = fit_noisy(case)
        errors.append(abs(float(result.material.alpha) / case["alpha"] - 1))
    print(f"noisy 8-bit sRGB, {len(errors)} fits: median alpha error "
          f"{100 * np.median(errors):.2f} %, worst {100 * max(errors):.2f} %")


if __name__ == "__main__":
    main()
