"""Replay of measured drives: the BEV plant follows a measured BMW i3 drive and predicts its battery energy."""

import json
from pathlib import Path

import pytest

from regen.cli import main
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


def test_air_density_follows_the_standard_atmosphere():
    from vehicle.road import air_density_kg_m3

    # ISO 2533 table: 1.2250 kg/m^3 at sea level (15 degC), 1.1117 at 1000 m (8.5 degC), 0.9091 at 3000 m (-4.5 degC)
    assert air_density_kg_m3(0.0, 15.0) == pytest.approx(1.2250, abs=2e-4)
    assert air_density_kg_m3(1000.0, 8.5) == pytest.approx(1.1117, abs=2e-4)
    assert air_density_kg_m3(3000.0, -4.5) == pytest.approx(0.9091, abs=2e-4)
    # ideal gas at one pressure: density inversely proportional to the absolute temperature
    assert air_density_kg_m3(574.0, 35.0) / air_density_kg_m3(574.0, 5.0) == pytest.approx(278.15 / 308.15)
    with pytest.raises(ValueError, match=r"altitude_m = 12000.0: expected finite metres within -500 .. 6000"):
        air_density_kg_m3(12_000.0, 15.0)
    # every accepted condition gives a density the preset parameter takes
    from vehicle.params import load_preset

    for h, t in ((-500.0, -60.0), (6000.0, 60.0), (0.0, -40.0)):
        load_preset("bev-compact").replace(**{"chassis.air_density_kg_m3": float(air_density_kg_m3(h, t))})
    with pytest.raises(ValueError, match="temperature_c .* -60 .. 60"):
        air_density_kg_m3(0.0, float("nan"))


def test_replay_takes_the_air_density_from_the_logs_elevation_and_ambient_temperature(result):
    import dataclasses

    from vehicle.road import air_density_kg_m3

    log = read_log(EXCERPT, "bmw-i3")
    rho = air_density_kg_m3(log.signal("elevation_m").mean(), log.signal("ambient_temperature_c").mean())
    assert 1.05 < rho < 1.15  # Munich, ~520 m, summer
    assert result.air_density_kg_m3 == pytest.approx(rho)
    # without elevation the preset's density stays; 2000 m higher (the same grades) the thinner air needs less energy
    flat = dataclasses.replace(log, signals={k: v for k, v in log.signals.items() if k != "elevation_m"})
    assert flat.preset_values() == {"sim.ambient_temperature_c": pytest.approx(
        log.signal("ambient_temperature_c").mean())}
    assert flat.preset_values(ambient=False) == {}
    high = dataclasses.replace(log, signals={**log.signals, "elevation_m": log.signal("elevation_m") + 2000.0})
    up = replay(load_preset("bev-compact"), high)[0]
    assert up.air_density_kg_m3 == pytest.approx(air_density_kg_m3(log.signal("elevation_m").mean() + 2000.0,
                                                                   log.signal("ambient_temperature_c").mean()))
    assert up.predicted_battery_energy_kwh < result.predicted_battery_energy_kwh


def test_an_ambient_the_user_sets_wins_over_the_logs(capsys, monkeypatch, tmp_path):
    """Each log's plant runs in the ambient it measured (MeasuredLog.preset_values), unless --set gives one."""
    import vehicle.identify.pipeline as Pl
    import vehicle.replay as R

    seen: dict = {}
    real = R.replay

    def spy(*args, **kw):
        seen.update(kw)
        return real(*args, **kw)

    def stub(*args, **kw):
        seen.update(kw)
        raise ValueError("stub reached")

    monkeypatch.setattr(R, "replay", spy)
    monkeypatch.setattr(Pl, "calibrate_stages", stub)
    for extra, from_log in (((), True), (("--set", "sim.ambient_temperature_c=35"), False)):
        assert main(["replay", "--log", str(EXCERPT), "--format", "bmw-i3", "--json", *extra]) == 0
        assert seen.pop("ambient_from_log") is from_log
        assert main(["calibrate", "--log", str(EXCERPT), "--format", "bmw-i3", "--out", str(tmp_path / "c"),
                     *extra]) == 2
        assert "stub reached" in capsys.readouterr().err and seen.pop("ambient_from_log") is from_log


def test_a_density_the_user_sets_wins_over_the_logs_air(capsys):
    def rho(*extra):
        assert main(["replay", "--log", str(EXCERPT), "--format", "bmw-i3", "--json", *extra]) == 0
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])["air_density_kg_m3"]

    assert 1.05 < rho() < 1.15  # the log's air
    assert rho("--set", "chassis.air_density_kg_m3=1.0") == pytest.approx(1.0)
    assert rho("--air", "preset") == pytest.approx(1.2)
    assert 1.05 < rho("--set", "chassis.air_density_kg_m3=1.0", "--air", "log") < 1.15
