"""`fitshade render`: one sphere to a PNG or OpenEXR file."""

import math

from ..images import SUPPORTED_WRITE, ImageError, write_image
from .errors import EXIT_OK, Failure
from .jax_setup import configure_jax
from .output import check_output, say
from .records import fmt

# The renderer holds every one of the W x H x K x K samples at once (about 32
# bytes each in float32, with the output and the file's encoding on top): beyond
# this the work would not fit in a common machine's memory, and XLA would fail.
MAX_RENDER_SAMPLES = 2**26
BYTES_PER_SAMPLE = 40


def check_render_size(width: int, height: int, supersample: int) -> None:
    """Refuse a render whose samples would not fit the documented limit."""
    samples = width * height * supersample**2
    if samples > MAX_RENDER_SAMPLES:
        gib = samples * BYTES_PER_SAMPLE / 2**30
        raise Failure("--size", f"{width}x{height} with --supersample "
                      f"{supersample} is {samples:,} samples (about {gib:.0f} GiB "
                      f"of memory); at most {MAX_RENDER_SAMPLES:,} (W x H x K x K): "
                      "use a smaller --size or --supersample")


def default_centre(width: int, height: int, fov: float) -> tuple[float, float, float]:
    """The pinhole camera's default sphere: on the axis, as far away as makes its
    outline's radius 0.45 x the shorter side (`tan β = 0.45·side/f`)."""
    f = (width / 2) / math.tan(math.radians(fov) / 2)
    beta = math.atan(0.45 * min(width, height) / f)
    return 0.0, 0.0, -1 / math.sin(beta)


def render_command(args) -> int:
    check_output(args.out, "-o", SUPPORTED_WRITE)
    width, height = args.size
    check_render_size(width, height, args.supersample)
    configure_jax(args.no_cache)
    import numpy as np

    import fitshade as fs

    from ..models import model_named

    kd = np.asarray(args.diffuse)
    scene = fs.Scene(
        width, height, **_geometry(fs, args), light_colour=args.light_colour,
        background=args.background,
    )
    material = fs.Material(args.alpha, specular=args.specular, diffuse=kd,
                           ambient=args.ambient * kd)
    image = np.asarray(fs.render(scene, material, model_named(args.model),
                                 supersample=args.supersample))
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
    say(f"wrote {args.out} ({width}x{height} {kind}; {args.model} alpha "
          f"{args.alpha:g}, {_described(args)})")
    return EXIT_OK


def _geometry(fs, args) -> dict:
    """The scene's sphere, camera and light from the options."""
    width, height = args.size
    if args.light_position is not None:
        light = fs.Point(args.light_position)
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
        return f"{where}, point light at {fmt(args.light_position, 2)}"
    return f"{where}, light {fmt(args.light, 2)}"
