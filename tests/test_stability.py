"""Where fitting methods fail, and that fitshade says so.

Target images come from data_synth (independent of fitshade's renderer), through the
benchmark's own cases (`fitshade.bench.cases`), so the tests and the stability map
measure the same thing. Every fit passes an exclusion mask and uses the shared solver
objects of `fitshade.bench.methods`, so fits of one image shape share a compilation.

A *false success* is a fit that reports `converged=True` with α off by more than 5 %.
Where fitshade produces one, the test is marked `xfail(strict=True)` with the case in
its reason: the defect stays visible, and the mark must go once it is fixed.
"""

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import fitshade as fs
from fitshade._fit.assessment import SAMPLING_TOLERANCE
from fitshade.bench import cases, stability
from fitshade.bench.methods import DEFAULT, METHODS, method_named

# At 68 px the fit's pixel counts pad to the same sizes at every light angle of these
# tests (at 64 px the 85° scene pads to fewer lit pixels than the others), so each
# method's fits share one compilation.
SIZE = 68
OPTX_METHODS = tuple(m.name for m in METHODS if not m.is_peer)

# The bench's grid, coarse: at 512 px even α = 5000 spreads over enough pixels (the
# fit claims no α that hangs on how pixels are sampled), so a failure
# there would be the method's, not the image's.
DEFAULT_GRID = stability.Grid(
    size=512,
    true_alphas=tuple(np.geomspace(1, 5000, 5).round(1)),
    angles=(0.0, 30.0, 60.0, 85.0),
)
# A small grid for every method: true α that a 68-pixel image resolves (at α = 100
# the highlight is ~2 pixels across and the fit rightly declines to claim α: another
# pixel sampling would move it by more than the sampling tolerance), starts from
# near to far.
SMALL_GRID = stability.Grid(
    size=SIZE,
    true_alphas=(1.0, 3.0, 10.0, 30.0),
    init_alphas=(1.0, 30.0, 1000.0, 5000.0),
    angles=(0.0, 60.0, 85.0),
)


@pytest.fixture(scope="session")
def small_map():
    """`rows(method)`: the method's stability rows over SMALL_GRID, computed once."""
    targets = stability.Targets(SMALL_GRID)
    cache = {}

    def rows(name):
        if name not in cache:
            cache[name] = stability.map_method(name, SMALL_GRID, targets,
                                               own_start=False)
        return cache[name]

    return rows


_TARGETS = {}


def _target(case):
    if case not in _TARGETS:
        image, exclude = cases.target(case)
        _TARGETS[case] = jnp.asarray(image, jnp.float32), jnp.asarray(exclude)
    return _TARGETS[case]


def _fit(case, method=DEFAULT, *, init=None, solver=None, use_exclude=True, **kwargs):
    """`(FitResult, α error)` of one fit of a case, always with an exclusion mask."""
    image, exclude = _target(case)
    if not use_exclude:
        exclude = jnp.zeros_like(exclude)
    m = method_named(method)
    result = fs.fit(image, cases.scene(case), cases.model(case.model),
                    solver=m.solver() if solver is None else solver,
                    init=None if init is None else fs.Material(init),
                    exclude=exclude, separable=m.separable, **kwargs)
    result = jax.block_until_ready(result)
    return result, cases.alpha_error(result.material.alpha, case.alpha)


def _honest(result, error) -> bool:
    """Not a false success: converged implies α within 5 %."""
    return not bool(result.converged) or error <= cases.FALSE_SUCCESS_TOLERANCE


# ------------------------------------------------------------------ the grids


def test_default_solver_succeeds_on_the_whole_grid():
    rows = stability.map_method(DEFAULT, DEFAULT_GRID, own_start=True, init_grid=False)
    assert len(rows) == len(DEFAULT_GRID.true_alphas) * len(DEFAULT_GRID.angles)
    assert max(r["alpha_err"] for r in rows) < 1e-3  # noiseless: far inside 5 %
    failed = [r for r in rows if r["outcome"] != "correct"]
    assert len(failed) <= 1
    # A reported failure is the image's: at the limb the highlight of α = 5000 is
    # narrow enough that modelling each pixel as 2×2 samples moves α by more than
    # the fit's sampling tolerance, so it does not claim α.
    for r in failed:
        assert r["outcome"] == "failure"
        case = DEFAULT_GRID.case(r["alpha_true"], r["angle"])
        sampled, _ = _fit(case, supersample=2)
        shift = abs(np.log(float(sampled.material.alpha) / r["alpha_fit"]))
        assert shift > SAMPLING_TOLERANCE


@pytest.mark.parametrize("name", OPTX_METHODS)
def test_no_method_gives_a_false_success(small_map, name):
    rows = small_map(name)
    assert len(rows) == 48
    false = [(r["angle"], r["alpha_true"], r["alpha_init"], r["alpha_fit"])
             for r in rows if r["outcome"] == "false success"]
    assert not false
    # Whatever fails, fails by saying so: not converged, never a claimed success.
    assert all(not r["converged"] for r in rows if r["outcome"] == "failure")


def test_gauss_newton_fails_from_a_far_start(small_map):
    """Undamped Gauss-Newton from α0 = 5000 overshoots (α runs off towards 0 or
    infinity) at most true α and angles of the grid, and says so; from α0 <= 30 it
    succeeds everywhere."""
    rows = small_map("GaussNewton")
    far = [r for r in rows if r["alpha_init"] == 5000.0]
    near = [r for r in rows if r["alpha_init"] <= 30.0]
    assert len(far) == 12 and len(near) == 24
    failed = [r for r in far if r["outcome"] == "failure"]
    assert len(failed) >= 3 * len(far) // 4
    assert all(not (0.5 < r["alpha_fit"] / r["alpha_true"] < 2) for r in failed)
    assert all(r["outcome"] == "correct" for r in near)


def test_adam_never_claims_convergence(small_map):
    """Adam stops (optimistix reports success) within a few % of α, short of a
    stationary point; fitshade's own check reports those runs as not converged."""
    rows = small_map("Adam")
    failures = [r for r in rows if r["outcome"] == "failure"]
    assert len(failures) >= len(rows) // 2
    assert np.median([r["alpha_err"] for r in failures]) < 0.05


def test_indirect_lm_from_a_far_start_returns_a_result():
    """Once a lineax crash inside the solver's inner root find (non-finite input
    from a far start); the solver now sees a residual of a few well-scaled numbers.
    """
    case = cases.Case("phong", SIZE, 10.0, 60.0)
    result, error = _fit(case, "IndirectLM", init=5000.0)
    assert _honest(result, error)


# ------------------------------------------------------------------ edge cases


@pytest.mark.parametrize("alpha", [0.5, 0.7])
@pytest.mark.parametrize("angle", [0.0, 85.0])
def test_alpha_near_one_half(alpha, angle):
    result, error = _fit(cases.Case("phong", SIZE, alpha, angle))
    assert bool(result.converged)
    assert error < 1e-3


@pytest.mark.parametrize("alpha", [3000.0, 5000.0])
@pytest.mark.parametrize("angle", [0.0, 60.0, 85.0])
def test_alpha_near_5000_on_a_small_image_is_reported(alpha, angle):
    """On 68 px the highlight is narrower than a pixel: fitshade says it did not
    converge (on 512 px the same α is recovered: the default-grid test)."""
    result, error = _fit(cases.Case("phong", SIZE, alpha, angle))
    assert not bool(result.converged)


@pytest.mark.parametrize("noise", [0.0, 0.01])
@pytest.mark.parametrize("alpha", [3.0, 10.0, 30.0])
def test_float32_tiny_tolerances_terminate_honestly(noise, alpha):
    tiny = optx.LevenbergMarquardt(rtol=1e-7, atol=1e-7)
    case = cases.Case("phong", SIZE, alpha, 30.0, noise=noise, seed=6)
    start = time.perf_counter()
    result, error = _fit(case, solver=tiny, max_steps=64)
    assert time.perf_counter() - start < 120
    assert int(result.steps) <= 64
    assert _honest(result, error)
    if not bool(result.converged):
        assert int(result.steps) == 64 or result.result != optx.RESULTS.successful


@pytest.mark.parametrize(("alpha", "angle"), [(300.0, 0.0), (300.0, 60.0),
                                              (1000.0, 85.0)])
def test_highlight_of_a_few_pixels(alpha, angle):
    """1/e radius about 1 pixel: exact data give α exactly (whether the fit claims
    it depends on the pixels at half the peak, at least 4; under a pixel across,
    at pixel centres as an assumption, the image bounds it); noisy data
    honestly."""
    result, error = _fit(cases.Case("phong", SIZE, alpha, angle))
    assert error < 1e-4
    assert bool(result.identifiable) or (
        float(result.alpha_lower_bound) <= 1.001 * alpha)
    assert _honest(result, error)
    noisy, noisy_error = _fit(cases.Case("phong", SIZE, alpha, angle, noise=0.01,
                                         seed=3))
    assert _honest(noisy, noisy_error)


_CLIPPED = cases.Case("phong", SIZE, 30.0, 30.0, noise=0.01, seed=4,
                      specular=(2.0, 1.8, 1.6))


def test_half_clipped_highlight_with_the_clipped_pixels_excluded():
    image, exclude = cases.target(_CLIPPED)
    # The highlight's core is clipped (code 255), its shoulder is not.
    assert 20 <= exclude.sum() <= 200
    result, error = _fit(_CLIPPED)
    assert bool(result.converged)
    assert error < 0.02


def test_half_clipped_highlight_without_exclude_is_not_a_false_success():
    result, error = _fit(_CLIPPED, use_exclude=False)
    assert _honest(result, error)


@pytest.mark.parametrize("alpha", [3.0, 10.0, 30.0])
def test_light_at_85_degrees(alpha):
    result, error = _fit(cases.Case("phong", SIZE, alpha, 85.0))
    assert bool(result.converged) and error < 1e-4
    noisy, noisy_error = _fit(cases.Case("phong", SIZE, alpha, 85.0, noise=0.01,
                                         seed=5))
    assert bool(noisy.converged) and noisy_error < 0.05


@pytest.mark.parametrize("alpha", [3.0, 10.0, 30.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_sigma_005(alpha, seed):
    result, error = _fit(cases.Case("phong", SIZE, alpha, 30.0, noise=0.05,
                                    seed=seed))
    assert _honest(result, error)


def test_noise_sigma_005_alpha_100_is_not_a_false_success():
    result, error = _fit(cases.Case("phong", SIZE, 100.0, 30.0, noise=0.05, seed=2))
    assert _honest(result, error)


def test_supersampled_narrow_highlight_is_not_a_false_success():
    case = cases.Case("phong", SIZE, 1000.0, 85.0, supersample=2)
    result, error = _fit(case)
    assert _honest(result, error)


def test_noisy_alpha_5000_on_512_pixels_is_not_a_false_success():
    grid = dataclasses.replace(DEFAULT_GRID, noise=0.01)
    result, error = _fit(grid.case(DEFAULT_GRID.true_alphas[-1], 0.0))
    assert _honest(result, error)
