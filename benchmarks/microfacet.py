"""Microfacet fits against a Blinn fit of the same image, and exponents as glTF
roughness against the converters' guesses.

    python benchmarks/microfacet.py [--table-only]

1. A 256×256 data_synth rough plastic (GGX, m = 0.2, the dielectric's Fresnel, a
   Fresnel-weighted diffuse, σ = 0.01, light given) fitted with Blinn, GGX and
   Beckmann: each compiles on its first fit, then the three take turns, 10 fits
   each for 5 rounds; printed: each model's median, its ratio to Blinn's, and what
   it found.
2. For Phong exponents (an MTL file's `Ns`) from 1 to 5000, the glTF perceptual
   roughness that `fitshade convert --to gltf` fits (light behind the viewer)
   against assimp's `1 − √(Ns/1000)` and apertusvr's `exp(−Ns/100) − 0.1`.
"""

import statistics
import sys
import time

import numpy as np

import fitshade as fs
from data_synth.foreign import render_foreign
from fitshade.cli import convert

SIZE, SPHERE, LIGHT, M = 256, (128.0, 128.0, 115.0), (0.4, 0.3, 1.0), 0.2


def timing():
    image = render_foreign(SIZE, SIZE, sphere=SPHERE, diffuse=(0.5, 0.3, 0.2),
                           specular=1.0, diffuse_model="fresnel-lambert",
                           specular_model="trowbridge-reitz", specular_roughness=M,
                           ior=1.49, fresnel="exact", light=LIGHT, supersample=2)
    image = image + np.random.default_rng(0).normal(0, 0.01, image.shape)
    image = image.astype(np.float32)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    models = {"blinn": fs.Blinn(), "ggx": fs.GGX(), "beckmann": fs.Beckmann()}
    times = {name: [] for name in models}
    results = {}
    for name, model in models.items():
        started = time.perf_counter()
        results[name] = fs.fit(image, scene, model)
        results[name].material.alpha.block_until_ready()
        print(f"{name}: first fit {time.perf_counter() - started:.1f} s")
    for _ in range(5):
        for name, model in models.items():
            for _ in range(10):
                started = time.perf_counter()
                fs.fit(image, scene, model).material.alpha.block_until_ready()
                times[name].append(time.perf_counter() - started)
    blinn = statistics.median(times["blinn"])
    for name, result in results.items():
        median = statistics.median(times[name])
        alpha = float(result.material.alpha)
        value = (f"alpha {alpha:.4g}" if name == "blinn"
                 else f"roughness {alpha ** -0.5:.4f} (true {M})")
        print(f"{name:9s} median {median * 1e3:7.1f} ms  x{median / blinn:.2f}  "
              f"{value}  misfit {float(result.misfit):.2f}  "
              f"converged {bool(result.converged)}  adequate "
              f"{bool(result.adequate)}")


def table():
    print("| Phong Ns | fitted glTF roughness | assimp 1 − √(Ns/1000) | "
          "apertusvr exp(−Ns/100) − 0.1 |")
    print("|---:|---:|---:|---:|")
    for ns in (1, 3, 10, 30, 100, 300, 1000, 5000):
        r, _, _, converged = convert.match(float(ns), "phong", "gltf", 0.0)
        assimp = 1 - np.sqrt(min(ns, 1000) / 1000)
        apertus = np.exp(-ns / 100) - 0.1
        mark = "" if converged else " (not converged)"
        print(f"| {ns} | {r:.3f}{mark} | {assimp:.3f} | {apertus:.3f} |")


if __name__ == "__main__":
    if "--table-only" not in sys.argv:
        timing()
    table()
