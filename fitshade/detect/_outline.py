"""A sphere's outline in the image as `estimate_supersample` reads it: the
orthographic camera's circle or the pinhole camera's ellipse, as a signed depth
(px inside) of any image point, moved by a small shift of its own.

The shift `(δx, δy, δr)` moves the outline by `(δx, δy)` and out by `δr`: for a
circle exactly a change of its centre and radius; for an ellipse, to first order,
what a small change of the sphere's centre does to it near the outline.
"""

from typing import NamedTuple

import numpy as np

from . import _cone


class Outline(NamedTuple):
    """`kind` "circle" with `shape` `(cx, cy, r)`, or "cone" with `shape` the cone
    `w` and `frame` `(width, height, f)`; `centre` and `radius` are a circle about
    the outline (its own, or the ellipse's bounding one), for grouping pixels by
    angle and for the shading profile's curvature."""

    kind: str
    shape: np.ndarray
    frame: tuple
    centre: np.ndarray
    radius: float
    shift: np.ndarray = np.zeros(3)

    def depth(self, x, y) -> np.ndarray:
        """How far (px) the points `(x, y)` lie inside the outline."""
        return self._depth_and_normal(x, y)[0]

    def normal(self, x, y) -> np.ndarray:
        """The outward unit normal `(..., 2)` of the outline through `(x, y)`."""
        return self._depth_and_normal(x, y)[1]

    def moved(self, step) -> "Outline":
        return self._replace(shift=self.shift + np.asarray(step, dtype=np.float64))

    def _depth_and_normal(self, x, y):
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64) - self.shift[0],
                                   np.asarray(y, dtype=np.float64) - self.shift[1])
        if self.kind == "circle":
            cx, cy, r = self.shape
            dx, dy = x - cx, y - cy
            distance = np.maximum(np.hypot(dx, dy), 1e-12)
            depth = r - np.hypot(dx, dy)
            normal = np.stack([dx / distance, dy / distance], axis=-1)
        else:
            depth, normal = _cone.depth_and_normal(x, y, *self.frame, self.shape)
        return depth + self.shift[2], normal


def circle(sphere) -> Outline:
    """The orthographic camera's outline `(cx, cy, r)`."""
    shape = np.asarray(sphere, dtype=np.float64)
    return Outline("circle", shape, (), shape[:2], float(shape[2]))


def pinhole(width: int, height: int, fov: float, centre) -> Outline:
    """The pinhole camera's outline of the unit sphere at eye-space `centre`."""
    f = _cone.focal_length(width, fov)
    w = _cone.cone_of(centre)
    cx, cy, r = _cone.bounding_circle(w, width, height, f)
    return Outline("cone", w, (width, height, f), np.array([cx, cy]), r)
