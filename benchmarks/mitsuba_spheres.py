"""Microfacet fits of Mitsuba 3 spheres: the matching model's roughness, the verdict,
the light found, and what `select` (as `fitshade fit --model auto`) picks.

    python benchmarks/mitsuba_spheres.py

Needs `pip install mitsuba` (the `scalar_rgb` variant). Each sphere is rendered by
Mitsuba's `direct` integrator under a directional light, box-filtered pixels:

- orthographic, 128 px, 64 samples a pixel, the light (0.4, 0.3, 1): rough plastic
  (index 1.49, diffuse (0.5, 0.3, 0.2)) GGX m = 0.08 and Beckmann m = 0.4; rough
  conductor (Mitsuba's default, F = 1) Beckmann m = 0.3 and GGX m = 0.15, fitted
  with `fresnel="none"`;
- pinhole (fov 30°, the sphere at (0, 0.5, −4.5)), 96 px, 32 samples a pixel, the
  light (0, 0.4, 1): rough plastic GGX m = 0.1 and Beckmann m = 0.3.

Printed per sphere: the fitted roughness and its error, the verdict, the misfit;
the same with the light found (`Free(light=True)`, started from the true light);
for the orthographic ones, `select`'s choice among Phong, Blinn, GGX and Beckmann.
"""

import math

import numpy as np

import fitshade as fs
from fitshade.selection import select
from fitshade.verdict import reason_name

PLASTIC = {"type": "roughplastic", "int_ior": 1.49,
           "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.3, 0.2]}}
CONDUCTOR = {"type": "roughconductor"}
# (camera, distribution, m, bsdf, fresnel of the matching model)
CASES = [
    ("orthographic", "ggx", 0.08, PLASTIC, "dielectric"),
    ("orthographic", "beckmann", 0.4, PLASTIC, "dielectric"),
    ("orthographic", "beckmann", 0.3, CONDUCTOR, "none"),
    ("orthographic", "ggx", 0.15, CONDUCTOR, "none"),
    ("pinhole", "ggx", 0.1, PLASTIC, "dielectric"),
    ("pinhole", "beckmann", 0.3, PLASTIC, "dielectric"),
]
FOV, CENTRE = 30.0, (0.0, 0.5, -4.5)


def render(mi, camera: str, bsdf: dict):
    """Mitsuba's float32 render and fitshade's scene of it."""
    if camera == "orthographic":
        size, samples, light = 128, 64, np.array([0.4, 0.3, 1.0])
        sensor = {"type": "orthographic", "to_world": mi.ScalarTransform4f().look_at(
            origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([1.1, 1.1, 1])}
        ball = {"type": "sphere", "radius": 1.0}
    else:
        size, samples, light = 96, 32, np.array([0.0, 0.4, 1.0])
        sensor = {"type": "perspective", "fov": FOV, "fov_axis": "x",
                  "to_world": mi.ScalarTransform4f().look_at(
                      origin=[0, 0, 0], target=[0, 0, -1], up=[0, 1, 0])}
        ball = {"type": "sphere", "center": list(CENTRE), "radius": 1.0}
    light = light / np.linalg.norm(light)
    sensor["film"] = {"type": "hdrfilm", "width": size, "height": size,
                      "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    sensor["sampler"] = {"type": "independent", "sample_count": samples}
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "direct"}, "sensor": sensor,
        "ball": {**ball, "bsdf": bsdf},
        "sun": {"type": "directional", "direction": (-light).tolist(),
                "irradiance": {"type": "rgb", "value": [math.pi] * 3}}})
    image = np.asarray(mi.render(scene), np.float32)[..., :3]
    directional = fs.Directional(tuple(light))
    if camera == "orthographic":
        half = size / 2
        return image, fs.Scene(size, size, fs.Sphere(half, half, half / 1.1),
                               light=directional)
    return image, fs.Scene(size, size, fs.SphereAt(CENTRE), camera=fs.Pinhole(FOV),
                           light=directional)


def line(label: str, result, m: float) -> str:
    found = float(result.material.roughness)
    return (f"{label}: m {found:.4f} ({found / m - 1:+.2%}), "
            f"{reason_name(result.reason)}, misfit {float(result.misfit):.2f}, "
            f"adequate {bool(result.adequate)}")


def main():
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    for camera, distribution, m, bsdf, fresnel in CASES:
        image, scene = render(mi, camera, {**bsdf, "distribution": distribution,
                                           "alpha": m})
        kind = fs.GGX if distribution == "ggx" else fs.Beckmann
        model = kind(fresnel=fresnel)
        print(f"{camera} {bsdf['type']} {distribution} m = {m}", flush=True)
        print(line("  light given", fs.fit(image, scene, model), m), flush=True)
        print(line("  light found", fs.fit(image, scene, model,
                                           free=fs.Free(light=True)), m), flush=True)
        if camera == "orthographic":
            models = (fs.Phong(), fs.Blinn(), fs.GGX(fresnel=fresnel),
                      fs.Beckmann(fresnel=fresnel))
            chosen = select(image, scene, models=models)
            print(f"  select: {chosen.reason}", flush=True)


if __name__ == "__main__":
    main()
