"""notebooks/microfacet_equivalence.ipynb runs, its results hold, its outputs are
current.

Executed once per session in a process of its own started at collection
(`conftest.py`, `helpers.NotebookRun`), as `alpha_equivalence.ipynb` is. The fitted
roughness is GGX's lobe fitted to Phong's (`fs.equivalent_alpha`) on a 128×128
sphere lit from behind the viewer; its references are the converters' formulas,
evaluated here, and Walter et al.'s law, which holds where the lobes are sharp.
"""

import base64

import nbformat
import numpy as np
import pytest
from helpers import MICROFACET_NOTEBOOK

RULES = {
    "assimp/Blender": lambda ns: 1 - np.sqrt(np.minimum(ns, 1000) / 1000),
    "Blender 2.8x": lambda ns: 1 - np.sqrt(np.minimum(ns, 900)) / 30,
    "apertusvr": lambda ns: np.exp(-ns / 100) - 0.1,
    "three.js": lambda ns: np.ones_like(ns),
    "Walter on 4·Ns": lambda ns: (2 / (4 * ns + 2)) ** 0.25,
}


@pytest.fixture(scope="module")
def executed(microfacet_notebook_run):
    """`(executed notebook, results)` of a fresh execution."""
    try:
        return microfacet_notebook_run.wait(timeout=600)
    except RuntimeError as error:
        pytest.fail(str(error), pytrace=False)


def _csv(notebook) -> tuple[list[str], np.ndarray]:
    """The table the notebook prints: `(column names, rows)`."""
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            text = output.get("text", "")
            if output.get("output_type") == "stream" and text.startswith("ns,"):
                head, *body = text.strip().splitlines()
                rows = np.array([[float(v) for v in line.split(",")] for line in body])
                return head.split(","), rows
    raise AssertionError("no table in the notebook's outputs")


def test_every_cell_ran_and_every_fit_converged(executed):
    notebook, results = executed
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.execution_count is not None
            assert not any(o.output_type == "error" for o in cell.outputs)
    assert all(results["converged"])
    assert results["ns"][0] == 1 and results["ns"][-1] == 5000


def test_fitted_roughness_falls_and_meets_walters_law_for_sharp_lobes(executed):
    results = executed[1]
    ns, r = np.asarray(results["ns"], float), np.asarray(results["fitted_r"])
    assert np.all(np.diff(r) < 0) and np.all((r > 0) & (r < 1))
    # Sharp lobes: Blinn's exponent is 4·Ns (light behind the viewer), Beckmann's
    # m = √(2/(α + 2)), and GGX's peak is Beckmann's: within 5 %.
    walter = RULES["Walter on 4·Ns"](ns)
    sharp = ns >= 100
    np.testing.assert_allclose(r[sharp], walter[sharp], rtol=0.05)
    # Broad lobes are not Gaussians: at Ns = 1 the law is far rougher.
    assert walter[0] / r[0] > 1.1
    # The match is close where the lobes are sharp, not at Ns = 1.
    rms = np.asarray(results["rms"])
    assert rms[-1] < 0.03 and rms[0] > 3 * rms[-1]


def test_printed_table_holds_the_converters_formulas(executed):
    names, rows = _csv(executed[0])
    assert names[:2] == ["ns", "fitted"] and set(names[2:]) == set(RULES)
    ns = rows[:, 0]
    for k, name in enumerate(names[2:], start=2):
        np.testing.assert_allclose(rows[:, k], RULES[name](ns), atol=1e-4)
    # assimp's and Blender's rule: a mirror from Ns = 1000 on, against a fitted
    # roughness above 0.1.
    assimp = rows[:, names.index("assimp/Blender")]
    assert np.all(assimp[ns >= 1000] == 0) and np.all(rows[ns >= 1000, 1] > 0.1)


def test_committed_notebook_has_current_outputs(executed):
    committed = nbformat.read(MICROFACET_NOTEBOOK, as_version=4)
    assert MICROFACET_NOTEBOOK.stat().st_size < 3e5
    pngs = [o for cell in committed.cells for o in cell.get("outputs", [])
            if "image/png" in o.get("data", {})]
    assert len(pngs) == 1
    assert base64.b64decode(pngs[0]["data"]["image/png"])[:8] == b"\x89PNG\r\n\x1a\n"
    (old_names, old), (new_names, new) = _csv(committed), _csv(executed[0])
    assert old_names == new_names
    np.testing.assert_allclose(old, new, rtol=0.01, atol=1e-4)
