"""Measured data read as it comes: crafted messy BMW i3 files (extra columns, duplicated names, malformed unit
brackets, empty cells, gaps) read with one warning per file, and a folder with a bad file skipped with its reason."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from vehicle.logs import LogReadWarning, read_bmw_i3, read_logs_report

EXCERPT = Path(__file__).resolve().parent / "data" / "bmw_i3_excerpt.csv"


def _lines() -> list[str]:
    return EXCERPT.read_bytes().decode("latin-1").splitlines(keepends=True)


def _write(tmp_path: Path, lines: list[str], name: str) -> Path:
    p = tmp_path / name
    p.write_bytes("".join(lines).encode("latin-1"))
    return p


def _read_warned(p: Path):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        lg = read_bmw_i3(p)
    ours = [x for x in w if issubclass(x.category, LogReadWarning)]
    return lg, ours


@pytest.fixture(scope="module")
def clean():
    lg, w = _read_warned(EXCERPT)
    assert w == []  # the clean excerpt reads without a warning
    return lg


def test_extra_text_column_is_ignored_with_one_warning(tmp_path, clean):
    lines = _lines()
    extra = [lines[0].rstrip("\r\n") + ";Driver Comment\r\n"] + [ln.rstrip("\r\n") + ";ok\r\n" for ln in lines[1:]]
    lg, w = _read_warned(_write(tmp_path, extra, "extra.csv"))
    assert len(w) == 1 and "'Driver Comment' is not numeric" in str(w[0].message)
    assert lg.names == clean.names
    np.testing.assert_array_equal(lg["battery_current_a"], clean["battery_current_a"])


def test_duplicated_column_name_keeps_the_first(tmp_path, clean):
    lines = _lines()
    dup = [lines[0].rstrip("\r\n") + ";Velocity [km/h]\r\n"] + [ln.rstrip("\r\n") + ";999\r\n" for ln in lines[1:]]
    lg, w = _read_warned(_write(tmp_path, dup, "dup.csv"))
    assert len(w) == 1 and "repeats signal 'speed_mps'" in str(w[0].message)
    np.testing.assert_array_equal(lg["speed_mps"], clean["speed_mps"])


@pytest.mark.parametrize("header", ["Velocity [km/h", "Velocity [km/h)", "Velocity [[km/h]]", "Velocity km/h]"])
def test_malformed_unit_brackets(tmp_path, clean, header):
    lines = _lines()
    h = lines[0].split(";")
    assert h[1] == "Velocity [km/h]"
    h[1] = header
    lg, w = _read_warned(_write(tmp_path, [";".join(h)] + lines[1:], "unit.csv"))
    np.testing.assert_allclose(lg["speed_mps"], clean["speed_mps"])  # still km/h -> m/s
    assert w == []  # nothing ignored or filled: noted in the meta, not warned
    assert any(header in n and "malformed unit brackets" in n for n in lg.meta["header_notes"])


def test_empty_cells_filled_by_interpolation(tmp_path, clean):
    lines = _lines()
    bad = list(lines)
    for r in (30, 31):
        f = bad[r].split(";")
        f[7] = ""  # Battery Voltage [V]
        bad[r] = ";".join(f)
    f = bad[50].split(";")
    f[0] = ""  # no time: the row is dropped
    bad[50] = ";".join(f)
    lg, w = _read_warned(_write(tmp_path, bad, "empty.csv"))
    assert len(w) == 1
    msg = str(w[0].message)
    assert "2 empty cell(s) of 'battery_voltage_v' filled" in msg and "1 row(s) without a time: dropped" in msg
    assert lg.n_samples == clean.n_samples - 1
    v = lg["battery_voltage_v"]
    t = lg.time_s
    ref = clean["battery_voltage_v"]
    i29 = int(np.flatnonzero(clean.time_s == t[28])[0])
    # rows 30, 31 (index 29, 30) lie on the line between their neighbours
    expect = np.interp(t[29:31], [t[28], t[31]], [ref[i29], ref[i29 + 3]])
    np.testing.assert_allclose(v[29:31], expect)
    assert np.all(np.isfinite(v))


def test_gap_in_time_is_reported(tmp_path, clean):
    lines = _lines()
    gap = lines[:100] + lines[400:]  # 30 s of rows missing
    lg, w = _read_warned(_write(tmp_path, gap, "gap.csv"))
    assert len(w) == 1 and "1 gap(s) in time (longest 30" in str(w[0].message)
    assert lg.n_samples == clean.n_samples - 300


def test_folder_skips_a_bad_file_with_its_reason(tmp_path):
    lines = _lines()
    _write(tmp_path, lines, "TripA.csv")
    _write(tmp_path, [ln.replace("Velocity", "Wind") for ln in lines], "TripB.csv")
    _write(tmp_path, lines[:1], "TripC.csv")
    logs, skipped = read_logs_report(tmp_path, "bmw-i3")
    assert [lg.name for lg in logs] == ["TripA"]
    reasons = dict(skipped)
    assert "no column for ['speed_mps']" in reasons[str(tmp_path / "TripB.csv")]
    assert "0 data row(s)" in reasons[str(tmp_path / "TripC.csv")]
    with pytest.raises(ValueError, match="TripB.csv: no column for"):
        read_logs_report(tmp_path, "bmw-i3", strict=True)


def test_folder_skips_a_log_whose_ambient_no_replay_can_take(tmp_path):
    """A mean ambient of 70 degC (a sensor fault) is outside what the plant takes (-40 .. 50 degC): that file is
    skipped with its reason, the folder's other logs are replayed."""
    lines = _lines()
    col = lines[0].split(";").index(next(h for h in lines[0].split(";") if h.startswith("Ambient Temperature")))
    hot = [lines[0]] + [";".join("70" if i == col else v for i, v in enumerate(ln.split(";"))) for ln in lines[1:]]
    _write(tmp_path, lines, "TripA.csv")
    _write(tmp_path, hot, "TripB.csv")
    logs, skipped = read_logs_report(tmp_path, "bmw-i3")
    assert [lg.name for lg in logs] == ["TripA"]
    (f, why), = skipped
    assert f == str(tmp_path / "TripB.csv") and "ambient 70.0 degC" in why and "-60 .. 60" in why
    with pytest.raises(ValueError, match="ambient 70.0 degC"):
        read_logs_report(tmp_path, "bmw-i3", strict=True)


def _with_speed(lines: list[str], rows: range, kmh: str) -> list[str]:
    out = list(lines)
    for r in rows:
        f = out[r].split(";")
        f[1] = kmh  # Velocity [km/h]
        out[r] = ";".join(f)
    return out


def test_impossible_speeds_are_refused_naming_row_time_value_and_limit(tmp_path):
    from vehicle.cycles import MAX_SPEED_MPS

    fast = _write(tmp_path, _with_speed(_lines(), range(200, 201), "9000"), "fast.csv")
    with pytest.raises(ValueError) as e:
        read_bmw_i3(fast)
    msg = str(e.value)
    for part in (str(fast), "row 200 (line 201)", "'Velocity [km/h]'", "9000 km/h", "t = 19.9 s",
                 f"is above {MAX_SPEED_MPS} m/s"):
        assert part in msg, msg
    backwards = _write(tmp_path, _with_speed(_lines(), range(1, 101), "-30"), "backwards.csv")
    with pytest.raises(ValueError) as e:
        read_bmw_i3(backwards)
    msg = str(e.value)
    for part in (str(backwards), "row 1 (line 2)", "-30 km/h", "t = 0 s", "is negative; expected a speed >= 0"):
        assert part in msg, msg
    # in a folder, such a file is skipped with that reason
    _write(tmp_path, _lines(), "good.csv")
    logs, skipped = read_logs_report(tmp_path, "bmw-i3")
    assert [lg.name for lg in logs] == ["good"]
    reasons = dict(skipped)
    assert "is negative" in reasons[str(backwards)] and "is above" in reasons[str(fast)]


def test_speed_noise_just_below_zero_is_set_to_zero_with_a_note(tmp_path, clean):
    lg, w = _read_warned(_write(tmp_path, _with_speed(_lines(), range(1, 11), "-0.3"), "noise.csv"))
    assert len(w) == 1 and "10 sample(s) of 'speed_mps' slightly negative (down to -0.3 km/h" in str(w[0].message)
    assert np.all(lg["speed_mps"] >= 0.0) and np.all(lg["speed_mps"][:10] == 0.0)
    np.testing.assert_array_equal(lg["speed_mps"][10:], clean["speed_mps"][10:])


def test_log_without_speed_gives_a_clean_value_error():
    from vehicle.logs import MeasuredLog

    lg = MeasuredLog("trace", np.arange(3.0), {"mps": np.ones(3)}, meta={"file": "trace.csv"})
    with pytest.raises(ValueError, match=r"^log 'trace' \(trace.csv\): no signal 'speed_mps' .*it has \['mps'\]$"):
        lg.to_scenario()


def test_pareto_folder_with_the_tsdc_trip_reads_it_as_a_cycle(tmp_path):
    import shutil

    from agents.pareto import load_drives
    from vehicle import cycles

    shutil.copy(cycles.DATA_DIR / "TSDC_tripno_42648_cycle.csv", tmp_path)  # columns time_s, mps, grade
    drives, _ = load_drives(str(tmp_path))
    ref = cycles.load_cycle("tsdc")
    assert len(drives) == 1
    np.testing.assert_array_equal(drives[0].scenario.target_speed_mps, ref.target_speed_mps)
    np.testing.assert_array_equal(drives[0].scenario.grade, ref.grade)


def test_signal_table_with_empty_cells_is_filled_with_one_warning_and_an_empty_time_refused(tmp_path):
    """The runner leaves a cell empty until a frame carries its signal (hardware.runner); the table reader
    fills such cells by interpolation (edges: the nearest value) and says so once."""
    from vehicle.logs import read_signal_table

    rows = ["time_s,speed_mps,brake_pedal_travel_m"] + [
        f"{i * 0.01:.2f},{'' if i < 3 or i == 7 else 20.0 - 0.1 * i},0.01" for i in range(20)]
    f = tmp_path / "deploy_signals.csv"
    f.write_text("\n".join(rows) + "\n")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        log = read_signal_table(f)
    assert len([x for x in w if issubclass(x.category, LogReadWarning)]) == 1
    assert "4 empty cell(s) of 'speed_mps' filled" in str(w[0].message)
    np.testing.assert_allclose(log["speed_mps"][:3], 19.7)  # before the first frame: its value
    assert log["speed_mps"][7] == pytest.approx(19.3)  # a gap: interpolated
    f.write_text(rows[0] + "\n,1,0\n0.01,1,0\n0.02,1,0\n")
    with pytest.raises(ValueError, match="row 1 .*column 'time_s'.* is empty"):
        read_signal_table(f)
    # two envs interleaved: each filled from its own samples, the notes per env
    two = ["env,time_s,speed_mps"] + [f"{e},{i * 0.1:.1f},{'' if (e, i) in ((0, 1), (1, 0), (1, 2)) else 10 * e + i}"
                                      for i in range(4) for e in (0, 1)]
    f.write_text("\n".join(two) + "\n")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a, b = read_signal_table(f)
    np.testing.assert_allclose(a["speed_mps"], [0, 1, 2, 3])
    np.testing.assert_allclose(b["speed_mps"], [11, 11, 12, 13])
    (msg,) = [str(x.message) for x in w if issubclass(x.category, LogReadWarning)]
    assert "env 0: 1 empty cell(s) of 'speed_mps'" in msg and "env 1: 2 empty cell(s) of 'speed_mps'" in msg
