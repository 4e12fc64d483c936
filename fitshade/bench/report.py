"""CSV files, the machine's description and the Markdown summary."""

import csv
import datetime
import math
import os
import platform

from . import charts, foreign, photos, stability
from .methods import DEFAULT, describe


def machine() -> str:
    """The processor, core count and host name, for chart titles and the summary."""
    processor = ""
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    processor = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    processor = processor or platform.processor() or platform.machine()
    return f"{processor}, {os.cpu_count()} cores, host {platform.node()}"


def today() -> str:
    return datetime.date.today().isoformat()


def write_csv(rows, columns, path) -> None:
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k, "")) for k in columns})


def _cell(value):
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return value


def _ms(seconds) -> str:
    return f"{1e3 * seconds:.3g}"


def _yes(flag) -> str:
    return "yes" if flag else "**no**"


def summary(head, batch, sweep_rows, stability_rows, foreign_rows=(), photo_rows=(),
            *, ref_size,
            quick, machine_text, backend_text, date) -> str:
    """The Markdown summary (DIR/summary.md) the README embeds."""
    case = head["case"]
    lines = [
        "## fitshade against the SciPy peer",
        "",
        f"Measured by `fitshade bench{' --quick' if quick else ''}` on {machine_text}, "
        f"{date}; {backend_text}. Every figure below comes from that one run.",
        "",
        f"One {head['size']}×{head['size']} Phong fit (α = {case['alpha']:g}, light "
        f"{case['angle']:g}° from the viewer, noise σ = {case['noise']:g}, 8-bit sRGB, "
        "2×2 supersampled), steady state: the median of "
        f"{head['fitshade_repeats']} fits in rounds of back-to-back fits, each round "
        "followed by one fit of each SciPy method:",
        "",
        "| method | time (ms) | time / fitshade | α error | specular error | "
        "converged |",
        "|---|---:|---:|---:|---:|---|",
        f"| fitshade `fit`, default solver, float32 | {_ms(head['fitshade_s'])} | 1 | "
        f"{head['fitshade_alpha_err']:.1e} | {head['fitshade_specular_err']:.1e} | "
        f"{_yes(head['fitshade_converged'])} |",
    ]
    for method in ("lm", "trf"):
        lines.append(
            f"| `scipy.optimize.least_squares` `{method}`, NumPy, analytic Jacobian | "
            f"{_ms(head[f'scipy_{method}_s'])} | {head[f'ratio_{method}']:.1f} | "
            f"{head[f'scipy_{method}_alpha_err']:.1e} | "
            f"{head[f'scipy_{method}_specular_err']:.1e} | "
            f"{_yes(head[f'scipy_{method}_converged'])} |")
    lines += [
        "",
        "| figure | value |",
        "|---|---|",
        "| fitshade `fit`, the first of each round (after the SciPy fits: colder "
        f"caches, idle worker threads) | {_ms(head['fitshade_after_pause_s'])} ms |",
        f"| compilation of the first fit ({head['size']}×{head['size']}, float32) | "
        f"{head['compile_s']:.1f} s |",
        f"| `fit_batch` throughput, {batch['size']}×{batch['size']} images, batch "
        f"{batch['batch']}, {batch['devices']} device(s) | "
        f"{batch['fits_per_s']:,.0f} fits/s ({batch['converged']}/{batch['batch']} "
        f"converged, median α error {batch['median_alpha_err']:.1e}, "
        f"{batch['false_successes']} false successes{_alphas(batch)}) |",
        f"| `fit_batch` compilation | {batch['compile_s']:.1f} s |",
    ]
    projection = _projection(sweep_rows, ref_size)
    if projection:
        lines.append(projection)
    lines += ["", *stability_tables(stability_rows)]
    if foreign_rows:
        lines += ["", *foreign.markdown_table(foreign_rows)]
    if photo_rows:
        lines += ["", *photos.markdown_table(photo_rows)]
    lines += ["", *_front_lines(sweep_rows, ref_size)]
    names = list(dict.fromkeys(r["method"] for r in sweep_rows))
    lines += [
        "",
        "Charts: `speed_accuracy.png`, `time_vs_size.png`, `compile.png`, "
        "`stability.png`, `stability_noisy.png`, "
        + ("`stability_ggx.png`, " if any(r["model"] == "ggx" for r in stability_rows)
           else "")
        + "`foreign.png`, `photos.png`; data: "
        "`sweep.csv`, `stability.csv`, `headline.csv`, `foreign.csv`, `photos.csv`.",
        "",
        methods_table(names),
        "",
    ]
    return "\n".join(lines)


def _alphas(batch) -> str:
    alphas = batch.get("false_success_alphas") or []
    if not alphas:
        return ""
    return f", at true α {min(alphas):.3g} to {max(alphas):.3g}"


def _projection(rows, size):
    """Variable projection against the joint fit, from the sweep."""
    def pick(name):
        return [r for r in rows if r["method"] == name and r["size"] == size
                and r["dtype"] == "float32" and r["model"] == "phong"]

    sep, joint = pick(DEFAULT), pick(f"{DEFAULT}-joint")
    if not sep or not joint:
        return None
    a = charts.aggregate(sep, ("method",))[0]
    b = charts.aggregate(joint, ("method",))[0]
    return (f"| variable projection (default) against the joint fit, phong "
            f"{size}×{size} float32 | {_ms(a['time_s'])} ms against "
            f"{_ms(b['time_s'])} ms ({b['time_s'] / a['time_s']:.1f}×); worst α error "
            f"{a['alpha_err']:.1e} against {b['alpha_err']:.1e} |")


def stability_tables(rows) -> list[str]:
    """The stability map's Markdown lines: one table per model's map."""
    lines = []
    for model in dict.fromkeys(r["model"] for r in rows):
        lines += ([""] if lines else []) + _model_stability_table(
            [r for r in rows if r["model"] == model])
    return lines


def _model_stability_table(rows):
    first = rows[0]
    noises = sorted({r["noise"] for r in rows})
    heads = " | ".join(f"correct / reported failure / false success, {_noise(n)}"
                       for n in noises)
    lines = [
        f"Stability map ({first['model']}, {first['size']}×{first['size']} px; "
        "true α × initial α × light angle, and each method's own start): runs per "
        "outcome.",
        "",
        f"| method | {heads} |",
        "|---|" + "---:|" * len(noises),
    ]
    for name in dict.fromkeys(r["method"] for r in rows):
        cells = []
        for noise in noises:
            c = stability.counts(rows, name, noise)
            false = c["false success"]
            cells.append(f"{c['correct']} / {c['failure']} / "
                         + (f"**{false}**" if false else "0"))
        lines.append(f"| {name} | {' | '.join(cells)} |")
    return lines


def _noise(noise) -> str:
    return "noiseless" if noise == 0 else f"σ = {noise:g}, 8-bit"


def _front_lines(rows, size):
    lines = [f"Pareto front (time against worst α error, runs whose every case "
             f"converged), {size}×{size} px:", ""]
    panels = sorted({(r["model"], r["noise"]) for r in rows if r["size"] == size})
    for model, noise in panels:
        points = [p for p in charts.aggregate(
            [r for r in rows if r["size"] == size and r["model"] == model
             and r["noise"] == noise], ("method", "dtype")) if p["converged"]]
        front = [points[i] for i in charts.pareto_front(
            [p["time_s"] for p in points], [p["alpha_err"] for p in points])]
        text = "; ".join(f"{p['method']} {p['dtype']} ({_ms(p['time_s'])} ms, "
                         f"{p['alpha_err']:.1e})" for p in front)
        lines.append(f"- {model}, noise {noise:g}: {text or 'none'}")
    return lines


def methods_table(names) -> str:
    lines = ["| method | solver |", "|---|---|"]
    lines += [f"| {n} | {describe(n)} |" for n in names]
    return "\n".join(lines)


HEADLINE_COLUMNS = (
    "size", "first_call_s", "compile_s", "fitshade_s", "fitshade_repeats",
    "fitshade_after_pause_s", "fitshade_alpha_err", "fitshade_specular_err",
    "fitshade_converged",
    "scipy_lm_s", "scipy_lm_repeats", "scipy_lm_alpha_err", "scipy_lm_specular_err",
    "scipy_lm_converged", "ratio_lm", "scipy_trf_s", "scipy_trf_repeats",
    "scipy_trf_alpha_err", "scipy_trf_specular_err", "scipy_trf_converged",
    "ratio_trf", "batch_size", "batch_batch", "batch_seconds", "batch_fits_per_s",
    "batch_compile_s", "batch_converged", "batch_median_alpha_err",
    "batch_max_alpha_err_converged", "batch_false_successes", "batch_devices",
    "backend",
)
