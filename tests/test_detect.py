"""Tests for fitshade.detect: the sphere's silhouette and the light, from data_synth."""

import numpy as np
import pytest

import data_synth as ds
from fitshade.detect import (
    DetectionError,
    estimate_light,
    estimate_supersample,
    find_sphere,
    find_sphere_centre,
)
from fitshade.images import srgb_decode


def _decoded(case) -> np.ndarray:
    """A case's file codes back to linear, as fitshade.images would read them."""
    top = 2 ** case.truth["bits"] - 1
    values = case.codes / top
    return srgb_decode(values) if case.truth["colorspace"] == "srgb" else values


def _angle(a, b) -> float:
    a = np.asarray(a) / np.linalg.norm(a)
    b = np.asarray(b) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(a @ b, -1, 1))))


# Noiseless files; the unlit half of the rim is as dark as the background in most
# (ambient 0), so only the lit outline tells where the sphere is.
SPHERES = {
    "centred_front": dict(size=96, light=(0, 0, 1), ambient=0.0),
    "off_centre": dict(size=96, sphere=(52.3, 41.7, 30.2), light=(-0.3, 0.4, 1)),
    "non_square": dict(size=(140, 90), sphere=(90.6, 47.2, 36.9), light=(0.4, 0.3, 1)),
    "grey_background": dict(size=(100, 120), sphere=(48.2, 63.9, 38.1),
                            background=0.3, light=(0.5, 0.2, 1)),
    "coloured_background": dict(size=96, background=(0.1, 0.2, 0.4),
                                light=(0.2, -0.3, 1), ambient=0.02),
    "dark_side": dict(size=96, light=(1, 0, 0.3), alpha=60),
    "light_from_the_side": dict(size=96, light=(0, 1, 0), alpha=60),
    "blinn_linear16": dict(size=96, model="blinn", alpha=200, bits=16,
                           colorspace="linear", light=(-0.5, -0.3, 1)),
    "small": dict(size=48, sphere=(20.3, 25.6, 11.2), light=(0.3, 0.3, 1)),
}


@pytest.mark.parametrize("name", sorted(SPHERES))
def test_finds_the_sphere_within_half_a_pixel(name):
    case = ds.make_case(name, **SPHERES[name])
    cx, cy, r = find_sphere(_decoded(case))
    tx, ty, tr = case.truth["sphere"]
    assert abs(cx - tx) < 0.5 and abs(cy - ty) < 0.5 and abs(r - tr) < 0.5


def test_finds_a_noisy_sphere_within_a_pixel():
    case = ds.make_case("noisy", size=96, sphere=(45.2, 50.9, 33.3), noise=0.01,
                        light=(0.3, 0.3, 1))
    found = np.array(find_sphere(_decoded(case)))
    assert np.all(np.abs(found - case.truth["sphere"]) < 1.0)


def test_coverage_gives_the_silhouette():
    sphere = (40.3, 37.8, 25.4)
    coverage = ds.coverage(80, 80, sphere, 4)
    found = find_sphere(np.zeros((80, 80, 3)), coverage=coverage)
    np.testing.assert_allclose(found, sphere, atol=0.2)


def test_ignores_a_speck_of_noise_away_from_the_sphere():
    case = ds.make_case("speck", size=96, light=(0.3, 0.2, 1))
    image = _decoded(case)
    image[5:7, 88:90] = 0.8
    found = np.array(find_sphere(image))
    assert np.all(np.abs(found - case.truth["sphere"]) < 0.5)


@pytest.mark.parametrize(
    "image, words",
    [
        (np.full((40, 40, 3), 0.2), "no sphere"),
        (np.zeros((40, 40, 3)), "no sphere"),
        (np.random.default_rng(0).random((40, 40, 3)), "no sphere"),
        (np.zeros((4, 4, 3)), "too small"),
    ],
    ids=["uniform", "black", "noise", "tiny"],
)
def test_no_sphere_is_an_error(image, words):
    with pytest.raises(DetectionError, match=words):
        find_sphere(image)


def test_a_highlight_on_a_black_sphere_is_not_an_outline():
    case = ds.make_case("spec_only", size=96, diffuse=0.0, light=(0.3, 0.2, 1))
    with pytest.raises(DetectionError, match="cannot tell the sphere's outline"):
        find_sphere(_decoded(case))


def test_a_sphere_partly_outside_is_found_from_its_arc_inside():
    case = ds.make_case("cut", size=96, sphere=(80, 48, 30), light=(0, 0, 1),
                        ambient=0.05)
    found = np.array(find_sphere(_decoded(case)))
    assert np.all(np.abs(found - case.truth["sphere"]) < 0.5)


def test_a_sphere_mostly_outside_is_an_error():
    case = ds.make_case("cut", size=96, sphere=(118, 48, 30), light=(0, 0, 1),
                        ambient=0.05)
    with pytest.raises(DetectionError, match="too little of the sphere lies inside"):
        find_sphere(_decoded(case))


def test_messages_are_one_line():
    for image in (np.zeros((40, 40, 3)), np.zeros((4, 4, 3))):
        with pytest.raises(DetectionError) as info:
            find_sphere(image)
        assert "\n" not in str(info.value)


# The estimate is only the fit's start (test_cli checks the refined light to 1°);
# with a compact highlight it is already close.
LIGHTS = [(0, 0, 1), (-0.3, 0.4, 1), (0.8, 0.1, 1), (0.0, -0.9, 0.6)]


@pytest.mark.parametrize("light", LIGHTS)
@pytest.mark.parametrize("model", ["phong", "blinn"])
def test_light_from_a_highlight(light, model):
    case = ds.make_case("light", size=96, model=model, alpha=60, light=light)
    estimate = estimate_light(_decoded(case), case.truth["sphere"])
    assert _angle(estimate, light) < 2.0


def test_light_from_a_clipped_highlight():
    light = (0.4, 0.4, 1)
    case = ds.make_case("bright", size=96, alpha=40, specular=1.5, light=light)
    clipped = np.any(case.codes == 255, axis=-1)
    assert clipped.sum() > 10
    estimate = estimate_light(_decoded(case), case.truth["sphere"], clipped=clipped)
    assert _angle(estimate, light) < 2.0


def test_light_from_diffuse_shading_alone():
    light = (0.5, 0.3, 1)
    case = ds.make_case("matte", size=96, specular=0.0, ambient=0.02, light=light)
    estimate = estimate_light(_decoded(case), case.truth["sphere"])
    assert _angle(estimate, light) < 3.0


def test_no_shading_is_an_error():
    # A flat disc: the same colour everywhere on the sphere.
    image = np.zeros((64, 64, 3))
    image[ds.interior_mask(64, 64, (32, 32, 25), margin=0)] = 0.4
    with pytest.raises(DetectionError, match="light"):
        estimate_light(image, (32, 32, 25))


# --- the pixel sampling --------------------------------------------------------------

# Each render is K×K point samples (or the box filter) of a Phong or Blinn sphere;
# from it come four images: noiseless 16-bit and noisy (σ 0.01) 8-bit sRGB files,
# each on a black and on a grey background.
SAMPLINGS = [1, 2, 3, 4, "box"]
RADII = [20.4, 47.8, 83.1, 119.6]
BACKGROUNDS = [0.0, 0.3]


def _sampled(supersample, radius):
    """The linear render on black, its coverage, and its sphere."""
    index = SAMPLINGS.index(supersample) + RADII.index(radius)
    size = int(2 * radius + 14)
    sphere = (size / 2 + 0.31 * index % 1, size / 2 - 0.17 * index % 1, radius)
    scene = dict(sphere=sphere, model=("phong", "blinn")[index % 2], alpha=30.0,
                 specular=0.5, diffuse=(0.5, 0.3, 0.2), light=(0.3, 0.4, 1.0),
                 supersample=supersample)
    render = ds.render_sphere(size, size, **scene)
    cover = ds.coverage(size, size, sphere, supersample)
    return render, cover, sphere


def _file(render, cover, background, noisy, seed):
    """An image on `background`, through noise, sRGB and quantisation, decoded."""
    image = render + (1 - cover[..., None]) * background
    if noisy:
        image = ds.add_noise(image, 0.01, seed)
    bits = 8 if noisy else 16
    codes = ds.quantise(ds.srgb_encode(image), bits)
    return ds.srgb_decode(codes / (2**bits - 1))


@pytest.fixture(scope="module")
def sampling_grid():
    """`(name, truth K, answer (K, known))` for every case of the grid."""
    results = []
    for supersample in SAMPLINGS:
        for radius in RADII:
            render, cover, sphere = _sampled(supersample, radius)
            for background in BACKGROUNDS:
                for noisy in (False, True):
                    seed = len(results)
                    image = _file(render, cover, background, noisy, seed)
                    # Noisy cases get a sphere ~0.2 px off, as find_sphere gives it.
                    offset = np.array([0.2, -0.15, 0.1]) if noisy else np.zeros(3)
                    answer = estimate_supersample(image, np.array(sphere) + offset)
                    want = 4 if supersample == "box" else supersample
                    name = f"K={supersample} r={radius} bg={background} noisy={noisy}"
                    results.append((name, want, answer))
    return results


def test_supersample_is_found_across_the_grid(sampling_grid):
    right = [name for name, want, answer in sampling_grid if answer == (want, True)]
    assert len(right) >= 0.95 * len(sampling_grid)
    # On noisy small spheres 3×3 and 4×4 differ in few pixels; a confident answer
    # may confuse neighbours there, never a hard outline with an anti-aliased one.
    for name, want, (found, known) in sampling_grid:
        if known:
            assert abs(found - want) <= 1, name
        else:
            assert found in (1, 2, 3, 4), name


@pytest.mark.parametrize("supersample", SAMPLINGS)
def test_supersample_from_the_alpha_channel(supersample):
    render, cover, sphere = _sampled(supersample, RADII[0])
    # The colours say nothing here (uniform), the alpha channel all.
    flat = np.full_like(render, 0.5)
    want = 4 if supersample == "box" else supersample
    assert estimate_supersample(flat, sphere, coverage=cover) == (want, True)


def test_supersample_of_a_dark_limb_on_black_is_not_known():
    # Lit from the viewer, the rim fades to black: nothing marks the outline.
    size, sphere = 96, (48.2, 47.7, 38.0)
    image = ds.render_sphere(size, size, sphere=sphere, alpha=30.0, specular=0.3,
                             diffuse=0.05, light=(0, 0, 1), supersample=4)
    image = _file(image, np.zeros((size, size)), 0.0, True, seed=1)
    assert estimate_supersample(image, sphere) == (2, False)


def test_supersample_of_a_sphere_that_fills_the_image_is_not_known():
    size, sphere = 64, (32.0, 32.0, 50.0)  # even the corners are on the sphere
    image = ds.render_sphere(size, size, sphere=sphere, alpha=30.0, specular=0.3,
                             diffuse=0.5, light=(0.3, 0.2, 1), supersample=1)
    assert estimate_supersample(image, sphere) == (2, False)


def test_supersample_of_a_tiny_sphere_is_not_known():
    sphere = (12.1, 11.7, 5.0)
    image = ds.render_sphere(24, 24, sphere=sphere, alpha=10.0, specular=0.3,
                             diffuse=0.5, light=(0.3, 0.3, 1), background=0.2,
                             supersample=3)
    assert estimate_supersample(image, sphere) == (2, False)


@pytest.mark.parametrize("sphere", [(10, 10), (10, 10, -3), (10, np.nan, 5), "abc"])
def test_supersample_rejects_a_bad_sphere(sphere):
    with pytest.raises(DetectionError, match="sphere"):
        estimate_supersample(np.zeros((32, 32, 3)), sphere)


# --- the pinhole camera ---------------------------------------------------------------

PINHOLE_SIZE = (160, 120)
PINHOLE_RADIUS_PX = 30.0  # about the outline's radius, whatever the field of view


def _pinhole_centre(fov, offset):
    """A sphere whose outline is about `PINHOLE_RADIUS_PX` across, its direction
    `offset` (fractions of the half-width and half-height) off the axis."""
    width, height = PINHOLE_SIZE
    tan_half = np.tan(np.radians(fov) / 2)
    f = (width / 2) / tan_half
    distance = 1 / np.sin(np.arctan(PINHOLE_RADIUS_PX / f))
    direction = np.array([offset[0] * tan_half, offset[1] * tan_half * height / width,
                          -1.0])
    return tuple(distance * direction / np.linalg.norm(direction))


def _pinhole(fov, centre, supersample=1, background=0.0, **shading):
    scene = dict(light=(-0.3, 0.4, 1), alpha=30.0, specular=0.5,
                 diffuse=(0.5, 0.3, 0.2)) | shading
    return ds.render_sphere(*PINHOLE_SIZE, camera="pinhole", fov=fov,
                            sphere_centre=centre, background=background,
                            supersample=supersample, **scene)


# Off the axis by up to a third of the view: the outline is then an ellipse.
OFFSETS = [(0.0, 0.0), (0.33, 0.2), (-0.3, -0.33)]
CENTRE_CASES = [
    *((fov, offset, 1, background) for fov in (30, 45, 60) for offset in OFFSETS
      for background in (0.0, 0.3)),
    *((fov, OFFSETS[1], "box", background) for fov in (30, 60)
      for background in (0.0, 0.3)),
]


@pytest.mark.parametrize("fov, offset, supersample, background", CENTRE_CASES)
def test_finds_the_pinhole_sphere_centre(fov, offset, supersample, background):
    centre = _pinhole_centre(fov, offset)
    image = _pinhole(fov, centre, supersample, background)
    found = find_sphere_centre(image, fov)
    # The distance (about 5 to 10 radii here) hangs on the outline's angular size.
    assert np.linalg.norm(np.subtract(found, centre)) < 0.02


def test_pinhole_sphere_from_the_alpha_channel():
    fov, centre = 45.0, _pinhole_centre(45.0, OFFSETS[2])
    cover = ds.coverage(*PINHOLE_SIZE, supersample=4, camera="pinhole", fov=fov,
                        sphere_centre=centre)
    flat = np.full(PINHOLE_SIZE[::-1] + (3,), 0.5)
    found = find_sphere_centre(flat, fov, coverage=cover)
    assert np.linalg.norm(np.subtract(found, centre)) < 0.02


def test_a_pinhole_sphere_partly_outside_is_found_from_its_arc_inside():
    fov = 45.0
    centre = _pinhole_centre(fov, (0.95, 0.0))
    found = find_sphere_centre(_pinhole(fov, centre), fov)
    assert np.linalg.norm(np.subtract(found, centre)) < 0.05


@pytest.mark.parametrize("fov", [0.0, 180.0, float("nan")])
def test_pinhole_detection_rejects_a_bad_fov(fov):
    with pytest.raises(DetectionError, match="fov"):
        find_sphere_centre(np.zeros((40, 40, 3)), fov)


def test_no_pinhole_sphere_is_an_error():
    with pytest.raises(DetectionError, match="no sphere"):
        find_sphere_centre(np.full((40, 40, 3), 0.2), 45.0)


@pytest.mark.parametrize("light", LIGHTS)
@pytest.mark.parametrize("model", ["phong", "blinn"])
def test_light_from_a_pinhole_highlight(light, model):
    fov, centre = 45.0, _pinhole_centre(45.0, OFFSETS[1])
    image = _pinhole(fov, centre, light=light, alpha=60.0, model=model)
    # The highlight's view is the direction back to the camera, not (0, 0, 1).
    estimate = estimate_light(image, find_sphere_centre(image, fov), fov=fov)
    assert _angle(estimate, light) < 1.0


def test_light_from_pinhole_diffuse_shading_alone():
    fov, centre, light = 45.0, _pinhole_centre(45.0, OFFSETS[2]), (0.5, 0.3, 1)
    image = _pinhole(fov, centre, light=light, specular=0.0, ambient=0.02)
    assert _angle(estimate_light(image, centre, fov=fov), light) < 1.0


@pytest.mark.parametrize("supersample", SAMPLINGS)
@pytest.mark.parametrize("background", BACKGROUNDS)
def test_supersample_of_a_pinhole_render(supersample, background):
    fov = 45.0
    centre = _pinhole_centre(fov, OFFSETS[1])
    image = _pinhole(fov, centre, supersample, background)
    want = 4 if supersample == "box" else supersample
    found = find_sphere_centre(image, fov)
    assert estimate_supersample(image, found, fov=fov) == (want, True)


@pytest.mark.parametrize("centre", [(0, 0, 5), (0, 0, -0.5), (0, np.nan, -5), (1, 2)])
def test_supersample_rejects_a_bad_pinhole_sphere(centre):
    with pytest.raises(DetectionError, match="sphere centre"):
        estimate_supersample(np.zeros((32, 32, 3)), centre, fov=45.0)
