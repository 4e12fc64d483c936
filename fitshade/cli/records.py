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


def fit_record(prepared, result, args, seconds) -> dict:
    """The JSON record of one image's fit.

    `result` is a `FitResult` of one image whose leaves are NumPy arrays or JAX
    scalars; `prepared` is the image's `PreparedImage`.
    """
    material, stderr = result.material, result.stderr

    def rgb(values):
        return [json_float(v) for v in np.asarray(values).reshape(3)]

    # A point light's direction differs from pixel to pixel: the record gives it
    # at the sphere's centre.
    light = np.asarray(prepared.light if prepared.light_position is not None
                       else result.light, dtype=np.float64)
    light = light / np.linalg.norm(light)
    return {
        "image": prepared.path,
        "model": args.model,
        "alpha": json_float(material.alpha),
        "alpha_stderr": json_float(stderr.alpha),
        "specular": rgb(material.specular),
        "diffuse": rgb(material.diffuse),
        "ambient": rgb(material.ambient),
        "light": [json_float(v) for v in light],
        "sphere": [json_float(v) for v in prepared.sphere],
        "colorspace": prepared.loaded.colorspace,
        "rms": json_float(result.rms),
        "noise": json_float(result.noise),
        "misfit": json_float(result.misfit),
        "adequate": bool(result.adequate),
        "supersample": int(result.supersample),
        "converged": bool(result.converged),
        "identifiable": bool(result.identifiable),
        "solver": args.solver,
        "steps": int(result.steps),
        "seconds": round(seconds, 3),
        "specular_stderr": rgb(stderr.specular),
        "diffuse_stderr": rgb(stderr.diffuse),
        "ambient_stderr": rgb(stderr.ambient),
        "pixels": int(result.pixels),
        "clipped": prepared.clipped,
        "light_auto": args.light == "auto",
        "sphere_auto": args.sphere == "auto",
        "camera": camera_record(args.fov),
        "sphere_centre": vector_or_none(prepared.centre),
        "light_position": vector_or_none(prepared.light_position),
    }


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
    if not record["identifiable"]:
        status = "alpha NOT IDENTIFIABLE (no highlight stands out)"
    elif not record["converged"]:
        status = "NOT CONVERGED"
    else:
        status = "converged"
    stderr = record["alpha_stderr"]
    spread = f" +/- {stderr:.3g}" if stderr is not None else ""
    light = "fitted" if record["light_auto"] else "given"
    sphere = "found" if record["sphere_auto"] else "given"
    chosen = ""
    if "selection" in record:
        selection = record["selection"]
        chosen = (f"\n  chosen by {selection['criterion'].upper()}: "
                  f"{selection['reason']}")
    return (
        f"{escaped(record['image'])}: {record['model']} alpha "
        f"{num(record['alpha'], '.4g')}{spread}, "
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
