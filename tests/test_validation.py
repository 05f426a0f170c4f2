"""`regen validate`'s rows: every row says fitted or predicted, its source and why its tolerance; rows that do not
apply to a car are listed as n/a (neither pass nor fail), never crash, and leave the exit code alone."""

from __future__ import annotations

import json
import math

import pytest

from regen.cli import main
from vehicle import validation as V
from vehicle.params import load_preset

ROW_TABLES = (V.EHB_STEP_ROWS, V.EHB_RAMP_ROWS, V.TORQUE_WHEEL_ROWS, V.FRICTION_ROWS, V.DISC_ROWS, V.ABS_ROWS,
              V.TORQUE_ERROR_ROWS, V.DRIVELINE_ROWS)
# the checks that need an EHB or an ABS, or the thesis car's pads: on a car without them they list their rows as
# n/a without simulating
EHB_OR_ABS_CHECKS = (V.ehb_step_checks, V.ehb_ramp_checks, V.torque_wheel_checks, V.friction_checks, V.abs_checks,
                     V.torque_error_checks)


def test_every_row_has_a_kind_a_source_and_a_reason():
    rows = [r for table in ROW_TABLES for r in table]
    assert len(rows) == len({r.check for r in rows})  # one row per figure
    assert {r.kind for r in rows} == {"fitted", "predicted"}
    for r in rows:
        assert r.source and r.reason, r.check
        assert r.criterion in ("abs", "max", "min") and r.tolerance >= 0.0, r.check
    # the predicted rows are there, and predicted
    predicted = " ".join(r.check for r in rows if r.kind == "predicted")
    for needle in ("measured torque", "stopping distance", "split:dry:ice", "ice", "snow", "wet",
                   "torque estimate error, OEM brakes, constant mu", "mu(T) and heat model", "10 bar step",
                   "30 bar step", "deceleration rise", "locks a wheel"):
        assert needle in predicted, needle


def test_a_row_refuses_an_unknown_kind_or_criterion():
    with pytest.raises(ValueError, match="kind = 'guessed'"):
        V.Check("x", 1.0, 1.0, "-", 0.1, "abs", "here", "guessed", "why")
    with pytest.raises(ValueError, match="criterion = 'near'"):
        V.Check("x", 1.0, 1.0, "-", 0.1, "near", "here", "fitted", "why")


def test_pass_follows_the_criterion():
    row = V.Row("x", 1.0, "-", 0.1, "abs", "here", "predicted", "why")
    assert row(1.1).passed and not row(1.2).passed and not row(math.nan).passed
    assert V.Row("x", 1.0, "-", 0.1, "max", "s", "fitted", "r")(1.1).passed
    assert not V.Row("x", 1.0, "-", 0.1, "max", "s", "fitted", "r")(1.11).passed
    assert not V.Row("x", 1.0, "-", 0.1, "min", "s", "fitted", "r")(0.89).passed
    na = row.not_applicable("no such system")
    assert na.passed is None and na.as_dict()["pass"] is None and na.as_dict()["ours"] is None


def test_rows_that_do_not_apply_to_the_bev_are_listed_and_its_abs_keeps_the_wheels_turning():
    bev = load_preset("bev-compact")
    assert not bev.has_ehb and bev.abs is not None
    for fn in EHB_OR_ABS_CHECKS:
        rows = fn(bev)
        if fn is V.abs_checks:  # the BEV has ABS: its wheels must not lock; the Saab's stopping distance is n/a
            assert [r.passed for r in rows] == [None, True, True, True, True, None], rows
            rows = [rows[0], rows[-1]]
        assert rows and all(r.criterion == "n/a" and r.passed is None and r.reason for r in rows), fn.__name__


def test_validate_counts_rows_that_do_not_apply_apart(monkeypatch, capsys):
    monkeypatch.setattr(V, "ALL_CHECKS", [V.ehb_step_checks, V.abs_checks])
    assert main(["validate", "--preset", "bev-compact"]) == 0
    out = capsys.readouterr().out
    assert "n/a" in out and "4 of 4 checks pass" in out and "do not apply to this car" in out
    assert main(["validate", "--preset", "bev-compact", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rows and all(r["kind"] in V.KINDS and r["source"] for r in rows)
    assert sum(r["pass"] is None for r in rows) == len(rows) - 4  # the EHB rows, the Saab's stop distance
