"""What decided a fit's verdict: `FitResult.reason`, in the manner of
`optimistix.RESULTS`.

A fit is `converged` only when every check of `fitshade._fit.assessment` passes;
`reason` names the first that fails, in the order below, or `converged`:

>>> result = fs.fit(image, scene, fs.Phong())
>>> fs.Reason[result.reason]          # its explanation in words
>>> fs.reason_name(result.reason)     # its name, as JSON's `reason` holds it
"""

import equinox as eqx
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
    codes = np.zeros(np.shape(_equal(reason, Reason.converged)), int)
    for i, name in enumerate(REASONS):
        codes = np.where(_equal(reason, getattr(Reason, name)), i, codes)
    if codes.ndim == 0:
        return REASONS[int(codes)]
    return [REASONS[i] for i in codes.ravel()]


def _equal(reason, item) -> np.ndarray:
    return np.asarray(reason == item)
