"""The bench's headline fit (256×256 Phong, α = 30, σ = 0.01, 8-bit sRGB), timed
back to back: the median and the 10th percentile of 200 fits, after the first
(which compiles).

    python benchmarks/headline_fit.py [LABEL]

Side by side with other checkouts of fitshade (a baseline made with
`git worktree add`, say):

    python benchmarks/headline_fit.py --against CHECKOUT [CHECKOUT ...]

Each version (this checkout first) runs in its own process, compiles once, and then
the processes take turns, 20 fits each, for 15 rounds: a shared machine's load
falls on every version alike. Printed: each version's median of its rounds'
medians, its 10th percentile of all fits, and its ratio to this checkout's; and
its first fit's seconds (tracing and compiling; the versions start one after
another) and their ratio.
"""

import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

ROUNDS, PER_ROUND = 15, 20


def _fit_function():
    """The headline fit as a function of nothing (its first call compiles), built
    from what every version of the bench has (`HEADLINE`, `cases`), so that older
    checkouts run it too."""
    import jax
    import jax.numpy as jnp

    import fitshade as fs
    from fitshade.bench import cases, headline

    case = headline.HEADLINE
    image, exclude = cases.target(case)
    image = jax.device_put(jnp.asarray(image, jnp.float32))
    exclude = jax.device_put(jnp.asarray(exclude))
    scene, model = cases.scene(case), cases.model(case.model)

    def fit():
        return jax.block_until_ready(fs.fit(image, scene, model, exclude=exclude))

    return fit


def _times(fit, count: int) -> list[float]:
    times = []
    for _ in range(count):
        started = time.perf_counter()
        fit()
        times.append(time.perf_counter() - started)
    return times


def main(label: str):
    fit = _fit_function()
    started = time.perf_counter()
    result = fit()
    first = time.perf_counter() - started
    times = sorted(_times(fit, 200))
    print(f"{label}: median {statistics.median(times) * 1e3:.2f} ms, 10th percentile "
          f"{times[len(times) // 10] * 1e3:.2f} ms, first fit {first:.1f} s, "
          f"alpha {float(result.material.alpha):.4f}")


def worker():
    """Compiles, says so (with alpha and the first fit's seconds), then times as
    many fits as each line of input asks."""
    fit = _fit_function()
    started = time.perf_counter()
    result = fit()
    first = time.perf_counter() - started
    _times(fit, PER_ROUND)  # warm
    print(json.dumps([float(result.material.alpha), first]), flush=True)
    for line in sys.stdin:
        print(json.dumps(_times(fit, int(line))), flush=True)


def side_by_side(checkouts: list[str]):
    processes, starts = [], []
    for checkout in checkouts:
        # One at a time, so that each first fit (which compiles) has the CPU.
        environment = dict(os.environ, PYTHONPATH=checkout)
        process = subprocess.Popen(
            [sys.executable, __file__, "--worker"], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, text=True, env=environment, cwd=checkout)
        starts.append(json.loads(process.stdout.readline()))
        processes.append(process)
    rounds = [[] for _ in checkouts]
    every = [[] for _ in checkouts]
    for _ in range(ROUNDS):
        for i, p in enumerate(processes):
            p.stdin.write(f"{PER_ROUND}\n")
            p.stdin.flush()
            times = json.loads(p.stdout.readline())
            rounds[i].append(statistics.median(times))
            every[i] += times
    for p in processes:
        p.stdin.close()
        p.wait()
    reference = statistics.median(rounds[0])
    first_reference = starts[0][1]
    for checkout, (alpha, first), medians, times in zip(checkouts, starts, rounds,
                                                        every):
        median = statistics.median(medians)
        times.sort()
        print(f"{checkout}: median {median * 1e3:.2f} ms, 10th percentile "
              f"{times[len(times) // 10] * 1e3:.2f} ms, ratio {median / reference:.3f}"
              f"; first fit {first:.2f} s, ratio {first / first_reference:.3f}"
              f"; alpha {alpha:.4f}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        worker()
    elif sys.argv[1:2] == ["--against"]:
        side_by_side([str(pathlib.Path(__file__).resolve().parents[1]),
                      *sys.argv[2:]])
    else:
        main(sys.argv[1] if len(sys.argv) > 1 else "fitshade")
