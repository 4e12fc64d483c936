"""`fitshade render`: one sphere to a PNG or OpenEXR file."""

import math

from ..images import SUPPORTED_WRITE, ImageError, write_image
from .errors import EXIT_OK, Failure
from .jax_setup import configure_jax
from .output import check_output, say
from .records import fmt

# Peak memory is about BYTES_PER_PIXEL per pixel (the image, its encoding and the
# renderer's per-pixel work) plus BYTES_PER_SAMPLE per further sub-sample, as measured
# with `/usr/bin/time -f %M fitshade render --size W --supersample K` (the
# README's failure table gives the runs). The two limits keep a render near
# RENDER_MEMORY either way: a 4096x4096 image, or 1024x1024 at K = 8.
MAX_RENDER_SAMPLES = 2**26
MAX_RENDER_PIXELS = 2**24
BYTES_PER_PIXEL = 160
BYTES_PER_SAMPLE = 32
RENDER_MEMORY = MAX_RENDER_PIXELS * BYTES_PER_PIXEL


def render_memory(width: int, height: int, supersample: int) -> int:
    """The bytes a render's work is expected to take at its peak."""
    pixels = width * height
    return pixels * BYTES_PER_PIXEL + pixels * (supersample**2 - 1) * BYTES_PER_SAMPLE


def check_render_size(width: int, height: int, supersample: int) -> None:
    """Refuse a render beyond the documented limits on samples and pixels."""
    samples = width * height * supersample**2
    gib = render_memory(width, height, supersample) / 2**30
    if samples > MAX_RENDER_SAMPLES:
        raise Failure("--size", f"{width}x{height} with --supersample "
                      f"{supersample} is {samples:,} samples (about {gib:.1f} GiB "
                      f"of memory); at most {MAX_RENDER_SAMPLES:,} (W x H x K x K): "
                      "use a smaller --size or --supersample")
    if width * height > MAX_RENDER_PIXELS:
        raise Failure("--size", f"{width}x{height} is {width * height:,} pixels "
                      f"(about {gib:.1f} GiB of memory); at most "
                      f"{MAX_RENDER_PIXELS:,} pixels (W x H): use a smaller --size")


def default_centre(width: int, height: int, fov: float) -> tuple[float, float, float]:
    """The pinhole camera's default sphere: on the axis, as far away as makes its
    outline's radius 0.45 x the shorter side (`tan β = 0.45·side/f`)."""
    f = (width / 2) / math.tan(math.radians(fov) / 2)
    beta = math.atan(0.45 * min(width, height) / f)
    return 0.0, 0.0, -1 / math.sin(beta)


def lobe_parameter(args) -> tuple[str, float]:
    """`("alpha", A)` for Phong or Blinn, `("roughness", M)` for a microfacet model;
    a flag that does not belong to the model is exit 2."""
    if args.model in ("ggx", "beckmann"):
        if args.alpha is not None:
            raise Failure("--alpha", f"--model {args.model} takes --roughness M, not "
                          "--alpha")
        return "roughness", 0.2 if args.roughness is None else args.roughness
    if args.roughness is not None:
        raise Failure("--roughness", f"--model {args.model} takes --alpha A; "
                      "--roughness is for --model ggx or beckmann")
    return "alpha", 30.0 if args.alpha is None else args.alpha


def render_command(args) -> int:
    parameter, value = lobe_parameter(args)
    check_output(args.out, "-o", SUPPORTED_WRITE)
    width, height = args.size
    check_render_size(width, height, args.supersample)
    configure_jax(args.no_cache)
    import numpy as np

    import fitshade as fs

    from ..models import model_named
    from ..rendering import blur_supersample
    from .arguments import model_options

    # A blurred render may draw more samples per pixel than --supersample.
    check_render_size(width, height, blur_supersample(args.supersample, args.blur))

    kd = np.asarray(args.diffuse)
    scene = fs.Scene(
        width, height, **_geometry(fs, args), light_colour=args.light_colour,
        background=args.background,
    )
    alpha = value if parameter == "alpha" else value ** -2  # roughness: 1/m²
    material = fs.Material(alpha, specular=args.specular, diffuse=kd,
                           ambient=args.ambient * kd)
    model = model_named(args.model, **model_options(args))
    image = np.asarray(fs.render(scene, material, model,
                                 supersample=args.supersample, blur=args.blur))
    if not np.all(np.isfinite(image)):
        raise Failure("-o", f"{args.out}: the render is not finite (the values "
                      "overflow float32)")
    try:
        write_image(args.out, image, bits=args.bits, colorspace=args.colorspace)
    except ImageError as exc:
        raise Failure("", str(exc)) from None
    if args.out.lower().endswith(".exr"):
        kind = "linear OpenEXR"
    else:
        space = "sRGB" if args.colorspace == "srgb" else "linear"
        kind = f"{args.bits}-bit {space} PNG"
        clipped = int(np.count_nonzero(np.any(image > 1, axis=-1)))
        if clipped:
            kind += f", {clipped} pixels clipped at 1"
    blurred = f", blur {args.blur:g} px" if args.blur else ""
    say(f"wrote {args.out} ({width}x{height} {kind}; {args.model} {parameter} "
          f"{value:g}, {_described(args)}{blurred})")
    return EXIT_OK


def _geometry(fs, args) -> dict:
    """The scene's sphere, camera and light from the options."""
    width, height = args.size
    if args.light_position is not None:
        light = fs.Point(args.light_position, falloff=args.falloff)
    else:
        light = fs.Directional(args.light)
    if args.fov is None:
        sphere = args.sphere or (width / 2, height / 2, 0.45 * min(width, height))
        return dict(sphere=fs.Sphere(*sphere), light=light)
    return dict(sphere=fs.SphereAt(args.sphere_centre), camera=fs.Pinhole(args.fov),
                light=light)


def _described(args) -> str:
    """The camera, sphere and light, as the summary line names them."""
    width, height = args.size
    if args.fov is None:
        sphere = args.sphere or (width / 2, height / 2, 0.45 * min(width, height))
        where = f"orthographic camera, sphere {fmt(sphere, 1)}"
    else:
        where = (f"pinhole camera fov {args.fov:g} deg, sphere centre "
                 f"{fmt(args.sphere_centre, 3)}")
    if args.light_position is not None:
        falloff = "" if args.falloff == "none" else f" ({args.falloff} falloff)"
        return f"{where}, point light at {fmt(args.light_position, 2)}{falloff}"
    return f"{where}, light {fmt(args.light, 2)}"
