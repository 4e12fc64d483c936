"""`fitshade fit DIR` on many 64×64 16-bit PNGs against a SciPy loop, whole processes,
side by side in one run; and the PNG decoders the command could use.

    python benchmarks/scale_files.py [--counts 3000 10000] [--peer-files 1000]

For each count a folder of point-sampled noisy balls (sphere and light given, as
for a batch of renders of one scene) is fitted by `fitshade fit DIR --json -o`,
after one run on a few files that fills the caches (a user's second run). The
SciPy loop is what a user would otherwise write: one process that reads each file
(OpenCV, 16 bit kept) and fits it with `scipy.optimize.least_squares` and an
analytic Jacobian (`fitshade.bench.peer`), the geometry computed once. Its cost
per file is constant, so it is timed on `--peer-files` files and extended to each
count: its whole process on those files, plus its loop's time per file for each
further file (its start-up counted once, as for fitshade). The rate after start-up
is the slope between the two largest counts; the start-up floor is what is left at
zero files.
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import data_synth as ds

SIZE = 64
SPHERE = (32.0, 32.0, 28.0)
LIGHT = (-0.3, 0.4, 1.0)
ALPHA = 30.0

_PEER = """
import sys, time, glob
import cv2, numpy as np
from fitshade.bench import peer
from fitshade.images import srgb_decode
files = sorted(glob.glob(sys.argv[1] + "/*.png"))[:int(sys.argv[2])]
geometry = peer.geometry(64, 64, (32.0, 32.0, 28.0), (-0.3, 0.4, 1.0), "phong")
alphas = []
start = time.perf_counter()
for path in files:
    codes = cv2.imread(path, cv2.IMREAD_UNCHANGED)[..., ::-1]
    image = srgb_decode(codes / 65535.0)
    alphas.append(peer.fit(image, geometry).alpha)
print(len(files), float(np.median(alphas)), time.perf_counter() - start)
"""


def write_balls(folder: str, count: int) -> None:
    """`count` noisy 16-bit sRGB renders of one scene (one render, new noise each)."""
    os.makedirs(folder, exist_ok=True)
    clean = ds.render_sphere(SIZE, SIZE, sphere=SPHERE, alpha=ALPHA, specular=0.5,
                             diffuse=(0.5, 0.3, 0.2), ambient=0.02, light=LIGHT,
                             supersample=1)
    try:
        import cv2
    except ImportError:
        cv2 = None
    rng = np.random.default_rng(0)
    for k in range(count):
        noisy = np.clip(clean + rng.normal(0, 0.005, clean.shape), 0, 1)
        codes = ds.quantise(ds.srgb_encode(noisy), 16)
        path = os.path.join(folder, f"ball{k:05d}.png")
        if cv2 is not None:
            cv2.imwrite(path, codes[..., ::-1])
        else:
            ds.write_png(path, codes)


def seconds(command, env) -> float:
    start = time.perf_counter()
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def peer_seconds(folder, files, env) -> tuple[float, float]:
    """The SciPy loop's whole process on `files` files, and its loop's seconds
    per file."""
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", _PEER, folder, str(files)], env=env,
                          check=True, capture_output=True, text=True)
    whole = time.perf_counter() - start
    loop = float(done.stdout.split()[-1])
    return whole, loop / files


def decoders(folder: str, count: int = 500) -> None:
    """Files per second of each PNG decoder on the same 16-bit files, one thread."""
    names = sorted(os.listdir(folder))[:count]
    data = [open(os.path.join(folder, n), "rb").read() for n in names]
    readers = {}
    try:
        import cv2

        readers["OpenCV (libpng), the fast-png extra"] = lambda d: cv2.imdecode(
            np.frombuffer(d, np.uint8), cv2.IMREAD_UNCHANGED)
    except ImportError:
        pass
    import imageio.v3 as iio
    import png

    readers["imageio (Pillow)"] = lambda d: iio.imread(d, extension=".png")
    readers["pypng (pure Python), the fallback"] = lambda d: np.vstack(
        list(png.Reader(bytes=d).read()[2]))
    print(f"PNG decoders, {len(data)} 16-bit RGB {SIZE}x{SIZE} files, one thread:")
    for name, read in readers.items():
        start = time.perf_counter()
        out = [read(d) for d in data]
        rate = len(data) / (time.perf_counter() - start)
        print(f"  {name:38s} {rate:7.0f} files/s, gives {out[0].dtype}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[3000, 10000])
    parser.add_argument("--peer-files", type=int, default=1000)
    args = parser.parse_args()
    counts = sorted(args.counts)
    python = sys.executable
    given = ["--sphere", ",".join(map(str, SPHERE)), "--light",
             ",".join(map(str, LIGHT))]
    with tempfile.TemporaryDirectory() as work:
        env = dict(os.environ, XDG_CACHE_HOME=os.path.join(work, "cache"))
        env.pop("FITSHADE_NO_CACHE", None)
        folder = os.path.join(work, "balls")
        write_balls(folder, counts[-1])
        names = sorted(os.listdir(folder))
        out = os.path.join(work, "fits.jsonl")
        # Fills the caches for every group size the command uses.
        warm = os.path.join(work, "warm.txt")
        with open(warm, "w") as file:
            file.write("\n".join(os.path.join(folder, n) for n in names[:300]))
        seconds([python, "-m", "fitshade", "fit", "--files-from", warm, *given,
                 "--json", "-o", out], env)
        timed = {}
        for count in counts:
            listing = os.path.join(work, f"list{count}.txt")
            with open(listing, "w") as file:
                file.write("\n".join(os.path.join(folder, n) for n in names[:count]))
            timed[count] = seconds([python, "-m", "fitshade", "fit", "--files-from",
                                    listing, *given, "--json", "-o", out], env)
        peer_files = min(args.peer_files, counts[-1])
        peer, per_file = peer_seconds(folder, peer_files, env)
        decoders(folder)
    print(f"\nwhole processes, {SIZE}x{SIZE} 16-bit PNGs (the SciPy loop timed on "
          f"{peer_files} files, {per_file * 1e3:.1f} ms a file, extended):")
    for count, value in timed.items():
        scipy_loop = peer + per_file * (count - peer_files)
        print(f"  {count:6d} files: fitshade {value:7.2f} s ({count / value:6.0f} "
              f"files/s), SciPy loop {scipy_loop:7.1f} s: {scipy_loop / value:5.1f}x "
              f"faster")
    if len(counts) > 1:
        low, high = counts[-2], counts[-1]
        rate = (high - low) / (timed[high] - timed[low])
        floor = timed[low] - low / rate
        print(f"  after start-up: {rate:.0f} fits/s (between {low} and {high} files); "
              f"start-up floor {floor:.2f} s")


if __name__ == "__main__":
    main()
