"""The microfacet lobes (GGX, Beckmann): rendering against data_synth's float64
reference (and that against Mitsuba 3 where it imports), finite gradients, fits
that recover the roughness, and `render`/`fit`/`convert` on the command line."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import SHARED, run_cli

import fitshade as fs
from data_synth.foreign import render_foreign, rough_transmittance
from fitshade import transmittance
from fitshade.images import read_image

SIZE = 64
SPHERE = (32.0, 31.5, 27.0)
LIGHT = (0.35, 0.2, 1.0)
_DATA_SYNTH = {"ggx": "trowbridge-reitz", "beckmann": "beckmann"}
_FRESNEL = {"schlick": "schlick", "dielectric": "exact"}
_DIFFUSE_TERMS = {"lambert": "lambert", "fresnel": "fresnel-lambert",
                  "rough": "rough-lambert"}


def _model(name, **options):
    return fs.GGX(**options) if name == "ggx" else fs.Beckmann(**options)


def _reference(name, m, *, size=SIZE, sphere=SPHERE, light=LIGHT, fresnel="schlick",
               diffuse_term="lambert", ior=1.49, specular=1.0, diffuse=0.3,
               supersample=2):
    """data_synth's render of the microfacet lobe (Smith masking for both)."""
    return render_foreign(
        size, size, sphere=sphere, diffuse=diffuse, specular=specular,
        diffuse_model=_DIFFUSE_TERMS[diffuse_term],
        specular_model=_DATA_SYNTH[name], specular_roughness=m, ior=ior,
        fresnel=_FRESNEL[fresnel], masking="smith", light=light,
        supersample=supersample)


def _scene(size=SIZE, sphere=SPHERE, light=LIGHT):
    return fs.Scene(size, size, fs.Sphere(*sphere), light=fs.Directional(light))


@pytest.mark.parametrize("name, m, fresnel, diffuse_term", [
    ("ggx", 0.12, "schlick", "lambert"),
    ("ggx", 0.4, "dielectric", "fresnel"),
    ("beckmann", 0.08, "dielectric", "lambert"),
    ("beckmann", 0.35, "schlick", "fresnel"),
])
def test_render_matches_data_synth(name, m, fresnel, diffuse_term):
    model = _model(name, fresnel=fresnel, diffuse=diffuse_term)
    material = fs.Material.from_roughness(m, specular=1.0, diffuse=0.3)
    ours = np.asarray(fs.render(_scene(), material, model, supersample=2))
    reference = _reference(name, m, fresnel=fresnel, diffuse_term=diffuse_term)
    assert reference.max() > 0.3  # a highlight to compare
    np.testing.assert_allclose(ours, reference, atol=2e-5 * reference.max() + 1e-6,
                               rtol=1e-4)


def test_roughness_and_exponent():
    material = fs.Material.from_roughness(0.25)
    assert float(material.alpha) == pytest.approx(16.0)
    assert float(material.roughness) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="roughness"):
        fs.Material.from_roughness(0.0)
    with pytest.raises(ValueError, match="fresnel"):
        fs.GGX(fresnel="glass")
    with pytest.raises(ValueError, match="diffuse"):
        fs.Beckmann(diffuse="oren-nayar")


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
def test_finite_values_and_gradients_everywhere(name):
    model = _model(name, fresnel="dielectric", diffuse="fresnel")
    angles = jnp.linspace(0.0, jnp.pi, 41)
    # Normals round a great circle through the half vector, grazing and beyond.
    normal = jnp.stack([jnp.sin(angles), jnp.zeros_like(angles), jnp.cos(angles)], -1)
    light, view = jnp.array([0.6, 0.0, 0.8]), jnp.array([0.0, 0.0, 1.0])
    for alpha in (1e-2, 1.0, 1e3, 1e6):  # roughness 10 down to 1e-3

        def total(a, n):
            return jnp.sum(model.specular(n, light, view, a)) + jnp.sum(
                model.diffuse_factor(n, light, view))

        value = total(alpha, normal)
        d_alpha, d_normal = jax.grad(total, argnums=(0, 1))(alpha, normal)
        assert np.isfinite(value) and np.isfinite(d_alpha)
        assert np.all(np.isfinite(d_normal))


def _mitsuba_sphere(mi, size, light, samples, bsdf):
    """Mitsuba 3's scene of a unit sphere of `bsdf` filling 1/1.1 of a `size`²
    orthographic view, lit by a directional light of irradiance π from `light`
    (unit, towards the light), `samples` random samples per pixel."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(
                origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([1.1, 1.1, 1]),
            "film": {"type": "hdrfilm", "width": size, "height": size,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": samples}},
        "ball": {"type": "sphere", "radius": 1.0, "bsdf": bsdf},
        "sun": {"type": "directional", "direction": (-light).tolist(),
                "irradiance": {"type": "rgb", "value": [math.pi] * 3}},
    })


def _mitsuba_case(size, light, samples, bsdf):
    """Mitsuba 3's float32 render of `_mitsuba_sphere` (`light` normalised) and
    fitshade's scene of it; skipped without mitsuba."""
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    light = np.array(light) / np.linalg.norm(light)
    scene = _mitsuba_sphere(mi, size, light, samples, bsdf)
    image = np.asarray(mi.render(scene), np.float32)[..., :3]
    half = size / 2
    return image, _scene(size, (half, half, half / 1.1), tuple(light))


def test_data_synth_matches_mitsuba():
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    size, light = 48, np.array([0.5, 0.3, 1.0]) / np.linalg.norm([0.5, 0.3, 1.0])
    for name, m in (("ggx", 0.2), ("beckmann", 0.12)):
        scene = _mitsuba_sphere(mi, size, light, 64, {
            "type": "roughplastic", "distribution": name, "alpha": m,
            "int_ior": 1.49, "ext_ior": 1.0,
            "diffuse_reflectance": {"type": "rgb", "value": [0, 0, 0]}})
        theirs = np.asarray(mi.render(scene), np.float64)[..., :3]
        ours = _reference(name, m, size=size, sphere=(24, 24, 24 / 1.1),
                          light=tuple(light), fresnel="dielectric", diffuse=0.0,
                          supersample=8)
        # Mitsuba's 64 random samples per pixel against an 8x8 grid.
        assert theirs.sum() == pytest.approx(ours.sum(), rel=0.01)
        rms = np.sqrt(np.mean((theirs - ours) ** 2))
        assert rms < 0.01 * ours.max()


@pytest.fixture(scope="module")
def fits():
    """data_synth renders of each lobe with noise, fitted with that lobe (96 px,
    light given): one compilation per model."""
    size, sphere, light = 96, (48.0, 47.0, 41.0), (0.3, 0.25, 1.0)
    rng = np.random.default_rng(3)
    out = {}
    for name, m in (("ggx", 0.12), ("beckmann", 0.25)):
        image = _reference(name, m, size=size, sphere=sphere, light=light,
                           specular=0.8, supersample=1)
        image = (image + rng.normal(0, 0.002, image.shape)).astype(np.float32)
        model = _model(name, fresnel="schlick", diffuse="lambert")
        out[name] = m, fs.fit(image, _scene(size, sphere, light), model)
    return out


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
def test_fit_recovers_roughness(fits, name):
    m, result = fits[name]
    assert bool(result.converged) and bool(result.adequate)
    assert float(result.material.roughness) == pytest.approx(m, rel=0.02)
    assert np.allclose(np.asarray(result.material.specular), 0.8, rtol=0.05)


def test_joint_refuses_microfacet():
    with pytest.raises(ValueError, match="Phong or Blinn"):
        fs.fit_joint(np.zeros((1, 8, 8, 3)), [_scene(8, (4, 4, 3))], fs.GGX())


def test_render_and_fit_command(tmp_path, capsys):
    path = tmp_path / "ggx.exr"
    status, out, _ = run_cli(capsys, "render", "-o", path, "--model", "ggx",
                             "--roughness", "0.2", "--size", "96", "--specular", "1",
                             "--diffuse", "0.3", "--ambient", "0",
                             "--light", "0.3,0.2,1")
    assert status == 0 and "ggx roughness 0.2" in out
    image = read_image(str(path)).linear
    # The command's defaults: the dielectric's Fresnel, the diffuse term weighted by
    # the rough surface's transmittance.
    truth = _reference("ggx", 0.2, size=96, sphere=(48, 48, 0.45 * 96),
                       light=(0.3, 0.2, 1.0), diffuse=0.3, supersample=4,
                       fresnel="dielectric", diffuse_term="rough")
    inside = truth[..., 1] > 0.05
    assert np.allclose(image[inside], truth[inside], rtol=0.01, atol=2e-3)
    status, out, _ = run_cli(capsys, "fit", path, "--model", "ggx", "--json",
                             "--light", "0.3,0.2,1", "--sphere", "48,48,43.2")
    record = json.loads(out)
    assert status == 0
    assert "alpha" not in record and "alpha_stderr" not in record
    assert record["roughness"] == pytest.approx(0.2, rel=0.02)
    assert 0 < record["roughness_stderr"] < 0.01


@pytest.mark.parametrize("argv, where", [
    (("render", "-o", "x.png", "--model", "ggx", "--alpha", "3"), "--alpha"),
    (("render", "-o", "x.png", "--roughness", "0.2"), "--roughness"),
    (("render", "-o", "x.png", "--fresnel", "schlick"), "--fresnel"),
    (("render", "-o", "x.png", "--model", "ggx", "--ior", "0.5"), "--ior"),
    (("fit", "a.png", "b.png", "--joint", "--model", "ggx"), "--joint"),
    (("convert", "--alpha", "3", "--from", "ggx"), "--alpha"),
    (("convert", "--roughness", "0.2", "--from", "blinn"), "--roughness"),
    (("convert", "--alpha", "3", "-o", "out.mtl"), "-o"),
    (("convert", "--mtl", "missing.mtl"), "--mtl"),
    (("convert", "--mtl", "x.mtl", "--to", "ggx"), "--to"),
    (("convert", "--roughness", "1e-9"), "--roughness"),
])
def test_bad_input_exits_2(tmp_path, capsys, monkeypatch, argv, where):
    monkeypatch.chdir(tmp_path)
    status, _, err = run_cli(capsys, *argv)
    assert status == 2
    assert err.count("\n") == 1 and err.startswith(f"fitshade: {where}")


def _convert(capsys, *argv):
    status, out, _ = run_cli(capsys, "convert", *argv, "--json")
    assert status == 0
    return json.loads(out)


def test_convert_round_trip_and_laws(capsys):
    there = _convert(capsys, "--alpha", "60", "--to", "gltf", "--light-angle", "20")
    r = there["equivalent_roughness"]
    assert 0.2 < r < 0.5 and there["converged"]
    assert there["assimp_roughness"] == pytest.approx(1 - math.sqrt(0.06))
    back = _convert(capsys, "--roughness", r, "--from", "gltf", "--to", "phong",
                    "--light-angle", "20")
    assert back["equivalent_alpha"] == pytest.approx(60, rel=0.01)
    # A narrow Beckmann lobe is Blinn's of about 2/m² − 2 (Walter et al. 2007).
    blinn = _convert(capsys, "--roughness", "0.1", "--from", "beckmann", "--to",
                     "blinn")
    assert blinn["equivalent_alpha"] == pytest.approx(198, rel=0.05)


def test_convert_mtl(tmp_path, capsys):
    source = tmp_path / "scene.mtl"
    text = ("# materials\nnewmtl shiny\nKd 0.5 0.5 0.5\nNs 60\nPr 0.9\n\n"
            "newmtl matte\r\nNs 0\r\nnewmtl plain\nKd 1 1 1\n")
    source.write_bytes(text.encode())
    out = tmp_path / "out.mtl"
    status, _, _ = run_cli(capsys, "convert", "--mtl", source, "-o", out)
    assert status == 0
    lines = out.read_bytes().decode().splitlines(keepends=True)
    expected_pr = _convert(capsys, "--alpha", "60", "--to", "gltf")[
        "equivalent_roughness"]
    assert lines[:4] == ["# materials\n", "newmtl shiny\n", "Kd 0.5 0.5 0.5\n",
                         "Ns 60\n"]
    assert lines[4].startswith("Pr ") and float(lines[4][3:]) == pytest.approx(
        expected_pr, rel=1e-4)
    assert lines[5:] == ["\n", "newmtl matte\r\n", "Ns 0\r\n", "Pr 1\r\n",
                         "newmtl plain\n", "Kd 1 1 1\n"]
    assert source.read_bytes().decode() == text


_FOREIGN = SHARED / "foreign"


@pytest.mark.parametrize("file, name, light, m, rel", [
    ("mitsuba_ggx_m0.15.exr", "ggx", (0.5, 0.3, 1.0), 0.15, 0.02),
    ("mitsuba_beckmann_m0.07_env.exr", "beckmann", (-0.2, 0.6, 1.0), 0.07, 0.02),
])
def test_mitsuba_renders_fitted_with_their_lobe(file, name, light, m, rel):
    pytest.importorskip("mitsuba")
    try:
        image = read_image(f"{_FOREIGN}/{file}").linear
    except OSError:
        pytest.skip(f"{file} is not here")
    scene = _scene(256, (128, 128, 116.3636), light)
    result = fs.fit(image, scene, _model(name))  # the defaults are roughplastic's
    assert bool(result.converged) and bool(result.adequate)
    assert float(result.material.roughness) == pytest.approx(m, rel=rel)



def test_mitsuba_pinhole_rough_plastic_with_the_light_found():
    # Mitsuba 3's GGX roughplastic, m = 0.1, through a pinhole (fov 30°, the sphere
    # above the axis), the light found: m within 2 %, the light within 0.5°.
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    size, fov, centre, m = 96, 30.0, (0.0, 0.5, -4.5), 0.1
    light = np.array([0.0, 0.4, 1.0]) / np.linalg.norm([0.0, 0.4, 1.0])
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "fov": fov, "fov_axis": "x",
                   "to_world": mi.ScalarTransform4f().look_at(
                       origin=[0, 0, 0], target=[0, 0, -1], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": size, "height": size,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": 32}},
        "ball": {"type": "sphere", "center": list(centre), "radius": 1.0,
                 "bsdf": {"type": "roughplastic", "distribution": "ggx", "alpha": m,
                          "int_ior": 1.49, "diffuse_reflectance": {
                              "type": "rgb", "value": [0.5, 0.3, 0.2]}}},
        "sun": {"type": "directional", "direction": (-light).tolist(),
                "irradiance": {"type": "rgb", "value": [math.pi] * 3}}})
    image = np.asarray(mi.render(scene), np.float32)[..., :3]
    # The light given 2° off; the fit finds it.
    start = np.array([0.0, np.sin(np.radians(23.8)), np.cos(np.radians(23.8))])
    fitted = fs.Scene(size, size, fs.SphereAt(centre), camera=fs.Pinhole(fov),
                      light=fs.Directional(tuple(start)))
    result = fs.fit(image, fitted, fs.GGX(), free=fs.Free(light=True))
    assert bool(result.converged) and bool(result.adequate)
    assert float(result.material.roughness) == pytest.approx(m, rel=0.02)
    found = np.asarray(result.light, np.float64)
    assert np.degrees(np.arccos(np.clip(found @ light / np.linalg.norm(found), -1,
                                        1))) < 0.5


def test_mitsuba_rough_conductor_fitted_without_fresnel():
    # Mitsuba 3's GGX `roughconductor` (its default material, a perfect reflector:
    # F = 1), m = 0.1, orthographic, light given: `fresnel="none"` is that lobe.
    m = 0.1
    image, scene = _mitsuba_case(96, (0.3, 0.2, 1.0), 16, {
        "type": "roughconductor", "distribution": "ggx", "alpha": m})
    result = fs.fit(image, scene, fs.GGX(fresnel="none"))
    assert bool(result.converged)
    assert float(result.material.roughness) == pytest.approx(m, rel=0.02)
    # A perfect reflector: ks 1, no diffuse term.
    assert np.allclose(np.asarray(result.material.specular), 1.0, rtol=0.05)
    assert np.all(np.asarray(result.material.diffuse) < 0.01)


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
@pytest.mark.parametrize("m", [0.05, 0.2, 0.5])
def test_transmittance_matches_data_synth(name, m):
    # The rough surface's transmittance against data_synth's float64 midpoint rule.
    reference = rough_transmittance(_DATA_SYNTH[name], m, 1.49, "exact")
    model = transmittance.with_roughness(_model(name, fresnel="dielectric"), m)
    cosines = np.linspace(0.0, 1.0, 41)
    values = transmittance.transmitted(cosines,
                                          transmittance.host_table(model))
    assert np.allclose(values, reference(cosines), atol=3e-3)
    # Rougher lets less in at grazing than the smooth surface's 1 − F.
    smooth = 1 - np.asarray(model.reflectance(cosines))
    assert np.all(np.asarray(values)[1:8] > smooth[1:8])


@pytest.mark.parametrize("name, m", [("ggx", 0.12), ("beckmann", 0.3), ("ggx", 0.4)])
def test_fit_finds_the_roughness_its_diffuse_term_is_at(name, m):
    # The rough diffuse term depends on m: the fit refits it at its own m. (At
    # GGX 0.4 the smooth surface's fit is 40 % too rough, and held there the
    # term's fit finds a broad lobe: the search starts again nearer.)
    image = _reference(name, m, fresnel="dielectric", diffuse_term="rough",
                       diffuse=(0.5, 0.3, 0.2)).astype(np.float32)
    result = fs.fit(image, _scene(), _model(name, fresnel="dielectric"),
                    supersample=2)
    assert float(result.material.roughness) == pytest.approx(m, rel=0.005)
    assert bool(result.converged) and bool(result.adequate)
    smooth = fs.fit(image, _scene(), _model(name, fresnel="dielectric",
                                            diffuse="fresnel"), supersample=2)
    assert float(smooth.misfit) > float(result.misfit)


def test_fit_batch_holds_each_images_diffuse_term_at_its_own_roughness():
    # A stack of two rough surfaces: one program for the stack holds one diffuse
    # term, so each image is refitted at its own m, as `fit` fits it alone.
    truths = (0.12, 0.3)
    images = np.stack([_reference("ggx", m, fresnel="dielectric",
                                  diffuse_term="rough", diffuse=(0.5, 0.3, 0.2))
                       for m in truths]).astype(np.float32)
    result = fs.fit_batch(images, _scene(), _model("ggx", fresnel="dielectric"),
                          supersample=2)
    assert np.allclose(np.asarray(result.material.roughness), truths, rtol=0.005)
    assert np.all(np.asarray(result.converged)) and np.all(
        np.asarray(result.adequate))


def test_mitsuba_rough_plastic_is_explained_by_the_rough_diffuse_term():
    # Mitsuba 3's roughplastic: the diffuse term is weighted by the rough surface's
    # transmittance, which the default diffuse term models; the smooth one's 1 − F
    # leaves its misfit at the silhouette.
    m = 0.25
    image, fitted = _mitsuba_case(96, (0.4, 0.3, 1.0), 16, {
        "type": "roughplastic", "distribution": "ggx", "alpha": m, "int_ior": 1.49,
        "ext_ior": 1.0, "diffuse_reflectance": {"type": "rgb",
                                                "value": [0.6, 0.35, 0.2]}})
    result = fs.fit(image, fitted, fs.GGX())
    assert bool(result.converged) and bool(result.adequate)
    assert float(result.material.roughness) == pytest.approx(m, rel=0.02)
    smooth = fs.fit(image, fitted, fs.GGX(diffuse="fresnel"))
    assert float(smooth.misfit) > float(result.misfit)
