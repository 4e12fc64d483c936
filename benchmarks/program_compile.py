"""Seconds to compile a fit's programs: the fit program, and the small programs of the
geometry check and of the bound on alpha, which a fit compiles only where it asks
them.

    python benchmarks/program_compile.py [--runs 3]

Each run is a fresh process that makes three fits, each of a shape of its own: the
bench's headline fit (256×256 Phong); a GGX rough plastic fitted with Blinn (128 px,
16-bit, `tests/test_geometry_check.py`'s: only the robust error keeps it from
converging, so it asks the geometry check); and Phong α = 5000 behind a 1.5 px blur
(96 px, `tests/test_resolution.py`'s: the image does not resolve it, so it asks the
bound). Compilations are read from JAX's public monitoring events; printed are the
medians over the runs of a fit program's mean and of each small program's.
"""

import argparse
import collections
import json
import statistics
import subprocess
import sys

_EVENT = "/jax/core/compile/backend_compile_duration"


def run_once() -> dict:
    import os

    os.environ["FITSHADE_NO_CACHE"] = "1"
    import jax.monitoring
    import numpy as np

    import data_synth as ds
    import fitshade as fs
    from fitshade.bench import cases, headline

    seconds, counts = collections.Counter(), collections.Counter()

    def listen(event, duration, **kwargs):
        if event == _EVENT:
            seconds[kwargs.get("fun_name")] += duration
            counts[kwargs.get("fun_name")] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    case = headline.HEADLINE
    image, exclude = cases.target(case)
    fits = [fs.fit(image, cases.scene(case), fs.Phong(), exclude=exclude)]
    # A GGX rough plastic fitted with Blinn, 16-bit (tests/test_geometry_check.py).
    size, sphere, light = 128, (64.3, 63.8, 57.0), (0.3, 0.4, 1.0)
    ggx = ds.render_foreign(size, size, sphere=sphere, diffuse=(0.3, 0.2, 0.25),
                            specular=0.3, specular_model="trowbridge-reitz",
                            specular_roughness=0.15, ambient=0.02, light=light)
    ggx = (ds.quantise(np.clip(ggx, 0, 1), 16) / 65535.0).astype(np.float32)
    scene = fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(light))
    fits.append(fs.fit(ggx, scene, fs.Blinn(), supersample=1))
    # Phong α = 5000 behind a 1.5 px blur, 4×4 supersampled (tests/test_resolution.py).
    size, sphere, light, fine = 96, (48.0, 48.0, 40.0), (0.3, 0.25, 1.0), 4
    narrow = ds.render_sphere(width=size * fine, height=size * fine,
                              sphere=tuple(v * fine for v in sphere), model="phong",
                              alpha=5000.0, light=light, specular=0.8,
                              diffuse=(0.4, 0.3, 0.25), ambient=0.02)
    narrow = ds.gaussian_blur(narrow, 1.5 * fine)
    narrow = narrow.reshape(size, fine, size, fine, 3).mean(axis=(1, 3))
    narrow = ds.add_noise(narrow, 2e-3, 0).astype(np.float32)
    scene = fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(light))
    fits.append(fs.fit(narrow, scene, fs.Phong(),
                       response=fs.PixelResponse(1, blur=1.5)))
    mean = {name: seconds[name] / counts[name] for name in seconds}
    return dict(seconds=mean, counts=dict(counts),
                reasons=[fs.reason_name(r.reason) for r in fits],
                bound=float(fits[-1].alpha_lower_bound))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    runs = []
    for _ in range(args.runs):
        out = subprocess.run([sys.executable, __file__, "--worker"], check=True,
                             capture_output=True, text=True).stdout
        runs.append(json.loads(out.strip().splitlines()[-1]))
    print(f"verdicts: {runs[0]['reasons']} (bound {runs[0]['bound']:.0f})")
    for name, label in (("jit(fit_program)", "a fit program"),
                        ("jit(_check_at)", "geometry check"),
                        ("jit(_bound_at)", "bound on alpha")):
        values = [r["seconds"].get(name, 0.0) for r in runs]
        print(f"  {label:16s} {statistics.median(values):5.2f} s  "
              f"({', '.join(f'{v:.2f}' for v in values)}; "
              f"{runs[0]['counts'].get(name, 0)} compiled per run)")


if __name__ == "__main__":
    if sys.argv[1:] == ["--worker"]:
        print(json.dumps(run_once()))
    else:
        main()
