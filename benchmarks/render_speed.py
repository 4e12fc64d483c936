"""Render time of a 512×512 sphere: directional light + orthographic camera (one
halfway vector) against a point light and a perspective camera (per-pixel L, V, H).

    python benchmarks/render_speed.py [--size 512] [--repeats 50]

Prints the median of repeats after compilation, and each case's ratio to the
directional/orthographic Phong render, all measured in one run.
"""

import argparse
import platform
import time

import jax
import numpy as np

import fitshade as fs


def _median_seconds(fn, repeats):
    jax.block_until_ready(fn())  # compile
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    n = args.size
    sphere = fs.Sphere(n / 2, n / 2, 0.45 * n)
    scenes = {
        "directional + orthographic": fs.Scene(
            n, n, sphere, light=fs.Directional((0.3, 0.4, 1.0))),
        "point light + orthographic": fs.Scene(
            n, n, sphere, light=fs.Point((1.5, 2.0, 4.0))),
        "point light + perspective": fs.Scene(
            n, n, sphere, light=fs.Point((1.5, 2.0, 4.0)),
            camera=fs.Perspective(4.0)),
    }
    material = fs.Material(40.0, (0.5, 0.4, 0.3), (0.3, 0.2, 0.25), (0.02,) * 3)
    rows = []
    for name, scene in scenes.items():
        for model in (fs.Phong(), fs.Blinn()):
            seconds = _median_seconds(
                lambda s=scene, m=model: fs.render(s, material, m), args.repeats)
            rows.append((name, model.name, seconds))
    base = rows[0][2]
    machine = platform.processor() or platform.machine()
    print(f"# {n}x{n} render, median of {args.repeats}, {machine}, "
          f"{jax.devices()[0].platform}")
    print("| scene | model | ms | ratio |")
    print("|---|---|---:|---:|")
    for name, model, seconds in rows:
        print(f"| {name} | {model} | {1e3 * seconds:.2f} | {seconds / base:.2f} |")


if __name__ == "__main__":
    main()
