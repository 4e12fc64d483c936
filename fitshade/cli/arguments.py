"""Argument types: the strings of the command line as checked numbers and vectors.

Every number is checked as the float32 JAX computes with: a value that overflows
to inf or underflows to 0 (or to a subnormal, which XLA flushes to 0) there is
refused here, naming its flag, rather than turning into inf or NaN later. The
types raise `argparse.ArgumentTypeError`; the parser turns that into one line.
"""

import argparse
import math
import os
import re
import struct

from .errors import Failure

# A point light's falloff, as `fitshade.Point(falloff=)` names them (without JAX).
FALLOFFS = ("none", "inverse-square")
MIN_SIDE = 8  # pixels; smaller images cannot show a sphere worth fitting
MAX_BLUR = 4.0  # pixels: `fitshade.response.MAX_BLUR`, which imports JAX
MAX_SIDE = 16384
FLOAT32_MAX = struct.unpack("f", struct.pack("I", 0x7F7FFFFF))[0]
FLOAT32_TINY = struct.unpack("f", struct.pack("I", 0x00800000))[0]  # smallest normal

_NEGATIVE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def _float32(value: float, text) -> float:
    """`value` as float32 rounds it; refuses what float32 cannot hold."""
    if abs(value) > FLOAT32_MAX:
        raise argparse.ArgumentTypeError(
            f"{text!r} overflows float32 (at most {FLOAT32_MAX:.3g} in magnitude)"
        )
    if value != 0 and abs(value) < FLOAT32_TINY:
        raise argparse.ArgumentTypeError(
            f"{text!r} underflows to 0 in float32 (the smallest magnitude is "
            f"{FLOAT32_TINY:.2g})"
        )
    return struct.unpack("f", struct.pack("f", value))[0]


def numbers(text, count, what) -> tuple[float, ...]:
    """`count` (a tuple of allowed lengths) comma-separated float32 numbers."""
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
    for value in values:
        _float32(value, text)
    return values


def direction(text) -> tuple[float, float, float]:
    """X,Y,Z of any length that float32 can normalise."""
    vector = numbers(text, (3,), "X,Y,Z")
    if not any(vector):
        raise argparse.ArgumentTypeError("the zero vector has no direction")
    # Normalising in float32 squares the components, and counts a squared length
    # below the square root of the smallest normal number as zero.
    squared = sum(_float32(v, text) ** 2 for v in vector)
    if squared < FLOAT32_TINY**0.5:
        raise argparse.ArgumentTypeError(
            f"{text!r} has zero length in float32 (scale it up)"
        )
    if squared > FLOAT32_MAX:
        raise argparse.ArgumentTypeError(
            f"{text!r} is too long to normalise in float32 (scale it down)"
        )
    return vector


def light(text):
    """`auto` or a direction."""
    return "auto" if text == "auto" else direction(text)


def sphere_values(text) -> tuple[float, float, float]:
    """CX,CY,R in pixels, R > 0."""
    sphere = numbers(text, (3,), "CX,CY,R")
    if sphere[2] <= 0:
        raise argparse.ArgumentTypeError(f"radius must be > 0, got {sphere[2]:g}")
    return sphere


def sphere(text):
    """`auto` or CX,CY,R."""
    return "auto" if text == "auto" else sphere_values(text)


FOV_RANGE = (0.5, 179.0)
"""The pinhole fields of view (degrees) the command takes: outside them the
float32 ray-sphere intersection loses the outline (a narrower view puts the
sphere hundreds of radii away, a wider one puts the camera at its surface)."""


def fov(text) -> float:
    """A pinhole camera's horizontal field of view, degrees in `FOV_RANGE`."""
    (value,) = numbers(text, (1,), "")
    least, most = FOV_RANGE
    if not least <= value <= most:
        raise argparse.ArgumentTypeError(
            f"must be from {least:g} to {most:g} degrees (the range float32 "
            f"renders and fits), got {text!r}"
        )
    return value


def position(text) -> tuple[float, float, float]:
    """X,Y,Z: a point in eye space, in sphere radii."""
    return numbers(text, (3,), "X,Y,Z")


def sphere_centre(text) -> tuple[float, float, float]:
    """X,Y,Z of the sphere's centre, in front of a pinhole camera at the origin
    that looks along −z, and more than one radius from it."""
    centre = position(text)
    if centre[2] >= 0:
        raise argparse.ArgumentTypeError(
            f"{text!r} is behind the camera (it looks along -z: Z must be < 0)"
        )
    if math.fsum(c * c for c in centre) <= 1:
        raise argparse.ArgumentTypeError(
            f"{text!r} puts the camera inside the sphere (the centre must be more "
            "than 1 radius from the origin)"
        )
    return centre


def colour(text) -> tuple[float, float, float]:
    """S (grey) or R,G,B, each >= 0."""
    values = numbers(text, (1, 3), "(S or R,G,B)")
    if min(values) < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return values * 3 if len(values) == 1 else values


def non_negative(text) -> float:
    (value,) = numbers(text, (1,), "")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def blur(text) -> float:
    """A lens's blur σ in pixels, from 0 to `MAX_BLUR`."""
    (value,) = numbers(text, (1,), "")
    if not 0 <= value <= MAX_BLUR:
        raise argparse.ArgumentTypeError(
            f"must be from 0 to {MAX_BLUR:g} pixels, got {text!r}")
    return value


def blur_or_auto(text):
    """`blur`, or the word auto."""
    return "auto" if text == "auto" else blur(text)


def exponent(text) -> float:
    """A shininess exponent, > 0."""
    (value,) = numbers(text, (1,), "")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def angle(text) -> float:
    """Degrees in [0, 90)."""
    (value,) = numbers(text, (1,), "")
    if not 0 <= value < 90:
        raise argparse.ArgumentTypeError(
            f"must be at least 0 and below 90 degrees, got {text!r}"
        )
    return value


def size(text) -> tuple[int, int]:
    """W or WxH in pixels."""
    match = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+)\s*)?", str(text))
    if not match:
        raise argparse.ArgumentTypeError(f"expected W or WxH in pixels, got {text!r}")
    width = int(match.group(1))
    height = int(match.group(2) or width)
    if not (MIN_SIDE <= width <= MAX_SIDE and MIN_SIDE <= height <= MAX_SIDE):
        raise argparse.ArgumentTypeError(
            f"sides must be {MIN_SIDE} to {MAX_SIDE} pixels, got {width}x{height}"
        )
    return width, height


def count(low, high):
    """A type for whole numbers from `low` to `high`."""

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a whole number, got {text!r}"
            ) from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"must be {low:,} to {high:,}, got {value:,}"
            )
        return value

    return parse


def count_or_auto(low, high):
    """`count(low, high)`, or the word auto."""
    whole = count(low, high)

    def parse(text):
        return "auto" if text == "auto" else whole(text)

    return parse


def looks_negative(token) -> bool:
    """A value such as `-0.3,0.4,1`, not an option."""
    return bool(_NEGATIVE.match(token))


def join_negative_values(argv, value_options) -> list[str]:
    """`--light -0.3,0.4,1` as `--light=-0.3,0.4,1`: argparse would take the value
    for an option."""
    joined, i = [], 0
    while i < len(argv):
        token = argv[i]
        if token == "--":
            joined.extend(argv[i:])
            break
        if token in value_options and i + 1 < len(argv) and _NEGATIVE.match(
            argv[i + 1]
        ):
            joined.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        joined.append(token)
        i += 1
    return joined


_STAND_IN = "\0image-{}"


def shield_dash_files(argv, options, value_options):
    """Existing files whose names start with '-' (`-x.png`) as stand-ins that
    argparse takes for positional arguments, and the map back to the names.

    Returns `(argv, originals)`. A token that is one of the parser's `options`, or
    follows one of its `value_options`, stays as it is; `--` ends the options as
    usual (argparse then takes `-x.png` as it is).
    """
    shielded, originals = [], {}
    after_option = False
    for k, token in enumerate(argv):
        if token == "--":
            shielded.extend(argv[k:])
            break
        if (not after_option and token.startswith("-") and len(token) > 1
                and token.split("=", 1)[0] not in options
                and os.path.isfile(token)):
            stand_in = _STAND_IN.format(len(originals))
            originals[stand_in] = token
            token = stand_in
        after_option = token in value_options
        shielded.append(token)
    return shielded, originals


def model_options(args) -> dict:
    """The `model_named` options of the microfacet flags given; exit 2 for a flag
    that does not apply, or a bad combination."""
    if getattr(args, "joint", False) and args.model in ("ggx", "beckmann"):
        raise Failure("--joint", f"fits one Phong or Blinn material to many images, "
                      f"not {args.model}")
    options = {name: value for name, value in (
        ("fresnel", args.fresnel), ("ior", args.ior),
        ("diffuse", args.diffuse_term)) if value is not None}
    if not options:
        return options
    flag = "--" + next(iter(options)).replace("diffuse", "diffuse-term")
    if args.model not in ("ggx", "beckmann"):
        raise Failure(flag, f"applies to --model ggx or beckmann, not {args.model}")
    if "ior" in options and not 1 < options["ior"] < 10:
        raise Failure("--ior", f"must be from 1 to 10, got {options['ior']:g}")
    return options
