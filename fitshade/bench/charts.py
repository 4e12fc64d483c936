"""Charts (matplotlib, Agg backend) and the Pareto front.

Every chart has labelled axes with units, a legend and the machine and date in its
title. matplotlib is imported inside the functions: it is an optional dependency.
"""

import math
import statistics

import numpy as np

from .methods import DEFAULT
from .stability import OUTCOMES, OWN_START

ERROR_FLOOR = 1e-12  # α errors below this are drawn at it (log axes)
_MARKERS = {"float32": "o", "float64": "s"}
OUTCOME_COLOURS = {"correct": "#1b9e77", "failure": "#f0b429",
                    "false success": "#d7263d"}
_OUTCOME_LABELS = {"correct": "converged and correct (α within 5 %)",
                   "failure": "reported failure (not converged, or raised)",
                   "false success": "false success (converged, α off > 5 %)"}


def pareto_front(times, errors) -> list[int]:
    """Indices of the points no other point beats in both time and error, fastest
    first. A point is dominated by one at least as fast and at least as accurate
    (and better in one of the two); NaN errors count as infinite."""
    times = np.asarray(times, float)
    errors = np.where(np.isnan(errors), np.inf, np.asarray(errors, float))
    front, best = [], math.inf
    for i in np.lexsort((errors, times)):
        if errors[i] < best:
            front.append(int(i))
            best = errors[i]
    return front


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _log_axes(ax, xs, ys):
    """Log-log axes spanning at least a decade each way, plain tick labels."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    for values, setter in ((xs, ax.set_xlim), (ys, ax.set_ylim)):
        values = [v for v in values if np.isfinite(v) and v > 0]
        if values:
            low, high = min(values), max(values)
            centre = math.sqrt(low * high)
            half = max(math.sqrt(high / low), math.sqrt(10)) * 1.6
            setter(centre / half, centre * half)
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def _colours(names):
    plt = pyplot()
    palette = plt.get_cmap("tab20").colors
    return {name: palette[(2 * i) % 20 if i < 10 else (2 * i + 1) % 20]
            for i, name in enumerate(names)}


def aggregate(rows, keys):
    """Group sweep rows by `keys`: median time, worst α and specular error, whether
    every case converged, compile time."""
    groups = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in keys), []).append(row)
    out = []
    for key, group in groups.items():
        out.append(dict(
            zip(keys, key),
            time_s=statistics.median(r["time_s"] for r in group),
            alpha_err=max(r["alpha_err"] for r in group),
            specular_err=max(r["specular_err"] for r in group),
            converged=all(bool(r["converged"]) for r in group),
            n_converged=sum(bool(r["converged"]) for r in group),
            cases=len(group),
            compile_s=group[0]["compile_s"],
        ))
    return out


def speed_accuracy(rows, size, method_names, title, path):
    """Time against α error (log-log), one panel per model × noise, Pareto front of
    the runs whose every case converged."""
    plt = pyplot()
    rows = [r for r in rows if r["size"] == size]
    panels = sorted({(r["model"], r["noise"]) for r in rows})
    colours = _colours(method_names)
    ncols = min(2, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(6.4 * ncols, 4.8 * nrows),
                             squeeze=False)
    for ax, (model, noise) in zip(axes.flat, panels):
        points = aggregate([r for r in rows if (r["model"], r["noise"]) ==
                            (model, noise)], ("method", "dtype"))
        for p in points:
            colour = colours.get(p["method"], "k")
            ax.scatter(1e3 * p["time_s"], max(p["alpha_err"], ERROR_FLOOR),
                       marker=_MARKERS[p["dtype"]], s=55, linewidths=1.5,
                       edgecolors=colour,
                       facecolors=colour if p["converged"] else "none", zorder=3)
        good = [p for p in points if p["converged"]]
        front = [good[i] for i in pareto_front(
            [p["time_s"] for p in good], [p["alpha_err"] for p in good])]
        if front:
            xs = [1e3 * p["time_s"] for p in front]
            ys = [max(p["alpha_err"], ERROR_FLOOR) for p in front]
            ax.step(xs, ys, where="post", color="k", linestyle="--", linewidth=1,
                    zorder=2)
            for k, (p, x, y) in enumerate(zip(front, xs, ys)):
                # Alternate above and below, so that neighbours at one error level
                # do not overwrite each other.
                ax.annotate(f"{p['method']} ({p['dtype'][-2:]})", (x, y),
                            textcoords="offset points",
                            xytext=(4, 5 if k % 2 == 0 else -11), fontsize=7)
        _log_axes(ax, [1e3 * p["time_s"] for p in points],
                  [max(p["alpha_err"], ERROR_FLOOR) for p in points])
        noise_text = ("noiseless, linear" if noise == 0 else
                      f"noise σ={noise:g}, 8-bit sRGB, 2×2 supersampled")
        ax.set_title(f"{model}, {size}×{size} px, {noise_text}", fontsize=9)
        ax.set_xlabel("steady-state time per fit (ms, median)")
        ax.set_ylabel("α relative error (worst case)")
        ax.grid(True, which="major", alpha=0.3)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    _legend(fig, plt, _present(method_names, rows), colours, pareto=True)
    _save(fig, plt, title, path, top=0.95, right=0.8)


def _log_y(ax, ys):
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.set_yscale("log")
    ys = [v for v in ys if np.isfinite(v) and v > 0]
    if ys and max(ys) / min(ys) < 10:
        centre = math.sqrt(max(ys) * min(ys))
        ax.set_ylim(centre / 5, centre * 5)
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def _present(method_names, rows):
    """The methods, in order, that have rows."""
    return [m for m in method_names if any(r["method"] == m for r in rows)]


def _save(fig, plt, title, path, top, right=1.0):
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, right, top))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legend(fig, plt, names, colours, pareto=False, lines=False):
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="o", linestyle="", color=colours[n], label=n)
               for n in names]
    style = dict(color="black", markerfacecolor="black")
    handles += [
        Line2D([], [], marker="o", linestyle="-" if lines else "", label="float32",
               **style),
        Line2D([], [], marker="s", linestyle=":" if lines else "",
               label="float64 (SciPy: always)", **style),
    ]
    if not lines:
        handles.append(Line2D([], [], marker="o", linestyle="", color="black",
                              markerfacecolor="none",
                              label="hollow: not every case converged"))
    if pareto:
        handles.append(Line2D([], [], color="k", linestyle="--",
                              label="Pareto front (converged runs)"))
    fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)


def time_vs_size(rows, model, alpha, method_names, title, path):
    """Steady-state time against image size, one line per method and dtype."""
    plt = pyplot()
    rows = [r for r in rows if r["model"] == model and r["alpha_true"] == alpha]
    noises = sorted({r["noise"] for r in rows})
    colours = _colours(method_names)
    fig, axes = plt.subplots(1, len(noises), figsize=(6.0 * len(noises), 4.8),
                             squeeze=False)
    for ax, noise in zip(axes.flat, noises):
        points = aggregate([r for r in rows if r["noise"] == noise],
                           ("method", "dtype", "size"))
        for name in method_names:
            for dtype in ("float32", "float64"):
                line = sorted((p for p in points if p["method"] == name and
                               p["dtype"] == dtype), key=lambda p: p["size"])
                if len(line) < 1:
                    continue
                ax.plot([p["size"] for p in line], [1e3 * p["time_s"] for p in line],
                        marker=_MARKERS[dtype], color=colours[name],
                        linestyle="-" if dtype == "float32" else ":",
                        markerfacecolor=None)
        ax.set_xscale("log", base=2)
        _log_y(ax, [1e3 * p["time_s"] for p in points])
        sizes = sorted({r["size"] for r in rows})
        ax.set_xticks(sizes, [f"{s}²" for s in sizes])
        ax.minorticks_off()
        ax.set_xlabel("image size (pixels, square)")
        ax.set_ylabel("steady-state time per fit (ms, median)")
        noise_text = "noiseless" if noise == 0 else f"noise σ={noise:g}, 8-bit sRGB"
        ax.set_title(f"{model}, α={alpha:g}, {noise_text}", fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
    _legend(fig, plt, _present(method_names, rows), colours, lines=True)
    _save(fig, plt, title, path, top=0.94, right=0.8)


def compile_cost(rows, size, method_names, title, path):
    """Compilation time (first call minus steady state) per method at one size, and
    against image size for the methods run at several sizes."""
    plt = pyplot()
    rows = [r for r in rows if not np.isnan(r["compile_s"])]
    colours = _colours(method_names)
    fig, (bars, lines) = plt.subplots(1, 2, figsize=(12, 4.8))
    at_size = aggregate([r for r in rows if r["size"] == size],
                        ("method", "model", "dtype"))
    labels = [(m, model) for m in method_names for model in ("phong", "blinn", "ggx")
              if any(p["method"] == m and p["model"] == model for p in at_size)]
    y = np.arange(len(labels))
    for k, dtype in enumerate(("float32", "float64")):
        values = [next((p["compile_s"] for p in at_size if (p["method"], p["model"],
                        p["dtype"]) == (m, model, dtype)), np.nan)
                  for m, model in labels]
        bars.barh(y + (k - 0.5) * 0.4, values, height=0.4, label=dtype,
                  color=["#4c72b0", "#dd8452"][k])
    bars.set_yticks(y, [f"{m} ({model})" for m, model in labels], fontsize=8)
    bars.invert_yaxis()
    bars.set_xlabel("compilation time (s): first call minus steady state\n"
                    f"({DEFAULT} phong float32 {size} px is the process's first fit; "
                    "the others follow it)")
    bars.set_title(f"per method, {size}×{size} px", fontsize=9)
    bars.legend(fontsize=8)
    bars.grid(True, axis="x", alpha=0.3)
    by_size = aggregate([r for r in rows if r["model"] == "phong"],
                        ("method", "dtype", "size"))
    for name in method_names:
        for dtype in ("float32", "float64"):
            line = sorted((p for p in by_size if p["method"] == name and
                           p["dtype"] == dtype), key=lambda p: p["size"])
            if len(line) > 1:
                lines.plot([p["size"] for p in line], [p["compile_s"] for p in line],
                           marker=_MARKERS[dtype], color=colours[name],
                           linestyle="-" if dtype == "float32" else ":",
                           label=f"{name} {dtype}")
    lines.set_xscale("log", base=2)
    sizes = sorted({p["size"] for p in by_size})
    lines.set_xticks(sizes, [f"{s}²" for s in sizes])
    lines.minorticks_off()
    lines.set_xlabel("image size (pixels, square)")
    lines.set_ylabel("compilation time (s)")
    lines.set_title("against image size (phong)", fontsize=9)
    lines.grid(True, alpha=0.3)
    if lines.lines:
        lines.legend(fontsize=7)
    _save(fig, plt, title, path, top=0.94)


def stability_map(rows, grid, title, path):
    """Heat maps: one row of panels per method, one column per light angle (true α
    × initial α), and a last column from the method's own start (true α × angle)."""
    plt = pyplot()
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    names = list(dict.fromkeys(r["method"] for r in rows))
    code = {o: k for k, o in enumerate(OUTCOMES)}
    cmap = ListedColormap([OUTCOME_COLOURS[o] for o in OUTCOMES])
    trues, inits, angles = grid.true_alphas, grid.init_alphas, grid.angles
    ncols = len(angles) + 1
    fig, axes = plt.subplots(len(names), ncols,
                             figsize=(1.9 * ncols + 1.5, 1.75 * len(names) + 2.0),
                             squeeze=False)
    ticks = [f"{a:g}" for a in trues]
    for i, name in enumerate(names):
        mine = [r for r in rows if r["method"] == name]
        for j, angle in enumerate(angles):
            table = np.full((len(inits), len(trues)), np.nan)
            for r in mine:
                if r["angle"] == angle and r["alpha_init"] != OWN_START:
                    table[inits.index(r["alpha_init"]),
                          trues.index(r["alpha_true"])] = code[r["outcome"]]
            _panel(axes[i, j], table, cmap, ticks, [f"{a:g}" for a in inits])
            if i == 0:
                axes[i, j].set_title(f"light {angle:g}° from viewer", fontsize=8)
            if j == 0:
                axes[i, j].set_ylabel(f"{name}\ninitial α", fontsize=8)
        own = np.full((len(angles), len(trues)), np.nan)
        for r in mine:
            if r["alpha_init"] == OWN_START:
                own[angles.index(r["angle"]), trues.index(r["alpha_true"])] = code[
                    r["outcome"]]
        ax = axes[i, -1]
        _panel(ax, own, cmap, ticks, [f"{a:g}°" for a in angles])
        ax.set_ylabel("light angle", fontsize=7)
        if i == 0:
            ax.set_title("own start (no init)", fontsize=8)
        for ax in axes[i]:
            if i == len(names) - 1:
                ax.set_xlabel("true α", fontsize=8)
    width, height = fig.get_size_inches()
    columns = 3 if width >= 9 else 1
    fig.legend(handles=[Patch(color=OUTCOME_COLOURS[o], label=_OUTCOME_LABELS[o])
                        for o in OUTCOMES],
               loc="lower center", fontsize=8, ncols=columns, frameon=False)
    images = ("noiseless, one sample per pixel" if grid.noise == 0 else
              f"noise σ={grid.noise:g}, 8-bit sRGB, 2×2 supersampled")
    fig.suptitle(f"Stability map ({grid.model}, {grid.size}×{grid.size} px, "
                 f"{images})\n{title}", fontsize=9)
    bottom = (0.4 if columns == 3 else 0.75) / height
    fig.tight_layout(rect=(0, bottom, 1, 1 - 0.55 / height))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _panel(ax, table, cmap, xticks, yticks):
    ax.imshow(np.ma.masked_invalid(table), cmap=cmap, vmin=-0.5, vmax=2.5,
              origin="lower", aspect="auto")
    ax.set_xticks(range(len(xticks)), xticks, fontsize=6, rotation=90)
    ax.set_yticks(range(len(yticks)), yticks, fontsize=6)
