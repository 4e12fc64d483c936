"""The `fitshade` command line: the only place where strings become objects.

Arguments are parsed and every input is checked before JAX is imported, so bad
usage fails in a fraction of a second and `--help` is instant. Every error is one
line on stderr, `fitshade: <file or flag>: <problem>`, with exit status 2; a fit that
ran but did not converge (or whose exponent the image does not determine) gives 3.
`main(argv)` returns the status instead of exiting, so tests can call it in-process.
"""

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time

from . import __version__
from .detect import DetectionError, estimate_light, find_sphere
from .images import (
    SUPPORTED_WRITE,
    ImageError,
    LoadedImage,
    read_image,
    write_image,
)

MODELS = ("phong", "blinn")
SOLVERS = ("dogleg", "lm", "gauss-newton", "bfgs", "nelder-mead")
_MIN_SIDE = 8  # pixels; smaller images cannot show a sphere worth fitting
_MIN_RADIUS = 3.0
_MIN_PIXELS = 20  # usable sphere pixels a fit needs
_AUTO_MARGIN = 1.5  # px left out inside a detected outline, for its uncertainty
_BATCH = 32  # images of one scene fitted together (one compilation per size)

# Options whose value may start with a minus sign (`--light -0.3,0.4,1`); filled in
# as the parser is built.
_VALUE_OPTIONS: set[str] = set()
_NEGATIVE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


class _Failure(Exception):
    """A problem to report as `fitshade: <where>: <problem>` (exit status 2)."""

    def __init__(self, where, problem):
        super().__init__(f"{where}: {problem}" if where else problem)


class _Exit(Exception):
    """argparse finished (`--help`, `--version`) with this status."""

    def __init__(self, status):
        super().__init__(status)
        self.status = status


# ------------------------------------------------------------------ argument types


def _numbers(text, count, what):
    parts = [part.strip() for part in str(text).split(",")]
    if len(parts) not in count:
        want = " or ".join(str(c) for c in count)
        raise argparse.ArgumentTypeError(
            f"expected {want} comma-separated numbers {what}, got {text!r}"
        )
    try:
        values = tuple(float(part) for part in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers {what}, got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"numbers must be finite, got {text!r}")
    return values


def _direction(text):
    vector = _numbers(text, (3,), "X,Y,Z")
    if not any(vector):
        raise argparse.ArgumentTypeError("the zero vector has no direction")
    return vector


def _light(text):
    return "auto" if text == "auto" else _direction(text)


def _sphere_values(text):
    sphere = _numbers(text, (3,), "CX,CY,R")
    if sphere[2] <= 0:
        raise argparse.ArgumentTypeError(f"radius must be > 0, got {sphere[2]:g}")
    return sphere


def _sphere(text):
    return "auto" if text == "auto" else _sphere_values(text)


def _colour(text):
    values = _numbers(text, (1, 3), "(S or R,G,B)")
    if min(values) < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return values * 3 if len(values) == 1 else values


def _non_negative(text):
    (value,) = _numbers(text, (1,), "")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _exponent(text):
    (value,) = _numbers(text, (1,), "")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _angle(text):
    (value,) = _numbers(text, (1,), "")
    if not 0 <= value < 90:
        raise argparse.ArgumentTypeError(
            f"must be at least 0 and below 90 degrees, got {text!r}"
        )
    return value


def _size(text):
    match = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+)\s*)?", str(text))
    if not match:
        raise argparse.ArgumentTypeError(f"expected W or WxH in pixels, got {text!r}")
    width = int(match.group(1))
    height = int(match.group(2) or width)
    if not (_MIN_SIDE <= width <= 16384 and _MIN_SIDE <= height <= 16384):
        raise argparse.ArgumentTypeError(
            f"sides must be {_MIN_SIDE} to 16384 pixels, got {width}x{height}"
        )
    return width, height


def _count(low, high):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a whole number, got {text!r}"
            ) from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"must be {low} to {high}, got {value}"
            )
        return value

    return parse


# ------------------------------------------------------------------------- parser


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=30)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors raised, not printed and exited."""

    def error(self, message):
        raise _Failure(*_where(message))

    def exit(self, status=0, message=None):
        if message:
            sys.stderr.write(message)
        raise _Exit(status)


def _where(message):
    """argparse's message as `(where, problem)`."""
    match = re.fullmatch(r"argument ([^:]+): (.*)", message)
    if match:
        names, problem = match.groups()
        where = next((n for n in names.split("/") if n.startswith("--")),
                     names.split("/")[0])
        if where == "COMMAND":
            where = ""
            problem = problem.replace("invalid choice", "unknown command")
        choice = re.fullmatch(r"invalid choice: (.*) \(choose from (.*)\)", problem)
        if choice:
            options = choice.group(2).replace("'", "")
            problem = f"unknown value {choice.group(1)} (choose from {options})"
        if problem == "expected one argument":
            problem = "needs a value"
        return where, problem
    match = re.fullmatch(r"the following arguments are required: (.*)", message)
    if match:
        first = match.group(1).split(", ")[0]
        where = next((n for n in first.split("/") if n.startswith("--")), first)
        return where, "is required"
    match = re.fullmatch(r"unrecognized arguments: (.*)", message)
    if match:
        first = match.group(1).split()[0]
        kind = "unknown option" if first.startswith("-") else "unexpected argument"
        return first, f"{kind} (see --help)"
    return "", message


def _add(parser, *names, **kwargs):
    """`add_argument`, remembering options that take a value."""
    action = parser.add_argument(*names, **kwargs)
    if action.option_strings and action.nargs is None and kwargs.get(
        "action"
    ) in (None, "store"):
        _VALUE_OPTIONS.update(action.option_strings)
    return action


_DESCRIPTION = """\
Phong and Blinn specular models: render shiny spheres, recover shininess (the
exponent alpha) and specular colour from images of spheres, and convert exponents
between the two models.

Conventions: eye space as in OpenGL (+x right, +y up, +z towards the viewer); the
camera is orthographic, so the view direction is (0, 0, 1). A light X,Y,Z is the
direction from the surface towards a directional light (any length). Image
coordinates are pixels, x right and y down, pixel centres at (column + 0.5,
row + 0.5); a sphere CX,CY,R is its outline's centre and radius in those units.
Colours are linear radiance.
"""

_EPILOG = """\
commands:
  demo      render a sphere, fit both models to it, write fitshade-demo.png
  render    render a Phong or Blinn sphere to a PNG or OpenEXR file
  fit       recover alpha and the colours from images of spheres
  convert   the Blinn exponent that matches a Phong one, and back
  bench     speed and accuracy of the solvers

examples:
  fitshade demo
  fitshade render -o ball.png --alpha 40 --specular 0.6,0.5,0.3
  fitshade fit ball.png
  fitshade convert --alpha 20 --light-angle 30

exit status: 0 success; 2 bad usage or bad input (one line on stderr naming the
file or flag); 3 a fit ran but did not converge or alpha is not identifiable.
Run 'fitshade COMMAND --help' for a command's options.
"""

_FIT_DESCRIPTION = """\
Fit the specular exponent alpha, the specular, diffuse and ambient colours and
(with --light auto) the light direction to each image of a sphere.

The image model is, per linear pixel on the sphere,
  ambient + diffuse*max(N.L, 0) + specular*lobe,
with Phong's lobe max(R.V, 0)^alpha or Blinn's max(N.H, 0)^alpha, and no specular
term where N.L <= 0. Reported colours are radiance: specular and diffuse are ks and
kd times the light colour, ambient is the ambient radiance.

Inputs: PNG (8 or 16 bit, read at full precision; greyscale as grey RGB) and
OpenEXR (linear float). With --colorspace auto a PNG's sRGB or gAMA chunk decides
(gAMA 1.0 means linear, no chunk means sRGB); OpenEXR is linear. An alpha channel
is a coverage mask: pixels with alpha < 1 do not enter the fit. Pixels clipped at
the top code value (any channel) and pixels on the sphere's outline do not either.
The sphere must lie wholly inside the image, on a uniform background.
"""

_FIT_EPILOG = """\
output: a summary per image, or with --json one JSON object per line (JSON
Lines) with the fields image, model, alpha, alpha_stderr, specular [r,g,b],
diffuse [r,g,b], ambient [r,g,b], light [x,y,z] (unit), sphere [cx,cy,r],
colorspace, rms, converged, identifiable, solver, steps, seconds, and also
specular_stderr, diffuse_stderr, ambient_stderr, pixels, clipped, light_auto,
sphere_auto. -o writes the same JSON Lines to a file (whatever --json says).

exit status: 0 every fit converged; 3 a fit ran but did not converge or alpha is
not identifiable (no highlight visible); 2 bad usage or a bad file (reported on
stderr; the other files are still fitted).

examples:
  fitshade fit ball.png
  fitshade fit shots/*.png --json > fits.jsonl
  fitshade fit ball.png --model blinn --light -0.3,0.4,1 --sphere 128,128,115
  fitshade fit render.exr --solver dogleg -o results.jsonl
"""

_RENDER_DESCRIPTION = """\
Render one sphere under a directional light with the orthographic camera:
  pixel = ambient*diffuse + light_colour*(diffuse*max(N.L, 0) + specular*lobe)
on the sphere and the background colour elsewhere, averaged over K x K samples per
pixel (anti-aliased edges). The file type follows OUT's extension: .png (8 or 16
bit, sRGB or linear) or .exr (linear float; --bits and --colorspace do not apply).
PNG values are clipped to [0, 1].
"""

_RENDER_EPILOG = """\
examples:
  fitshade render -o ball.png
  fitshade render -o ball16.png --bits 16 --colorspace linear --alpha 200
  fitshade render -o blinn.exr --model blinn --alpha 80 --light 0.5,0.5,1
  fitshade render -o wide.png --size 320x200 --sphere 200,90,70 --background 0.2
"""

_CONVERT_DESCRIPTION = """\
The exponent of one model whose lobe best matches the other's, for a light at
--light-angle degrees from the viewer: a least-squares fit of the target lobe (with
a free brightness) to the source lobe over a sphere. Shown beside the folklore rule
(Blinn alpha = 4 x Phong alpha) and the large-alpha law 4*cos(theta/2), with the
rms mismatch of the two lobes (for a lobe peak of 1).
"""

_CONVERT_EPILOG = """\
examples:
  fitshade convert --alpha 20
  fitshade convert --alpha 20 --light-angle 45
  fitshade convert --alpha 150 --from blinn --to phong --json
"""

_DEMO_DESCRIPTION = """\
Render a built-in Phong sphere, save it as an 8-bit sRGB PNG and read it back, find
the sphere and the light in it, fit Phong and Blinn, and print the true and fitted
exponents and specular colours. Writes fitshade-demo.png: target | Phong fit |
Blinn fit | the difference of the two fits x10.
"""


def _cache_option(parser):
    parser.add_argument(
        "--no-cache", action="store_true",
        help="do not keep compiled code and traced fits in $XDG_CACHE_HOME/fitshade "
        "(also FITSHADE_NO_CACHE=1); with them a second run starts seconds sooner",
    )


def _build_parser(bench=False):
    parser = _Parser(
        prog="fitshade", description=_DESCRIPTION, epilog=_EPILOG,
        formatter_class=_Formatter, allow_abbrev=False,
    )
    parser.add_argument("--version", action="version",
                        version=f"fitshade {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = commands.add_parser(
        "demo", help="render, fit and compare on a built-in sphere",
        description=_DEMO_DESCRIPTION, formatter_class=_Formatter,
        allow_abbrev=False,
    )
    _add(demo, "--out", metavar="DIR", default=".",
         help="folder for fitshade-demo.png (default: the current folder)")
    _cache_option(demo)

    render = commands.add_parser(
        "render", help="render a sphere to an image file",
        description=_RENDER_DESCRIPTION, epilog=_RENDER_EPILOG,
        formatter_class=_Formatter, allow_abbrev=False,
    )
    _add(render, "-o", "--out", metavar="OUT", required=True,
         help="the image to write: .png or .exr")
    _add(render, "--model", choices=MODELS, default="phong",
         help="specular lobe (default: phong)")
    _add(render, "--alpha", type=_exponent, default=30.0, metavar="A",
         help="shininess exponent, > 0 (default: 30)")
    _add(render, "--specular", type=_colour, default=(0.5, 0.5, 0.5),
         metavar="S|R,G,B", help="specular reflectance ks (default: 0.5)")
    _add(render, "--diffuse", type=_colour, default=(0.5, 0.3, 0.2),
         metavar="D|R,G,B", help="diffuse reflectance kd (default: 0.5,0.3,0.2)")
    _add(render, "--ambient", type=_non_negative, default=0.05, metavar="A",
         help="ambient light level; the ambient radiance is A*kd (default: 0.05)")
    _add(render, "--light", type=_direction, default=(-0.3, 0.4, 1.0),
         metavar="X,Y,Z",
         help="direction towards the light, eye space (default: -0.3,0.4,1: "
         "upper left, in front)")
    _add(render, "--light-colour", type=_colour, default=(1.0, 1.0, 1.0),
         metavar="R,G,B", help="multiplies diffuse and specular (default: 1,1,1)")
    _add(render, "--size", type=_size, default=(256, 256), metavar="W[xH]",
         help="image size in pixels (default: 256)")
    _add(render, "--sphere", type=_sphere_values, default=None, metavar="CX,CY,R",
         help="outline centre and radius in pixels (default: centred, radius "
         "0.45 x the shorter side)")
    _add(render, "--background", type=_colour, default=(0.0, 0.0, 0.0),
         metavar="R,G,B", help="linear colour around the sphere (default: 0,0,0)")
    _add(render, "--colorspace", choices=("srgb", "linear"), default="srgb",
         help="PNG encoding (default: srgb, the exact IEC 61966-2-1 curve)")
    _add(render, "--bits", type=int, choices=(8, 16), default=8,
         help="PNG bit depth (default: 8)")
    _add(render, "--supersample", type=_count(1, 16), default=4, metavar="K",
         help="K x K samples per pixel (default: 4)")
    _cache_option(render)

    fit = commands.add_parser(
        "fit", help="fit alpha and colours to images of spheres",
        description=_FIT_DESCRIPTION, epilog=_FIT_EPILOG,
        formatter_class=_Formatter, allow_abbrev=False,
    )
    fit.add_argument("images", nargs="+", metavar="IMAGE",
                     help="PNG or OpenEXR files")
    _add(fit, "--model", choices=MODELS + ("auto",), default="phong",
         help="specular lobe to fit (default: phong), or auto: the one the image "
         "supports, by BIC (see the selection field of --json)")
    _add(fit, "--supersample", type=_count(1, 8), default=2, metavar="K",
         help="model each pixel as the mean of KxK samples, as anti-aliased "
         "renders and camera pixels are (default: 2; 1 samples pixel centres, "
         "faster, but reads a narrow highlight as too broad)")
    _add(fit, "--free", choices=("rgb", "grey", "auto"), default="rgb",
         help="colours to fit: rgb (default: RGB specular, diffuse and ambient), "
         "grey (one specular value for all channels), or auto: grey or RGB "
         "specular and ambient free or zero, as the image supports, by BIC")
    _add(fit, "--light", type=_light, default="auto", metavar="X,Y,Z|auto",
         help="direction towards the light, held fixed; or auto (default): "
         "estimated from the highlight or the shading, then fitted with the rest")
    _add(fit, "--sphere", type=_sphere, default="auto", metavar="CX,CY,R|auto",
         help="outline centre and radius in pixels; or auto (default): found "
         "from the silhouette")
    _add(fit, "--colorspace", choices=("auto", "srgb", "linear"), default="auto",
         help="how to decode integer pixels (default: auto, from the file)")
    _add(fit, "--solver", choices=SOLVERS, default="dogleg",
         help="optimistix solver: dogleg (default), lm (Levenberg-Marquardt), "
         "gauss-newton, bfgs, nelder-mead")
    _add(fit, "--max-steps", type=_count(1, 100000), default=256, metavar="N",
         help="solver step limit (default: 256)")
    fit.add_argument("--json", action="store_true",
                     help="print one JSON object per image per line")
    _add(fit, "-o", "--output", metavar="RESULTS",
         help="also write the results as JSON Lines to this file (atomically)")
    _cache_option(fit)

    convert = commands.add_parser(
        "convert", help="convert an exponent between Phong and Blinn",
        description=_CONVERT_DESCRIPTION, epilog=_CONVERT_EPILOG,
        formatter_class=_Formatter, allow_abbrev=False,
    )
    _add(convert, "--alpha", type=_exponent, required=True, metavar="A",
         help="the exponent to convert, > 0")
    _add(convert, "--from", dest="source", choices=MODELS, default="phong",
         help="its model (default: phong)")
    _add(convert, "--to", dest="target", choices=MODELS, default="blinn",
         help="the model to match (default: blinn)")
    _add(convert, "--light-angle", type=_angle, default=0.0, metavar="DEG",
         help="angle between light and viewer in degrees, 0 to < 90 (default: 0)")
    convert.add_argument("--json", action="store_true",
                         help="print the result as one JSON object")
    _cache_option(convert)

    bench_parser = commands.add_parser(
        "bench", help="benchmark the solvers (speed and accuracy charts)",
        description="Benchmark fitshade's solvers: a speed-versus-accuracy chart "
        "and a stability map.", formatter_class=_Formatter, allow_abbrev=False,
    )
    if bench:
        _bench_module().add_arguments(bench_parser)
    return parser


def _bench_module():
    try:
        import fitshade.bench as bench
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("fitshade.bench"):
            raise _Failure("bench", "not available in this installation "
                           "(fitshade.bench is missing)") from None
        raise
    if not (hasattr(bench, "add_arguments") and hasattr(bench, "run")):
        raise _Failure("bench", "not available yet (fitshade.bench is incomplete)")
    return bench


def _join_negative_values(argv):
    """`--light -0.3,0.4,1` as `--light=-0.3,0.4,1`: argparse would take the value
    for an option."""
    joined, i = [], 0
    while i < len(argv):
        token = argv[i]
        if token == "--":
            joined.extend(argv[i:])
            break
        if token in _VALUE_OPTIONS and i + 1 < len(argv) and _NEGATIVE.match(
            argv[i + 1]
        ):
            joined.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        joined.append(token)
        i += 1
    return joined


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    """Run the command line; returns the exit status (0, 2 or 3)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        try:
            return _main(argv)
        except _Exit as done:
            return done.status
        except _Failure as failure:
            _report(str(failure))
            return 2
        except KeyboardInterrupt:
            _report("interrupted")
            return 130
        except BrokenPipeError:
            # The reader went away (`| head`); nothing more to say to it.
            _silence_stdout()
            return 0
    except Exception as exc:  # a bug, not a user's mistake: still one line
        if os.environ.get("FITSHADE_DEBUG"):
            raise
        problem = " ".join(str(exc).split()) or type(exc).__name__
        _report(f"internal error: {type(exc).__name__}: {problem} "
                "(FITSHADE_DEBUG=1 shows the traceback)")
        return 1


def _main(argv) -> int:
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = _build_parser(bench=command == "bench")
    if not argv or command is None and not any(
        a in ("-h", "--help", "--version") for a in argv
    ):
        raise _Failure("", "no command given (choose from demo, render, fit, "
                       "convert, bench; see fitshade --help)")
    args = parser.parse_args(_join_negative_values(argv))
    if args.command == "bench":
        _configure_jax(no_cache=False)
        return int(_bench_module().run(args))
    if args.command == "render":
        return _render_command(args)
    if args.command == "fit":
        return _fit_command(args)
    if args.command == "convert":
        return _convert_command(args)
    return _demo_command(args)


def _report(message):
    sys.stdout.flush()
    sys.stderr.write(f"fitshade: {message}\n")
    sys.stderr.flush()


def _silence_stdout():
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _configure_jax(no_cache):
    """Import JAX, with its persistent compilation cache unless turned off.

    The cache lives in `$XDG_CACHE_HOME/fitshade/jax` (default `~/.cache/...`); a
    second run then loads the fit's compiled code instead of compiling it again.
    Set here, never at library import.
    """
    import jax

    if no_cache or os.environ.get("FITSHADE_NO_CACHE", "") not in ("", "0"):
        return jax
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    folder = os.path.join(base, "fitshade", "jax")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return jax  # an unwritable cache only costs time
    jax.config.update("jax_compilation_cache_dir", folder)
    # Cache even quick compilations: every one of them repeats on each run.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # And the traced fits, so that a second run skips tracing too.
    from . import _exported

    _exported.enable(os.path.join(base, "fitshade", "traced"))
    return jax


def _check_output(path, where, extensions=None):
    """Fail early, before any work, for an output file that cannot be written."""
    if extensions is not None:
        ext = os.path.splitext(path)[1].lower()
        if ext not in extensions:
            kind = ext or "files without an extension"
            raise _Failure(where, f"{path}: cannot write {kind} "
                           f"(use {' or '.join(extensions)})")
    folder = os.path.dirname(path) or "."
    if os.path.isdir(path):
        raise _Failure(where, f"{path} is a folder")
    if not os.path.isdir(folder):
        raise _Failure(where, f"{path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise _Failure(where, f"{path}: folder {folder} is not writable")


def _write_text_atomic(path, text):
    folder, base = os.path.split(path)
    tmp = os.path.join(folder, f".{base}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise _Failure(path, f"cannot write ({exc.strerror or exc})") from None


def _solver(name):
    import lineax as lx
    import optimistix as optx

    from .fitting import default_solver

    if name == "dogleg":
        return default_solver()
    if name == "lm":
        return optx.LevenbergMarquardt(rtol=1e-4, atol=1e-5,
                                       linear_solver=lx.Normal(lx.Cholesky()))
    if name == "gauss-newton":
        # Cholesky on the normal equations, as the default: lineax's automatic
        # choice (QR) calls LAPACK in a way a stored trace cannot keep.
        return optx.GaussNewton(rtol=1e-4, atol=1e-5,
                                linear_solver=lx.Normal(lx.Cholesky()))
    if name == "bfgs":
        return optx.BFGS(rtol=1e-5, atol=1e-6)
    return optx.NelderMead(rtol=1e-5, atol=1e-6)


def _fmt(values, digits=3):
    return ",".join(_num(v, f".{digits}f") for v in values)


def _num(value, spec):
    """`format(value, spec)`, and "nan" for a missing (non-finite) value."""
    return "nan" if value is None else format(value, spec)


def _round(value, digits=7):
    """A JSON-ready float at float32 precision; None for NaN and inf."""
    value = float(value)
    return float(f"{value:.{digits}g}") if math.isfinite(value) else None


# ------------------------------------------------------------------------- render


def _render_command(args) -> int:
    _check_output(args.out, "-o", SUPPORTED_WRITE)
    width, height = args.size
    sphere = args.sphere or (width / 2, height / 2, 0.45 * min(width, height))
    _configure_jax(args.no_cache)
    import numpy as np

    import fitshade as fs

    from .models import model_named

    kd = np.asarray(args.diffuse)
    scene = fs.Scene(
        width, height, fs.Sphere(*sphere), light=fs.Directional(args.light),
        light_colour=args.light_colour, background=args.background,
    )
    material = fs.Material(args.alpha, specular=args.specular, diffuse=kd,
                           ambient=args.ambient * kd)
    image = np.asarray(fs.render(scene, material, model_named(args.model),
                                 supersample=args.supersample))
    if not np.all(np.isfinite(image)):
        raise _Failure("-o", f"{args.out}: the render is not finite")
    try:
        write_image(args.out, image, bits=args.bits, colorspace=args.colorspace)
    except ImageError as exc:
        raise _Failure("", str(exc)) from None
    if args.out.lower().endswith(".exr"):
        kind = "linear OpenEXR"
    else:
        space = "sRGB" if args.colorspace == "srgb" else "linear"
        kind = f"{args.bits}-bit {space} PNG"
        clipped = int(np.count_nonzero(np.any(image > 1, axis=-1)))
        if clipped:
            kind += f", {clipped} pixels clipped at 1"
    print(f"wrote {args.out} ({width}x{height} {kind}; {args.model} alpha "
          f"{args.alpha:g}, sphere {_fmt(sphere, 1)}, light {_fmt(args.light, 2)})")
    return 0


# ---------------------------------------------------------------------------- fit


@dataclasses.dataclass
class _Prepared:
    """One image, read and checked, with its sphere, light and excluded pixels."""

    path: str
    loaded: LoadedImage
    sphere: tuple  # (cx, cy, r) in pixels
    light: tuple  # unit (x, y, z): given, or the estimate the fit starts from
    exclude: object  # (H, W) bool: clipped, partly covered, near a found outline
    clipped: int  # clipped pixels on the sphere
    started: float  # perf_counter when reading began


def _prepare(path, args) -> _Prepared:
    import numpy as np

    started = time.perf_counter()
    try:
        loaded = read_image(path, args.colorspace)
    except ImageError as exc:
        raise _Failure("", str(exc)) from None
    height, width = loaded.shape
    if min(width, height) < _MIN_SIDE:
        raise _Failure(path, f"image is too small to hold a sphere ({width}x{height})")
    image = loaded.linear
    if float(image.max()) <= 0:
        raise _Failure(path, "image is all black")
    if np.all(loaded.clipped):
        raise _Failure(path, "image is all white (every pixel is saturated)")
    exclude = loaded.clipped.copy()
    if loaded.coverage is not None:
        exclude |= loaded.coverage < 1
    if args.sphere == "auto":
        try:
            sphere = find_sphere(image, coverage=loaded.coverage)
        except DetectionError as exc:
            raise _Failure(path, str(exc)) from None
    else:
        sphere = args.sphere
        _check_inside(path, sphere, width, height)
    cx, cy, r = sphere
    x = np.arange(width) + 0.5 - cx
    y = np.arange(height) + 0.5 - cy
    distance = np.hypot(x[None, :], y[:, None])
    if args.sphere == "auto":
        # The detected outline is good to a few tenths of a pixel; stay clear of it.
        exclude |= distance > r - _AUTO_MARGIN
    on_sphere = distance < r - 1
    usable = int(np.count_nonzero(on_sphere & ~exclude))
    if usable < _MIN_PIXELS:
        clipped = int(np.count_nonzero(on_sphere & loaded.clipped))
        why = f", {clipped} of them clipped" if clipped else ""
        raise _Failure(path, f"too few usable pixels on the sphere ({usable}{why})")
    if args.light == "auto":
        try:
            light = estimate_light(image, sphere, clipped=loaded.clipped)
        except DetectionError as exc:
            raise _Failure(path, str(exc)) from None
    else:
        norm = math.sqrt(sum(c * c for c in args.light))
        light = tuple(c / norm for c in args.light)
    clipped = int(np.count_nonzero(on_sphere & loaded.clipped))
    return _Prepared(path, loaded, tuple(sphere), light, exclude, clipped, started)


def _check_inside(path, sphere, width, height):
    cx, cy, r = sphere
    if r < _MIN_RADIUS:
        raise _Failure(path, f"--sphere radius {r:g} is too small (at least "
                       f"{_MIN_RADIUS:g} px)")
    if cx + r <= 0 or cy + r <= 0 or cx - r >= width or cy - r >= height:
        raise _Failure(path, f"--sphere {_fmt(sphere, 1)} lies outside the "
                       f"{width}x{height} image")
    tol = 0.5
    if cx - r < -tol or cy - r < -tol or cx + r > width + tol or cy + r > height + tol:
        raise _Failure(path, f"--sphere {_fmt(sphere, 1)} reaches outside the "
                       f"{width}x{height} image")


class _Progress:
    """A one-line progress bar on stderr, only on a terminal."""

    def __init__(self, total, enabled):
        self.total = total
        self.enabled = enabled and total > 1
        self.done = 0
        self.shown = False

    def show(self, name):
        if not self.enabled:
            return
        width = 24
        filled = round(width * self.done / self.total)
        bar = "#" * filled + "." * (width - filled)
        label = os.path.basename(name)[-40:]
        sys.stderr.write(f"\r\033[K[{bar}] {self.done}/{self.total} {label}")
        sys.stderr.flush()
        self.shown = True

    def clear(self):
        if self.shown:
            sys.stderr.write("\r\033[K")
            sys.stderr.flush()
            self.shown = False


def _fit_command(args) -> int:
    if args.output is not None:
        _check_output(args.output, "-o")
    stdout_tty = sys.stdout.isatty()
    progress = _Progress(
        len(args.images),
        sys.stderr.isatty() and not (args.json and not stdout_tty),
    )
    context = None  # JAX objects, made when the first image is ready
    records, bad, unconverged = [], 0, 0
    pending: list[_Prepared] = []

    def flush():
        nonlocal unconverged, bad
        if not pending:
            return
        try:
            fitted = list(_fit_group(pending, args, context))
        except (ValueError, TypeError, RuntimeError) as exc:
            # The library refused or failed on these images: report each, go on.
            progress.clear()
            problem = " ".join(str(exc).split()) or type(exc).__name__
            for prepared in pending:
                _report(f"{prepared.path}: the fit failed ({problem})")
            bad += len(pending)
            progress.done += len(pending)
            pending.clear()
            return
        for record in fitted:
            progress.clear()
            records.append(record)
            if not (record["converged"] and record["identifiable"]):
                unconverged += 1
            if args.json:
                print(json.dumps(record), flush=True)
            else:
                print(_summary(record), flush=True)
            progress.done += 1
        pending.clear()

    for path in args.images:
        progress.show(path)
        try:
            prepared = _prepare(path, args)
        except _Failure as failure:
            progress.clear()
            _report(str(failure))
            bad += 1
            progress.done += 1
            continue
        if context is None:
            context = _fit_context(args)
        # Images of one scene (a given sphere and light) are fitted together.
        if pending and not _same_scene(pending[0], prepared, args):
            flush()
        pending.append(prepared)
        if len(pending) == _BATCH or not _batchable(args):
            flush()
    flush()
    progress.clear()
    if args.output is not None and records:
        _write_text_atomic(
            args.output, "".join(json.dumps(r) + "\n" for r in records)
        )
    if bad:
        return 2
    return 3 if unconverged else 0


def _batchable(args):
    return (args.sphere != "auto" and args.light != "auto"
            and "auto" not in (args.model, args.free))


def _same_scene(a, b, args):
    return _batchable(args) and a.loaded.shape == b.loaded.shape


def _fit_context(args):
    _configure_jax(args.no_cache)
    import fitshade as fs

    from .models import model_named

    specular = "grey" if args.free == "grey" else "rgb"
    return dict(
        fs=fs, solver=_solver(args.solver),
        model=None if args.model == "auto" else model_named(args.model),
        free=fs.Free(specular=specular, light=args.light == "auto"),
    )


def _fit_group(group, args, context):
    """Fit images of one scene; yields one record per image, in order."""
    import numpy as np

    fs = context["fs"]
    first = group[0]
    height, width = first.loaded.shape
    scene = fs.Scene(width, height, fs.Sphere(*first.sphere),
                     light=fs.Directional(first.light))
    if "auto" in (args.model, args.free):
        yield from _select_group(group, args, context, scene)
        return
    options = dict(solver=context["solver"], free=context["free"],
                   max_steps=args.max_steps, supersample=args.supersample)
    started = time.perf_counter()
    if len(group) == 1:
        result = fs.fit(first.loaded.linear, scene, context["model"],
                        exclude=first.exclude, **options)
        results = [result]
    else:
        # A fixed batch size keeps it to one compilation; padding repeats the last.
        size = _BATCH if len(group) > _BATCH // 2 else len(group)
        images = [p.loaded.linear for p in group]
        excludes = [p.exclude for p in group]
        images += [images[-1]] * (size - len(group))
        excludes += [excludes[-1]] * (size - len(group))
        batch = fs.fit_batch(np.stack(images), scene, context["model"],
                             exclude=np.stack(excludes), **options)
        import jax

        results = [jax.tree_util.tree_map(lambda leaf, k=k: leaf[k], batch)
                   for k in range(len(group))]
    elapsed = time.perf_counter() - started
    for prepared, result in zip(group, results):
        own = elapsed / len(group) + (started - prepared.started if len(group) == 1
                                      else 0.0)
        yield _record(prepared, result, args, own)


def _select_group(group, args, context, scene):
    """`--model auto` / `--free auto`: score every candidate, fit the chosen one."""
    from .selection import freedoms, select, to_json

    fs = context["fs"]
    models = ((fs.Phong(), fs.Blinn()) if args.model == "auto"
              else (context["model"],))
    free = (freedoms(light=args.light == "auto") if args.free == "auto"
            else context["free"])
    for prepared in group:
        selection = select(prepared.loaded.linear, scene, models=models, free=free,
                           exclude=prepared.exclude, solver=context["solver"],
                           max_steps=args.max_steps, supersample=args.supersample)
        seconds = time.perf_counter() - prepared.started
        record = _record(prepared, selection.fit, args, seconds)
        best = selection.best
        record["model"] = best.name
        record["free"] = dict(specular=best.free.specular,
                              diffuse=best.free.diffuse, ambient=best.free.ambient)
        record["selection"] = to_json(selection)
        yield record


def _record(prepared, result, args, seconds):
    import numpy as np

    material, stderr = result.material, result.stderr

    def rgb(values):
        return [_round(v) for v in np.asarray(values).reshape(3)]

    light = np.asarray(result.light, dtype=np.float64)
    light = light / np.linalg.norm(light)
    return {
        "image": prepared.path,
        "model": args.model,
        "alpha": _round(material.alpha),
        "alpha_stderr": _round(stderr.alpha),
        "specular": rgb(material.specular),
        "diffuse": rgb(material.diffuse),
        "ambient": rgb(material.ambient),
        "light": [_round(v) for v in light],
        "sphere": [_round(v) for v in prepared.sphere],
        "colorspace": prepared.loaded.colorspace,
        "rms": _round(result.rms),
        "converged": bool(result.converged),
        "identifiable": bool(result.identifiable),
        "solver": args.solver,
        "steps": int(result.steps),
        "seconds": round(seconds, 3),
        "specular_stderr": rgb(stderr.specular),
        "diffuse_stderr": rgb(stderr.diffuse),
        "ambient_stderr": rgb(stderr.ambient),
        "pixels": int(result.pixels),
        "clipped": prepared.clipped,
        "light_auto": args.light == "auto",
        "sphere_auto": args.sphere == "auto",
    }


def _summary(record):
    if not record["identifiable"]:
        status = "alpha NOT IDENTIFIABLE (no highlight stands out)"
    elif not record["converged"]:
        status = "NOT CONVERGED"
    else:
        status = "converged"
    stderr = record["alpha_stderr"]
    spread = f" +/- {stderr:.3g}" if stderr is not None else ""
    light = "fitted" if record["light_auto"] else "given"
    sphere = "found" if record["sphere_auto"] else "given"
    chosen = ""
    if "selection" in record:
        selection = record["selection"]
        chosen = (f"\n  chosen by {selection['criterion'].upper()}: "
                  f"{selection['reason']}")
    return (
        f"{record['image']}: {record['model']} alpha "
        f"{_num(record['alpha'], '.4g')}{spread}, "
        f"{status} ({record['steps']} steps, {record['seconds']:.2f} s)\n"
        f"  specular {_fmt(record['specular'])}  diffuse {_fmt(record['diffuse'])}  "
        f"ambient {_fmt(record['ambient'])}\n"
        f"  light {_fmt(record['light'])} ({light})  sphere "
        f"{_fmt(record['sphere'], 2)} ({sphere})  rms {_num(record['rms'], '.3g')}  "
        f"{record['colorspace']}, {record['pixels']} pixels"
        + (f", {record['clipped']} clipped" if record["clipped"] else "")
        + chosen
    )


# ------------------------------------------------------------------------ convert


def _convert_command(args) -> int:
    _configure_jax(args.no_cache)
    import fitshade as fs

    from .equivalence import folklore_ratio, half_angle_ratio, matching_scene
    from .models import model_named

    law = float(half_angle_ratio(args.light_angle))
    folklore = folklore_ratio()
    if args.source == args.target:
        equivalent, scale, rms, converged = args.alpha, 1.0, 0.0, True
        law = folklore = 1.0
    else:
        match = fs.equivalent_alpha(
            args.alpha, matching_scene(args.light_angle),
            source=model_named(args.source), target=model_named(args.target),
        )
        equivalent, scale = float(match.alpha), float(match.scale)
        rms, converged = float(match.rms), bool(match.converged)
        if args.source == "blinn":  # the ratios are Blinn over Phong
            law, folklore = 1 / law, 1 / folklore
    record = {
        "from": args.source,
        "to": args.target,
        "alpha": args.alpha,
        "light_angle": args.light_angle,
        "equivalent_alpha": _round(equivalent),
        "folklore_alpha": _round(folklore * args.alpha),
        "half_angle_alpha": _round(law * args.alpha),
        "scale": _round(scale),
        "rms": _round(rms),
        "converged": converged,
    }
    if args.json:
        print(json.dumps(record))
    else:
        source, target = args.source.capitalize(), args.target.capitalize()
        note = "" if converged else "   (the match did NOT converge)"
        rule = "4x" if args.source == "phong" else "1/4x"
        law_name = "4*cos(theta/2)" if args.source == "phong" else "1/(4*cos(theta/2))"
        print(
            f"{source} alpha {args.alpha:g}, light {args.light_angle:g} deg from "
            f"the viewer:\n"
            f"  {target} alpha {equivalent:10.4g}   best match (rms {rms:.2g} of the "
            f"peak, brightness x{scale:.3g}){note}\n"
            f"  {target} alpha {folklore * args.alpha:10.4g}   folklore rule {rule}\n"
            f"  {target} alpha {law * args.alpha:10.4g}   large-alpha law {law_name}"
        )
    return 0 if converged else 3


# --------------------------------------------------------------------------- demo

_DEMO_SIZE = 192
_DEMO_ALPHA = 40.0
_DEMO_SPECULAR = (0.6, 0.45, 0.3)
_DEMO_DIFFUSE = (0.15, 0.25, 0.45)
_DEMO_AMBIENT = 0.1  # times kd
_DEMO_LIGHT = (-0.3, 0.4, 1.0)


def _demo_command(args) -> int:
    out = os.path.join(args.out, "fitshade-demo.png")
    _check_output(out, "--out")
    _configure_jax(args.no_cache)
    import tempfile

    import numpy as np

    import fitshade as fs

    size = _DEMO_SIZE
    sphere = (size / 2, size / 2, 0.45 * size)
    kd = np.asarray(_DEMO_DIFFUSE)
    truth = fs.Material(_DEMO_ALPHA, specular=_DEMO_SPECULAR, diffuse=kd,
                        ambient=_DEMO_AMBIENT * kd)
    scene = fs.Scene(size, size, fs.Sphere(*sphere),
                     light=fs.Directional(_DEMO_LIGHT))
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
    exclude = loaded.clipped | (np.hypot(x[None, :], y[:, None]) > r - _AUTO_MARGIN)
    fit_scene = fs.Scene(size, size, fs.Sphere(*found), light=fs.Directional(light0))
    fits = {}
    for name, model in (("phong", fs.Phong()), ("blinn", fs.Blinn())):
        started = time.perf_counter()
        result = fs.fit(target, fit_scene, model, free=fs.Free(light=True),
                        exclude=exclude)
        fits[name] = (model, result, time.perf_counter() - started)

    light = np.asarray(_DEMO_LIGHT) / np.linalg.norm(_DEMO_LIGHT)
    theta = math.degrees(math.acos(light[2]))
    print(f"fitshade demo: a Phong sphere, {size}x{size}, alpha {_DEMO_ALPHA:g}, "
          f"light {_fmt(light, 2)} ({theta:.1f} deg from the viewer),\n"
          f"  saved as 8-bit sRGB PNG and read back; found sphere {_fmt(found, 2)} "
          f"(true {_fmt(sphere, 2)})")
    print(f"  {'':14s}{'alpha':>9s}   {'specular':18s} {'light':20s} rms")
    print(f"  {'true  phong':14s}{_DEMO_ALPHA:9.2f}   {_fmt(_DEMO_SPECULAR):18s} "
          f"{_fmt(light)}")
    panels = [target]
    for name, (model, result, seconds) in fits.items():
        m = result.material
        flag = "" if bool(result.converged) else "  (not converged)"
        print(f"  {'fit   ' + name:14s}{float(m.alpha):9.2f}   "
              f"{_fmt(np.asarray(m.specular)):18s} {_fmt(np.asarray(result.light)):20s}"
              f" {float(result.rms):.2g}  {seconds:.1f} s{flag}")
        fitted = fs.Scene(size, size, fs.Sphere(*found),
                          light=fs.Directional(result.light))
        panels.append(np.asarray(fs.render(fitted, m, model, supersample=4)))
    blinn_alpha = float(fits["blinn"][1].material.alpha)
    law = 4 * math.cos(math.radians(theta) / 2)
    print(f"  equivalent Blinn alpha: {blinn_alpha:.4g} (fitted); "
          f"4*cos(theta/2) law {law * _DEMO_ALPHA:.4g}; folklore 4x "
          f"{4 * _DEMO_ALPHA:.4g}")
    # Where the two lobes differ, free of the target's 8-bit quantisation noise.
    difference = np.abs(panels[2] - panels[1]) * 10
    picture = _side_by_side(panels + [difference])
    try:
        write_image(out, picture, bits=8, colorspace="srgb")
    except ImageError as exc:
        raise _Failure("", str(exc)) from None
    print(f"wrote {out}: target | Phong fit | Blinn fit | |Blinn - Phong| x10")
    return 0 if all(bool(f[1].converged) for f in fits.values()) else 3


def _side_by_side(panels, gap=4, shade=0.02):
    import numpy as np

    height = panels[0].shape[0]
    spacer = np.full((height, gap, 3), shade)
    row = []
    for k, panel in enumerate(panels):
        if k:
            row.append(spacer)
        row.append(np.clip(panel, 0, 1))
    return np.concatenate(row, axis=1)
