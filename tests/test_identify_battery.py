"""The battery_voltage calibration: the pack alone under the logged power. Effects hidden in "measured" logs
(tests/identify_battery_synth.py, from a seed the code under test never sees) must be named and fitted, the
held-out error cut by >= 60 %; effect-free logs give no finding in at least 19 of 20 seeds; an effect outside
the library lands in `unexplained` with the signal it follows. docs/calibration.md has the table."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from identify_battery_synth import TRUTH, effect_of_seed, make_battery_drives  # noqa: E402
from identify_checks import injected_fit  # noqa: E402

from vehicle import driveline as D  # noqa: E402
from vehicle.identify import calibrate_many  # noqa: E402
from vehicle.identify.library import library_names  # noqa: E402
from vehicle.identify.replay import (  # noqa: E402
    EnvSpec,  # noqa: E402
    prepare_drives,
    run_envs,
)
from vehicle.params import load_preset  # noqa: E402

# tolerance on the first parameter per effect (absolute), stated here and in docs/calibration.md
TOLERANCE = {"battery_resistance": 0.003, "battery_resistance_vs_temperature": 1500.0, "battery_ocv_curve": 0.003,
             "battery_polarisation": 0.004, "battery_capacity": 0.8}


@pytest.fixture(scope="module")
def bev():
    return load_preset("bev-compact")


def test_generator_covers_the_library(bev):
    assert set(TRUTH) == set(library_names(bev, "battery_voltage"))
    assert {effect_of_seed(s) for s in range(len(TRUTH))} == set(TRUTH)


@pytest.fixture(scope="module")
def hidden(bev):
    made = [make_battery_drives(s, effect_of_seed(s)) for s in range(len(TRUTH))]
    res = calibrate_many(bev, [m[0] for m in made], target="battery_voltage")
    return [(truth, r.as_json()) for (_, truth), r in zip(made, res, strict=True)]


@pytest.mark.parametrize("seed", range(len(TRUTH)))
def test_hidden_battery_effect_named_fitted_and_cut(hidden, seed):
    truth, j = hidden[seed]
    params = injected_fit(truth, j, seed)
    assert abs(params[0]["value"] - truth["value"]) <= TOLERANCE[truth["effect"]], (truth, params[0])
    assert params[0]["ci"][0] - TOLERANCE[truth["effect"]] <= truth["value"] <= params[0]["ci"][1] \
        + TOLERANCE[truth["effect"]], (truth, params[0])


@pytest.fixture(scope="module")
def effect_free_and_entropic(bev):
    sets = [make_battery_drives(s, None)[0] for s in range(20)] + [make_battery_drives(7, "entropic")[0]]
    return [r.as_json() for r in calibrate_many(bev, sets, target="battery_voltage")]


def test_effect_free_battery_logs_give_no_finding(effect_free_and_entropic):
    alarms = {s: [f["effect"] for f in j["findings"]] for s, j in enumerate(effect_free_and_entropic[:20])
              if j["findings"]}
    assert len(alarms) <= 1, alarms
    # the replay of the pack that drew the power is exact but for the sensors: RMS 0.1-0.2 V of ~380 V
    assert max(j["baseline"]["median_held_out_error"] for j in effect_free_and_entropic[:20]) < 0.03


def test_ocv_temperature_dependence_outside_the_library_lands_in_unexplained(effect_free_and_entropic):
    """A cell OCV that rises with temperature (no library effect has it) is no finding, and the residual's
    correlation with the pack temperature is reported."""
    j = effect_free_and_entropic[-1]
    assert j["findings"] == [], j["findings"]
    assert "battery_temperature_c" in [u["signal"] for u in j["unexplained"]], j["unexplained"]


def test_battery_side_replay_is_the_pack_model_under_the_logged_power(bev):
    """The replay's voltage is the one battery model's (vehicle.driveline.Battery stepped by hand here at the
    log's step means of V * I and its pack temperature, with an RC branch and a temperature-dependent
    resistance): the same within float rounding, window by window."""
    logs, _ = make_battery_drives(3, None, n_drives=2)
    drives = prepare_drives(bev, logs, target="battery_voltage")
    model = {"battery.polarisation_resistance_ohm": 0.05, "battery.resistance_activation_energy_j_per_mol": 25000.0}
    pred = run_envs(bev, drives, [EnvSpec.of(0, model)])[0]
    lg, d = logs[0], drives[0]
    p = bev.replace(**model).battery
    t = lg.time_s - lg.time_s[0]
    e = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(t) * (lg.battery_power_w()[1:] + lg.battery_power_w()[:-1]))])
    k = int(round(d.t_s[-1] / 0.1))
    t_k = np.arange(k + 1) * 0.1
    power = np.diff(np.interp(t_k, t, e)) / 0.1
    temp = np.interp(0.5 * (t_k[1:] + t_k[:-1]), t, lg.signal("battery_temperature_c"))
    bat = D.Battery(p, 1, initial_soc_percent=float(lg.signal("soc_percent")[0]), dt_s=0.1,
                    initial_temperature_c=temp[0])
    v = np.zeros(k)
    for i in range(k):
        bat.state["temperature_c"] = temp[i]
        bat.step(power[i], 0.1, ambient_temperature_c=d.conditions["ambient_temperature_c"])
        v[i] = bat.state["terminal_voltage_v"][0]
    np.testing.assert_allclose(pred.target, v.reshape(-1, 20).mean(axis=1), rtol=1e-12)
    assert math.isfinite(float(np.sum(pred.target)))


def test_real_excerpt_voltage_reads_the_ocv_curve_offset(tmp_path):
    """The shipped i3 excerpt (TripA01's first 400 s, SOC 87-85 %) cut into three drives: the command runs on
    the pack's voltage, the nominal pack reads low (the preset's representative OCV table: 4 V low at 86 %
    in docs/bmw_i3_replay.md), and the OCV-curve candidate fits a positive cell offset that removes most of it."""
    import contextlib
    import io
    import json

    from regen.cli import main

    src = Path(__file__).resolve().parent / "data" / "bmw_i3_excerpt.csv"
    lines = src.read_bytes().decode("latin-1").splitlines(keepends=True)
    n = (len(lines) - 1) // 3
    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(3):
        (folder / f"Trip{k}.csv").write_bytes("".join([lines[0]] + lines[1 + k * n:1 + (k + 1) * n]).encode("latin-1"))
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", "--preset", "bev-compact", "--log", str(folder), "--format", "bmw-i3",
                   "--target", "battery_voltage", "--candidates", "battery_ocv_curve,battery_resistance",
                   "--out", str(tmp_path / "out"), "--json"])
    assert rc == 0
    j = json.loads(buf.getvalue().strip().splitlines()[-1])
    assert all(e > 0.5 for e in j["baseline"]["per_drive"].values()), j["baseline"]
    row = next(c for c in j["candidates"] if c["effect"] == "battery_ocv_curve")
    offset = row["parameters"][0]
    assert offset["name"] == "battery.ocv_offset_cell_v" and 0.02 < offset["value"] < 0.2, offset
    assert row["held_out_error"] < 0.5 * j["baseline"]["median_held_out_error"], row
