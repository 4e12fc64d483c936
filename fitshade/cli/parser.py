"""The parser: every command's options and help texts.

Options that take a value are remembered (`value_options`), so that a value
starting with a minus sign (`--light -0.3,0.4,1`) can be joined to its option before
argparse sees it. The parser raises `Failure` for a usage error instead of printing
and exiting, so that `main` reports it in one line.
"""

import argparse
import math
import re
import sys

from .. import __version__
from ..solvers import SOLVER_NAMES
from . import arguments, light_list
from .errors import ExitRequest, Failure
from .records import fmt
from .render import (
    MAX_RENDER_PIXELS,
    MAX_RENDER_SAMPLES,
    RENDER_MEMORY,
    default_centre,
)

# The models' names, without importing JAX; `fitshade.models.model_named` maps them
# to the models (the tests check that the two agree).
MODEL_NAMES = ("phong", "blinn", "ggx", "beckmann")
CONVERT_NAMES = MODEL_NAMES + ("gltf",)
DEFAULT_MAX_PIXELS = 50_000_000


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=30)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors raised, not printed and exited; it remembers
    its options (`options`) and those that take a value (`value_options`)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.options: set[str] = {"-h", "--help"}
        self.value_options: set[str] = set()

    def add(self, *names, **kwargs):
        """`add_argument`, remembering the option names."""
        action = self.add_argument(*names, **kwargs)
        self.options.update(action.option_strings)
        if action.option_strings and action.nargs is None and kwargs.get(
            "action"
        ) in (None, "store"):
            self.value_options.update(action.option_strings)
        return action

    def add_command(self, commands, name, **kwargs) -> "Parser":
        """A subcommand's parser (from `commands`, this parser's subparsers), which
        records its options in this parser's sets."""
        command = commands.add_parser(name, formatter_class=_Formatter,
                                      allow_abbrev=False, **kwargs)
        command.options = self.options
        command.value_options = self.value_options
        return command

    def parse_args(self, args=None, namespace=None):
        """argparse's namespace, with the options that depend on each other
        checked and their defaults filled in (`check_scene_options`)."""
        parsed = super().parse_args(args, namespace)
        check_scene_options(parsed)
        if getattr(parsed, "command", None) in ("render", "fit"):
            arguments.model_options(parsed)  # a flag the model does not take
        return parsed

    def error(self, message):
        raise Failure(*_where(message))

    def exit(self, status=0, message=None):
        if message:
            sys.stderr.write(message)
        raise ExitRequest(status)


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
        if first.startswith("-"):
            return first, ("unknown option (see --help; put a file whose name "
                           "starts with '-' after --)")
        return first, "unexpected argument (see --help)"
    return "", message



_DESCRIPTION = """\
Phong and Blinn specular models: render shiny spheres, recover shininess (the
exponent alpha) and specular colour from images of spheres, and convert exponents
between the two models.

Conventions: eye space as in OpenGL (+x right, +y up, +z towards the viewer). The
camera is orthographic (the view direction is (0, 0, 1)) unless --fov DEG makes it
a pinhole: at the eye-space origin looking along -z, DEG the horizontal field of
view, lengths in sphere radii. A light X,Y,Z is the direction from the surface
towards a directional light (any length); --light-position X,Y,Z is a point light,
relative to the sphere's centre for the orthographic camera and to the camera for
the pinhole, with --falloff none (the default, as POV-Ray's point lights) or
inverse-square (a real lamp). Image coordinates are pixels, x right and y down,
pixel centres at (column + 0.5, row + 0.5); a sphere CX,CY,R is its outline's
centre and radius in those units, --sphere-centre X,Y,Z the pinhole camera's
sphere in eye space. Colours are linear radiance.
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

# The pinhole camera, as both `fit --help` and `render --help` explain it.
_PINHOLE = """\
pinhole camera (--fov DEG): the camera sits at the eye-space origin looking along
-z, with the principal point at the image centre and square pixels; lengths are
in sphere radii. Pixel (x, y) is the ray ((x - W/2)/f, -(y - H/2)/f, -1) with
f = (W/2)/tan(DEG/2). The sphere is --sphere-centre X,Y,Z (Z < 0, more than one
radius from the camera); off the axis its outline is an ellipse. A point light,
--light-position X,Y,Z, is relative to the camera (with the orthographic camera,
to the sphere's centre) and must lie outside the sphere.

falloff (--falloff, point lights only): none (default) lights the sphere
equally at every distance, as POV-Ray's point lights without fade do;
inverse-square is a real lamp: irradiance falls as 1/d^2 with the distance d from
the surface to the lamp, normalised to 1 at the sphere's centre. A lamp a few
radii away lights the sphere's near side several tens of percent more than its
far side; fitting such a photo without inverse-square biases alpha.
"""

_FIT_DESCRIPTION = """\
Fit the specular exponent alpha, the specular, diffuse and ambient colours and
(with --light auto) the light direction to each image of a sphere.

The image model is, per linear pixel on the sphere,
  ambient + diffuse*max(N.L, 0) + specular*lobe,
with Phong's lobe max(R.V, 0)^alpha or Blinn's max(N.H, 0)^alpha, and no specular
term where N.L <= 0. Reported colours are radiance: specular and diffuse are ks and
kd times the light colour, ambient is the ambient radiance.

Inputs: PNG (8 or 16 bit, read at full precision; greyscale as grey RGB),
OpenEXR (linear float), and JPEG, TIFF, WebP and BMP. With --colorspace auto a
PNG's sRGB or gAMA chunk decides (gAMA 1.0 means linear, no chunk means sRGB);
OpenEXR and float TIFF are linear, other integer files sRGB. An alpha channel
is a coverage mask: pixels with alpha < 1 do not enter the fit, nor do pixels on
the sphere's outline. Pixels clipped at the top code value (any channel) are
censored: they say "at least this bright" (JSON's clipped counts them). A
highlight narrower than the pixels and the lens's blur resolve, or with its core
clipped, leaves alpha not identifiable: the record then gives alpha_lower_bound,
the smallest alpha the image does not rule out (3 standard errors), and the text
says "alpha >= N". A photo taken closer, or a shorter exposure, tells more.
The sphere stands on a uniform background; the image's frame may cut it (its
pixels inside the image are fitted, and --sphere auto reads the outline inside
the image), as long as a tenth of it lies inside. --mask FILE gives the sphere's
pixels (non-zero; any bit depth, grey or colour, the images' size): only they
are fitted (less the mask's own edge), and --sphere auto fits the outline to the
mask's (with --fov, the sphere's centre), not to the image.

""" + _PINHOLE + """

With --fov, --sphere auto finds the sphere's eye-space centre from its outline
and --light auto estimates a directional light (give --light-position for a point
light: its position is held fixed). --sphere CX,CY,R is the orthographic camera's
and an error with --fov.
"""

_FIT_EPILOG = """\
output: a summary per image, or with --json one JSON object per line (JSON
Lines) with the fields image, model, alpha, alpha_stderr, specular [r,g,b],
diffuse [r,g,b], ambient [r,g,b], light [x,y,z] (unit), sphere [cx,cy,r],
colorspace, rms, converged, identifiable, reason (the check that decided
converged: converged, not_identifiable, solver_failed, not_stationary,
sampling_dependent, imprecise, or sphere_mismatch), solver, steps, seconds,
supersample (the K used), blur (the SIGMA used), noise (the image's noise
sigma, linear), misfit (rms over the noise), adequate, camera ({"kind":
"orthographic"} or {"kind": "pinhole", "fov": DEG}), and also specular_stderr,
diffuse_stderr, ambient_stderr, pixels, clipped, light_auto, sphere_auto. With
--fov, sphere_centre [x,y,z] is the sphere's eye-space centre (given or found)
and sphere is the smallest circle around its outline in pixels. With
--light-position, light_position [x,y,z] is the point light and light the unit
direction from the sphere's centre towards it. Both are null where they do not
apply. -o writes the same JSON Lines to a file (whatever --json says).

flags: identifiable: the image determines alpha (a highlight stands above the
noise); converged: alpha can be trusted (the solver settled, 3 standard errors
within 5 %, the standard error robust to a misfit that is correlated over the
sphere unless that misfit is a lobe of another shape rather than the sphere's
or the light's, and alpha does not hang on an unknown pixel sampling); adequate:
the model explains the image to within its noise (misfit <= 1.5; fitting Blinn to
a Phong image is an approximation on purpose, so it does not change the exit
status). A wrong --sphere or --light shows as a large misfit and a large
alpha_stderr, and is not converged.

exit status: 0 every fit converged; 3 a fit ran but did not converge or alpha is
not identifiable (no highlight visible); 2 bad usage or a bad file (reported on
stderr; the other files are still fitted).

light files (--lights, --light-positions, --light-intensities): one entry a line,
the i-th for the i-th image in input order (after folders, sorted by name, and
--files-from are expanded); numbers separated by spaces or commas; blank lines
and # comments skipped, and a first line holding only the number of entries
after it. A file that does not hold one entry per image is refused before
anything is fitted. For example, lights.txt for shots/a.png, shots/b.png:
  2
  # x y z towards each light (any length)
  0.40, 0.48, 0.78
  -0.13 0.43 0.89
and fitshade fit shots/ --sphere 245,145,108 --lights lights.txt. Each record's
light is its image's (unit); with --light-intensities, light_intensity [r,g,b]
is the intensity its image was divided by.

examples:
  fitshade fit ball.png
  fitshade fit shots/*.png --json > fits.jsonl
  fitshade fit shots/ --sphere 128,128,115 --light -0.3,0.4,1 -o fits.jsonl
  find shots -name '*.png' | fitshade fit --files-from - --json
  fitshade fit ball.png --model blinn --light -0.3,0.4,1 --sphere 128,128,115
  fitshade fit render.exr --solver dogleg -o results.jsonl
  fitshade fit photo.png --fov 40 --light-position 3,4,2
  fitshade fit photo.png --fov 40 --sphere-centre 0.8,-0.5,-7 --light -0.3,0.4,1
  fitshade fit set/ --sphere 245,145,108 --lights lights.txt --json
"""

_RENDER_DESCRIPTION = """\
Render one sphere under a directional or point light, with the orthographic or
(--fov) the pinhole camera:
  pixel = ambient*diffuse + light_colour*(diffuse*max(N.L, 0) + specular*lobe)
on the sphere and the background colour elsewhere, averaged over K x K samples per
pixel (anti-aliased edges). The file type follows OUT's extension: .png (8 or 16
bit, sRGB or linear) or .exr (linear float; --bits and --colorspace do not apply).
PNG values are clipped to [0, 1].

""" + _PINHOLE + """
"""

_RENDER_EPILOG = """\
examples:
  fitshade render -o ball.png
  fitshade render -o ball16.png --bits 16 --colorspace linear --alpha 200
  fitshade render -o blinn.exr --model blinn --alpha 80 --light 0.5,0.5,1
  fitshade render -o wide.png --size 320x200 --sphere 200,90,70 --background 0.2
  fitshade render -o pinhole.png --fov 40 --sphere-centre 0.8,-0.5,-7 \\
      --light-position 3,4,2
"""

_CONVERT_DESCRIPTION = """\
The exponent of one model whose lobe best matches the other's, for a light at
--light-angle degrees from the viewer: a least-squares fit of the target lobe (with
a free brightness) to the source lobe over a sphere. Shown beside the folklore rule
(Blinn alpha = 4 x Phong alpha) and the large-alpha law 4*cos(theta/2), with the
rms mismatch of the two lobes (for a lobe peak of 1).

Microfacet lobes convert the same way: --to ggx|beckmann gives their roughness
(GGX's alpha, Beckmann's RMS slope), --to gltf the perceptual roughness sqrt(GGX
alpha) of a glTF roughnessFactor; --roughness M --from ggx|beckmann|gltf goes back,
to the exponent whose own match is M (so that there and back returns where it
started). --mtl FILE adds a Pr line (glTF perceptual roughness) after every Ns of a
Wavefront MTL file and leaves the rest as it is.

It assumes a directional light and a distant (orthographic) viewer, so that the
angle between them is the same over the whole sphere; a point light or a pinhole
camera near the sphere changes it from pixel to pixel, and the matching exponent
with it (fit such an image with both models instead).
"""

_CONVERT_EPILOG = """\
examples:
  fitshade convert --alpha 20
  fitshade convert --alpha 20 --light-angle 45
  fitshade convert --alpha 150 --from blinn --to phong --json
  fitshade convert --alpha 100 --to gltf
  fitshade convert --roughness 0.3 --from gltf --to blinn
  fitshade convert --mtl scene.mtl -o scene-pbr.mtl
"""

_DEMO_DESCRIPTION = """\
Render a built-in Phong sphere, save it as an 8-bit sRGB PNG and read it back, find
the sphere and the light in it, fit Phong and Blinn, and print the true and fitted
exponents and specular colours. Writes fitshade-demo.png: target | Phong fit |
Blinn fit | the difference of the two fits x10.
"""


def _cache_option(parser):
    parser.add(
        "--no-cache", action="store_true",
        help="do not keep compiled code and traced fits in $XDG_CACHE_HOME/fitshade "
        "(also FITSHADE_NO_CACHE=1); with them a second run starts seconds sooner",
    )


def build_parser(bench=False):
    parser = Parser(prog="fitshade", description=_DESCRIPTION, epilog=_EPILOG,
                    formatter_class=_Formatter, allow_abbrev=False)
    parser.add("--version", action="version", version=f"fitshade {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = parser.add_command(
        commands, "demo", help="render, fit and compare on a built-in sphere",
        description=_DEMO_DESCRIPTION,
    )
    demo.add("--out", metavar="DIR", default=".",
             help="folder for fitshade-demo.png (default: the current folder)")
    _cache_option(demo)

    render = parser.add_command(
        commands, "render", help="render a sphere to an image file",
        description=_RENDER_DESCRIPTION, epilog=_RENDER_EPILOG,
    )
    render.add("-o", "--out", metavar="OUT", required=True,
               help="the image to write: .png or .exr")
    render.add("--model", choices=MODEL_NAMES, default="phong",
               help="specular lobe (default: phong)")
    render.add("--alpha", type=arguments.exponent, default=None, metavar="A",
               help="shininess exponent of phong or blinn, > 0 (default: 30)")
    render.add("--roughness", type=arguments.exponent, default=None, metavar="M",
               help="roughness of ggx or beckmann (GGX's alpha, Beckmann's RMS "
               "slope), > 0 (default: 0.2)")
    _microfacet_options(render)
    render.add("--specular", type=arguments.colour, default=(0.5, 0.5, 0.5),
               metavar="S|R,G,B", help="specular reflectance ks (default: 0.5)")
    render.add("--diffuse", type=arguments.colour, default=(0.5, 0.3, 0.2),
               metavar="D|R,G,B",
               help="diffuse reflectance kd (default: 0.5,0.3,0.2)")
    render.add("--ambient", type=arguments.non_negative, default=0.05, metavar="A",
               help="ambient light level; the ambient radiance is A*kd "
               "(default: 0.05)")
    render.add("--light", type=arguments.direction, default=None,
               metavar="X,Y,Z",
               help="direction towards the light, eye space (default: -0.3,0.4,1: "
               "upper left, in front)")
    render.add("--light-position", type=arguments.position, default=None,
               metavar="X,Y,Z",
               help="a point light instead, sphere radii: relative to the sphere's "
               "centre, or with --fov to the camera")
    _falloff_option(render)
    render.add("--light-colour", type=arguments.colour, default=(1.0, 1.0, 1.0),
               metavar="R,G,B", help="multiplies diffuse and specular (default: 1,1,1)")
    render.add("--size", type=arguments.size, default=(256, 256),
               metavar="W[xH]",
               help="image size in pixels (default: 256); W x H may be at most "
               f"{MAX_RENDER_PIXELS:,} pixels and W x H x K x K at most "
               f"{MAX_RENDER_SAMPLES:,} samples (either about "
               f"{RENDER_MEMORY / 2**30:.1f} GiB of memory at its peak)")
    render.add("--sphere", type=arguments.sphere_values, default=None,
               metavar="CX,CY,R",
               help="outline centre and radius in pixels (default: centred, radius "
               "0.45 x the shorter side); orthographic camera only")
    render.add("--fov", type=arguments.fov, default=None, metavar="DEG",
               help="a pinhole camera of this horizontal field of view, degrees from "
               "0.5 to 179 (default: the orthographic camera)")
    render.add("--sphere-centre", type=arguments.sphere_centre, default=None,
               metavar="X,Y,Z",
               help="with --fov: the sphere's centre in eye space, sphere radii "
               "(default: on the axis, at the distance where its outline's radius is "
               "0.45 x the shorter side)")
    render.add("--background", type=arguments.colour, default=(0.0, 0.0, 0.0),
               metavar="R,G,B", help="linear colour around the sphere (default: 0,0,0)")
    render.add("--colorspace", choices=("srgb", "linear"), default="srgb",
               help="PNG encoding (default: srgb, the exact IEC 61966-2-1 curve)")
    render.add("--bits", type=int, choices=(8, 16), default=8,
               help="PNG bit depth (default: 8)")
    render.add("--supersample", type=arguments.count(1, 16), default=4, metavar="K",
               help="K x K samples per pixel (default: 4)")
    render.add("--blur", type=arguments.blur, default=0.0, metavar="SIGMA",
               help="a lens's Gaussian blur of SIGMA pixels, from 0 (default: none) "
               f"to {arguments.MAX_BLUR:g}: the image is blurred, the outline into "
               "the background too")
    _cache_option(render)

    fit = parser.add_command(
        commands, "fit", help="fit alpha and colours to images of spheres",
        description=_FIT_DESCRIPTION, epilog=_FIT_EPILOG,
    )
    fit.add_argument("images", nargs="*", metavar="IMAGE|DIR",
                     help="image files (PNG, OpenEXR, JPEG, TIFF, WebP), or folders: "
                     "their images, sorted by name")
    fit.add("--files-from", metavar="FILE|-",
            help="also fit the images listed in FILE, one path a line (blank lines "
            "skipped; - reads the list from stdin), for more files than a command "
            "line holds")
    fit.add("--model", choices=MODEL_NAMES + ("auto",), default="phong",
            help="specular lobe to fit (default: phong), or auto: the one the image "
            "supports, by BIC (see the selection field of --json)")
    _microfacet_options(fit)
    fit.add("--supersample", type=arguments.count_or_auto(1, 8), default="auto",
            metavar="K|auto",
            help="model each pixel as the mean of KxK samples; auto (default): "
            "found from the outline, 1 for a point-sampled render (hard edge, no "
            "anti-aliasing), 2-4 for anti-aliased ones (partial coverage along the "
            "edge); JSON's supersample says which K was used")
    fit.add("--blur", type=arguments.blur_or_auto, default="auto",
            metavar="SIGMA|auto",
            help="model each pixel as blurred by a lens's Gaussian point-spread of "
            f"SIGMA pixels (0 to {arguments.MAX_BLUR:g}), which widens a highlight "
            "a few pixels across and makes alpha come out low if not modelled; "
            "given, it is known; auto (default): read from the outline's edge with "
            "its uncertainty, and alpha converges only if it holds across it "
            "(under 0.3 px: none); JSON's blur says which SIGMA was used")
    fit.add("--free", choices=("rgb", "grey", "auto", "light"), default="rgb",
            help="colours to fit: rgb (default: RGB specular, diffuse and ambient), "
            "grey (one specular value for all channels), or auto: grey or RGB "
            "specular and ambient free or zero, as the image supports, by BIC; "
            "light (with --joint): RGB colours, and each image's light refined "
            "within the joint fit (JSON's per_image light_moved: degrees)")
    fit.add("--light", type=arguments.light, default=None, metavar="X,Y,Z|auto",
            help="direction towards the light, held fixed; or auto (default): "
            "estimated from the highlight or the shading, then fitted with the rest "
            "(a directional light, with --fov too)")
    fit.add("--light-position", type=arguments.position, default=None,
            metavar="X,Y,Z",
            help="a point light instead, held fixed, sphere radii: relative to "
            "the sphere's centre, or with --fov to the camera")
    _falloff_option(fit)
    fit.add("--lights", metavar="FILE",
            help="a light direction per image, held fixed: one x y z a line, the "
            "i-th for the i-th image in input order (see 'light files' below)")
    fit.add("--light-positions", metavar="FILE",
            help="a point light per image, held fixed: one position x y z a line, "
            "as --light-position gives it")
    fit.add("--light-intensities", metavar="FILE",
            help="each image's light intensity, r g b (or one grey value) a line: "
            "the image is divided by it, so that the colours are per unit light "
            "and compare across images; with --lights, --light-positions or alone")
    fit.add("--joint", action="store_true",
            help="fit one material to all the images (one record): alpha, the "
            "specular and the diffuse colour shared, the ambient each image's own; "
            "each image under its own light (--lights, --light-positions) or one "
            "--light")
    fit.add("--sphere", type=arguments.sphere, default=None, metavar="CX,CY,R|auto",
            help="outline centre and radius in pixels; or auto (default): found "
            "from the silhouette (with --fov: the sphere's eye-space centre, found "
            "from its outline)")
    fit.add("--mask", metavar="FILE",
            help="a coverage mask the size of the images, non-zero on the sphere: "
            "only its pixels are fitted, and --sphere auto takes the outline from "
            "it")
    fit.add("--fov", type=arguments.fov, default=None, metavar="DEG",
            help="the images are a pinhole camera's of this horizontal field of "
            "view, degrees from 0.5 to 179 (default: the orthographic camera)")
    fit.add("--sphere-centre", type=arguments.sphere_centre, default=None,
            metavar="X,Y,Z",
            help="with --fov: the sphere's centre in eye space, sphere radii, held "
            "fixed")
    fit.add("--colorspace", choices=("auto", "srgb", "linear"), default="auto",
            help="how to decode integer pixels (default: auto, from the file)")
    fit.add("--solver", choices=SOLVER_NAMES, default="dogleg",
            help="optimistix solver: dogleg (default), lm (Levenberg-Marquardt), "
            "gauss-newton, bfgs, nelder-mead")
    fit.add("--max-steps", type=arguments.count(1, 100000), default=256,
            metavar="N", help="solver step limit (default: 256)")
    fit.add("--max-pixels", type=arguments.count(1, 10**12),
            default=DEFAULT_MAX_PIXELS, metavar="N",
            help="refuse images of more than N pixels, checked from the file's header "
            f"before decoding (default: {DEFAULT_MAX_PIXELS:,})")
    fit.add("--bin", type=arguments.count_or_auto(1, 64), default="auto",
            metavar="K|auto",
            help="fit the means of KxK pixel blocks (an exact model of them, with "
            "the pixel sampling scaled to match); auto (default): for a sphere of "
            "radius 400 px or more, the K that leaves it about 200 px; 1: every "
            "pixel as it is")
    fit.add("--json", action="store_true",
            help="print one JSON object per image per line")
    fit.add("-o", "--output", metavar="RESULTS",
            help="also write the results as JSON Lines to this file (atomically)")
    _cache_option(fit)

    convert = parser.add_command(
        commands, "convert", help="convert an exponent or roughness between "
        "Phong, Blinn, GGX, Beckmann and glTF",
        description=_CONVERT_DESCRIPTION, epilog=_CONVERT_EPILOG,
    )
    what = convert.add_mutually_exclusive_group(required=True)
    for flag, metavar, text in (
            ("--alpha", "A", "the phong or blinn exponent to convert, > 0"),
            ("--roughness", "M", "the ggx or beckmann roughness (or with --from "
             "gltf the perceptual roughness) to convert, > 0")):
        action = what.add_argument(flag, type=arguments.exponent, metavar=metavar,
                                   help=text)
        convert.options.update(action.option_strings)
        convert.value_options.update(action.option_strings)
    action = what.add_argument(
        "--mtl", metavar="FILE",
        help="a Wavefront MTL file: after every Ns (an exponent of --from, "
        "default phong) a Pr line with the matching glTF perceptual roughness; the "
        "rest of the file as it is, printed or written to -o")
    convert.options.update(action.option_strings)
    convert.value_options.update(action.option_strings)
    convert.add("--from", dest="source", choices=CONVERT_NAMES, default=None,
                help="its model (default: phong for --alpha and --mtl, ggx for "
                "--roughness)")
    convert.add("--to", dest="target", choices=CONVERT_NAMES, default=None,
                help="the model to match (default: blinn for --alpha from phong, "
                "phong from blinn, gltf for --mtl, blinn for --roughness); gltf is "
                "the perceptual roughness sqrt(GGX alpha) of a glTF "
                "roughnessFactor")
    convert.add("-o", "--output", metavar="OUT", default=None,
                help="with --mtl: write the converted file here (atomically)")
    convert.add("--light-angle", type=arguments.angle, default=0.0, metavar="DEG",
                help="angle between light and viewer in degrees, 0 to < 90 "
                "(default: 0)")
    convert.add("--json", action="store_true",
                help="print the result as one JSON object")
    _cache_option(convert)

    bench_parser = parser.add_command(
        commands, "bench", help="benchmark the solvers (speed and accuracy charts)",
        description="Benchmark fitshade's solvers: a speed-versus-accuracy chart "
        "and a stability map.",
    )
    if bench:
        bench_module().add_arguments(bench_parser)
    return parser


def _falloff_option(command) -> None:
    command.add("--falloff", choices=arguments.FALLOFFS, default=None,
                help="with --light-position: none (default; POV-Ray's point lights) "
                "or inverse-square (a real lamp: irradiance as 1/d^2, 1 at the "
                "sphere's centre)")


def _microfacet_options(command) -> None:
    """The microfacet lobes' Fresnel, index and diffuse term (`AbstractMicrofacet`)."""
    command.add("--fresnel", choices=("dielectric", "schlick", "none"), default=None,
                help="ggx/beckmann: the Fresnel factor, dielectric (default, as "
                "Mitsuba's roughplastic), schlick (as glTF) or none (a conductor, "
                "its colour the specular)")
    command.add("--ior", type=arguments.exponent, default=None, metavar="N",
                help="ggx/beckmann: the index of refraction, > 1 (default: 1.49)")
    command.add("--diffuse-term", choices=("rough", "fresnel", "lambert"),
                default=None,
                help="ggx/beckmann: the diffuse term, rough (default: weighted by "
                "the light the rough surface lets in and out, at the fitted "
                "roughness, as a plastic's and Mitsuba's roughplastic), fresnel "
                "(the same through a smooth surface, 1 - F) or lambert")


def check_scene_options(args) -> None:
    """Refuse camera, sphere and light options that contradict each other, and
    fill in the defaults that depend on them: `light` is "auto" (fit) or
    -0.3,0.4,1 (render) unless a light is given, and fit's `sphere` is "auto"
    unless a sphere is given.

    **Raises:**

    `Failure` naming the flag.
    """
    if args.command not in ("render", "fit"):
        return
    _check_one_light(args)
    if args.sphere_centre is not None and args.fov is None:
        raise Failure("--sphere-centre", "needs --fov (the pinhole camera); the "
                      "orthographic camera's sphere is --sphere CX,CY,R")
    if args.sphere_centre is not None and args.sphere is not None:
        raise Failure("--sphere-centre", "give either --sphere or --sphere-centre, "
                      "not both")
    if args.fov is not None and args.sphere not in (None, "auto"):
        raise Failure("--sphere", "CX,CY,R is the orthographic camera's outline; "
                      "with --fov give --sphere-centre X,Y,Z or --sphere auto")
    if args.command == "render" and args.fov is not None and args.sphere_centre is None:
        args.sphere_centre = default_centre(*args.size, args.fov)
    _check_light_outside(args)
    point = args.light_position is not None or getattr(args, "light_positions", None)
    if args.falloff is not None and not point:
        raise Failure("--falloff", "is a point light's (--light-position); a "
                      "directional light has no falloff")
    if args.falloff is None:
        args.falloff = "none"
    if args.light is None and args.light_position is None and not light_list.given(
            args):
        args.light = "auto" if args.command == "fit" else _RENDER_LIGHT
    if args.command == "fit" and args.sphere is None and args.sphere_centre is None:
        args.sphere = "auto"


_RENDER_LIGHT = (-0.3, 0.4, 1.0)


def _check_one_light(args) -> None:
    """One source of light: a direction, a point, or a file of either per image."""
    given = [flag for flag, name in (
        ("--light", "light"), ("--light-position", "light_position"),
        ("--lights", "lights"), ("--light-positions", "light_positions"))
        if getattr(args, name, None) is not None]
    if len(given) > 1:
        raise Failure(given[1], f"give either {given[0]} or {given[1]}, not both")


def _check_light_outside(args) -> None:
    """A point light inside the sphere lights nothing that the camera sees."""
    if args.light_position is None:
        return
    if args.fov is None:
        centre = (0.0, 0.0, 0.0)
    elif args.sphere_centre is not None:
        centre = args.sphere_centre
    else:
        return  # found from each image; prepare checks it there
    if math.dist(args.light_position, centre) <= 1:
        where = ("the sphere's centre" if args.fov is None
                 else "the sphere (--sphere-centre)")
        raise Failure("--light-position", f"{fmt(args.light_position, 3)} lies "
                      f"inside the sphere (within 1 radius of {where})")


def bench_module():
    try:
        import fitshade.bench as bench
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("fitshade.bench"):
            raise Failure("bench", "not available in this installation "
                          "(fitshade.bench is missing)") from None
        raise
    if not (hasattr(bench, "add_arguments") and hasattr(bench, "run")):
        raise Failure("bench", "not available yet (fitshade.bench is incomplete)")
    return bench

