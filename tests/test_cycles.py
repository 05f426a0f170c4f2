"""Drive cycles, the CSV loader, the synthetic generator, manoeuvres and the spec parser."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle import cycles
from vehicle.scenario import Scenario

# (name, duration_s, distance_km, relative tolerance on distance): figures of the defining regulations
REGULATION = [
    ("udds", 1369.0, 11.99, 0.005),
    ("hwfet", 765.0, 16.51, 0.005),
    ("us06", 600.0, 12.89, 0.005),
    ("wltc3a", 1800.0, 23.27, 0.01),
    ("wltc3b", 1800.0, 23.27, 0.01),
    ("nedc", 1180.0, 11.01, 0.05 / 11.01),
    ("ftp75", 2474.0, 17.77, 0.01),
]

# the shipped files must stay byte-identical to their sources (see PROVENANCE.md)
SHA256 = {
    "udds.csv": "922de020a0fa244600cccffd33149f15980db4e179035c8b85c69820b1a0b558",
    "hwfet.csv": "fdaabe4e072abb6c9d6e04887c2f82f6a1ab146ae224d8368c2e6575f092d4d6",
    "us06.csv": "db7841a81e6516748b72163ce463b3559e8ba89389a320afd034556734908fd9",
    "wltc_3a.csv": "c5b4843c4c31ef7eeb4ab1774743e628d0a907a0527778050ead084de8a56d48",
    "wltc_3b.csv": "a60c5cd56a226ae1561b5667e7c6a07aecb2d9d833e0ab59675d1ea559ea78ad",
    "nedc.csv": "0e40ff3ecb124c9ce94b711fb151c8d323b4e47481f9d94ea76f00b60c9e1ebe",
    "TSDC_tripno_42648_cycle.csv": "ecdedcc0dc806c970ce1592551a72183106a8f18d1cd13eea5dbb9a53454f769",
}


# ------------------------------------------------------------------------------------------ shipped


def test_available_cycles_and_files() -> None:
    assert cycles.available_cycles() == ["udds", "hwfet", "us06", "wltc3a", "wltc3b", "nedc", "ftp75", "tsdc"]
    for fname in set(cycles.SHIPPED.values()) | {"LICENSE-fastsim-Apache-2.0", "NOTICE-fastsim"}:
        assert (cycles.DATA_DIR / fname).is_file(), fname
    prov = (cycles.DATA_DIR / "PROVENANCE.md").read_text(encoding="utf-8")
    for fname in SHA256:
        assert fname in prov


@pytest.mark.parametrize("fname", sorted(SHA256))
def test_shipped_bytes_unchanged(fname: str) -> None:
    assert hashlib.sha256((cycles.DATA_DIR / fname).read_bytes()).hexdigest() == SHA256[fname]


@pytest.mark.parametrize(("name", "duration_s", "distance_km", "rtol"), REGULATION)
def test_shipped_cycle_matches_regulation(name: str, duration_s: float, distance_km: float,
                                          rtol: float) -> None:
    s = cycles.load_cycle(name)
    assert isinstance(s, Scenario) and s.mode == "follow"
    assert s.dt_s == pytest.approx(0.1)
    assert s.duration_s == pytest.approx(duration_s)
    assert s.distance_m / 1000 == pytest.approx(distance_km, rel=rtol)
    assert s.meta["distance_m"] == pytest.approx(s.distance_m)
    assert s.target_speed_mps[0] == 0.0 and s.target_speed_mps[-1] == 0.0
    assert np.all(s.grade == 0.0)


def test_tsdc_trip_has_grade() -> None:
    s = cycles.load_cycle("tsdc", dt_s=1.0)
    assert s.time_s.shape == (301,)  # 301 samples at 1 Hz: t = 0 .. 300 s
    assert s.duration_s == pytest.approx(300.0)
    assert s.grade[0] == pytest.approx(-0.0037)
    assert s.grade.min() < -0.04 and s.grade.max() > 0.04
    assert s.distance_m == pytest.approx(3414.8, rel=1e-3)


def test_ftp75_is_udds_soak_bag1() -> None:
    udds = cycles.load_cycle("udds", dt_s=1.0).target_speed_mps
    ftp = cycles.load_cycle("ftp75", dt_s=1.0).target_speed_mps
    assert ftp.shape == (2475,)
    np.testing.assert_array_equal(ftp[:1370], udds)
    assert np.all(ftp[1369:1970] == 0.0)  # 600 s soak
    np.testing.assert_array_equal(ftp[1969:], udds[:506])  # bag 3 = first 505 s of UDDS


def test_name_aliases() -> None:
    a = cycles.load_cycle("WLTC_3b", dt_s=1.0)
    b = cycles.load_cycle("wltc3b", dt_s=1.0)
    np.testing.assert_array_equal(a.target_speed_mps, b.target_speed_mps)


@pytest.mark.parametrize("dt_s", [0.01, 0.05, 0.3, 1.0, 2.0])
@pytest.mark.parametrize("name", ["udds", "us06", "wltc3b", "tsdc"])
def test_resampling_preserves_distance(name: str, dt_s: float) -> None:
    s = cycles.load_cycle(name, dt_s=dt_s)
    assert s.dt_s == pytest.approx(dt_s)
    assert s.distance_m == pytest.approx(s.meta["source_distance_m"], rel=1e-3)


def test_resample_helper() -> None:
    t = np.array([5.0, 5.5, 7.0, 8.0])
    v = np.array([0.0, 1.0, 4.0, 2.0])
    tn, vn = cycles.resample(t, v, 0.5)
    np.testing.assert_allclose(tn, np.arange(7) * 0.5)
    np.testing.assert_allclose(vn, [0.0, 1.0, 2.0, 3.0, 4.0, 3.0, 2.0])
    tn2, v2 = cycles.resample(t, np.stack([v, 2 * v], axis=1), 0.5)
    np.testing.assert_allclose(v2[:, 1], 2 * vn)
    with pytest.raises(ValueError, match="increase"):
        cycles.resample([0.0, 1.0, 1.0], [0.0, 1.0, 2.0], 0.1)


# ------------------------------------------------------------------------------------------ user CSV


def _write(tmp_path, text: str, name: str = "trace.csv", encoding: str = "utf-8"):
    p = tmp_path / name
    p.write_text(text, encoding=encoding)
    return p


@pytest.mark.parametrize(
    ("text", "patterns"),
    [
        ("time_s,mps\n0,0\n1,2\n3,3\n2,4\n", ["row 4", "2.0 s at row 4", "3.0 s at row 3", "time_s"]),
        ("time_s,mps\n0,0\n1,2\n2,-1.5\n", ["row 3", "speed -1.5 m/s", "mps"]),
        ("time_s,mps\n0,0\n1,nan\n2,1\n", ["row 2", "nan", "mps"]),
        ("time_s,mps\n0,0\n1,inf\n2,1\n", ["row 2", "inf"]),
        ("time_s,velocity\n0,0\n1,2\n", ["speed", "velocity", "cycMps", "speed_kmh"]),
        ("time_s,mps\n0,0\n1,2\n2,fast\n", ["row 3", "'mps'", "'fast'"]),
        ("time_s,mps\n0,0\n", ["1 data row", "at least 2"]),
        ("time_s,mps\n0,0\n1,121\n", ["row 2", "121", "120"]),
        ("time_s,mps,grade\n0,0,0\n1,2,0.7\n", ["row 2", "grade", "0.7"]),
        ("sec,mps\n0,0\n1,2\n", ["time", "sec", "cycSecs"]),
    ],
    ids=["non_monotonic", "negative", "nan", "inf", "no_speed", "non_numeric", "one_row", "too_fast",
         "steep", "no_time"],
)
def test_bad_csv_refused(tmp_path, text: str, patterns: list[str]) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ValueError) as e:
        cycles.load_cycle(p)
    msg = str(e.value)
    assert str(p) in msg
    for pat in patterns:
        assert pat in msg, (pat, msg)


def test_semicolon_kmh_bom_csv(tmp_path) -> None:
    # BOM, semicolon, km/h, decimal comma, time starting at 10 s and not uniform
    text = "Time [s];Velocity [km/h]\r\n10;0\r\n10,5;18\r\n11;36\r\n13;72,0\r\n14;0\r\n"
    p = _write(tmp_path, text, encoding="utf-8-sig")
    assert p.read_bytes()[:3] == b"\xef\xbb\xbf"
    s = cycles.load_cycle(p, dt_s=0.5)
    assert s.name == "trace" and s.mode == "follow"
    np.testing.assert_allclose(s.time_s, np.arange(9) * 0.5)
    np.testing.assert_allclose(s.target_speed_mps, [0, 5, 10, 12.5, 15, 17.5, 20, 10, 0])
    assert s.distance_m == pytest.approx(0.25 * 5 + 0.25 * 15 + 30 + 10)
    assert np.all(s.grade == 0.0)


def test_fastsim_style_csv_with_grade(tmp_path) -> None:
    p = _write(tmp_path, "CYCSECS,CycMps,cycGrade,cycRoadType\n0,0,0.01,0\n2,4,0.03,0\n")
    s = cycles.load_cycle(p, dt_s=1.0)
    np.testing.assert_allclose(s.target_speed_mps, [0, 2, 4])
    np.testing.assert_allclose(s.grade, [0.01, 0.02, 0.03])


def test_duplicate_speed_columns_warn_once_naming_the_column_used(tmp_path) -> None:
    p = _write(tmp_path, "time_s,speed_mps,speed_kmh\n0,0,0\n1,2,36\n2,0,0\n")
    with pytest.warns(UserWarning) as rec:
        _, v, _ = cycles.read_cycle_csv(p)
    assert len(rec) == 1
    msg = str(rec[0].message)
    for pat in (str(p), "speed", "'speed_mps' (m/s)", "ignored ['speed_kmh']"):
        assert pat in msg, (pat, msg)
    np.testing.assert_allclose(v, [0, 2, 0])  # the m/s column, as before


def test_unknown_cycle_name() -> None:
    with pytest.raises(ValueError, match="udds"):
        cycles.load_cycle("no_such_cycle")


# ------------------------------------------------------------------------------------------ synthetic


def _accel(s: Scenario) -> np.ndarray:
    return np.diff(s.target_speed_mps) / s.dt_s


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dt_s=st.sampled_from([0.05, 0.1, 0.5, 1.0]))
def test_synthetic_cycle_properties(seed: int, dt_s: float) -> None:
    s = cycles.synthetic_cycle(seed, duration_s=600.0, dt_s=dt_s)
    v = s.target_speed_mps
    assert s.duration_s == pytest.approx(600.0) and s.dt_s == pytest.approx(dt_s)
    assert np.all(np.isfinite(v)) and v.min() >= 0.0 and v.max() <= 33.0
    assert v[0] == 0.0 and v[-1] == 0.0 and s.initial_speed_mps == 0.0
    a = _accel(s)
    assert a.max() <= 1.5 + 1e-9 and a.min() >= -3.0 - 1e-9
    assert np.abs(np.diff(a) / dt_s).max() <= 2.0 + 1e-6  # jerk-limited
    assert v.max() > 5.0 and s.distance_m > 1000.0  # it actually drives
    assert s.meta["distance_m"] == pytest.approx(s.distance_m)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_synthetic_cycle_determinism(seed: int) -> None:
    a = cycles.synthetic_cycle(seed, duration_s=300.0)
    b = cycles.synthetic_cycle(seed, duration_s=300.0)
    c = cycles.synthetic_cycle(seed + 1, duration_s=300.0)
    np.testing.assert_array_equal(a.target_speed_mps, b.target_speed_mps)
    np.testing.assert_array_equal(a.time_s, b.time_s)
    assert not np.array_equal(a.target_speed_mps, c.target_speed_mps)


def test_synthetic_cycle_custom_limits() -> None:
    s = cycles.synthetic_cycle(5, duration_s=1200.0, max_speed_mps=20.0, max_accel_mps2=1.0,
                               max_decel_mps2=1.2)
    a = _accel(s)
    assert s.target_speed_mps.max() <= 20.0
    assert a.max() <= 1.0 + 1e-9 and a.min() >= -1.2 - 1e-9
    n_stops = np.count_nonzero((s.target_speed_mps[1:] == 0) & (s.target_speed_mps[:-1] > 0))
    assert n_stops >= 2  # several micro-trips
    assert np.all(cycles.synthetic_cycle(5, duration_s=2.0).target_speed_mps == 0.0)


# ------------------------------------------------------------------------------------------ manoeuvres


def test_stop() -> None:
    s = cycles.stop(27.8, 3.0, hold_s=2.0)
    v, t = s.target_speed_mps, s.time_s
    assert s.mode == "follow" and s.initial_speed_mps == 27.8 and s.dt_s == pytest.approx(0.01)
    assert np.all(v[t <= 2.0] == 27.8)
    t_stop = 2.0 + 27.8 / 3.0
    seg = (t > 2.0) & (t < t_stop)
    slope = np.polyfit(t[seg], v[seg], 1)[0]
    assert slope == pytest.approx(-3.0, rel=1e-9)
    assert np.all(v[t >= t_stop] == 0.0)
    assert s.duration_s == pytest.approx(t_stop + 3.0, abs=0.011)
    assert s.distance_m == pytest.approx(s.meta["distance_m"], rel=1e-4)
    assert cycles.stop(20.0, 15.0).meta["decel_mps2"] == 15.0
    with pytest.raises(ValueError, match=r"stop: decel_mps2 = 40.0, expected at most 15.0 m/s\^2"):
        cycles.stop(20.0, 40.0)  # 4 g: no car on tyres follows it


@pytest.mark.parametrize("fn", ["panic_stop", "constant_pedal_stop"])
def test_pedal_stops(fn: str) -> None:
    if fn == "panic_stop":
        s = cycles.panic_stop(30.0)
        travel, rate, hold, decel = 0.10, 1.0, 1.0, 8.0
        assert s.duration_s >= 1.0 + 0.1 + 30.0 / 6.0 + 3.0 - 0.01
    else:
        s = cycles.constant_pedal_stop(20.0, 0.03, hold_s=0.5, pedal_rate_mps=0.5)
        travel, rate, hold, decel = 0.03, 0.5, 0.5, 1.0
        assert s.duration_s >= 0.5 + 0.06 + 20.0 + 3.0 - 0.01
    t, p = s.time_s, s.pedal_travel_m
    assert s.mode == "replay" and np.all(s.throttle == 0.0)
    assert np.all(p[t <= hold] == 0.0)
    assert p.max() == pytest.approx(travel) and p[-1] == pytest.approx(travel)
    ramp = (t > hold) & (t < hold + travel / rate)
    assert np.polyfit(t[ramp], p[ramp], 1)[0] == pytest.approx(rate, rel=1e-9)
    v = s.target_speed_mps
    assert v[0] == s.initial_speed_mps and v[-1] == 0.0
    braking = (t > hold) & (v > 0)
    assert np.polyfit(t[braking], v[braking], 1)[0] == pytest.approx(-decel, rel=1e-6)
    with pytest.raises(ValueError, match="pedal_travel_m"):
        cycles.panic_stop(30.0, pedal_travel_m=0.3)


def test_repeated_stops() -> None:
    s = cycles.repeated_stops(n_stops=4, v_high_mps=30.0, v_low_mps=2.0, decel_mps2=4.0, accel_mps2=2.0)
    v = s.target_speed_mps
    assert s.mode == "follow" and s.initial_speed_mps == 2.0
    assert v.max() == pytest.approx(30.0) and v[-1] == pytest.approx(2.0)
    a = _accel(s)
    assert a.min() == pytest.approx(-4.0, rel=1e-6) and a.max() == pytest.approx(2.0, rel=1e-6)
    starts = np.count_nonzero((a[1:] < -1.0) & (a[:-1] >= -1.0))
    assert starts == 4 and len(s.meta["brake_start_s"]) == 4


def test_downhill() -> None:
    s = cycles.downhill(grade=-0.08, length_m=5000.0, speed_mps=16.7)
    assert s.mode == "follow" and s.initial_speed_mps == 16.7
    assert np.all(s.grade == -0.08)
    t_hill = 5000.0 / 16.7
    assert np.all(s.target_speed_mps[s.time_s <= t_hill] == 16.7)
    assert s.target_speed_mps[-1] == 0.0
    d_hill = np.trapezoid(s.target_speed_mps[s.time_s <= t_hill], s.time_s[s.time_s <= t_hill])
    assert d_hill == pytest.approx(5000.0, abs=16.7 * 0.1)


def test_coast_down() -> None:
    s = cycles.coast_down(v0_mps=30.0, v_end_mps=1.0, max_duration_s=300.0)
    assert s.mode == "replay" and s.neutral
    assert np.all(s.pedal_travel_m == 0.0) and np.all(s.throttle == 0.0)
    assert s.initial_speed_mps == 30.0 and np.all(s.target_speed_mps == 30.0)
    assert s.duration_s == pytest.approx(300.0) and s.meta["stop_below_mps"] == 1.0


def test_hill_hold() -> None:
    s = cycles.hill_hold(0.2, 2.5e6)
    assert s.mode == "replay" and s.neutral and s.initial_speed_mps == 0.0
    assert np.all(s.grade == 0.2) and np.all(s.target_speed_mps == 0.0) and np.all(s.pedal_travel_m == 0.0)
    np.testing.assert_array_equal(s.ehb_pressure_pa[:, :2], 2.5e6)
    np.testing.assert_array_equal(s.ehb_pressure_pa[:, 2:], 0.0)


def test_ehb_step() -> None:
    s = cycles.ehb_step(3e6, corners=(0, 2), t_on_s=0.5, t_off_s=1.5, duration_s=2.5)
    t, p = s.time_s, s.ehb_pressure_pa
    assert s.mode == "replay" and s.neutral and s.dt_s == pytest.approx(0.001)
    assert p.shape == (2501, 4)
    on = np.nonzero(p[:, 0] > 0)[0]
    assert t[on[0]] == pytest.approx(0.5) and t[on[-1]] == pytest.approx(1.499)
    assert len(on) == 1000
    np.testing.assert_array_equal(p[:, 0], p[:, 2])
    assert np.all(p[:, [1, 3]] == 0.0) and np.all(p[on, 0] == 3e6)
    with pytest.raises(ValueError, match="corners"):
        cycles.ehb_step(3e6, corners=(4,))


def test_ehb_ramp() -> None:
    s = cycles.ehb_ramp()
    t, p = s.time_s, s.ehb_pressure_pa
    assert s.mode == "replay" and s.neutral and s.initial_speed_mps == 25.0
    assert np.all(p[:, [0, 2, 3]] == 0.0)
    assert np.all(p[t <= 0.5, 1] == 0.0)
    assert p[-1, 1] == pytest.approx(5e5 * 19.5)
    late = t > 0.5
    assert np.polyfit(t[late], p[late, 1], 1)[0] == pytest.approx(5e5, rel=1e-9)
    all4 = cycles.ehb_ramp(corners=(0, 1, 2, 3))
    np.testing.assert_array_equal(all4.ehb_pressure_pa[:, 0], all4.ehb_pressure_pa[:, 3])


# ------------------------------------------------------------------------------------------ specs


@pytest.mark.parametrize(
    ("spec", "check"),
    [
        ("wltc3b", lambda s: s.name == "wltc3b" and s.duration_s == pytest.approx(1800.0)),
        ("stop:v0_mps=27.8,decel_mps2=3",
         lambda s: s.initial_speed_mps == 27.8 and s.dt_s == pytest.approx(0.01)),
        ("panic_stop:v0_mps=30", lambda s: s.mode == "replay" and s.initial_speed_mps == 30.0),
        ("synthetic:seed=3,duration_s=300", lambda s: s.duration_s == pytest.approx(300.0)),
        ("downhill", lambda s: np.all(s.grade == -0.08)),
        ("coast_down", lambda s: s.neutral),
        ("repeated_stops:n_stops=5", lambda s: s.meta["n_stops"] == 5),
        ("ehb_step:pressure_pa=2e6,corners=(0,1)",
         lambda s: np.all(s.ehb_pressure_pa[:, 2:] == 0) and s.ehb_pressure_pa[:, 1].max() == 2e6),
        ("udds:dt_s=1", lambda s: s.dt_s == pytest.approx(1.0)),
    ],
)
def test_scenario_by_name(spec: str, check) -> None:
    assert check(cycles.scenario_by_name(spec))


def test_scenario_by_name_dt_and_path(tmp_path) -> None:
    assert cycles.scenario_by_name("stop:v0_mps=10,decel_mps2=2", dt_s=0.05).dt_s == pytest.approx(0.05)
    s = cycles.scenario_by_name("stop:v0_mps=10,decel_mps2=2,dt_s=0.02", dt_s=0.05)
    assert s.dt_s == pytest.approx(0.02)  # the spec wins
    p = _write(tmp_path, "t,kmh\n0,0\n1,36\n2,0\n")
    s = cycles.scenario_by_name(str(p), dt_s=0.5)
    assert s.target_speed_mps.max() == pytest.approx(10.0) and s.dt_s == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("spec", "patterns"),
    [
        ("warp_drive", ["warp_drive", "udds", "wltc3b", "panic_stop", "synthetic"]),
        ("stop:v0=3,decel_mps2=2", ["'v0'", "v0_mps", "decel_mps2", "hold_s"]),
        ("synthetic:seed=1,speed=3", ["'speed'", "seed", "duration_s", "max_speed_mps"]),
        ("stop:decel_mps2=2", ["missing", "v0_mps"]),
        ("stop:v0_mps", ["key=value"]),
        ("stop:v0_mps=fast,decel_mps2=2", ["v0_mps", "'fast'"]),
        ("synthetic:seed=1.5", ["seed", "'1.5'"]),
    ],
)
def test_scenario_by_name_refuses(spec: str, patterns: list[str]) -> None:
    with pytest.raises(ValueError) as e:
        cycles.scenario_by_name(spec)
    for pat in patterns:
        assert pat in str(e.value), (pat, str(e.value))
