"""What `fitshade.fitting.compiler_options()` buys on the CPU: fitshade's XLA options
(fusion emitters off) against XLA's defaults, for the bench's headline fit.

    python benchmarks/compile_options.py [--runs 3]

XLA's defaults are selected with the environment variable `FITSHADE_XLA_DEFAULTS=1`,
which `compiler_options()` reads when a fit first compiles; so each setting runs in
fresh processes (`--runs` each, alternating). Printed: the first fit's time (tracing,
compiling and one run) and the median of 200 fits after it.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

# Prints `first_s steady_s`.
CHILD = r"""
import statistics, time
from fitshade.bench import headline
fit = headline.headline_fit()
start = time.perf_counter(); fit(); first = time.perf_counter() - start
times = []
for _ in range(200):
    start = time.perf_counter(); fit(); times.append(time.perf_counter() - start)
print(first, statistics.median(times))
"""
OPTIONS = ("import json; from fitshade import fitting; "
           "print(json.dumps(fitting.compiler_options()))")

SETTINGS = {"fitshade's options": {}, "XLA defaults": {"FITSHADE_XLA_DEFAULTS": "1"}}


def _output(code: str, extra_env: dict) -> str:
    """The last line `code` prints in a fresh process with `extra_env` set."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("FITSHADE_XLA_DEFAULTS", None)  # each setting is only what it names
    env.update(extra_env)
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True).stdout
    return out.strip().splitlines()[-1]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    runs = parser.parse_args().runs
    # Checked first: a setting that does not take effect must not pass for one that
    # does.
    options = {name: json.loads(_output(OPTIONS, extra_env))
               for name, extra_env in SETTINGS.items()}
    if options["XLA defaults"] or not options["fitshade's options"]:
        sys.exit(f"compile_options.py: nothing to compare (compiler options {options}"
                 "; FITSHADE_XLA_DEFAULTS=1 should clear them on the CPU)")
    results = {name: [] for name in SETTINGS}
    for _ in range(runs):
        for name, extra_env in SETTINGS.items():
            first, steady = _output(CHILD, extra_env).split()
            results[name].append((float(first), float(steady)))
    for name, measured in results.items():
        first = statistics.median(m[0] for m in measured)
        steady = statistics.median(m[1] for m in measured)
        print(f"{name:20s} first fit {first:.2f} s, then {1e3 * steady:.2f} ms a fit"
              f"  (options {options[name] or 'none'})")


if __name__ == "__main__":
    main()
