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

`default_solver` builds it. The module also holds the one table of solvers by name
(`SOLVER_NAMES`, `solver_named`) that the command line's `--solver` and the
benchmark use. It imports
JAX only when a solver is built or one of the classes is first used, so that the
command line can list the names (and answer `--help`) without importing JAX.
"""

import functools

# Tolerances of the named solvers: the default solver's, and a decade tighter for
# BFGS and Nelder-Mead, which test changes of the loss, a sum of squares that
# flattens quadratically near the optimum while the parameters still move.
TOLERANCES = dict(rtol=1e-4, atol=1e-5)
TIGHT_TOLERANCES = dict(rtol=1e-5, atol=1e-6)

SOLVER_NAMES = ("dogleg", "lm", "gauss-newton", "bfgs", "nelder-mead")
"""The solvers `fitshade fit --solver` offers; the first is the default."""

BENCH_SOLVER_NAMES = SOLVER_NAMES + ("indirect-lm", "nonlinear-cg", "adam")
"""All the named solvers; the benchmark compares these (adam needs optax)."""


@functools.cache
def solver_named(name: str):
    """The optimistix solver called `name` (one of `BENCH_SOLVER_NAMES`).

    The same object is returned on every call, so that fits with one named solver
    share their compilation.

    **Raises:**

    `ValueError` for an unknown name.
    """
    if name not in BENCH_SOLVER_NAMES:
        raise ValueError(f"unknown solver {name!r}; choose one of "
                         f"{', '.join(BENCH_SOLVER_NAMES)}")
    import lineax as lx
    import optimistix as optx

    # Cholesky on the normal equations, as the default solver: lineax's automatic
    # choice (QR) calls LAPACK in a way a stored trace (`jax.export`) cannot keep.
    normal = lx.Normal(lx.Cholesky())
    if name == "dogleg":
        return default()
    if name == "lm":
        return optx.LevenbergMarquardt(**TOLERANCES, linear_solver=normal)
    if name == "gauss-newton":
        return optx.GaussNewton(**TOLERANCES, linear_solver=normal)
    if name == "indirect-lm":
        return optx.IndirectLevenbergMarquardt(**TOLERANCES)
    if name == "bfgs":
        return optx.BFGS(**TIGHT_TOLERANCES)
    if name == "nonlinear-cg":
        return optx.NonlinearCG(**TOLERANCES)
    if name == "nelder-mead":
        return optx.NelderMead(**TIGHT_TOLERANCES)
    import optax

    return optx.OptaxMinimiser(optax.adam(0.05), **TOLERANCES)


def default_solver():
    """Dogleg (a trust-region Gauss-Newton) with tolerances that terminate in
    float32: `fitshade.fit`'s solver when none is given.

    On the benchmark Dogleg is as robust as Levenberg-Marquardt (the same stability
    map) and needs fewer steps from a far start. Its trust region here
    (`TolerantDogleg`) also accepts steps within float32's rounding of the loss,
    which optimistix's own rejects at random near the answer. With
    `rtol = atol <= 1e-5` these solvers may never stop in float32: at the rounding
    floor of the residuals every step is rejected, and termination is only tested on
    accepted steps. A normal-equations Cholesky solve suits the few nonlinear
    parameters.
    """
    import lineax as lx

    dogleg = __getattr__("TolerantDogleg")  # defined on first use
    return dogleg(**TOLERANCES, linear_solver=lx.Normal(lx.Cholesky()))


@functools.cache
def default():
    """`default_solver()`, one object for the process, so that fits without a
    solver share their compilation."""
    return default_solver()


def _quiet(**kwargs) -> None:
    del kwargs


def __getattr__(name):
    # The trust-region classes need JAX; they are defined on first use.
    if name in ("RoundingTolerantTrustRegion", "TolerantDogleg"):
        if name not in globals():  # once: `default_solver` also asks here
            globals().update(_trust_region_classes())
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _trust_region_classes() -> dict:
    from collections.abc import Callable

    import jax
    import jax.numpy as jnp
    import lineax as lx
    import optimistix as optx

    class RoundingTolerantTrustRegion(optx.AbstractSearch):
        """`optimistix.ClassicalTrustRegion`, also accepting steps whose predicted
        and actual change of the loss are both below `rounding × eps × loss` (the
        step size is then kept).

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
                lambda kept, updated: jnp.where(rescued, kept, updated), state,
                new_state,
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

        def __init__(self, rtol: float, atol: float,
                     norm: Callable = optx.max_norm,
                     linear_solver: lx.AbstractLinearSolver = lx.AutoLinearSolver(
                         well_posed=None)):
            self.rtol = rtol
            self.atol = atol
            self.norm = norm
            self.descent = optx.DoglegDescent(linear_solver=linear_solver)
            self.search = RoundingTolerantTrustRegion()
            self.verbose = _quiet

    for cls in (RoundingTolerantTrustRegion, TolerantDogleg):
        cls.__qualname__ = cls.__name__
        cls.__module__ = __name__
    return dict(RoundingTolerantTrustRegion=RoundingTolerantTrustRegion,
                TolerantDogleg=TolerantDogleg)
