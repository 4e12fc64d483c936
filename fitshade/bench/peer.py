"""The peer a user would otherwise write: `scipy.optimize.least_squares` in NumPy.

Independent of fitshade's internals: its own pixel mask, normals, residual and
analytic Jacobian. It fits `log α` and the nine colours (ambient, diffuse and
specular RGB) jointly, with SciPy's default tolerances. Like fitshade, the geometry
(normals and lobe cosines) is computed once per scene, outside the timed call.
"""

import dataclasses
import math

import numpy as np

_START_GRID = np.geomspace(0.5, 8000.0, 11)  # starting exponents when none is given


@dataclasses.dataclass(frozen=True)
class Geometry:
    """The interior pixels of an orthographic sphere under a directional light."""

    index: np.ndarray  # (P,) flat pixel indices
    cos_light: np.ndarray  # (P,) max(N·L, 0)
    log_cosine: np.ndarray  # (P,) log of the lobe cosine; -inf where the lobe is 0


def geometry(width, height, sphere, light, model: str) -> Geometry:
    """Pixels whose four corners lie inside the silhouette, and their shading terms."""
    cx, cy, r = sphere
    x = np.arange(width) + 0.5
    y = np.arange(height) + 0.5
    xx, yy = np.meshgrid(x, y)
    # A pixel is interior when its farthest corner is inside the circle.
    far = np.hypot(np.abs(xx - cx) + 0.5, np.abs(yy - cy) + 0.5)
    index = np.flatnonzero(far.ravel() < r)
    u = (xx.ravel()[index] - cx) / r
    v = (cy - yy.ravel()[index]) / r
    normal = np.stack([u, v, np.sqrt(np.maximum(1 - u * u - v * v, 0))], axis=1)
    light = np.asarray(light, float) / np.linalg.norm(light)
    view = np.array([0.0, 0.0, 1.0])
    n_l = normal @ light
    if model == "phong":
        cosine = 2 * n_l * normal[:, 2] - light[2]  # R·V with R = 2(N·L)N − L
    elif model == "blinn":
        half = (light + view) / np.linalg.norm(light + view)
        cosine = normal @ half
    else:
        raise ValueError(f"unknown model {model!r}")
    lit = (n_l > 0) & (cosine > 0)
    with np.errstate(divide="ignore"):
        log_cosine = np.where(lit, np.log(np.where(lit, cosine, 1.0)), -np.inf)
    return Geometry(index, np.maximum(n_l, 0), log_cosine)


@dataclasses.dataclass(frozen=True)
class PeerResult:
    alpha: float
    specular: np.ndarray
    diffuse: np.ndarray
    ambient: np.ndarray
    converged: bool  # SciPy's own word: status > 0
    steps: int  # function evaluations
    status: int


def _lobe(alpha, log_cosine):
    with np.errstate(over="ignore", invalid="ignore"):
        spec = np.exp(alpha * log_cosine)
    return np.where(np.isfinite(log_cosine), spec, 0.0)


def _linear_colours(target, cos_light, spec):
    """Per channel least squares of `a + d·cos + s·spec` (the three bases)."""
    bases = np.stack([np.ones_like(cos_light), cos_light, spec], axis=1)
    coef, *_ = np.linalg.lstsq(bases, target, rcond=None)  # (3 bases, 3 channels)
    rss = np.sum((bases @ coef - target) ** 2)
    return coef, rss


@dataclasses.dataclass(frozen=True)
class Problem:
    """The pixels that enter a fit: targets (P, 3) and their shading terms."""

    target: np.ndarray
    cos_light: np.ndarray
    log_cosine: np.ndarray

    @classmethod
    def gather(cls, image, geom: Geometry, exclude=None) -> "Problem":
        target = np.asarray(image, float).reshape(-1, 3)[geom.index]
        keep = np.all(np.isfinite(target), axis=1)
        if exclude is not None:
            keep &= ~np.asarray(exclude, bool).ravel()[geom.index]
        return cls(target[keep], geom.cos_light[keep], geom.log_cosine[keep])


def _unpack(x):
    """`(α, colours (3 blocks: ambient, diffuse, specular) × 3 channels)`."""
    return math.exp(min(x[0], 700.0)), x[1:].reshape(3, 3)


def residual(x, problem: Problem) -> np.ndarray:
    """Model minus target, (3P,), pixel-major; `x = (log α, 9 colours)`."""
    alpha, coef = _unpack(x)
    spec = _lobe(alpha, problem.log_cosine)
    pred = (coef[0] + np.outer(problem.cos_light, coef[1])
            + np.outer(spec, coef[2]))
    return (pred - problem.target).ravel()


def jacobian(x, problem: Problem) -> np.ndarray:
    """The analytic Jacobian of `residual`, (3P, 10)."""
    alpha, coef = _unpack(x)
    spec = _lobe(alpha, problem.log_cosine)
    safe_log = np.where(np.isfinite(problem.log_cosine), problem.log_cosine, 0.0)
    d_log_alpha = spec * safe_log * alpha  # d spec / d log α
    pixels = spec.shape[0]
    jac = np.zeros((pixels, 3, 10))
    for c in range(3):
        jac[:, c, 0] = coef[2, c] * d_log_alpha
        jac[:, c, 1 + c] = 1.0
        jac[:, c, 4 + c] = problem.cos_light
        jac[:, c, 7 + c] = spec
    return jac.reshape(3 * pixels, 10)


def start(problem: Problem, init_alpha=None) -> np.ndarray:
    """`(log α0, colours)`: α0 given or the best of a coarse grid, the colours by
    linear least squares at α0."""
    def colours(alpha):
        return _linear_colours(problem.target, problem.cos_light,
                               _lobe(alpha, problem.log_cosine))

    if init_alpha is None:
        candidates = [colours(a) for a in _START_GRID]
        best = int(np.argmin([rss for _, rss in candidates]))
        alpha0, coef0 = _START_GRID[best], candidates[best][0]
    else:
        alpha0 = float(init_alpha)
        coef0, _ = colours(alpha0)
    return np.concatenate([[math.log(alpha0)], coef0.ravel()])


def fit(
    image, geom: Geometry, *, method="lm", init_alpha=None, exclude=None
) -> PeerResult:
    """Fit `(log α, ambient, diffuse, specular)` to a linear image with SciPy's
    `least_squares` (default tolerances), from `start`."""
    from scipy.optimize import least_squares

    problem = Problem.gather(image, geom, exclude)
    x0 = start(problem, init_alpha)
    with np.errstate(over="ignore", invalid="ignore"):
        solution = least_squares(residual, x0, jac=jacobian, method=method,
                                 args=(problem,))
    alpha, coef = _unpack(solution.x)
    return PeerResult(
        alpha=alpha,
        specular=coef[2].copy(),
        diffuse=coef[1].copy(),
        ambient=coef[0].copy(),
        converged=bool(solution.status > 0 and np.all(np.isfinite(solution.x))),
        steps=int(solution.nfev),
        status=int(solution.status),
    )
