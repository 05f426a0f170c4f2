"""Drive cycles and test manoeuvres, as `Scenario` objects on a uniform time grid.

Shipped regulatory cycles (see data/cycles/PROVENANCE.md), a loader for user CSV files, a seeded
synthetic cycle generator, the braking / EHB manoeuvres used for validation, and a small spec parser
(`scenario_by_name`) for command lines and configs. SI units throughout; every name carries its unit.
"""

from __future__ import annotations

import csv
import inspect
import math
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from vehicle.scenario import Scenario

DATA_DIR = Path(__file__).resolve().parent / "data" / "cycles"

SHIPPED: dict[str, str] = {
    "udds": "udds.csv",
    "hwfet": "hwfet.csv",
    "us06": "us06.csv",
    "wltc3a": "wltc_3a.csv",
    "wltc3b": "wltc_3b.csv",
    "nedc": "nedc.csv",
    "ftp75": "udds.csv",  # built from UDDS: see load_cycle
    "tsdc": "TSDC_tripno_42648_cycle.csv",
}

_SOURCES: dict[str, str] = {
    "udds": "EPA UDDS (40 CFR 86 App. I), FASTSim 2.1.5 udds.csv (NREL, Apache-2.0)",
    "hwfet": "EPA HWFET (40 CFR 600 App. I), FASTSim 2.1.5 hwfet.csv (NREL, Apache-2.0)",
    "us06": "EPA US06 (40 CFR 86 App. I), FASTSim 2.1.5 us06.csv (NREL, Apache-2.0)",
    "wltc3a": "WLTC class 3a (UN GTR 15, EU 2017/1151), FASTSim 2.1.5 wltc_3a.csv (NREL, Apache-2.0)",
    "wltc3b": "WLTC class 3b (UN GTR 15, EU 2017/1151), FASTSim 2.1.5 wltc_3b.csv (NREL, Apache-2.0)",
    "nedc": "NEDC (UNECE R83), from the EU JRC wltp package NEDC table (EUPL-1.1)",
    "ftp75": "EPA FTP-75 (40 CFR 86): UDDS + 600 s soak + first 505 s of UDDS, from FASTSim 2.1.5 udds.csv",
    "tsdc": "NREL TSDC trip 42648 as distributed in FASTSim 2.1.5 (Apache-2.0)",
}

FTP75_SOAK_S = 600.0
FTP75_BAG3_S = 505.0

TIME_COLUMNS = ("cycSecs", "time_s", "time", "t", "Time [s]")
SPEED_MPS_COLUMNS = ("cycMps", "mps", "speed_mps", "v_mps")
SPEED_KMH_COLUMNS = ("speed_kmh", "kmh", "Velocity [km/h]", "speed_kph")
GRADE_COLUMNS = ("cycGrade", "grade")

MAX_SPEED_MPS = 120.0
MAX_ABS_GRADE = 0.5
MAX_STOP_DECEL_MPS2 = 15.0  # 1.5 g: beyond any road tyre's grip (dry asphalt peaks near 1.2)


# --------------------------------------------------------------------------------------------- helpers


def uniform_time_s(duration_s: float, dt_s: float) -> np.ndarray:
    """Uniform grid 0, dt, 2 dt, ... covering duration_s (the last sample at or just past it)."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s = {dt_s!r}, expected a finite value > 0")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s = {duration_s!r}, expected a finite value > 0")
    n = int(math.ceil(duration_s / dt_s - 1e-9)) + 1
    return np.arange(max(n, 2), dtype=np.float64) * dt_s


def resample(time_s: Sequence[float] | np.ndarray, values: Sequence[float] | np.ndarray,
             dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Linearly interpolate values (K,) or (K, n) sampled at increasing time_s onto 0, dt_s, 2 dt_s, ...

    The time axis is shifted to start at 0; the grid stops at the last sample that does not pass the
    end of the record (no extrapolation). Returns (new_time_s, new_values).
    """
    t = np.asarray(time_s, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise ValueError(f"resample: time_s must be 1-D with at least 2 samples, got shape {t.shape}")
    if v.shape[0] != t.shape[0]:
        raise ValueError(f"resample: values has {v.shape[0]} samples, time_s has {t.shape[0]}")
    if not np.all(np.diff(t) > 0):
        raise ValueError("resample: time_s must increase strictly")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"resample: dt_s = {dt_s!r}, expected a finite value > 0")
    t = t - t[0]
    n = int(math.floor(t[-1] / dt_s + 1e-6)) + 1
    if n < 2:
        raise ValueError(f"resample: record of {t[-1]} s is shorter than dt_s = {dt_s} s")
    tn = np.arange(n, dtype=np.float64) * dt_s
    tq = np.minimum(tn, t[-1])  # the last grid point may sit a hair past the end from rounding
    if v.ndim == 1:
        return tn, np.interp(tq, t, v)
    flat = v.reshape(v.shape[0], -1)
    out = np.stack([np.interp(tq, t, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return tn, out.reshape((n,) + v.shape[1:])


def _distance_m(time_s: np.ndarray, speed_mps: np.ndarray) -> float:
    return float(np.trapezoid(speed_mps, time_s))


# --------------------------------------------------------------------------------------------- CSV


def _norm(name: str) -> str:
    return " ".join(name.strip().strip('"').strip("'").lower().split())


def _pick(header: list[str], names: Sequence[str]) -> int | None:
    normed = [_norm(h) for h in header]
    for name in names:
        if _norm(name) in normed:
            return normed.index(_norm(name))
    return None


def _matches(header: list[str], names: Sequence[str]) -> list[int]:
    """Indices of every header column one of `names` matches, in header order."""
    wanted = {_norm(n) for n in names}
    return [i for i, h in enumerate(header) if _norm(h) in wanted]


def _sniff_delimiter(header_line: str) -> str:
    counts = {d: header_line.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=lambda d: counts[d])
    return best if counts[best] > 0 else ","


def _to_float(cell: str, decimal_comma: bool) -> float:
    s = cell.strip()
    if decimal_comma:
        s = s.replace(",", ".")
    return float(s)


def read_cycle_csv(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read and check a speed-trace CSV. Returns (time_s, speed_mps, grade), time shifted to start at 0.

    Comma, semicolon or tab separated (sniffed from the header), optional UTF-8 BOM, header names matched
    case-insensitively (see TIME_COLUMNS, SPEED_MPS_COLUMNS, SPEED_KMH_COLUMNS, GRADE_COLUMNS). With a
    semicolon separator a decimal comma is accepted. Bad files raise ValueError naming the file, the row
    (1-based data row) or column and the value. Where several columns give the same signal (two speed
    columns, say), the first accepted name's column is used (m/s before km/h) and one UserWarning per file
    names the file, the column used and the ones ignored.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"{p}: not a UTF-8 text file ({e})") from None
    lines = text.splitlines()
    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise ValueError(f"{p}: empty file, expected a header row and at least 2 data rows")
    delim = _sniff_delimiter(lines[first])
    decimal_comma = delim == ";"
    rows = list(csv.reader(lines[first:], delimiter=delim))
    header = [h.strip() for h in rows[0]]

    accepted = (f"time from {list(TIME_COLUMNS)}; speed from {list(SPEED_MPS_COLUMNS)} (m/s) or "
                f"{list(SPEED_KMH_COLUMNS)} (km/h); optional grade from {list(GRADE_COLUMNS)} "
                "(case-insensitive)")
    i_t = _pick(header, TIME_COLUMNS)
    i_v = _pick(header, SPEED_MPS_COLUMNS)
    kmh = False
    if i_v is None:
        i_v = _pick(header, SPEED_KMH_COLUMNS)
        kmh = i_v is not None
    i_g = _pick(header, GRADE_COLUMNS)
    missing = [what for what, i in (("time", i_t), ("speed", i_v)) if i is None]
    if missing:
        raise ValueError(f"{p}: no {' or '.join(missing)} column; found columns {header} "
                         f"(separator {delim!r}); accepted: {accepted}")
    cols = [("time", i_t), ("speed", i_v)] + ([("grade", i_g)] if i_g is not None else [])
    repeats = []  # signals more than one column gives: warned about once the file has been read
    for what, i, names in (("time", i_t, TIME_COLUMNS), ("speed", i_v, SPEED_MPS_COLUMNS + SPEED_KMH_COLUMNS),
                           ("grade", i_g, GRADE_COLUMNS)):
        ignored = [header[j] for j in _matches(header, names) if j != i]
        if i is not None and ignored:
            unit = (" (km/h)" if kmh else " (m/s)") if what == "speed" else ""
            repeats.append(f"{what} from column {header[i]!r}{unit}, ignored {ignored}")

    data: list[tuple[float, ...]] = []
    row_no = 0
    for line_off, cells in enumerate(rows[1:], start=first + 2):
        if not any(c.strip() for c in cells):
            continue
        row_no += 1
        where = f"{p}: row {row_no} (line {line_off})"
        vals = []
        for _what, i in cols:
            if i >= len(cells):
                raise ValueError(f"{where}: has {len(cells)} fields, column {header[i]!r} "
                                 f"(field {i + 1}) is missing")
            try:
                vals.append(_to_float(cells[i], decimal_comma))
            except ValueError:
                raise ValueError(f"{where}, column {header[i]!r}: {cells[i]!r} is not a number") from None
        data.append(tuple(vals))

    if len(data) < 2:
        raise ValueError(f"{p}: {len(data)} data row(s), expected at least 2")
    arr = np.asarray(data, dtype=np.float64)
    t, v = arr[:, 0], arr[:, 1]
    g = arr[:, 2] if i_g is not None else np.zeros_like(t)
    unit = "km/h" if kmh else "m/s"
    v_name = header[i_v]

    bad_t = ~np.isfinite(t)
    if np.any(bad_t):
        r = int(np.argmax(bad_t))
        raise ValueError(f"{p}: row {r + 1}, column {header[i_t]!r}: time {float(t[r])!r} is not finite")
    dec = np.diff(t) <= 0
    if np.any(dec):
        r = int(np.argmax(dec)) + 1
        raise ValueError(f"{p}: row {r + 1}, column {header[i_t]!r}: time is not increasing "
                         f"({float(t[r])!r} s at row {r + 1} after {float(t[r - 1])!r} s at row {r})")
    for r in range(len(v)):
        if not math.isfinite(v[r]) or v[r] < 0:
            raise ValueError(f"{p}: row {r + 1}, column {v_name!r}: speed {float(v[r])!r} {unit} is "
                             "negative or not finite")
    if kmh:
        v = v / 3.6
    over = v > MAX_SPEED_MPS
    if np.any(over):
        r = int(np.argmax(over))
        raw = float(arr[r, 1])
        raise ValueError(f"{p}: row {r + 1}, column {v_name!r}: speed {raw!r} {unit} is above "
                         f"{MAX_SPEED_MPS} m/s")
    bad_g = ~np.isfinite(g) | (np.abs(g) > MAX_ABS_GRADE)
    if np.any(bad_g):
        r = int(np.argmax(bad_g))
        raise ValueError(f"{p}: row {r + 1}, column {header[i_g]!r}: grade {float(g[r])!r} is not finite "
                         f"or |grade| > {MAX_ABS_GRADE} (grade is rise over run, 0.05 = 5 %)")
    if repeats:
        warnings.warn(f"{p}: several columns give the same signal: " + "; ".join(repeats), stacklevel=2)
    return t - t[0], v, g


# --------------------------------------------------------------------------------------------- cycles


def available_cycles() -> list[str]:
    """Names accepted by load_cycle besides file paths."""
    return list(SHIPPED)


def _canonical_cycle(name: str) -> str | None:
    key = name.strip().lower().replace("_", "").replace("-", "").replace(" ", "")
    return key if key in SHIPPED else None


def _ftp75(t: np.ndarray, v: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """UDDS, a 600 s soak at rest, then the first 505 s of UDDS again (bag-3 hot start)."""
    bag = t <= FTP75_BAG3_S + 1e-9
    start = t[-1] + FTP75_SOAK_S
    if v[-1] != 0.0 or v[0] != 0.0:
        raise ValueError("FTP-75: UDDS trace must start and end at rest")
    return (np.concatenate([t, start + t[bag]]), np.concatenate([v, v[bag]]),
            np.concatenate([g, g[bag]]))


def load_cycle(name_or_path: str | os.PathLike, dt_s: float = 0.1) -> Scenario:
    """A shipped cycle (see available_cycles) or a user CSV file, resampled to dt_s, in follow mode."""
    key = _canonical_cycle(str(name_or_path)) if isinstance(name_or_path, str) else None
    if key is not None:
        path = DATA_DIR / SHIPPED[key]
        name, source = key, _SOURCES[key]
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ValueError(f"{str(name_or_path)!r} is neither a shipped cycle {available_cycles()} "
                             "nor an existing CSV file")
        name, source = path.stem, str(path)
    t, v, g = read_cycle_csv(path)
    if key == "ftp75":
        t, v, g = _ftp75(t, v, g)
    tn, vg = resample(t, np.stack([v, g], axis=1), dt_s)
    vn = np.maximum(vg[:, 0], 0.0)
    meta = {"source": source, "file": str(path), "distance_m": _distance_m(tn, vn),
            "source_duration_s": float(t[-1]), "source_distance_m": _distance_m(t, v)}
    return Scenario(name=name, time_s=tn, target_speed_mps=vn, grade=vg[:, 1], mode="follow",
                    initial_speed_mps=float(vn[0]), meta=meta)


# --------------------------------------------------------------------------------------------- synthetic


def _s_curve(v_from: float, v_to: float, accel_mps2: float, jerk_mps3: float) -> list[tuple[float, float]]:
    """Constant-jerk pieces (jerk_mps3, duration_s) taking the speed from v_from to v_to at rest-to-rest
    acceleration, |acceleration| <= accel_mps2 and |jerk| <= jerk_mps3 (no overshoot)."""
    dv = v_to - v_from
    if abs(dv) < 1e-12:
        return []
    sgn = 1.0 if dv > 0 else -1.0
    if abs(dv) >= accel_mps2**2 / jerk_mps3:
        t_j = accel_mps2 / jerk_mps3
        return [(sgn * jerk_mps3, t_j), (0.0, abs(dv) / accel_mps2 - t_j), (-sgn * jerk_mps3, t_j)]
    t_j = math.sqrt(abs(dv) / jerk_mps3)
    return [(sgn * jerk_mps3, t_j), (-sgn * jerk_mps3, t_j)]


def _s_curve_time_s(v_from: float, v_to: float, accel_mps2: float, jerk_mps3: float) -> float:
    return sum(d for _, d in _s_curve(v_from, v_to, accel_mps2, jerk_mps3))


def _micro_trip_legs(rng: np.random.Generator, max_speed_mps: float, max_accel_mps2: float,
                     max_decel_mps2: float) -> Iterator[tuple[float, float, float, float]]:
    """Endless (target_speed_mps, accel_mps2, decel_mps2, hold_s) legs: stops, accelerations, cruises."""
    yield 0.0, max_accel_mps2, max_decel_mps2, float(rng.uniform(2.0, 8.0))
    while True:
        urban = rng.random() < 0.65
        hi = min(max_speed_mps, 16.7 if urban else max_speed_mps)
        lo = min(6.0 if urban else 16.7, 0.5 * hi)
        cruise = float(rng.uniform(lo, hi))
        n_speeds = 1 + int(rng.random() < 0.4) + int(rng.random() < 0.2)
        for _ in range(n_speeds):
            acc = float(rng.uniform(0.4, 1.0)) * max_accel_mps2
            dec = float(rng.uniform(0.3, 0.8)) * max_decel_mps2
            yield cruise, acc, dec, 0.0
            t_cruise = float(rng.uniform(5.0, 40.0) if urban else rng.uniform(20.0, 120.0))
            while t_cruise > 0:  # gentle variation around the cruise speed
                hold = min(t_cruise, float(rng.uniform(3.0, 10.0)))
                wobble = min(max_speed_mps, cruise * (1.0 + float(rng.uniform(-0.06, 0.06))))
                yield wobble, 0.25 * max_accel_mps2, 0.15 * max_decel_mps2, hold
                t_cruise -= hold
            cruise = float(rng.uniform(lo, hi))
        yield 0.0, max_accel_mps2, float(rng.uniform(0.3, 0.8)) * max_decel_mps2, \
            float(rng.uniform(2.0, 30.0) if urban else rng.uniform(2.0, 15.0))


def synthetic_cycle(seed: int, duration_s: float = 600.0, dt_s: float = 0.1, max_speed_mps: float = 33.0,
                    max_accel_mps2: float = 1.5, max_decel_mps2: float = 3.0,
                    max_jerk_mps3: float = 2.0) -> Scenario:
    """A seeded random urban / extra-urban cycle of micro-trips, starting and ending at rest.

    Each micro-trip: a stop, an acceleration to a random cruise speed (urban up to 60 km/h or
    extra-urban up to max_speed_mps), a cruise with gentle random variation, sometimes a change to
    another speed, then a deceleration to rest. Speed changes are S-curves of constant-jerk pieces,
    so acceleration stays within [-max_decel_mps2, max_accel_mps2] and its rate within max_jerk_mps3,
    at any dt_s. The last micro-trip is cut so the cycle ends with at least 3 s at rest.
    Same seed -> identical arrays.
    """
    for label, val, hi in (("max_speed_mps", max_speed_mps, MAX_SPEED_MPS), ("max_accel_mps2",
                           max_accel_mps2, 20.0), ("max_decel_mps2", max_decel_mps2, 20.0),
                           ("max_jerk_mps3", max_jerk_mps3, 100.0)):
        if not (math.isfinite(val) and 0 < val <= hi):
            raise ValueError(f"synthetic_cycle: {label} = {val!r}, expected a value in (0, {hi}]")
    t = uniform_time_s(duration_s, dt_s)
    t_end = float(t[-1])
    rng = np.random.default_rng(seed)
    legs = _micro_trip_legs(rng, max_speed_mps, max_accel_mps2, max_decel_mps2)
    d_final = 0.8 * max_decel_mps2
    rest_s = 3.0

    def t_stop(v: float) -> float:
        return _s_curve_time_s(v, 0.0, d_final, max_jerk_mps3)

    pieces: list[tuple[float, float]] = []  # (jerk_mps3, duration_s) from rest at t = 0
    t_cur, v_cur = 0.0, 0.0
    while True:
        v_to, a_up, a_dn, hold = next(legs)
        curve = _s_curve(v_cur, v_to, a_up if v_to > v_cur else a_dn, max_jerk_mps3)
        t_leg = sum(d for _, d in curve) + hold
        if t_cur + t_leg + t_stop(v_to) + rest_s > t_end:
            break
        pieces += curve + [(0.0, hold)]
        t_cur, v_cur = t_cur + t_leg, v_to
    slack = max(t_end - rest_s - t_cur - t_stop(v_cur), 0.0)  # cut the last trip: hold, then stop
    pieces += [(0.0, slack)] + _s_curve(v_cur, 0.0, d_final, max_jerk_mps3)

    # sample the piecewise-constant-jerk profile exactly
    starts, v0s, a0s, js = [], [], [], []
    tt, vv, aa = 0.0, 0.0, 0.0
    for j, d in pieces:
        if d <= 0:
            continue
        starts.append(tt)
        v0s.append(vv)
        a0s.append(aa)
        js.append(j)
        tt, vv, aa = tt + d, vv + aa * d + 0.5 * j * d * d, aa + j * d
        if j != 0.0 and abs(aa) < 1e-9:
            aa = 0.0
    speed = np.zeros_like(t)
    if starts:
        st = np.asarray(starts)
        idx = np.clip(np.searchsorted(st, t, side="right") - 1, 0, len(st) - 1)
        tau = t - st[idx]
        speed = np.asarray(v0s)[idx] + np.asarray(a0s)[idx] * tau + 0.5 * np.asarray(js)[idx] * tau**2
        speed[t >= tt] = 0.0  # at rest after the final stop
        speed = np.clip(speed, 0.0, max_speed_mps)
    speed[0] = 0.0
    speed[-1] = 0.0
    return Scenario(name=f"synthetic_{seed}", time_s=t, target_speed_mps=speed, grade=np.zeros_like(t),
                    meta={"source": f"synthetic_cycle(seed={seed})", "seed": seed,
                          "distance_m": _distance_m(t, speed)})


# --------------------------------------------------------------------------------------------- manoeuvres


def _check_positive(fn: str, **kw: float) -> None:
    for k, val in kw.items():
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"{fn}: {k} = {val!r}, expected a finite value > 0")


def _check_speed(fn: str, **kw: float) -> None:
    for k, val in kw.items():
        if not (math.isfinite(val) and 0 <= val <= MAX_SPEED_MPS):
            raise ValueError(f"{fn}: {k} = {val!r}, expected a value in [0, {MAX_SPEED_MPS}] m/s")


def _corners(fn: str, corners: Sequence[int]) -> tuple[int, ...]:
    c = tuple(int(x) for x in corners)
    if not c or any(x not in (0, 1, 2, 3) for x in c) or len(set(c)) != len(c):
        raise ValueError(f"{fn}: corners = {corners!r}, expected distinct indices from 0..3 "
                         "(FL, FR, RL, RR)")
    return c


def stop(v0_mps: float, decel_mps2: float, hold_s: float = 2.0, dt_s: float = 0.01) -> Scenario:
    """Follow mode: cruise at v0_mps for hold_s, decelerate linearly at decel_mps2 to rest, 3 s at rest."""
    _check_positive("stop", v0_mps=v0_mps, decel_mps2=decel_mps2)
    if decel_mps2 > MAX_STOP_DECEL_MPS2:
        raise ValueError(f"stop: decel_mps2 = {decel_mps2!r}, expected at most {MAX_STOP_DECEL_MPS2} m/s^2 (1.5 g; "
                         "no car on road tyres can follow a steeper stop)")
    _check_speed("stop", v0_mps=v0_mps)
    t_stop = v0_mps / decel_mps2
    t = uniform_time_s(hold_s + t_stop + 3.0, dt_s)
    v = np.clip(v0_mps - decel_mps2 * (t - hold_s), 0.0, v0_mps)
    return Scenario(name=f"stop_{v0_mps:g}mps_{decel_mps2:g}mps2", time_s=t, target_speed_mps=v,
                    grade=np.zeros_like(t), mode="follow", initial_speed_mps=float(v0_mps),
                    meta={"source": "manoeuvre stop",
                          "distance_m": v0_mps * hold_s + v0_mps**2 / (2 * decel_mps2),
                          "brake_start_s": hold_s, "brake_end_s": hold_s + t_stop, "decel_mps2": decel_mps2})


def _pedal_stop(name: str, v0_mps: float, pedal_travel_m: float, pedal_rate_mps: float, hold_s: float,
                dt_s: float, sizing_decel_mps2: float, trace_decel_mps2: float) -> Scenario:
    _check_positive(name, v0_mps=v0_mps, pedal_travel_m=pedal_travel_m, pedal_rate_mps=pedal_rate_mps)
    _check_speed(name, v0_mps=v0_mps)
    if pedal_travel_m > 0.2:
        raise ValueError(f"{name}: pedal_travel_m = {pedal_travel_m!r}, expected at most 0.2 m")
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"{name}: hold_s = {hold_s!r}, expected a finite value >= 0")
    t_ramp = pedal_travel_m / pedal_rate_mps
    t = uniform_time_s(hold_s + t_ramp + v0_mps / sizing_decel_mps2 + 3.0, dt_s)
    pedal = np.clip(pedal_rate_mps * (t - hold_s), 0.0, pedal_travel_m)
    v = np.clip(v0_mps - trace_decel_mps2 * (t - hold_s), 0.0, v0_mps)
    return Scenario(name=f"{name}_{v0_mps:g}mps", time_s=t, target_speed_mps=v, grade=np.zeros_like(t),
                    mode="replay", pedal_travel_m=pedal, throttle=np.zeros_like(t),
                    initial_speed_mps=float(v0_mps),
                    meta={"source": f"manoeuvre {name}", "distance_m": _distance_m(t, v),
                          "pedal_start_s": hold_s, "pedal_full_s": hold_s + t_ramp,
                          "pedal_travel_m": pedal_travel_m})


def panic_stop(v0_mps: float, pedal_travel_m: float = 0.10, pedal_rate_mps: float = 1.0, hold_s: float = 1.0,
               dt_s: float = 0.01) -> Scenario:
    """Replay mode: throttle 0; pedal 0 for hold_s, ramps at pedal_rate_mps to pedal_travel_m and stays.

    Long enough to stop from v0_mps at 6 m/s^2, plus 3 s. target_speed_mps (plots only) is v0 then a
    linear deceleration at 8 m/s^2 to rest.
    """
    return _pedal_stop("panic_stop", v0_mps, pedal_travel_m, pedal_rate_mps, hold_s, dt_s, 6.0, 8.0)


def constant_pedal_stop(v0_mps: float, pedal_travel_m: float, hold_s: float = 0.5,
                        pedal_rate_mps: float = 0.5, dt_s: float = 0.01,
                        min_decel_mps2: float = 1.0) -> Scenario:
    """Replay mode: like panic_stop with a chosen pedal travel and rate (analytic-stop tests).

    Long enough to stop from v0_mps at min_decel_mps2, plus 3 s; target_speed_mps (plots only) is v0
    then a linear deceleration at min_decel_mps2.
    """
    _check_positive("constant_pedal_stop", min_decel_mps2=min_decel_mps2)
    return _pedal_stop("constant_pedal_stop", v0_mps, pedal_travel_m, pedal_rate_mps, hold_s, dt_s,
                       min_decel_mps2, min_decel_mps2)


def _piecewise(knots: list[tuple[float, float]], dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    kt = np.array([k[0] for k in knots])
    kv = np.array([k[1] for k in knots])
    t = uniform_time_s(float(kt[-1]), dt_s)
    return t, np.interp(t, kt, kv)


def repeated_stops(n_stops: int = 10, v_high_mps: float = 33.3, v_low_mps: float = 2.0,
                   decel_mps2: float = 4.0, accel_mps2: float = 2.0, cruise_s: float = 5.0,
                   dt_s: float = 0.1) -> Scenario:
    """Follow mode fade test: starting at v_low_mps, n_stops times accelerate to v_high_mps at accel_mps2,
    cruise cruise_s, brake at decel_mps2 to v_low_mps; 1 s at v_low_mps between and 2 s at the end."""
    if int(n_stops) != n_stops or n_stops < 1:
        raise ValueError(f"repeated_stops: n_stops = {n_stops!r}, expected an integer >= 1")
    _check_positive("repeated_stops", decel_mps2=decel_mps2, accel_mps2=accel_mps2, v_high_mps=v_high_mps)
    _check_speed("repeated_stops", v_high_mps=v_high_mps, v_low_mps=v_low_mps)
    if not v_high_mps > v_low_mps:
        raise ValueError(f"repeated_stops: v_high_mps = {v_high_mps!r} must exceed v_low_mps = {v_low_mps!r}")
    dv = v_high_mps - v_low_mps
    knots = [(0.0, v_low_mps)]
    tk = 1.0
    knots.append((tk, v_low_mps))
    brakes = []
    for _ in range(int(n_stops)):
        tk += dv / accel_mps2
        knots.append((tk, v_high_mps))
        tk += cruise_s
        knots.append((tk, v_high_mps))
        brakes.append(tk)
        tk += dv / decel_mps2
        knots.append((tk, v_low_mps))
        tk += 1.0
        knots.append((tk, v_low_mps))
    knots[-1] = (tk + 1.0, v_low_mps)
    t, v = _piecewise(knots, dt_s)
    return Scenario(name=f"repeated_stops_{int(n_stops)}", time_s=t, target_speed_mps=v,
                    grade=np.zeros_like(t), mode="follow", initial_speed_mps=float(v_low_mps),
                    meta={"source": "manoeuvre repeated_stops", "distance_m": _distance_m(t, v),
                          "brake_start_s": brakes, "n_stops": int(n_stops)})


def downhill(grade: float = -0.08, length_m: float = 5000.0, speed_mps: float = 16.7, dt_s: float = 0.1,
             stop_decel_mps2: float = 2.0) -> Scenario:
    """Follow mode: start at speed_mps (the first 5 s settle the driver), hold it on a constant grade for
    length_m, then brake at stop_decel_mps2 to rest and wait 3 s, still on the grade."""
    if not (math.isfinite(grade) and abs(grade) <= MAX_ABS_GRADE):
        raise ValueError(f"downhill: grade = {grade!r}, expected |grade| <= {MAX_ABS_GRADE}")
    _check_positive("downhill", length_m=length_m, speed_mps=speed_mps, stop_decel_mps2=stop_decel_mps2)
    _check_speed("downhill", speed_mps=speed_mps)
    t_hill = max(length_m / speed_mps, 5.0)
    t_stop = speed_mps / stop_decel_mps2
    t, v = _piecewise([(0.0, speed_mps), (t_hill, speed_mps), (t_hill + t_stop, 0.0),
                       (t_hill + t_stop + 3.0, 0.0)], dt_s)
    return Scenario(name=f"downhill_{grade:g}", time_s=t, target_speed_mps=v, grade=np.full_like(t, grade),
                    mode="follow", initial_speed_mps=float(speed_mps),
                    meta={"source": "manoeuvre downhill", "distance_m": _distance_m(t, v),
                          "settle_s": 5.0, "brake_start_s": t_hill, "grade": grade})


def coast_down(v0_mps: float = 33.3, v_end_mps: float = 1.0, dt_s: float = 0.1,
               max_duration_s: float = 400.0) -> Scenario:
    """Replay mode, neutral, pedal and throttle zero, from v0_mps; target trace flat at v0 (plots only).

    meta["stop_below_mps"] = v_end_mps tells the host when the coast-down is over.
    """
    _check_positive("coast_down", v0_mps=v0_mps, max_duration_s=max_duration_s)
    _check_speed("coast_down", v0_mps=v0_mps, v_end_mps=v_end_mps)
    if not v0_mps > v_end_mps:
        raise ValueError(f"coast_down: v0_mps = {v0_mps!r} must exceed v_end_mps = {v_end_mps!r}")
    t = uniform_time_s(max_duration_s, dt_s)
    z = np.zeros_like(t)
    return Scenario(name=f"coast_down_{v0_mps:g}mps", time_s=t, target_speed_mps=np.full_like(t, v0_mps),
                    grade=z, mode="replay", pedal_travel_m=z.copy(), throttle=z.copy(),
                    initial_speed_mps=float(v0_mps), neutral=True,
                    meta={"source": "manoeuvre coast_down", "stop_below_mps": v_end_mps})


def hill_hold(grade: float, front_pressure_pa: float, duration_s: float = 5.0,
              dt_s: float = 0.01) -> Scenario:
    """Replay mode, neutral, at rest on grade with front_pressure_pa on FL, FR and 0 on RL, RR
    (the torque-wheel calibration of thesis Table 2)."""
    if not (math.isfinite(grade) and abs(grade) <= MAX_ABS_GRADE):
        raise ValueError(f"hill_hold: grade = {grade!r}, expected |grade| <= {MAX_ABS_GRADE}")
    if not (math.isfinite(front_pressure_pa) and front_pressure_pa >= 0):
        raise ValueError(f"hill_hold: front_pressure_pa = {front_pressure_pa!r}, "
                         "expected a finite value >= 0")
    t = uniform_time_s(duration_s, dt_s)
    z = np.zeros_like(t)
    p = np.zeros((t.shape[0], 4))
    p[:, 0:2] = front_pressure_pa
    return Scenario(name=f"hill_hold_{grade:g}", time_s=t, target_speed_mps=z, grade=np.full_like(t, grade),
                    mode="replay", pedal_travel_m=z.copy(), throttle=z.copy(), ehb_pressure_pa=p,
                    initial_speed_mps=0.0, neutral=True,
                    meta={"source": "manoeuvre hill_hold", "distance_m": 0.0,
                          "front_pressure_pa": front_pressure_pa})


def ehb_step(pressure_pa: float, corners: tuple[int, ...] = (0, 1, 2, 3), t_on_s: float = 0.5,
             t_off_s: float = 1.5, duration_s: float = 2.5, v0_mps: float = 20.0,
             dt_s: float = 0.001) -> Scenario:
    """Replay mode, neutral: EHB pressure request pressure_pa on the listed corners for
    t_on_s <= t < t_off_s (the step-response test of thesis 6.4.1). Corners: 0 FL, 1 FR, 2 RL, 3 RR."""
    c = _corners("ehb_step", corners)
    _check_positive("ehb_step", pressure_pa=pressure_pa)
    _check_speed("ehb_step", v0_mps=v0_mps)
    if not (0 <= t_on_s < t_off_s <= duration_s):
        raise ValueError(f"ehb_step: expected 0 <= t_on_s < t_off_s <= duration_s, got "
                         f"t_on_s = {t_on_s!r}, t_off_s = {t_off_s!r}, duration_s = {duration_s!r}")
    t = uniform_time_s(duration_s, dt_s)
    half = 0.5 * dt_s  # decide on/off by the nearest grid point, free of rounding
    on = (t >= t_on_s - half) & (t < t_off_s - half)
    p = np.zeros((t.shape[0], 4))
    p[np.ix_(on, c)] = pressure_pa
    z = np.zeros_like(t)
    return Scenario(name=f"ehb_step_{pressure_pa:g}pa", time_s=t, target_speed_mps=np.full_like(t, v0_mps),
                    grade=z, mode="replay", pedal_travel_m=z.copy(), throttle=z.copy(), ehb_pressure_pa=p,
                    initial_speed_mps=float(v0_mps), neutral=True,
                    meta={"source": "manoeuvre ehb_step", "corners": c, "t_on_s": t_on_s,
                          "t_off_s": t_off_s, "pressure_pa": pressure_pa})


def ehb_ramp(rate_pa_per_s: float = 5e5, corners: tuple[int, ...] = (1,), v0_mps: float = 25.0,
             t_start_s: float = 0.5, duration_s: float = 20.0, dt_s: float = 0.01,
             max_pressure_pa: float | None = None) -> Scenario:
    """Replay mode, neutral: EHB pressure rising at rate_pa_per_s from t_start_s on the listed corners
    (thesis 6.4.2: 5 bar/s on FR or all four), capped at max_pressure_pa if given."""
    c = _corners("ehb_ramp", corners)
    _check_positive("ehb_ramp", rate_pa_per_s=rate_pa_per_s)
    _check_speed("ehb_ramp", v0_mps=v0_mps)
    if not (0 <= t_start_s < duration_s):
        raise ValueError(f"ehb_ramp: expected 0 <= t_start_s < duration_s, got {t_start_s!r}, {duration_s!r}")
    t = uniform_time_s(duration_s, dt_s)
    ramp = rate_pa_per_s * np.maximum(t - t_start_s, 0.0)
    if max_pressure_pa is not None:
        ramp = np.minimum(ramp, max_pressure_pa)
    p = np.zeros((t.shape[0], 4))
    p[:, list(c)] = ramp[:, None]
    z = np.zeros_like(t)
    return Scenario(name=f"ehb_ramp_{rate_pa_per_s:g}pa_per_s", time_s=t,
                    target_speed_mps=np.full_like(t, v0_mps), grade=z, mode="replay",
                    pedal_travel_m=z.copy(), throttle=z.copy(), ehb_pressure_pa=p,
                    initial_speed_mps=float(v0_mps), neutral=True,
                    meta={"source": "manoeuvre ehb_ramp", "corners": c, "t_start_s": t_start_s,
                          "rate_pa_per_s": rate_pa_per_s})


# --------------------------------------------------------------------------------------------- specs


MANOEUVRES: dict[str, Callable[..., Scenario]] = {
    "stop": stop,
    "panic_stop": panic_stop,
    "constant_pedal_stop": constant_pedal_stop,
    "repeated_stops": repeated_stops,
    "downhill": downhill,
    "coast_down": coast_down,
    "hill_hold": hill_hold,
    "ehb_step": ehb_step,
    "ehb_ramp": ehb_ramp,
    "synthetic": synthetic_cycle,
}


def _split_args(text: str) -> list[str]:
    """Split "a=1,b=(0,1)" on commas outside brackets."""
    parts, depth, cur = [], 0, []
    for ch in text:
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def _convert(fn: str, key: str, raw: str, default: object) -> object:
    s = raw.strip()
    try:
        if key == "corners" or isinstance(default, tuple):
            items = s.strip("()[]").replace("|", ",").replace("+", ",").replace(" ", ",").split(",")
            return tuple(int(x) for x in items if x)
        if key in ("seed", "n_stops") or (isinstance(default, int) and not isinstance(default, bool)):
            f = float(s)
            if f != int(f):
                raise ValueError
            return int(f)
        if s.lower() in ("none", "null") and default is None:
            return None
        return float(s)
    except ValueError:
        raise ValueError(f"{fn}: {key} = {raw!r} is not a valid value") from None


def scenario_by_name(spec: str, dt_s: float | None = None) -> Scenario:
    """Build a scenario from a spec string.

    "wltc3b" (a shipped cycle), "path/to/trace.csv", or "manoeuvre:key=value,key=value", e.g.
    "stop:v0_mps=27.8,decel_mps2=3", "synthetic:seed=3,duration_s=300", "downhill", "ehb_step:
    pressure_pa=3e6,corners=(0,1)". dt_s, if given, replaces the default time step (a dt_s key in the
    spec wins). Unknown names or keys raise ValueError listing the valid ones.
    """
    spec = spec.strip()
    if Path(spec).is_file():
        return load_cycle(spec, dt_s=0.1 if dt_s is None else dt_s)
    name, _, args = spec.partition(":")
    name = name.strip()
    lname = name.lower()
    pairs: dict[str, str] = {}
    for item in _split_args(args):
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"scenario {spec!r}: {item!r} is not key=value")
        if key in pairs:
            raise ValueError(f"scenario {spec!r}: key {key!r} given twice")
        pairs[key] = val

    cycle = _canonical_cycle(lname)
    if cycle is not None:
        fn: Callable[..., Scenario] = load_cycle
        params = {"dt_s": inspect.signature(load_cycle).parameters["dt_s"]}
        fixed: dict[str, object] = {"name_or_path": cycle}
    elif lname in MANOEUVRES:
        fn = MANOEUVRES[lname]
        params = dict(inspect.signature(fn).parameters)
        fixed = {}
    else:
        raise ValueError(f"unknown scenario {name!r}; valid: shipped cycles {available_cycles()}, "
                         f"manoeuvres {list(MANOEUVRES)}, or the path of an existing CSV file")
    kwargs: dict[str, object] = dict(fixed)
    for key, raw in pairs.items():
        if key not in params:
            raise ValueError(f"{lname}: unknown key {key!r}; valid keys: {list(params)}")
        kwargs[key] = _convert(lname, key, raw, params[key].default)
    if dt_s is not None and "dt_s" not in kwargs and "dt_s" in params:
        kwargs["dt_s"] = float(dt_s)
    missing = [k for k, p in params.items() if p.default is inspect.Parameter.empty and k not in kwargs]
    if missing:
        raise ValueError(f"{lname}: missing required key(s) {missing}; valid keys: {list(params)}")
    return fn(**kwargs)
