"""The sweep: every method on the same target images, timed and scored.

A *config* (method, model, dtype, image size) is one compilation; it fits every case
(noise level × true α) of that size. Rows hold one case each. The float64 configs of
optimistix methods run in a subprocess with `JAX_ENABLE_X64=1` (`python -m
fitshade.bench.sweep PLAN ROWS`), since x64 is a process-wide switch.
"""

import dataclasses
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

from . import cases, peer
from .methods import method_named
from .timing import Progress, Repeats, once, steady

COLUMNS = (
    "method", "family", "separable", "model", "dtype", "size", "noise",
    "supersample", "angle", "alpha_true", "alpha_fit", "alpha_err", "specular_err",
    "converged", "identifiable", "steps", "time_s", "time_repeats", "first_call_s",
    "compile_s",
)


@dataclasses.dataclass(frozen=True)
class Config:
    method: str
    model: str
    dtype: str  # "float32" or "float64" (the SciPy peer is always float64)
    size: int
    noises: tuple[float, ...] = (0.0, 0.01)
    alphas: tuple[float, ...] = (30.0,)
    angle: float = 30.0

    def cases(self) -> list[cases.Case]:
        return [
            cases.Case(self.model, self.size, alpha, self.angle, noise, seed=k)
            for k, (noise, alpha) in enumerate(
                (n, a) for n in self.noises for a in self.alphas
            )
        ]

    def label(self) -> str:
        return f"{self.method} {self.model} {self.dtype} {self.size}px"


def run_config(config: Config, repeats: Repeats) -> list[dict]:
    """Fit every case of a config; the first call of the first case compiles."""
    method = method_named(config.method)
    targets = [(case, *cases.target(case)) for case in config.cases()]
    if method.is_peer:
        return _run_peer(config, method, targets, repeats)
    return _run_fitshade(config, method, targets, repeats)


def _run_fitshade(config, method, targets, repeats):
    import jax
    import jax.numpy as jnp

    import fitshade as fs

    dtype = jnp.dtype(config.dtype)
    if dtype == jnp.float64 and not jax.config.jax_enable_x64:
        raise RuntimeError("float64 configs need JAX_ENABLE_X64=1")
    scene = cases.scene(targets[0][0])
    model = cases.model(config.model)
    solver = method.solver()
    rows, compile_s = [], math.nan
    for k, (case, image, exclude) in enumerate(targets):
        image = jax.device_put(jnp.asarray(image, dtype))
        exclude = jax.device_put(jnp.asarray(exclude))

        def call(image=image, exclude=exclude):
            result = fs.fit(image, scene, model, solver=solver, exclude=exclude,
                            separable=method.separable)
            return jax.block_until_ready(result)

        first_s = math.nan
        if k == 0:
            first_s, _ = once(call)
        time_s, times, result = steady(call, repeats)
        if k == 0:
            compile_s = max(first_s - time_s, 0.0)
        rows.append(_row(config, method, case, time_s, len(times), first_s, compile_s,
                         alpha=float(result.material.alpha),
                         specular=np.asarray(result.material.specular),
                         converged=bool(result.converged),
                         identifiable=bool(result.identifiable),
                         steps=int(result.steps)))
    for row in rows:
        row["compile_s"] = compile_s
    return rows


def _run_peer(config, method, targets, repeats):
    case0 = targets[0][0]
    geom = peer.geometry(case0.size, case0.size, case0.sphere, case0.light,
                         config.model)
    rows = []
    for k, (case, image, exclude) in enumerate(targets):
        def call(image=image, exclude=exclude):
            return peer.fit(image, geom, method=method.scipy_method, exclude=exclude)

        first_s = math.nan
        if k == 0:
            first_s, _ = once(call)  # warm-up (imports, caches)
        time_s, times, result = steady(call, repeats)
        rows.append(_row(config, method, case, time_s, len(times), first_s, math.nan,
                         alpha=result.alpha, specular=result.specular,
                         converged=result.converged, identifiable=None,
                         steps=result.steps))
    return rows


def _row(config, method, case, time_s, n, first_s, compile_s, *, alpha, specular,
         converged, identifiable, steps) -> dict:
    return dict(
        method=method.name,
        family=method.family,
        separable=method.separable,
        model=config.model,
        dtype="float64" if method.is_peer else config.dtype,
        size=config.size,
        noise=case.noise,
        supersample=case.supersample,
        angle=case.angle,
        alpha_true=case.alpha,
        alpha_fit=alpha,
        alpha_err=cases.alpha_error(alpha, case.alpha),
        specular_err=cases.specular_error(specular, case.specular),
        converged=converged,
        identifiable="" if identifiable is None else identifiable,
        steps=steps,
        time_s=time_s,
        time_repeats=n,
        first_call_s=first_s,
        compile_s=compile_s,
    )


def _summary(rows) -> str:
    time_ms = 1e3 * float(np.median([r["time_s"] for r in rows]))
    worst = max(r["alpha_err"] for r in rows)
    ok = sum(bool(r["converged"]) for r in rows)
    compile_s = rows[0]["compile_s"]
    compile_text = "" if math.isnan(compile_s) else f", compile {compile_s:.1f} s"
    return (f"{time_ms:.3g} ms, worst alpha err {worst:.1e}, "
            f"{ok}/{len(rows)} converged{compile_text}")


def run_configs(configs, repeats: Repeats, progress: Progress) -> list[dict]:
    """Run configs in this process, one progress line each."""
    rows = []
    for config in configs:
        config_rows = run_config(config, repeats)
        progress.step(f"sweep {config.label()}: {_summary(config_rows)}")
        rows.extend(config_rows)
    return rows


def run_in_subprocess(configs, repeats: Repeats, progress: Progress, workdir,
                      x64: bool) -> list[dict]:
    """Run configs in a fresh Python with `JAX_ENABLE_X64` set; rows come back as
    JSON Lines through a file, progress lines go straight to stderr."""
    if not configs:
        return []
    plan_path = os.path.join(workdir, f"plan-x64-{int(x64)}.json")
    rows_path = os.path.join(workdir, f"rows-x64-{int(x64)}.jsonl")
    plan = dict(
        configs=[dataclasses.asdict(c) for c in configs],
        repeats=dataclasses.asdict(repeats),
        total=progress.total,
        done=progress.done,
        elapsed=time.perf_counter() - progress.start,
    )
    with open(plan_path, "w") as file:
        json.dump(plan, file)
    env = dict(os.environ, JAX_ENABLE_X64="1" if x64 else "0")
    command = [sys.executable, "-m", "fitshade.bench.sweep", plan_path, rows_path]
    done = subprocess.run(command, env=env)
    rows = []
    if os.path.exists(rows_path):
        with open(rows_path) as file:
            rows = [json.loads(line) for line in file if line.strip()]
        os.remove(rows_path)
    os.remove(plan_path)
    if done.returncode != 0:
        raise RuntimeError(f"the sweep subprocess failed (exit {done.returncode})")
    progress.done += len(configs)
    return rows


def _worker(plan_path: str, rows_path: str) -> int:
    with open(plan_path) as file:
        plan = json.load(file)
    configs = [
        Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in c.items()})
        for c in plan["configs"]
    ]
    repeats = Repeats(**plan["repeats"])
    progress = Progress(plan["total"], time.perf_counter() - plan["elapsed"],
                        plan["done"])
    with open(rows_path, "w") as out:
        for config in configs:
            config_rows = run_config(config, repeats)
            progress.step(f"sweep {config.label()}: {_summary(config_rows)}")
            for row in config_rows:
                out.write(json.dumps(row) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(_worker(*sys.argv[1:3]))
