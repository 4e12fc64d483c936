"""`fitshade render`: one sphere to a PNG or OpenEXR file."""

from ..images import SUPPORTED_WRITE, ImageError, write_image
from .errors import EXIT_OK, Failure
from .jax_setup import configure_jax
from .output import check_output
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


def render_command(args) -> int:
    check_output(args.out, "-o", SUPPORTED_WRITE)
    width, height = args.size
    check_render_size(width, height, args.supersample)
    sphere = args.sphere or (width / 2, height / 2, 0.45 * min(width, height))
    configure_jax(args.no_cache)
    import numpy as np

    import fitshade as fs

    from ..models import model_named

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
    print(f"wrote {args.out} ({width}x{height} {kind}; {args.model} alpha "
          f"{args.alpha:g}, sphere {fmt(sphere, 1)}, light {fmt(args.light, 2)})")
    return EXIT_OK
