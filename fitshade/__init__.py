"""fitshade: Phong and Blinn specular models in JAX, and fitting them to images."""

from .models import AbstractSpecular as AbstractSpecular
from .models import Blinn as Blinn
from .models import Phong as Phong
from .render import Material as Material
from .render import render as render
from .render import shade as shade
from .scene import Directional as Directional
from .scene import Orthographic as Orthographic
from .scene import Perspective as Perspective
from .scene import Point as Point
from .scene import Scene as Scene
from .scene import Sphere as Sphere
from .scene import Surface as Surface

__version__ = "0.1.0"
