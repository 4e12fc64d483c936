"""Real photographs (`../shared/real/uw_balls/`: a matte grey and a chrome ball
under 12 calibrated lights, 8-bit): what a trustworthy answer is, as the folder's
README says. Skipped where the folder is absent (it is not part of the package)."""

import json

import pytest
from helpers import SHARED, run_cli

BALLS = SHARED / "real" / "uw_balls"
pytestmark = pytest.mark.skipif(not BALLS.is_dir(), reason="the real set is absent")
PICKS = (0,)  # one of the twelve lights (each photo costs seconds to fit)


def lights_file(tmp_path):
    lines = (BALLS / "lights.txt").read_text().splitlines()
    path = tmp_path / "lights.txt"
    path.write_text("".join(lines[i] + "\n" for i in PICKS))
    return path


def fit(capsys, ball, *options):
    images = [BALLS / f"{ball}.{i:02d}.png" for i in PICKS]
    status, out, err = run_cli(capsys, "fit", *images, "--mask",
                               BALLS / f"{ball}.mask.png", "--json", *options)
    records = [json.loads(line) for line in out.splitlines()]
    assert len(records) == len(PICKS), err
    return status, records


@pytest.mark.parametrize("light", ["given", "auto"])
def test_the_chrome_ball_gives_a_bound_not_a_number(capsys, tmp_path, light):
    """A mirror reflecting a lamp: a saturated disk with a sharp edge. No finite
    exponent is right; never a converged alpha, and what the image says is a
    lower bound."""
    options = (["--lights", lights_file(tmp_path)] if light == "given"
               else ["--light", "auto"])
    status, records = fit(capsys, "chrome", *options)
    assert status == 3
    for r in records:
        assert not r["converged"] and not r["identifiable"], r
        assert r["clipped"] > 0
        assert r["alpha_lower_bound"] is not None and r["alpha_lower_bound"] > 0


def test_the_grey_ball_has_no_exponent(capsys, tmp_path):
    """Matte paint: no highlight the image resolves, so alpha is not identifiable.
    (With `--light auto` a lobe of alpha 1.4 +/- 0.09 soaks up the paint's departure
    from Lambert, misfit 13-37, and counts as identifiable; still exit 3.)"""
    status, records = fit(capsys, "gray", "--lights", lights_file(tmp_path))
    assert status == 3
    for r in records:
        assert not r["identifiable"] and not r["converged"], r
