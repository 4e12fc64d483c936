"""The stability map: where each method converges, fails honestly, or lies.

For each method, fits over a grid of true α × initial α (both log-spaced over 1 to
5000) at several light angles, and from the method's own start (fitshade's coarse
grid; the peer's coarse grid) over true α × angle. Each run is classed as

- `correct`: converged, α within 5 %;
- `failure`: the fit reported that it did not converge;
- `false success`: it claimed convergence with α off by more than 5 %.

For fitshade "converged" is `FitResult.converged` (fitshade's own check); for the
SciPy peer it is SciPy's `status > 0`.

The map is drawn twice. On noiseless images, one sample per pixel (the model
exactly), every failure is the method's, not the image's: the image size is chosen
so that even α = 5000 spreads its highlight over a few pixels. On the sweep's noisy
images (σ = 0.01, 8-bit sRGB, 2×2 supersampled) the image itself can mislead, and
that is where a fit's own convergence check is put to the test.
"""

import dataclasses

import numpy as np

from . import cases, peer
from .methods import method_named

OUTCOMES = ("correct", "failure", "false success")
COLUMNS = ("method", "model", "size", "noise", "angle", "alpha_true", "alpha_init",
           "alpha_fit", "alpha_err", "converged", "outcome", "steps", "error")
OWN_START = "own"  # alpha_init of runs started from the method's own guess


@dataclasses.dataclass(frozen=True)
class Grid:
    """The map's axes and its images. `noise > 0` gives the sweep's noisy images
    (2×2 supersampled, 8-bit sRGB, clipped pixels excluded), one seed per image."""

    size: int = 256
    model: str = "phong"
    true_alphas: tuple[float, ...] = tuple(np.geomspace(1, 5000, 6).round(1))
    init_alphas: tuple[float, ...] = tuple(np.geomspace(1, 5000, 6).round(1))
    angles: tuple[float, ...] = (0.0, 30.0, 60.0, 85.0)
    noise: float = 0.0

    def case(self, alpha, angle) -> cases.Case:
        seed = 1000 * self.angles.index(angle) + self.true_alphas.index(alpha)
        return cases.Case(self.model, self.size, float(alpha), float(angle),
                          noise=self.noise, seed=seed,
                          supersample=2 if self.noise > 0 else 1)


class Targets:
    """Images of the grid, rendered once and shared by every method."""

    def __init__(self, grid: Grid):
        self.grid = grid
        self._images = {}
        self._scenes = {}
        self._geometry = {}

    def image(self, alpha, angle):
        """`(linear image, excluded pixels)` of the grid point."""
        key = (alpha, angle)
        if key not in self._images:
            self._images[key] = cases.target(self.grid.case(alpha, angle))
        return self._images[key]

    def scene(self, angle):
        if angle not in self._scenes:
            self._scenes[angle] = cases.scene(self.grid.case(self.grid.true_alphas[0],
                                                             angle))
        return self._scenes[angle]

    def peer_geometry(self, angle):
        if angle not in self._geometry:
            case = self.grid.case(self.grid.true_alphas[0], angle)
            self._geometry[angle] = peer.geometry(
                case.size, case.size, case.sphere, case.light, case.model)
        return self._geometry[angle]


def _runs(grid: Grid, own_start: bool, init_grid: bool):
    """`(angle, true α, initial α or None)` of every run of one method."""
    for angle in grid.angles if init_grid else ():
        for alpha in grid.true_alphas:
            for alpha0 in grid.init_alphas:
                yield angle, alpha, alpha0
    if own_start:
        for angle in grid.angles:
            for alpha in grid.true_alphas:
                yield angle, alpha, None


def map_method(name: str, grid: Grid, targets: Targets | None = None,
               own_start: bool = True, init_grid: bool = True) -> list[dict]:
    """The stability rows of one method over the grid.

    A fit that raises (rather than returning a result) is a reported failure; the
    exception's type and message are kept in the row's `error`.
    """
    method = method_named(name)
    targets = Targets(grid) if targets is None else targets
    fit_one = _peer_fit(method, targets) if method.is_peer else _fitshade_fit(
        method, targets)
    rows = []
    for angle, alpha, alpha0 in _runs(grid, own_start, init_grid):
        error = ""
        try:
            alpha_fit, converged, steps = fit_one(angle, alpha, alpha0)
        except Exception as exception:  # a crash is a failure, loudly reported
            alpha_fit, converged, steps = float("nan"), False, -1
            error = error_text(exception)
        err = cases.alpha_error(alpha_fit, alpha)
        rows.append(dict(
            method=name, model=grid.model, size=grid.size, noise=grid.noise,
            angle=angle,
            alpha_true=alpha, alpha_init=OWN_START if alpha0 is None else alpha0,
            alpha_fit=alpha_fit, alpha_err=err, converged=converged,
            outcome=cases.outcome(converged, err), steps=steps, error=error,
        ))
    return rows


def error_text(exception: BaseException) -> str:
    """The exception's type and the most telling line of its message."""
    lines = [line.strip() for line in str(exception).splitlines() if line.strip()]
    # Equinox's runtime errors start with a stack banner; the cause comes later.
    telling = next((line for line in lines if "non-finite" in line or
                    line.startswith(("A ", "An "))), lines[-1] if lines else "")
    return f"{type(exception).__name__}: {telling}"[:200]


def _fitshade_fit(method, targets: Targets):
    import jax
    import jax.numpy as jnp

    import fitshade as fs

    solver = method.solver()
    model = cases.model(targets.grid.model)

    def fit_one(angle, alpha, alpha0):
        # Always an exclusion mask (for noiseless images, none excluded): the
        # sweep's calls pass one too, so the own-start runs share its compilation.
        image, exclude = targets.image(alpha, angle)
        image, exclude = jnp.asarray(image, jnp.float32), jnp.asarray(exclude)
        init = None if alpha0 is None else fs.Material(alpha0)
        result = fs.fit(image, targets.scene(angle), model, solver=solver,
                        init=init, exclude=exclude, separable=method.separable)
        result = jax.block_until_ready(result)
        return float(result.material.alpha), bool(result.converged), int(result.steps)

    return fit_one


def _peer_fit(method, targets: Targets):
    def fit_one(angle, alpha, alpha0):
        image, exclude = targets.image(alpha, angle)
        result = peer.fit(image, targets.peer_geometry(angle),
                          method=method.scipy_method, init_alpha=alpha0,
                          exclude=exclude)
        return result.alpha, result.converged, result.steps

    return fit_one


def counts(rows, name, noise=None) -> dict:
    """Outcome counts of one method, over the whole map (or one noise level's)."""
    mine = [r for r in rows if r["method"] == name
            and (noise is None or r["noise"] == noise)]
    return {o: sum(r["outcome"] == o for r in mine) for o in OUTCOMES}

