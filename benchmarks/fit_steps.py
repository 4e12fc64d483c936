"""Where a fit's time goes: the bench's headline fit stopped after 1, 2, 3 steps.

    python benchmarks/fit_steps.py

The headline case of `fitshade bench` (256×256 Phong, α = 30, light 30°, σ = 0.01,
8-bit sRGB, 2×2 supersampled), fitted with the default solver and `max_steps` 1, 2,
3 and unlimited, in interleaved rounds of back-to-back fits. The slope is the cost
of a solver step; what is left at one step is the work outside the solver's loop
(gathering and checking the pixels, the sums that do not depend on α, the start,
the assessment at the end) plus that step.
"""

import statistics
import time

import numpy as np

from fitshade.bench import headline

ROUNDS, PER_ROUND = 15, 10
STEPS = (1, 2, 3, 256)


def main():
    fit = headline.headline_fit()
    steps_taken = {k: int(fit(max_steps=k).steps) for k in STEPS}  # compiles each
    times = {k: [] for k in STEPS}
    for _ in range(ROUNDS):
        for k in STEPS:
            for _ in range(PER_ROUND):
                start = time.perf_counter()
                fit(max_steps=k)
                times[k].append(time.perf_counter() - start)
    median = {k: 1e3 * statistics.median(v) for k, v in times.items()}
    for k in STEPS:
        label = "unlimited" if k == 256 else f"{k}"
        print(f"max_steps {label:>9}: {median[k]:.2f} ms ({steps_taken[k]} steps)")
    slope = np.polyfit(STEPS[:3], [median[k] for k in STEPS[:3]], 1)[0]
    print(f"per step {slope:.2f} ms; outside the loop {median[1] - slope:.2f} ms")


if __name__ == "__main__":
    main()
