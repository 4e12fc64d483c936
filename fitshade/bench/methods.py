"""The methods the benchmark compares, by name.

The optimistix solvers come from `fitshade.solvers.solver_named`, the table the
command line's `--solver` uses too, so the bench measures the solvers users get.
Each is built once per process and reused, so every fit with the same method, image
shape and dtype shares one compilation (an optax transformation holds closures: a
second `optax.adam(...)` would compile anew).
"""

import dataclasses

from ..solvers import TIGHT_TOLERANCES, TOLERANCES, solver_named


@dataclasses.dataclass(frozen=True)
class Method:
    """A way to fit: an optimistix solver through `fitshade.fit`, or the SciPy peer.

    - `family`: `"least squares"`, `"minimiser"` or `"scipy"`.
    - `solver_name`: the solver's name in `fitshade.solvers` (None for the peer).
    - `separable`: fitshade's variable projection (colours solved in closed form) or
      the joint fit (the solver sees the colours too). The SciPy peer is joint.
    """

    name: str
    family: str
    solver_name: str | None = None
    separable: bool = True

    @property
    def is_peer(self) -> bool:
        return self.family == "scipy"

    def solver(self):
        """The optimistix solver object (the same object on every call)."""
        if self.solver_name is None:
            raise ValueError(f"{self.name} is not an optimistix method")
        return solver_named(self.solver_name)

    @property
    def scipy_method(self) -> str:
        return self.name.removeprefix("scipy-")


DEFAULT = "Dogleg"

METHODS = (
    Method("Dogleg", "least squares", "dogleg"),  # fitshade's default solver
    Method("Dogleg-joint", "least squares", "dogleg", separable=False),
    Method("LM", "least squares", "lm"),
    Method("GaussNewton", "least squares", "gauss-newton"),
    Method("IndirectLM", "least squares", "indirect-lm"),
    Method("BFGS", "minimiser", "bfgs"),
    Method("NonlinearCG", "minimiser", "nonlinear-cg"),
    Method("Adam", "minimiser", "adam"),
    Method("NelderMead", "minimiser", "nelder-mead"),
    Method("scipy-lm", "scipy", separable=False),
    Method("scipy-trf", "scipy", separable=False),
)

_BY_NAME = {method.name: method for method in METHODS}


def method_named(name: str) -> Method:
    try:
        return _BY_NAME[name]
    except KeyError:
        known = ", ".join(_BY_NAME)
        raise ValueError(f"unknown method {name!r}; choose from {known}") from None


def describe(name: str) -> str:
    """A short description of a method's solver, for the report."""
    return _DESCRIPTIONS[name]


def _tolerances(tolerances: dict) -> str:
    return f"rtol={tolerances['rtol']}, atol={tolerances['atol']}"


_LS = _tolerances(TOLERANCES)
_TIGHT = _tolerances(TIGHT_TOLERANCES)
_DESCRIPTIONS = {
    "Dogleg": "fitshade.default_solver() (Dogleg), variable projection",
    "Dogleg-joint": "fitshade.default_solver(), joint fit of alpha and the 9 colours",
    "LM": f"optx.LevenbergMarquardt({_LS}, linear_solver=lx.Normal(lx.Cholesky()))",
    "GaussNewton": f"optx.GaussNewton({_LS}, linear_solver=lx.Normal(lx.Cholesky()))",
    "IndirectLM": f"optx.IndirectLevenbergMarquardt({_LS})",
    "BFGS": f"optx.BFGS({_TIGHT})",
    "NonlinearCG": f"optx.NonlinearCG({_LS})",
    "Adam": f"optx.OptaxMinimiser(optax.adam(0.05), {_LS})",
    "NelderMead": f"optx.NelderMead({_TIGHT})",
    "scipy-lm": "scipy.optimize.least_squares(method='lm'), NumPy residual and "
    "analytic Jacobian, log alpha and 9 colours jointly",
    "scipy-trf": "scipy.optimize.least_squares(method='trf'), as scipy-lm",
}
