"""Tests of data_synth, the independent reference: renderer, degradations, PNG, CLI."""

import json
import pathlib
import subprocess
import sys

import numpy as np
import png
import pytest
from PIL import Image

import data_synth as ds

_ROOT = pathlib.Path(__file__).resolve().parents[1]
_MODELS = ("phong", "blinn")

# A sphere whose centre is the centre of pixel (16, 16), so that pixel sees N = V.
_SIZE = 33
_SPHERE = (16.5, 16.5, 12.0)
_KS = np.array([0.3, 0.4, 0.5])
_KD = np.array([0.2, 0.1, 0.05])
_AMBIENT = np.array([0.01, 0.02, 0.03])
_BACKGROUND = np.array([0.1, 0.2, 0.3])


def _render(model, alpha, **scene):
    scene.setdefault("light", None if "light_position" in scene else (0, 0, 1))
    return ds.render_sphere(
        _SIZE,
        _SIZE,
        sphere=_SPHERE,
        model=model,
        alpha=alpha,
        specular=_KS,
        diffuse=_KD,
        ambient=_AMBIENT,
        background=_BACKGROUND,
        **scene,
    )


def _read_pypng(path):
    # Through an open file: pypng leaves a file it opened itself for the GC to close.
    with open(path, "rb") as file:
        width, height, rows, info = png.Reader(file=file).asDirect()
        pixels = np.vstack([np.asarray(row) for row in rows])
    shape = (height, width) if info["planes"] == 1 else (height, width, info["planes"])
    return pixels.reshape(shape), info


# --- the reference renderer: analytic cases ------------------------------------------


@pytest.mark.parametrize("model", _MODELS)
@pytest.mark.parametrize(
    "scene",
    [
        dict(),
        dict(light_position=(0.0, 0.0, 7.0)),
        dict(camera="perspective", camera_distance=3.0),
        dict(camera="perspective", light_position=(0.0, 0.0, 2.0)),
    ],
    ids=["directional", "point", "perspective", "perspective-point"],
)
def test_mirror_at_centre_gives_full_highlight(model, scene):
    # At the centre N = V = L (also for a point light on the axis and a camera on
    # it), so R = H = N and the specular term is exactly 1 for any alpha.
    image = _render(model, 37.0, **scene)
    np.testing.assert_allclose(image[16, 16], _AMBIENT + _KD + _KS, rtol=1e-14)


@pytest.mark.parametrize("model", _MODELS)
@pytest.mark.parametrize("alpha", [1.0, 7.5, 40.0])
def test_known_angle_gives_known_cosine_power(model, alpha):
    # Pixel (16, 22) has u = 6/12 = 0.5, v = 0: N = (0.5, 0, √0.75), at 30° to V.
    n_z = np.sqrt(0.75)
    # With L = V: Blinn's H = V, so N·H = n_z; Phong's R·V = 2 n_z² − 1 = 0.5.
    spec = n_z**alpha if model == "blinn" else 0.5**alpha
    expected = _AMBIENT + _KD * n_z + _KS * spec
    np.testing.assert_allclose(_render(model, alpha)[16, 22], expected, rtol=1e-13)


@pytest.mark.parametrize("model", _MODELS)
def test_off_axis_mirror_point_gives_full_highlight(model):
    # L at 60° from V in the x–z plane: the mirror normal is at 30°, which is pixel
    # (16, 22) again, so R = V and H = N there; N·L = cos 30°.
    light = (np.sin(np.pi / 3), 0.0, np.cos(np.pi / 3))
    image = _render(model, 500.0, light=light)
    expected = _AMBIENT + _KD * np.sqrt(0.75) + _KS
    np.testing.assert_allclose(image[16, 22], expected, rtol=1e-12)
    # A pixel off the mirror point has a much smaller specular term at alpha = 500.
    assert np.all(image[16, 16] < _AMBIENT + _KD + 0.01 * _KS)


@pytest.mark.parametrize("model", _MODELS)
def test_light_below_horizon_leaves_only_ambient(model):
    # L = −V: N·L < 0 everywhere visible. For Phong, R·V = 1 − 2 n_z² > 0 near the
    # rim, so this also checks that the specular term needs N·L > 0.
    image = _render(model, 2.0, light=(0, 0, -1))
    inside = ds.coverage(_SIZE, _SIZE, _SPHERE, supersample=1) == 1
    assert inside.sum() > 400
    np.testing.assert_array_equal(
        image[inside], np.broadcast_to(_AMBIENT, (inside.sum(), 3))
    )
    np.testing.assert_array_equal(
        image[~inside], np.broadcast_to(_BACKGROUND, ((~inside).sum(), 3))
    )


def test_light_from_the_side_lights_one_half():
    image = _render("phong", 10.0, light=(-2.0, 0.0, 0.0))  # any length
    interior = ds.interior_mask(_SIZE, _SIZE, _SPHERE)
    columns = np.arange(_SIZE)[None, :].repeat(_SIZE, 0)
    right = interior & (columns > 16)  # u > 0: facing away from the light
    left = interior & (columns < 16)
    np.testing.assert_array_equal(
        image[right], np.broadcast_to(_AMBIENT, (right.sum(), 3))
    )
    assert np.all(image[left] > _AMBIENT)


def test_perspective_silhouette_radius():
    # The cone of rays tangent to the unit sphere from (0, 0, d) meets the plane z = 0
    # in a circle of radius d/√(d² − 1) sphere radii.
    d = 1.5
    size, sphere = 64, (32.0, 32.0, 20.0)
    hit = ds.coverage(size, size, sphere, 1, camera="perspective", camera_distance=d)
    x = np.arange(size) + 0.5
    distance = np.hypot(x[None, :] - 32.0, x[:, None] - 32.0)
    radius = 20.0 * d / np.sqrt(d * d - 1)  # ≈ 26.8 pixels, well beyond r = 20
    np.testing.assert_array_equal(
        hit[np.abs(distance - radius) > 1e-6],
        (distance < radius)[np.abs(distance - radius) > 1e-6],
    )


@pytest.mark.parametrize("model", _MODELS)
def test_perspective_approaches_orthographic(model):
    size, sphere = 48, (24.0, 24.0, 18.0)
    scene = dict(
        sphere=sphere,
        model=model,
        alpha=10.0,
        specular=0.5,
        diffuse=0.4,
        light=(0.3, 0.4, 1.0),
    )
    interior = ds.interior_mask(size, size, sphere)
    orthographic = ds.render_sphere(size, size, **scene)[interior]
    errors = [
        np.max(
            np.abs(
                ds.render_sphere(
                    size, size, camera="perspective", camera_distance=d, **scene
                )[interior]
                - orthographic
            )
        )
        for d in (3.0, 30.0, 300.0, 3000.0)
    ]
    # The differences are O(1/d): each tenfold distance cuts them about tenfold.
    assert errors[0] > 0.05
    assert all(later < 0.2 * earlier for earlier, later in zip(errors, errors[1:]))
    assert errors[-1] < 1e-3


def test_point_light_far_away_approaches_directional():
    direction = np.array([0.3, -0.5, 1.0])
    far = direction / np.linalg.norm(direction) * 1e7
    directional = _render("blinn", 50.0, light=direction)
    point = _render("blinn", 50.0, light_position=far)
    np.testing.assert_allclose(point, directional, atol=1e-5)
    near = _render("blinn", 50.0, light_position=direction * 2)
    assert np.max(np.abs(near - directional)) > 0.01


@pytest.mark.parametrize(
    "bad",
    [
        dict(light=None),
        dict(light_position=(0, 0, 3)),
        dict(light=(0, 0, 0)),
        dict(model="cook-torrance"),
        dict(camera="fisheye"),
        dict(camera="perspective", camera_distance=1.0),
        dict(alpha=-1.0),
        dict(supersample=0),
        dict(specular=(0.1, 0.2)),
    ],
)
def test_bad_arguments_raise(bad):
    arguments = (
        dict(sphere=_SPHERE, alpha=5.0, specular=0.5, diffuse=0.5, light=(0, 0, 1))
        | bad
    )
    with pytest.raises(ValueError):
        ds.render_sphere(_SIZE, _SIZE, **arguments)


# --- supersampling -------------------------------------------------------------------


def test_supersampling_keeps_smooth_interior():
    size, sphere = 64, (32.0, 31.5, 25.0)
    scene = dict(
        sphere=sphere,
        model="phong",
        alpha=2.0,
        specular=0.2,
        diffuse=(0.5, 0.4, 0.3),
        light=(0.2, 0.3, 1.0),
    )
    plain = ds.render_sphere(size, size, supersample=1, **scene)
    fine = ds.render_sphere(size, size, supersample=4, **scene)
    # The pixel mean departs from the centre value by about (curvature)/12 per pixel²;
    # n_z = √(1 − ρ²) curves without bound at the rim, hence a 3-pixel margin.
    interior = ds.interior_mask(size, size, sphere, margin=3.0)
    np.testing.assert_allclose(fine[interior], plain[interior], atol=1e-3)
    assert np.max(np.abs(fine[interior] - plain[interior])) > 1e-6  # K really changed


def test_supersampling_gives_fractional_coverage_at_the_edge():
    # A flat sphere (ambient only) on a flat background: each pixel of the K×K render
    # is exactly the coverage-weighted mix of the two.
    size, sphere, k = 40, (19.3, 20.6, 14.2), 4
    inside, outside = np.array([0.6, 0.4, 0.2]), np.array([0.0, 0.05, 0.1])
    image = ds.render_sphere(
        size,
        size,
        sphere=sphere,
        alpha=1.0,
        specular=0.0,
        diffuse=0.0,
        ambient=inside,
        light=(0, 0, 1),
        background=outside,
        supersample=k,
    )
    cover = ds.coverage(size, size, sphere, k)
    expected = cover[..., None] * inside + (1 - cover[..., None]) * outside
    np.testing.assert_allclose(image, expected, atol=1e-15)
    edge = (cover > 0) & (cover < 1)
    # Partly covered pixels lie on the silhouette: their centres within √½ of it.
    x = np.arange(size) + 0.5
    distance = np.hypot(x[None, :] - sphere[0], x[:, None] - sphere[1])
    assert np.all(np.abs(distance[edge] - sphere[2]) < np.sqrt(0.5))
    assert edge.sum() > 4 * sphere[2]  # a circle crosses about 8 r pixels
    assert set(np.unique(cover[edge] * k * k)) > {1.0, 8.0, 15.0}
    np.testing.assert_allclose(cover.sum(), np.pi * 14.2**2, rtol=5e-3)


def test_box_filter_is_the_area_mean():
    # Coverage under the box filter is the exact area fraction, to the resolution
    # of its 16×16 samples on the pixels the outline crosses.
    size, sphere = 40, (19.3, 20.6, 14.2)
    box = ds.coverage(size, size, sphere, "box")
    np.testing.assert_allclose(box, ds.coverage(size, size, sphere, 16), atol=1e-15)
    np.testing.assert_allclose(box.sum(), np.pi * 14.2**2, rtol=1e-3)
    # In the interior the shading is smooth: K = 1 (centre) and the box agree to
    # the pixel's curvature term, away from the rim and the highlight.
    scene = dict(sphere=(32.0, 31.5, 25.0), model="phong", alpha=2.0, specular=0.0,
                 diffuse=(0.5, 0.4, 0.3), light=(0.2, 0.3, 1.0))
    centre = ds.render_sphere(64, 64, supersample=1, **scene)
    area = ds.render_sphere(64, 64, supersample="box", **scene)
    interior = ds.interior_mask(64, 64, scene["sphere"], margin=3.0)
    np.testing.assert_allclose(area[interior], centre[interior], atol=1e-3)
    # And the box agrees with a much finer point sampling everywhere.
    fine = ds.render_sphere(64, 64, supersample=32, **scene)
    np.testing.assert_allclose(area, fine, atol=5e-3)
    np.testing.assert_allclose(area[interior], fine[interior], atol=1e-6)
    with pytest.raises(ValueError, match="box"):
        ds.render_sphere(64, 64, supersample="tent", **scene)


# --- sRGB, noise, quantisation -------------------------------------------------------


def test_srgb_known_values():
    linear = np.array([0.0, 0.0031308, 0.5, 1.0, -0.01])
    encoded = np.array([0.0, 0.04045, 0.7353569830524495, 1.0, -0.1292])
    np.testing.assert_allclose(ds.srgb_encode(linear), encoded, atol=1e-7)
    np.testing.assert_allclose(ds.srgb_decode(encoded), linear, atol=1e-7)
    # Middle grey decodes to 0.214, not the 0.218 of a plain 2.2 power.
    np.testing.assert_allclose(ds.srgb_decode(0.5), 0.21404114048223255, rtol=1e-12)


def test_srgb_round_trip_and_monotone():
    linear = np.concatenate(
        [np.linspace(-0.05, 1.2, 20001), 0.0031308 + np.linspace(-1e-6, 1e-6, 201)]
    )
    np.testing.assert_allclose(
        ds.srgb_decode(ds.srgb_encode(linear)), linear, atol=1e-8
    )
    codes = np.linspace(0, 1, 4097)
    np.testing.assert_allclose(ds.srgb_encode(ds.srgb_decode(codes)), codes, atol=1e-8)
    grid = np.linspace(-0.05, 1.2, 20001)
    assert np.all(np.diff(ds.srgb_encode(grid)) > 0)
    assert np.all(np.diff(ds.srgb_decode(grid)) > 0)


def test_srgb_continuous_at_the_knee():
    eps = 1e-12
    for f, knee in ((ds.srgb_encode, 0.0031308), (ds.srgb_decode, 0.04045)):
        assert abs(f(knee + eps) - f(knee - eps)) < 1e-7


@pytest.mark.parametrize("bits, dtype", [(8, np.uint8), (16, np.uint16)])
def test_quantise_levels_and_rounding(bits, dtype):
    top = 2**bits - 1
    k = np.arange(top + 1)
    for level in (k / top, (k + 0.49) / top):
        codes = ds.quantise(level, bits)
        assert codes.dtype == dtype
        np.testing.assert_array_equal(codes, k)
    np.testing.assert_array_equal(ds.quantise((k[:-1] + 0.51) / top, bits), k[1:])


def test_quantise_clips_and_rejects():
    np.testing.assert_array_equal(
        ds.quantise([-0.5, -1e-9, 1 + 1e-9, 7.0], 8), [0, 0, 255, 255]
    )
    with pytest.raises(ValueError):
        ds.quantise([0.5, np.nan], 16)
    with pytest.raises(ValueError):
        ds.quantise([0.5], 12)


def test_add_noise_is_seeded_gaussian():
    image = np.full((200, 250, 3), 0.25)
    noisy = ds.add_noise(image, 0.01, seed=3)
    np.testing.assert_array_equal(noisy, ds.add_noise(image, 0.01, seed=3))
    assert not np.array_equal(noisy, ds.add_noise(image, 0.01, seed=4))
    residual = noisy - image
    assert abs(residual.mean()) < 1e-4  # 5 σ/√n
    np.testing.assert_allclose(residual.std(), 0.01, rtol=0.01)
    np.testing.assert_array_equal(ds.add_noise(image, 0.0, seed=0), image)


# --- the PNG encoder -----------------------------------------------------------------


def _codes(shape, dtype, seed=0):
    top = np.iinfo(dtype).max
    return np.random.default_rng(seed).integers(
        0, top, shape, endpoint=True, dtype=dtype
    )


def test_png_8bit_rgb_read_by_pillow(tmp_path):
    codes = _codes((17, 23, 3), np.uint8)
    ds.write_png(tmp_path / "a.png", codes)
    with Image.open(tmp_path / "a.png") as image:
        assert image.mode == "RGB"
        np.testing.assert_array_equal(np.asarray(image), codes)


def test_png_16bit_grey_read_by_pillow(tmp_path):
    codes = _codes((19, 13), np.uint16)
    codes[0, :3] = [0, 1, 65535]  # both ends and the lowest step
    ds.write_png(tmp_path / "g.png", codes, srgb=False)
    with Image.open(tmp_path / "g.png") as image:
        assert image.mode.startswith("I")
        np.testing.assert_array_equal(np.asarray(image).astype(np.int64), codes)


@pytest.mark.parametrize(
    "shape, dtype",
    [((21, 11, 3), np.uint16), ((9, 14), np.uint8), ((300, 310, 3), np.uint16)],
    ids=["rgb16", "grey8", "rgb16-many-idat"],
)
def test_png_read_by_pypng(tmp_path, shape, dtype):
    codes = _codes(shape, dtype)
    ds.write_png(tmp_path / "b.png", codes, srgb=False)
    pixels, info = _read_pypng(tmp_path / "b.png")
    assert info["bitdepth"] == dtype().nbytes * 8
    np.testing.assert_array_equal(pixels, codes)


def test_png_colour_space_chunks(tmp_path):
    codes = _codes((4, 5, 3), np.uint8)
    cases = {
        "srgb": dict(srgb=True),
        "linear": dict(srgb=False),
        "gamma22": dict(srgb=False, gamma=1 / 2.2),
        "untagged": dict(untagged=True),
    }
    for name, options in cases.items():
        ds.write_png(tmp_path / f"{name}.png", codes, **options)
    chunks = {name: dict(ds.read_chunks(tmp_path / f"{name}.png")) for name in cases}
    assert chunks["srgb"]["sRGB"] == b"\x00"
    assert int.from_bytes(chunks["srgb"]["gAMA"], "big") == 45455
    assert "sRGB" not in chunks["linear"]
    assert int.from_bytes(chunks["linear"]["gAMA"], "big") == 100000
    assert int.from_bytes(chunks["gamma22"]["gAMA"], "big") == 45455
    assert not {"sRGB", "gAMA"} & set(chunks["untagged"])
    # pypng agrees on the gamma it reports.
    for name, gamma in (("srgb", 0.45455), ("linear", 1.0)):
        info = _read_pypng(tmp_path / f"{name}.png")[1]
        assert info["gamma"] == pytest.approx(gamma)
    order = [kind for kind, _ in ds.read_chunks(tmp_path / "srgb.png")]
    assert order == ["IHDR", "sRGB", "gAMA", "IDAT", "IEND"]


def test_png_read_chunks_checks_crc(tmp_path):
    ds.write_png(tmp_path / "c.png", _codes((4, 4), np.uint8))
    content = bytearray((tmp_path / "c.png").read_bytes())
    content[20] ^= 0xFF  # inside IHDR's data
    (tmp_path / "c.png").write_bytes(bytes(content))
    with pytest.raises(ValueError, match="CRC"):
        ds.read_chunks(tmp_path / "c.png")


def test_png_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError):
        ds.write_png(tmp_path / "x.png", np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError):
        ds.write_png(tmp_path / "x.png", np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(ValueError):
        ds.write_png(tmp_path / "x.png", np.zeros((4, 4), np.uint8), gamma=1.0)


# --- cases, the dataset and the command line -----------------------------------------


def test_write_case_round_trip(tmp_path):
    case = ds.make_case(
        "t",
        size=(40, 30),
        model="blinn",
        alpha=25.0,
        specular=0.4,
        diffuse=(0.3, 0.2, 0.1),
        light=(0.0, 0.0, 2.0),
        noise=0.0,
        bits=8,
        colorspace="srgb",
    )
    path = ds.write_case(tmp_path, case)
    assert path == tmp_path / "t.png"
    truth = json.loads((tmp_path / "t.json").read_text())
    assert truth == case.truth and truth["light"] == [0.0, 0.0, 1.0]
    assert truth["size"] == [40, 30] and truth["sphere"] == [20.0, 15.0, 12.0]
    pixels, info = _read_pypng(path)
    np.testing.assert_array_equal(pixels, case.codes)
    assert info["gamma"] == pytest.approx(0.45455)
    # Decoding the file gives back the reference render within half an 8-bit step.
    reference = ds.render_sphere(
        40,
        30,
        sphere=truth["sphere"],
        model="blinn",
        alpha=25.0,
        specular=0.4,
        diffuse=(0.3, 0.2, 0.1),
        light=(0, 0, 1),
        supersample=truth["supersample"],
    )
    encoded_error = np.abs(pixels / 255 - ds.srgb_encode(reference))
    assert encoded_error.max() <= 0.5 / 255 + 1e-12


def test_make_case_noise_is_linear_and_seeded():
    options = dict(
        size=24,
        alpha=10.0,
        noise=0.02,
        seed=5,
        bits=16,
        colorspace="linear",
        supersample=1,
    )
    case = ds.make_case("n", **options)
    clean = ds.make_case("n", **(options | dict(noise=0.0)))
    np.testing.assert_array_equal(case.linear, ds.add_noise(clean.linear, 0.02, 5))
    np.testing.assert_array_equal(case.codes, ds.quantise(case.linear, 16))
    assert case.truth["noise_sigma"] == 0.02 and case.truth["seed"] == 5


def _run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "data_synth", *map(str, args)],
        cwd=_ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_writes_a_reproducible_dataset(tmp_path):
    out = tmp_path / "synth"
    result = _run_cli("--out", out, "--size", 32, "--seed", 7)
    assert result.returncode == 0, result.stderr
    index = json.loads((out / "index.json").read_text())
    assert len(index["cases"]) >= 12
    truths = [
        json.loads((out / entry["truth"]).read_text()) for entry in index["cases"]
    ]
    assert {truth["model"] for truth in truths} == set(_MODELS)
    assert {truth["bits"] for truth in truths} == {8, 16}
    assert {truth["colorspace"] for truth in truths} == {"srgb", "linear"}
    assert (
        min(t["alpha"] for t in truths) <= 2 and max(t["alpha"] for t in truths) >= 1000
    )
    assert any(t["light_position"] is not None for t in truths)
    assert any(t["camera"] == "perspective" for t in truths)
    assert sum(t["noise_sigma"] > 0 for t in truths) >= 2
    # Some light is at least 55° off the view axis.
    assert max(np.degrees(np.arccos(t["light"][2])) for t in truths if t["light"]) > 55
    for entry, truth in zip(index["cases"], truths):
        pixels, info = _read_pypng(out / entry["image"])
        assert info["bitdepth"] == truth["bits"]
        assert pixels.shape == (truth["size"][1], truth["size"][0], 3)
        # The ground truth alone reproduces the file, bit for bit.
        parameters = {
            key: truth[key]
            for key in (
                "model",
                "alpha",
                "specular",
                "diffuse",
                "ambient",
                "light",
                "light_position",
                "light_colour",
                "camera",
                "camera_distance",
                "sphere",
                "size",
                "background",
                "supersample",
                "seed",
                "bits",
                "colorspace",
            )
        }
        again = ds.make_case(entry["name"], noise=truth["noise_sigma"], **parameters)
        np.testing.assert_array_equal(pixels, again.codes)
        # Only noise may clip.
        if truth["noise_sigma"] == 0:
            assert pixels.max() < 2 ** truth["bits"] - 1


@pytest.mark.parametrize("where", ["missing/child", "a-file"])
def test_cli_bad_out_is_a_one_line_error(tmp_path, where):
    (tmp_path / "a-file").write_text("not a directory")
    result = _run_cli("--out", tmp_path / where)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and "Traceback" not in result.stderr
    assert not (tmp_path / "missing").exists()


def test_cli_help_explains_the_output():
    result = _run_cli("--help")
    assert result.returncode == 0
    for word in ("--out", "--size", "--seed", "index.json", ".json", "examples"):
        assert word in result.stdout


# --- the pinhole camera --------------------------------------------------------------


def _pinhole_ellipse(width, height, fov, centre):
    """Each pixel centre's value of the outline's conic, written as an ellipse.

    The tangent cone of half-angle β = asin(1/|c|) about the sphere's direction,
    which is θ off the optical axis at azimuth φ, meets the image plane z = −f in
    the ellipse `A (s − s0)² + cos²β t² = R` in coordinates (s, t) turned by φ.
    Returns `1 − (A (s − s0)² + cos²β t²)/R` (> 0 inside) and the ellipse's area.
    """
    f = (width / 2) / np.tan(np.radians(fov) / 2)
    distance = np.linalg.norm(centre)
    beta = np.arcsin(1 / distance)
    theta = np.arccos(-centre[2] / distance)
    phi = np.arctan2(centre[1], centre[0])
    x = np.arange(width) + 0.5 - width / 2
    y = height / 2 - (np.arange(height) + 0.5)
    x, y = np.meshgrid(x, y)
    s = x * np.cos(phi) + y * np.sin(phi)
    t = -x * np.sin(phi) + y * np.cos(phi)
    a = np.cos(beta) ** 2 - np.sin(theta) ** 2
    s0 = f * np.sin(theta) * np.cos(theta) / a
    r = f * f * (np.cos(theta) ** 2 - np.cos(beta) ** 2) + a * s0 * s0
    level = 1 - (a * (s - s0) ** 2 + np.cos(beta) ** 2 * t * t) / r
    return level, np.pi * r / np.sqrt(a * np.cos(beta) ** 2)


@pytest.mark.parametrize("centre", [(0.0, 0.0, -4.0), (1.0, -0.5, -5.5)])
def test_pinhole_outline_is_the_analytic_ellipse(centre):
    width, height, fov = 64, 48, 50.0
    camera = dict(camera="pinhole", fov=fov, sphere_centre=centre)
    level, area = _pinhole_ellipse(width, height, fov, np.array(centre))
    hit = ds.coverage(width, height, None, 1, **camera)
    clear = np.abs(level) > 1e-9
    np.testing.assert_array_equal(hit[clear], (level > 0)[clear])
    box = ds.coverage(width, height, None, "box", **camera)
    np.testing.assert_allclose(box, ds.coverage(width, height, None, 16, **camera),
                               atol=1e-12)
    np.testing.assert_allclose(box.sum(), area, rtol=2e-3)
    interior = ds.interior_mask(width, height, **camera)
    assert interior.sum() > 0.8 * area - 4 * np.sqrt(area)
    np.testing.assert_allclose(box[interior], 1.0, atol=1e-12)


@pytest.mark.parametrize("model", _MODELS)
def test_pinhole_far_on_axis_approaches_orthographic(model):
    # A sphere at distance D subtends asin(1/D): r = f/√(D² − 1) pixels.
    size, radius = 48, 18.0
    scene = dict(model=model, alpha=10.0, specular=0.5, diffuse=0.4,
                 light=(0.3, 0.4, 1.0))
    sphere = (size / 2, size / 2, radius)
    interior = ds.interior_mask(size, size, sphere)
    orthographic = ds.render_sphere(size, size, sphere=sphere, **scene)[interior]
    errors = []
    for distance in (3.0, 30.0, 300.0, 3000.0):
        fov = 2 * np.degrees(np.arctan(size / 2 / (radius * np.sqrt(distance**2 - 1))))
        pinhole = ds.render_sphere(size, size, camera="pinhole", fov=fov,
                                   sphere_centre=(0, 0, -distance), **scene)
        errors.append(np.max(np.abs(pinhole[interior] - orthographic)))
    assert errors[0] > 0.05
    assert all(later < 0.2 * earlier for earlier, later in zip(errors, errors[1:]))
    assert errors[-1] < 1e-3


@pytest.mark.parametrize("model", _MODELS)
def test_pinhole_light_position_is_relative_to_the_camera(model):
    # A lamp at the camera lights every point along its view ray (L = V); the ray
    # through the sphere's centre meets it square on: the full highlight.
    centre = (1.2, -0.6, -6.0)
    f = 16.5 / np.tan(np.radians(35.0) / 2)
    column = int(16.5 + f * centre[0] / -centre[2])
    row = int(16.5 - f * centre[1] / -centre[2])
    image = ds.render_sphere(33, 33, camera="pinhole", fov=35.0, sphere_centre=centre,
                             model=model, alpha=30.0, specular=_KS, diffuse=_KD,
                             light_position=(0.0, 0.0, 0.0))
    ray = np.array([column + 0.5 - 16.5, 16.5 - (row + 0.5), -f])
    ray /= np.linalg.norm(ray)
    # N·V for that ray from the chord geometry: cos of the angle at the hit point.
    sin_offset = np.linalg.norm(np.cross(ray, centre))  # distance of centre from ray
    cosine = np.sqrt(1 - sin_offset**2)
    expected = _KD * cosine + _KS * (
        cosine**30 if model == "blinn" else (2 * cosine**2 - 1) ** 30
    )
    np.testing.assert_allclose(image[row, column], expected, rtol=1e-9)
    assert sin_offset < 0.1


@pytest.mark.parametrize(
    "bad",
    [
        dict(fov=0.0),
        dict(fov=180.0),
        dict(sphere_centre=(0.0, 0.0, 3.0)),
        dict(sphere_centre=(0.0, 0.0, -0.9)),
        dict(sphere_centre=(0.5, 0.5, 0.5)),
        dict(sphere=(16.0, 16.0, 8.0)),
        dict(fov=None),
    ],
)
def test_pinhole_bad_arguments_raise(bad):
    arguments = dict(camera="pinhole", fov=40.0, sphere_centre=(0.0, 0.0, -4.0),
                     alpha=5.0, specular=0.5, diffuse=0.5, light=(0, 0, 1)) | bad
    with pytest.raises(ValueError):
        ds.render_sphere(_SIZE, _SIZE, **arguments)
