"""fitshade: Phong and Blinn specular models in JAX, and fitting them to images.

Names load on first use (PEP 562), so that `fitshade` and its command line start
without importing JAX until a command needs it.
"""

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS = {
    "AbstractSpecular": "models",
    "Blinn": "models",
    "Phong": "models",
    "GGX": "microfacet",
    "Beckmann": "microfacet",
    "AbstractMicrofacet": "microfacet",
    "Material": "rendering",
    "render": "rendering",
    "shade": "rendering",
    "Directional": "scene",
    "Orthographic": "scene",
    "Perspective": "scene",
    "Pinhole": "scene",
    "Point": "scene",
    "Scene": "scene",
    "Sphere": "scene",
    "SphereAt": "scene",
    "Surface": "scene",
    "Free": "fitting",
    "FitResult": "fitting",
    "default_solver": "solvers",
    "PixelResponse": "response",
    "pixel_response": "response",
    "Reason": "verdict",
    "reason_name": "verdict",
    "fit": "fitting",
    "fit_batch": "fitting",
    "JointResult": "joint",
    "fit_joint": "joint",
    "JointSelection": "joint",
    "select_joint": "joint",
    "Equivalence": "equivalence",
    "equivalent_alpha": "equivalence",
    "Selection": "selection",
    "select": "selection",
}

if TYPE_CHECKING:
    from .equivalence import Equivalence as Equivalence
    from .equivalence import equivalent_alpha as equivalent_alpha
    from .fitting import FitResult as FitResult
    from .fitting import Free as Free
    from .fitting import fit as fit
    from .fitting import fit_batch as fit_batch
    from .joint import JointResult as JointResult
    from .joint import JointSelection as JointSelection
    from .joint import fit_joint as fit_joint
    from .joint import select_joint as select_joint
    from .microfacet import GGX as GGX
    from .microfacet import AbstractMicrofacet as AbstractMicrofacet
    from .microfacet import Beckmann as Beckmann
    from .models import AbstractSpecular as AbstractSpecular
    from .models import Blinn as Blinn
    from .models import Phong as Phong
    from .rendering import Material as Material
    from .rendering import render as render
    from .rendering import shade as shade
    from .response import PixelResponse as PixelResponse
    from .response import pixel_response as pixel_response
    from .scene import Directional as Directional
    from .scene import Orthographic as Orthographic
    from .scene import Perspective as Perspective
    from .scene import Pinhole as Pinhole
    from .scene import Point as Point
    from .scene import Scene as Scene
    from .scene import Sphere as Sphere
    from .scene import SphereAt as SphereAt
    from .scene import Surface as Surface
    from .selection import Selection as Selection
    from .selection import select as select
    from .solvers import default_solver as default_solver
    from .verdict import Reason as Reason
    from .verdict import reason_name as reason_name


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'fitshade' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_EXPORTS))


__all__ = sorted(_EXPORTS)
