"""The sweep: every method on the same target images, timed and scored.

A *config* (method, model, dtype, image size) is one compilation; it fits every case
(noise level × true α) of that size. Rows hold one case each. Float64 configs of the
optimistix methods need a process with `JAX_ENABLE_X64=1` (see `worker`).
"""

import dataclasses
import math

import numpy as np

from . import cases, peer
from .methods import method_named
from .timing import Repeats, once, steady

COLUMNS = (
    "method", "family", "separable", "model", "dtype", "size", "noise",
    "supersample", "angle", "alpha_true", "alpha_fit", "alpha_err", "specular_err",
    "converged", "identifiable", "steps", "time_s", "time_repeats", "first_call_s",
    "compile_s", "error",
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
            cases.Case(self.model, self.size, alpha, self.angle, noise, seed=k,
                       supersample=2 if noise > 0 else 1)
            for k, (noise, alpha) in enumerate(
                (n, a) for n in self.noises for a in self.alphas
            )
        ]

    def label(self) -> str:
        return f"{self.method} {self.model} {self.dtype} {self.size}px"


def run_config(config: Config, repeats: Repeats) -> list[dict]:
    """Fit every case of a config; the first call of the first case compiles.

    A fit that raises gives rows with `converged` False and the error's text.
    """
    method = method_named(config.method)
    targets = [(case, *cases.target(case)) for case in config.cases()]
    try:
        if method.is_peer:
            return _run_peer(config, method, targets, repeats)
        return _run_fitshade(config, method, targets, repeats)
    except Exception as exception:  # report it in the data, keep benchmarking
        from .stability import error_text

        nan = math.nan
        return [dict(_row(config, method, case, nan, 0, nan, nan, alpha=nan,
                          specular=np.full(3, nan), converged=False,
                          identifiable=None, steps=-1),
                     error=error_text(exception))
                for case, _, _ in targets]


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
        error="",
        time_s=time_s,
        time_repeats=n,
        first_call_s=first_s,
        compile_s=compile_s,
    )


def summary(rows) -> str:
    if rows and rows[0]["error"]:
        return f"raised {rows[0]['error']}"
    time_ms = 1e3 * float(np.median([r["time_s"] for r in rows]))
    worst = max(r["alpha_err"] for r in rows)
    ok = sum(bool(r["converged"]) for r in rows)
    compile_s = rows[0]["compile_s"]
    compile_text = "" if math.isnan(compile_s) else f", compile {compile_s:.1f} s"
    return (f"{time_ms:.3g} ms, worst alpha err {worst:.1e}, "
            f"{ok}/{len(rows)} converged{compile_text}")
