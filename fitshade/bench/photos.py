"""The photos panel: α's error and the verdict against what a camera does to an image.

From one base image (a data_synth Phong render, 4×4 samples per pixel as a sensor's
pixel area integrates, Gaussian noise, 16-bit linear), one degradation is varied at
a time, the others held at the base:

- `blur`: a lens's Gaussian point-spread σ (pixels), drawn as data_synth draws it
  (rendered at 4× the resolution, blurred, averaged over 4×4 blocks);
- `clipped`: the share of the highlight's pixels (its specular term above a tenth
  of its peak) saturated at the top code, which the fit censors;
- `noise`: the Gaussian noise σ, linear.

Every image is fitted as the command line fits a photograph: the default solver,
the pixel response found from the outline (`response="auto"`), sphere and light
given. A fit is classed as

- `correct`: converged, α within 3 standard errors of the truth;
- `failure`: not converged (the image's answer was not claimed);
- `false success`: converged with α more than 3 standard errors off.
"""

import dataclasses
import math
import time

import numpy as np

from .stability import OUTCOMES, error_text

__all__ = ["COLUMNS", "FULL", "QUICK", "Panel", "chart", "counts", "markdown_table",
           "outcome", "render", "run"]

COLUMNS = ("axis", "value", "blur", "clipped_fraction", "noise", "seed", "size",
           "alpha_true", "alpha_fit", "alpha_stderr", "alpha_err", "z", "converged",
           "identifiable", "reason", "blur_found", "supersample", "clipped",
           "outcome", "seconds", "error")
AXES = ("blur", "clipped", "noise")
AXIS_LABELS = {"blur": "lens blur σ (px)", "clipped": "highlight clipped (share)",
               "noise": "noise σ (linear)"}
LIGHT = (-0.3, 0.4, 1.0)
SPECULAR = (0.55, 0.5, 0.45)
DIFFUSE = (0.35, 0.25, 0.2)
AMBIENT = 0.02
BACKGROUND = 0.03
SAMPLES = 4  # samples per pixel side of the render: a sensor pixel's area
FINE = 4  # a blurred image is drawn at this many times the resolution
SIGMAS = 3.0  # a converged α further than this many standard errors is wrong


@dataclasses.dataclass(frozen=True)
class Panel:
    """The panel's images: the base and the values of each axis."""

    size: int
    alpha: float
    blurs: tuple[float, ...]
    clipped: tuple[float, ...]
    noises: tuple[float, ...]
    seeds: tuple[int, ...]
    base_noise: float

    @property
    def radius(self) -> float:
        return 0.44 * self.size

    def points(self):
        """`(axis, value, blur, clipped share, noise)` of every image but seeds."""
        for blur in self.blurs:
            yield "blur", blur, blur, 0.0, self.base_noise
        for share in self.clipped:
            yield "clipped", share, 0.0, share, self.base_noise
        for noise in self.noises:
            yield "noise", noise, 0.0, 0.0, noise


# Both at one image size, so that every fit without blur shares one compiled
# program and each blur adds one.
QUICK = Panel(size=64, alpha=30.0, blurs=(0.0, 1.0), clipped=(0.0, 0.6),
              noises=(0.004, 0.03), seeds=(0,), base_noise=0.004)
FULL = Panel(size=96, alpha=60.0, blurs=(0.0, 0.5, 1.0, 2.0),
             clipped=(0.0, 0.3, 0.6, 0.9), noises=(0.002, 0.01, 0.03),
             seeds=(0, 1, 2), base_noise=0.004)


def _sphere(panel: Panel, seed: int) -> tuple[float, float, float]:
    # The centre anywhere within a pixel, drawn from the seed.
    jitter = np.random.default_rng(10_000 + seed).uniform(-0.5, 0.5, size=2)
    half = panel.size / 2
    return half + float(jitter[0]), half + float(jitter[1]), panel.radius


def _radiance(panel: Panel, sphere, blur: float, **shading) -> np.ndarray:
    import data_synth as ds

    colours = dict(specular=SPECULAR, diffuse=DIFFUSE, ambient=AMBIENT)
    colours.update(shading)
    if blur == 0:
        return ds.render_sphere(panel.size, panel.size, sphere=sphere, model="phong",
                                alpha=panel.alpha, light=LIGHT, background=BACKGROUND,
                                supersample=SAMPLES, **colours)
    n = panel.size * FINE
    big = ds.render_sphere(n, n, sphere=tuple(c * FINE for c in sphere),
                           model="phong", alpha=panel.alpha, light=LIGHT,
                           background=BACKGROUND, supersample=2, **colours)
    big = ds.gaussian_blur(big, blur * FINE)
    return big.reshape(panel.size, FINE, panel.size, FINE, 3).mean(axis=(1, 3))


def render(panel: Panel, blur: float, share: float, noise: float, seed: int):
    """`(16-bit linear image as float32, the fitshade scene given to the fit)`."""
    import data_synth as ds
    import fitshade as fs
    from data_synth import photo

    sphere = _sphere(panel, seed)
    linear = ds.add_noise(_radiance(panel, sphere, blur), noise, seed)
    if share > 0:
        lobe = _radiance(panel, sphere, blur, specular=1.0, diffuse=0.0,
                         ambient=0.0)[..., 0] > 0.1
        level = float(np.quantile(linear.max(-1)[lobe], 1 - share))
        linear = photo.clip(linear / level, 1.0)
    image = (ds.quantise(np.clip(linear, 0, 1), 16) / 65535).astype(np.float32)
    scene = fs.Scene(panel.size, panel.size, fs.Sphere(*sphere),
                     light=fs.Directional(LIGHT), background=(BACKGROUND,) * 3)
    return image, scene


def outcome(converged: bool, z: float) -> str:
    """The fit's class: see the module's docstring."""
    if not converged:
        return "failure"
    return "correct" if abs(z) <= SIGMAS else "false success"


def _fit(panel: Panel, blur, share, noise, seed) -> dict:
    import jax

    import fitshade as fs

    image, scene = render(panel, blur, share, noise, seed)
    row = dict(blur=blur, clipped_fraction=share, noise=noise, seed=seed,
               size=panel.size, alpha_true=panel.alpha, error="")
    start = time.perf_counter()
    try:
        result = jax.block_until_ready(fs.fit(image, scene, fs.Phong(),
                                              response="auto"))
    except Exception as exception:  # a crash is a failure, loudly reported
        row.update(alpha_fit=math.nan, alpha_stderr=math.nan, alpha_err=math.nan,
                   z=math.nan, converged=False, identifiable=False, reason="raised",
                   blur_found=math.nan, supersample=-1, clipped=-1,
                   error=error_text(exception))
    else:
        alpha, stderr = float(result.material.alpha), float(result.stderr.alpha)
        row.update(
            alpha_fit=alpha, alpha_stderr=stderr, alpha_err=alpha / panel.alpha - 1,
            z=(alpha - panel.alpha) / stderr if stderr > 0 else math.inf,
            converged=bool(result.converged), identifiable=bool(result.identifiable),
            reason=fs.reason_name(result.reason), blur_found=float(result.blur),
            supersample=int(result.supersample), clipped=int(result.clipped))
    row["seconds"] = time.perf_counter() - start
    row["outcome"] = outcome(row["converged"], row["z"])
    return row


def run(quick: bool, panel: Panel | None = None) -> list[dict]:
    """The panel's rows, by axis, value and seed; an image on two axes (the base)
    is fitted once."""
    panel = panel or (QUICK if quick else FULL)
    done, rows = {}, []
    for axis, value, blur, share, noise in panel.points():
        for seed in panel.seeds:
            key = (blur, share, noise, seed)
            if key not in done:
                done[key] = _fit(panel, blur, share, noise, seed)
            rows.append(dict(done[key], axis=axis, value=value))
    return rows


def counts(rows) -> dict:
    """Rows per outcome."""
    return {o: sum(r["outcome"] == o for r in rows) for o in OUTCOMES}


def _groups(rows):
    """`{axis: {value: rows}}` in the rows' order."""
    groups = {}
    for r in rows:
        groups.setdefault(r["axis"], {}).setdefault(r["value"], []).append(r)
    return groups


def chart(rows, title, path) -> None:
    """One panel per axis: each fit's α error (%) against the axis's value, coloured
    by outcome, with the converged count above each value."""
    from matplotlib.patches import Patch

    from .charts import OUTCOME_COLOURS, pyplot

    plt = pyplot()
    groups = _groups(rows)
    errors = [abs(100 * r["alpha_err"]) for r in rows
              if math.isfinite(r["alpha_err"])]
    limit = 1.15 * max(errors + [1.0])
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 4.4),
                             squeeze=False, sharey=True)
    for ax, (axis, by_value) in zip(axes[0], groups.items()):
        values = list(by_value)
        for k, value in enumerate(values):
            fits = by_value[value]
            for j, r in enumerate(fits):
                err = 100 * r["alpha_err"]
                if not math.isfinite(err):
                    continue
                shift = 0.25 * (j / max(len(fits) - 1, 1) - 0.5)
                ax.plot(k + shift, err, "o", color=OUTCOME_COLOURS[r["outcome"]],
                        markersize=6, zorder=3)
            ax.annotate(f"{sum(r['converged'] for r in fits)}/{len(fits)} conv.",
                        (k, 1.0), xycoords=("data", "axes fraction"),
                        textcoords="offset points", xytext=(0, 4), ha="center",
                        fontsize=7)
        ax.axhline(0, color="0.5", linewidth=0.8)
        ax.set_ylim(-limit, limit)
        ax.set_xticks(range(len(values)), [f"{v:g}" for v in values])
        ax.set_xlim(-0.6, len(values) - 0.4)
        ax.set_xlabel(AXIS_LABELS[axis], fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    axes[0][0].set_ylabel("fitted α / true α − 1 (%)")
    labels = {"correct": f"converged, within {SIGMAS:g} σ",
              "failure": "not converged",
              "false success": f"false success (converged, > {SIGMAS:g} σ off)"}
    fig.legend(handles=[Patch(color=OUTCOME_COLOURS[o], label=labels[o])
                        for o in OUTCOMES], loc="lower center", ncols=3, fontsize=8,
               frameon=False)
    first = rows[0]
    fig.suptitle(f"Photo-like images (Phong α {first['alpha_true']:g}, "
                 f"{first['size']} px, 16-bit, response found from the outline)\n"
                 f"{title}", fontsize=9)
    fig.subplots_adjust(left=0.07, right=0.98, top=0.8, bottom=0.2, wspace=0.1)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown_table(rows) -> list[str]:
    """The summary's paragraph and table for the panel (none without rows)."""
    if not rows:
        return []
    first = rows[0]
    unique = {(r["blur"], r["clipped_fraction"], r["noise"], r["seed"]): r
              for r in rows}.values()
    c = counts(unique)
    lines = [
        f"Photo-like images (data_synth Phong α = {first['alpha_true']:g}, "
        f"{first['size']}×{first['size']} px, 4×4 samples per pixel, 16-bit; one "
        "degradation at a time; `response=\"auto\"`, light and sphere given): "
        f"{len(unique)} fits, {c['correct']} converged within {SIGMAS:g} standard "
        f"errors, {c['failure']} not converged, {c['false success']} false successes "
        f"(converged, more than {SIGMAS:g} standard errors off).",
        "",
        "| degradation | value | converged | median \\|α error\\| (converged) | "
        "worst \\|z\\| (converged) | false successes | reasons (not converged) |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for axis, by_value in _groups(rows).items():
        for value, fits in by_value.items():
            good = [r for r in fits if r["converged"]]
            errors = [abs(r["alpha_err"]) for r in good]
            median = f"{100 * float(np.median(errors)):.2g} %" if good else "–"
            worst = f"{max(abs(r['z']) for r in good):.2g}" if good else "–"
            false = sum(r["outcome"] == "false success" for r in fits)
            reasons = sorted({r["reason"] for r in fits if not r["converged"]})
            lines.append(
                f"| {AXIS_LABELS[axis]} | {value:g} | {len(good)}/{len(fits)} | "
                f"{median} | {worst} | " + (f"**{false}**" if false else "0")
                + f" | {', '.join(reasons) or '–'} |")
    return lines
