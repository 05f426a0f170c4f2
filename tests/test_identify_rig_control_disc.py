"""False alarms on the disc temperature: 20 effect-free brake-rig sets give a finding in at most one."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rig_control import CONTROL_SEEDS, control_results, false_alarms  # noqa: E402


def test_twenty_effect_free_rig_sets_give_at_most_one_disc_temperature_finding():
    res = control_results("disc_temperature")
    assert len(res) == len(CONTROL_SEEDS) == 20
    assert all(j["baseline"]["median_held_out_error"] < 2.0 for j in res)  # the noise floor, 0.5-0.9 %
    alarms = false_alarms(res)
    assert len(alarms) <= 1, alarms
