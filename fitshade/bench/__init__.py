"""`fitshade bench`: speed against accuracy, compile cost and the stability map.

Writes to `--out DIR`: `sweep.csv`, `stability.csv`, `headline.csv`, `foreign.csv`,
`photos.csv`, the charts `speed_accuracy.png`, `time_vs_size.png`, `compile.png`,
`stability.png`, `stability_noisy.png`, `stability_ggx.png` (the full bench's map
of a GGX rough plastic), `foreign.png` (fits to images fitshade did
not shade, see `foreign`), `photos.png` (α and the verdict against a lens's blur,
clipping and noise, see `photos`), and `summary.md` (Markdown tables for the
README). Progress goes to stderr.

The measurements run in subprocesses (`worker`): float32 and the SciPy peer in one,
float64 in another with `JAX_ENABLE_X64=1`, both with BLAS limited to
`--blas-threads`. The bench needs the `bench` extra (scipy, optax, matplotlib); it
imports them and JAX only when it runs, so `add_arguments` is cheap.
"""

import argparse
import dataclasses
import importlib.util
import os
import sys
import time

import numpy as np

from .methods import DEFAULT, METHODS

__all__ = ["Plan", "add_arguments", "main", "plan", "run"]

SIZES = (32, 64, 128, 256, 512)
MICROFACET_M = (0.5, 0.25, 0.1, 0.05)  # the GGX stability map's roughnesses


@dataclasses.dataclass(frozen=True)
class Plan:
    """What one bench run measures."""

    ref_size: int  # every method, model and dtype at this size
    models: tuple[str, ...]
    ref_methods: tuple[str, ...]
    ref_alphas: tuple[float, ...]
    x64_methods: tuple[str, ...]  # optimistix methods also run in float64 at ref_size
    x64_models: tuple[str, ...]  # ... for these models
    sizes: tuple[int, ...]  # the other sizes of the size sweep (phong, float32)
    size_methods: tuple[str, ...]
    size_x64_methods: tuple[str, ...]
    stability_methods: tuple[str, ...]
    stability_grids: tuple  # one map per grid (noiseless, noisy; a model each)
    microfacet_methods: tuple[str, ...]  # optimistix methods also fitting "ggx"
    microfacet_alphas: tuple[float, ...]  # ... at these exponents 1/m²
    batch: int
    headline_rounds: int
    repeats: object


def plan(quick: bool, methods: tuple[str, ...] | None = None) -> Plan:
    from .stability import Grid
    from .timing import Repeats

    everything = tuple(m.name for m in METHODS)
    optx_names = tuple(m.name for m in METHODS if not m.is_peer)
    if quick:
        result = Plan(
            ref_size=256,
            models=("phong",),
            ref_methods=(DEFAULT, "scipy-lm", "scipy-trf"),
            ref_alphas=(30.0, 300.0),
            x64_methods=(),
            x64_models=(),
            sizes=(64,),
            size_methods=(DEFAULT, "scipy-lm", "scipy-trf"),
            size_x64_methods=(),
            stability_methods=(DEFAULT,),
            stability_grids=tuple(
                Grid(size=256,
                     true_alphas=tuple(np.geomspace(1, 5000, 4).round(1)),
                     init_alphas=tuple(np.geomspace(1, 5000, 4).round(1)),
                     angles=(0.0, 85.0), noise=noise)
                for noise in (0.0, 0.01)),
            microfacet_methods=(),
            microfacet_alphas=(),
            batch=128,
            headline_rounds=5,
            repeats=Repeats(least=3, most=3, budget_s=0.0),
        )
    else:
        result = Plan(
            ref_size=256,
            models=("phong", "blinn"),
            ref_methods=everything,
            ref_alphas=(3.0, 30.0, 300.0),
            x64_methods=optx_names,
            x64_models=("phong",),
            sizes=(32, 64, 128, 512),
            size_methods=("Dogleg", "Dogleg-joint", "LM", "GaussNewton", "BFGS",
                          "NelderMead", "scipy-lm", "scipy-trf"),
            size_x64_methods=(DEFAULT,),
            stability_methods=optx_names + ("scipy-lm",),
            stability_grids=tuple(
                Grid(size=256,
                     true_alphas=tuple(np.geomspace(1, 5000, 5).round(1)),
                     init_alphas=tuple(np.geomspace(1, 5000, 5).round(1)),
                     angles=(0.0, 45.0, 85.0), noise=noise)
                for noise in (0.0, 0.01)) + (
                # The rough plastic (GGX): m from 0.5 to 0.05, noiseless.
                Grid(size=256, model="ggx",
                     true_alphas=tuple(round(m ** -2, 2) for m in MICROFACET_M),
                     init_alphas=tuple(round(m ** -2, 2) for m in MICROFACET_M),
                     angles=(0.0, 45.0), noise=0.0),),
            microfacet_methods=optx_names,
            microfacet_alphas=tuple(round(m ** -2, 2) for m in (0.4, 0.2, 0.1)),
            batch=512,
            headline_rounds=7,
            repeats=Repeats(least=3, most=7, budget_s=0.5),
        )
    if methods is not None:
        def keep(names):
            return tuple(n for n in names if n in methods)

        result = dataclasses.replace(
            result, ref_methods=keep(result.ref_methods),
            microfacet_methods=keep(result.microfacet_methods),
            x64_methods=keep(result.x64_methods),
            size_methods=keep(result.size_methods),
            size_x64_methods=keep(result.size_x64_methods),
            stability_methods=keep(result.stability_methods))
    return result


def configs(p: Plan):
    """`(float32-and-peer configs, float64 optimistix configs)` of a plan."""
    from .methods import method_named
    from .sweep import Config

    here, x64 = [], []
    # The default method at ref_size comes first (`here[0]`): its first call is the
    # first fit of the process, the compile time the summary quotes.
    for model in p.models:
        for name in p.ref_methods:
            dtype = "float64" if method_named(name).is_peer else "float32"
            here.append(Config(name, model, dtype, p.ref_size, alphas=p.ref_alphas))
        for name in p.x64_methods if model in p.x64_models else ():
            x64.append(Config(name, model, "float64", p.ref_size,
                              alphas=p.ref_alphas))
    # The microfacet fit (optimistix only: the SciPy peer fits Phong and Blinn).
    for name in p.microfacet_methods:
        here.append(Config(name, "ggx", "float32", p.ref_size,
                           alphas=p.microfacet_alphas))
    for size in p.sizes:
        for name in p.size_methods:
            dtype = "float64" if method_named(name).is_peer else "float32"
            here.append(Config(name, "phong", dtype, size))
        for name in p.size_x64_methods:
            x64.append(Config(name, "phong", "float64", size))
    return here, x64


def stability_chart(grid) -> str:
    """The file name of a grid's stability map: `stability.png`,
    `stability_noisy.png`, and for another model than Phong `stability_MODEL.png`
    (`stability_MODEL_noisy.png`)."""
    model = "" if grid.model == "phong" else f"_{grid.model}"
    return f"stability{model}{'_noisy' if grid.noise else ''}.png"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add `fitshade bench`'s options to `parser`."""
    parser.add_argument("--quick", action="store_true",
                        help="a reduced run (under 2 minutes on a 2-core CPU)")
    parser.add_argument("--out", metavar="DIR", default="bench-out",
                        help="where the CSV files, charts and summary.md go "
                        "(default: bench-out)")
    parser.add_argument("--methods", metavar="NAMES", default=None,
                        help="comma-separated subset of: "
                        + ", ".join(m.name for m in METHODS))
    parser.add_argument("--no-stability", action="store_true",
                        help="skip the stability map")
    parser.add_argument("--only-photos", action="store_true",
                        help="run only the photos panel (photos.csv, photos.png)")
    parser.add_argument("--blas-threads", metavar="N", type=int, default=1,
                        help="BLAS threads for the SciPy peer (default 1, its best "
                        "on a shared 2-core machine; 0 leaves the default)")


_NEEDS = ("scipy", "optax", "matplotlib")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark described by parsed `args`; returns the exit code."""
    missing = [name for name in _NEEDS if importlib.util.find_spec(name) is None]
    if missing:
        print(f"fitshade bench: needs {', '.join(missing)}; install the extra with "
              "pip install 'fitshade[bench]'", file=sys.stderr)
        return 2
    methods = None
    if args.methods:
        methods = tuple(n.strip() for n in args.methods.split(",") if n.strip())
        known = {m.name for m in METHODS}
        unknown = [n for n in methods if n not in known]
        if unknown or DEFAULT not in methods:
            problem = (f"unknown method {unknown[0]!r}" if unknown
                       else f"--methods must include the default {DEFAULT!r}")
            print(f"fitshade bench: {problem}; choose from {', '.join(sorted(known))}",
                  file=sys.stderr)
            return 2
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as error:
        print(f"fitshade bench: {args.out}: {error.strerror}", file=sys.stderr)
        return 2
    if args.blas_threads < 0:
        print("fitshade bench: --blas-threads must be >= 0", file=sys.stderr)
        return 2
    if args.only_photos:
        _run_photos(args.out, args.quick)
        return 0
    try:
        _run(plan(args.quick, methods), args.out, args.quick,
             stability_map=not args.no_stability, blas_threads=args.blas_threads)
    except RuntimeError as error:  # a worker died; its own traceback is above
        print(f"fitshade bench: {error}", file=sys.stderr)
        return 1
    return 0


def _run(p: Plan, out: str, quick: bool, stability_map: bool = True,
         blas_threads: int | None = 1) -> None:
    from . import charts, foreign, photos, report, stability, sweep, worker
    from .methods import method_named
    from .timing import Progress

    here, x64 = configs(p)
    assert (here[0].method, here[0].model, here[0].dtype) == (DEFAULT, "phong",
                                                               "float32")
    sweep_tasks = [worker.task("sweep", config=c, repeats=p.repeats) for c in here]
    tasks = [sweep_tasks[0],
             worker.task("headline", size=p.ref_size, rounds=p.headline_rounds),
             worker.task("batch", size=64, batch=p.batch), *sweep_tasks[1:]]
    if stability_map:
        tasks += [worker.task("stability", method=name, grid=grid)
                  for grid in p.stability_grids for name in p.stability_methods
                  if grid.model in ("phong", "blinn")
                  or not method_named(name).is_peer]
    tasks64 = [worker.task("sweep", config=c, repeats=p.repeats) for c in x64]
    progress = Progress(total=len(tasks) + len(tasks64))
    machine_text, date = report.machine(), report.today()
    threads = f"BLAS threads {blas_threads}" if blas_threads else "BLAS threads default"
    print(f"fitshade bench{' --quick' if quick else ''}: {machine_text}, {threads}; "
          f"{len(tasks) + len(tasks64)} steps", file=sys.stderr)
    started = time.perf_counter()

    results = worker.spawn(tasks, progress, out, x64=False, blas_threads=blas_threads)
    results64 = worker.spawn(tasks64, progress, out, x64=True,
                             blas_threads=blas_threads)
    head, batch = results[1], results[2]
    n_sweep = len(here)
    rows = [row for rows in [results[0]] + results[3:2 + n_sweep] + results64
            for row in rows]
    stability_rows = [row for rows in results[2 + n_sweep:] for row in rows]
    # Outcomes only, no timings: this process (its compilation cache on) will do.
    foreign_rows = foreign.run(quick)
    print(f"fitshade bench: foreign images: {foreign.counts(foreign_rows)}",
          file=sys.stderr)
    photo_rows = photos.run(quick)
    print(f"fitshade bench: photo-like images: {photos.counts(photo_rows)}",
          file=sys.stderr)
    # The headline ran after the default fit's sweep config had compiled it; that
    # config's first call, the first fit of the process, is the compile time.
    head["first_call_s"] = results[0][0]["first_call_s"]
    head["compile_s"] = results[0][0]["compile_s"]
    backend_text = f"{head['backend']}, {threads}"
    names = [m.name for m in METHODS]
    title = f"fitshade bench — {machine_text} — {date}"
    report.write_csv(rows, sweep.COLUMNS, os.path.join(out, "sweep.csv"))
    flat = {k: v for k, v in head.items() if k != "case"}
    flat.update({f"batch_{k}": v for k, v in batch.items()})
    report.write_csv([flat], report.HEADLINE_COLUMNS,
                     os.path.join(out, "headline.csv"))
    charts.speed_accuracy(rows, p.ref_size, names, title,
                          os.path.join(out, "speed_accuracy.png"))
    charts.time_vs_size(rows, "phong", 30.0, names, title,
                        os.path.join(out, "time_vs_size.png"))
    charts.compile_cost(rows, p.ref_size, names, title,
                        os.path.join(out, "compile.png"))
    if stability_rows:
        report.write_csv(stability_rows, stability.COLUMNS,
                         os.path.join(out, "stability.csv"))
        for grid in p.stability_grids:
            charts.stability_map([r for r in stability_rows
                                  if (r["noise"], r["model"]) == (grid.noise,
                                                                  grid.model)],
                                 grid, title, os.path.join(out, stability_chart(grid)))
    report.write_csv(foreign_rows, foreign.COLUMNS, os.path.join(out, "foreign.csv"))
    foreign.chart(foreign_rows, title, os.path.join(out, "foreign.png"))
    report.write_csv(photo_rows, photos.COLUMNS, os.path.join(out, "photos.csv"))
    photos.chart(photo_rows, title, os.path.join(out, "photos.png"))
    text = report.summary(head, batch, rows, stability_rows, foreign_rows,
                          photo_rows,
                          ref_size=p.ref_size, quick=quick, machine_text=machine_text,
                          backend_text=backend_text, date=date)
    with open(os.path.join(out, "summary.md"), "w") as file:
        file.write(text)
    minutes, seconds = divmod(int(time.perf_counter() - started), 60)
    print(f"fitshade bench: done in {minutes}:{seconds:02d}; results in {out}/",
          file=sys.stderr)


def _run_photos(out: str, quick: bool) -> None:
    """The photos panel alone: `photos.csv`, `photos.png` and `photos.md`."""
    from . import photos, report

    started = time.perf_counter()
    rows = photos.run(quick)
    title = f"fitshade bench — {report.machine()} — {report.today()}"
    report.write_csv(rows, photos.COLUMNS, os.path.join(out, "photos.csv"))
    photos.chart(rows, title, os.path.join(out, "photos.png"))
    with open(os.path.join(out, "photos.md"), "w") as file:
        file.write("\n".join(photos.markdown_table(rows)) + "\n")
    print(f"fitshade bench: photo-like images: {photos.counts(rows)} in "
          f"{time.perf_counter() - started:.0f} s; results in {out}/", file=sys.stderr)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="fitshade bench",
        description="Speed against accuracy of fitshade's fits and the SciPy peer.")
    add_arguments(parser)
    return run(parser.parse_args(argv))
