"""How the nine colours follow from the free ones, as values a compiled fit takes.

The nine colours, ordered `(ambient rgb, diffuse rgb, specular rgb)`, are
`tie @ z + fixed * init`, `z` the free colours. For a separable fit the map is
*padded*: nine columns, column `j` standing for colour `j` (a grey block uses the
column of its red channel for all three), `used` marking the columns in play. Its
arrays are traced, so that every `Free` of one light setting runs one compiled
program. The joint fit (colours among the solver's parameters) keeps the compact
map, one column per free colour.
"""

import equinox as eqx
import numpy as np

from .._custom_types import Array

_BLOCKS = ("ambient", "diffuse", "specular")


class ColourMap(eqx.Module):
    """`tie (9, m)`, `fixed (9,)`, `used (m,)`, and per basis (ambient, diffuse,
    specular) whether its colours are free (`free_bases`) or held (`fixed_bases`).
    `per_channel`: no grey colour ties the channels, so the colour systems fall
    apart into one per channel."""

    tie: Array
    fixed: Array
    used: Array
    free_bases: Array
    fixed_bases: Array
    per_channel: bool = eqx.field(static=True)


def colour_map_of(free, padded: bool, per_channel: bool = True) -> ColourMap:
    """`free`'s colour map as host arrays: padded (separable fits) or compact.
    `per_channel=False` takes the general path even without a grey colour, so
    that fits with and without one share a program."""
    kinds = [getattr(free, block) for block in _BLOCKS]
    if padded:
        tie, fixed = np.zeros((9, 9)), np.zeros(9)
        for b, kind in enumerate(kinds):
            rows = slice(3 * b, 3 * b + 3)
            if kind == "rgb":
                tie[rows, rows] = np.eye(3)
            elif kind == "grey":
                tie[rows, 3 * b] = 1
            elif kind == "fixed":
                fixed[rows] = 1
        used = np.any(tie != 0, axis=0)
    else:
        tie, fixed = free.colour_map()
        used = np.ones(tie.shape[1], bool)
    return ColourMap(
        tie=tie.astype(np.float32), fixed=fixed.astype(np.float32), used=used,
        free_bases=np.array([k in ("rgb", "grey") for k in kinds]),
        fixed_bases=np.array([k == "fixed" for k in kinds]),
        per_channel=per_channel and "grey" not in kinds)
