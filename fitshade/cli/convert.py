"""`fitshade convert`: the exponent or roughness of one model that matches the
other's, and MTL files' `Ns` exponents as `Pr` roughness."""

import json
import math
import os
import re

from .errors import EXIT_OK, EXIT_UNCONVERGED, Failure
from .jax_setup import configure_jax
from .output import say, write_text_atomic
from .records import json_float

_MICROFACET = ("ggx", "beckmann", "gltf")
_NS = re.compile(r"^(\s*)Ns(\s+)(\S+)(.*)$")
_PR = re.compile(r"^\s*Pr\s")
_NEWMTL = re.compile(r"^\s*newmtl\s")


def _plan(args) -> tuple[str, str, float | None]:
    """`(source, target, value)` from the options, with their defaults; a flag that
    does not fit the models is exit 2."""
    source, target = args.source, args.target
    if args.mtl is not None:
        source = source or "phong"
        target = target or "gltf"
        if source in _MICROFACET:
            raise Failure("--from", "--mtl reads Ns exponents: --from phong or blinn")
        if target != "gltf":
            raise Failure("--to", "--mtl writes Pr, a glTF perceptual roughness: "
                          "--to gltf")
        return source, target, None
    if args.output is not None:
        raise Failure("-o", "-o writes the file that --mtl converts")
    if args.roughness is not None:
        source = source or "ggx"
        if source not in _MICROFACET:
            raise Failure("--roughness", f"--from {source} takes --alpha A; "
                          "--roughness is for ggx, beckmann or gltf")
        target = target or "blinn"
        return source, target, args.roughness
    source = source or "phong"
    if source in _MICROFACET:
        raise Failure("--alpha", f"--from {source} takes --roughness M, not --alpha")
    target = target or ("blinn" if source == "phong" else "phong")
    return source, target, args.alpha


def _exponent(value: float, name: str) -> float:
    """The engine's exponent of a model's parameter: Phong's and Blinn's is their
    alpha, a microfacet roughness m's is 1/m², a glTF perceptual roughness r's
    1/r⁴ (GGX's m = r²)."""
    if name in ("phong", "blinn"):
        return value
    m = value * value if name == "gltf" else value
    return m ** -2


def _parameter(exponent: float, name: str) -> float:
    """The inverse of `_exponent`."""
    if name in ("phong", "blinn"):
        return exponent
    m = exponent ** -0.5
    return math.sqrt(m) if name == "gltf" else m


def direct_match(value: float, source: str, target: str, light_angle: float):
    """`(target parameter, scale, rms, converged)`: the target lobe fitted to the
    source's sphere image for a light `light_angle` from the viewer."""
    import fitshade as fs

    from ..models import model_named

    engine = {"gltf": "ggx"}
    a, b = engine.get(source, source), engine.get(target, target)
    exponent = _exponent(value, source)
    if not 1e-3 <= exponent <= _LARGEST_EXPONENT:
        raise Failure("--roughness" if source in _MICROFACET else "--alpha",
                      f"{value:g} is outside what a sphere image resolves (an "
                      f"exponent of {exponent:.3g}; from 0.001 to "
                      f"{_LARGEST_EXPONENT:g})")
    if a == b:
        return _parameter(exponent, target), 1.0, 0.0, True
    result = fs.equivalent_alpha(exponent, zoomed_scene(light_angle, exponent),
                                 source=model_named(a), target=model_named(b))
    return (_parameter(float(result.alpha), target), float(result.scale),
            float(result.rms), bool(result.converged))


_LARGEST_EXPONENT = 1e6
_SIZE = 256  # the matching image's side, as `equivalence.matching_scene`'s
_HALF_WIDTH = 8.0  # the least half-width of the source lobe, in pixels


def zoomed_scene(light_angle: float, exponent: float):
    """`equivalence.matching_scene(light_angle)`, with the sphere enlarged about
    the highlight (the mirror point kept at the image's centre) where the lobe
    would be under `_HALF_WIDTH` pixels across: there the fit sees the lobe, not
    the pixel grid. A lobe `cosine^e` falls to half `√(ln 2/e)` from its peak,
    half that in the normal's angle."""
    import fitshade as fs

    from ..equivalence import light_at, matching_scene

    radius = 0.45 * _SIZE
    width = radius * math.sqrt(math.log(2) / exponent) / 2
    zoom = min(max(_HALF_WIDTH / width, 1.0), 256.0)
    if zoom == 1.0:
        return matching_scene(light_angle)
    half = math.radians(light_angle) / 2  # the mirror normal, in the x–z plane
    big = radius * zoom
    sphere = fs.Sphere(_SIZE / 2 - big * math.sin(half), _SIZE / 2, big)
    return fs.Scene(_SIZE, _SIZE, sphere, light=light_at(light_angle))


_INVERSE_STEPS = 6
_INVERSE_TOLERANCE = 1e-3  # in log roughness: 0.1 %, a tenth of what a round
# trip may lose


def match(value: float, source: str, target: str, light_angle: float):
    """`direct_match`, except from a microfacet roughness to Phong or Blinn: there
    the exponent whose own match (`direct_match` from Phong or Blinn) is that
    roughness, so that a conversion there and back returns where it started
    (a direct fit the other way differs by a few % for broad lobes, the two
    shapes not being the same). Its scale and rms are those of the direct fit;
    `converged` asks that both converged."""
    first = direct_match(value, source, target, light_angle)
    if source not in _MICROFACET or target not in ("phong", "blinn"):
        return first
    alpha, scale, rms, converged = first
    log_goal = math.log(value)
    slope = -0.25 if source == "gltf" else -0.5  # d log m / d log alpha, roughly
    previous = None
    for _ in range(_INVERSE_STEPS):
        found, _, _, ok = direct_match(alpha, target, source, light_angle)
        converged &= ok
        log_found = math.log(found)
        if abs(log_found - log_goal) < _INVERSE_TOLERANCE:
            return alpha, scale, rms, converged
        if previous is not None and previous[1] != log_found:
            slope = (log_found - previous[1]) / (math.log(alpha) - previous[0])
        previous = math.log(alpha), log_found
        alpha = math.exp(math.log(alpha) + (log_goal - log_found) / slope)
    return alpha, scale, rms, False


def convert_command(args) -> int:
    source, target, value = _plan(args)
    configure_jax(args.no_cache)
    if args.mtl is not None:
        return _mtl_command(args, source)
    if source in _MICROFACET or target in _MICROFACET:
        return _microfacet_command(args, source, target, value)
    import fitshade as fs

    from ..equivalence import folklore_ratio, half_angle_ratio, matching_scene
    from ..models import model_named

    law = float(half_angle_ratio(args.light_angle))
    folklore = folklore_ratio()
    if source == target:
        equivalent, scale, rms, converged = value, 1.0, 0.0, True
        law = folklore = 1.0
    else:
        match = fs.equivalent_alpha(
            value, matching_scene(args.light_angle),
            source=model_named(source), target=model_named(target),
        )
        equivalent, scale = float(match.alpha), float(match.scale)
        rms, converged = float(match.rms), bool(match.converged)
        if source == "blinn":  # the ratios are Blinn over Phong
            law, folklore = 1 / law, 1 / folklore
    record = {
        "from": source,
        "to": target,
        "alpha": value,
        "light_angle": args.light_angle,
        "equivalent_alpha": json_float(equivalent),
        "folklore_alpha": json_float(folklore * value),
        "half_angle_alpha": json_float(law * value),
        "scale": json_float(scale),
        "rms": json_float(rms),
        "converged": converged,
    }
    if args.json:
        say(json.dumps(record))
    else:
        source_name, target_name = source.capitalize(), target.capitalize()
        note = "" if converged else "   (the match did NOT converge)"
        rule = "4x" if source == "phong" else "1/4x"
        law_name = "4*cos(theta/2)" if source == "phong" else "1/(4*cos(theta/2))"
        say(
            f"{source_name} alpha {value:g}, light {args.light_angle:g} deg from "
            f"the viewer:\n"
            f"  {target_name} alpha {equivalent:10.4g}   best match (rms {rms:.2g} of "
            f"the peak, brightness x{scale:.3g}){note}\n"
            f"  {target_name} alpha {folklore * value:10.4g}   folklore rule {rule}\n"
            f"  {target_name} alpha {law * value:10.4g}   large-alpha law {law_name}"
        )
    return EXIT_OK if converged else EXIT_UNCONVERGED


def _name(model: str) -> str:
    return {"ggx": "GGX", "gltf": "glTF", "beckmann": "Beckmann"}.get(
        model, model.capitalize())


def _word(model: str) -> str:
    """What the model's parameter is called."""
    if model == "gltf":
        return "perceptual roughness"
    return "roughness" if model in _MICROFACET else "alpha"


def _microfacet_command(args, source, target, value) -> int:
    equivalent, scale, rms, converged = match(value, source, target,
                                              args.light_angle)
    given = "roughness" if source in _MICROFACET else "alpha"
    found = "equivalent_roughness" if target in _MICROFACET else "equivalent_alpha"
    record = {
        "from": source,
        "to": target,
        given: value,
        "light_angle": args.light_angle,
        found: json_float(equivalent),
        "scale": json_float(scale),
        "rms": json_float(rms),
        "converged": converged,
    }
    if source in ("phong", "blinn") and target == "gltf":
        # The converters' guesses of a glTF roughness from an exponent, for
        # comparison: assimp's glTF exporter and apertusvr.
        record["assimp_roughness"] = json_float(
            1 - math.sqrt(min(max(value, 0.0), 1000.0) / 1000))
        record["apertusvr_roughness"] = json_float(math.exp(-value / 100) - 0.1)
    if source == "blinn" and target == "beckmann":
        record["walter_roughness"] = json_float(math.sqrt(2 / (value + 2)))
    if args.json:
        say(json.dumps(record))
    else:
        note = "" if converged else "   (the match did NOT converge)"
        lines = [f"{_name(source)} {_word(source)} {value:g}, light "
                 f"{args.light_angle:g} deg from the viewer:",
                 f"  {_name(target)} {_word(target)} {equivalent:10.4g}   best "
                 f"match (rms {rms:.2g}, brightness x{scale:.3g}){note}"]
        for key, label in (("assimp_roughness", "assimp 1 - sqrt(Ns/1000)"),
                           ("apertusvr_roughness", "apertusvr exp(-Ns/100) - 0.1"),
                           ("walter_roughness", "Walter et al. sqrt(2/(alpha+2))")):
            if key in record:
                lines.append(f"  {_name(target)} {_word(target)} "
                             f"{record[key]:10.4g}   {label}")
        say("\n".join(lines))
    return EXIT_OK if converged else EXIT_UNCONVERGED


def mtl_with_roughness(text: str, convert) -> tuple[str, list[dict]]:
    """`text` of a Wavefront MTL file with a `Pr` line after every `Ns` line
    (`convert(Ns)` its value; a material's own `Pr` lines give way to it), and one
    entry per converted `Ns`: `{material, ns, pr}`. Every other line is kept as
    it is, line endings included."""
    lines = text.splitlines(keepends=True)
    blocks, current = [], []
    for line in lines:
        if _NEWMTL.match(line) and current:
            blocks.append(current)
            current = []
        current.append(line)
    if current:
        blocks.append(current)
    out, entries = [], []
    for block in blocks:
        has_ns = any(_NS.match(line) for line in block)
        material = next((line.split(None, 1)[1].strip() for line in block
                         if _NEWMTL.match(line) and len(line.split(None, 1)) > 1),
                        None)
        for line in block:
            if has_ns and _PR.match(line):
                continue
            out.append(line)
            found = _NS.match(line)
            if found is None:
                continue
            indent, _, number, _ = found.groups()
            try:
                ns = float(number)
            except ValueError:
                raise ValueError(f"Ns {number!r} is not a number") from None
            if not math.isfinite(ns) or ns < 0:
                raise ValueError(f"Ns {number} must be a finite number >= 0")
            pr = convert(ns)
            ending = line[len(line.rstrip("\r\n")):] or "\n"
            if not line.endswith(("\n", "\r")):
                out[-1] = line + "\n"
                ending = ""
            out.append(f"{indent}Pr {pr:.6g}{ending}")
            entries.append({"material": material, "ns": ns,
                            "pr": json_float(pr)})
    return "".join(out), entries


def _mtl_command(args, source) -> int:
    try:
        with open(args.mtl, encoding="utf-8", newline="") as file:
            text = file.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise Failure("--mtl", f"{args.mtl}: {getattr(exc, 'strerror', None) or exc}"
                      ) from None
    cache, failed = {}, []

    def convert(ns):
        if ns not in cache:
            if ns == 0:  # no highlight at all: as rough as can be
                cache[ns] = (1.0, True)
            else:
                pr, _, _, converged = match(ns, source, "gltf", args.light_angle)
                cache[ns] = (min(pr, 1.0), converged)
        pr, converged = cache[ns]
        if not converged:
            failed.append(ns)
        return pr

    try:
        converted, entries = mtl_with_roughness(text, convert)
    except ValueError as exc:
        raise Failure("--mtl", f"{args.mtl}: {exc}") from None
    if args.output is not None:
        if os.path.exists(args.output) and os.path.samefile(args.output, args.mtl):
            raise Failure("-o", f"{args.output} is the --mtl file itself; write the "
                          "converted file elsewhere")
        write_text_atomic(args.output, converted)
    if args.json:
        say(json.dumps({"from": source, "to": "gltf", "light_angle": args.light_angle,
                        "materials": entries, "converged": not failed}))
    elif args.output is None:
        say(converted.rstrip("\r\n"))
    else:
        say(f"wrote {args.output} ({len(entries)} Pr lines)")
    return EXIT_OK if not failed else EXIT_UNCONVERGED
