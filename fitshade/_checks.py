"""Construction-time checks of values that cannot be right.

Objects are also built inside traced code (`jit`, `vmap`), where values are not
known: the checks run only on concrete values.
"""

import jax
import numpy as np


def concrete(value) -> np.ndarray | None:
    """`value` as a NumPy array, or None while it is being traced."""
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value)
    except jax.errors.TracerArrayConversionError:
        return None


def finite(value, what: str) -> None:
    x = concrete(value)
    if x is not None and not np.all(np.isfinite(x)):
        raise ValueError(f"{what} must be finite, got {_show(x)}")


def positive(value, what: str) -> None:
    x = concrete(value)
    if x is not None and not np.all(np.isfinite(x) & (x > 0)):
        raise ValueError(f"{what} must be a finite number > 0, got {_show(x)}")


def non_negative(value, what: str) -> None:
    x = concrete(value)
    if x is not None and not np.all(np.isfinite(x) & (x >= 0)):
        raise ValueError(f"{what} must be finite and >= 0, got {_show(x)}")


def direction(value, what: str) -> None:
    x = concrete(value)
    if x is None:
        return
    finite(x, what)
    length = np.linalg.norm(np.asarray(x, np.float64))
    if not length > 0 or not np.isfinite(np.float32(length)) or np.float32(
            length) == 0:
        raise ValueError(f"{what} must have a non-zero length, got {_show(x)}")


def image_array(image, what: str = "image") -> np.ndarray | jax.Array:
    """A floating-point image (float16 is widened to float32); other dtypes are a
    `TypeError` naming the dtype."""
    if isinstance(image, jax.Array):
        kind = image.dtype
    else:
        image = np.asarray(image)
        kind = image.dtype
    if not np.issubdtype(kind, np.floating):
        raise TypeError(f"{what} must hold linear floating-point values, got dtype "
                        f"{kind} (integer files: read them with "
                        f"fitshade.images.read_image)")
    if kind == np.float16:
        image = image.astype(np.float32)
    return image


def _show(x: np.ndarray) -> str:
    return str(x.tolist() if x.ndim else x.item())
