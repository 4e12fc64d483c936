"""The foreign-image panel: fits to spheres fitshade did not shade.

Each case is an image from `data_synth`, the independent renderer, that fitshade's
model at its default pixel sampling does not reproduce: point-sampled and
anti-aliased (K×K samples, a box filter) Phong/Blinn renders, a Cook-Torrance
(Beckmann) highlight fitted with Blinn, highlight-free spheres with other diffuse
terms, and fits given the wrong sphere or the wrong light. Every fit uses the
default solver, `supersample="auto"` and the scene's light and sphere; the image is
16-bit, as a renderer would write it. A case is a function of a seed: the seed moves
the sphere's centre within a pixel and draws the noise.

Each case knows its right answer, and the fit is classed as in the stability map:

- exact models (`point-sampled`, `anti-aliased`): `correct` if converged with α
  within 5 %, `failure` if not converged, `false success` otherwise;
- `beckmann`: the same against the Beckmann-Blinn relation α = 2/m² − 2, within
  15 % (the lobes differ in shape, so no exponent matches exactly);
- `highlight-free`: α is undetermined. `correct` if the fit says it is not
  `identifiable`, `false success` if it claims convergence, `failure` otherwise;
- `wrong sphere`, `wrong light`: the fit should not converge. `correct` if it does
  not (or converges to the true α within 5 %), `false success` otherwise.
"""

import dataclasses
import math
import time

import numpy as np

from . import cases
from .stability import OUTCOMES, error_text

__all__ = ["CASES", "COLUMNS", "QUICK", "ForeignCase", "chart", "counts", "fit_case",
           "markdown_table", "outcome", "render", "run"]

COLUMNS = ("case", "kind", "size", "seed", "truth", "alpha_true", "alpha_fit",
           "alpha_err", "converged", "identifiable", "adequate", "misfit", "noise",
           "supersample", "outcome", "seconds", "error")

KINDS = ("point-sampled", "anti-aliased", "beckmann", "highlight-free",
         "wrong sphere", "wrong light")
LIGHT = (0.3, 0.4, 1.0)
DIFFUSE = (0.3, 0.2, 0.25)
SPECULAR = (0.5, 0.45, 0.4)
AMBIENT = 0.02
BECKMANN_SPECULAR = 0.04  # ks of the microfacet lobe: its peak is π D F G / 4 n_v
BITS = 16
EXACT_TOLERANCE = cases.FALSE_SUCCESS_TOLERANCE
BECKMANN_TOLERANCE = 0.15


@dataclasses.dataclass(frozen=True)
class ForeignCase:
    """One foreign image and what the fit is told about it.

    `specular_model` and `alpha` (Phong/Blinn) or `roughness` (Beckmann's m) shape
    the highlight; `diffuse_model` and `diffuse_roughness` the diffuse term;
    `sampling` is data_synth's `supersample` (1, 2, 3 or `"box"`). The fit is given
    the sphere moved `sphere_shift` pixels in x and the light turned `light_tilt`
    degrees away from the true one.
    """

    name: str
    kind: str
    size: int
    fit_model: str = "phong"  # "phong" or "blinn"
    specular_model: str = "phong"
    alpha: float | None = None
    roughness: float = 0.1
    diffuse_model: str = "lambert"
    diffuse_roughness: float = 0.0
    sampling: int | str = 1
    noise: float = 0.0  # Gaussian σ in linear units, before quantisation
    sphere_shift: float = 0.0
    light_tilt: float = 0.0

    @property
    def alpha_true(self) -> float:
        """The exponent a right fit finds; NaN where the image has no highlight."""
        if self.kind == "highlight-free":
            return math.nan
        if self.specular_model == "beckmann":
            return 2 / self.roughness**2 - 2
        return float(self.alpha)

    @property
    def truth(self) -> str:
        """The right answer, in words."""
        if self.kind == "highlight-free":
            return "not identifiable"
        if self.kind in ("wrong sphere", "wrong light"):
            return f"not converged (α {self.alpha_true:g})"
        tolerance = BECKMANN_TOLERANCE if self.kind == "beckmann" else EXACT_TOLERANCE
        return f"α {self.alpha_true:.4g} ± {100 * tolerance:g} %"


def _point(model, alpha, size):
    return ForeignCase(f"{model} α={alpha:g} point {size}px", "point-sampled", size,
                       fit_model=model, specular_model=model, alpha=alpha)


def _box(model, alpha, size, sampling="box"):
    label = "box" if sampling == "box" else f"{sampling}×{sampling}"
    return ForeignCase(f"{model} α={alpha:g} {label} {size}px", "anti-aliased", size,
                       fit_model=model, specular_model=model, alpha=alpha,
                       sampling=sampling)


def _beckmann(m, size):
    return ForeignCase(f"beckmann m={m:g} as blinn {size}px", "beckmann", size,
                       fit_model="blinn", specular_model="beckmann", roughness=m)


def _plain(diffuse_model, roughness, size):
    return ForeignCase(f"{diffuse_model} {size}px", "highlight-free", size,
                       specular_model="none", diffuse_model=diffuse_model,
                       diffuse_roughness=roughness, noise=0.004)


def _wrong_sphere(size):
    return ForeignCase(f"sphere 2 px off {size}px", "wrong sphere", size,
                       alpha=120.0, sphere_shift=2.0)


def _wrong_light(size):
    return ForeignCase(f"light 10° off {size}px", "wrong light", size,
                       alpha=120.0, light_tilt=10.0)


# Two image sizes only, so that fits of a size share their compilations; the quick
# subset needs two (Phong at 64 px, pixel centres and 4×4 samples).
QUICK = (
    _point("phong", 30.0, 64), _box("phong", 120.0, 64),
    _plain("lambert", 0.0, 64), _plain("oren-nayar", 0.4, 64),
    _wrong_sphere(64), _wrong_light(64),
)
CASES = QUICK + (
    _point("phong", 120.0, 64), _point("blinn", 600.0, 64), _point("phong", 600.0, 128),
    _point("blinn", 40.0, 128), _point("phong", 300.0, 128),
    _box("phong", 200.0, 128), _box("blinn", 60.0, 128, sampling=3),
    _beckmann(0.07, 128), _beckmann(0.1, 128), _beckmann(0.2, 128),
    _plain("fresnel-lambert", 0.0, 64),
    _wrong_sphere(128), _wrong_light(128),
)


def _sphere(case: ForeignCase, seed: int) -> tuple[float, float, float]:
    # The centre anywhere within a pixel: the edge's coverage, which the sampling
    # detection reads, differs with it.
    jitter = np.random.default_rng(seed).uniform(-0.5, 0.5, size=2)
    half = case.size / 2
    return (half + float(jitter[0]), half + float(jitter[1]),
            cases.SPHERE_FRACTION * case.size)


def tilted(light, degrees: float) -> tuple[float, float, float]:
    """`light` turned by `degrees` about the axis perpendicular to it and to y."""
    light = np.asarray(light, float) / np.linalg.norm(light)
    axis = np.cross(light, (0.0, 1.0, 0.0))
    axis /= np.linalg.norm(axis)
    theta = math.radians(degrees)
    turned = light * math.cos(theta) + np.cross(axis, light) * math.sin(theta)
    return tuple(float(v) for v in turned)


def render(case: ForeignCase, seed: int = 0):
    """`(16-bit image as float32 linear values, fitshade scene given to the fit)`."""
    import data_synth as ds
    import fitshade as fs

    sphere = _sphere(case, seed)
    common = dict(sphere=sphere, diffuse=DIFFUSE, ambient=AMBIENT, light=LIGHT,
                  supersample=case.sampling)
    if case.specular_model in ("phong", "blinn") and case.diffuse_model == "lambert":
        linear = ds.render_sphere(case.size, case.size, model=case.specular_model,
                                  alpha=case.alpha, specular=SPECULAR, **common)
    else:
        beckmann = case.specular_model == "beckmann"
        linear = ds.render_foreign(
            case.size, case.size, specular=BECKMANN_SPECULAR if beckmann else SPECULAR,
            diffuse_model=case.diffuse_model, specular_model=case.specular_model,
            diffuse_roughness=case.diffuse_roughness,
            specular_roughness=case.roughness, alpha=case.alpha, **common)
    if case.noise > 0:
        linear = ds.add_noise(linear, case.noise, seed)
    top = 2**BITS - 1
    image = (ds.quantise(np.clip(linear, 0, 1), BITS) / top).astype(np.float32)
    given = fs.Sphere(sphere[0] + case.sphere_shift, sphere[1], sphere[2])
    light = tilted(LIGHT, case.light_tilt) if case.light_tilt else LIGHT
    scene = fs.Scene(case.size, case.size, given, light=fs.Directional(light))
    return image, scene


def outcome(case: ForeignCase, alpha_fit: float, converged: bool,
            identifiable: bool) -> str:
    """The case's class, against its right answer (see the module's docstring)."""
    if case.kind == "highlight-free":
        if converged:
            return "false success"
        return "failure" if identifiable else "correct"
    err = cases.alpha_error(alpha_fit, case.alpha_true)
    if case.kind in ("wrong sphere", "wrong light"):
        return "correct" if not converged or err <= EXACT_TOLERANCE else "false success"
    tolerance = BECKMANN_TOLERANCE if case.kind == "beckmann" else EXACT_TOLERANCE
    if not converged:
        return "failure"
    return "correct" if err <= tolerance else "false success"


def fit_case(case: ForeignCase, seed: int = 0) -> dict:
    """Fit one case with the default solver; its row of `COLUMNS`.

    A fit that raises is a reported failure, its exception kept in `error`.
    """
    import jax

    import fitshade as fs

    image, scene = render(case, seed)
    row = dict(case=case.name, kind=case.kind, size=case.size, seed=seed,
               truth=case.truth, alpha_true=case.alpha_true, error="")
    start = time.perf_counter()
    try:
        result = jax.block_until_ready(fs.fit(
            image, scene, cases.model(case.fit_model), supersample="auto"))
    except Exception as exception:  # a crash is a failure, loudly reported
        row.update(alpha_fit=math.nan, alpha_err=math.nan, converged=False,
                   identifiable=False, adequate=False, misfit=math.nan,
                   noise=math.nan, supersample=-1, error=error_text(exception))
    else:
        alpha_fit = float(result.material.alpha)
        row.update(
            alpha_fit=alpha_fit,
            alpha_err=(math.nan if math.isnan(case.alpha_true)
                       else cases.alpha_error(alpha_fit, case.alpha_true)),
            converged=bool(result.converged),
            identifiable=bool(result.identifiable), adequate=bool(result.adequate),
            misfit=float(result.misfit), noise=float(result.noise),
            supersample=int(result.supersample))
    row["seconds"] = time.perf_counter() - start
    row["outcome"] = outcome(case, row["alpha_fit"], row["converged"],
                             row["identifiable"])
    return row


def run(quick: bool, seed: int = 0) -> list[dict]:
    """The panel's rows: the quick subset or every case, by kind, then size."""
    chosen = QUICK if quick else CASES
    order = sorted(chosen, key=lambda c: (KINDS.index(c.kind), c.size))
    return [fit_case(c, seed) for c in order]


def counts(rows) -> dict:
    """Cases per outcome."""
    return {o: sum(r["outcome"] == o for r in rows) for o in OUTCOMES}


def chart(rows, title, path) -> None:
    """One row per case: the fitted α over the right one (log axis), coloured by
    outcome, with the fit's flags and misfit written beside it."""
    from matplotlib.patches import Patch

    from .charts import OUTCOME_COLOURS, pyplot

    plt = pyplot()
    height = 0.3 * len(rows) + 1.6
    fig, ax = plt.subplots(figsize=(12.0, height))
    low, high = 0.25, 4.0
    y = np.arange(len(rows))
    for k, r in enumerate(rows):
        colour = OUTCOME_COLOURS[r["outcome"]]
        ratio = r["alpha_fit"] / r["alpha_true"] if r["alpha_true"] == r[
            "alpha_true"] else math.nan
        if math.isfinite(ratio) and ratio > 0:
            ax.plot(min(max(ratio, low), high), k, "o", color=colour, markersize=7,
                    zorder=3, clip_on=False)
        else:  # no right α to divide by: the bar says only the outcome
            ax.barh(k, high - low, left=low, height=0.5, color=colour, alpha=0.5,
                    zorder=3)
        flags = "".join(f" {name}" for name in ("converged", "identifiable",
                                                "adequate") if r[name])
        ax.annotate(f"α {r['alpha_fit']:.4g}, misfit {r['misfit']:.3g}, "
                    f"K={r['supersample']};{flags or ' none'}",
                    (1.02, k), xycoords=("axes fraction", "data"), fontsize=7,
                    va="center")
    ax.axvspan(1 - BECKMANN_TOLERANCE, 1 + BECKMANN_TOLERANCE, color="0.85")
    ax.axvspan(1 - EXACT_TOLERANCE, 1 + EXACT_TOLERANCE, color="0.7")
    ax.set_xscale("log")
    ax.set_xlim(low, high)
    ax.set_xticks([0.25, 0.5, 1, 2, 4], ["≤0.25", "0.5", "1", "2", "≥4"])
    ax.minorticks_off()
    ax.set_yticks(y, [f"{r['case']} ({r['kind']})" for r in rows], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("fitted α / right α (grey: ±5 %, light grey: ±15 % for Beckmann;"
                  "\nbars: no right α)", fontsize=8)
    ax.grid(True, axis="x", alpha=0.3)
    labels = {"correct": "right answer", "failure": "reported failure",
              "false success": "false success"}
    fig.legend(handles=[Patch(color=OUTCOME_COLOURS[o], label=labels[o])
                        for o in OUTCOMES], loc="lower center", ncols=3, fontsize=8,
               frameon=False)
    fig.suptitle(f"Foreign images ({BITS}-bit, default solver, sampling found from "
                 f"the image)\n{title}", fontsize=9)
    # Room for the case names on the left and the annotations on the right.
    fig.subplots_adjust(left=0.25, right=0.6, top=1 - 0.6 / height,
                        bottom=0.85 / height)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown_table(rows) -> list[str]:
    """The summary's lines for the panel (none without rows)."""
    if not rows:
        return []
    c = counts(rows)
    lines = [
        f"Foreign images ({BITS}-bit renders by data_synth that fitshade did not "
        "shade; default solver, `supersample=\"auto\"`, light and sphere given): "
        f"{c['correct']} right answers, {c['failure']} reported failures, "
        f"{c['false success']} false successes.",
        "",
        "| case | kind | right answer | α fit | converged | identifiable | adequate "
        "| misfit | K | outcome |",
        "|---|---|---|---:|---|---|---|---:|---:|---|",
    ]
    for r in rows:
        out = r["outcome"]
        lines.append(
            f"| {r['case']} | {r['kind']} | {r['truth']} | {r['alpha_fit']:.4g} | "
            f"{_yes_no(r['converged'])} | {_yes_no(r['identifiable'])} | "
            f"{_yes_no(r['adequate'])} | {r['misfit']:.3g} | {r['supersample']} | "
            + (f"**{out}**" if out == "false success" else out) + " |")
    return lines


def _yes_no(flag) -> str:
    return "yes" if flag else "no"
