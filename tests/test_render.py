"""The JAX renderer against data_synth's independent float64 NumPy reference."""

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import MATERIAL, MODEL_NAMES, RENDER_CASES, reference_kwargs, scene_from

import data_synth
import fitshade as fs
from fitshade.models import model_named


def _coverage(case):
    """data_synth's share of each pixel's 4×4 samples that hit the sphere."""
    return data_synth.coverage(*case["size"], case["sphere"], supersample=4,
                               camera="perspective" if "camera_distance" in case
                               else "orthographic",
                               camera_distance=case.get("camera_distance", 5.0))


def _interior(case, margin=1.5):
    """Pixels whose footprint is well inside the silhouette (any camera)."""
    inside = _coverage(case) == 1
    # Shrink by `margin` pixels so edge pixels never count.
    for _ in range(int(np.ceil(margin))):
        inside[1:, :] &= inside[:-1, :]
        inside[:-1, :] &= inside[1:, :]
        inside[:, 1:] &= inside[:, :-1]
        inside[:, :-1] &= inside[:, 1:]
    return inside


@pytest.mark.parametrize("model", MODEL_NAMES)
@pytest.mark.parametrize("case", RENDER_CASES, ids=lambda c: str(c["size"]))
def test_render_matches_reference(model, case):
    scene = scene_from(case)
    material = fs.Material(case["alpha"], **MATERIAL)
    ours = np.asarray(fs.render(scene, material, model_named(model)))
    reference = data_synth.render_sphere(**reference_kwargs(case, model))
    interior = _interior(case)
    assert ours.dtype == np.float32
    assert interior.sum() > 200
    error = np.abs(ours - reference)[interior]
    assert error.max() <= 2e-6
    # Outside the sphere: the background, exactly.
    assert np.all(ours[_coverage(case) == 0] == 0)


@pytest.mark.parametrize("model", MODEL_NAMES)
def test_supersampled_edges_match_reference(model):
    case = RENDER_CASES[1]
    scene = scene_from(case)
    material = fs.Material(case["alpha"], **MATERIAL)
    ours = np.asarray(fs.render(scene, material, model_named(model), supersample=3))
    reference = data_synth.render_sphere(**reference_kwargs(case, model),
                                         supersample=3)
    # Every pixel, edges included: both average the same 3×3 sub-samples.
    assert np.abs(ours - reference).max() <= 2e-6
    edge = (ours.sum(-1) > 0) & (ours.sum(-1) < reference.max())
    assert edge.any()


def test_halfway_is_one_vector_for_directional_light_and_orthographic_camera():
    directional = scene_from(RENDER_CASES[1]).pixel_surface()
    assert directional.light.shape == (3,)
    assert directional.view.shape == (3,)
    assert directional.halfway().shape == (3,)


@pytest.mark.parametrize("case", [RENDER_CASES[4], RENDER_CASES[5]],
                         ids=["point light", "perspective"])
def test_halfway_is_per_pixel_for_point_light_or_perspective(case):
    surface = scene_from(case).pixel_surface()
    width, height = case["size"]
    halfway = surface.halfway()
    assert halfway.shape == (height, width, 3)
    inside = np.asarray(surface.inside)
    assert np.ptp(np.asarray(halfway)[inside], axis=0).max() > 0.01


def test_light_colour_scales_diffuse_and_specular_not_ambient():
    case = RENDER_CASES[0]
    material = fs.Material(case["alpha"], **MATERIAL)
    white = fs.render(scene_from(case), material, fs.Phong())
    tinted_scene = fs.Scene(*case["size"], fs.Sphere(*case["sphere"]),
                            light=fs.Directional(case["light"]),
                            light_colour=(2.0, 1.0, 0.5))
    tinted = fs.render(tinted_scene, material, fs.Phong())
    ambient = jnp.asarray(MATERIAL["ambient"])
    centre = case["size"][1] // 2, case["size"][0] // 2
    expected = ambient + (white[centre] - ambient) * jnp.asarray([2.0, 1.0, 0.5])
    assert np.allclose(tinted[centre], expected, rtol=1e-6)


def test_background_fills_outside():
    scene = fs.Scene(16, 12, fs.Sphere(8, 6, 4), background=(0.1, 0.2, 0.3))
    image = np.asarray(fs.render(scene, fs.Material(5.0), fs.Blinn()))
    assert np.allclose(image[0, 0], (0.1, 0.2, 0.3))
    assert image.shape == (12, 16, 3)


def test_scene_rejects_empty_image():
    with pytest.raises(ValueError, match="at least 1x1"):
        fs.Scene(0, 10, fs.Sphere(1, 1, 1))
