"""A pinhole + point-light fit against the orthographic + directional fit of the
same image size (256×256 Phong, α = 30, σ = 0.01 linear, 16-bit), timed side by
side: the two fits alternate, and each reports the median of its repeats after the
first (which compiles); the ratio is pinhole over orthographic. The geometry is
cached per scene, so a repeated fit does not rebuild it; its build (once per new
scene, on the host) is timed apart.

    python benchmarks/pinhole_fit.py [REPEATS]
"""

import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import data_synth as ds
import fitshade as fs
from fitshade._fit import pixels

_SIZE = 256
_MATERIAL = dict(model="phong", alpha=30.0, specular=0.5, diffuse=(0.5, 0.3, 0.2),
                 ambient=0.02)
_LIGHT = (-0.3, 0.4, 1.0)
# About as many sphere pixels in both: a radius of about 100 pixels.
_ORTHOGRAPHIC_SPHERE = (128.0, 128.0, 100.0)
_FOV = 40.0
_CENTRE = (0.5, -0.3, -3.6)


def _image(linear):
    noisy = ds.add_noise(linear, 0.01, seed=0)
    codes = ds.quantise(np.clip(noisy, 0, 1), 16)
    return jax.device_put(jnp.asarray(codes / 65535.0, jnp.float32))


def _cases():
    orthographic = _image(ds.render_sphere(_SIZE, _SIZE, sphere=_ORTHOGRAPHIC_SPHERE,
                                           light=_LIGHT, **_MATERIAL))
    lamp = tuple(np.asarray(_CENTRE) + 4.0 * np.asarray(_LIGHT) / np.linalg.norm(
        _LIGHT))
    pinhole = _image(ds.render_sphere(_SIZE, _SIZE, camera="pinhole", fov=_FOV,
                                      sphere_centre=_CENTRE, light_position=lamp,
                                      **_MATERIAL))
    return {
        "orthographic + directional": (orthographic, fs.Scene(
            _SIZE, _SIZE, fs.Sphere(*_ORTHOGRAPHIC_SPHERE),
            light=fs.Directional(_LIGHT))),
        "pinhole + point": (pinhole, fs.Scene(
            _SIZE, _SIZE, fs.SphereAt(_CENTRE), camera=fs.Pinhole(_FOV),
            light=fs.Point(lamp))),
    }


def main():
    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 100
    cases = _cases()
    model = fs.Phong()

    def fit(name):
        image, scene = cases[name]
        return jax.block_until_ready(fs.fit(image, scene, model, supersample=1))

    first, results = {}, {}
    for name in cases:
        started = time.perf_counter()
        results[name] = fit(name)
        first[name] = time.perf_counter() - started
    times = {name: [] for name in cases}
    for _ in range(repeats):
        for name in cases:
            started = time.perf_counter()
            fit(name)
            times[name].append(time.perf_counter() - started)
    medians = {name: statistics.median(values) for name, values in times.items()}
    for name in cases:
        result = results[name]
        print(f"{name}: median {medians[name] * 1e3:.2f} ms, first fit "
              f"{first[name]:.1f} s, pixels {int(result.pixels)}, alpha "
              f"{float(result.material.alpha):.3f}, converged "
              f"{bool(result.converged)}")
    ortho, pin = medians.values()
    print(f"ratio pinhole / orthographic: {pin / ortho:.2f}")
    builds = {}
    for name, (image, scene) in cases.items():
        values = []
        for _ in range(5):
            started = time.perf_counter()
            jax.block_until_ready(pixels._build(scene, model, 1, image.dtype, False))
            values.append(time.perf_counter() - started)
        builds[name] = statistics.median(values)
        print(f"{name}: geometry build (uncached) median {builds[name] * 1e3:.1f} ms")
    ortho, pin = builds.values()
    print(f"geometry ratio pinhole / orthographic: {pin / ortho:.2f}")


if __name__ == "__main__":
    main()
