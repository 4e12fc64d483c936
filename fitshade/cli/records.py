"""A fit's result as a JSON record (`fit --json`, `-o`) and as a text summary.

The record's fields are a contract (see DESIGN.md): names and meanings do not
change. Floats are rounded to float32 precision; NaN and inf become null.
"""

import math

import numpy as np

from .errors import escaped


def json_float(value, digits=7):
    """A JSON-ready float at float32 precision; None for NaN and inf."""
    value = float(value)
    return float(f"{value:.{digits}g}") if math.isfinite(value) else None


def fmt(values, digits=3) -> str:
    """Numbers as `a,b,c` with `digits` decimals ("nan" for a missing one)."""
    return ",".join(num(v, f".{digits}f") for v in values)


def num(value, spec) -> str:
    """`format(value, spec)`, and "nan" for a missing (non-finite) value."""
    return "nan" if value is None else format(value, spec)


def json_name(path: str) -> str:
    """A file name for a record: the bytes of a name that is not UTF-8 (decoded
    by Python as lone surrogates, which no JSON reader takes) written as the error
    messages write them (`\\udcff`)."""
    return "".join(repr(c)[1:-1] if "\ud800" <= c <= "\udfff" else c
                   for c in path)


def fit_record(prepared, result, args, seconds) -> dict:
    """The JSON record of one image's fit.

    `result` is a `FitResult` of one image (NumPy or JAX leaves); `prepared` is
    the image's `PreparedImage`.
    """
    import jax

    batched = jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[None], result)
    return fit_records([prepared], batched, args, [seconds])[0]


def fit_records(prepared, results, args, seconds) -> list[dict]:
    """The JSON records of a group's fits, one per image of `prepared`, in order.

    `results` is a `FitResult` whose leaves are NumPy arrays with a leading axis
    of `len(prepared)`; `seconds` holds each image's time. Each field is turned
    into Python numbers once for the group (a record per image in NumPy scalars
    would cost more than a small image's fit).
    """
    count = len(prepared)
    material, stderr = results.material, results.stderr

    def vectors(values):
        return _rounded(np.asarray(values, np.float64).reshape(count, -1))

    def scalars(values):
        return [row[0] for row in vectors(values)]

    def plain(values, kind):
        return [kind(v) for v in np.asarray(values).reshape(count).tolist()]

    # A point light's direction differs from pixel to pixel: the record gives it
    # at the sphere's centre.
    light = np.array([p.light if p.light_position is not None else fitted_light
                      for p, fitted_light in zip(
                          prepared, np.asarray(results.light).reshape(count, 3))],
                     dtype=np.float64)
    light /= np.linalg.norm(light, axis=-1, keepdims=True)
    # Each field for the whole group, in the record's order.
    fields = dict(
        alpha=scalars(material.alpha), alpha_stderr=scalars(stderr.alpha),
        specular=vectors(material.specular), diffuse=vectors(material.diffuse),
        ambient=vectors(material.ambient), light=vectors(light),
        rms=scalars(results.rms), noise=scalars(results.noise),
        misfit=scalars(results.misfit), adequate=plain(results.adequate, bool),
        supersample=plain(results.supersample, int),
        blur=[round(v, 6) for v in plain(results.blur, float)],
        converged=plain(results.converged, bool),
        identifiable=plain(results.identifiable, bool),
        reason=_reasons(results.reason, count),
        steps=plain(results.steps, int),
        specular_stderr=vectors(stderr.specular),
        diffuse_stderr=vectors(stderr.diffuse),
        ambient_stderr=vectors(stderr.ambient), pixels=plain(results.pixels, int),
        clipped=plain(results.clipped, int),
        alpha_lower_bound=scalars(results.alpha_lower_bound),
    )
    camera = camera_record(args.fov)
    records = []
    for k, image in enumerate(prepared):
        value = {name: column[k] for name, column in fields.items()}
        records.append({
            "image": json_name(image.path),
            "model": args.model,
            **{name: value[name] for name in (
                "alpha", "alpha_stderr", "specular", "diffuse", "ambient", "light")},
            "sphere": [json_float(v) for v in image.sphere],
            "colorspace": image.loaded.colorspace,
            **{name: value[name] for name in (
                "rms", "noise", "misfit", "adequate", "supersample", "blur",
                "converged",
                "identifiable", "reason")},
            "solver": args.solver,
            "steps": value["steps"],
            "seconds": round(seconds[k], 3),
            **{name: value[name] for name in (
                "specular_stderr", "diffuse_stderr", "ambient_stderr", "pixels")},
            "clipped": value["clipped"],
            "alpha_lower_bound": value["alpha_lower_bound"],
            "light_auto": args.light == "auto",
            "sphere_auto": args.sphere == "auto",
            "camera": dict(camera),
            "sphere_centre": vector_or_none(image.centre),
            "light_position": vector_or_none(image.light_position),
        })
    if args.model in MICROFACET_NAMES:
        records = [microfacet_record(r) for r in records]
    return records


MICROFACET_NAMES = ("ggx", "beckmann")


def microfacet_record(record: dict) -> dict:
    """A record of a microfacet fit: the engine's exponent `alpha = 1/m²` as the
    roughness `m` (`roughness`, `roughness_stderr` to first order, and
    `roughness_upper_bound` for `alpha_lower_bound`), in the same places."""
    out = {}
    alpha, stderr = record["alpha"], record["alpha_stderr"]
    for name, value in record.items():
        if name == "alpha":
            out["roughness"] = None if alpha is None else json_float(alpha ** -0.5)
        elif name == "alpha_stderr":
            out["roughness_stderr"] = (
                None if alpha is None or stderr is None
                else json_float(0.5 * alpha ** -0.5 * stderr / alpha))
        elif name == "alpha_lower_bound":
            out["roughness_upper_bound"] = (None if value is None
                                            else json_float(value ** -0.5))
        else:
            out[name] = value
    return out


def _reasons(reason, count: int) -> list[str]:
    """The `reason` names of a group's fits."""
    from ..verdict import reason_name

    names = reason_name(reason)
    return [names] * count if isinstance(names, str) else names


def _rounded(values: np.ndarray) -> list[list]:
    """Rows of `json_float`s from a float64 `(N, M)` array."""
    return [[json_float(v) for v in row] for row in values.tolist()]


def camera_record(fov) -> dict:
    """The JSON record's `camera`: the orthographic camera, or the pinhole
    camera's horizontal field of view in degrees."""
    if fov is None:
        return {"kind": "orthographic"}
    return {"kind": "pinhole", "fov": json_float(fov)}


def vector_or_none(values):
    """`[x, y, z]` ready for JSON, or None."""
    return None if values is None else [json_float(v) for v in values]


def fitted(record) -> bool:
    """Converged, with an identifiable alpha (else the exit status is 3)."""
    return record["converged"] and record["identifiable"]


def summary(record) -> str:
    """A few lines of text for one record."""
    status = _status(record)
    parameter = "roughness" if "roughness" in record else "alpha"
    stderr = record[f"{parameter}_stderr"]
    spread = f" +/- {stderr:.3g}" if stderr is not None else ""
    light = "fitted" if record["light_auto"] else "given"
    sphere = "found" if record["sphere_auto"] else "given"
    chosen = ""
    if "selection" in record:
        selection = record["selection"]
        chosen = (f"\n  chosen by {selection['criterion'].upper()}: "
                  f"{selection['reason']}")
    return (
        f"{escaped(record['image'])}: {record['model']} {parameter} "
        f"{num(record[parameter], '.4g')}{spread}, "
        f"{status} ({record['steps']} steps, {record['seconds']:.2f} s)\n"
        f"  specular {fmt(record['specular'])}  diffuse {fmt(record['diffuse'])}  "
        f"ambient {fmt(record['ambient'])}\n"
        f"  {_lighting(record, light)}  {_placing(record, sphere)}  "
        f"rms {num(record['rms'], '.3g')}  "
        f"{record['colorspace']}, {record['pixels']} pixels"
        + (f", {record['clipped']} clipped" if record["clipped"] else "")
        + _inadequate(record)
        + chosen
    )


# The text summary's words for each `reason` (JSON's `reason`).
_STATUS = {
    "converged": "converged",
    "not_identifiable": "alpha NOT IDENTIFIABLE (no highlight stands out)",
    "solver_failed": "NOT CONVERGED: the solver did not succeed",
    "not_stationary": "NOT CONVERGED: not at a stationary point",
    "sampling_dependent": "NOT CONVERGED: alpha hangs on the assumed pixel sampling",
    "imprecise": "NOT CONVERGED: alpha is imprecise (3 standard errors over 5 %)",
    # The command's own check of a given --sphere against the image's outline.
    "sphere_mismatch": "NOT CONVERGED: the given sphere disagrees with the outline",
}


def _status(record) -> str:
    bound = record.get("alpha_lower_bound")
    if record.get("roughness_upper_bound") is not None:
        return (f"roughness NOT IDENTIFIABLE: the highlight is narrower than the "
                f"image resolves (its pixels and blur), roughness <= "
                f"{num(record['roughness_upper_bound'], '.3g')}")
    if bound is not None:
        return (f"alpha NOT IDENTIFIABLE: the highlight is narrower than the image "
                f"resolves (its pixels and blur), alpha >= {num(bound, '.3g')}; a "
                f"larger image of the sphere, or a shorter exposure, would tell more")
    reason = record.get("reason")
    if reason in _STATUS:
        return _STATUS[reason]
    if not record["identifiable"]:
        return _STATUS["not_identifiable"]
    return "converged" if record["converged"] else "NOT CONVERGED"


def _lighting(record, how) -> str:
    if record.get("light_position") is not None:
        return f"point light at {fmt(record['light_position'], 2)} (given)"
    return f"light {fmt(record['light'])} ({how})"


def _placing(record, how) -> str:
    """The camera and where the sphere is."""
    camera = record.get("camera") or {"kind": "orthographic"}
    if camera["kind"] == "pinhole":
        return (f"pinhole camera fov {num(camera['fov'], 'g')} deg, sphere centre "
                f"{fmt(record['sphere_centre'], 3)} ({how})")
    return f"orthographic camera, sphere {fmt(record['sphere'], 2)} ({how})"


def _inadequate(record) -> str:
    """One line when the model does not explain the image to within its noise."""
    if record["adequate"]:
        return ""
    return (f"\n  the model leaves {num(record['misfit'], '.3g')}x the image's noise "
            f"(rms {num(record['rms'], '.3g')}, noise {num(record['noise'], '.3g')}): "
            f"usually another reflectance model, a wrong sphere or light, or a "
            f"background that is not uniform")


def joint_record(prepared, result, args, seconds: float) -> dict:
    """The one JSON record of `fit --joint`: the shared material of the images of
    `prepared` (a `fitshade.JointResult`), with each image's own fit."""
    own = result.per_image
    own_alpha = np.asarray(own.material.alpha, np.float64).reshape(-1)
    own_stderr = np.asarray(own.stderr.alpha, np.float64).reshape(-1)
    own_converged = np.asarray(own.converged, bool).reshape(-1)
    z = np.asarray(result.z, np.float64)
    rms = np.asarray(result.image_rms, np.float64)
    per_image = []
    refined = np.asarray(result.light, np.float64)
    moved = np.asarray(result.light_moved, np.float64)
    free_light = getattr(args, "free", None) == "light"
    clipped = np.asarray(result.clipped, int).reshape(-1)
    for k, image in enumerate(prepared):
        light = refined[k] if free_light else np.asarray(image.light, np.float64)
        per_image.append({
            "image": json_name(image.path), "alpha": json_float(own_alpha[k]),
            "alpha_stderr": json_float(own_stderr[k]),
            "converged": bool(own_converged[k]),
            "light": [json_float(v) for v in light / np.linalg.norm(light)],
            "light_moved": json_float(moved[k], 4),
            "clipped": int(clipped[k]),
            "rms": json_float(rms[k]), "z": json_float(z[k], 4)})
    return {
        "images": len(prepared),
        "model": args.model,
        "alpha": json_float(result.alpha),
        "alpha_stderr": json_float(result.alpha_stderr),
        "alpha_lower_bound": json_float(result.alpha_lower_bound),
        "specular": [json_float(v) for v in np.asarray(result.specular)],
        "diffuse": [json_float(v) for v in np.asarray(result.diffuse)],
        "converged": bool(result.converged),
        "identifiable": bool(result.identifiable),
        "adequate": bool(result.adequate),
        "reason": result.reason,
        "consistency": json_float(result.consistency, 4),
        "rms": json_float(result.rms),
        "misfit": json_float(result.misfit, 4),
        "clipped": int(clipped.sum()),
        "sphere": [json_float(v) for v in prepared[0].sphere],
        "solver": args.solver,
        "steps": int(result.steps),
        "seconds": round(seconds, 3),
        "per_image": per_image,
    }


_JOINT_STATUS = {
    "inconsistent": "NOT CONVERGED: the images' own alphas disagree "
                    "(consistency over 4)",
}


def joint_summary(record) -> str:
    """A few lines of text for `fit --joint`'s record, naming the images that
    disagree most with the joint alpha (largest |z|)."""
    reason = record["reason"]
    status = _JOINT_STATUS.get(reason) or _STATUS.get(reason, reason)
    stderr = record["alpha_stderr"]
    spread = f" +/- {stderr:.3g}" if stderr is not None else ""
    consistency = record["consistency"]
    scored = [p for p in record["per_image"] if p["z"] is not None]
    scored.sort(key=lambda p: -abs(p["z"]))
    disagree = ", ".join(f"{escaped(p['image'])} alpha {num(p['alpha'], '.4g')} "
                         f"(z {p['z']:+.1f})" for p in scored[:3])
    bound = record.get("alpha_lower_bound")
    if bound is not None:
        # A highlight is seen, but the images leave alpha uncertain above a bound.
        status = "alpha NOT IDENTIFIABLE (the images do not determine it)"
        bound = f", alpha >= {num(bound, '.4g')}"
    else:
        bound = ""
    moved = sorted((p for p in record["per_image"] if p.get("light_moved")),
                   key=lambda p: -p["light_moved"])
    lights = ", ".join(f"{escaped(p['image'])} {p['light_moved']:.2f} deg"
                       for p in moved[:3])
    return (
        f"{record['images']} images jointly: {record['model']} alpha "
        f"{num(record['alpha'], '.4g')}{spread}, {status}{bound} "
        f"({record['seconds']:.2f} s)\n"
        f"  specular {fmt(record['specular'])}  diffuse {fmt(record['diffuse'])}  "
        f"rms {num(record['rms'], '.3g')}  consistency "
        f"{num(consistency, '.3g')}"
        + ("" if record["adequate"] else "  (NOT ADEQUATE)")
        + (f"\n  most in disagreement: {disagree}" if disagree else
           "\n  no image determines alpha on its own")
        + (f"\n  lights moved most: {lights}" if lights else "")
    )
