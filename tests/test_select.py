"""Choosing the model and the free colours: tests on data_synth's reference renders.

Every image is 96×96 with one sphere, rendered anti-aliased (2×2 samples; 4×4 for
the free light) by data_synth's float64 renderer, given Gaussian noise in linear
units, sRGB-encoded, quantised to 8 bits and decoded, with the clipped pixels (code
255) excluded: what a PNG of a render would give `fitshade fit`. All cases share the
image shape, so the few compilations are shared too; the seeds are fixed.
"""

import json
import math

import numpy as np
import pytest
from helpers import CompileCounter

import data_synth as ds
import fitshade as fs
from fitshade.images import srgb_decode
from fitshade.selection import freedoms, select, to_json

SIZE = 96
SPHERE = (48.0, 48.0, 0.45 * SIZE)
K = 2  # the render's supersampling, and the fit's


def _light(angle, azimuth):
    """Unit direction `angle` degrees from the viewer, turned by `azimuth` radians."""
    theta = math.radians(angle)
    return (math.sin(theta) * math.cos(azimuth), math.sin(theta) * math.sin(azimuth),
            math.cos(theta))


def _scene(light, sphere=SPHERE):
    return fs.Scene(SIZE, SIZE, fs.Sphere(*sphere), light=fs.Directional(light))


def _image(case, sigma, seed, sphere=SPHERE, supersample=K):
    """`(linear image, clipped mask)`: render, noise, sRGB, 8 bits, decoded."""
    linear = ds.render_sphere(
        SIZE, SIZE, sphere=sphere, model=case["model"], alpha=case["alpha"],
        specular=case["specular"], diffuse=case["diffuse"], ambient=case["ambient"],
        light=case["light"], supersample=supersample,
    )
    codes = ds.quantise(ds.srgb_encode(ds.add_noise(linear, sigma, seed)), 8)
    return srgb_decode(codes / 255.0).astype(np.float32), np.any(codes == 255, -1)


def _cases(count, seed, alpha_range, max_angle=60.0):
    """Alternating Phong/Blinn, grey/RGB specular; alpha log-uniform, the light's
    angle from the viewer uniform in [0, max_angle]. An RGB specular has one channel
    0.1 above or below the other two."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(count):
        grey = (i // 2) % 2 == 0
        ks = rng.uniform(0.3, 0.6)
        specular = np.full(3, ks)
        if not grey:
            specular[rng.integers(3)] += rng.choice([-0.1, 0.1])
        diffuse = rng.uniform(0.1, 0.35, 3)
        alpha = float(np.exp(rng.uniform(*np.log(alpha_range))))
        angle = float(rng.uniform(0, max_angle))
        cases.append(dict(
            model=("phong", "blinn")[i % 2], alpha=alpha, angle=angle,
            light=_light(angle, rng.uniform(0, 2 * np.pi)),
            specular=tuple(specular), diffuse=tuple(diffuse),
            ambient=tuple(0.1 * diffuse), grey=grey,
        ))
    return cases


def _select_all(cases, sigma, seed, **options):
    out = []
    for i, case in enumerate(cases):
        image, exclude = _image(case, sigma, seed + i)
        selection = select(image, _scene(case["light"]), exclude=exclude,
                           supersample=K, **options)
        out.append((case, selection))
    return out


@pytest.fixture(scope="module")
def sweep():
    """80 cases at σ = 0.01, alpha in [5, 200], light up to 60° from the viewer."""
    return _select_all(_cases(80, seed=20240, alpha_range=(5, 200)), 0.01, 1000)


def test_generating_model_chosen(sweep):
    right = [s.best.name == case["model"] for case, s in sweep]
    assert np.mean(right) >= 0.95, f"{sum(right)}/{len(right)} right"
    # No confident wrong answer; and where the light is 30° or more off the viewer
    # the two lobes' shapes differ enough that the image decides.
    assert not any(s.distinguishable and not ok for (_, s), ok in zip(sweep, right))
    oblique = [s.distinguishable for case, s in sweep if case["angle"] >= 30]
    assert len(oblique) >= 20 and np.mean(oblique) >= 0.95


def test_specular_freedom_chosen(sweep):
    right = [s.best.free.specular == ("grey" if case["grey"] else "rgb")
             for case, s in sweep]
    assert np.mean(right) >= 0.95, f"{sum(right)}/{len(right)} right"
    # Every case has an ambient term (0.1 kd), and the image shows it.
    assert all(s.best.free.ambient == "rgb" for _, s in sweep)


def test_low_alpha_is_told_apart():
    # At alpha 1-2 the lobes differ in shape, not only in width (Phong's R·V cuts
    # off 45° from the highlight, Blinn's N·H lobe spans the lit half), so at
    # σ = 0.01 the image decides, and decides right.
    results = _select_all(_cases(12, seed=7, alpha_range=(1, 2)), 0.01, 3000)
    for case, s in results:
        assert s.distinguishable and s.best.name == case["model"], s.reason


def test_indistinguishable_is_said():
    # With the light at the viewer Phong(alpha) and Blinn(4 alpha) agree to O(1/alpha)
    # of the highlight: at high alpha and heavy noise no image can tell them apart.
    cases = [dict(model=model, alpha=alpha, light=(0.0, 0.0, 1.0), specular=0.5,
                  diffuse=(0.3, 0.2, 0.25), ambient=0.02)
             for model in ("phong", "blinn") for alpha in (100.0, 200.0)]
    for sigma in (0.05, 0.1):
        for case, s in _select_all(cases, sigma, 4000):
            assert not s.distinguishable, (case, sigma, s.reason)
            assert "cannot" in s.reason
    # Heavy noise over the whole range: wrong answers are never confident.
    for sigma, seed in ((0.05, 11), (0.1, 12)):
        results = _select_all(_cases(12, seed, alpha_range=(5, 200)), sigma, 5000)
        for case, s in results:
            assert s.best.name == case["model"] or not s.distinguishable, s.reason
        if sigma == 0.1:
            assert np.mean([not s.distinguishable for _, s in results]) >= 0.5
    # No highlight at all: alpha is not determined, and the result says so. (With
    # the light at the viewer a Blinn lobe of alpha 1 is N·V = N·L, the diffuse
    # term itself, so there the margin, not alpha, gives it away.)
    dull = dict(cases[0], specular=0.0, light=_light(40, 1.0))
    (_, s), (_, s_at_viewer) = _select_all(
        [dull, dict(dull, light=(0.0, 0.0, 1.0))], 0.01, 6000)
    assert not s.distinguishable and not s.best.identifiable
    assert "does not determine alpha" in s.reason
    assert not s_at_viewer.distinguishable


def _used_pixels(exclude):
    """The pixels a fit uses, computed independently: centre and corners inside."""
    cx, cy, r = SPHERE
    x = np.arange(SIZE)[None, :] + 0.5
    y = np.arange(SIZE)[:, None] + 0.5
    inside = np.ones((SIZE, SIZE), bool)
    for dx, dy in ((0, 0), (-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)):
        inside &= (x + dx - cx) ** 2 + (y + dy - cy) ** 2 < r * r
    return inside & ~exclude


@pytest.mark.parametrize("criterion", ["bic", "aicc"])
def test_scores_match_reference(criterion):
    case = dict(model="blinn", alpha=40.0, light=_light(35, 2.0),
                specular=(0.5, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), ambient=0.02)
    image, exclude = _image(case, 0.01, 7000)
    s = select(image, _scene(case["light"]), exclude=exclude, supersample=K,
               criterion=criterion)
    used = _used_pixels(exclude)
    n = 3 * int(used.sum())
    assert s.pixels == used.sum() and len(s.candidates) == 8
    for c in s.candidates:
        m = c.material
        model = ds.render_sphere(
            SIZE, SIZE, sphere=SPHERE, model=c.name, alpha=float(m.alpha),
            specular=np.asarray(m.specular), diffuse=np.asarray(m.diffuse),
            ambient=np.asarray(m.ambient), light=case["light"], supersample=K)
        rss = float(np.sum((model - image)[used] ** 2))
        assert c.rss == pytest.approx(rss, rel=1e-5)
        assert c.rms == pytest.approx(math.sqrt(rss / n), rel=1e-5)
        k = 1 + {"grey": 1, "rgb": 3}[c.free.specular] + 3 + {
            "zero": 0, "rgb": 3}[c.free.ambient] + 1
        penalty = k * math.log(n) if criterion == "bic" else (
            2 * k + 2 * k * (k + 1) / (n - k - 1))
        assert c.k == k
        assert c.score == pytest.approx(n * math.log(c.rss / n) + penalty, abs=1e-6)
        if c.free.ambient == "zero":
            assert np.all(np.asarray(m.ambient) == 0)
        if c.free.specular == "grey":
            assert np.ptp(np.asarray(m.specular)) == 0
    # More freedom never fits worse; the truth is found.
    by = {(c.name, c.free.specular, c.free.ambient): c for c in s.candidates}
    for name in ("phong", "blinn"):
        for ambient in ("zero", "rgb"):
            assert (by[name, "rgb", ambient].rss
                    <= by[name, "grey", ambient].rss * (1 + 1e-9))
        for specular in ("grey", "rgb"):
            assert (by[name, specular, "rgb"].rss
                    <= by[name, specular, "zero"].rss * (1 + 1e-9))
    best = s.best
    assert (best.name, best.free.specular, best.free.ambient) == ("blinn", "rgb",
                                                                 "rgb")
    assert s.distinguishable
    assert best.alpha == pytest.approx(40.0, abs=3 * best.alpha_stderr + 0.5)
    assert s.margins["model"] == pytest.approx(
        min(c.score for c in s.candidates if c.name == "phong") - best.score)


def test_refit_and_json():
    case = dict(model="phong", alpha=25.0, light=_light(40, -1.0), specular=0.45,
                diffuse=(0.2, 0.3, 0.25), ambient=0.03)
    image, exclude = _image(case, 0.01, 8000)
    s = select(image, _scene(case["light"]), exclude=exclude, supersample=K)
    assert (s.best.name, s.best.free.specular) == ("phong", "grey")
    result = s.fit
    assert int(result.pixels) == s.pixels
    assert float(result.rms) == pytest.approx(s.best.rms, rel=1e-3)
    assert float(result.material.alpha) == pytest.approx(s.best.alpha, rel=1e-3)
    assert float(result.material.alpha) == pytest.approx(25.0, rel=0.05)
    assert bool(result.converged)
    record = json.loads(json.dumps(to_json(s)))
    assert record["choice"] == dict(model="phong", specular="grey", diffuse="rgb",
                                    ambient="rgb")
    assert record["distinguishable"] is True and record["criterion"] == "bic"
    assert [c["chosen"] for c in record["candidates"]].count(True) == 1
    chosen = next(c for c in record["candidates"] if c["chosen"])
    assert chosen["score"] == min(c["score"] for c in record["candidates"])
    assert set(record["margins"]) == {"model", "specular", "ambient"}


def test_refit_is_deprecated_and_changes_nothing():
    case = dict(model="blinn", alpha=40.0, light=_light(30, 0.5), specular=0.45,
                diffuse=(0.2, 0.3, 0.25), ambient=0.03)
    image, exclude = _image(case, 0.01, 8100)
    plain = select(image, _scene(case["light"]), exclude=exclude, supersample=K)
    with pytest.warns(DeprecationWarning, match="refit"):
        told = select(image, _scene(case["light"]), exclude=exclude, supersample=K,
                      refit=True)
    # One compiled program, the same inputs: the same fits.
    assert [c.score for c in told.candidates] == pytest.approx(
        [c.score for c in plain.candidates], rel=1e-6)
    assert told.best.name == plain.best.name == "blinn"


def test_a_new_image_shape_compiles_one_fit_program():
    # Every candidate (Phong or Blinn, grey or RGB specular, ambient free or zero)
    # runs one compiled program: on a shape no other test fits, select with its
    # eight candidates compiles one fit program, and a second image none.
    size, sphere = 44, (22.0, 22.0, 19.0)
    case = dict(model="phong", alpha=25.0, light=_light(40, -1.0), specular=0.45,
                diffuse=(0.2, 0.3, 0.25), ambient=0.03)
    images = [ds.render_sphere(size, size, sphere=sphere, model="phong",
                               alpha=alpha, specular=case["specular"],
                               diffuse=case["diffuse"], ambient=case["ambient"],
                               light=case["light"]).astype(np.float32)
              for alpha in (25.0, 60.0)]
    scene = fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(
        case["light"]))
    with CompileCounter() as first:
        s = select(images[0], scene, supersample=1)
    assert len(s.candidates) == 8 and first.fits == 1
    with CompileCounter() as second:
        again = select(images[1], scene, supersample=1)
    assert second.fits == 0
    assert again.best.name == "phong"
    assert again.best.alpha == pytest.approx(60.0, rel=0.01)


def test_fixed_diffuse():
    case = dict(model="blinn", alpha=60.0, light=_light(45, 0.7), specular=0.5,
                diffuse=(0.3, 0.2, 0.25), ambient=0.02)
    image, exclude = _image(case, 0.01, 9000)
    init = fs.Material(1.0, 0.0, case["diffuse"], 0.0)
    s = select(image, _scene(case["light"]), exclude=exclude, supersample=K,
               free=freedoms("fixed"), init=init)
    assert [c.k for c in s.candidates[:4]] == [3, 6, 5, 8]
    assert all(np.array_equal(np.asarray(c.material.diffuse),
                              np.asarray(init.diffuse)) for c in s.candidates)
    assert (s.best.name, s.best.free.specular) == ("blinn", "grey")
    assert s.distinguishable
    with pytest.raises(ValueError, match="init"):
        select(image, _scene(case["light"]), free=freedoms("fixed"))


# The sphere and 4×4 sampling of test_cli's files, whose `fit --model auto` with the
# light found compiles these light-free candidates when the suite runs as a whole.
CLI_SPHERE, CLI_K = (48.0, 48.0, 0.4 * SIZE), 4


def test_free_light():
    truth = _light(30, 0.5)
    case = dict(model="blinn", alpha=60.0, light=truth, specular=0.5,
                diffuse=(0.3, 0.2, 0.25), ambient=0.02)
    image, exclude = _image(case, 0.01, 9500, CLI_SPHERE, CLI_K)
    start = np.asarray(truth) + np.array([0.08, -0.05, 0.0])  # about 5° off
    s = select(image, _scene(tuple(start), CLI_SPHERE), exclude=exclude,
               supersample=CLI_K, models=(fs.Blinn(),), free=freedoms(light=True))
    angle = math.degrees(math.acos(np.clip(np.dot(s.best.light, truth), -1, 1)))
    assert angle < 0.3
    assert [c.k for c in s.candidates] == [8, 11, 10, 13]
    assert (s.best.free.specular, s.best.free.ambient) == ("grey", "rgb")
    # One model offered: nothing to tell apart.
    assert s.distinguishable and "model" not in s.margins
    assert s.reason == "only blinn was offered"


def test_bad_arguments():
    scene = _scene((0.0, 0.0, 1.0))
    image = np.zeros((SIZE, SIZE, 3), np.float32)
    with pytest.raises(ValueError, match="criterion"):
        select(image, scene, criterion="aic")
    with pytest.raises(ValueError, match="shape"):
        select(image[:-1], scene)
    perspective = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE),
                           camera=fs.Perspective(4.0))
    with pytest.raises(ValueError, match="Pinhole"):
        select(image, perspective)
    # The other tests' sampling, so that the candidates' compiled code is shared.
    with pytest.raises(ValueError, match="pixels"):
        select(image, scene, exclude=np.ones((SIZE, SIZE), bool), supersample=K)


def test_every_candidate_is_the_fit_of_its_model_and_free():
    # One engine: each candidate's alpha and flags are what `fit` with its model
    # and `Free` returns, on an image with a highlight and on one without.
    shiny = dict(model="phong", alpha=25.0, light=_light(40, -1.0), specular=0.45,
                 diffuse=(0.2, 0.3, 0.25), ambient=0.03)
    dull = dict(shiny, specular=0.0)
    for case, seed in ((shiny, 8100), (dull, 8200)):
        image, exclude = _image(case, 0.01, seed)
        scene = _scene(case["light"])
        s = select(image, scene, exclude=exclude, supersample=K)
        for c in s.candidates:
            alone = fs.fit(image, scene, c.model, free=c.free, exclude=exclude,
                           supersample=K)
            if c.identifiable:  # an alpha the image does not fix is arbitrary
                assert c.alpha == pytest.approx(float(alone.material.alpha),
                                                rel=1e-3)
            assert c.converged == bool(alone.converged)
            assert c.identifiable == bool(alone.identifiable)
        # The answer is exactly `fit`'s with the chosen model and Free.
        chosen = fs.fit(image, scene, s.best.model, free=s.best.free,
                        exclude=exclude, supersample=K)
        assert float(s.fit.material.alpha) == float(chosen.material.alpha)
        assert bool(s.fit.converged) == bool(chosen.converged)
        if case is dull:
            assert not any(c.identifiable for c in s.candidates)
            assert not s.distinguishable


def test_a_found_spheres_uncertainty_widens_the_chosen_fits_errors_as_fits():
    # The answer reported carries the sphere's part as `fit` gives it; the scores
    # and the other candidates do not move.
    case = dict(model="phong", alpha=25.0, light=_light(40, -1.0), specular=0.45,
                diffuse=(0.2, 0.3, 0.25), ambient=0.03)
    image, exclude = _image(case, 0.01, 8000)
    scene = _scene(case["light"])
    sigma = (0.3, 0.3, 0.2)  # px: an outline read a few tenths of a pixel off
    free = freedoms()[:2]
    plain = select(image, scene, exclude=exclude, supersample=K, free=free)
    found = select(image, scene, exclude=exclude, supersample=K, free=free,
                   sphere_uncertainty=sigma)
    alone = fs.fit(image, scene, found.best.model, free=found.best.free,
                   exclude=exclude, supersample=K, sphere_uncertainty=sigma)
    assert found.best.name == plain.best.name
    assert float(found.fit.stderr.alpha) == pytest.approx(
        float(alone.stderr.alpha), rel=1e-4)
    assert float(found.fit.stderr.alpha) > 1.5 * float(plain.fit.stderr.alpha)
    assert found.best.alpha_stderr == pytest.approx(float(alone.stderr.alpha),
                                                    rel=1e-4)
    assert found.best in found.candidates
    assert [c.score for c in found.candidates] == pytest.approx(
        [c.score for c in plain.candidates], rel=1e-6)
    assert bool(found.fit.converged) == bool(plain.fit.converged)
    record = to_json(found)
    chosen = next(c for c in record["candidates"] if c["chosen"])
    assert chosen["alpha_stderr"] == pytest.approx(float(alone.stderr.alpha),
                                                   rel=1e-4)
