"""Replay of measured drives: the BEV plant follows a measured BMW i3 drive and predicts its battery energy."""

import json
from pathlib import Path

import pytest

from regen_env.cli import main
from vehicle.logs import read_log
from vehicle.params import load_preset
from vehicle.replay import median_abs_error_percent, replay

EXCERPT = Path(__file__).parent / "data" / "bmw_i3_excerpt.csv"


@pytest.fixture(scope="module")
def result():
    return replay(load_preset("bev-compact"), read_log(EXCERPT, "bmw-i3"))[0]


def test_replay_follows_the_measured_speed(result):
    assert result.speed_rms_error_mps < 0.2
    assert result.distance_km == pytest.approx(2.63, abs=0.01)


def test_replay_predicts_the_battery_energy_to_within_the_known_model_error(result):
    # one short urban excerpt with air-con: the plant under-predicts (missing auxiliaries, see docs). The battery
    # at rest feeds 300 W - 1 kW beyond the logged heating and air-con (docs/bmw_i3_replay.md); over these 400 s
    # that is 0.033-0.111 kWh of the 0.467 kWh, so the prediction lies at 76-93 % of the measurement, +-2 %
    assert result.measured_battery_energy_kwh == pytest.approx(0.467, abs=0.002)
    assert 0.74 * result.measured_battery_energy_kwh < result.predicted_battery_energy_kwh \
        < 0.95 * result.measured_battery_energy_kwh
    assert result.predicted_soc_change_percent < 0 and result.measured_soc_change_percent < 0
    assert median_abs_error_percent([result]) == pytest.approx(abs(result.battery_energy_error_percent))


def test_engine_car_replay_has_no_battery_prediction():
    r = replay(load_preset("saab-93-ehb"), read_log(EXCERPT, "bmw-i3"))[0]
    assert r.predicted_battery_energy_kwh is None and r.measured_battery_energy_kwh > 0


def test_cli_replay_json(capsys):
    assert main(["replay", "--log", str(EXCERPT), "--json"]) == 0
    obj = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"measured_battery_energy_kwh", "predicted_battery_energy_kwh"} <= set(obj)
    assert obj["predicted_battery_energy_kwh"] > 0


def test_cli_replay_folder_gives_the_logs_and_the_skipped_files(tmp_path, capsys):
    (tmp_path / "a.csv").write_bytes(EXCERPT.read_bytes())
    (tmp_path / "b.csv").write_bytes(EXCERPT.read_bytes())
    assert main(["replay", "--log", str(tmp_path), "--format", "bmw-i3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = out["logs"]
    assert out["skipped"] == [] and isinstance(rows, list) and len(rows) == 2
    assert rows[0]["predicted_battery_energy_kwh"] == pytest.approx(rows[1]["predicted_battery_energy_kwh"])
