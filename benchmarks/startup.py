"""Wall time of `fitshade fit` on one 256×256 PNG, first and later runs, beside what
the start-up cannot avoid: importing JAX (and optimistix), and loading and running
the fit that `fitshade fit` kept (its trace, compiled through JAX's compilation
cache), with nothing of fitshade imported.

    python benchmarks/startup.py [--runs 3] [--against CHECKOUT ...]

Each figure is the median of `--runs` fresh processes, which take turns round by
round with `python -c "import jax"` (and with the `fitshade fit` runs of the
checkouts named by `--against`, a baseline made with `git worktree add`, say);
the `fitshade fit` runs use a fresh `XDG_CACHE_HOME` (first run: nothing cached;
later runs: JAX's compilation cache and fitshade's kept fits from the first). Every
figure is also printed as a multiple of `python -c "import jax"` against the goals.
"""

import argparse
import collections
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

# The start-up goals, as multiples of importing JAX alone.
WARM_GOAL = 2.0
FIRST_GOAL = 3.0

# Imports JAX only, then calls the traced fit that `fitshade fit` stored: the part
# of a cached run that no change to fitshade can remove. A kept entry is a magic
# line, a 32-byte checksum, then the serialised trace.
_TRACE_FLOOR = """
import glob, sys
import jax
import numpy as np
jax.config.update("jax_compilation_cache_dir", sys.argv[1] + "/jax")
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
(path,) = glob.glob(sys.argv[1] + "/traced/fit-*.jaxexport")
with open(path, "rb") as file:
    data = file.read()
exported = jax.export.deserialize(bytearray(data[data.index(b"\\n") + 33:]))
args = [np.zeros(a.shape, a.dtype) for a in exported.in_avals]
jax.block_until_ready(jax.jit(exported.call, compiler_options=OPTIONS)(*args))
"""

def _seconds(command, env=None, cwd=None) -> float:
    start = time.perf_counter()
    subprocess.run(command, env=env, cwd=cwd, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def _fit_compiler_options(python) -> dict:
    """The XLA options fitshade's fits compile with, asked of a process of their own:
    the floor's process must not import fitshade (its import time is not floor)."""
    ask = ("import json; from fitshade import fitting; "
           "print(json.dumps(fitting.compiler_options()))")
    out = subprocess.run([python, "-c", ask], check=True, capture_output=True,
                         text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _fit_runs(python, checkout: str, image: str, cache: str) -> tuple[float, float]:
    """`checkout`'s `fitshade fit` on an empty cache folder, then again on what it
    kept."""
    env = dict(os.environ, PYTHONPATH=checkout, XDG_CACHE_HOME=cache)
    command = [python, "-m", "fitshade", "fit", image]
    return _seconds(command, env, checkout), _seconds(command, env, checkout)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--against", nargs="*", default=[], metavar="CHECKOUT",
                        help="other checkouts of fitshade whose `fitshade fit` "
                             "runs take turns with this one's")
    args = parser.parse_args()
    python = sys.executable
    here = str(pathlib.Path(__file__).resolve().parents[1])
    checkouts = {"": here, **{f" ({c})": c for c in args.against}}
    figures = collections.defaultdict(list)
    with tempfile.TemporaryDirectory() as folder:
        image = os.path.join(folder, "s.png")
        subprocess.run([python, "-m", "fitshade", "render", "-o", image, "--size",
                        "256"], check=True, stdout=subprocess.DEVNULL)
        # Round by round, every figure beside importing JAX: a shared machine's
        # load falls on each alike.
        for k in range(args.runs):
            figures["import jax"].append(_seconds([python, "-c", "import jax"]))
            figures["import jax, optimistix"].append(
                _seconds([python, "-c", "import jax, optimistix"]))
            for label, checkout in checkouts.items():
                first, later = _fit_runs(python, checkout, image,
                                         os.path.join(folder, f"cache{k}{label}"))
                figures[f"fitshade fit, first run{label}"].append(first)
                figures[f"fitshade fit, second run{label}"].append(later)
        _trace_floor(python, os.path.join(folder, "cache0", "fitshade"), args.runs,
                     figures)
    _report(figures, args.runs)


def _trace_floor(python, cache: str, runs: int, figures) -> None:
    """JAX's floor for the kept trace, beside importing JAX."""
    code = f"OPTIONS = {_fit_compiler_options(python)!r}\n" + _TRACE_FLOOR
    command = [python, "-c", code, cache]
    _seconds(command)  # `fitshade fit` kept no compilation of it: this writes one
    for _ in range(runs):
        figures["import jax"].append(_seconds([python, "-c", "import jax"]))
        figures["import jax + run the kept trace (JAX's cache)"].append(
            _seconds(command))


def _report(figures, runs: int) -> None:
    medians = {name: statistics.median(values) for name, values in figures.items()}
    jax_alone = medians["import jax"]
    print(f"median of {runs} processes each ({len(figures['import jax'])} for "
          "`import jax`), taking turns; ratio to `python -c 'import jax'`")
    for name, value in medians.items():
        print(f"  {name:46s} {value:6.2f} s  {value / jax_alone:5.2f}x")
    print(f"goals: second run <= {WARM_GOAL}x, first run <= {FIRST_GOAL}x: "
          f"{medians['fitshade fit, second run'] / jax_alone:.2f}x, "
          f"{medians['fitshade fit, first run'] / jax_alone:.2f}x")


if __name__ == "__main__":
    main()
