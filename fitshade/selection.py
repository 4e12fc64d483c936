"""Choosing the specular model and the free parameters an image supports.

`select` scores every candidate, Phong and Blinn × {grey, RGB} specular × {ambient
free, ambient zero} by default, with an information criterion, picks the lowest and
says how strong the evidence for the model is. Only the winner is then fitted with
`fit`, so selecting costs about one fit.

How the candidates are scored without one compiled fit each: with the light and the
camera fixed, `alpha` is the only nonlinear parameter. For each `alpha` the colours
follow from a ≤ 9-variable non-negative least-squares solve on sums over the pixels
(variable projection), so each candidate's residual sum of squares is a function of
`log alpha` alone. It is minimised by a grid over the exponents `fit` accepts
followed by a golden-section search in the two grid cells around the best point,
in float64 NumPy on the geometry and lobes that the scene and the models compute
once (one small compilation per image shape; cached per scene).
No candidate needs a compilation of its own; float64 sums also keep the criterion's
differences exact to far below the evidence threshold, which float32 residual sums
over ~10⁴ values would not.
"""

import dataclasses
import math
from collections.abc import Sequence
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .fitting import FitResult, Free, fit
from .models import AbstractSpecular, Blinn, Phong
from .rendering import Material
from .scene import Directional, Orthographic, Scene

Criterion = Literal["bic", "aicc"]

_ALPHA_RANGE = (0.5, 8000.0)  # the exponents searched, as `fit`'s starting grid
_GRID = 25  # grid points over that range, 1.5x apart
_GOLDEN_STEPS = 16  # shrink the best two grid cells (0.8 in log alpha) to 4e-4
_CURVATURE_STEP = 1e-2  # in log alpha, for the profile's second derivative
_INVERSE_GOLDEN = (math.sqrt(5) - 1) / 2
_BLOCKS = ("ambient", "diffuse", "specular")  # the order of the colour bases


def freedoms(diffuse: str = "rgb", light: bool = False) -> tuple[Free, ...]:
    """The default candidate freedoms: {grey, RGB} specular × {ambient RGB, zero}.

    Ordered from the fewest parameters; `diffuse` is `"rgb"`, `"grey"` or `"fixed"`
    (then `select` takes the diffuse colour from its `init`); `light=True` lets
    every candidate fit the light direction too.
    """
    return tuple(
        Free(specular=specular, diffuse=diffuse, ambient=ambient, light=light)
        for specular in ("grey", "rgb")
        for ambient in ("zero", "rgb")
    )


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One scored candidate: a model and a `Free`.

    - `k`: parameters counted by the criterion: `alpha`, the free colours and the
      noise variance.
    - `rss`, `rms`: residual sum of squares and root-mean-square residual over the
      `3 * pixels` values used (linear radiance units).
    - `score`: the criterion's value (lower is better).
    - `alpha`, `alpha_stderr`: the best exponent and its standard error, from the
      curvature of the residual sum of squares in `log alpha` (the colours profiled
      out, so this is the marginal error of `fit`'s Gauss-Newton covariance).
    - `material`: the best colours at `alpha`.
    - `light`: the unit light direction the candidate was scored with: the scene's,
      or for a `Free(light=True)` the one `fit` finds for this model.
    - `identifiable`: the image determines `alpha` for this candidate, by `fit`'s
      tests (the lobe reaches 0.25 on a used pixel, its signal is above 5σ and above
      1e-3 of the image's level, and `alpha_stderr < 0.1 * alpha`).
    - `converged`: the best exponent lies inside the searched range
      (0.5 to 8000) rather than at its edge.
    """

    model: AbstractSpecular
    free: Free
    k: int
    rss: float
    rms: float
    score: float
    alpha: float
    alpha_stderr: float
    material: Material
    light: tuple[float, float, float]
    identifiable: bool
    converged: bool

    @property
    def name(self) -> str:
        """`"phong"`, `"blinn"` (the model's name)."""
        return self.model.name

    def describe(self) -> str:
        f = self.free
        return (f"{self.name} specular={f.specular} diffuse={f.diffuse} "
                f"ambient={f.ambient}")


@dataclasses.dataclass(frozen=True)
class Selection:
    """The outcome of `select`.

    - `best`: the chosen `Candidate`; `fit` is its `FitResult` (from `fit`, started
      at the candidate's exponent), or `None` when `select` was asked not to refit.
    - `candidates`: every candidate scored, in the order tried.
    - `criterion`: `"bic"` or `"aicc"`; `evidence`: the score difference taken as
      decisive.
    - `margins`: for each choice that had alternatives (`"model"`, `"specular"`,
      `"diffuse"`, `"ambient"`), how much worse the best candidate with a different
      value scores than `best` (≥ 0; `inf` when every alternative failed).
    - `distinguishable`: whether the image decides the model: `best`'s `alpha` is
      identifiable and every other model scores at least `evidence` worse. When it
      is `False`, `best.name` is only the slightly better fit, not a finding.
    - `reason`: one line saying why.
    - `pixels`: how many pixels entered the scores (3 values each).
    """

    best: Candidate
    fit: FitResult | None
    candidates: tuple[Candidate, ...]
    criterion: str
    evidence: float
    margins: dict[str, float]
    distinguishable: bool
    reason: str
    pixels: int


# ------------------------------------------------------------------------- geometry


def _key(tree):
    """A hashable key for a pytree of small arrays (a scene, a tuple of models)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple(tuple(np.asarray(leaf).ravel().tolist()) for leaf in leaves)


@eqx.filter_jit
def _samples(scene: Scene, models: tuple, supersample: int):
    """Per pixel of the image: whether its centre and corners are inside the
    silhouette, `(H·W,)`; per sub-sample, `N·L` and `N·V` and each model's
    `1 − cosine`, `(K², H·W)`. One compilation per image shape, `K` and models."""
    x, y = scene.sample_points(1)
    inside = scene.surface(x, y).inside
    for dx in (-0.5, 0.5):
        for dy in (-0.5, 0.5):
            inside = inside & scene.surface(x + dx, y + dy).inside
    k = supersample
    surface = scene.pixel_surface(k)
    shape = (scene.height, k, scene.width, k, 3)

    def per_sample(a):
        a = jnp.broadcast_to(a, surface.normal.shape).reshape(shape)
        return a.transpose(1, 3, 0, 2, 4).reshape(k * k, -1, 3)

    normal, light, view = (per_sample(a) for a in
                           (surface.normal, surface.light, surface.view))
    n_l = jnp.sum(normal * light, axis=-1)
    n_v = jnp.sum(normal * view, axis=-1)
    gaps = tuple(model.gap(normal, light, view) for model in models)
    return inside.reshape(-1), n_l, n_v, gaps


class _Geometry:
    """The interior pixels of a scene and what the models need there, in float64.

    `index`: flat indices of the pixels whose centre and corners are inside the
    silhouette (the pixels `fit` uses); `cos_light`: `max(N·L, 0)` averaged over
    each pixel's `K×K` sub-samples, `(P,)`; `log_cosine[i]`: the log of model `i`'s
    lobe cosine per sub-sample, `(K², P)`, `-inf` where the lobe is 0 (unlit, or
    the cosine ≤ 0).
    """

    def __init__(self, scene: Scene, models: tuple, supersample: int):
        inside, n_l, n_v, gaps = _samples(scene, models, supersample)
        self.index = np.flatnonzero(np.asarray(inside))
        n_l = np.asarray(n_l, np.float64)[:, self.index]
        lit = (n_l > 0) & (np.asarray(n_v)[:, self.index] > 0)
        self.cos_light = np.mean(np.maximum(n_l, 0), axis=0)
        self.log_cosine = []
        for gap in gaps:
            gap = np.asarray(gap, np.float64)[:, self.index]
            positive = lit & (gap < 1)
            with np.errstate(divide="ignore"):
                log_cosine = np.log1p(-np.minimum(gap, 1))
            self.log_cosine.append(np.where(positive, log_cosine, -np.inf))


_GEOMETRY_CACHE: dict = {}


def _geometry(scene: Scene, models: tuple, supersample: int) -> _Geometry:
    key = _key(scene), _key(models), supersample
    if key not in _GEOMETRY_CACHE:
        if len(_GEOMETRY_CACHE) >= 16:
            _GEOMETRY_CACHE.pop(next(iter(_GEOMETRY_CACHE)))
        _GEOMETRY_CACHE[key] = _Geometry(scene, models, supersample)
    return _GEOMETRY_CACHE[key]


# --------------------------------------------------------------- the profile of alpha


_NEGLIGIBLE = -60.0  # exp(-60) ≈ 1e-26: a lobe below it adds nothing to the sums


class _Profile:
    """The residual sum of squares of one model, as a function of `log alpha`, with
    the colours of each freedom profiled out (non-negative least squares).

    Everything is sums over the used pixels: `gram[b, b']` of the bases
    `(1, max(N·L, 0), spec)` and `cross[b, c]` of basis `b` with channel `c`, in
    float64. Only the lobe is evaluated per exponent, in float32 (it moves a score by
    ~1e-4, against differences of 10 that matter), and only on the pixels where
    it is not negligible: they are sorted by their largest log cosine, so that for
    each exponent they are a prefix.
    """

    def __init__(self, log_cosine, cos_light, target):
        plain = np.stack([np.ones_like(cos_light), cos_light])  # (2, P)
        self.plain_gram = plain @ plain.T
        self.plain_cross = plain @ target  # (2, 3)
        self.yy = np.sum(target**2)
        top = np.max(log_cosine, axis=0, initial=-np.inf)  # (P,)
        order = np.argsort(-top, kind="stable")
        self.depth = -top[order]  # ascending
        self.log_cosine = log_cosine[:, order].astype(np.float32)  # (S, P)
        self.plain = plain[:, order]
        self.target = target[order]

    def sums(self, log_alpha: np.ndarray):
        """`(gram (G, 3, 3), cross (G, 3, 3), spec peak (G,))` for `G` exponents."""
        g = log_alpha.size
        gram = np.zeros((g, 3, 3))
        gram[:, :2, :2] = self.plain_gram
        cross = np.zeros((g, 3, 3))
        cross[:, :2] = self.plain_cross
        peak = np.zeros(g)
        for i, alpha in enumerate(np.exp(log_alpha)):
            m = np.searchsorted(self.depth, -_NEGLIGIBLE / alpha, side="right")
            if m == 0:
                continue
            lobe = np.exp(np.float32(alpha) * self.log_cosine[:, :m])
            spec = np.add.reduce(lobe, axis=0).astype(np.float64) / lobe.shape[0]
            side = self.plain[:, :m] @ spec
            gram[i, :2, 2] = side
            gram[i, 2, :2] = side
            gram[i, 2, 2] = spec @ spec
            cross[i, 2] = spec @ self.target[:m]
            peak[i] = np.max(spec)
        return gram, cross, peak


def _nnls(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`argmin_{z ≥ 0} zᵀ a z − 2 bᵀ z` for a symmetric positive (semi)definite `a`
    (Lawson-Hanson active set on the normal equations)."""
    k = b.size
    scale = 1 / np.sqrt(np.maximum(np.diag(a), 1e-300))
    a = a * scale[:, None] * scale[None, :] + 1e-12 * np.eye(k)
    b = b * scale
    try:
        z = np.linalg.solve(a, b)
    except np.linalg.LinAlgError:
        z = -np.ones(k)
    if np.all(z >= 0):
        return z * scale  # the unconstrained solution is feasible: the common case
    passive = np.zeros(k, dtype=bool)
    z = np.zeros(k)
    tolerance = 1e-12 * max(np.max(np.abs(b)), 1e-300)
    for _ in range(3 * k):
        gradient = b - a @ z
        free = ~passive & (gradient > tolerance)
        if not free.any():
            break
        passive[np.argmax(np.where(free, gradient, -np.inf))] = True
        for _ in range(3 * k):
            trial = np.zeros(k)
            trial[passive] = np.linalg.solve(a[np.ix_(passive, passive)], b[passive])
            if np.all(trial[passive] > 0):
                z = trial
                break
            shrinking = passive & (trial <= 0)
            gap = z[shrinking] - trial[shrinking]  # >= 0
            step = np.min(np.where(gap > 0, z[shrinking] / np.where(gap > 0, gap, 1),
                                   0))
            z = z + step * (trial - z)
            passive &= z > 0
    return z * scale


def _nnls_batch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`_nnls` for a batch `(G, k, k)`, `(G, k)`: one batched solve, and the
    active-set method only where that solution has a negative component."""
    scale = 1 / np.sqrt(np.maximum(np.einsum("gii->gi", a), 1e-300))
    scaled = a * scale[:, :, None] * scale[:, None, :] + 1e-12 * np.eye(b.shape[1])
    z = np.linalg.solve(scaled, (b * scale)[..., None])[..., 0] * scale
    for i in np.flatnonzero(np.any(z < 0, axis=1) | ~np.all(np.isfinite(z), axis=1)):
        z[i] = _nnls(a[i], b[i])
    return z


class _Freedom:
    """The colour map of one `Free`: the nine colours are `tie @ z + fixed`."""

    def __init__(self, free: Free, init_colours: np.ndarray):
        tie, fixed = free.colour_map()
        self.tie = tie
        self.fixed = fixed * init_colours

    def solve(self, gram, cross):
        """The best non-negative colours and the RSS term for a batch of sums:
        `(colours (G, 9), Σ 2 xᵀr − xᵀ A x)`, so that RSS = yy − that."""
        g = gram.shape[0]
        # Colour 3 b + c is basis b in channel c.
        normal = np.einsum("gab,cd->gacbd", gram, np.eye(3)).reshape(g, 9, 9)
        rhs = cross.reshape(g, 9)
        k = self.tie.shape[1]
        colours = np.broadcast_to(self.fixed, (g, 9)).copy()
        if k:
            a = np.einsum("ik,gij,jl->gkl", self.tie, normal, self.tie)
            b = np.einsum("ik,gi->gk", self.tie, rhs - normal @ self.fixed)
            colours += np.stack([self.tie @ z for z in _nnls_batch(a, b)])
        explained = 2 * np.sum(colours * rhs, 1) - np.einsum(
            "gi,gij,gj->g", colours, normal, colours
        )
        return colours, explained


def _golden(function, lo, hi, steps):
    """Minimise `function` (vector of points -> vector of values) on each
    `[lo_i, hi_i]` at once; returns the best point seen and its value."""
    c = hi - _INVERSE_GOLDEN * (hi - lo)
    d = lo + _INVERSE_GOLDEN * (hi - lo)
    fc, fd = function(c), function(d)
    for _ in range(steps):
        left = fc < fd  # the minimum lies in [lo, d]
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        new = np.where(left, hi - _INVERSE_GOLDEN * (hi - lo),
                       lo + _INVERSE_GOLDEN * (hi - lo))
        f_new = function(new)
        c, fc, d, fd = (
            np.where(left, new, d), np.where(left, f_new, fd),
            np.where(left, c, new), np.where(left, fc, f_new),
        )
    return np.where(fc <= fd, c, d), np.minimum(fc, fd)


# ------------------------------------------------------------------------ scoring


def _criterion(criterion: str, rss, n: int, k: int) -> float:
    fit_term = n * math.log(max(rss, 1e-300) / n)
    if criterion == "bic":
        return fit_term + k * math.log(n)
    return fit_term + 2 * k + 2 * k * (k + 1) / max(n - k - 1, 1)


def _score_model(profile: _Profile, model, frees, init_colours, n, criterion, level,
                 light):
    grid = np.linspace(*np.log(_ALPHA_RANGE), _GRID)
    gram, cross, _ = profile.sums(grid)
    solvers = [_Freedom(free, init_colours) for free in frees]
    grid_rss = np.stack([profile.yy - s.solve(gram, cross)[1] for s in solvers])
    best = np.argmin(grid_rss, axis=1)  # (F,)
    lo = grid[np.maximum(best - 1, 0)]
    hi = grid[np.minimum(best + 1, _GRID - 1)]

    def rss_at(log_alpha):
        # One exponent per freedom: each freedom's sums at its own point.
        gram, cross, _ = profile.sums(log_alpha)
        return np.array([
            profile.yy - s.solve(gram[i:i + 1], cross[i:i + 1])[1][0]
            for i, s in enumerate(solvers)
        ])

    log_alpha, rss = _golden(rss_at, lo, hi, _GOLDEN_STEPS)
    at_grid = grid_rss[np.arange(len(frees)), best]
    log_alpha = np.where(at_grid < rss, grid[best], log_alpha)
    rss = np.minimum(rss, at_grid)
    h = _CURVATURE_STEP
    curvature = (rss_at(log_alpha + h) - 2 * rss + rss_at(log_alpha - h)) / h**2
    gram, cross, peak = profile.sums(log_alpha)
    candidates = []
    for i, (free, solver) in enumerate(zip(frees, solvers)):
        colours = solver.solve(gram[i:i + 1], cross[i:i + 1])[0][0]
        k = free.count() + 1
        sigma2 = rss[i] / max(n - k, 1)
        alpha = float(np.exp(log_alpha[i]))
        if curvature[i] > 0:
            alpha_se = alpha * math.sqrt(2 * sigma2 / curvature[i])
        else:
            alpha_se = math.inf
        signal = float(np.max(colours[6:9]) * peak[i])
        identifiable = bool(
            peak[i] >= 0.25
            and signal > 5 * math.sqrt(sigma2)
            and signal > 1e-3 * level
            and alpha_se < 0.1 * alpha
        )
        converged = bool(0 < best[i] < _GRID - 1 and np.isfinite(rss[i]))
        material = Material(alpha, colours[6:9], colours[3:6], colours[0:3])
        candidates.append(Candidate(
            model=model, free=free, k=k, rss=float(rss[i]),
            rms=math.sqrt(max(rss[i], 0) / n),
            score=_criterion(criterion, float(rss[i]), n, k), alpha=alpha,
            alpha_stderr=alpha_se, material=material, light=light,
            identifiable=identifiable, converged=converged,
        ))
    return candidates


def _unit(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64)
    return vector / np.linalg.norm(vector)


def _with_light(scene: Scene, light) -> Scene:
    return eqx.tree_at(lambda s: s.light, scene,
                       Directional(tuple(float(v) for v in _unit(light))))


def _attribute(candidate: Candidate, name: str) -> str:
    return candidate.name if name == "model" else getattr(candidate.free, name)


def _margins(best: Candidate, candidates) -> dict:
    margins = {}
    for name in ("model", "specular", "diffuse", "ambient"):
        values = {_attribute(c, name) for c in candidates}
        if len(values) < 2:
            continue
        others = [c.score for c in candidates
                  if _attribute(c, name) != _attribute(best, name)
                  and math.isfinite(c.score)]
        margins[name] = min(others) - best.score if others else math.inf
    return margins


def _verdict(best, candidates, margins, criterion, evidence):
    label = {"bic": "BIC", "aicc": "AICc"}[criterion]
    names = list(dict.fromkeys(c.name for c in candidates))
    if len(names) < 2:
        return True, f"only {best.name} was offered"
    if not best.identifiable:
        return False, (f"the image does not determine alpha (no clear highlight): "
                       f"{' and '.join(names)} cannot be told apart")
    margin = margins["model"]
    others = " or ".join(n for n in names if n != best.name)
    if margin < evidence:
        return False, (f"the best {best.name} and {others} candidates differ by "
                       f"{label} {margin:.1f} < {evidence:g}: the image cannot "
                       f"tell the models apart")
    return True, (f"{best.name} over {others} by {label} {margin:.1f} "
                  f">= {evidence:g}")


def select(
    image,
    scene: Scene,
    *,
    models: Sequence[AbstractSpecular] = (Phong(), Blinn()),
    free: Free | Sequence[Free] | None = None,
    init: Material | None = None,
    exclude=None,
    solver=None,
    criterion: Criterion = "bic",
    evidence: float = 10.0,
    supersample: int = 1,
    max_steps: int = 256,
    refit: bool = True,
) -> Selection:
    """Choose the specular model and the free colours that `image` supports.

    Every model in `models` is scored with every freedom in `free`; the lowest
    criterion wins, and only the winner is fitted with `fit`.

    **The criterion.** The noise is taken as independent Gaussian with an unknown
    variance, profiled out: `−2 log L = n log(RSS/n) + const` over the `n = 3·pixels`
    values used. `"bic"` (default) adds `k log n`: it approximates `−2 log` of each
    candidate's marginal likelihood, so differences read on the Kass-Raftery scale of
    `2 log` Bayes factors (> 10 "very strong"), and it is consistent: with
    thousands of pixels it picks the true model, not a larger one, as the data grow.
    That is the parsimony asked for (grey before RGB, ambient zero before free
    unless the image needs them); AIC's `2k` would let a spurious channel in far
    more often (P(χ²₂ > 4) ≈ 14 % against BIC's P(χ²₂ > 2 log n ≈ 20) < 10⁻⁴).
    `"aicc"` is offered for prediction rather than identification. `k` counts
    `alpha`, the free colours and the variance. Both assume pixel-independent noise of
    one variance; correlated noise (demosaicing, JPEG) overstates the evidence.

    **Arguments:**

    - `image`, `scene`, `exclude`, `solver`, `supersample`, `max_steps`: as for `fit`.
      The light is the scene's; for candidates with `Free(light=True)` it is first
      fitted by `fit` once per model (every colour free), and those candidates are
      scored at that light (their `k` counts its two parameters).
    - `models`: the candidate models.
    - `free`: `None` for `freedoms()` ({grey, RGB} specular × {ambient RGB, zero},
      diffuse RGB); one `Free` to choose only the model; or a sequence of them (for
      instance `freedoms("fixed")` to hold the diffuse colour at `init`'s).
    - `init`: the values of colours held `"fixed"`.
    - `criterion`: `"bic"` or `"aicc"`.
    - `evidence`: the criterion difference between the best candidates of two models
      below which they count as indistinguishable (10: "very strong" on the
      Kass-Raftery scale).
    - `refit`: fit the winner with `fit` (default), for its `FitResult`.

    **Returns:**

    A `Selection`. If the models cannot be told apart (no highlight that fixes
    `alpha`, or a difference below `evidence`), `distinguishable` is `False` and
    `reason` says which.
    """
    if criterion not in ("bic", "aicc"):
        raise ValueError(f"criterion must be 'bic' or 'aicc', got {criterion!r}")
    frees = freedoms() if free is None else (
        (free,) if isinstance(free, Free) else tuple(free))
    models = tuple(models)
    if not frees or not models:
        raise ValueError("select needs at least one model and one Free")
    if not isinstance(scene.light, Directional) or not isinstance(
        scene.camera, Orthographic
    ):
        raise ValueError("select supports a directional light and the orthographic "
                         "camera, as fit does")
    needs_init = any(getattr(f, block) == "fixed" for f in frees for block in _BLOCKS)
    if needs_init and init is None:
        raise ValueError("a Free with a 'fixed' colour needs init= for its value")
    original = image
    image = np.asarray(image, dtype=np.float64)
    expected = (scene.height, scene.width, 3)
    if image.shape != expected:
        raise ValueError(f"image shape {image.shape} does not match the scene: "
                         f"expected {expected}")
    # The interior pixels depend on the sphere only, not on the light.
    index = _geometry(scene, models, supersample).index
    target = image.reshape(-1, 3)[index]
    used = np.all(np.isfinite(target), axis=1)
    if exclude is not None:
        used &= ~np.asarray(exclude, dtype=bool).reshape(-1)[index]
    pixels = int(np.sum(used))
    n = 3 * pixels
    if n <= max(f.count() for f in frees) + 2:
        raise ValueError(f"too few usable pixels on the sphere ({pixels})")
    target = target[used]
    init_colours = np.zeros(9) if init is None else np.concatenate(
        [np.broadcast_to(np.asarray(getattr(init, b), np.float64), (3,))
         for b in _BLOCKS])
    level = float(np.max(np.abs(target)))
    fit_options = dict(solver=solver, exclude=exclude, max_steps=max_steps,
                       supersample=supersample)
    scored = {}
    for i, model in enumerate(models):
        for light_free in (False, True):
            group = [(j, f) for j, f in enumerate(frees) if f.light == light_free]
            if not group:
                continue
            lit = scene
            if light_free:
                # The light as `fit` finds it with this model and every colour free
                # (or held as asked), shared by this model's free-light candidates.
                free_all = Free(specular="rgb", diffuse=group[0][1].diffuse,
                                ambient="rgb", light=True)
                light_fit = fit(original, scene, model, free=free_all, init=init,
                                **fit_options)
                lit = _with_light(scene, light_fit.light)
            geometry = _geometry(lit, models, supersample)
            profile = _Profile(geometry.log_cosine[i][:, used],
                               geometry.cos_light[used], target)
            light = tuple(float(v) for v in _unit(lit.light.vector))
            scores = _score_model(profile, model, [f for _, f in group],
                                  init_colours, n, criterion, level, light)
            for (j, _), candidate in zip(group, scores):
                scored[i, j] = candidate
    candidates = [scored[key] for key in sorted(scored)]
    finite = [c for c in candidates if math.isfinite(c.score)] or candidates
    best = min(finite, key=lambda c: c.score)
    margins = _margins(best, candidates)
    distinguishable, reason = _verdict(best, candidates, margins, criterion,
                                       evidence)
    result = None
    if refit:
        m = best.material
        start = Material(m.alpha, m.specular, m.diffuse, m.ambient)
        lit = _with_light(scene, best.light) if best.free.light else scene
        result = fit(original, lit, best.model, free=best.free, init=start,
                     **fit_options)
    return Selection(best, result, tuple(candidates), criterion, float(evidence),
                     margins, distinguishable, reason, pixels)


# -------------------------------------------------------------------------- JSON


def _number(x):
    x = float(x)
    return x if math.isfinite(x) else None


def to_json(selection: Selection) -> dict:
    """The `selection` field of `fitshade fit --json`: the choice, the evidence, and
    every candidate (plain JSON types; non-finite numbers become `null`)."""

    def describe(c: Candidate) -> dict:
        return dict(model=c.name, specular=c.free.specular, diffuse=c.free.diffuse,
                    ambient=c.free.ambient)

    return dict(
        criterion=selection.criterion,
        choice=describe(selection.best),
        distinguishable=bool(selection.distinguishable),
        reason=selection.reason,
        evidence=selection.evidence,
        margins={k: _number(v) for k, v in selection.margins.items()},
        pixels=selection.pixels,
        candidates=[
            dict(describe(c), k=c.k, rss=_number(c.rss), rms=_number(c.rms),
                 score=_number(c.score), alpha=_number(c.alpha),
                 light=[_number(v) for v in c.light],
                 alpha_stderr=_number(c.alpha_stderr),
                 identifiable=c.identifiable, converged=c.converged,
                 chosen=c is selection.best)
            for c in selection.candidates
        ],
    )
