"""Spheres whose outline is partly visible: cut by the image's frame, on a flat
8-bit (JPEG) background, with a dark side on a noisy dark background, and given
by a coverage mask (`fitshade fit --mask`). References are data_synth renders.

Fits are few (each image shape and camera compiles once): 128 px renders, one
orthographic and one pinhole shape shared by the given and found fits.
"""

import io
import json

import numpy as np
import pytest
from helpers import run_cli

import data_synth as ds
import fitshade as fs
from fitshade.detect import (
    DetectionError,
    find_sphere,
    find_sphere_centre,
    sphere_from_mask,
)
from fitshade.images import srgb_decode

SIZE = 128
ALPHA = 30.0
MATERIAL = dict(specular=0.5, diffuse=(0.5, 0.3, 0.2), ambient=0.02)
# Cut by the right edge, and by the bottom and right edges; lit from inside the
# image, so that the outline inside it stands out.
CUTS = {
    "one_side": ((100.0, 64.0, 40.0), (-0.3, 0.2, 1.0)),
    "two_sides": ((100.0, 100.0, 45.0), (-0.4, 0.4, 1.0)),
}
FOV = 40.0


def _render(sphere, light, noise=0.003, seed=0, **extra):
    linear = ds.render_sphere(SIZE, SIZE, sphere=sphere, model="phong", alpha=ALPHA,
                              light=light, supersample=4, **(MATERIAL | extra))
    return ds.add_noise(linear, noise, seed)


def _pinhole_centre():
    """A sphere of about 30 px radius whose outline the right edge cuts."""
    f = (SIZE / 2) / np.tan(np.radians(FOV) / 2)
    distance = 1 / np.sin(np.arctan(30 / f))
    direction = np.array([(SIZE / 2 - 5) / f, 0.1, -1.0])
    return tuple(distance * direction / np.linalg.norm(direction))


PINHOLE_LIGHT = (-0.3, 0.3, 1.0)


def _pinhole_render(centre, noise=0.003):
    linear = ds.render_sphere(SIZE, SIZE, camera="pinhole", fov=FOV,
                              sphere_centre=centre, model="phong", alpha=ALPHA,
                              light=PINHOLE_LIGHT, supersample=4, **MATERIAL)
    return ds.add_noise(linear, noise, 0)


def _alpha_within(result, tolerance_share=0.0):
    alpha = float(result.material.alpha)
    stderr = float(result.stderr.alpha)
    assert bool(result.identifiable)
    assert abs(alpha - ALPHA) <= 3 * stderr + tolerance_share * ALPHA, (alpha, stderr)


# ------------------------------------------------------------------ detection


@pytest.mark.parametrize("name", sorted(CUTS))
def test_a_sphere_cut_by_the_frame_is_found(name):
    sphere, light = CUTS[name]
    image = _render(sphere, light)
    assert image[:, -1].max() > 0.1  # the frame cuts the sphere
    found = np.array(find_sphere(image))
    assert np.all(np.abs(found - sphere) < 0.3), found


def test_a_pinhole_sphere_cut_by_the_frame_is_found():
    centre = _pinhole_centre()
    image = _pinhole_render(centre)
    assert image[:, -1].max() > 0.1
    found = find_sphere_centre(image, FOV)
    assert np.linalg.norm(np.subtract(found, centre)) < 0.03 * np.linalg.norm(centre)


def test_a_sphere_mostly_outside_the_frame_is_refused_in_one_line():
    image = _render((150.0, 64.0, 40.0), (0.3, 0.2, 1.0))
    with pytest.raises(DetectionError, match="too little of the sphere lies inside") \
            as info:
        find_sphere(image)
    assert "\n" not in str(info.value)


def _jpeg(codes, quality):
    imageio = pytest.importorskip("imageio.v3")
    try:
        data = imageio.imwrite("<bytes>", codes, extension=".jpg", quality=quality)
    except Exception:  # noqa: BLE001 - no JPEG writer: the quantised codes alone
        return codes
    return imageio.imread(io.BytesIO(data), extension=".jpg")


@pytest.mark.parametrize("background", [0.0, 0.2])
def test_a_jpeg_on_a_flat_background_is_found(background):
    # A perfectly flat border has no noise to measure; the JPEG's ringing and
    # chroma bleeding spread around the sphere.
    sphere = (61.3, 66.8, 40.2)
    linear = _render(sphere, (0.3, 0.4, 1.0), noise=0.0, background=background)
    codes = _jpeg(ds.quantise(ds.srgb_encode(linear), 8), quality=75)
    found = np.array(find_sphere(srgb_decode(codes / 255.0)))
    assert np.all(np.abs(found - sphere) < 1.0), found


def test_a_dark_side_on_a_noisy_dark_background_is_found():
    # The unlit half (0) is darker than the background (0.05), but by less than
    # the noise: only the lit half's outline stands out.
    sphere = (60.5, 63.2, 42.0)
    linear = ds.render_sphere(SIZE, SIZE, sphere=sphere, alpha=ALPHA, specular=0.5,
                              diffuse=(0.5, 0.3, 0.2), light=(1.0, 0.2, 0.4),
                              background=0.05, supersample=4)
    noisy = ds.add_noise(linear, 0.03, 1)
    image = srgb_decode(ds.quantise(ds.srgb_encode(noisy), 8) / 255.0)
    found = np.array(find_sphere(image))
    assert np.all(np.abs(found - sphere) < 1.0), found


def test_the_sphere_of_a_mask_cut_by_the_frame():
    sphere, _ = CUTS["two_sides"]
    mask = ds.coverage(SIZE, SIZE, sphere, 4) >= 0.5
    np.testing.assert_allclose(sphere_from_mask(mask), sphere, atol=0.2)
    centre = _pinhole_centre()
    cover = ds.coverage(SIZE, SIZE, supersample=4, camera="pinhole", fov=FOV,
                        sphere_centre=centre) >= 0.5
    found = sphere_from_mask(cover, fov=FOV)
    assert np.linalg.norm(np.subtract(found, centre)) < 0.03 * np.linalg.norm(centre)
    with pytest.raises(DetectionError, match="no pixel"):
        sphere_from_mask(np.zeros((16, 16)))


# ------------------------------------------------------------------ library fit


@pytest.mark.parametrize("name", sorted(CUTS))
@pytest.mark.parametrize("sphere_from", ["given", "found"])
def test_fit_of_a_sphere_cut_by_the_frame(name, sphere_from):
    sphere, light = CUTS[name]
    image = _render(sphere, light).astype(np.float32)
    circle = sphere if sphere_from == "given" else find_sphere(image)
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*circle), light=fs.Directional(light))
    result = fs.fit(image, scene, fs.Phong(), supersample=4)
    # A found circle is good to about 0.1 px, which moves alpha by up to 1 %.
    _alpha_within(result, 0.0 if sphere_from == "given" else 0.01)


def test_fit_batch_of_spheres_cut_by_the_frame():
    sphere, light = CUTS["two_sides"]
    images = np.stack([_render(sphere, light, seed=seed) for seed in (1, 2)])
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*sphere), light=fs.Directional(light))
    result = fs.fit_batch(images.astype(np.float32), scene, fs.Phong(),
                          response=fs.PixelResponse(4))
    alpha, stderr = np.asarray(result.material.alpha), np.asarray(result.stderr.alpha)
    assert np.all(np.abs(alpha - ALPHA) <= 3 * stderr), (alpha, stderr)


@pytest.mark.parametrize("sphere_from", ["given", "found"])
def test_pinhole_fit_of_a_sphere_cut_by_the_frame(sphere_from):
    centre = _pinhole_centre()
    image = _pinhole_render(centre).astype(np.float32)
    at = centre if sphere_from == "given" else find_sphere_centre(image, FOV)
    scene = fs.Scene(SIZE, SIZE, fs.SphereAt(at), light=fs.Directional(PINHOLE_LIGHT),
                     camera=fs.Pinhole(FOV))
    result = fs.fit(image, scene, fs.Phong(), supersample=4)
    _alpha_within(result, 0.0 if sphere_from == "given" else 0.02)


# ------------------------------------------------------------------ command line


@pytest.fixture(scope="module")
def masked(tmp_path_factory):
    """A 16-bit linear render cut by the frame, its coverage mask (8-bit grey
    PNG) and a mask of another size."""
    folder = tmp_path_factory.mktemp("masked")
    sphere, light = CUTS["one_side"]
    linear = _render(sphere, light)
    ds.write_png(folder / "ball.png", ds.quantise(linear, 16), srgb=False, gamma=1.0)
    cover = ds.coverage(SIZE, SIZE, sphere, 4)
    mask = np.where(cover >= 0.5, 255, 0).astype(np.uint8)
    ds.write_png(folder / "mask.png", np.repeat(mask[..., None], 3, axis=-1))
    ds.write_png(folder / "small.png", np.zeros((64, SIZE, 3), np.uint8))
    return folder, sphere, light


def _record(capsys, *argv):
    status, out, err = run_cli(capsys, "fit", *argv, "--json", "--supersample", "4")
    assert status in (0, 3) and "Traceback" not in err, err
    return json.loads(out)


@pytest.mark.parametrize("how", ["mask", "mask_and_sphere", "found"])
def test_cli_fits_a_sphere_cut_by_the_frame(capsys, masked, how):
    folder, sphere, light = masked
    light_flag = "--light=" + ",".join(map(str, light))
    extra = {"mask": ["--mask", folder / "mask.png"],
             "mask_and_sphere": ["--mask", folder / "mask.png", "--sphere",
                                 ",".join(map(str, sphere))],
             "found": []}[how]
    record = _record(capsys, folder / "ball.png", light_flag, *extra)
    assert record["identifiable"]
    share = 0.0 if how == "mask_and_sphere" else 0.01
    assert abs(record["alpha"] - ALPHA) <= 3 * record["alpha_stderr"] + share * ALPHA
    np.testing.assert_allclose(record["sphere"], sphere, atol=0.3)


def test_cli_mask_leaves_out_its_edge(capsys, masked):
    # The mask's pixels, less its edge, and no more: a smaller mask fits fewer.
    folder, sphere, light = masked
    light_flag = "--light=" + ",".join(map(str, light))
    given = ["--sphere", ",".join(map(str, sphere))]
    full = _record(capsys, folder / "ball.png", light_flag, *given)
    masked_record = _record(capsys, folder / "ball.png", light_flag, *given,
                            "--mask", folder / "mask.png")
    cover = ds.coverage(SIZE, SIZE, sphere, 4) >= 0.5
    inner = cover.copy()
    inner[1:] &= cover[:-1]
    inner[:-1] &= cover[1:]
    inner[:, 1:] &= cover[:, :-1]
    inner[:, :-1] &= cover[:, 1:]
    assert masked_record["pixels"] <= min(full["pixels"], int(inner.sum()))
    assert masked_record["pixels"] >= 0.95 * full["pixels"]


def test_cli_mask_of_another_size_is_exit_2(capsys, masked):
    folder, _, _ = masked
    status, out, err = run_cli(capsys, "fit", folder / "ball.png", "--mask",
                               folder / "small.png", "--light", "0,0,1")
    assert status == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "--mask" in lines[0] and "128x64" in lines[0], err


def test_cli_unreadable_mask_is_exit_2(capsys, masked):
    folder, _, _ = masked
    status, _, err = run_cli(capsys, "fit", folder / "ball.png", "--mask",
                             folder / "missing.png", "--light", "0,0,1")
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fitshade: --mask"), err


def test_cli_sphere_mostly_outside_is_exit_2(capsys, masked):
    folder, _, _ = masked
    status, _, err = run_cli(capsys, "fit", folder / "ball.png", "--sphere",
                             "160,64,40", "--light", "0,0,1")
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "too little of the sphere lies inside" in lines[0], err
