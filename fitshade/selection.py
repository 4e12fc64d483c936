"""Choosing the specular model and the free parameters an image supports.

`select` fits every candidate, Phong and Blinn × {grey, RGB} specular × {ambient
free, ambient zero} by default, with `fit` itself, scores each with an information
criterion, picks the lowest and says how strong the evidence for the model is.

Every candidate is a `fit`: the same pixels, projection, solver and assessment, so a
candidate's `alpha`, `converged` and `identifiable` are exactly what `fit` with that
model and `Free` returns, and the chosen candidate's `FitResult` is the answer.
Candidates fit with `fit`'s default layout (`layout="sphere"`): all candidates
(Phong or Blinn, any `Free` of one `light` setting, any light) run one compiled
program per image shape, and the GGX and Beckmann ones another.
"""

import dataclasses
import math
import warnings
from collections.abc import Sequence
from typing import Literal

import jax
import numpy as np

from . import _checks
from .fitting import FitResult, Free, fit
from .models import AbstractSpecular, Blinn, Phong, is_microfacet
from .rendering import Material
from .response import PixelResponse, resolve
from .scene import Scene
from .verdict import reason_name

Criterion = Literal["bic", "aicc"]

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
    """One scored candidate: a model, a `Free` and its `fit`.

    - `k`: parameters counted by the criterion: `alpha`, the free colours, the light
      offsets when the light is free, and the noise variance.
    - `rss`, `rms`: residual sum of squares and root-mean-square residual over the
      `3 * pixels` values used (linear radiance units), from the fit.
    - `score`: the criterion's value (lower is better).
    - `alpha`, `alpha_stderr`, `material`, `light`, `identifiable`, `converged`: the
      fit's, as plain values.
    - `fit`: the candidate's `FitResult`.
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
    fit: FitResult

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

    - `best`: the chosen `Candidate`; `fit` is its `FitResult`.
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
    fit: FitResult
    candidates: tuple[Candidate, ...]
    criterion: str
    evidence: float
    margins: dict[str, float]
    distinguishable: bool
    reason: str
    pixels: int


# ------------------------------------------------------------------------ scoring


def _criterion(criterion: str, rss, n: int, k: int) -> float:
    fit_term = n * math.log(max(rss, 1e-300) / n)
    if criterion == "bic":
        return fit_term + k * math.log(n)
    return fit_term + 2 * k + 2 * k * (k + 1) / max(n - k - 1, 1)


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
    supersample: int | str | None = None,
    response: PixelResponse | str | None = None,
    max_steps: int = 256,
    refit: bool | None = None,
    sphere_uncertainty=None,
) -> Selection:
    """Choose the specular model and the free colours that `image` supports.

    Every model in `models` is fitted with every freedom in `free` (by `fit`); the
    lowest criterion wins.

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
    `alpha`, the free colours, the light offsets and the variance. Both assume
    pixel-independent noise of one variance; correlated noise (demosaicing, JPEG)
    overstates the evidence.

    **Arguments:**

    - `image`, `scene`, `init`, `exclude`, `solver`, `supersample`, `response`,
      `max_steps`: as for `fit` (`init` also gives the values of colours held
      `"fixed"`).
    - `models`: the candidate models.
    - `free`: `None` for `freedoms()` ({grey, RGB} specular × {ambient RGB, zero},
      diffuse RGB); one `Free` to choose only the model; or a sequence of them (for
      instance `freedoms("fixed")` to hold the diffuse colour at `init`'s, or
      `freedoms(light=True)` to fit the light with every candidate).
    - `criterion`: `"bic"` or `"aicc"`.
    - `evidence`: the criterion difference between the best candidates of two models
      below which they count as indistinguishable (10: "very strong" on the
      Kass-Raftery scale).
    - `sphere_uncertainty`: as for `fit`, the standard errors of a sphere found
      from the image: the chosen candidate's errors (`Selection.fit`, and its
      entry among the candidates) also hold the part due to it, as `fit`'s
      would. The scores and the flags do not depend on it.
    - `refit`: deprecated, and ignored with a `DeprecationWarning`. Every
      candidate is fitted as `fit` fits by default (every pixel of the sphere a
      row, so that candidates of any light share compiled code), so
      `Selection.fit` is exactly what `fit` with its model and `Free` returns:
      there is nothing to fit again.

    **Returns:**

    A `Selection`. If the models cannot be told apart (no highlight that fixes
    `alpha`, or a difference below `evidence`), `distinguishable` is `False` and
    `reason` says which.
    """
    if criterion not in ("bic", "aicc"):
        raise ValueError(f"criterion must be 'bic' or 'aicc', got {criterion!r}")
    if refit is not None:
        warnings.warn("select's `refit` is deprecated and does nothing: "
                      "`Selection.fit` is always `fit`'s result for the chosen "
                      "model and Free", DeprecationWarning, stacklevel=2)
    frees = freedoms() if free is None else (
        (free,) if isinstance(free, Free) else tuple(free))
    models = tuple(models)
    if not frees or not models:
        raise ValueError("select needs at least one model and one Free")
    needs_init = any(getattr(f, block) == "fixed" for f in frees for block in _BLOCKS)
    if needs_init and init is None:
        raise ValueError("a Free with a 'fixed' colour needs init= for its value")
    image = _checks.image_array(image)
    scene.check_image(image)
    # The response is found once; image and mask go to the device once, for every
    # candidate.
    response = resolve(supersample, response, image, scene, batched=False)
    image, exclude = (x if x is None or isinstance(x, jax.Array) else
                      jax.device_put(np.asarray(x)) for x in (image, exclude))
    options = dict(solver=solver, init=init, exclude=exclude, max_steps=max_steps,
                   separable=True, response=response)
    candidates = []
    for model in models:
        for f in frees:
            result = fit(image, scene, model, free=f, **options)
            candidates.append(_candidate(model, f, result, criterion))
    pixels = int(candidates[0].fit.pixels)
    if 3 * pixels <= max(c.k for c in candidates) + 1:
        raise ValueError(f"too few usable pixels on the sphere ({pixels})")
    finite = [c for c in candidates if math.isfinite(c.score)] or candidates
    best = min(finite, key=lambda c: c.score)
    margins = _margins(best, candidates)
    distinguishable, reason = _verdict(best, candidates, margins, criterion,
                                       evidence)
    if sphere_uncertainty is not None:
        # Only the answer reported carries the sphere's part: one more fit of the
        # chosen candidate (its program is compiled) and the derivative's pass.
        widened = fit(image, scene, best.model, free=best.free,
                      sphere_uncertainty=sphere_uncertainty, **options)
        chosen = dataclasses.replace(
            best, alpha_stderr=float(widened.stderr.alpha), fit=widened)
        candidates = [chosen if c is best else c for c in candidates]
        best = chosen
    return Selection(best, best.fit, tuple(candidates), criterion, float(evidence),
                     margins, distinguishable, reason, pixels)


def _candidate(model, free: Free, result: FitResult, criterion: str) -> Candidate:
    n = 3 * int(result.pixels)
    rms = float(result.rms)
    rss = rms**2 * n
    k = free.count() + 1  # and the noise variance
    m = result.material
    score = _criterion(criterion, rss, n, k) if n > k + 1 else math.inf
    return Candidate(
        model=model, free=free, k=k, rss=rss, rms=rms, score=score,
        alpha=float(m.alpha), alpha_stderr=float(result.stderr.alpha),
        material=m, light=tuple(float(v) for v in np.asarray(result.light)),
        identifiable=bool(result.identifiable), converged=bool(result.converged),
        fit=result,
    )


# -------------------------------------------------------------------------- JSON


def _number(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _lobe_parameter(candidate) -> dict:
    """`alpha` and `alpha_stderr`, or for a microfacet lobe (`alpha = 1/m²`) its
    `roughness` and `roughness_stderr`."""
    alpha, stderr = _number(candidate.alpha), _number(candidate.alpha_stderr)
    if not is_microfacet(candidate.model):
        return dict(alpha=alpha, alpha_stderr=stderr)
    m = None if alpha is None else alpha ** -0.5
    return dict(roughness=m, roughness_stderr=(
        None if m is None or stderr is None else 0.5 * m * stderr / alpha))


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
                 score=_number(c.score), **_lobe_parameter(c),
                 light=[_number(v) for v in c.light],
                 identifiable=c.identifiable, converged=c.converged,
                 reason=reason_name(c.fit.reason),
                 misfit=_number(c.fit.misfit), adequate=bool(c.fit.adequate),
                 chosen=c is selection.best)
            for c in selection.candidates
        ],
    )
