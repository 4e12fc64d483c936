"""The default solver: Dogleg whose trust region accepts steps within float32's
rounding of the loss, against optimistix's own Dogleg on data_synth images."""

import lineax as lx
import numpy as np
import optimistix as optx
import pytest

import fitshade as fs
from fitshade.bench import cases
from fitshade.solvers import RoundingTolerantTrustRegion, TolerantDogleg

CASES = [(size, alpha) for size in (64, 128) for alpha in (3.0, 10.0, 30.0, 100.0)]


@pytest.fixture(scope="module")
def both_solvers():
    """Noisy 8-bit, 2×2-rendered data_synth spheres (the benchmark's cases), each
    fitted with optimistix's Dogleg and with the default solver."""
    plain = optx.Dogleg(rtol=1e-4, atol=1e-5, linear_solver=lx.Normal(lx.Cholesky()))
    tolerant = TolerantDogleg(rtol=1e-4, atol=1e-5,
                              linear_solver=lx.Normal(lx.Cholesky()))
    out = []
    for seed, (size, alpha) in enumerate(CASES):
        case = cases.Case("phong", size, alpha, 30.0, noise=0.01, seed=seed,
                          supersample=2)
        image, exclude = cases.target(case)
        scene, model = cases.scene(case), cases.model("phong")
        out.append([fs.fit(image, scene, model, exclude=exclude, solver=solver)
                    for solver in (plain, tolerant)])
    return out


def test_same_answers_as_optimistix_dogleg(both_solvers):
    for plain, tolerant in both_solvers:
        assert tolerant.result == optx.RESULTS.successful
        # Both stop within their tolerance of the optimum (rtol·|log α| + atol in
        # log α), so they agree to twice that.
        a = np.log(float(tolerant.material.alpha))
        b = np.log(float(plain.material.alpha))
        assert abs(a - b) <= 2 * (1e-4 * abs(b) + 1e-5)
        assert bool(tolerant.converged) == bool(plain.converged)


def test_fewer_steps_than_optimistix_dogleg(both_solvers):
    plain = sum(int(p.steps) for p, _ in both_solvers)
    tolerant = sum(int(t.steps) for _, t in both_solvers)
    assert tolerant < plain


def test_default_solver_is_the_tolerant_dogleg():
    solver = fs.default_solver()
    assert isinstance(solver, TolerantDogleg)
    assert isinstance(solver.search, RoundingTolerantTrustRegion)
