"""`fitshade demo`: render a sphere, fit both models to it, write a picture."""

import math
import os
import time

from ..detect import estimate_light, find_sphere
from ..images import ImageError, read_image, write_image
from .errors import EXIT_OK, EXIT_UNCONVERGED, Failure
from .jax_setup import configure_jax
from .output import check_output, say
from .prepare import AUTO_MARGIN
from .records import fmt

DEMO_SIZE = 192
DEMO_ALPHA = 40.0
DEMO_SPECULAR = (0.6, 0.45, 0.3)
DEMO_DIFFUSE = (0.15, 0.25, 0.45)
DEMO_AMBIENT = 0.1  # times kd
DEMO_LIGHT = (-0.3, 0.4, 1.0)


def demo_command(args) -> int:
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise Failure("--out", f"{args.out} is a file; --out names the folder the "
                      "picture is written to")
    out = os.path.join(args.out, "fitshade-demo.png")
    check_output(out, "--out")
    configure_jax(args.no_cache)
    import tempfile

    import numpy as np

    import fitshade as fs

    size = DEMO_SIZE
    sphere = (size / 2, size / 2, 0.45 * size)
    kd = np.asarray(DEMO_DIFFUSE)
    truth = fs.Material(DEMO_ALPHA, specular=DEMO_SPECULAR, diffuse=kd,
                        ambient=DEMO_AMBIENT * kd)
    scene = fs.Scene(size, size, fs.Sphere(*sphere),
                     light=fs.Directional(DEMO_LIGHT))
    rendered = np.asarray(fs.render(scene, truth, fs.Phong(), supersample=4))
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "sphere.png")
        write_image(path, rendered, bits=8, colorspace="srgb")
        loaded = read_image(path)
    target = loaded.linear
    found = find_sphere(target)
    light0 = estimate_light(target, found, clipped=loaded.clipped)
    cx, cy, r = found
    x = np.arange(size) + 0.5 - cx
    y = np.arange(size) + 0.5 - cy
    exclude = loaded.clipped | (np.hypot(x[None, :], y[:, None]) > r - AUTO_MARGIN)
    fit_scene = fs.Scene(size, size, fs.Sphere(*found), light=fs.Directional(light0))
    fits = {}
    for name, model in (("phong", fs.Phong()), ("blinn", fs.Blinn())):
        started = time.perf_counter()
        result = fs.fit(target, fit_scene, model, free=fs.Free(light=True),
                        exclude=exclude)
        fits[name] = (model, result, time.perf_counter() - started)

    light = np.asarray(DEMO_LIGHT) / np.linalg.norm(DEMO_LIGHT)
    theta = math.degrees(math.acos(light[2]))
    say(f"fitshade demo: a Phong sphere, {size}x{size}, alpha {DEMO_ALPHA:g}, "
          f"light {fmt(light, 2)} ({theta:.1f} deg from the viewer),\n"
          f"  saved as 8-bit sRGB PNG and read back; found sphere {fmt(found, 2)} "
          f"(true {fmt(sphere, 2)})")
    say(f"  {'':14s}{'alpha':>9s}   {'specular':18s} {'light':20s} rms")
    say(f"  {'true  phong':14s}{DEMO_ALPHA:9.2f}   {fmt(DEMO_SPECULAR):18s} "
          f"{fmt(light)}")
    panels = [target]
    for name, (model, result, seconds) in fits.items():
        m = result.material
        flag = "" if bool(result.converged) else "  (not converged)"
        say(f"  {'fit   ' + name:14s}{float(m.alpha):9.2f}   "
              f"{fmt(np.asarray(m.specular)):18s} {fmt(np.asarray(result.light)):20s}"
              f" {float(result.rms):.2g}  {seconds:.1f} s{flag}")
        fitted = fs.Scene(size, size, fs.Sphere(*found),
                          light=fs.Directional(result.light))
        panels.append(np.asarray(fs.render(fitted, m, model, supersample=4)))
    blinn_alpha = float(fits["blinn"][1].material.alpha)
    law = 4 * math.cos(math.radians(theta) / 2)
    say(f"  equivalent Blinn alpha: {blinn_alpha:.4g} (fitted); "
          f"4*cos(theta/2) law {law * DEMO_ALPHA:.4g}; folklore 4x "
          f"{4 * DEMO_ALPHA:.4g}")
    # Where the two lobes differ, free of the target's 8-bit quantisation noise.
    difference = np.abs(panels[2] - panels[1]) * 10
    picture = side_by_side(panels + [difference])
    try:
        write_image(out, picture, bits=8, colorspace="srgb")
    except ImageError as exc:
        raise Failure("", str(exc)) from None
    say(f"wrote {out}: target | Phong fit | Blinn fit | |Blinn - Phong| x10")
    converged = all(bool(f[1].converged) for f in fits.values())
    return EXIT_OK if converged else EXIT_UNCONVERGED


def side_by_side(panels, gap=4, shade=0.02):
    import numpy as np

    height = panels[0].shape[0]
    spacer = np.full((height, gap, 3), shade)
    row = []
    for k, panel in enumerate(panels):
        if k:
            row.append(spacer)
        row.append(np.clip(panel, 0, 1))
    return np.concatenate(row, axis=1)

