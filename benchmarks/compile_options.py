"""What `fitshade.fitting.compiler_options()` buys on the CPU: XLA's fusion emitters
off against its defaults, for the bench's headline fit.

    python benchmarks/compile_options.py

Each setting runs in fresh processes (three each, alternating): the first fit's time
(tracing, compiling and one run) and the median of 200 fits after it.
"""

import statistics
import subprocess
import sys

CHILD = r"""
import statistics, sys, time
import jax, jax.numpy as jnp
import fitshade as fs
import fitshade.fitting as fitting
from fitshade.bench import cases, headline
if sys.argv[1] == "default":
    fitting._CPU_OPTIONS = {}
case = headline.HEADLINE
image, exclude = cases.target(case)
image = jax.device_put(jnp.asarray(image, jnp.float32))
exclude = jax.device_put(jnp.asarray(exclude))
scene, model = cases.scene(case), cases.model(case.model)
def fit():
    return jax.block_until_ready(fs.fit(image, scene, model, exclude=exclude))
start = time.perf_counter(); fit(); first = time.perf_counter() - start
times = []
for _ in range(200):
    start = time.perf_counter(); fit(); times.append(time.perf_counter() - start)
print(first, statistics.median(times))
"""


def main():
    results = {"default": [], "fusion emitters off": []}
    for _ in range(3):
        for name in results:
            argument = "default" if name == "default" else "off"
            out = subprocess.run([sys.executable, "-c", CHILD, argument], check=True,
                                 capture_output=True, text=True).stdout.split()
            results[name].append((float(out[0]), float(out[1])))
    for name, runs in results.items():
        first = statistics.median(r[0] for r in runs)
        steady = statistics.median(r[1] for r in runs)
        print(f"{name:20s} first fit {first:.2f} s, then {1e3 * steady:.2f} ms a fit")


if __name__ == "__main__":
    main()
