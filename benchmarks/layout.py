"""The two pixel layouts of `fit` side by side: `layout="sphere"` (the default: every
pixel of the sphere is a row, one compiled program for every light) against
`layout="lit"` (only the rows the light can reach: a program per lit-pixel count).

    python benchmarks/layout.py

The bench's headline fit (256×256 Phong, α = 30, σ = 0.01, 8-bit sRGB) under a
light at 30°, 60° and 85° from the view: each layout and light compiles on its
first fit (its seconds are printed, with whether it compiled at all), then all
take turns, 10 fits each for 10 rounds; printed: each one's median, its ratio to
the sphere layout's under the same light, and what it found.
"""

import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp

import fitshade as fs
from fitshade.bench import cases, headline

ANGLES = (30.0, 60.0, 85.0)
ROUNDS, PER_ROUND = 10, 10


def main():
    runs = {}
    for angle in ANGLES:
        case = dataclasses.replace(headline.HEADLINE, angle=angle)
        image, exclude = cases.target(case)
        image = jax.device_put(jnp.asarray(image, jnp.float32))
        exclude = jax.device_put(jnp.asarray(exclude))
        scene, model = cases.scene(case), cases.model(case.model)
        for layout in ("sphere", "lit"):
            def fit(image=image, exclude=exclude, scene=scene, model=model,
                    layout=layout):
                return jax.block_until_ready(
                    fs.fit(image, scene, model, exclude=exclude, layout=layout))

            started = time.perf_counter()
            result = fit()
            runs[angle, layout] = dict(fit=fit, first=time.perf_counter() - started,
                                       result=result, times=[])
    for _ in range(ROUNDS):
        for run in runs.values():
            for _ in range(PER_ROUND):
                started = time.perf_counter()
                run["fit"]()
                run["times"].append(time.perf_counter() - started)
    for (angle, layout), run in runs.items():
        median = statistics.median(run["times"])
        ratio = median / statistics.median(runs[angle, "sphere"]["times"])
        result = run["result"]
        print(f"light {angle:4.0f}°  {layout:6s}  median {median * 1e3:6.2f} ms "
              f"(× {ratio:.2f})  first fit {run['first']:5.1f} s  alpha "
              f"{float(result.material.alpha):7.3f}  {fs.reason_name(result.reason)}")


if __name__ == "__main__":
    main()
