"""What decided a fit's verdict: `FitResult.reason`, in the manner of
`optimistix.RESULTS`.

A fit is `converged` only when every check of `fitshade._fit.assessment` passes;
`reason` names the first that fails, in the order below, or `converged`:

>>> result = fs.fit(image, scene, fs.Phong())
>>> fs.Reason[result.reason]          # its explanation in words
>>> fs.reason_name(result.reason)     # its name, as JSON's `reason` holds it
"""

import equinox as eqx
import jax
import numpy as np


class Reason(eqx.Enumeration):
    """The check that decided whether a fit converged (first failing, in order)."""

    converged = "every check passed: alpha is determined, stationary and precise"
    not_identifiable = ("the image does not determine alpha: no highlight stands "
                        "above the noise, or alpha's standard error is over 10 %")
    solver_failed = ("the solver did not succeed (step limit, or a non-finite "
                     "value)")
    not_stationary = "one more Gauss-Newton step would move alpha by 0.1 % or more"
    sampling_dependent = ("alpha hangs on the assumed pixel sampling: another "
                          "sampling would move it by 2.5 % or more")
    imprecise = "three standard errors of alpha exceed 5 % of it"


REASONS = ("converged", "not_identifiable", "solver_failed", "not_stationary",
           "sampling_dependent", "imprecise")
"""The names of `Reason`'s items, in the order the checks are asked."""


def reason_name(reason) -> str | list:
    """The name of `reason` (a `Reason` item; a list of names for a batch's)."""
    codes = reason_code(reason)
    names = [_NAMES[int(code)] for code in codes.ravel()]
    return names[0] if codes.ndim == 0 else names


def reason_code(reason) -> np.ndarray:
    """`reason`'s item as its index among `Reason`'s items (on the host: one
    transfer, no computation on the device), for comparing with `code_of`."""
    (value,) = jax.tree_util.tree_leaves(reason)
    return np.asarray(value)


def code_of(name: str) -> int:
    """The index `reason_code` gives for the item called `name`."""
    return _CODES[name]


_CODES = {name: int(reason_code(getattr(Reason, name))) for name in REASONS}
_NAMES = {code: name for name, code in _CODES.items()}
