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
    # Normalising in float32 squares the components, and a squared length below
    # `_vectors.tiny` counts as zero there: the command line's own check.
    squared = np.sum(np.square(np.asarray(x, np.float64)))
    least, most = float(np.finfo(np.float32).tiny) ** 0.5, np.finfo(np.float32).max
    if not least <= squared <= most:
        raise ValueError(f"{what} {_show(x)} cannot be normalised in float32 (its "
                         f"squared length {squared:.3g} is outside "
                         f"[{least:.3g}, {most:.3g}]): scale it")


def whole_number(value, what: str, *, least: int | None = None) -> int:
    """`value` as an `int` (at least `least`, unless None): a `TypeError` for a
    float, a bool or anything else that is not a whole number, a `ValueError`
    below `least`."""
    if isinstance(value, bool | np.bool_) or not isinstance(value,
                                                             int | np.integer):
        raise TypeError(f"{what} must be a whole number (an int), got "
                        f"{value!r} of type {type(value).__name__}")
    if least is not None and value < least:
        raise ValueError(f"{what} must be at least {least}, got {value}")
    return int(value)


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


def fit_arguments(images, exclude, max_steps, *, batched: bool,
                  peaks: np.ndarray | None = None) -> None:
    """Refuse, at the call, the arguments of `fit` / `fit_batch` that cannot give a
    fit: a step limit that is not a whole number >= 1, an empty stack, an
    `exclude` that is not boolean, and an image with no pixel to fit (every one
    non-finite or excluded). `peaks`: `image_peaks` of the images, where known."""
    whole_number(max_steps, "max_steps", least=1)
    if batched and images.ndim >= 1 and images.shape[0] == 0:
        raise ValueError("images is an empty stack: nothing to fit")
    if exclude is not None:
        kind = getattr(exclude, "dtype", None) or np.asarray(exclude).dtype
        if not (np.issubdtype(kind, np.bool_) or np.issubdtype(kind, np.integer)):
            raise TypeError(f"exclude must be a boolean mask, got dtype {kind}")
    _some_pixel(images, exclude, batched, peaks)


def image_peaks(images, batched: bool) -> np.ndarray | None:
    """Per image of a host array `(H, W, 3)` (or a stack of them), its largest
    value, NaN where it holds a NaN: one pass over the pixels. None for an array
    of another shape or on a device."""
    if not isinstance(images, np.ndarray) or images.ndim != 3 + batched:
        return None
    if not batched:
        return np.array([images.max()]) if images.size else None
    return images.reshape(len(images), -1).max(axis=1) if images.size else None


def _some_pixel(images, exclude, batched: bool, peaks=None) -> None:
    """A `ValueError` for an image (of a stack: naming its index) that has no
    finite, not excluded pixel. Only for images on the host: only an image whose
    peak is not finite, or whose mask is all set, needs a look at its pixels."""
    if peaks is None:
        peaks = image_peaks(images, batched)
    if peaks is None:
        return
    mask = concrete(exclude) if exclude is not None else None
    if mask is not None and mask.shape != images.shape[:-1]:
        return  # the shape's own error comes later
    stack = images if batched else images[None]
    masks = (None if mask is None
             else (mask if batched else mask[None]).reshape(len(stack), -1))
    empty = (np.zeros(len(stack), bool) if masks is None
             else masks.astype(bool, copy=False).all(axis=1))
    for index in np.flatnonzero(~empty & ~np.isfinite(peaks)):
        usable = np.isfinite(stack[index]).all(axis=-1).ravel()
        if masks is not None:
            usable &= ~masks[index].astype(bool, copy=False)
        empty[index] = not usable.any()
    if empty.any():
        which = f"images[{np.flatnonzero(empty)[0]}]" if batched else "image"
        raise ValueError(f"{which} has no pixel to fit (every pixel is non-finite "
                         f"or excluded)")
