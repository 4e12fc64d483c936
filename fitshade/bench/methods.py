"""The methods the benchmark compares, by name.

Each optimistix solver object is built once per process and reused, so every fit
with the same method, image shape and dtype shares one compilation (an optax
transformation holds closures: a second `optax.adam(...)` would compile anew).
"""

import dataclasses
import functools

RTOL, ATOL = 1e-4, 1e-5  # fitshade's default tolerances, used by every solver


@dataclasses.dataclass(frozen=True)
class Method:
    """A way to fit: an optimistix solver through `fitshade.fit`, or the SciPy peer.

    - `family`: `"least squares"`, `"minimiser"` or `"scipy"`.
    - `separable`: fitshade's variable projection (colours solved in closed form) or
      the joint fit (the solver sees the colours too). The SciPy peer is joint.
    """

    name: str
    family: str
    separable: bool = True

    @property
    def is_peer(self) -> bool:
        return self.family == "scipy"

    def solver(self):
        """The optimistix solver object (the same object on every call)."""
        return _solver(self.name)

    @property
    def scipy_method(self) -> str:
        return self.name.removeprefix("scipy-")


DEFAULT = "Dogleg"

METHODS = (
    Method("Dogleg", "least squares"),  # fitshade's default solver
    Method("Dogleg-joint", "least squares", separable=False),
    Method("LM", "least squares"),
    Method("GaussNewton", "least squares"),
    Method("IndirectLM", "least squares"),
    Method("BFGS", "minimiser"),
    Method("NonlinearCG", "minimiser"),
    Method("Adam", "minimiser"),
    Method("NelderMead", "minimiser"),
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


_DESCRIPTIONS = {
    "Dogleg": "fitshade.default_solver() (Dogleg), variable projection",
    "Dogleg-joint": "fitshade.default_solver(), joint fit of alpha and the 9 colours",
    "LM": f"optx.LevenbergMarquardt(rtol={RTOL}, atol={ATOL}, "
    "linear_solver=lx.Normal(lx.Cholesky()))",
    "GaussNewton": f"optx.GaussNewton(rtol={RTOL}, atol={ATOL})",
    "IndirectLM": f"optx.IndirectLevenbergMarquardt(rtol={RTOL}, atol={ATOL})",
    "BFGS": f"optx.BFGS(rtol={RTOL}, atol={ATOL})",
    "NonlinearCG": f"optx.NonlinearCG(rtol={RTOL}, atol={ATOL})",
    "Adam": f"optx.OptaxMinimiser(optax.adam(0.05), rtol={RTOL}, atol={ATOL})",
    "NelderMead": f"optx.NelderMead(rtol={RTOL}, atol={ATOL})",
    "scipy-lm": "scipy.optimize.least_squares(method='lm'), NumPy residual and "
    "analytic Jacobian, log alpha and 9 colours jointly",
    "scipy-trf": "scipy.optimize.least_squares(method='trf'), as scipy-lm",
}


@functools.cache
def _solver(name: str):
    import optimistix as optx

    import fitshade as fs

    if name in ("Dogleg", "Dogleg-joint"):
        return fs.default_solver()
    if name == "LM":
        import lineax as lx

        return optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL,
                                       linear_solver=lx.Normal(lx.Cholesky()))
    if name == "Adam":
        import optax

        return optx.OptaxMinimiser(optax.adam(0.05), rtol=RTOL, atol=ATOL)
    classes = {
        "GaussNewton": optx.GaussNewton,
        "IndirectLM": optx.IndirectLevenbergMarquardt,
        "BFGS": optx.BFGS,
        "NonlinearCG": optx.NonlinearCG,
        "NelderMead": optx.NelderMead,
    }
    if name not in classes:
        raise ValueError(f"{name} is not an optimistix method")
    return classes[name](rtol=RTOL, atol=ATOL)
