"""The benchmark's machinery: the SciPy peer, the Pareto front, rows, CSV, charts."""

import argparse
import csv
import dataclasses
import inspect
import math

import numpy as np
import pytest
from helpers import png_round_trip

import data_synth
import fitshade.bench as bench
from fitshade.bench import cases, charts, peer, report, stability, sweep
from fitshade.bench.methods import DEFAULT, method_named
from fitshade.bench.timing import Repeats

_ONCE = Repeats(least=1, most=1, budget_s=0.0)


def test_pareto_front_of_a_hand_made_set():
    times = [1.0, 2.0, 3.0, 4.0, 5.0, 2.0, 0.5]
    errors = [5.0, 3.0, 4.0, 1.0, 1.0, 3.0, float("nan")]
    # (3, 4) is beaten by (2, 3); (5, 1) by (4, 1); the second (2, 3) ties the
    # first; a NaN error is never on the front, however fast.
    assert charts.pareto_front(times, errors) == [0, 1, 3]
    assert charts.pareto_front([], []) == []
    assert charts.pareto_front([2.0, 1.0], [1.0, 1.0]) == [1]


def _problem(model="phong", alpha=30.0, size=32, angle=30.0):
    case = cases.Case(model, size, alpha, angle)
    image, _ = cases.target(case)
    geom = peer.geometry(size, size, case.sphere, case.light, model)
    return case, image, geom


@pytest.mark.parametrize("model", ["phong", "blinn"])
def test_peer_jacobian_matches_finite_differences(model):
    _, image, geom = _problem(model, alpha=12.0)
    problem = peer.Problem.gather(image, geom)
    x = np.array([math.log(9.0), 0.01, 0.02, 0.03, 0.3, 0.2, 0.1, 0.5, 0.6, 0.7])
    jac = peer.jacobian(x, problem)
    step = 1e-6
    numeric = np.stack([
        (peer.residual(x + step * e, problem) - peer.residual(x - step * e, problem))
        / (2 * step) for e in np.eye(10)], axis=1)
    assert jac.shape == (3 * problem.target.shape[0], 10)
    np.testing.assert_allclose(jac, numeric, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("model", ["phong", "blinn"])
@pytest.mark.parametrize("method", ["lm", "trf"])
def test_peer_recovers_alpha_on_a_noiseless_image(model, method):
    case, image, geom = _problem(model, alpha=30.0, size=48)
    result = peer.fit(image, geom, method=method)
    assert result.converged
    assert cases.alpha_error(result.alpha, case.alpha) < 1e-6
    assert cases.specular_error(result.specular, case.specular) < 1e-6
    np.testing.assert_allclose(result.diffuse, case.diffuse, atol=1e-6)


def test_peer_is_written_without_fitshade():
    source = inspect.getsource(peer)
    imports = [line for line in source.splitlines()
               if line.strip().startswith(("import ", "from "))]
    assert not any("fitshade" in line or line.strip().startswith("from .")
                   for line in imports)


def test_noisy_case_is_an_8_bit_round_trip_with_clipped_pixels_excluded(tmp_path):
    case = cases.Case("phong", 48, 20.0, 0.0, noise=0.01, seed=2,
                      specular=(1.5, 1.2, 1.0), supersample=2)
    image, exclude = cases.target(case)
    assert exclude.any()
    # Clipped pixels decode to exactly 1 in some channel, and only they do.
    np.testing.assert_array_equal(exclude, np.any(image >= 1.0, axis=-1))
    # The same noisy render written to an 8-bit sRGB PNG and read back by fitshade
    # gives the same pixels and the same clipped ones.
    render, _ = cases.target(dataclasses.replace(case, noise=0.0))
    loaded = png_round_trip(tmp_path, data_synth.add_noise(render, case.noise,
                                                           case.seed))
    assert loaded.bits == 8 and loaded.colorspace == "srgb"
    np.testing.assert_array_equal(loaded.linear, image.astype(np.float32))
    np.testing.assert_array_equal(loaded.clipped, exclude)
    clean, none_excluded = cases.target(cases.Case("phong", 48, 20.0))
    assert not none_excluded.any() and clean.max() < 1.0


def test_outcome_classes():
    assert cases.outcome(True, 0.01) == "correct"
    assert cases.outcome(True, 0.06) == "false success"
    assert cases.outcome(False, 0.06) == "failure"
    assert cases.outcome(False, 0.0) == "failure"
    assert cases.alpha_error(float("nan"), 3.0) == math.inf


@pytest.fixture(scope="module")
def peer_rows():
    config = sweep.Config("scipy-lm", "phong", "float64", 32, alphas=(10.0,))
    return sweep.run_config(config, _ONCE)


def test_sweep_rows_of_the_peer(peer_rows):
    assert [r["noise"] for r in peer_rows] == [0.0, 0.01]
    assert [r["supersample"] for r in peer_rows] == [1, 2]
    exact, noisy = peer_rows
    assert exact["converged"] and exact["alpha_err"] < 1e-6
    assert noisy["alpha_err"] < 0.1
    assert all(r["time_s"] > 0 and math.isnan(r["compile_s"]) for r in peer_rows)


def test_sweep_rows_of_fitshade():
    # 60 px, an image size no other test fits, so that the first call compiles
    # whatever ran before (clearing JAX's caches instead would make the tests after
    # this one compile again what earlier ones had compiled).
    config = sweep.Config(DEFAULT, "phong", "float32", 60, alphas=(10.0,))
    rows = sweep.run_config(config, _ONCE)
    assert len(rows) == 2 and not any(r["error"] for r in rows)
    assert rows[0]["converged"] and rows[0]["alpha_err"] < 1e-4
    assert rows[0]["compile_s"] > 0 and rows[0]["first_call_s"] > rows[0]["time_s"]
    assert isinstance(rows[0]["identifiable"], bool)


def test_csv_has_every_column(tmp_path, peer_rows):
    path = tmp_path / "sweep.csv"
    report.write_csv(peer_rows, sweep.COLUMNS, path)
    with open(path) as file:
        reader = csv.DictReader(file)
        read = list(reader)
    assert tuple(reader.fieldnames) == sweep.COLUMNS
    assert len(read) == 2
    assert float(read[0]["alpha_err"]) == pytest.approx(peer_rows[0]["alpha_err"],
                                                        rel=1e-5, abs=1e-18)
    assert read[0]["compile_s"] == ""  # the peer compiles nothing


def _fake_rows(peer_rows):
    """Peer rows plus made-up fitshade rows at two sizes, for the charts."""
    rows = list(peer_rows)
    for size in (32, 64):
        for noise in (0.0, 0.01):
            for dtype, t, err in (("float32", 0.004, 1e-7), ("float64", 0.006, 1e-13)):
                rows.append(dict(peer_rows[0], method=DEFAULT, family="least squares",
                                 dtype=dtype, size=size, noise=noise, alpha_true=30.0,
                                 time_s=t * size / 32, alpha_err=err + noise,
                                 converged=True, compile_s=9.0))
    for row in rows:
        row["alpha_true"] = 30.0
    return rows


def test_charts_and_summary(tmp_path, peer_rows):
    rows = _fake_rows(peer_rows)
    grid = stability.Grid(size=32, true_alphas=(3.0, 30.0), init_alphas=(1.0, 100.0),
                          angles=(0.0,))
    stability_rows = stability.map_method("scipy-lm", grid)
    assert len(stability_rows) == 4 + 2
    assert {r["outcome"] for r in stability_rows} <= set(stability.OUTCOMES)
    names = [DEFAULT, "scipy-lm"]
    title = f"test — {report.machine()} — {report.today()}"
    outputs = {
        "speed_accuracy.png": lambda p: charts.speed_accuracy(rows, 32, names, title,
                                                              p),
        "time_vs_size.png": lambda p: charts.time_vs_size(rows, "phong", 30.0, names,
                                                          title, p),
        "compile.png": lambda p: charts.compile_cost(rows, 32, names, title, p),
        "stability.png": lambda p: charts.stability_map(stability_rows, grid, title,
                                                        p),
    }
    for name, draw in outputs.items():
        draw(tmp_path / name)
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    head = dict(size=32, case=dict(alpha=30.0, angle=30.0, noise=0.01),
                first_call_s=10.0, compile_s=9.9, fitshade_s=0.002,
                fitshade_repeats=70, fitshade_after_pause_s=0.003,
                fitshade_alpha_err=1e-3, fitshade_specular_err=1e-3,
                fitshade_converged=True)
    for method in ("lm", "trf"):
        head.update({f"scipy_{method}_s": 0.2, f"scipy_{method}_alpha_err": 1e-3,
                     f"scipy_{method}_specular_err": 1e-3,
                     f"scipy_{method}_converged": True, f"ratio_{method}": 100.0})
    batch = dict(size=64, batch=8, devices=1, fits_per_s=3000.0, converged=8,
                 median_alpha_err=1e-3, false_successes=0, compile_s=5.0)
    text = report.summary(head, batch, rows, stability_rows, ref_size=32, quick=True,
                          machine_text=report.machine(), backend_text="JAX",
                          date=report.today())
    assert "| fitshade `fit`, default solver, float32 | 2 | 1 |" in text
    assert "| 100.0 |" in text and "3,000 fits/s" in text
    assert "Pareto front" in text and "| scipy-lm |" in text


def test_command_line_interface(monkeypatch, capsys):
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    args = parser.parse_args([])
    assert args.out == "bench-out" and not args.quick
    assert parser.parse_args(["--quick", "--out", "x"]).quick
    # A missing optional dependency: a one-line message and exit code 2.
    real = bench.importlib.util.find_spec
    monkeypatch.setattr(bench.importlib.util, "find_spec",
                        lambda name: None if name == "scipy" else real(name))
    assert bench.run(args) == 2
    message = capsys.readouterr().err
    assert "scipy" in message and message.count("\n") == 1
    monkeypatch.undo()
    assert bench.run(parser.parse_args(["--methods", "LM,Simplex"])) == 2
    assert "Simplex" in capsys.readouterr().err


def test_quick_plan_is_a_subset_of_the_full_plan():
    quick, full = bench.plan(True), bench.plan(False)
    assert set(quick.ref_methods) <= set(full.ref_methods)
    assert set(full.ref_methods) == {m.name for m in bench.METHODS}
    here, x64 = bench.configs(full)
    assert all(c.dtype == "float64" for c in x64)
    assert {c.size for c in here} == set(bench.SIZES)


def test_photos_panel_under_quick_writes_its_files(tmp_path, monkeypatch):
    from fitshade.bench import photos

    quick, full = photos.QUICK, photos.FULL
    assert set(quick.blurs) <= set(full.blurs) and set(quick.clipped) <= set(
        full.clipped)
    assert full.blurs == (0.0, 0.5, 1.0, 2.0) and full.clipped == (0.0, 0.3, 0.6, 0.9)
    assert len(full.noises) == 3 and len(full.seeds) > 1
    # The quick panel cut to its base image and one clipped one (one compiled
    # program), run as `fitshade bench --quick --only-photos` runs it.
    tiny = dataclasses.replace(quick, blurs=(0.0,), clipped=(0.0, 0.3), noises=())
    monkeypatch.setattr(photos, "QUICK", tiny)
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    out = tmp_path / "out"
    assert bench.run(parser.parse_args(["--quick", "--only-photos", "--out",
                                        str(out)])) == 0
    assert (out / "photos.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "photos.csv") as file:
        read = list(csv.DictReader(file))
    assert [(r["axis"], float(r["value"])) for r in read] == [
        ("blur", 0.0), ("clipped", 0.0), ("clipped", 0.3)]
    assert all(r["outcome"] in stability.OUTCOMES and not r["error"] for r in read)
    # The base image (16-bit, noise 0.004, the highlight some 5 px wide) is the
    # model's: its right answer is claimed.
    base = read[0]
    assert base["converged"] == "True" and base["outcome"] == "correct", base
    assert abs(float(base["alpha_fit"]) / tiny.alpha - 1) < 0.02
    assert int(read[2]["clipped"]) > 0
    text = (out / "photos.md").read_text()
    assert "Photo-like images" in text and "| highlight clipped (share) | 0.3 |" in text


def test_full_bench_fits_and_maps_a_rough_plastic_and_quick_does_not():
    quick, full = bench.plan(True), bench.plan(False)
    here, _ = bench.configs(full)
    ggx = [c for c in here if c.model == "ggx"]
    assert {c.method for c in ggx} == set(full.microfacet_methods)
    assert DEFAULT in full.microfacet_methods and all(c.size == 256 for c in ggx)
    # The SciPy peer fits Phong and Blinn only.
    assert not any(method_named(c.method).is_peer for c in ggx)
    assert [g.model for g in full.stability_grids].count("ggx") == 1
    assert not any(c.model == "ggx" for c in bench.configs(quick)[0])
    assert {g.model for g in quick.stability_grids} == {"phong"}
    names = [bench.stability_chart(g) for g in full.stability_grids]
    assert names == ["stability.png", "stability_noisy.png", "stability_ggx.png"]


@pytest.fixture(scope="module")
def rough_plastic_rows():
    # data_synth's GGX rough plastic (m = 0.2), fitted by the default method: the
    # sweep's rows, then the stability map's from another start and its own.
    config = sweep.Config(DEFAULT, "ggx", "float32", 64, noises=(0.0,),
                          alphas=(25.0,))
    grid = stability.Grid(size=64, model="ggx", true_alphas=(25.0,),
                          init_alphas=(100.0,), angles=(30.0,))
    return sweep.run_config(config, _ONCE), stability.map_method(DEFAULT, grid), grid


def test_rough_plastic_is_recovered_in_the_sweep_and_the_map(rough_plastic_rows,
                                                            tmp_path):
    rows, stability_rows, grid = rough_plastic_rows
    assert len(rows) == 1 and not rows[0]["error"]
    # The exponent 1/m² within 0.5 %, the specular colour to 2e-3: the model
    # fitted is the one data_synth drew (their rough transmittance tables, two
    # quadratures, agree to about 1e-3, which moves alpha by 0.2 % here).
    assert rows[0]["converged"] and rows[0]["alpha_err"] < 5e-3
    assert rows[0]["specular_err"] < 2e-3
    assert [r["outcome"] for r in stability_rows] == ["correct", "correct"]
    title = f"test — {report.machine()} — {report.today()}"
    charts.stability_map(stability_rows, grid, title, tmp_path / "s.png")
    assert (tmp_path / "s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    phong = [dict(r, model="phong") for r in stability_rows]
    lines = report.stability_tables(phong + stability_rows)
    assert sum(line.startswith("Stability map (phong") for line in lines) == 1
    assert sum(line.startswith("Stability map (ggx") for line in lines) == 1
