"""The unrolled per-channel colour solves agree with independent references: NumPy
for the SPD solve, and the general 9×9 path (which also serves grey colours) for
the projection and Kaufman's reduced system."""

import types

import jax.numpy as jnp
import numpy as np
import pytest
from test_projection import problem_of

import fitshade as fs
from fitshade._fit import projection
from fitshade._fit.colour_map import colour_map_of
from fitshade._fit.evaluation import evaluate
from fitshade._fit.small_linalg import spd_solve
from fitshade._fit.start import vertex


def test_spd_solve_matches_numpy_over_a_batch():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(5, 3, 3))
    a = m @ m.transpose(0, 2, 1) + 0.1 * np.eye(3)  # (batch, 3, 3)
    b = rng.normal(size=(5, 3, 2))
    got = spd_solve(jnp.asarray(a.transpose(1, 2, 0), jnp.float32),
                    jnp.asarray(b.transpose(1, 2, 0), jnp.float32))
    np.testing.assert_allclose(np.asarray(got).transpose(2, 0, 1),
                               np.linalg.solve(a, b), rtol=2e-3, atol=2e-4)


FREE_WITHOUT_GREY = [
    fs.Free(),
    fs.Free(diffuse="fixed"),
    fs.Free(ambient="zero"),
    fs.Free(ambient="fixed", diffuse="zero"),
]


@pytest.mark.parametrize("free", FREE_WITHOUT_GREY, ids=repr)
@pytest.mark.parametrize("nonnegative", [True, False])
def test_per_channel_projection_matches_the_9x9_one(free, nonnegative):
    rng = np.random.default_rng(1)
    n = 400
    bases = np.stack([np.ones(n), rng.uniform(0, 1, n), rng.uniform(0, 1, n) ** 8])
    # The blue channel's best specular colour is negative: held at zero.
    colours = np.array([[0.05, 0.04, 0.03], [0.3, 0.2, 0.25], [0.6, 0.4, -0.2]])
    target = colours.T @ bases + 0.01 * rng.normal(size=(3, n))
    gram = jnp.asarray(bases @ bases.T, jnp.float32)
    cross = jnp.asarray(bases @ target.T, jnp.float32)
    init = jnp.asarray([0.1, 0.1, 0.1, 0.2, 0.3, 0.4, 0, 0, 0], jnp.float32)
    padded = types.SimpleNamespace(colours=colour_map_of(free, padded=True),
                                   init_colours=init)
    compact = types.SimpleNamespace(colours=colour_map_of(free, padded=False),
                                    init_colours=init)
    m = padded.colours
    per_channel = projection.project_per_channel(
        padded, gram, cross, m.free_bases, m.fixed_bases, nonnegative)
    # The general path, on the padded map (columns not in use held at zero) and
    # on the compact one (a column per free colour).
    for problem in (padded, compact):
        tied = projection.project_tied(problem, gram, cross, nonnegative)
        np.testing.assert_allclose(np.asarray(per_channel), np.asarray(tied),
                                   rtol=2e-3, atol=2e-5)
    if nonnegative:
        assert float(per_channel[8]) == 0.0


@pytest.mark.parametrize("alpha", [5.0, 80.0])
def test_per_channel_reduced_system_matches_the_9x9_one(alpha):
    problem, _ = problem_of("phong", alpha)
    e = evaluate(problem, jnp.log(jnp.full((1,), alpha, jnp.float32)))
    assert problem.colours.per_channel
    gradient, matrix = projection.reduced_per_channel(e, problem.colours.free_bases)
    gradient_tied, matrix_tied = projection.reduced_tied(problem, e)
    np.testing.assert_allclose(np.asarray(gradient), np.asarray(gradient_tied),
                               rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(np.asarray(matrix), np.asarray(matrix_tied),
                               rtol=2e-3)


def test_grey_colours_take_the_9x9_path():
    assert not colour_map_of(fs.Free(specular="grey"), padded=True).per_channel
    assert colour_map_of(fs.Free(ambient="zero"), padded=True).per_channel
    assert not colour_map_of(fs.Free(), padded=True, per_channel=False).per_channel


def test_starting_exponent_is_the_vertex_of_the_parabola():
    log_grid = jnp.log(jnp.geomspace(0.5, 8000.0, 41).astype(np.float32))
    for true in (1.3, 47.0, 2500.0):
        losses = (log_grid - np.log(true)) ** 2 + 3.0
        got = float(jnp.exp(vertex(log_grid, losses)))
        np.testing.assert_allclose(got, true, rtol=1e-3)
