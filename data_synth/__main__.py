"""`python -m data_synth`: write the standard synthetic dataset."""

import argparse
import pathlib
import sys

from .dataset import write_dataset

_DESCRIPTION = """\
Write a small dataset of Phong- and Blinn-shaded spheres with their ground truth,
rendered by data_synth's float64 NumPy reference renderer (which shares no code with
fitshade).

For every case DIR gets NAME.png and NAME.json; the JSON holds every parameter that
made the image (model, alpha, specular, diffuse, ambient, light, camera, sphere,
supersample, noise sigma and seed, bits, colorspace), so it can be rendered again and
compared with a fit. DIR/index.json lists the cases. Files already in DIR with the
same names are overwritten.
"""

_EPILOG = """\
examples:
  python -m data_synth --out synth
  python -m data_synth --out synth --size 256 --seed 1
  fitshade fit synth/*.png --json > fits.jsonl
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        # One line, as fitshade's CLI does, instead of argparse's usage block.
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0, or 2 for bad usage)."""
    parser = _Parser(
        prog="python -m data_synth",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        type=pathlib.Path,
        help="directory to write into; created if missing, but its parent must exist",
    )
    parser.add_argument(
        "--size",
        type=_size,
        default=128,
        metavar="N",
        help="width and height of each image in pixels (default: 128)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the noise; case i uses SEED + i (default: 0)",
    )
    args = parser.parse_args(argv)

    out = args.out
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out}: exists and is not a directory")
    if not out.exists() and not out.absolute().parent.is_dir():
        parser.error(
            f"--out {out}: parent directory {out.absolute().parent} does not exist"
        )
    try:
        paths = write_dataset(out, size=args.size, seed=args.seed)
    except OSError as error:
        parser.error(f"--out {out}: {error.strerror or error}")
    print(
        f"wrote {len(paths)} images ({args.size}x{args.size}) and their truth to {out}"
    )
    return 0


def _size(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected whole pixels, got {text!r}"
        ) from None
    if value < 8:
        raise argparse.ArgumentTypeError(f"must be at least 8, got {value}")
    return value


if __name__ == "__main__":
    sys.exit(main())
