"""The joint fit of many photographs against fitting them one by one, side by side
in one process: `fitshade fit FILES --lights lights.txt --joint` against the same
command without `--joint` (each image its own fit, its own light), on 48 16-bit
renders of 200×200 (Phong, α = 120, σ = 0.005 linear, lights 5–50° off the view).
Both run through the command line's `main`, output discarded; the two alternate,
the first run of each compiles and is not counted, and each reports the median of
its repeats; the ratio is joint over one by one.

    python benchmarks/joint_fit.py [REPEATS] [IMAGES] [SIZE]
"""

import contextlib
import io
import os
import statistics
import sys
import tempfile
import time

import numpy as np

import data_synth as ds
from fitshade.cli import main as fitshade


def _lights(count: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    tilt = np.radians(rng.uniform(5, 50, count))
    turn = rng.uniform(0, 2 * np.pi, count)
    return np.stack([np.sin(tilt) * np.cos(turn), np.sin(tilt) * np.sin(turn),
                     np.cos(tilt)], axis=1)


def _write_set(folder: str, count: int, size: int) -> list[str]:
    sphere = (size / 2, size / 2, 0.42 * size)
    lights = _lights(count)
    paths = []
    for k, light in enumerate(lights):
        image = ds.add_noise(ds.render_sphere(
            size, size, sphere=sphere, alpha=120.0, specular=0.5,
            diffuse=(0.5, 0.3, 0.2), ambient=0.02, light=tuple(light)), 0.005, k)
        paths.append(os.path.join(folder, f"ball.{k:03d}.png"))
        ds.write_png(paths[-1], ds.quantise(np.clip(image, 0, 1), 16), srgb=False,
                     gamma=1.0)
    with open(os.path.join(folder, "lights.txt"), "w") as f:
        f.writelines(f"{x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in lights)
    return paths, ",".join(f"{v:g}" for v in sphere)


def _run(argv) -> float:
    started = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        status = fitshade(argv)
    seconds = time.perf_counter() - started
    if status not in (0, 3):
        raise SystemExit(f"fitshade {' '.join(argv[:1])} exited {status}")
    return seconds


def main():
    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    count = int(sys.argv[2]) if len(sys.argv) > 2 else 48
    size = int(sys.argv[3]) if len(sys.argv) > 3 else 200
    with tempfile.TemporaryDirectory() as folder:
        paths, sphere = _write_set(folder, count, size)
        common = ["fit", *paths, "--lights", os.path.join(folder, "lights.txt"),
                  "--sphere", sphere, "--model", "phong", "--json"]
        runs = {"one by one": common, "joint": [*common, "--joint"]}
        times = {name: [] for name in runs}
        for repeat in range(repeats + 1):
            for name, argv in runs.items():
                seconds = _run(argv)
                if repeat:  # the first run compiles
                    times[name].append(seconds)
                else:
                    print(f"{name}: first run (compiles) {seconds:.2f} s", flush=True)
    medians = {name: statistics.median(t) for name, t in times.items()}
    for name, median in medians.items():
        print(f"{name}: {count} images of {size}x{size}, median {median:.2f} s "
              f"({median / count * 1000:.0f} ms an image) over {repeats} repeats")
    print(f"ratio joint / one by one: {medians['joint'] / medians['one by one']:.2f}")


if __name__ == "__main__":
    main()
