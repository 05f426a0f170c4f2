"""False alarms on the brake rig (at least 20 effect-free seeds, no finding in at least 19): the EHB campaign
without a hidden effect, torque wheels and disc temperatures logged, seeds the pipeline never sees; the 20 sets
are made once and calibrated on the torque wheel and on the disc temperature."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from identify_thesis_synth import RIG_DRIVES, RIG_LAPS, make_lap_drives  # noqa: E402

from vehicle.identify import calibrate_many  # noqa: E402
from vehicle.params import load_preset  # noqa: E402

CONTROL_SEEDS = tuple(range(200, 220))
FLOOR = {"torque_wheel": 5.0, "disc_temperature": 2.0}  # the replay's own error: noise, quantisation (~2.3 / ~0.8 %)


@pytest.fixture(scope="module")
def sets():
    return [make_lap_drives(s, n_drives=RIG_DRIVES, laps=RIG_LAPS, disc_temperatures=True)[0] for s in CONTROL_SEEDS]


@pytest.mark.parametrize("target", ["torque_wheel", "disc_temperature"])
def test_twenty_effect_free_rig_sets_give_at_most_one_finding(sets, target):
    res = [r.as_json() for r in calibrate_many(load_preset("saab-93-ehb"), sets, target=target)]
    assert len(res) == len(CONTROL_SEEDS) == 20
    assert all(j["baseline"]["median_held_out_error"] < FLOOR[target] for j in res)
    alarms = [(s, [(f["effect"], f["p_value"]) for f in j["findings"]])
              for s, j in zip(CONTROL_SEEDS, res, strict=True) if j["findings"]]
    assert len(alarms) <= 1, alarms
