"""Runs the measurements in a fresh Python whose environment the bench sets.

x64 is a process-wide JAX switch, and BLAS threads are fixed when NumPy loads, so
each part of a run happens in its own process: `python -m fitshade.bench.worker
PLAN RESULTS`. PLAN is a JSON list of tasks; RESULTS gets one JSON line per task.
Progress lines go to stderr as each task ends.
"""

import dataclasses
import json
import os
import subprocess
import sys
import time

from .timing import Progress, Repeats


def spawn(tasks, progress: Progress, workdir: str, *, x64: bool,
          blas_threads: int | None) -> list[dict]:
    """Run `tasks` in a subprocess; returns their results in order."""
    if not tasks:
        return []
    tag = f"x64-{int(x64)}-{os.getpid()}"
    plan_path = os.path.join(workdir, f".plan-{tag}.json")
    results_path = os.path.join(workdir, f".results-{tag}.jsonl")
    with open(plan_path, "w") as file:
        json.dump(dict(tasks=tasks, total=progress.total, done=progress.done,
                       elapsed=time.perf_counter() - progress.start), file)
    # No persistent compilation cache (the CLI turns one on for itself): compile
    # times are measured, not loaded from disk.
    env = dict(os.environ, JAX_ENABLE_X64="1" if x64 else "0",
               JAX_ENABLE_COMPILATION_CACHE="false")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    if blas_threads:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[name] = str(blas_threads)
    command = [sys.executable, "-m", "fitshade.bench.worker", plan_path,
               results_path]
    try:
        finished = subprocess.run(command, env=env)
        results = []
        if os.path.exists(results_path):
            with open(results_path) as file:
                results = [json.loads(line) for line in file if line.strip()]
    finally:
        for path in (plan_path, results_path):
            if os.path.exists(path):
                os.remove(path)
    if finished.returncode != 0 or len(results) != len(tasks):
        raise RuntimeError(
            f"a bench worker failed (exit {finished.returncode}) after "
            f"{len(results)} of {len(tasks)} tasks")
    progress.done += len(tasks)
    return results


def _run_task(task, state) -> tuple[object, str]:
    """`(JSON-ready result, progress message)` of one task."""
    from . import headline, stability, sweep

    kind = task["kind"]
    if kind == "headline":
        head = headline.default_against_peer(task["size"], rounds=task["rounds"])
        message = (
            f"headline {head['size']}px: fitshade {1e3 * head['fitshade_s']:.3g} ms, "
            f"scipy lm {1e3 * head['scipy_lm_s']:.3g} ms ({head['ratio_lm']:.1f}x), "
            f"trf {1e3 * head['scipy_trf_s']:.3g} ms ({head['ratio_trf']:.1f}x)")
        return head, message
    if kind == "batch":
        batch = headline.batch_throughput(task["size"], task["batch"])
        message = (f"fit_batch {batch['batch']}x{batch['size']}px: "
                   f"{batch['fits_per_s']:,.0f} fits/s, "
                   f"compile {batch['compile_s']:.1f} s, "
                   f"{batch['false_successes']} false successes")
        return batch, message
    if kind == "sweep":
        config = sweep.Config(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in task["config"].items()})
        rows = sweep.run_config(config, Repeats(**task["repeats"]))
        return rows, f"sweep {config.label()}: {sweep.summary(rows)}"
    if kind == "stability":
        grid = stability.Grid(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in task["grid"].items()})
        key = json.dumps(task["grid"], sort_keys=True)
        targets = state.setdefault(key, stability.Targets(grid))
        start = time.perf_counter()
        rows = stability.map_method(task["method"], grid, targets)
        c = stability.counts(rows, task["method"])
        text = ", ".join(f"{n} {o}" for o, n in c.items())
        seconds = time.perf_counter() - start
        return rows, (f"stability {task['method']} noise {grid.noise:g}: {text} "
                      f"({seconds:.0f} s)")
    raise ValueError(f"unknown task {kind!r}")


def task(kind: str, **fields) -> dict:
    """A JSON-ready task; dataclass fields become dicts."""
    return dict(kind=kind, **{k: dataclasses.asdict(v) if dataclasses.is_dataclass(v)
                             else v for k, v in fields.items()})


def main(plan_path: str, results_path: str) -> int:
    with open(plan_path) as file:
        plan = json.load(file)
    progress = Progress(plan["total"], time.perf_counter() - plan["elapsed"],
                        plan["done"])
    state = {}
    with open(results_path, "w") as out:
        for item in plan["tasks"]:
            result, message = _run_task(item, state)
            out.write(json.dumps(result) + "\n")
            out.flush()
            progress.step(message)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
