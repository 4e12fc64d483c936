"""Fitting against data_synth images: accuracy, honesty, batches and devices."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import optimistix as optx
import pytest
from helpers import CompileCounter, same_fit

import data_synth
import fitshade as fs
from fitshade import fitting
from fitshade.bench.accuracy_cases import (
    DIFFUSE,
    LIGHT,
    NOISELESS_ALPHAS,
    SIZE,
    SPECULAR,
    SPHERE,
    eight_bit_srgb,
    fit_noiseless,
    fit_noisy,
    noisy_cases,
    reference,
    scene,
)


@pytest.mark.parametrize("model", ["phong", "blinn"])
@pytest.mark.parametrize("alpha", NOISELESS_ALPHAS)
def test_noiseless_16_bit_recovers_alpha_and_specular(model, alpha):
    result = fit_noiseless(model, alpha)
    assert abs(float(result.material.alpha) / alpha - 1) <= 1e-3
    assert np.abs(np.asarray(result.material.specular) - SPECULAR).max() <= 5e-3
    assert np.abs(np.asarray(result.material.diffuse) - DIFFUSE).max() <= 5e-3
    if alpha < 1000:
        assert bool(result.identifiable)
    else:
        # Under a pixel across, fitted at pixel centres as an assumption, the
        # highlight is not resolved: the image's bound on alpha holds the truth.
        assert bool(result.identifiable) or (
            float(result.alpha_lower_bound) <= 1.001 * alpha)
    # Up to 100 the highlight spans enough pixels at this size that alpha does not
    # hang on the pixel sampling, so the fit claims convergence.
    if alpha <= 100:
        assert bool(result.converged)


@pytest.fixture(scope="module")
def noisy_fits():
    return [(case, fit_noisy(case)) for case in noisy_cases()]


def test_noisy_8_bit_srgb_accuracy(noisy_fits):
    errors = [abs(float(r.material.alpha) / c["alpha"] - 1) for c, r in noisy_fits]
    assert len(errors) >= 20
    assert np.median(errors) <= 0.01
    assert max(errors) <= 0.05


def test_converged_fits_recovered_alpha(noisy_fits):
    # Never a false success: a fit that says it converged is within 5 %.
    for case, result in noisy_fits:
        error = abs(float(result.material.alpha) / case["alpha"] - 1)
        assert not (bool(result.converged) and error > 0.05), case


# ------------------------------------------------------------- identifiability


def test_clipped_pixels_are_left_out_by_default():
    linear = reference("phong", 30.0, specular=(2.0, 1.8, 1.6))
    image = np.minimum(linear, 1.0).astype(np.float32)
    assert (image == 1).any(-1).sum() > 20
    result = fs.fit(image, scene(), fs.Phong())
    assert abs(float(result.material.alpha) / 30.0 - 1) < 1e-3


def test_under_resolved_highlight_is_not_converged():
    # A Phong highlight about a pixel wide, fitted at pixel centres as an
    # assumption: alpha is not claimed, and the image still bounds it.
    alpha = 3000.0
    image = reference("phong", alpha).astype(np.float32)
    result = fs.fit(image, scene(), fs.Phong())
    assert not bool(result.identifiable) and not bool(result.converged)
    bound = float(result.alpha_lower_bound)
    assert 0 < bound <= 1.02 * alpha


def test_no_highlight_is_not_identifiable():
    image = reference("phong", 40.0, specular=(0.0, 0.0, 0.0)).astype(np.float32)
    result = fs.fit(image, scene(), fs.Phong())
    # The solver itself reports success here; the fit must not.
    assert result.result == optx.RESULTS.successful
    assert not bool(result.identifiable)
    assert not bool(result.converged)


def test_highlight_outside_the_frame_is_not_identifiable():
    # The sphere's centre sits left of the image; the highlight, lit from the left,
    # falls outside the frame.
    sphere, light = (-20.0, 64.0, 57.0), (-0.6, 0.0, 1.0)
    image = reference("blinn", 200.0, light=light, sphere=sphere).astype(np.float32)
    result = fs.fit(image, scene(light, sphere), fs.Blinn())
    assert not bool(result.identifiable)
    assert not bool(result.converged)


def test_highlight_on_the_excluded_rim_is_not_identifiable():
    # Light 176° from the viewer: what highlight there is lies on the silhouette.
    theta = np.radians(176.0)
    light = (np.sin(theta), 0.0, np.cos(theta))
    image = reference("phong", 300.0, light=light).astype(np.float32)
    result = fs.fit(image, scene(light), fs.Phong())
    assert not bool(result.identifiable)


def test_masked_highlight_is_not_identifiable():
    image = reference("phong", 500.0).astype(np.float32)
    spec = reference("phong", 500.0) - reference("phong", 500.0, specular=(0, 0, 0))
    hidden = spec.max(-1) > 1e-4
    result = fs.fit(image, scene(), fs.Phong(), exclude=hidden)
    assert not bool(result.identifiable)
    assert fs.reason_name(result.reason) == "not_identifiable"
    assert "does not determine alpha" in fs.Reason[result.reason]


def test_well_posed_fits_are_identifiable(noisy_fits):
    assert all(bool(r.identifiable) for _, r in noisy_fits)


def test_a_broad_highlight_under_one_pixels_noise_is_identifiable():
    # A broad highlight whose peak is 1.5 σ of the noise: no pixel shows it, but
    # its thousands of pixels do; the same noise with no highlight does not.
    noise = np.random.default_rng(2).normal(0.0, 0.02, (SIZE, SIZE, 3))
    results = {ks: fs.fit((reference("phong", 8.0, specular=(ks, ks, ks)) + noise
                           ).astype(np.float32), scene(), fs.Phong(), supersample=1)
               for ks in (0.03, 0.0)}
    assert not bool(results[0.0].identifiable)
    faint = results[0.03]
    assert bool(faint.identifiable)
    alpha, stderr = float(faint.material.alpha), float(faint.stderr.alpha)
    assert abs(alpha - 8.0) < 3 * stderr < 0.5 * alpha


# --------------------------------------------------------------- cross-model


def test_blinn_fits_a_phong_image_through_fit():
    image = reference("phong", 50.0).astype(np.float32)
    result = fs.fit(image, scene(), fs.Blinn())
    theta = np.arccos(np.dot(LIGHT, (0, 0, 1)) / np.linalg.norm(LIGHT))
    ratio = float(result.material.alpha) / 50.0
    assert bool(result.converged)
    assert abs(ratio / (4 * np.cos(theta / 2)) - 1) < 0.05


@pytest.mark.parametrize("alpha", [10.0, 30.0, 100.0, 200.0])
def test_light_behind_viewer_ratio(alpha):
    # Known range for alpha_Phong in [10, 200] with L = V.
    match = fs.equivalent_alpha(alpha)
    assert 3.9 <= float(match.alpha) / alpha <= 4.3


@pytest.mark.parametrize("angle", [0.0, 20.0, 40.0, 60.0])
def test_ratio_tracks_half_angle_law(angle):
    # For alpha_Phong from 30 to 200, within 5 % of 4·cos(θ/2), falling with θ.
    from fitshade.equivalence import half_angle_ratio, matching_scene

    ratios = []
    for alpha in (30.0, 200.0):
        match = fs.equivalent_alpha(alpha, matching_scene(angle, size=128))
        ratio = float(match.alpha) / alpha
        assert abs(ratio / float(half_angle_ratio(angle)) - 1) < 0.05
        ratios.append(ratio)
    assert ratios[1] <= ratios[0] + 1e-3  # approaches the law from above


def test_ratio_falls_with_angle():
    from fitshade.equivalence import matching_scene

    ratios = [float(fs.equivalent_alpha(50.0, matching_scene(a, size=128)).alpha)
              for a in (0.0, 30.0, 60.0)]
    assert ratios[0] > ratios[1] > ratios[2]


# ------------------------------------------------------------- parameter sets


def test_joint_and_separable_agree():
    image = reference("blinn", 80.0).astype(np.float32)
    separable = fs.fit(image, scene(), fs.Blinn())
    joint = fs.fit(image, scene(), fs.Blinn(), separable=False)
    assert abs(float(joint.material.alpha) / float(separable.material.alpha) - 1) \
        < 1e-3
    assert np.allclose(joint.material.specular, separable.material.specular,
                       atol=2e-3)


def test_grey_specular_and_fixed_diffuse():
    image = reference("phong", 25.0, specular=(0.5, 0.5, 0.5)).astype(np.float32)
    free = fs.Free(specular="grey", diffuse="fixed")
    init = fs.Material(10.0, diffuse=DIFFUSE)
    result = fs.fit(image, scene(), fs.Phong(), free=free, init=init)
    specular = np.asarray(result.material.specular)
    assert specular[0] == specular[1] == specular[2]
    assert abs(specular[0] - 0.5) < 2e-3
    assert np.allclose(result.material.diffuse, DIFFUSE)
    assert np.all(np.isnan(result.stderr.diffuse))
    assert abs(float(result.material.alpha) / 25.0 - 1) < 1e-3


def test_free_light_direction_is_recovered():
    image = reference("phong", 60.0).astype(np.float32)
    start = scene((0.38, 0.33, 1.0))
    result = fs.fit(image, start, fs.Phong(), free=fs.Free(light=True))
    truth = np.asarray(LIGHT) / np.linalg.norm(LIGHT)
    angle = np.degrees(np.arccos(np.clip(np.dot(result.light, truth), -1, 1)))
    assert angle < 0.05
    assert abs(float(result.material.alpha) / 60.0 - 1) < 1e-3


def test_ambient_zero_stays_non_negative():
    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model="phong", alpha=20.0, specular=SPECULAR,
        diffuse=DIFFUSE, ambient=0.0, light=LIGHT)
    image, clipped = eight_bit_srgb(linear, 0.01, seed=3)
    result = fs.fit(image, scene(), fs.Phong(), exclude=clipped)
    assert np.all(np.asarray(result.material.ambient) >= 0)
    # A colour held at its bound does not stop the fit counting as converged.
    assert bool(result.converged)


def test_standard_errors_describe_the_scatter():
    # Over noise realisations, alpha scatters about as its standard error says.
    linear = reference("blinn", 60.0)
    alphas, errors = [], []
    for seed in range(8):
        noisy = data_synth.add_noise(linear, 0.02, seed).astype(np.float32)
        result = fs.fit(noisy, scene(), fs.Blinn())
        alphas.append(float(result.material.alpha))
        errors.append(float(result.stderr.alpha))
    ratio = np.std(alphas, ddof=1) / np.mean(errors)
    assert 0.4 < ratio < 2.0


# ------------------------------------------------------ compilation and batches


def test_repeated_fits_reuse_compiled_code():
    images = [reference("phong", a).astype(np.float32) for a in (20.0, 40.0)]
    fs.fit(images[0], scene(), fs.Phong(), supersample=1)
    other_light = scene((0.1, -0.2, 1.0))
    with CompileCounter() as compiled:
        fs.fit(images[1], scene(), fs.Phong(), supersample=1)
        fs.fit(images[1], other_light, fs.Phong(), supersample=1)
    assert compiled.count == 0
    # The counter sees compilations: a new solver's fit compiles.
    with CompileCounter() as compiled:
        fs.fit(images[1], scene(), fs.Phong(), supersample=1,
               solver=fs.default_solver(), max_steps=100)
    assert compiled.count > 0


def test_phong_blinn_and_a_start_share_one_program():
    # The model's structure keys the program, not the model: after a Phong fit, a
    # fit started from a material, and (with every row of the sphere laid out, as
    # `select` does: the two lobes light different pixels) a Blinn fit, compile no
    # fit program, and each finds its own image's exponent.
    phong = reference("phong", 40.0).astype(np.float32)
    blinn = reference("blinn", 90.0).astype(np.float32)
    first = fs.fit(phong, scene(), fs.Phong(), supersample=1)
    sphere = fs.fit(phong, scene(), fs.Phong(), supersample=1, layout="sphere")
    with CompileCounter() as compiled:
        again = fs.fit(phong, scene(), fs.Phong(), supersample=1,
                       init=first.material)
        b = fs.fit(blinn, scene(), fs.Blinn(), supersample=1, layout="sphere")
    assert compiled.fits == 0
    for result, alpha in ((first, 40.0), (sphere, 40.0), (again, 40.0), (b, 90.0)):
        assert float(result.material.alpha) == pytest.approx(alpha, rel=1e-3)
        assert bool(result.converged)


def _batch_images():
    return np.stack([reference(m, a).astype(np.float32)
                     for m, a in [("phong", 7.0), ("phong", 70.0), ("phong", 700.0),
                                  ("phong", 2.0), ("phong", 30.0)]])


def test_batch_matches_single_fits():
    images = _batch_images()
    batch = fs.fit_batch(images, scene(), fs.Phong())
    assert batch.material.alpha.shape == (5,)
    for i, image in enumerate(images):
        single = fs.fit(image, scene(), fs.Phong())
        assert same_fit(batch.material.alpha[i], single.material.alpha,
                        single.stderr.alpha)
        assert bool(batch.converged[i]) == bool(single.converged)
        # The reason is the verdict's: converged exactly where it says so.
        assert fs.reason_name(batch.reason)[i] == fs.reason_name(single.reason)
        assert (fs.reason_name(single.reason) == "converged") == bool(
            single.converged)


def test_batch_of_several_groups_comes_back_in_order():
    # One group and a bit: two groups (the last image repeated as padding).
    small, sphere = 40, (20.0, 20.0, 17.0)
    count = fitting.GROUP_SIZE + 5
    alphas = np.geomspace(2.0, 40.0, count)
    images = np.stack([reference("phong", a, sphere=sphere, size=small)
                       for a in alphas]).astype(np.float32)
    batch = fs.fit_batch(images, scene(sphere=sphere, size=small), fs.Phong())
    assert batch.material.alpha.shape == (count,)
    assert np.allclose(batch.material.alpha, alphas, rtol=1e-3)
    half = -(-count // 2)
    for i in (0, half - 1, half, count - 1):
        single = fs.fit(images[i], scene(sphere=sphere, size=small), fs.Phong())
        assert same_fit(batch.material.alpha[i], single.material.alpha,
                        single.stderr.alpha)


def test_batch_on_four_devices_matches_one(tmp_path):
    images = _batch_images()
    np.save(tmp_path / "images.npy", images)
    one = fs.fit_batch(images, scene(), fs.Phong())
    script = textwrap.dedent(f"""
        import json, jax, numpy as np, fitshade as fs
        assert len(jax.local_devices()) == 4
        images = np.load({str(tmp_path / "images.npy")!r})
        scene = fs.Scene({SIZE}, {SIZE}, fs.Sphere(*{SPHERE}),
                         light=fs.Directional({LIGHT}))
        result = fs.fit_batch(images, scene, fs.Phong())
        print(json.dumps([float(a) for a in result.material.alpha]))
    """)
    # Four host devices, with the suite's other XLA flags (`conftest.py`).
    flags = [os.environ.get("XLA_FLAGS", ""),
             "--xla_force_host_platform_device_count=4"]
    env = dict(os.environ, XLA_FLAGS=" ".join(flags).strip(), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], env=env, check=True,
                         capture_output=True, text=True).stdout
    four = json.loads(out.strip().splitlines()[-1])
    assert same_fit(four, one.material.alpha, one.stderr.alpha)
