"""The bench's headline fit (256×256 Phong, α = 30, σ = 0.01, 8-bit sRGB), timed
back to back: the median and the 10th percentile of 200 fits, after the first
(which compiles).

    python benchmarks/headline_fit.py [LABEL]

To compare two versions side by side, run it alternately from two checkouts
(`PYTHONPATH=checkout python benchmarks/headline_fit.py old`), a few rounds each.
"""

import statistics
import sys
import time

import jax
import jax.numpy as jnp

import fitshade as fs
from fitshade.bench import cases, headline


def main():
    label = sys.argv[1] if len(sys.argv) > 1 else "fitshade"
    case = headline.HEADLINE
    image, exclude = cases.target(case)
    image = jax.device_put(jnp.asarray(image, jnp.float32))
    exclude = jax.device_put(jnp.asarray(exclude))
    scene, model = cases.scene(case), cases.model(case.model)

    def fit():
        return jax.block_until_ready(fs.fit(image, scene, model, exclude=exclude))

    started = time.perf_counter()
    result = fit()
    first = time.perf_counter() - started
    times = []
    for _ in range(200):
        started = time.perf_counter()
        fit()
        times.append(time.perf_counter() - started)
    times.sort()
    print(f"{label}: median {statistics.median(times) * 1e3:.2f} ms, 10th percentile "
          f"{times[len(times) // 10] * 1e3:.2f} ms, first fit {first:.1f} s, "
          f"alpha {float(result.material.alpha):.4f}")


if __name__ == "__main__":
    main()
