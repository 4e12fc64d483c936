"""The default solver: Dogleg with a trust region that knows float32's rounding.

A trust region accepts a step when the loss falls by at least a fraction of what the
quadratic model predicts. Near a solution both changes shrink to the rounding of the
loss itself (in float32 ~1e-7 of it, from summing tens of thousands of squared
residuals), and the test turns into a coin toss: the solver rejects steps that are as
good as any, shrinks its region and tries again. Termination is tested on accepted
steps only, so each rejection is a wasted evaluation (two of the six steps of the
bench's 256×256 fit, started from a grid point 22 % off).
`RoundingTolerantTrustRegion` also accepts a step whose predicted and actual changes
both lie within that rounding: neither can be told from zero, and a step that small
is one the tolerances call converged.
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx


def _quiet(**kwargs) -> None:
    del kwargs


class RoundingTolerantTrustRegion(optx.AbstractSearch):
    """`optimistix.ClassicalTrustRegion`, also accepting steps whose predicted and
    actual change of the loss are both below `rounding × eps × loss` (the step size
    is then kept).

    `rounding = 8` covers the float32 summation noise of a fit's loss (as `alpha`
    moves by 1e-6 at a time, its value jitters by up to ~1.4 eps of itself).
    """

    classical: optx.ClassicalTrustRegion = optx.ClassicalTrustRegion()
    rounding: float = 8.0

    def init(self, y, f_info_struct):
        return self.classical.init(y, f_info_struct)

    def step(self, first_step, y, y_eval, f_info, f_eval_info, state):
        step_size, accept, result, new_state = self.classical.step(
            first_step, y, y_eval, f_info, f_eval_info, state
        )
        y_diff = jax.tree_util.tree_map(lambda a, b: a - b, y_eval, y)
        predicted = self.classical.predict_reduction(y_diff, f_info)
        loss, loss_eval = f_info.as_min(), f_eval_info.as_min()
        floor = self.rounding * jnp.finfo(loss.dtype).eps * jnp.abs(loss)
        within = (jnp.abs(predicted) <= floor) & (loss_eval - loss <= floor)
        rescued = within & ~accept
        new_state = jax.tree_util.tree_map(
            lambda kept, updated: jnp.where(rescued, kept, updated), state, new_state
        )
        step_size = jnp.where(rescued, state.step_size, step_size)
        return step_size, accept | within, result, new_state


class TolerantDogleg(optx.AbstractGaussNewton):
    """`optimistix.Dogleg` with `RoundingTolerantTrustRegion` as its search."""

    rtol: float
    atol: float
    norm: Callable
    descent: optx.DoglegDescent
    search: RoundingTolerantTrustRegion
    verbose: Callable[..., None]

    def __init__(self, rtol: float, atol: float, norm: Callable = optx.max_norm,
                 linear_solver: lx.AbstractLinearSolver = lx.AutoLinearSolver(
                     well_posed=None)):
        self.rtol = rtol
        self.atol = atol
        self.norm = norm
        self.descent = optx.DoglegDescent(linear_solver=linear_solver)
        self.search = RoundingTolerantTrustRegion()
        self.verbose = _quiet

