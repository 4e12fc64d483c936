"""The bench's foreign-image panel: data_synth renders fitshade did not shade.

The quick subset runs once (64 px, two compilations) and its rows are checked for
their shape and for what the fit must get right: no false success anywhere, and
the right answer where the case has a known one.
"""

import csv
import math

import pytest

from fitshade.bench import foreign, report
from fitshade.bench.stability import OUTCOMES


@pytest.fixture(scope="module")
def rows():
    return foreign.run(quick=True)


def test_every_row_has_every_column(rows):
    assert len(rows) == len(foreign.QUICK)
    assert {r["case"] for r in rows} == {c.name for c in foreign.QUICK}
    for r in rows:
        assert set(foreign.COLUMNS) <= set(r), set(foreign.COLUMNS) - set(r)
        assert r["kind"] in foreign.KINDS
        assert r["error"] == "", r["error"]
        assert r["supersample"] in (1, 2, 3, 4)
        assert math.isfinite(r["misfit"]) and r["misfit"] > 0


def test_outcomes_are_the_three_classes_and_none_is_a_false_success(rows):
    assert {r["outcome"] for r in rows} <= set(OUTCOMES)
    false = [(r["case"], r["alpha_fit"], r["misfit"]) for r in rows
             if r["outcome"] == "false success"]
    assert not false


def test_the_quick_subset_gets_the_right_answers(rows):
    by_kind = {}
    for r in rows:
        by_kind.setdefault(r["kind"], []).append(r)
    for r in by_kind["point-sampled"] + by_kind["anti-aliased"]:
        assert r["converged"] and r["alpha_err"] < foreign.EXACT_TOLERANCE, r
    assert [r["supersample"] for r in by_kind["point-sampled"]] == [1]
    assert [r["supersample"] for r in by_kind["anti-aliased"]] == [4]
    for r in by_kind["highlight-free"]:
        assert not r["identifiable"] and not r["converged"], r
    for r in by_kind["wrong sphere"] + by_kind["wrong light"]:
        assert not r["converged"] and not r["adequate"], r


@pytest.mark.parametrize("kind,converged,identifiable,alpha,expected", [
    ("highlight-free", True, True, 10.0, "false success"),
    ("highlight-free", False, True, 10.0, "failure"),
    ("highlight-free", False, False, 10.0, "correct"),
    ("wrong light", True, True, 60.0, "false success"),
    ("wrong light", True, True, 121.0, "correct"),
    ("wrong light", False, True, 60.0, "correct"),
    ("beckmann", True, True, 198.0 * 1.1, "correct"),
    ("beckmann", True, True, 198.0 * 1.2, "false success"),
    ("beckmann", False, True, 198.0, "failure"),
])
def test_outcome_against_each_kind_of_right_answer(kind, converged, identifiable,
                                                   alpha, expected):
    case = next(c for c in foreign.CASES if c.kind == kind
                and (kind != "beckmann" or c.roughness == 0.1))
    assert foreign.outcome(case, alpha, converged, identifiable) == expected


def test_the_truth_of_a_beckmann_lobe_is_the_blinn_relation():
    case = next(c for c in foreign.CASES if c.kind == "beckmann")
    m = case.roughness
    assert case.alpha_true == pytest.approx(2 / m**2 - 2)


def test_csv_chart_and_table(rows, tmp_path):
    path = tmp_path / "foreign.csv"
    report.write_csv(rows, foreign.COLUMNS, path)
    with open(path) as file:
        read = list(csv.DictReader(file))
    assert [r["case"] for r in read] == [r["case"] for r in rows]
    assert tuple(read[0]) == foreign.COLUMNS
    foreign.chart(rows, "test", tmp_path / "foreign.png")
    assert (tmp_path / "foreign.png").stat().st_size > 10_000
    table = foreign.markdown_table(rows)
    assert sum(line.startswith("| ") for line in table) == len(rows) + 1
    assert foreign.markdown_table([]) == []
