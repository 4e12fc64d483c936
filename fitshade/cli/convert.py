"""`fitshade convert`: the exponent of one model that matches the other's."""

import json

from .errors import EXIT_OK, EXIT_UNCONVERGED
from .jax_setup import configure_jax
from .output import say
from .records import json_float


def convert_command(args) -> int:
    configure_jax(args.no_cache)
    import fitshade as fs

    from ..equivalence import folklore_ratio, half_angle_ratio, matching_scene
    from ..models import model_named

    law = float(half_angle_ratio(args.light_angle))
    folklore = folklore_ratio()
    if args.source == args.target:
        equivalent, scale, rms, converged = args.alpha, 1.0, 0.0, True
        law = folklore = 1.0
    else:
        match = fs.equivalent_alpha(
            args.alpha, matching_scene(args.light_angle),
            source=model_named(args.source), target=model_named(args.target),
        )
        equivalent, scale = float(match.alpha), float(match.scale)
        rms, converged = float(match.rms), bool(match.converged)
        if args.source == "blinn":  # the ratios are Blinn over Phong
            law, folklore = 1 / law, 1 / folklore
    record = {
        "from": args.source,
        "to": args.target,
        "alpha": args.alpha,
        "light_angle": args.light_angle,
        "equivalent_alpha": json_float(equivalent),
        "folklore_alpha": json_float(folklore * args.alpha),
        "half_angle_alpha": json_float(law * args.alpha),
        "scale": json_float(scale),
        "rms": json_float(rms),
        "converged": converged,
    }
    if args.json:
        say(json.dumps(record))
    else:
        source, target = args.source.capitalize(), args.target.capitalize()
        note = "" if converged else "   (the match did NOT converge)"
        rule = "4x" if args.source == "phong" else "1/4x"
        law_name = "4*cos(theta/2)" if args.source == "phong" else "1/(4*cos(theta/2))"
        say(
            f"{source} alpha {args.alpha:g}, light {args.light_angle:g} deg from "
            f"the viewer:\n"
            f"  {target} alpha {equivalent:10.4g}   best match (rms {rms:.2g} of the "
            f"peak, brightness x{scale:.3g}){note}\n"
            f"  {target} alpha {folklore * args.alpha:10.4g}   folklore rule {rule}\n"
            f"  {target} alpha {law * args.alpha:10.4g}   large-alpha law {law_name}"
        )
    return EXIT_OK if converged else EXIT_UNCONVERGED

