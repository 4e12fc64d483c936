"""Ground-truth cases: a render, its noise and encoding, its PNG file and its JSON."""

import dataclasses
import json
import os
import pathlib

import numpy as np

from ._types import Codes, Colour, Image, Vector3
from .degrade import add_noise, quantise
from .png_encoder import write_png
from .reference import render_sphere
from .srgb import srgb_encode

_COLORSPACES = ("srgb", "linear")


@dataclasses.dataclass(frozen=True)
class Case:
    """One synthetic image and everything that made it.

    - `name`: the file stem.
    - `truth`: a JSON-ready dict of every parameter (see `make_case`).
    - `linear`: the render plus noise, float64 `(H, W, 3)`, before encoding.
    - `codes`: the `uint8`/`uint16` codes that go into the PNG file.
    """

    name: str
    truth: dict
    linear: Image
    codes: Codes


def make_case(
    name: str,
    *,
    size: int | tuple[int, int] = 128,
    model: str = "phong",
    alpha: float = 20.0,
    specular: Colour = 0.5,
    diffuse: Colour = (0.5, 0.3, 0.2),
    ambient: Colour = 0.0,
    light: Vector3 | None = None,
    light_position: Vector3 | None = None,
    light_colour: Colour = 1.0,
    camera: str = "orthographic",
    camera_distance: float = 5.0,
    sphere: tuple[float, float, float] | None = None,
    background: Colour = 0.0,
    supersample: int | str = 4,
    noise: float = 0.0,
    seed: int = 0,
    bits: int = 8,
    colorspace: str = "srgb",
) -> Case:
    """Render, add noise, encode and quantise one image; nothing is written.

    The parameters are those of `render_sphere`, plus:

    **Arguments:**

    - `name`: the file stem, e.g. `"phong_a10"`.
    - `size`: `width` for a square image, or `(width, height)`.
    - `light`: defaults to `(0, 0, 1)` (from the viewer) unless `light_position` is
      given.
    - `sphere`: defaults to centred, radius 0.4 × the shorter side.
    - `noise`: σ of Gaussian noise in linear units, added before encoding.
    - `seed`: seeds the noise.
    - `bits`: 8 or 16.
    - `colorspace`: `"srgb"` (sRGB-encoded codes, sRGB chunk) or `"linear"` (linear
      codes, gAMA 1.0).

    **Returns:**

    A `Case`. Its `truth` holds, under the names above: `model`, `alpha`,
    `specular`, `diffuse`, `ambient`, `light` (unit vector, or null),
    `light_position` (or null), `light_colour`, `camera`, `camera_distance`, `sphere`
    `[cx, cy, r]`, `size` `[width, height]`, `background`, `supersample`,
    `noise_sigma`, `seed`, `bits`, `colorspace`, and `image`, the PNG file's name.
    Colours are `[r, g, b]` lists; `ambient` is a radiance, as in fitshade's output.
    """
    if colorspace not in _COLORSPACES:
        raise ValueError(
            f"colorspace must be one of {_COLORSPACES}, got {colorspace!r}"
        )
    width, height = (size, size) if np.isscalar(size) else size
    if sphere is None:
        sphere = (width / 2, height / 2, 0.4 * min(width, height))
    if light is None and light_position is None:
        light = (0.0, 0.0, 1.0)
    radiance = render_sphere(
        width,
        height,
        sphere=sphere,
        model=model,
        alpha=alpha,
        specular=specular,
        diffuse=diffuse,
        ambient=ambient,
        light=light,
        light_position=light_position,
        light_colour=light_colour,
        camera=camera,
        camera_distance=camera_distance,
        background=background,
        supersample=supersample,
    )
    linear = add_noise(radiance, noise, seed)
    encoded = srgb_encode(linear) if colorspace == "srgb" else linear
    codes = quantise(encoded, bits)
    truth = dict(
        image=f"{name}.png",
        model=model,
        alpha=float(alpha),
        specular=_rgb(specular),
        diffuse=_rgb(diffuse),
        ambient=_rgb(ambient),
        light=None if light is None else _unit(light),
        light_position=None if light_position is None else _floats(light_position),
        light_colour=_rgb(light_colour),
        camera=camera,
        camera_distance=float(camera_distance),
        sphere=_floats(sphere),
        size=[int(width), int(height)],
        background=_rgb(background),
        supersample=supersample if supersample == "box" else int(supersample),
        noise_sigma=float(noise),
        seed=int(seed),
        bits=int(bits),
        colorspace=colorspace,
    )
    return Case(name=name, truth=truth, linear=linear, codes=codes)


def write_case(directory: str | os.PathLike, case: Case) -> pathlib.Path:
    """Write `NAME.png` and its ground truth `NAME.json` into an existing directory.

    **Returns:**

    The path of the PNG file.
    """
    directory = pathlib.Path(directory)
    image_path = directory / case.truth["image"]
    write_png(image_path, case.codes, srgb=case.truth["colorspace"] == "srgb")
    truth_path = directory / f"{case.name}.json"
    truth_path.write_text(json.dumps(case.truth, indent=2) + "\n")
    return image_path


def default_cases(size: int = 128, seed: int = 0) -> list[dict]:
    """The keyword arguments of `make_case` for the standard dataset.

    Both models; α from 2 to 1000; grey and tinted specular colours; lights on the
    view axis and up to 60° off it; two noisy 8-bit sRGB images; two 16-bit linear
    ones; one point light; one perspective camera. Every channel's peak radiance
    stays below 1, so only noise can clip.
    """
    s60, c60 = np.sin(np.pi / 3), np.cos(np.pi / 3)
    off_centre = (0.53 * size, 0.47 * size, 0.36 * size)
    cases = [
        dict(
            name="phong_a2_grey",
            model="phong",
            alpha=2.0,
            specular=0.3,
            diffuse=(0.5, 0.25, 0.1),
            ambient=0.02,
        ),
        dict(
            name="blinn_a5_grey",
            model="blinn",
            alpha=5.0,
            specular=0.35,
            diffuse=(0.1, 0.3, 0.5),
            light=(-0.3, 0.4, 1.0),
        ),
        dict(
            name="phong_a10_tinted",
            model="phong",
            alpha=10.0,
            specular=(0.5, 0.4, 0.15),
            diffuse=(0.2, 0.2, 0.25),
            ambient=(0.01, 0.01, 0.0125),
            light=(0.4, 0.3, 1.0),
        ),
        dict(
            name="blinn_a30_tinted",
            model="blinn",
            alpha=30.0,
            specular=(0.2, 0.35, 0.5),
            diffuse=(0.4, 0.15, 0.1),
            sphere=off_centre,
        ),
        dict(
            name="phong_a100_45deg",
            model="phong",
            alpha=100.0,
            specular=0.5,
            diffuse=(0.3, 0.3, 0.1),
            light=(1.0, 0.0, 1.0),
        ),
        dict(
            name="blinn_a300_60deg",
            model="blinn",
            alpha=300.0,
            specular=0.6,
            diffuse=(0.15, 0.25, 0.3),
            light=(0.0, s60, c60),
        ),
        dict(
            name="phong_a1000_grey",
            model="phong",
            alpha=1000.0,
            specular=0.6,
            diffuse=0.25,
            light=(0.2, -0.2, 1.0),
        ),
        dict(
            name="blinn_a1000_linear16",
            model="blinn",
            alpha=1000.0,
            specular=0.5,
            diffuse=(0.2, 0.3, 0.2),
            light=(-0.5, -0.3, 1.0),
            bits=16,
            colorspace="linear",
        ),
        dict(
            name="phong_a20_linear16",
            model="phong",
            alpha=20.0,
            specular=(0.3, 0.3, 0.4),
            diffuse=(0.4, 0.3, 0.2),
            ambient=0.03,
            light=(-s60, 0.0, c60),
            bits=16,
            colorspace="linear",
        ),
        dict(
            name="phong_a30_noise",
            model="phong",
            alpha=30.0,
            specular=0.4,
            diffuse=(0.3, 0.2, 0.4),
            light=(0.3, 0.3, 1.0),
            noise=0.01,
        ),
        dict(
            name="blinn_a50_noise",
            model="blinn",
            alpha=50.0,
            specular=(0.45, 0.4, 0.3),
            diffuse=(0.25, 0.35, 0.15),
            noise=0.02,
            sphere=off_centre,
        ),
        dict(
            name="blinn_a80_point",
            model="blinn",
            alpha=80.0,
            specular=0.5,
            diffuse=(0.35, 0.2, 0.2),
            light_position=(2.0, 2.0, 4.0),
        ),
        dict(
            name="phong_a40_perspective",
            model="phong",
            alpha=40.0,
            specular=0.4,
            diffuse=(0.2, 0.3, 0.35),
            light=(0.3, 0.5, 1.0),
            camera="perspective",
            camera_distance=4.0,
        ),
    ]
    # Each case its own noise stream, reproducible from the dataset's seed.
    return [dict(case, size=size, seed=seed + i) for i, case in enumerate(cases)]


def write_dataset(
    out: str | os.PathLike, *, size: int = 128, seed: int = 0
) -> list[pathlib.Path]:
    """Write the standard dataset and `index.json` into `out`.

    `out` is created if missing (its parent must exist); files already there with the
    same names are overwritten.

    **Returns:**

    The paths of the PNG files, in index order.
    """
    out = pathlib.Path(out)
    out.mkdir(exist_ok=True)
    paths, entries = [], []
    for parameters in default_cases(size, seed):
        case = make_case(**parameters)
        paths.append(write_case(out, case))
        entries.append(
            dict(name=case.name, image=case.truth["image"], truth=f"{case.name}.json")
        )
    index = dict(generator="data_synth", size=size, seed=seed, cases=entries)
    (out / "index.json").write_text(json.dumps(index, indent=2) + "\n")
    return paths


def _rgb(colour):
    return np.broadcast_to(np.asarray(colour, dtype=np.float64), (3,)).tolist()


def _floats(values):
    return [float(value) for value in values]


def _unit(vector):
    vector = np.asarray(vector, dtype=np.float64)
    return (vector / np.linalg.norm(vector)).tolist()
