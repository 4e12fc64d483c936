"""Circles through edge points: RANSAC, then least squares on the distances."""

import numpy as np

RNG_SEED = 0  # RANSAC draws are seeded: the same image gives the same circle
RANSAC_DRAWS = 400
INLIER_PX = 1.0  # a boundary pixel within this of a circle lies on it
MIN_RADIUS = 4.0

def circles_through(a, b, c):
    """Circles through point triples, arrays `(n, 2)`; radius inf when collinear."""
    ax, ay = a[:, 0], a[:, 1]
    bx, by = b[:, 0], b[:, 1]
    qx, qy = c[:, 0], c[:, 1]
    d = 2 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
    safe = np.where(np.abs(d) > 1e-9, d, 1.0)
    a2, b2, c2 = ax**2 + ay**2, bx**2 + by**2, qx**2 + qy**2
    ux = (a2 * (by - qy) + b2 * (qy - ay) + c2 * (ay - by)) / safe
    uy = (a2 * (qx - bx) + b2 * (ax - qx) + c2 * (bx - ax)) / safe
    r = np.where(np.abs(d) > 1e-9, np.hypot(ax - ux, ay - uy), np.inf)
    return ux, uy, r


def ransac_circle(points, size):
    rng = np.random.default_rng(RNG_SEED)
    best, best_count = None, 0
    for _ in range(4):  # draws in blocks, so that memory stays small
        picks = rng.integers(0, len(points), size=(RANSAC_DRAWS // 4, 3))
        ux, uy, r = circles_through(*(points[picks[:, k]] for k in range(3)))
        plausible = (r >= MIN_RADIUS) & (r <= size)
        for k in np.flatnonzero(plausible):
            count = np.count_nonzero(
                np.abs(np.hypot(points[:, 0] - ux[k], points[:, 1] - uy[k]) - r[k])
                < INLIER_PX
            )
            if count > best_count:
                best, best_count = (ux[k], uy[k], r[k]), count
    return None if best_count < 8 else np.array(best)


def near_circle(points, circle, tolerance):
    cx, cy, r = circle
    return np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r) < tolerance


def geometric_fit(points, circle, weights=None):
    """Least-squares circle (distances to the outline), Gauss-Newton from `circle`."""
    circle = np.asarray(circle, dtype=np.float64)
    w = np.ones(len(points)) if weights is None else weights
    for _ in range(10):
        dx = points[:, 0] - circle[0]
        dy = points[:, 1] - circle[1]
        dist = np.maximum(np.hypot(dx, dy), 1e-12)
        residual = dist - circle[2]
        jac = np.stack([-dx / dist, -dy / dist, -np.ones_like(dist)], axis=-1)
        step, *_ = np.linalg.lstsq(jac * w[:, None], -residual * w, rcond=None)
        circle = circle + step
        if np.max(np.abs(step)) < 1e-6:
            break
    return circle


def robust_fit(points, circle, weights=None):
    """`geometric_fit` that drops points far from the consensus (3 MAD, ≥ 0.1 px)."""
    keep = np.ones(len(points), bool)
    w = np.ones(len(points)) if weights is None else weights
    for _ in range(3):
        circle = geometric_fit(points[keep], circle, w[keep])
        keep = consensus(points, circle, keep)
        if np.count_nonzero(keep) < 8:
            break
    return circle


def consensus(points, circle, keep=None):
    """The points within 3 MAD (≥ 0.1 px) of `circle`, the MAD over `keep`."""
    cx, cy, r = circle
    residual = np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r
    kept = residual if keep is None else residual[keep]
    spread = 1.4826 * np.median(np.abs(kept - np.median(kept)))
    return np.abs(residual) < max(3 * spread, 0.1)


def arc_degrees(points, circle) -> float:
    """How much of the outline (degrees, in 10° bins) the points cover."""
    cx, cy, _ = circle
    angles = np.degrees(np.arctan2(points[:, 1] - cy, points[:, 0] - cx)) % 360
    counts = np.bincount((angles // 10).astype(int), minlength=36)
    # A bin counts when it holds a fair share of points, not one stray.
    expected = len(points) / 36
    return 10.0 * np.count_nonzero(counts >= max(2, 0.2 * expected))



def circle_covariance(points, circle, weights=None):
    """The covariance `(3, 3)` of a least-squares circle `(cx, cy, r)` through
    `points`, from its residuals: `s² (JᵀWJ)⁻¹`, `s²` the weighted residual
    variance on `n − 3` degrees of freedom. (What the residuals show: an edge
    offset the circle absorbs, the same all round or varying as the cosine of
    the angle, is not among them; `sphere.EDGE_BIAS_PX` adds it.)"""
    w = np.ones(len(points)) if weights is None else np.asarray(weights, float)
    dx = points[:, 0] - circle[0]
    dy = points[:, 1] - circle[1]
    dist = np.maximum(np.hypot(dx, dy), 1e-12)
    residual = dist - circle[2]
    jac = np.stack([-dx / dist, -dy / dist, -np.ones_like(dist)], axis=-1)
    s2 = np.sum(w * w * residual**2) / max(len(points) - 3, 1)
    weighted = jac * w[:, None]
    return s2 * np.linalg.pinv(weighted.T @ weighted)
