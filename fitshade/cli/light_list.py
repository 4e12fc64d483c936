"""A light for each image: the files of `--lights`, `--light-positions` and
`--light-intensities`.

Each file holds one entry a line, the i-th for the i-th image in input order
(after folders and `--files-from` are expanded). Numbers are separated by spaces
or commas; blank lines and `#` comments are skipped, and so is a first line that
holds only a whole number equal to the count of entries after it (as some
photometric-stereo sets write). Every problem is a one-line `Failure` naming the
file and the line; a file whose count does not match the images is refused
before anything is read or fitted.
"""

import argparse
import math
import re
from typing import NamedTuple

from . import arguments
from .errors import Failure

_SEPARATORS = re.compile(r"[,\s]+")


class ImageLight(NamedTuple):
    """One image's light, as the files give it (None where no file says)."""

    direction: tuple | None = None  # towards a directional light, any length
    position: tuple | None = None  # a point light, eye space, sphere radii
    intensity: tuple | None = None  # (r, g, b) > 0: the image is divided by it


def given(args) -> bool:
    """Whether `args` give a light per image (`--lights` or `--light-positions`)."""
    return (getattr(args, "lights", None) is not None
            or getattr(args, "light_positions", None) is not None)


def image_lights(args, count: int) -> list[ImageLight] | None:
    """One `ImageLight` per input image from `args`' files, or None when none of
    `--lights`, `--light-positions` and `--light-intensities` is given.

    **Raises:**

    `Failure` naming the file (and its line) for an unreadable or malformed
    file, or one whose entries are not one per image.
    """
    directions = positions = intensities = None
    if args.lights is not None:
        directions = _matched(args.lights, read_directions(args.lights), count,
                              "light directions")
    if args.light_positions is not None:
        positions = _matched(args.light_positions,
                             read_positions(args.light_positions), count,
                             "light positions")
    if args.light_intensities is not None:
        intensities = _matched(args.light_intensities,
                               read_intensities(args.light_intensities), count,
                               "light intensities")
    if directions is None and positions is None and intensities is None:
        return None
    return [ImageLight(None if directions is None else directions[k],
                       None if positions is None else positions[k],
                       None if intensities is None else intensities[k])
            for k in range(count)]


def _matched(path, values: list, count: int, what: str) -> list:
    if len(values) != count:
        images = f"{count} image" + ("" if count == 1 else "s")
        raise Failure(path, f"lists {len(values)} {what} for {images} (one a line, "
                      "the i-th for the i-th image in input order)")
    return values


def read_directions(path) -> list[tuple]:
    """The light directions `x y z` of the file `path`, as given (not normalised)."""
    return [_direction(numbers, path, line)
            for line, numbers in _entries(path, "light direction x y z")]


def read_positions(path) -> list[tuple]:
    """The point-light positions `x y z` of the file `path`."""
    return [_three(numbers, path, line, "a light position x y z")
            for line, numbers in _entries(path, "light position x y z")]


def read_intensities(path) -> list[tuple]:
    """The light intensities of the file `path`: `r g b` or one grey value a
    line, each > 0, as `(r, g, b)`."""
    return [_intensity(numbers, path, line)
            for line, numbers in _entries(path, "intensity r g b (or one grey value)")]


def _entries(path, what: str) -> list[tuple[int, list[str]]]:
    """`(line number, fields)` of each entry, the count line left out."""
    entries = []
    for number, line in enumerate(_text(path).split("\n"), start=1):
        fields = [f for f in _SEPARATORS.split(line.split("#", 1)[0]) if f]
        if fields:
            entries.append((number, fields))
    if not entries:
        raise Failure(path, f"holds no {what} (one a line)")
    first = entries[0][1]
    if len(first) == 1 and first[0].isdigit() and int(first[0]) == len(entries) - 1:
        return entries[1:]
    return entries


def _text(path) -> str:
    try:
        with open(path, encoding="utf-8") as file:
            return file.read()
    except OSError as exc:
        raise Failure(path, f"cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise Failure(path, "is not a text file") from None


def _values(fields, path, line) -> tuple[float, ...]:
    """The fields as finite float32 numbers."""
    values = []
    for field in fields:
        try:
            value = float(field)
        except ValueError:
            raise Failure(path, f"line {line}: {field!r} is not a number") from None
        if not math.isfinite(value):
            raise Failure(path, f"line {line}: {field!r} is not finite")
        values.append(value)
    try:
        arguments.numbers(",".join(map(repr, values)), (len(values),), "")
    except argparse.ArgumentTypeError as exc:
        raise Failure(path, f"line {line}: {exc}") from None
    return tuple(values)


def _three(fields, path, line, what: str) -> tuple[float, float, float]:
    if len(fields) != 3:
        raise Failure(path, f"line {line}: expected 3 numbers ({what}), got "
                      f"{len(fields)}: {' '.join(fields)!r}")
    return _values(fields, path, line)


def _direction(fields, path, line) -> tuple[float, float, float]:
    vector = _three(fields, path, line, "a light direction x y z")
    try:
        return arguments.direction(",".join(map(repr, vector)))
    except argparse.ArgumentTypeError as exc:
        raise Failure(path, f"line {line}: {exc}") from None


def _intensity(fields, path, line) -> tuple[float, float, float]:
    if len(fields) not in (1, 3):
        raise Failure(path, f"line {line}: expected 3 numbers (an intensity r g b) "
                      f"or 1 (grey), got {len(fields)}: {' '.join(fields)!r}")
    values = _values(fields, path, line)
    if min(values) <= 0:
        raise Failure(path, f"line {line}: an intensity must be > 0, got "
                      f"{' '.join(fields)!r}")
    return values * 3 if len(values) == 1 else values
