"""notebooks/alpha_equivalence.ipynb runs, its results hold, its outputs are current.

The notebook is executed once per session, in a process of its own started when the
tests are collected (`conftest.py`, `helpers.NotebookRun`), and writes its key results
to a JSON file named by `FITSHADE_NOTEBOOK_RESULTS`. The fitted ratios are those of
`fs.equivalent_alpha` on a 256×256 orthographic sphere, α_Phong from 1 to 1000 and light
angles θ from 0° to 80°. The tests read both those results and what the executed
notebook shows a reader.
"""

import base64
import math
import re

import nbformat
import numpy as np
import pytest
from helpers import NOTEBOOK


@pytest.fixture(scope="module")
def executed(notebook_run):
    """`(executed notebook, results)` of a fresh execution."""
    try:
        return notebook_run.wait(timeout=1200)
    except RuntimeError as error:
        pytest.fail(str(error), pytrace=False)


@pytest.fixture(scope="module")
def results(executed):
    results = executed[1]
    ratio = np.asarray(results["ratio"])
    angles = np.asarray(results["angles_deg"])
    alphas = np.asarray(results["alpha_phong"])
    assert ratio.shape == (angles.size, alphas.size)
    return results, ratio, angles, alphas


def test_every_cell_ran_without_error(executed):
    notebook, _ = executed
    for cell in notebook.cells:
        if cell.cell_type != "code":
            continue
        assert cell.execution_count is not None
        for output in cell.outputs:
            assert output.output_type != "error", output


def test_all_fits_converged(results):
    assert np.all(results[0]["converged"])


def test_folklore_holds_at_zero_angle_for_moderate_alpha(results):
    # θ = 0, α_Phong in [10, 200]: the ratio is close to 4 (≈ 4.2 at 10, → 4).
    _, ratio, angles, alphas = results
    band = (alphas >= 10 - 1e-9) & (alphas <= 200)
    assert band.sum() >= 5
    at_zero = ratio[list(angles).index(0), band]
    assert np.all((at_zero >= 3.9) & (at_zero <= 4.3)), at_zero


def test_ratio_far_above_four_at_alpha_one(results):
    _, ratio, angles, alphas = results
    value = ratio[list(angles).index(0), np.argmin(np.abs(alphas - 1))]
    assert 6.0 < value < 6.9


def test_ratio_falls_with_angle(results):
    _, ratio, _, _ = results
    assert np.all(np.diff(ratio, axis=0) < 0)
    assert results[0]["ratio_falls_with_angle"]


def test_half_angle_law_approached_from_above(results):
    raw, ratio, angles, alphas = results
    law = 4 * np.cos(np.radians(angles) / 2)
    np.testing.assert_allclose(raw["half_angle_ratio"], law, rtol=1e-6)
    excess = ratio / law[:, None] - 1
    assert np.all(excess > -1e-3)
    # Within 2 % from α_Phong ≈ 30 on (DESIGN.md), at every angle up to 80°.
    assert np.all(excess[:, alphas >= 30] < 0.02)
    # About 5 % above at α_Phong = 10, θ = 0; still falling towards the law.
    assert 0.03 < excess[0, np.argmin(np.abs(alphas - 10))] < 0.07
    assert np.all(np.diff(excess, axis=1) < 1e-3)


def test_off_axis_mismatch_tends_to_gaussian_limit(results):
    raw, _, angles, _ = results
    relative = np.asarray(raw["relative_mismatch"])
    c = np.cos(np.radians(angles) / 2)
    limit = (1 - c) / (1 + c)
    # At the largest exponent, every angle from 30° on is within 10 % of the limit.
    off_axis = angles >= 30
    np.testing.assert_allclose(relative[off_axis, -1], limit[off_axis], rtol=0.1)
    assert relative[0, -1] < 1e-3


def test_geometry_and_normalisation_checks(results):
    raw = results[0]
    assert raw["coplanar_max_error_rad"] < 1e-9
    energy = raw["normalisation_energy"]
    np.testing.assert_allclose(energy["Phong"], 1, rtol=1e-4)
    np.testing.assert_allclose(energy["Blinn (exact)"], 1, rtol=1e-4)
    # The approximate Blinn factor over-reflects at moderate exponents.
    assert max(energy["Blinn (approximate)"]) > 1.02


def test_table_agrees_with_the_sweep(results):
    # The conversion table (its own fits) matches the sweep where the two grids meet.
    raw, ratio, angles, alphas = results
    table = raw["table"]
    for k, theta in enumerate(table["angles_deg"]):
        if theta not in list(angles):
            continue
        for r, alpha in enumerate(table["alpha_phong"]):
            j = np.flatnonzero(np.isclose(alphas, alpha))
            if j.size:
                fitted = table["alpha_blinn"][r][k]
                expected = ratio[list(angles).index(theta), j[0]] * alpha
                assert math.isclose(fitted, expected, rel_tol=1e-3)
    m = np.asarray(table["beckmann_m"])
    np.testing.assert_allclose(m, np.sqrt(2 / (np.asarray(table["alpha_blinn"]) + 2)))


def _csv_table(notebook) -> tuple[list[float], dict]:
    """The conversion table the notebook prints as CSV: `(θ in degrees, {α_Phong:
    [α_Blinn at each θ]})`."""
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            text = output.get("text", "")
            stream = output.get("output_type") == "stream"
            if stream and text.startswith("alpha_phong,"):
                head, *body = text.strip().splitlines()
                angles = [float(name.removeprefix("blinn_at_").removesuffix("deg"))
                          for name in head.split(",")[1:]]
                rows = [line.split(",") for line in body]
                table = {float(row[0]): [float(v) for v in row[1:]] for row in rows}
                return angles, table
    raise AssertionError("no conversion table in the notebook's outputs")


def _shown_text(notebook) -> list[str]:
    """Every text the executed notebook shows: streams, Markdown and plain text."""
    texts = []
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            texts.append(output.get("text", ""))
            data = output.get("data", {})
            texts += [data.get("text/markdown", ""), data.get("text/plain", "")]
    return [t for t in texts if t]


def test_shown_numbers_are_finite(executed):
    shown = _shown_text(executed[0])
    assert len(shown) >= 10
    for text in shown:
        assert not re.search(r"\b(nan|inf)\b", text, re.IGNORECASE), text


def test_printed_table_follows_the_half_angle_law(executed):
    # The table a reader copies: α_Blinn / α_Phong approaches 4·cos(θ/2) from above
    # and is within 2 % of it from α_Phong = 30 on, at every angle of the table.
    angles, table = _csv_table(executed[0])
    assert angles == [0, 15, 30, 45, 60, 75]
    law = 4 * np.cos(np.radians(angles) / 2)
    shiny = [alpha for alpha in table if alpha >= 30]
    assert len(shiny) >= 4
    for alpha, blinn in table.items():
        ratio = np.asarray(blinn) / alpha
        assert np.all(np.isfinite(ratio))
        assert np.all(np.diff(ratio) < 0)  # falls with the light angle
        assert np.all(ratio / law - 1 > -2e-3)
        if alpha in shiny:
            assert np.all(ratio / law - 1 < 0.02), (alpha, ratio)


def test_printed_table_is_far_above_four_at_alpha_one(executed):
    angles, table = _csv_table(executed[0])
    ratio = np.asarray(table[1.0])
    assert 6.0 < ratio[angles.index(0)] < 6.9
    # Broad lobes are not Gaussians: at every angle, far above the law.
    assert np.all(ratio / (4 * np.cos(np.radians(angles) / 2)) > 1.4)


def test_committed_notebook_has_current_outputs(executed):
    # Readers see the committed outputs: they must be there, modest in size, and made
    # by the current code (the table agrees with a fresh run).
    committed = nbformat.read(NOTEBOOK, as_version=4)
    assert NOTEBOOK.stat().st_size < 1.5e6
    pngs = [
        output
        for cell in committed.cells
        for output in cell.get("outputs", [])
        if "image/png" in output.get("data", {})
    ]
    assert len(pngs) >= 6
    for output in pngs:
        assert base64.b64decode(output["data"]["image/png"])[:8] == b"\x89PNG\r\n\x1a\n"
    for cell in committed.cells:
        if cell.cell_type == "code":
            assert cell.execution_count is not None
            assert not any(o.output_type == "error" for o in cell.outputs)
    (old_angles, old), (new_angles, new) = _csv_table(committed), _csv_table(
        executed[0])
    assert old_angles == new_angles and old.keys() == new.keys()
    for alpha in old:
        np.testing.assert_allclose(old[alpha], new[alpha], rtol=0.01)
