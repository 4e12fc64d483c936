"""Moving host arrays onto the device."""

import jax
import numpy as np


def on_device(x, dtype=None):
    """`x` as a JAX array: host arrays are cast by NumPy and copied over, as
    `jnp.asarray` of a NumPy array compiles a copy (or a cast) per new shape, which
    a new process pays for on every shape."""
    if isinstance(x, jax.Array):
        return x if dtype is None or x.dtype == dtype else x.astype(dtype)
    return jax.device_put(np.asarray(x, dtype))
