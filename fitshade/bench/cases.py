"""The benchmark's problems: scenes, target images from data_synth, error measures.

Target images come from `data_synth`, the independent float64 NumPy renderer, so
accuracy is measured against a truth that shares no code with fitshade.

- Noise 0: the linear render as floats; with one sample per pixel it is the model
  exactly, so the error is the method's own.
- Noise σ > 0: what a file round trip gives: the render (the sweep supersamples it
  2×2, as a renderer anti-aliases), Gaussian noise σ in linear units, the sRGB curve,
  8-bit codes, decoded back to linear; pixels at the top code in any channel are
  excluded from the fit.

A `"ggx"` case is a rough plastic as Mitsuba 3's `roughplastic` draws it
(`data_synth.foreign.render_foreign`): the GGX lobe of roughness `m = α^(−1/2)`
(`α` the engine's exponent `1/m²`, so that α errors and outcomes read as for Phong
and Blinn: a 5 % α error is 2.5 % in `m`), the exact dielectric Fresnel of index
1.49 and a Fresnel-weighted diffuse term.
"""

import dataclasses
import math

import numpy as np

SPECULAR = (0.6, 0.5, 0.4)
DIFFUSE = (0.35, 0.25, 0.2)
AMBIENT = (0.02, 0.02, 0.03)
SPHERE_FRACTION = 0.45  # the sphere's radius as a fraction of the image size


@dataclasses.dataclass(frozen=True)
class Case:
    """One target image: a centred sphere lit `angle` degrees from the viewer."""

    model: str  # "phong", "blinn" or "ggx" (see the module's docstring)
    size: int  # width = height, pixels
    alpha: float
    angle: float = 30.0
    noise: float = 0.0
    seed: int = 0
    supersample: int = 1  # K×K samples per pixel in the render
    specular: tuple[float, float, float] = SPECULAR
    diffuse: tuple[float, float, float] = DIFFUSE
    ambient: tuple[float, float, float] = AMBIENT
    bits: int = 8  # the file's bit depth when noise > 0

    @property
    def sphere(self) -> tuple[float, float, float]:
        return (self.size / 2, self.size / 2, SPHERE_FRACTION * self.size)

    @property
    def light(self) -> tuple[float, float, float]:
        theta = math.radians(self.angle)
        return (math.sin(theta), 0.0, math.cos(theta))


def target(case: Case) -> tuple[np.ndarray, np.ndarray]:
    """`(linear float64 image (H, W, 3), excluded pixels (H, W))` for a case."""
    import data_synth

    if case.model in MICROFACET:
        image = _rough_plastic(case)
    else:
        image = data_synth.render_sphere(
            case.size,
            case.size,
            sphere=case.sphere,
            model=case.model,
            alpha=case.alpha,
            specular=case.specular,
            diffuse=case.diffuse,
            ambient=case.ambient,
            light=case.light,
            supersample=case.supersample,
        )
    if case.noise == 0:
        return image, np.zeros(image.shape[:2], bool)
    noisy = data_synth.add_noise(image, case.noise, case.seed)
    top = 2**case.bits - 1
    codes = data_synth.quantise(data_synth.srgb_encode(noisy), case.bits)
    exclude = np.any(codes == top, axis=-1)
    return data_synth.srgb_decode(codes / top), exclude


MICROFACET = ("ggx",)
ROUGH_PLASTIC_IOR = 1.49  # Mitsuba's `roughplastic` default, fs.GGX()'s


def _rough_plastic(case: Case) -> np.ndarray:
    from data_synth.foreign import render_foreign

    return render_foreign(
        case.size, case.size, sphere=case.sphere, diffuse=case.diffuse,
        specular=case.specular, diffuse_model="rough-lambert",
        specular_model="trowbridge-reitz", specular_roughness=case.alpha ** -0.5,
        ior=ROUGH_PLASTIC_IOR, fresnel="exact", ambient=case.ambient,
        light=case.light, supersample=case.supersample)


def scene(case: Case):
    """The fitshade scene of a case (orthographic camera, directional light)."""
    import fitshade as fs

    return fs.Scene(
        case.size, case.size, fs.Sphere(*case.sphere), light=fs.Directional(case.light)
    )


def model(name: str):
    import fitshade as fs

    return {"phong": fs.Phong, "blinn": fs.Blinn, "ggx": fs.GGX}[name]()


def alpha_error(alpha_fit, alpha_true) -> float:
    """`|α_fit/α_true − 1|`; NaN fits count as infinitely wrong."""
    error = abs(float(alpha_fit) / float(alpha_true) - 1.0)
    return error if math.isfinite(error) else math.inf


def specular_error(specular_fit, specular_true) -> float:
    """The largest absolute error over the three channels."""
    diff = np.abs(np.asarray(specular_fit, float) - np.asarray(specular_true, float))
    error = float(np.max(diff))
    return error if math.isfinite(error) else math.inf


FALSE_SUCCESS_TOLERANCE = 0.05
"""A run that claims convergence with α off by more than this is a false success."""


def outcome(converged: bool, alpha_err: float) -> str:
    """`"correct"`, `"failure"` (reported) or `"false success"`."""
    if not converged:
        return "failure"
    return "correct" if alpha_err <= FALSE_SUCCESS_TOLERANCE else "false success"
