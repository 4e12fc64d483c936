"""The two figures the README quotes: one 256×256 fit of the default solver against
the SciPy peer, measured interleaved, and `fit_batch` throughput on 64×64 images."""

import dataclasses
import statistics

import numpy as np

from . import cases, peer
from .methods import DEFAULT, method_named
from .timing import once

# The README's headline fit: 256×256 Phong, α = 30, light 30° from the viewer,
# σ = 0.01, 8-bit sRGB, rendered 2×2 (also `benchmarks/fit_steps.py` and
# `benchmarks/compile_options.py`).
HEADLINE = cases.Case("phong", 256, 30.0, 30.0, noise=0.01, seed=1, supersample=2)


def headline_fit(case=HEADLINE):
    """`fit(**options)`: `case`'s fit, its image and mask on the device once, waited
    for (the first call compiles)."""
    import jax
    import jax.numpy as jnp

    import fitshade as fs

    image, exclude = cases.target(case)
    image = jax.device_put(jnp.asarray(image, jnp.float32))
    exclude = jax.device_put(jnp.asarray(exclude))
    scene, model = cases.scene(case), cases.model(case.model)

    def fit(**options):
        return jax.block_until_ready(fs.fit(image, scene, model, exclude=exclude,
                                            **options))

    return fit


def default_against_peer(size=256, rounds=7, per_round=10):
    """Time the default fit and the SciPy peer (lm, trf) in alternation, after a
    warm-up call of each: each round, `per_round` fits back to back (steady state),
    then one SciPy fit per method. Returns a dict of figures, among them the median
    of the first fit of each round (after SciPy's ~0.5 s: colder caches, idle worker
    threads). The compile time of the first fit comes from the sweep, whose default
    config runs first."""
    import jax

    case = dataclasses.replace(HEADLINE, size=size)
    image, exclude = cases.target(case)
    geom = peer.geometry(size, size, case.sphere, case.light, case.model)
    fitshade_call = headline_fit(case)

    def peer_call(method):
        return lambda: peer.fit(image, geom, method=method, exclude=exclude)

    once(fitshade_call)  # warm-up
    for method in ("lm", "trf"):
        once(peer_call(method))  # warm-up
    times = {"fitshade": [], "lm": [], "trf": []}
    first_in_round = []
    results = {}
    for _ in range(rounds):
        for k in range(per_round):
            seconds, results["fitshade"] = once(fitshade_call)
            times["fitshade"].append(seconds)
            if k == 0:
                first_in_round.append(seconds)
        for method in ("lm", "trf"):
            seconds, results[method] = once(peer_call(method))
            times[method].append(seconds)
    median = {k: statistics.median(v) for k, v in times.items()}
    fit = results["fitshade"]
    device = jax.devices()[0]
    out = dict(
        backend=f"JAX {jax.__version__} on {device.platform} ({device.device_kind})",
        size=size,
        case=dataclasses.asdict(case),
        fitshade_s=median["fitshade"],
        fitshade_repeats=len(times["fitshade"]),
        fitshade_after_pause_s=statistics.median(first_in_round),
        fitshade_alpha_err=cases.alpha_error(fit.material.alpha, case.alpha),
        fitshade_specular_err=cases.specular_error(fit.material.specular,
                                                   case.specular),
        fitshade_converged=bool(fit.converged),
    )
    for method in ("lm", "trf"):
        result = results[method]
        out[f"scipy_{method}_s"] = median[method]
        out[f"scipy_{method}_repeats"] = len(times[method])
        out[f"scipy_{method}_alpha_err"] = cases.alpha_error(result.alpha, case.alpha)
        out[f"scipy_{method}_specular_err"] = cases.specular_error(result.specular,
                                                                   case.specular)
        out[f"scipy_{method}_converged"] = result.converged
        out[f"ratio_{method}"] = median[method] / median["fitshade"]
    return out


def batch_throughput(size=64, batch=256, repeats=3):
    """Fits per second of `fit_batch` (default solver, float32) on a stack of noisy
    8-bit images with α log-spaced over [2, 200], shuffled."""
    import jax
    import jax.numpy as jnp

    import fitshade as fs

    # In random order, as a user's stack would be: `fit_batch` fits groups of
    # images, and a sorted stack would group similar (similarly fast) fits.
    alphas = np.random.default_rng(0).permutation(np.geomspace(2.0, 200.0, batch))
    stack = [cases.target(cases.Case("phong", size, float(a), 30.0, noise=0.01,
                                     seed=100 + k, supersample=2))
             for k, a in enumerate(alphas)]
    images = jax.device_put(jnp.asarray(np.stack([s[0] for s in stack]), jnp.float32))
    excludes = jax.device_put(jnp.asarray(np.stack([s[1] for s in stack])))
    case0 = cases.Case("phong", size, 1.0, 30.0)
    scene, model = cases.scene(case0), cases.model("phong")
    solver = method_named(DEFAULT).solver()

    def call():
        return jax.block_until_ready(
            fs.fit_batch(images, scene, model, solver=solver, exclude=excludes))

    first_s, _ = once(call)
    times, result = [], None
    for _ in range(repeats):
        seconds, result = once(call)
        times.append(seconds)
    seconds = statistics.median(times)
    errors = np.abs(np.asarray(result.material.alpha, float) / alphas - 1)
    converged = np.asarray(result.converged)
    false = converged & (errors > cases.FALSE_SUCCESS_TOLERANCE)
    return dict(
        size=size,
        batch=batch,
        seconds=seconds,
        fits_per_s=batch / seconds,
        compile_s=max(first_s - seconds, 0.0),
        converged=int(converged.sum()),
        median_alpha_err=float(np.median(errors)),
        max_alpha_err_converged=float(np.max(errors[converged], initial=0.0)),
        false_successes=int(np.sum(false)),
        false_success_alphas=[float(a) for a in alphas[false]],
        devices=len(jax.local_devices()),
    )
