"""False alarms on the torque wheel: 20 effect-free brake-rig sets give a finding in at most one."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rig_control import CONTROL_SEEDS, control_results, false_alarms  # noqa: E402


def test_twenty_effect_free_rig_sets_give_at_most_one_torque_wheel_finding():
    res = control_results("torque_wheel")
    assert len(res) == len(CONTROL_SEEDS) == 20
    assert all(j["baseline"]["median_held_out_error"] < 5.0 for j in res)  # the noise floor, ~2.3 %
    alarms = false_alarms(res)
    assert len(alarms) <= 1, alarms
