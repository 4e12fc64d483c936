"""The sphere's rim profile seen through a Gaussian point-spread.

At depth `u` px inside the outline the shading is a combination of `1`, `u` and
`√(u(2 − u/r))`, and nothing outside (`u ≤ 0`). A sample at depth `t` blurred by a
Gaussian of `s` px sees `u ~ N(t, s²)`, so its expected value is the same
combination of `E[u₊⁰]`, `E[u₊]` and `E[√(u₊(2 − u₊/r))]`. Each is built from the
one-variable functions `M_p(z) = E[(z + Z)₊^p]`, `Z ~ N(0, 1)`:
`E[u₊^p] = s^p M_p(t/s)`, with the rim's root expanded in `u/2r` (three terms: its
error is below 10⁻³ of the rim's value for `u < r/2`).
"""

import functools

import numpy as np

_POWERS = (0.0, 0.5, 1.0, 1.5, 2.5)
_REACH = 8.0  # |z| beyond this: M_p is 0 below, its asymptotic series above
_STEP = 1 / 128  # the table's spacing in z


@functools.cache
def _table():
    """`M_p(z)` on `z ∈ [−8, 8]` for the powers used, by quadrature in `w = √x`
    (smooth where `x^p` is not)."""
    z = np.arange(-_REACH, _REACH + _STEP / 2, _STEP)
    top = np.sqrt(np.maximum(z, 0.0) + 2 * _REACH)
    w = np.linspace(0.0, 1.0, 1201)[None, :] * top[:, None]
    density = np.exp(-0.5 * (w * w - z[:, None]) ** 2) / np.sqrt(2 * np.pi)
    rows = []
    for p in _POWERS:
        integrand = 2.0 * w ** (2 * p + 1) * density
        rows.append(np.trapezoid(integrand, w, axis=1))
    return z, np.stack(rows)


def _moments(z):
    """`M_p(z)` for each of `_POWERS`, any array `z`: the table linearly
    interpolated, its asymptotic series above it, 0 below."""
    grid, table = _table()
    z = np.asarray(z, dtype=np.float64)
    place = (np.clip(z, -_REACH, _REACH) + _REACH) / _STEP
    index = np.minimum(place.astype(np.int64), len(grid) - 2)
    fraction = place - index
    below = table[:, index]  # every power's row at once
    moments = below + fraction * (table[:, index + 1] - below)
    above = z > _REACH
    if np.any(above):
        high = z[above]
        root, inverse = np.sqrt(high), 1.0 / (high * high)
        for moment, p in zip(moments, _POWERS):
            # E[(z + Z)^p] = z^p (1 + C(p, 2)/z² + 3 C(p, 4)/z⁴ + …) for large z.
            c2 = p * (p - 1) / 2
            c4 = p * (p - 1) * (p - 2) * (p - 3) / 24
            series = 1 + inverse * (c2 + 3 * c4 * inverse)
            moment[above] = _power(high, root, p) * series
    return list(moments)


def _power(x, root, p):
    """`x^p` for the half-integer or integer `p` of `_POWERS`, from `√x`."""
    whole = int(p)
    value = x**whole if whole else np.ones_like(x)
    return value * root if p != whole else value


def blurred_profile(depth, spread, radius):
    """The rim profile's three functions `(inside, depth, rim)` at samples of
    `depth` px inside the outline (any shape), each blurred by a Gaussian of
    `spread` px (broadcasting against `depth`; 0 gives them unblurred)."""
    t = np.asarray(depth, dtype=np.float64)
    s = np.broadcast_to(np.asarray(spread, dtype=np.float64), t.shape)
    sharp = s <= 0
    s_safe = np.where(sharp, 1.0, s)
    z = t / s_safe
    root = np.sqrt(s_safe)
    powers = [_power(s_safe, root, p) * m for p, m in zip(_POWERS, _moments(z))]
    inside = powers[0]
    linear = powers[2]
    rim = np.sqrt(2.0) * (powers[1] - powers[3] / (4 * radius)
                          - powers[4] / (32 * radius**2))
    positive = np.maximum(t, 0.0)
    return (
        np.where(sharp, (t > 0).astype(float), inside),
        np.where(sharp, positive, linear),
        np.where(sharp, np.sqrt(positive * np.maximum(2.0 - positive / radius, 0.0)),
                 rim),
    )
