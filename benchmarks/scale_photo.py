"""`fitshade fit` on a photo-sized image against a 256×256 one, whole processes side by
side: wall time, peak memory, and alpha with its standard error.

    python benchmarks/scale_photo.py [--size 4000x3000] [--full]

Both images are anti-aliased (2×2 samples a pixel) 8-bit sRGB Phong spheres
(alpha = 30) with noise, and are fitted with everything found from the image
(sphere, light, pixel sampling), as `fitshade fit IMAGE` does. Each is fitted
twice and the second run is timed (caches filled by the first, as for a user's
second image of that size). The photo is fitted on binned pixels (`--bin auto`);
`--full` also fits it at full resolution (`--bin 1`: minutes, gigabytes), to show
that alpha moves by less than its standard error.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

import data_synth as ds

ALPHA = 30.0
SCENE = dict(alpha=ALPHA, specular=0.5, diffuse=(0.5, 0.3, 0.2), ambient=0.02,
             light=(-0.3, 0.4, 1.0), background=0.05, supersample=2)
_STRIP = 200  # rows rendered at a time, to bound the reference renderer's memory

# Runs a command and prints its wall time and its peak resident memory.
_MEASURED = """
import resource, subprocess, sys, time
start = time.perf_counter()
done = subprocess.run(sys.argv[1:], stdout=subprocess.PIPE, text=True)
seconds = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
print(seconds, peak, done.returncode)
print(done.stdout, end="")
"""


def write_sphere(path: str, width: int, height: int) -> None:
    """A noisy 8-bit sRGB sphere of radius 0.45 × the shorter side, centred."""
    radius = 0.45 * min(width, height)
    codes = np.empty((height, width, 3), np.uint8)
    for top in range(0, height, _STRIP):
        rows = min(_STRIP, height - top)
        strip = ds.render_sphere(width, rows,
                                 sphere=(width / 2, height / 2 - top, radius), **SCENE)
        strip = ds.add_noise(strip, 0.01, seed=top)
        codes[top:top + rows] = ds.quantise(ds.srgb_encode(np.clip(strip, 0, 1)), 8)
    ds.write_png(path, codes)


def measured(command, env) -> tuple[float, int, dict]:
    """`(seconds, peak bytes, the JSON record)` of one `fitshade fit --json` run."""
    out = subprocess.run([sys.executable, "-c", _MEASURED, *command], env=env,
                         check=True, capture_output=True, text=True).stdout
    head, record = out.split("\n", 1)
    seconds, peak, status = head.split()
    if int(status) not in (0, 3):
        raise SystemExit(f"{command}: exit status {status}")
    return float(seconds), int(peak), json.loads(record.splitlines()[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="4000x3000")
    parser.add_argument("--full", action="store_true")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    fit = [sys.executable, "-m", "fitshade", "fit", "--json"]
    with tempfile.TemporaryDirectory() as work:
        env = dict(os.environ, XDG_CACHE_HOME=os.path.join(work, "cache"))
        env.pop("FITSHADE_NO_CACHE", None)
        small, photo = (os.path.join(work, name) for name in ("s.png", "photo.png"))
        write_sphere(small, 256, 256)
        write_sphere(photo, width, height)
        rows = {}
        for name, command in (("256x256", [*fit, small]),
                              (f"{width}x{height}, binned", [*fit, photo])):
            measured(command, env)
            rows[name] = measured(command, env)
        if args.full:
            command = [*fit, photo, "--bin", "1"]
            measured(command, env)
            rows[f"{width}x{height}, every pixel"] = measured(command, env)
    base = rows["256x256"][0]
    print(f"whole process, second run of each (true alpha {ALPHA:g}):")
    for name, (seconds, peak, record) in rows.items():
        print(f"  {name:26s} {seconds:6.2f} s  {seconds / base:4.2f}x  peak "
              f"{peak / 2**30:4.2f} GiB  alpha {record['alpha']:.4f} +/- "
              f"{record['alpha_stderr']:.4f}  binned {record.get('binned', 1)}  "
              f"K {record['supersample']}  converged {record['converged']}")
    full = rows.get(f"{width}x{height}, every pixel")
    if full is not None:
        binned = rows[f"{width}x{height}, binned"][2]
        move = abs(binned["alpha"] - full[2]["alpha"])
        print(f"  binning moves alpha by {move:.4f}, "
              f"{move / full[2]['alpha_stderr']:.2f} standard errors")


if __name__ == "__main__":
    main()
