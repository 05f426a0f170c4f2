"""Measured drive logs: the BMW i3 reader (on the shipped excerpt), the signal-table reader, dispatch."""

from __future__ import annotations

import csv
import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from vehicle import cycles
from vehicle.logs import (
    BMW_I3_CITATION,
    LogReadWarning,
    MeasuredLog,
    detect_format,
    read_bmw_i3,
    read_log,
    read_logs,
    read_signal_table,
)
from vehicle.scenario import Scenario
from vehicle.sim import simulate

DATA = Path(__file__).resolve().parent / "data"
EXCERPT = DATA / "bmw_i3_excerpt.csv"
EXCERPT_SHA256 = "210243ded2cd6539e10263efbfb76dd008941bc710d89558056656c2fc7a298a"  # see data/PROVENANCE.md


@pytest.fixture(scope="module")
def log() -> MeasuredLog:
    return read_bmw_i3(EXCERPT)


@pytest.fixture(scope="module")
def raw() -> tuple[list[str], np.ndarray]:
    """The excerpt parsed independently of vehicle.logs: header and the numeric table in file units."""
    with EXCERPT.open(encoding="latin-1", newline="") as fh:
        rows = list(csv.reader(fh, delimiter=";"))
    return rows[0], np.array([[float(c) for c in r] for r in rows[1:]])


def _lines() -> list[str]:
    return EXCERPT.read_bytes().decode("latin-1").splitlines(keepends=True)


def _write(tmp_path: Path, lines: list[str], name: str = "bad.csv") -> Path:
    p = tmp_path / name
    p.write_bytes("".join(lines).encode("latin-1"))
    return p


# ------------------------------------------------------------------------------------------ BMW i3


def test_excerpt_is_the_pinned_copy():
    assert hashlib.sha256(EXCERPT.read_bytes()).hexdigest() == EXCERPT_SHA256


def test_units_converted(log, raw):
    header, a = raw
    col = {h.strip(): a[:, i] for i, h in enumerate(header)}
    assert log.n_samples == 4000 and log.name == "bmw_i3_excerpt"
    np.testing.assert_array_equal(log.time_s, col["Time [s]"])
    np.testing.assert_allclose(log["speed_mps"], col["Velocity [km/h]"] / 3.6, rtol=1e-12)
    np.testing.assert_allclose(log["throttle"], col["Throttle [%]"] / 100.0, rtol=1e-12)
    np.testing.assert_allclose(log["heating_power_w"], col["Heating Power CAN [kW]"] * 1000.0, rtol=1e-12)
    np.testing.assert_allclose(log["aircon_power_w"], col["AirCon Power [kW]"] * 1000.0, rtol=1e-12)
    np.testing.assert_array_equal(log["battery_current_a"], -col["Battery Current [A]"])
    np.testing.assert_array_equal(log["ambient_temperature_c"], col["Ambient Temperature [°C]"])
    np.testing.assert_array_equal(log["soc_percent"], col["SoC [%]"])
    assert 0.0 <= log["throttle"].min() and log["throttle"].max() <= 1.0
    assert 10.0 < log["speed_mps"].max() < 15.0  # 53 km/h peak in the excerpt
    for name in ("elevation_m", "motor_torque_nm", "longitudinal_accel_mps2", "battery_voltage_v",
                 "battery_temperature_c", "displayed_soc_percent", "regen_signal"):
        assert name in log
    assert log.meta["format"] == "bmw-i3" and log.meta["citation"] == BMW_I3_CITATION
    assert "10.21227/6jr9-5235" in log.meta["source"]
    assert log.meta["columns"]["speed_mps"] == "Velocity [km/h]"
    assert log.meta["dropped_duplicate_rows"] == 0


def test_current_sign_and_energy_against_soc(log):
    i = log["battery_current_a"]
    tq = log["motor_torque_nm"]
    assert np.mean(i[tq > 20]) > 10.0  # driving discharges: positive
    assert np.mean(i[tq < -20]) < -5.0  # regenerating charges: negative
    e = log.battery_energy_kwh()
    p = log.battery_power_w()
    assert e == pytest.approx(np.trapezoid(p, log.time_s) / 3.6e6)
    d_soc = log["soc_percent"][0] - log["soc_percent"][-1]
    assert d_soc == pytest.approx(1.9)
    nominal = d_soc / 100.0 * 60.0 * 360.0 / 1000.0  # kWh: SoC drop * 60 Ah * 360 V
    assert 0.8 < e / nominal < 1.4, (e, nominal)
    assert 0.3 < e < 0.7


def test_aux_power(log):
    aux = log.aux_power_w()
    np.testing.assert_allclose(aux, log["heating_power_w"] + log["aircon_power_w"])
    assert np.all(aux >= 0.0) and aux.max() < 10_000.0
    assert 300.0 < np.mean(aux) < 3000.0
    np.testing.assert_allclose(log.aux_power_w(heating="none"), log["aircon_power_w"])
    np.testing.assert_allclose(log.aux_power_w(heating="lin"), log["heating_power_lin_w"] + log["aircon_power_w"])
    assert 0.0 < log.aux_energy_kwh() < log.battery_energy_kwh()
    rest = log.standstill_power_w()
    assert rest["duration_s"] > 30.0
    assert 0.0 < rest["aux_w"] <= rest["battery_w"] < 4000.0  # at rest the battery feeds the aux loads
    with pytest.raises(ValueError, match="heating"):
        log.aux_power_w(heating="gas")


def test_distance_and_grade(log):
    s = log.distance_trace_m()
    assert s[0] == 0.0 and np.all(np.diff(s) >= 0)
    assert log.distance_m() == pytest.approx(s[-1])
    assert 2500.0 < log.distance_m() < 2800.0
    g = log.grade()
    assert g.shape == (log.n_samples,) and np.all(np.isfinite(g))
    assert np.all(np.abs(g) <= 0.25)
    assert g.min() < -0.003  # the excerpt runs downhill
    elev = log["elevation_m"]
    drop = elev[-1] - elev[0]
    assert drop == pytest.approx(-6.17, abs=0.01)
    gained = np.trapezoid(g * log["speed_mps"], log.time_s)
    assert gained == pytest.approx(drop, abs=2.0)
    sg, es = log.smoothed_elevation_m()
    assert np.all(np.diff(sg) > 0) and es.shape == sg.shape
    assert np.all(np.abs(log.grade(max_abs_grade=0.001)) <= 0.001)


def test_grade_ignores_elevation_drift_at_rest():
    t = np.arange(0.0, 200.0, 0.1)
    v = np.where((t > 50) & (t < 100), 0.0, 10.0)  # a stop on a flat road ...
    elev = 500.0 + np.where(t < 50, 0.0, np.where(t < 100, 0.1 * (t - 50), 5.0))  # ... while the fix drifts 5 m
    lg = MeasuredLog("drift", t, {"speed_mps": v, "elevation_m": elev})
    g = lg.grade()
    assert np.all(np.abs(g) <= 0.25)
    assert np.trapezoid(g * v, t) == pytest.approx(5.0, abs=0.5)  # the 5 m are kept ...
    assert np.abs(g).max() < 0.1  # ... spread over distance, not a 5 m step


def test_grade_relief_is_the_hill_the_elevation_misses_as_the_accelerometer_sees_it():
    """An accelerometer reads dv/dt + g sin(grade): on a steady 1 % climb that the elevation holds, with 3 %
    hills every 2 min (17 m high at 15 m/s) that it lacks, grade_relief() is the hills' share above a minute,
    not the climb and not the sensor's constant bias (mounting); a log without the accelerometer is refused."""
    t = np.arange(0.0, 1200.0, 0.1)
    v = 15.0 + 3.0 * np.sin(2 * np.pi * t / 90.0)
    hill = 0.03 * np.sin(2 * np.pi * t / 120.0)
    a = np.gradient(v, t)
    elev = 500.0 + 0.01 * np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    sig = {"speed_mps": v, "elevation_m": elev, "longitudinal_accel_mps2": a + 9.80665 * np.sin(np.arctan(
        0.01 + hill)) + 0.2}
    lg = MeasuredLog("hills", t, sig)
    assert np.mean(lg.grade()[600:-600]) == pytest.approx(0.01, abs=5e-4)  # the climb is the elevation's
    r = lg.grade_relief()
    inner = slice(1200, -1200)  # a minute in from each end
    # the 2 s smoothing passes a 2 min hill whole; the centred mean over a minute, half its period, holds
    # sinc(1/2) = 2/pi of it, so the relief is 1 - 2/pi of the hill
    share = float(np.polyfit(hill[inner], r[inner], 1)[0])
    assert share == pytest.approx(1.0 - 2.0 / np.pi, abs=0.01)
    np.testing.assert_allclose(r[inner], share * hill[inner], atol=1e-3)
    assert abs(np.mean(r[inner])) < 1e-3  # no level, no 0.2 m/s^2 bias: those are the elevation's
    flat = MeasuredLog("flat", t, {**sig, "longitudinal_accel_mps2": a + 9.80665 * np.sin(np.arctan(0.01)) + 0.2})
    assert np.abs(flat.grade_relief()[inner]).max() < 1e-3
    with pytest.raises(KeyError, match="longitudinal_accel_mps2"):
        MeasuredLog("no accelerometer", t, {"speed_mps": v, "elevation_m": elev}).grade_relief()
    with pytest.raises(ValueError, match="crossover_s"):
        lg.grade_relief(crossover_s=0.0)


def test_to_scenario(log):
    sc = log.to_scenario()
    assert isinstance(sc, Scenario) and sc.mode == "follow"
    assert sc.dt_s == pytest.approx(0.1) and sc.time_s[0] == 0.0
    assert sc.distance_m == pytest.approx(log.distance_m(), rel=0.005)
    assert sc.initial_speed_mps == pytest.approx(log["speed_mps"][0])
    assert np.all(np.abs(sc.grade) <= 0.25)
    aux = sc.meta["aux_power_w"]
    assert aux.shape == sc.time_s.shape and np.all(aux >= 0)
    assert sc.meta["log_name"] == "bmw_i3_excerpt"
    assert sc.meta["citation"] == BMW_I3_CITATION
    coarse = log.to_scenario(dt_s=1.0)
    assert coarse.distance_m == pytest.approx(log.distance_m(), rel=0.005)
    assert coarse.meta["aux_power_w"].shape == coarse.time_s.shape
    with pytest.raises(ValueError, match="dt_s"):
        log.to_scenario(dt_s=0.0)


def test_trailing_empty_column_and_duplicate_rows(tmp_path, log):
    lines = _lines()
    # TripA11 style: every line ends in ';' (an unnamed empty column)
    trailing = [ln.rstrip("\r\n") + ";\r\n" for ln in lines]
    lg = read_bmw_i3(_write(tmp_path, trailing, "trailing.csv"))
    assert lg.names == log.names
    np.testing.assert_array_equal(lg["speed_mps"], log["speed_mps"])
    # a repeated row (same time) is dropped, and counted
    dup = lines[:11] + [lines[10]] + lines[11:]
    lg = read_bmw_i3(_write(tmp_path, dup, "dup.csv"))
    assert lg.n_samples == log.n_samples
    assert lg.meta["dropped_duplicate_rows"] == 1 and lg.meta["dropped_rows"] == [11]
    np.testing.assert_array_equal(lg.time_s, log.time_s)


def test_header_matching_by_prefix(tmp_path, log):
    lines = _lines()
    header = lines[0].split(";")
    header[0] = "TIME (s)"
    header[1] = "velocity  [KM/H]"
    header[8] = "battery current"
    header[15] = "Heating power CAN [kW]"
    header[22] = "Ambient Temperature [Â°C]"  # a UTF-8 degree sign read as latin-1
    lg = read_bmw_i3(_write(tmp_path, [";".join(header)] + lines[1:], "renamed.csv"))
    assert lg.names == log.names
    for k in ("speed_mps", "battery_current_a", "heating_power_w", "ambient_temperature_c"):
        np.testing.assert_array_equal(lg[k], log[k])
    de = ["Zeit [s]", "Geschwindigkeit [km/h]"] + header[2:]
    lg = read_bmw_i3(_write(tmp_path, [";".join(de)] + lines[1:], "german.csv"))
    np.testing.assert_array_equal(lg["speed_mps"], log["speed_mps"])
    # an unknown column is kept under a slug of its header
    extra = [lines[0].rstrip("\r\n") + ";Road Wetness [%]\r\n"] + [ln.rstrip("\r\n") + ";1\r\n" for ln in lines[1:]]
    lg = read_bmw_i3(_write(tmp_path, extra, "extra.csv"))
    np.testing.assert_array_equal(lg["road_wetness_percent"], 1.0)


def test_bad_files_refused(tmp_path):
    lines = _lines()
    # truncated row: data row 10 (line 11) loses its last 20 fields
    cut = list(lines)
    cut[10] = ";".join(cut[10].split(";")[:8]) + "\r\n"
    p = _write(tmp_path, cut, "truncated.csv")
    with pytest.raises(ValueError, match=r"truncated\.csv: row 10 \(line 11\): has 8 fields, expected 28; "
                                         r"column 'Battery Current \[A\]'"):
        read_bmw_i3(p)
    # ... but the last row cut short (a logger stopped mid-write) is dropped with a note, and the rest read
    tail = list(lines)
    tail[-1] = ";".join(tail[-1].split(";")[:8])
    with pytest.warns(LogReadWarning, match=rf"the last row \(line {len(lines)}\) is truncated \(8 of 2[0-9] fields\): "
                                            "dropped"):
        lg = read_bmw_i3(_write(tmp_path, tail, "cut_at_the_end.csv"))
    assert lg.n_samples == len(lines) - 2
    # non-numeric cell: row 20, velocity
    bad = list(lines)
    f = bad[20].split(";")
    f[1] = "12,5km/h"
    bad[20] = ";".join(f)
    with pytest.raises(ValueError, match=r"row 20 \(line 21\), column 'Velocity \[km/h\]': '12,5km/h' is not a "
                                         "number"):
        read_bmw_i3(_write(tmp_path, bad, "text.csv"))
    # (an empty cell is filled, not refused: tests/test_logs_messy.py)
    # time reversal: rows 40 and 41 swapped
    rev = list(lines)
    rev[40], rev[41] = rev[41], rev[40]
    with pytest.raises(ValueError, match=r"reversal\.csv: row 41 \(line 42\), column 'Time \[s\]': time runs "
                                         r"backwards, 3\.9 s after 4\.0 s at row 40"):
        read_bmw_i3(_write(tmp_path, rev, "reversal.csv"))
    # nan cell, missing column, empty file, too few rows, extra fields
    bad = list(lines)
    bad[5] = "nan" + bad[5][bad[5].index(";"):]
    with pytest.raises(ValueError, match=r"row 5 \(line 6\), column 'Time \[s\]': 'nan' is not a finite number"):
        read_bmw_i3(_write(tmp_path, bad, "nan.csv"))
    nospeed = [ln.replace("Velocity", "Wind") for ln in lines[:50]]
    with pytest.raises(ValueError, match=r"no column for \['speed_mps'\]"):
        read_bmw_i3(_write(tmp_path, nospeed, "nospeed.csv"))
    with pytest.raises(ValueError, match="empty file"):
        read_bmw_i3(_write(tmp_path, ["\r\n"], "blank.csv"))
    with pytest.raises(ValueError, match="1 data row"):
        read_bmw_i3(_write(tmp_path, lines[:2], "short.csv"))
    bad = list(lines)
    bad[7] = bad[7].rstrip("\r\n") + ";1;2\r\n"
    with pytest.raises(ValueError, match=r"row 7 \(line 8\): has 30 fields, the header has 28"):
        read_bmw_i3(_write(tmp_path, bad, "wide.csv"))
    unit = [lines[0].replace("Velocity [km/h]", "Velocity [mph]")] + lines[1:50]
    with pytest.raises(ValueError, match=r"unit \[mph\]"):
        read_bmw_i3(_write(tmp_path, unit, "unit.csv"))


def test_measured_log_checks():
    t = np.array([0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match="shape"):
        MeasuredLog("x", t, {"speed_mps": np.zeros(2)})
    with pytest.raises(ValueError, match="increase strictly"):
        MeasuredLog("x", np.array([0.0, 0.1, 0.1]), {})
    lg = MeasuredLog("x", t, {"speed_mps": np.ones(3)})
    with pytest.raises(KeyError, match="no signal 'battery_voltage_v'"):
        lg.battery_energy_kwh()
    with pytest.raises(KeyError, match="auxiliary"):
        lg.aux_power_w()
    assert lg.to_scenario().meta["aux_power_w"] is None


# ------------------------------------------------------------------------------------------ signal table


@pytest.fixture(scope="module")
def sim(preset):
    sc = cycles.stop(v0_mps=15.0, decel_mps2=3.0, hold_s=1.0, dt_s=0.01)
    return simulate(preset, sc, n_envs=2, seeds=[1, 2], log_period_s=0.05)


def _check_roundtrip(sim, logs):
    assert isinstance(logs, list) and len(logs) == 2
    for i, lg in enumerate(logs):
        assert lg.meta["env"] == i and lg.meta["format"] == "table"
        np.testing.assert_array_equal(lg.time_s, sim.signal("time_s")[i])
        assert set(lg.names) == set(sim.names) - {"time_s"}
        for j, n in enumerate(sim.names):
            if n != "time_s":
                np.testing.assert_array_equal(lg[n], sim.log[i, :, j], err_msg=n)
        assert lg.meta["units"]["speed_mps"] == "m/s"
        np.testing.assert_array_equal(lg.grade(), np.clip(sim.signal("grade")[i], -0.25, 0.25))
        travelled = sim.signal("distance_m")[i, -1] - sim.signal("distance_m")[i, 0]
        assert lg.distance_m() == pytest.approx(travelled, rel=0.01)
        sc = lg.to_scenario(dt_s=0.05)
        assert sc.distance_m == pytest.approx(lg.distance_m(), rel=0.005)
        if "aux_power_w" in lg:  # the simulator's aux load, where it logs one
            np.testing.assert_array_equal(lg.aux_power_w(), lg["aux_power_w"])
            assert sc.meta["aux_power_w"].shape == sc.time_s.shape
        else:
            assert sc.meta["aux_power_w"] is None


def test_signal_table_csv_roundtrip(sim, tmp_path):
    p = sim.write_csv(tmp_path / "run.csv")
    _check_roundtrip(sim, read_signal_table(p))
    _check_roundtrip(sim, read_log(p))
    one = read_signal_table(sim.write_csv(tmp_path / "env1.csv", env=1))
    assert isinstance(one, MeasuredLog) and one.name == "env1"
    np.testing.assert_array_equal(one["speed_mps"], sim.signal("speed_mps")[1])


def test_signal_table_parquet_roundtrip(sim, tmp_path):
    p = sim.write_parquet(tmp_path / "run.parquet")
    _check_roundtrip(sim, read_signal_table(p))
    _check_roundtrip(sim, read_log(p, format="table"))


def test_signal_table_bad_files(sim, tmp_path):
    p = sim.write_csv(tmp_path / "run.csv", env=0)
    lines = p.read_text().splitlines(keepends=True)
    bad = list(lines)
    f = bad[5].split(",")
    f[2] = "fast"
    bad[5] = ",".join(f)
    (tmp_path / "text.csv").write_text("".join(bad))
    with pytest.raises(ValueError, match=r"row 5 \(line 6\), column 'speed_mps': 'fast' is not a number"):
        read_signal_table(tmp_path / "text.csv")
    rev = list(lines)
    rev[8], rev[9] = rev[9], rev[8]
    (tmp_path / "rev.csv").write_text("".join(rev))
    with pytest.raises(ValueError, match=r"row 9 \(line 10\), column 'time_s' \(env 0\): time .* does not increase"):
        read_signal_table(tmp_path / "rev.csv")
    (tmp_path / "cut.csv").write_text("".join(lines[:3] + [",".join(lines[3].split(",")[:5]) + "\n"] + lines[4:6]))
    with pytest.raises(ValueError, match=r"row 3 \(line 4\): has 5 fields"):
        read_signal_table(tmp_path / "cut.csv")
    # the last row cut short (the runner killed mid-write) is dropped with a note
    (tmp_path / "end.csv").write_text("".join(lines[:5] + [",".join(lines[5].split(",")[:5])]))
    with pytest.warns(LogReadWarning, match=r"the last row \(line 6\) is truncated \(5 of \d+ fields\): dropped"):
        assert read_signal_table(tmp_path / "end.csv").n_samples == 4
    (tmp_path / "notime.csv").write_text("a,b\n1,2\n3,4\n")
    with pytest.raises(ValueError, match="no 'time_s' column"):
        read_signal_table(tmp_path / "notime.csv")


# ------------------------------------------------------------------------------------------ dispatch


def test_detect_format_and_read_logs(sim, tmp_path):
    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(EXCERPT, folder / "b_trip.csv")
    sim.write_csv(folder / "a_run.csv")
    sim.write_parquet(folder / "c_run.parquet", env=0)
    (folder / "notes.txt").write_text("not a log")
    assert detect_format(folder / "b_trip.csv") == "bmw-i3"
    assert detect_format(folder / "a_run.csv") == "table"
    assert detect_format(folder / "c_run.parquet") == "table"
    logs = read_logs(folder)
    assert [lg.name for lg in logs] == ["a_run_env0", "a_run_env1", "b_trip", "c_run"]
    assert [lg.meta["format"] for lg in logs] == ["table", "table", "bmw-i3", "table"]
    assert read_logs(folder / "b_trip.csv", format="bmw-i3")[0].n_samples == 4000
    assert isinstance(read_log(folder / "b_trip.csv"), MeasuredLog)
    # "signals" (calibrate's and replay's name for the project's own tables) is "table"
    assert read_log(folder / "c_run.parquet", format="signals").n_samples == logs[3].n_samples
    with pytest.raises(ValueError, match="format"):
        read_log(folder / "b_trip.csv", format="excel")
    with pytest.raises(ValueError, match="cannot tell the log format"):
        read_log(folder / "notes.txt")
    with pytest.raises(ValueError, match="no such file"):
        read_logs(tmp_path / "missing")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match=r"no \*\.csv"):
        read_logs(empty)
