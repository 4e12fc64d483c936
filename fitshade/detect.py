"""Finding the sphere and the light in an image, for `--sphere auto` / `--light auto`.

NumPy only (the CLI runs this before JAX is imported). The sphere comes from its
silhouette: the background level is read off the image's border, the pixels that
differ from it form the sphere's mask, a robust circle fit (RANSAC, then least squares)
finds the outline among the mask's boundary points, and sub-pixel edge points along
rays from the centre refine it. Only the part of the outline that stands out from the
background enters the fit, so a sphere whose unlit side is as dark as the background
is still found from its lit arc; when too little of the outline is visible the answer
is an error, not a guess.

The light comes from the highlight (the mirror direction of its normal) or, without
a highlight, from the diffuse shading; `fit(..., free=Free(light=True))` refines it.
"""

import numpy as np

_RNG_SEED = 0  # RANSAC draws are seeded: the same image gives the same circle
_RANSAC_DRAWS = 400
_INLIER_PX = 1.0  # a boundary pixel within this of a circle lies on it
_MIN_ARC_DEGREES = 120  # less visible outline than this is too little to trust
_MIN_RADIUS = 4.0
_EDGE_TOLERANCE = 0.5  # how far (px) the circle may poke out of the image


class DetectionError(ValueError):
    """The image does not show a sphere (or its light) clearly; one-line message."""


def find_sphere(linear, *, coverage=None) -> tuple[float, float, float]:
    """The sphere's silhouette `(cx, cy, r)` in pixels (pixel centres at `j + 0.5`).

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image of one sphere on a uniform background (any
      colour; it is estimated from the image's border).
    - `coverage`: optional `(H, W)` alpha in [0, 1] (an RGBA file's alpha); when it
      shows a silhouette it is used instead of the colours.

    **Returns:**

    `(cx, cy, r)` as floats. On noiseless anti-aliased images the centre and radius
    are within a few tenths of a pixel.

    **Raises:**

    `DetectionError` when the image is too small or uniform, when no round outline
    stands out from the background, when too little of it is visible to tell, or when
    the sphere is not wholly inside the image.
    """
    image = _check_image(linear)
    height, width = image.shape[:2]
    signal, background, sigma = _signal(image, coverage)
    contrast = np.sqrt(np.sum((signal - background) ** 2, axis=-1))
    # |noise| of 3 channels has a median of about 1.54 sigma; 6 sigma is never noise.
    threshold = max(6 * sigma, 1e-3 * float(contrast.max()), 1e-7)
    if not np.any(contrast > threshold):
        raise DetectionError("no sphere found (nothing stands out from the background)")
    mask = _largest_component(contrast > threshold)
    points = _boundary_points(mask)
    if len(points) < 8:
        raise DetectionError("no sphere found (the object is only a few pixels)")
    circle = _ransac_circle(points, max(width, height))
    if circle is None:
        raise DetectionError("no round outline found in the image")
    for _ in range(3):
        inliers = _near_circle(points, circle, _INLIER_PX)
        circle = _geometric_fit(points[inliers], circle)
    if _arc_degrees(points[inliers], circle) < _MIN_ARC_DEGREES:
        raise DetectionError(
            "cannot tell the sphere's outline from the background (too little of "
            "it is visible); give --sphere CX,CY,R"
        )
    for _ in range(2):
        edges, weights, growth = _edge_points(
            signal - background, sigma, threshold, circle
        )
        # Inside a silhouette the level rises slowly (at most like sqrt(depth));
        # the fading edge of a highlight on a black sphere rises steeply, and has
        # no sharp edge to find.
        if growth > _MAX_GROWTH or len(edges) < 6:
            raise DetectionError(
                "cannot tell the sphere's outline from the background (only a "
                "highlight stands out); give --sphere CX,CY,R"
            )
        circle = _robust_fit(edges, circle, weights)
    _check_circle(circle, mask, width, height)
    cx, cy, r = circle
    return float(cx), float(cy), float(r)


def estimate_light(linear, sphere, *, clipped=None) -> tuple[float, float, float]:
    """A unit light direction `(x, y, z)` (eye space: +y up, +z to the viewer).

    From the highlight when there is a compact one: its normal `N_h` is the halfway
    vector of light and view for both Phong and Blinn, so `L = 2(N_h·V)N_h − V` with
    `V = (0, 0, 1)`. Otherwise from the diffuse shading, a least-squares fit of
    `a + b N·L` over the lit pixels. The estimate is a start for the fit to refine.

    **Arguments:**

    - `linear`: `(H, W, 3)` linear image.
    - `sphere`: `(cx, cy, r)` in pixels.
    - `clipped`: optional `(H, W)` bool mask of saturated pixels: left out of the
      shading fit, and counted as the brightest part of the highlight.

    **Raises:**

    `DetectionError` when the sphere shows neither shading nor a highlight.
    """
    image = _check_image(linear)
    cx, cy, r = (float(value) for value in sphere)
    height, width = image.shape[:2]
    x = (np.arange(width) + 0.5 - cx) / r
    y = (cy - (np.arange(height) + 0.5)) / r
    u, v = np.meshgrid(x, y)
    inside = u * u + v * v < (1 - 1.5 / r) ** 2
    if np.count_nonzero(inside) < 16:
        raise DetectionError("the sphere is too small to estimate the light from")
    normal = np.stack([u, v, np.sqrt(np.maximum(1 - u * u - v * v, 0))], axis=-1)
    level = image.mean(axis=-1)
    saturated = inside & (False if clipped is None else np.asarray(clipped, bool))
    usable = inside & ~saturated
    highlight = _highlight_light(level, normal, inside, usable, saturated)
    if highlight is not None:
        return highlight
    diffuse = _diffuse_light(level[usable], normal[usable])
    if diffuse is None:
        raise DetectionError(
            "cannot estimate the light direction (no highlight or shading on the "
            "sphere); give --light X,Y,Z"
        )
    return diffuse


# ------------------------------------------------------------------------ helpers


def _check_image(linear) -> np.ndarray:
    image = np.asarray(linear, dtype=np.float64)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    if image.ndim != 3 or image.shape[-1] != 3:
        raise DetectionError(f"expected an (H, W, 3) image, got shape {image.shape}")
    height, width = image.shape[:2]
    if min(height, width) < 8:
        raise DetectionError(f"image is too small to hold a sphere ({width}x{height})")
    if not np.all(np.isfinite(image)):
        raise DetectionError("image contains NaN or inf")
    return image


def _signal(image, coverage):
    """`(signal, background, sigma)`: what separates sphere from background.

    The colours, with the background's colour and noise read off the image's border;
    or the alpha channel when it shows a silhouette.
    """
    if coverage is not None:
        alpha = np.clip(np.asarray(coverage, dtype=np.float64), 0, 1)
        # An opaque alpha channel says nothing about the silhouette.
        if alpha.shape == image.shape[:2] and np.any(alpha < 0.5):
            return alpha[..., None], np.zeros(1), 0.0
    frame = np.concatenate(
        [image[:2].reshape(-1, 3), image[-2:].reshape(-1, 3),
         image[:, :2].reshape(-1, 3), image[:, -2:].reshape(-1, 3)]
    )
    background = np.median(frame, axis=0)
    border = np.sqrt(np.sum((frame - background) ** 2, axis=-1))
    return image, background, float(np.median(border)) / 1.54


def _largest_component(mask) -> np.ndarray:
    """The largest 4-connected region of `mask`, by union-find over row runs."""
    runs = []  # (row, start, stop)
    by_row: list[list[int]] = []
    for i, row in enumerate(mask):
        padded = np.concatenate([[False], row, [False]])
        changes = np.flatnonzero(padded[1:] != padded[:-1])
        by_row.append(list(range(len(runs), len(runs) + len(changes) // 2)))
        runs.extend((i, a, b) for a, b in zip(changes[::2], changes[1::2]))
    parent = list(range(len(runs)))

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for i in range(1, len(by_row)):
        # Both rows' runs are sorted: walk them together, joining overlaps.
        above, here = by_row[i - 1], by_row[i]
        p = q = 0
        while p < len(above) and q < len(here):
            _, pa, pb = runs[above[p]]
            _, a, b = runs[here[q]]
            if pa < b and a < pb:
                parent[root(here[q])] = root(above[p])
            if pb < b:
                p += 1
            else:
                q += 1
    sizes: dict[int, int] = {}
    for k, (_, a, b) in enumerate(runs):
        top = root(k)
        sizes[top] = sizes.get(top, 0) + b - a
    best = max(sizes, key=sizes.get)
    out = np.zeros_like(mask)
    for k, (i, a, b) in enumerate(runs):
        if root(k) == best:
            out[i, a:b] = True
    return out


def _boundary_points(mask) -> np.ndarray:
    """Centres `(x, y)` of mask pixels next to a non-mask pixel inside the image."""
    outside = ~mask
    edge = np.zeros_like(mask)
    edge[1:] |= outside[:-1]
    edge[:-1] |= outside[1:]
    edge[:, 1:] |= outside[:, :-1]
    edge[:, :-1] |= outside[:, 1:]
    rows, cols = np.nonzero(mask & edge)
    return np.stack([cols + 0.5, rows + 0.5], axis=-1)


def _circles_through(a, b, c):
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


def _ransac_circle(points, size):
    rng = np.random.default_rng(_RNG_SEED)
    best, best_count = None, 0
    for _ in range(4):  # draws in blocks, so that memory stays small
        picks = rng.integers(0, len(points), size=(_RANSAC_DRAWS // 4, 3))
        ux, uy, r = _circles_through(*(points[picks[:, k]] for k in range(3)))
        plausible = (r >= _MIN_RADIUS) & (r <= size)
        for k in np.flatnonzero(plausible):
            count = np.count_nonzero(
                np.abs(np.hypot(points[:, 0] - ux[k], points[:, 1] - uy[k]) - r[k])
                < _INLIER_PX
            )
            if count > best_count:
                best, best_count = (ux[k], uy[k], r[k]), count
    return None if best_count < 8 else np.array(best)


def _near_circle(points, circle, tolerance):
    cx, cy, r = circle
    return np.abs(np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r) < tolerance


def _geometric_fit(points, circle, weights=None):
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


def _robust_fit(points, circle, weights=None):
    """`_geometric_fit` that drops points far from the consensus (3 MAD, ≥ 0.1 px)."""
    keep = np.ones(len(points), bool)
    w = np.ones(len(points)) if weights is None else weights
    for _ in range(3):
        circle = _geometric_fit(points[keep], circle, w[keep])
        cx, cy, r = circle
        residual = np.hypot(points[:, 0] - cx, points[:, 1] - cy) - r
        spread = 1.4826 * np.median(np.abs(residual[keep] - np.median(residual[keep])))
        keep = np.abs(residual) < max(3 * spread, 0.1)
        if np.count_nonzero(keep) < 8:
            break
    return circle


def _arc_degrees(points, circle) -> float:
    """How much of the outline (degrees, in 10° bins) the points cover."""
    cx, cy, _ = circle
    angles = np.degrees(np.arctan2(points[:, 1] - cy, points[:, 0] - cx)) % 360
    counts = np.bincount((angles // 10).astype(int), minlength=36)
    # A bin counts when it holds a fair share of points, not one stray.
    expected = len(points) / 36
    return 10.0 * np.count_nonzero(counts >= max(2, 0.2 * expected))


def _bilinear(image, x, y):
    """`image` sampled at pixel coordinates `(x, y)` (centres at `j + 0.5`)."""
    height, width = image.shape[:2]
    fx = np.clip(x - 0.5, 0, width - 1)
    fy = np.clip(y - 0.5, 0, height - 1)
    j0 = np.minimum(np.floor(fx).astype(int), width - 2)
    i0 = np.minimum(np.floor(fy).astype(int), height - 2)
    tx, ty = fx - j0, fy - i0
    if image.ndim == 3:
        tx, ty = tx[..., None], ty[..., None]
    top = image[i0, j0] * (1 - tx) + image[i0, j0 + 1] * tx
    bottom = image[i0 + 1, j0] * (1 - tx) + image[i0 + 1, j0 + 1] * tx
    return top * (1 - ty) + bottom * ty


_STEP = 0.125
_OFFSETS = np.arange(-6.0, 3.0 + _STEP / 2, _STEP)  # along a ray, from the outline
_DEPTHS = np.array([1.5, 2.5, 3.5, 4.5])  # where the level inside the edge is read
_RAYS_PER_SECTOR = 8  # rays about 1 px apart, averaged in sectors against noise
# The level 4.5 px inside a silhouette over that 1.5 px inside: sqrt(3) for a dark
# rim; far more only for something that fades out smoothly, like a highlight.
_MAX_GROWTH = 4.0


def _edge_points(signal, sigma, threshold, circle):
    """Sub-pixel outline points: where the profile across the edge, averaged over a
    short sector of rays from the centre, falls to the value a half-covered pixel
    would have.

    The profile is the signal's component along the sector's own colour difference
    from the background, so noise averages out instead of adding up. The level next
    to the edge is not constant: near the rim `N·L` goes like `a + b·sqrt(depth)`.
    That model, fitted to the levels one to five pixels in, gives the value of a
    half-covered pixel, `a/2 + b·(2/3)·0.5**1.5`. Sectors where the sphere does not
    stand out from the background give no point.

    **Returns:**

    `(points (n, 2), weights (n,), growth)`, `growth` the median over the
    visible sectors of the level 4.5 px inside the edge over that 1.5 px inside.
    """
    cx, cy, r = circle
    sectors = max(16, int(2 * np.pi * r / _RAYS_PER_SECTOR))
    count = sectors * _RAYS_PER_SECTOR
    angles = (np.arange(count) + 0.5) * (2 * np.pi / count)
    dx, dy = np.cos(angles), np.sin(angles)
    radii = np.concatenate([r + _OFFSETS, r - _DEPTHS])
    xs = cx + dx[:, None] * radii
    ys = cy + dy[:, None] * radii
    height, width = signal.shape[:2]
    within = (xs > 0.5) & (xs < width - 0.5) & (ys > 0.5) & (ys < height - 0.5)
    within = np.all(within.reshape(sectors, -1), axis=1)
    samples = _bilinear(signal, xs, ys)  # (rays, radii, channels)
    samples = samples.reshape(sectors, _RAYS_PER_SECTOR, len(radii), -1).mean(axis=1)
    inner = samples[:, len(_OFFSETS):]  # (sectors, depths, channels)
    direction = inner.mean(axis=1)
    norm = np.linalg.norm(direction, axis=-1, keepdims=True)
    direction = direction / np.maximum(norm, 1e-30)
    profile = np.einsum("soc,sc->so", samples[:, : len(_OFFSETS)], direction)
    levels = np.einsum("sdc,sc->sd", inner, direction)
    basis = np.stack([np.ones_like(_DEPTHS), np.sqrt(_DEPTHS)], axis=-1)
    coef = np.linalg.lstsq(basis, levels.T, rcond=None)[0]  # (2, sectors)
    half = 0.5 * coef[0] + (2 / 3) * 0.5**1.5 * coef[1]
    noise = sigma / np.sqrt(_RAYS_PER_SECTOR)
    visible = within & (half > max(4 * noise, 0.5 * threshold))
    level = profile - half[:, None]
    start = np.searchsorted(_OFFSETS, -1.5)
    mid = (np.arange(sectors) + 0.5) * (2 * np.pi / sectors)
    points, strength = [], []
    for k in np.flatnonzero(visible):
        row = level[k, start:]
        below = np.flatnonzero(row <= 0)
        if below.size == 0 or below[0] == 0:
            continue
        m = below[0]
        a, b = row[m - 1], row[m]
        offset = _OFFSETS[start + m - 1] + _STEP * a / (a - b)
        if abs(offset) > 2:
            continue
        rho = r + offset
        points.append((cx + np.cos(mid[k]) * rho, cy + np.sin(mid[k]) * rho))
        strength.append(half[k])
    # Where the rim fades into the background (near the terminator) the profile
    # model holds least: such points count less, the faintest not at all.
    strength = np.asarray(strength) / max(strength, default=1.0)
    use = strength > 0.05
    points = np.asarray(points).reshape(-1, 2)[use]
    ratio = levels[visible, -1] / np.maximum(levels[visible, 0], 1e-30)
    growth = float(np.median(ratio)) if ratio.size else 1.0
    return points, np.minimum(strength[use] / 0.5, 1.0), growth


def _check_circle(circle, mask, width, height):
    cx, cy, r = circle
    if not np.all(np.isfinite(circle)) or r < _MIN_RADIUS:
        raise DetectionError("no sphere found (no round outline of 4 px or more)")
    tol = _EDGE_TOLERANCE
    if cx - r < -tol or cy - r < -tol or cx + r > width + tol or cy + r > height + tol:
        raise DetectionError(
            f"the sphere (centre {cx:.1f},{cy:.1f}, radius {r:.1f}) is not wholly "
            f"inside the {width}x{height} image"
        )
    rows, cols = np.nonzero(mask)
    outside = np.hypot(cols + 0.5 - cx, rows + 0.5 - cy) > r + 2
    if np.count_nonzero(outside) > 0.02 * np.pi * r * r:
        raise DetectionError(
            "no sphere found (the object is not round: much of it lies outside "
            "the best circle)"
        )


def _highlight_light(level, normal, inside, usable, clipped):
    """The light from a compact highlight, or None when there is none."""
    diffuse = _diffuse_fit(level[usable], normal[usable])
    excess = np.where(inside, level, 0.0)
    if diffuse is not None:
        a, g = diffuse
        excess = np.where(inside, level - a - np.maximum(normal @ g, 0), 0.0)
    excess = np.where(clipped, max(float(excess.max()), 0.0), excess)
    peak = float(excess.max())
    centre = np.median(excess[inside])
    spread = 1.4826 * float(np.median(np.abs(excess[inside] - centre)))
    lift = peak - centre  # a highlight stands out from the sphere's typical level
    if lift <= 0 or lift < 10 * spread or lift < 0.02 * float(level[inside].max()):
        return None
    weight = np.where(inside, np.maximum(excess - centre - 0.5 * lift, 0), 0)
    n = np.tensordot(weight, normal, axes=([0, 1], [0, 1]))
    n = n / np.linalg.norm(n)
    # A half-maximum blob wider than about 30 degrees is no sharp highlight: the
    # lit-side truncation would bias its centroid.
    cos_spread = np.sum(weight * (normal @ n)) / np.sum(weight)
    if cos_spread < np.cos(np.radians(30)) and diffuse is not None:
        return None
    light = 2 * n[2] * n - np.array([0.0, 0.0, 1.0])
    return tuple(float(c) for c in light / np.linalg.norm(light))


def _diffuse_fit(level, normal):
    """`(a, g)` with `level ≈ a + max(N·g, 0)` over the lit pixels, or None.

    Iterated: the lit pixels are those with `N·g` clearly positive, and pixels far
    above the fit (a highlight) are dropped.
    """
    if level.size < 16:
        return None
    keep = level > np.percentile(level, 10)
    g = None
    for _ in range(6):
        if np.count_nonzero(keep) < 16:
            return None
        basis = np.concatenate([np.ones((np.count_nonzero(keep), 1)), normal[keep]],
                               axis=1)
        coef = np.linalg.lstsq(basis, level[keep], rcond=None)[0]
        a, g = coef[0], coef[1:]
        strength = np.linalg.norm(g)
        if not strength > 0:
            return None
        cos = normal @ (g / strength)
        residual = level - a - normal @ g
        spread = 1.4826 * np.median(np.abs(residual[keep]))
        keep = (cos > 0.1) & (residual < 3 * spread + 1e-9)
    return a, g


def _diffuse_light(level, normal):
    fit = _diffuse_fit(level, normal)
    if fit is None:
        return None
    a, g = fit
    strength = float(np.linalg.norm(g))
    # Shading must stand out from the level's spread for the direction to mean much.
    if strength < 1e-6 or strength < 0.02 * max(float(np.max(np.abs(level))), 1e-12):
        return None
    return tuple(float(c) for c in g / strength)
