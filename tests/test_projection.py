"""The compact residual the solvers see carries the full residual's information.

Checked against an independent float64 NumPy computation of variable projection over
every pixel (a plain least-squares solve for the nine colours, the per-pixel residual,
Kaufman's Jacobian from finite differences of the specular basis), on a data_synth
image, for both models and for the lit/dark split of the rows.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import data_synth
import fitshade as fs
from fitshade._fit.colour_map import colour_map_of
from fitshade._fit.evaluation import evaluate
from fitshade._fit.pixels import gather
from fitshade._fit.pixels import geometry as scene_geometry
from fitshade._fit.problem import make_problem
from fitshade._fit.residual import (
    compact_loss,
    compact_residual,
    compact_residual_and_sums,
)
from fitshade.models import model_named

SIZE = 64
SPHERE = (32.0, 32.0, 28.0)
LIGHT = (0.5, 0.2, 1.0)


def problem_of(model, alpha):
    """`(problem, geometry)` of a noisy 1-light render (also test_small_solves')."""
    scene = fs.Scene(SIZE, SIZE, fs.Sphere(*SPHERE), light=fs.Directional(LIGHT))
    linear = data_synth.render_sphere(
        SIZE, SIZE, sphere=SPHERE, model=model, alpha=alpha,
        specular=(0.6, 0.5, 0.4), diffuse=(0.3, 0.2, 0.25), ambient=(0.02, 0.02, 0.03),
        light=LIGHT)
    image = data_synth.add_noise(linear, 0.01, seed=3).astype(np.float32)
    geometry = scene_geometry(scene, model_named(model), fs.PixelResponse(1),
                              np.float32)
    pixels = gather(jnp.asarray(image), None, geometry)
    problem = make_problem(pixels, geometry, np.asarray(LIGHT), np.zeros(9),
                           colour_map_of(fs.Free(), padded=True),
                           model_named(model), fs.Free(), True)
    return problem, geometry


def _reference(problem, geometry, log_alpha):
    """`(‖r‖², Jᵀr, JᵀJ)` of the projected residual, in float64 over every row."""
    w = np.asarray(problem.pixels.weight, float)
    y = np.asarray(problem.pixels.target, float)  # (3, P)
    d = np.asarray(geometry.lobe.cos_light, float)
    log_cosine = np.asarray(geometry.lobe.log_cosine, float)
    rows = w.size

    def spec(la):
        s = np.exp(np.exp(la) * log_cosine).mean(0)
        return np.concatenate([s, np.zeros(rows - s.size)])  # no lobe past the lit rows

    def design(s):
        bases = np.stack([np.ones(rows), d, s]) * w  # (3 bases, P)
        x = np.zeros((3 * rows, 9))
        for b in range(3):
            for c in range(3):
                x[c * rows:(c + 1) * rows, 3 * b + c] = bases[b]
        return x

    target = (y * w).reshape(-1)
    x = design(spec(log_alpha))
    colours = np.linalg.lstsq(x, target, rcond=None)[0]
    assert (colours > 0).all()  # the unconstrained solution is the constrained one
    residual = x @ colours - target
    h = 1e-4
    d_spec = (spec(log_alpha + h) - spec(log_alpha - h)) / (2 * h)
    derivative = (design(d_spec) @ colours)[:, None]  # D at fixed colours
    projected = derivative - x @ np.linalg.lstsq(x, derivative, rcond=None)[0]
    return residual @ residual, projected.T @ residual, projected.T @ projected


@eqx.filter_jit
def _residual_jacobian_and_gradient(theta, problem):
    """The compact residual, its Jacobian and the gradient of the loss, as one
    program per model (run eagerly, each op compiles on its own)."""
    return (compact_residual(theta, problem),
            jax.jacfwd(compact_residual)(theta, problem),
            jax.grad(compact_loss)(theta, problem))


@pytest.mark.parametrize("model", ["phong", "blinn"])
@pytest.mark.parametrize("alpha,at", [(10.0, 10.0), (10.0, 13.0), (200.0, 150.0)])
def test_compact_residual_matches_the_full_one(model, alpha, at):
    problem, geometry = problem_of(model, alpha)
    if model == "phong":
        assert geometry.lit < problem.pixels.weight.size  # the split is exercised
    theta = jnp.array([np.log(at)], jnp.float32)
    value, jacobian, grad = _residual_jacobian_and_gradient(theta, problem)
    value, jacobian = np.asarray(value, float), np.asarray(jacobian, float)
    squares, gradient, matrix = _reference(problem, geometry, np.log(at))
    assert value @ value == pytest.approx(squares, rel=1e-4)
    floor = 1e-4 * np.sqrt(squares * matrix[0, 0])  # float32 rounding near zero
    assert jacobian.T @ value == pytest.approx(gradient, rel=2e-3, abs=floor)
    assert jacobian.T @ jacobian == pytest.approx(matrix, rel=1e-3)
    # Minimisers see the squared norm; its gradient is 2 Jᵀr.
    assert float(grad[0]) == pytest.approx(2 * (jacobian.T @ value)[0], rel=1e-5,
                                           abs=1e-6)


def test_solver_state_keeps_the_sums_of_its_solution():
    """`fit` hands the assessment the Gauss-Newton state's `aux` instead of
    evaluating the solution again: it must be the evaluation at the returned point
    (optimistix's `solution.aux` is the one before)."""
    problem, _ = problem_of("phong", 40.0)
    start = jnp.array([np.log(25.0)], jnp.float32)
    # Stopped after a long step, so that the point before it is far from it.
    solution = optx.least_squares(
        compact_residual_and_sums, fs.default_solver(), start,
        args=problem, has_aux=True, max_steps=2, throw=False)
    kept = solution.state.aux
    fresh = evaluate(problem, solution.value)
    assert abs(float(solution.value[0] - start[0])) > 0.1
    # Dᵀr is a small difference of sums whose terms are bounded by ‖D‖‖r‖
    # (Cauchy-Schwarz): float32 sums in another order differ by a few 1e-7 of that.
    d_r_floor = 1e-5 * float(np.sqrt(np.trace(np.asarray(fresh.d_d)) * fresh.squares))
    for name in ("colours", "squares", "gram", "d_r", "d_d", "x_d", "x_r"):
        # Xᵀr is ~0 at the projection, a difference of sums ~1e4: their rounding.
        atol = {"x_r": 1e-3, "d_r": d_r_floor}.get(name, 1e-6)
        np.testing.assert_allclose(np.asarray(getattr(kept, name)),
                                   np.asarray(getattr(fresh, name)),
                                   rtol=1e-5, atol=atol, err_msg=name)
