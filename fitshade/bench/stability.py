"""The stability map: where each method converges, fails honestly, or lies.

For each method, fits over a grid of true α × initial α (both log-spaced over 1 to
5000) at several light angles, and from the method's own start (fitshade's coarse
grid; the peer's coarse grid) over true α × angle. Each run is classed as

- `correct`: converged, α within 5 %;
- `failure`: the fit reported that it did not converge;
- `false success`: it claimed convergence with α off by more than 5 %.

For fitshade "converged" is `FitResult.converged` (fitshade's own check); for the
SciPy peer it is SciPy's `status > 0`.

The target images are noiseless, one sample per pixel (the model exactly), so every
failure is the method's, not the image's: the image size is chosen so that even
α = 5000 spreads its highlight over a few pixels.
"""

import dataclasses
import time

import numpy as np

from . import cases, peer
from .methods import method_named
from .timing import Progress

OUTCOMES = ("correct", "failure", "false success")
COLUMNS = ("method", "model", "size", "angle", "alpha_true", "alpha_init",
           "alpha_fit", "alpha_err", "converged", "outcome", "steps")
OWN_START = "own"  # alpha_init of runs started from the method's own guess


@dataclasses.dataclass(frozen=True)
class Grid:
    size: int = 256
    model: str = "phong"
    true_alphas: tuple[float, ...] = tuple(np.geomspace(1, 5000, 6).round(1))
    init_alphas: tuple[float, ...] = tuple(np.geomspace(1, 5000, 6).round(1))
    angles: tuple[float, ...] = (0.0, 30.0, 60.0, 85.0)

    def case(self, alpha, angle) -> cases.Case:
        return cases.Case(self.model, self.size, float(alpha), float(angle))


class _Targets:
    """Images of the grid, rendered once and shared by every method."""

    def __init__(self, grid: Grid):
        self.grid = grid
        self._images = {}
        self._scenes = {}
        self._geometry = {}

    def image(self, alpha, angle):
        key = (alpha, angle)
        if key not in self._images:
            self._images[key] = cases.target(self.grid.case(alpha, angle))[0]
        return self._images[key]

    def scene(self, angle):
        if angle not in self._scenes:
            self._scenes[angle] = cases.scene(self.grid.case(1.0, angle))
        return self._scenes[angle]

    def peer_geometry(self, angle):
        if angle not in self._geometry:
            case = self.grid.case(1.0, angle)
            self._geometry[angle] = peer.geometry(
                case.size, case.size, case.sphere, case.light, case.model)
        return self._geometry[angle]


def _runs(grid: Grid, own_start: bool):
    """`(angle, true α, initial α or None)` of every run of one method."""
    for angle in grid.angles:
        for alpha in grid.true_alphas:
            for alpha0 in grid.init_alphas:
                yield angle, alpha, alpha0
    if own_start:
        for angle in grid.angles:
            for alpha in grid.true_alphas:
                yield angle, alpha, None


def map_method(name: str, grid: Grid, targets: _Targets | None = None,
               own_start: bool = True) -> list[dict]:
    """The stability rows of one method over the grid."""
    method = method_named(name)
    targets = _Targets(grid) if targets is None else targets
    fit_one = _peer_fit(method, targets) if method.is_peer else _fitshade_fit(
        method, targets)
    rows = []
    for angle, alpha, alpha0 in _runs(grid, own_start):
        alpha_fit, converged, steps = fit_one(angle, alpha, alpha0)
        err = cases.alpha_error(alpha_fit, alpha)
        rows.append(dict(
            method=name, model=grid.model, size=grid.size, angle=angle,
            alpha_true=alpha, alpha_init=OWN_START if alpha0 is None else alpha0,
            alpha_fit=alpha_fit, alpha_err=err, converged=converged,
            outcome=cases.outcome(converged, err), steps=steps,
        ))
    return rows


def _fitshade_fit(method, targets: _Targets):
    import jax
    import jax.numpy as jnp

    import fitshade as fs

    solver = method.solver()
    model = cases.model(targets.grid.model)
    size = targets.grid.size
    # Always an exclusion mask (none excluded): the sweep's calls pass one too, so the
    # own-start runs share the sweep's compilation.
    exclude = jnp.zeros((size, size), bool)

    def fit_one(angle, alpha, alpha0):
        image = jnp.asarray(targets.image(alpha, angle), jnp.float32)
        init = None if alpha0 is None else fs.Material(alpha0)
        result = fs.fit(image, targets.scene(angle), model, solver=solver,
                        init=init, exclude=exclude, separable=method.separable)
        result = jax.block_until_ready(result)
        return float(result.material.alpha), bool(result.converged), int(result.steps)

    return fit_one


def _peer_fit(method, targets: _Targets):
    def fit_one(angle, alpha, alpha0):
        result = peer.fit(targets.image(alpha, angle), targets.peer_geometry(angle),
                          method=method.scipy_method, init_alpha=alpha0)
        return result.alpha, result.converged, result.steps

    return fit_one


def run_map(names, grid: Grid, progress: Progress) -> list[dict]:
    targets = _Targets(grid)
    rows = []
    for name in names:
        start = time.perf_counter()
        method_rows = map_method(name, grid, targets)
        counts = {o: sum(r["outcome"] == o for r in method_rows) for o in OUTCOMES}
        text = ", ".join(f"{n} {o}" for o, n in counts.items())
        seconds = time.perf_counter() - start
        progress.step(f"stability {name}: {text} ({seconds:.0f} s)")
        rows.extend(method_rows)
    return rows


def counts(rows, name) -> dict:
    """Outcome counts of one method, over the whole map."""
    mine = [r for r in rows if r["method"] == name]
    return {o: sum(r["outcome"] == o for r in mine) for o in OUTCOMES}

