"""Microfacet fits against a Blinn fit of the same image, and exponents as glTF
roughness against the converters' guesses.

    python benchmarks/microfacet.py [--table-only]

1. A 256×256 data_synth rough plastic (GGX, m = 0.2, the dielectric's Fresnel, a
   diffuse weighted by the rough surface's transmittance, σ = 0.01, light given)
   fitted with Blinn, GGX and
   Beckmann: each compiles on its first fit, then the three take turns, 10 fits
   each for 5 rounds; printed: each model's median, its ratio to Blinn's, and what
   it found.
2. For Phong exponents (an MTL file's `Ns`) from 1 to 5000, the glTF perceptual
   roughness that `fitshade convert --to gltf` fits (light behind the viewer)
   against the converters' guesses (`CONVERTERS`), and for Blinn exponents the
   fitted Beckmann roughness against Walter et al.'s `m = √(2/(α + 2))`. Each
   cell gives the roughness, how far a guess is from the fitted one, and the rms
   (for a Phong or Blinn peak of 1, over the visible sphere of the image the fit
   uses) of the microfacet lobe at that roughness with its brightness fitted by
   least squares (`lobe_rms`): the fitted roughness's rms is the least any
   roughness can have.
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
                           specular=1.0, diffuse_model="rough-lambert",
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


# The converters' glTF perceptual roughness for an MTL exponent Ns: (column, rule).
CONVERTERS = {
    "assimp": ("assimp, Blender¹ 1 − √(Ns/1000)",
               lambda ns: 1 - np.sqrt(min(ns, 1000) / 1000)),
    "blender28": ("Blender 2.8x² 1 − √Ns/30",
                  lambda ns: 1 - np.sqrt(min(ns, 900)) / 30),
    "apertusvr": ("apertusvr exp(−Ns/100) − 0.1", lambda ns: np.exp(-ns / 100) - 0.1),
    "threejs": ("three.js³ 1", lambda ns: 1.0),
    # Not a converter's: the folklore Blinn exponent 4·Ns, then Walter et al.'s
    # Beckmann m = √(2/(α + 2)) taken as GGX's α.
    "walter": ("Walter on 4·Ns (2/(4Ns + 2))^¼", lambda ns: (2 / (4 * ns + 2)) ** 0.25),
}
NS = (1, 3, 10, 30, 100, 300, 1000, 5000)


def lobe_rms(source, exponent, target, roughness, scene):
    """The rms (for a source peak of 1, over the visible sphere) of `target`'s lobe
    at `roughness`, its brightness fitted by least squares, against `source`'s lobe
    at `exponent`: what a renderer shows at a converter's roughness once the
    material's colour is matched. A roughness ≤ 0 (a mirror: no highlight on any
    pixel) is the rms of the source lobe itself."""
    inside = np.asarray(scene.pixel_surface().inside)
    a = np.asarray(fs.render(scene, fs.Material(exponent, specular=1.0), source),
                   np.float64)[..., 0][inside]
    a = a / a.max()
    if roughness <= 0:
        return float(np.sqrt(np.mean(a * a)))
    b = np.asarray(fs.render(scene, fs.Material.from_roughness(roughness,
                                                               specular=1.0),
                             target), np.float64)[..., 0][inside]
    scale = float(b @ a / (b @ b)) if b @ b > 0 else 0.0
    return float(np.sqrt(np.mean((a - scale * b) ** 2)))


def _cell(guess, fitted, rms, digits=3):
    """A guess, how far it is from the fitted value, and its lobe's rms."""
    return f"{guess:.{digits}f} ({guess - fitted:+.{digits}f}, {rms:#.2g})"


def table():
    """Phong exponents as glTF roughness (fitted, and each converter's guess with
    how far it is off in roughness and in rms), then Blinn exponents as Beckmann
    roughness against Walter et al.'s law."""
    ggx = fs.GGX()
    print("| Phong Ns | fitted glTF r (rms) | "
          + " | ".join(label for label, _ in CONVERTERS.values()) + " |")
    print("|---:|---:|" + "---:|" * len(CONVERTERS))
    for ns in NS:
        r, _, _, converged = convert.match(float(ns), "phong", "gltf", 0.0)
        scene = convert.zoomed_scene(0.0, float(ns))
        mark = "" if converged else " (not converged)"
        cells = [f"{r:.3f} ({lobe_rms(fs.Phong(), ns, ggx, r * r, scene):#.2g}){mark}"]
        for _, rule in CONVERTERS.values():
            guess = float(rule(ns))
            m = guess * guess if guess > 0 else 0.0
            cells.append(_cell(guess, r, lobe_rms(fs.Phong(), ns, ggx, m, scene)))
        print(f"| {ns} | " + " | ".join(cells) + " |")
    print()
    beckmann = fs.Beckmann()
    print("| Blinn α | fitted Beckmann m (rms) | Walter √(2/(α + 2)) |")
    print("|---:|---:|---:|")
    for alpha in NS:
        m, _, _, converged = convert.match(float(alpha), "blinn", "beckmann", 0.0)
        scene = convert.zoomed_scene(0.0, float(alpha))
        mark = "" if converged else " (not converged)"
        walter = float(np.sqrt(2 / (alpha + 2)))
        fitted_rms = lobe_rms(fs.Blinn(), alpha, beckmann, m, scene)
        walter_rms = lobe_rms(fs.Blinn(), alpha, beckmann, walter, scene)
        print(f"| {alpha} | {m:.4f} ({fitted_rms:#.2g}){mark} | "
              f"{_cell(walter, m, walter_rms, digits=4)} |")


if __name__ == "__main__":
    if "--table-only" not in sys.argv:
        timing()
    table()
