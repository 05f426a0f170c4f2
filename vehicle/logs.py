"""Measured drive logs: tables of named signals over time, read from files and turned into scenarios.

`MeasuredLog` holds a time axis and a dict of signals named in SI units with unit suffixes (speed_mps,
battery_current_a, heating_power_w, ...). Readers:

- `read_bmw_i3(path)`: the BMW i3 (60 Ah) drives of Steinstraeter, Buberger and Trifonov, "Battery and
  Heating Data in Real Driving Cycles", IEEE DataPort 2020, doi:10.21227/6jr9-5235 (10 Hz, ';'-separated,
  latin-1, decimal point).
- `read_signal_table(path)`: the project's own signal table, as `vehicle.sim.SimResult.write_csv` /
  `write_parquet` write it (one log per value of the `env` column).
- `read_log(path, format)` picks one of them (or detects it from the header); `read_logs(path_or_folder)`
  reads a file or every *.csv / *.parquet of a folder.

Only paths are accepted: nothing here knows where a data set lives.

What the BMW i3 signals hold (checked over the 32 summer trips TripA01-A32):

- Battery Current [A] is negative while the motor drives (mean -26 A to -125 A over the samples with
  motor torque > 20 Nm, every trip) and positive while it regenerates (torque < -20 Nm). The reader
  flips the sign: `battery_current_a` is positive for discharge, so `battery_voltage_v *
  battery_current_a` is the power the battery delivers and `battery_energy_kwh()` is positive for a net
  discharge. It agrees with the SoC drop: energy / (SoC drop * 60 Ah * nominal 360 V) is 1.04-1.11.
- AirCon Power [kW] is the electric power of the air-conditioning compressor (0 to 3.3 kW); at standstill
  it stays below the battery power, as it must.
- Heating Power CAN [kW] is the high-voltage heater power as reported on CAN. In this summer subset it
  is often not a measurement of drawn power: it holds one value for a whole trip (TripA06: 5.32 kW for
  all 53 min, while the whole trip drew 5.0 kWh from the battery) or, with the air-con, exceeds the
  total battery power at standstill (TripA03, A05, A06, A07, A13, A14, A29); short spikes saturate at
  5.52 kW. The dataset's authors note that the summer trips (category A) are incomplete "due to trouble
  with the measurement system". Where the files have Heating Power LIN [W] and it is non-zero (A23-A25,
  A28, A31), it tracks the CAN value (CAN about 0.1 kW higher on average) and the battery power.
  `aux_power_w()` therefore reports heating + air-con as logged (an upper estimate there),
  `aux_power_w(heating="lin")` or `"none"` chooses otherwise, and `standstill_power_w()` compares aux and
  battery power at rest so that a reader can tell.
- Elevation [m] is the GPS altitude (1 m resolution) interpolated linearly in time between the instants
  it changes, so it keeps rising or falling while the car stands still (TripA12: +8 m during a 30 s stop
  on a hill). `grade()` therefore places the knots of that interpolation at their distance, ignores the
  samples at rest and smooths over distance (see `smoothed_elevation_m`); over the 32 trips the
  result stays within -4.5 % .. +3.1 %, and its integral over distance matches the elevation change
  within 1 m.
"""

from __future__ import annotations

import csv
import math
import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vehicle.cycles import MAX_SPEED_MPS, resample
from vehicle.road import air_density_kg_m3
from vehicle.scenario import Scenario

FORMATS = ("auto", "bmw-i3", "signals", "table")  # "signals": the project's own signal table, as "table"

BMW_I3_CITATION = ('M. Steinstraeter, T. Buberger, D. Trifonov, "Battery and Heating Data in Real Driving Cycles", '
                   "IEEE DataPort, 2020, doi:10.21227/6jr9-5235")
BMW_I3_SOURCE = "BMW i3 (60 Ah) real driving log, Steinstraeter et al., IEEE DataPort 2020 (doi:10.21227/6jr9-5235)"
BMW_I3_NOMINAL_CAPACITY_AH = 60.0

# grade(): smoothing of the elevation over distance
GRADE_STEP_M = 5.0
GRADE_WINDOW_M = 75.0
GRADE_MIN_SPEED_MPS = 1.0
GRADE_MAX_ABS = 0.25
GRADE_KNOT_TOL_M = 0.05
# grade_relief(): the accelerometer's grade above this time scale, below the sensor noise's
GRADE_RELIEF_CROSSOVER_S = 60.0
GRADE_RELIEF_SMOOTH_S = 2.0
GRAVITY_MPS2 = 9.80665

_KMH = 1.0 / 3.6
# read_bmw_i3: speeds down to this far below 0 are sensor noise at rest (clipped to 0), below it an error
BMW_NEGATIVE_SPEED_TOL_MPS = 0.5 * _KMH

# BMW i3 columns: (header prefixes, signal name, {unit: scale}, default unit).
# A header matches when its normalised text starts with a prefix followed by a space, "[", "(" or the end;
# the longest matching prefix wins. Units are read from the brackets ("[km/h]"); without a unit the
# dataset's unit is assumed. Battery current is negated after scaling (see the module docstring).
_BMW_COLUMNS: list[tuple[tuple[str, ...], str, dict[str, float], str]] = [
    (("time", "zeit"), "time_s", {"s": 1.0, "ms": 1e-3}, "s"),
    (("velocity", "speed", "geschwindigkeit"), "speed_mps", {"km/h": _KMH, "kmh": _KMH, "m/s": 1.0}, "km/h"),
    (("elevation", "altitude", "höhe", "hoehe"), "elevation_m", {"m": 1.0}, "m"),
    (("throttle", "accelerator pedal", "gaspedal", "fahrpedal"), "throttle", {"%": 0.01, "": 0.01}, "%"),
    (("motor torque", "motormoment", "antriebsmoment"), "motor_torque_nm", {"nm": 1.0}, "nm"),
    (("longitudinal acceleration", "längsbeschleunigung", "laengsbeschleunigung"), "longitudinal_accel_mps2",
     {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0}, "m/s^2"),
    (("regenerative braking signal", "regenerative braking", "rekuperation"), "regen_signal", {"": 1.0}, ""),
    (("battery voltage", "batteriespannung"), "battery_voltage_v", {"v": 1.0}, "v"),
    (("battery current", "batteriestrom"), "battery_current_a", {"a": 1.0}, "a"),
    (("battery temperature", "batterietemperatur"), "battery_temperature_c", {"°c": 1.0, "c": 1.0}, "°c"),
    (("max. battery temperature", "max battery temperature"), "max_battery_temperature_c",
     {"°c": 1.0, "c": 1.0}, "°c"),
    (("soc", "ladezustand"), "soc_percent", {"%": 1.0}, "%"),
    (("displayed soc", "angezeigter ladezustand"), "displayed_soc_percent", {"%": 1.0}, "%"),
    (("min. soc", "min soc"), "min_soc_percent", {"%": 1.0}, "%"),
    (("max. soc", "max soc"), "max_soc_percent", {"%": 1.0, "%)": 1.0}, "%"),
    (("heating power can",), "heating_power_w", {"kw": 1000.0, "w": 1.0}, "kw"),
    (("heating power lin",), "heating_power_lin_w", {"kw": 1000.0, "w": 1.0}, "w"),
    (("requested heating power",), "requested_heating_power_w", {"kw": 1000.0, "w": 1.0}, "w"),
    (("aircon power", "air con power", "air conditioning power", "klimaleistung"), "aircon_power_w",
     {"kw": 1000.0, "w": 1.0}, "kw"),
    (("heater signal",), "heater_signal", {"": 1.0}, ""),
    (("heater voltage",), "heater_voltage_v", {"v": 1.0}, "v"),
    (("heater current",), "heater_current_a", {"a": 1.0}, "a"),
    (("ambient temperature", "außentemperatur", "aussentemperatur", "umgebungstemperatur"),
     "ambient_temperature_c", {"°c": 1.0, "c": 1.0}, "°c"),
    (("coolant temperature heatercore",), "coolant_temperature_heatercore_c", {"°c": 1.0, "c": 1.0}, "°c"),
    (("requested coolant temperature",), "requested_coolant_temperature_c", {"°c": 1.0, "c": 1.0}, "°c"),
    (("coolant temperature inlet",), "coolant_temperature_inlet_c", {"°c": 1.0, "c": 1.0}, "°c"),
    (("heat exchanger temperature",), "heat_exchanger_temperature_c", {"°c": 1.0, "c": 1.0}, "°c"),
    (("cabin temperature sensor", "cabin temperature", "innenraumtemperatur"), "cabin_temperature_c",
     {"°c": 1.0, "c": 1.0}, "°c"),
]
_BMW_REQUIRED = ("time_s", "speed_mps")


# --------------------------------------------------------------------------------------------- the log


def low_pass(x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """x low-passed at 1 / (2 pi tau_s): a zero-phase second-order Butterworth filter (scipy sosfiltfilt) on
    samples dt_s apart, with mirrored ends, so that a signal's first and last samples extend no slope into it."""
    from scipy.signal import butter, sosfiltfilt

    if not (math.isfinite(tau_s) and tau_s > 0):
        raise ValueError(f"low_pass: tau_s = {tau_s!r}, expected a finite value > 0")
    x = np.asarray(x, dtype=np.float64)
    if x.size < 8:
        return x.copy()
    sos = butter(2, 1.0 / (2.0 * math.pi * tau_s), fs=1.0 / dt_s, output="sos")
    return sosfiltfilt(sos, x, padtype="even", padlen=min(x.size - 1, int(4 * tau_s / dt_s)))


def _sample_period_s(t: np.ndarray, smooth_s: float, what: str) -> float:
    """A log's median sample period, refused (naming the caller `what`) unless below half of smooth_s."""
    if not (math.isfinite(smooth_s) and smooth_s > 0):
        raise ValueError(f"{what}: smooth_s = {smooth_s!r}, expected a finite value > 0")
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if dt <= 0.0 or 2.0 * dt >= smooth_s:
        raise ValueError(f"{what}: the log's sample period {dt!r} s must be below half of smooth_s = {smooth_s!r} s")
    return dt


@dataclass
class MeasuredLog:
    """A measured drive: signals over one time axis.

    Arguments:
        name: label (the file stem for BMW logs).
        time_s: (K,) strictly increasing sample times (not necessarily uniform, not necessarily from 0).
        signals: name -> (K,) float array; names carry their SI unit (speed_mps, battery_current_a,
            heating_power_w, throttle in 0..1, soc_percent, ...). battery_current_a > 0 is discharge.
        meta: source, file, format, citation and reader notes (e.g. dropped duplicate rows, units).
    """

    name: str
    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=np.float64)
        if t.ndim != 1 or t.shape[0] < 2:
            raise ValueError(f"MeasuredLog {self.name!r}: time_s must be 1-D with at least 2 samples, "
                             f"got shape {t.shape}")
        bad = ~np.isfinite(t)
        if np.any(bad):
            r = int(np.argmax(bad))
            raise ValueError(f"MeasuredLog {self.name!r}: time_s[{r}] = {float(t[r])!r} is not finite")
        dt = np.diff(t)
        if np.any(dt <= 0):
            r = int(np.argmax(dt <= 0)) + 1
            raise ValueError(f"MeasuredLog {self.name!r}: time_s must increase strictly; sample {r} has "
                             f"t = {float(t[r])!r} after {float(t[r - 1])!r}")
        self.time_s = t
        sig: dict[str, np.ndarray] = {}
        for k, v in self.signals.items():
            a = np.asarray(v, dtype=np.float64)
            if a.shape != t.shape:
                raise ValueError(f"MeasuredLog {self.name!r}: signal {k!r} has shape {a.shape}, "
                                 f"expected {t.shape}")
            sig[k] = a
        self.signals = sig

    # ------------------------------------------------------------------ access

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def names(self) -> list[str]:
        return list(self.signals)

    def __contains__(self, name: object) -> bool:
        return name in self.signals

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signal(name)

    def signal(self, name: str) -> np.ndarray:
        """One signal, shape (K,); KeyError naming the log and the signals it has."""
        if name not in self.signals:
            raise KeyError(f"log {self.name!r} has no signal {name!r}; it has {sorted(self.signals)}")
        return self.signals[name]

    def _integral(self, y: np.ndarray) -> float:
        return float(np.trapezoid(y, self.time_s))

    def preset_values(self, air: bool = True, ambient: bool = True) -> dict[str, float]:
        """Preset values the drive's measured conditions fix, each where the log has what it needs: the air
        density from the mean elevation and ambient temperature (air; vehicle.road.air_density_kg_m3) and the
        mean ambient temperature (ambient; sim.ambient_temperature_c, what discs and motor cool towards)."""
        out: dict[str, float] = {}
        if "ambient_temperature_c" not in self.signals:
            return out
        t = float(np.mean(self.signals["ambient_temperature_c"]))
        if air and "elevation_m" in self.signals:
            h = float(np.mean(self.signals["elevation_m"]))
            try:
                out["chassis.air_density_kg_m3"] = float(air_density_kg_m3(h, t))
            except ValueError as e:
                raise ValueError(f"log {self.name!r} ({self.meta.get('file', '')}): mean elevation {h:.0f} m, "
                                 f"ambient {t:.1f} degC: {e}") from None
        if ambient:
            from dataclasses import fields

            from vehicle.params import SimParams  # the range the plant takes, not a copy of it

            lo, hi = next(f.metadata["range"] for f in fields(SimParams) if f.name == "ambient_temperature_c")
            if not lo <= t <= hi:
                raise ValueError(f"log {self.name!r} ({self.meta.get('file', '')}): mean ambient_temperature_c "
                                 f"{t:.1f} degC: expected {lo:g} .. {hi:g} (sim.ambient_temperature_c)")
            out["sim.ambient_temperature_c"] = t
        return out

    def start_state(self, electric: bool) -> dict[str, float]:
        """Keyword arguments of Plant.reset that start a replay of this log where it started, each where the
        log has it: the mean ambient (initial_temperature_c: discs and motor) and, for a battery-electric car,
        the first SOC and the first pack temperature (initial_soc_percent, initial_battery_temperature_c)."""
        out: dict[str, float] = {}
        if electric and "soc_percent" in self.signals:
            out["initial_soc_percent"] = float(self.signals["soc_percent"][0])
        if "ambient_temperature_c" in self.signals:
            out["initial_temperature_c"] = float(np.mean(self.signals["ambient_temperature_c"]))
        if electric and "battery_temperature_c" in self.signals:
            out["initial_battery_temperature_c"] = float(self.signals["battery_temperature_c"][0])
        return out

    def drive_conditions(self) -> dict[str, float]:
        """What the drive was measured in, for its episodes in an environment (regen_env.scenarios.Drive):
        preset_values() (the air density, the mean ambient temperature) and the first SOC
        (battery.initial_soc_percent), each where the log has what it needs."""
        out = self.preset_values()
        if "soc_percent" in self.signals:
            out["battery.initial_soc_percent"] = float(self.signals["soc_percent"][0])
        return out

    # ------------------------------------------------------------------ energy

    def battery_power_w(self) -> np.ndarray:
        """Battery terminal power V * I (W), positive while the battery discharges."""
        return self.signal("battery_voltage_v") * self.signal("battery_current_a")

    def battery_energy_kwh(self) -> float:
        """Integral of V * I over time (trapezoid), kWh; positive for a net discharge."""
        return self._integral(self.battery_power_w()) / 3.6e6

    def aux_power_w(self, heating: str = "can") -> np.ndarray:
        """Auxiliary electric power (W): cabin heating + air-conditioning compressor, as logged.

        heating "auto": the heater's own electrical input, heater_voltage_v * heater_current_a, where the log
        has both; otherwise the CAN heating power only while requested_heating_power_w > 0 (the heater was
        asked to heat), otherwise the CAN heating power. This is a rule on what the signals mean, the same for
        every log, not a fit: in the summer trips the CAN value stays at kilowatts with no heating requested.

        heating: "can" (heating_power_w, the heater power from CAN: the default), "lin" (heating_power_lin_w,
        where the log has it) or "none" (air-con only). A log without a heating or air-con signal counts it
        as zero; one with neither gives its "aux_power_w" signal (the simulator's signal tables log one) or
        raises KeyError. See the module docstring: in the BMW summer trips the CAN heating power often
        overstates what the heater drew, so this is an upper estimate there.
        """
        if heating == "auto":
            sig = self.signals
            if "heater_voltage_v" in sig and "heater_current_a" in sig:
                h = np.maximum(sig["heater_voltage_v"] * sig["heater_current_a"], 0.0)
            elif "heating_power_w" in sig and "requested_heating_power_w" in sig:
                h = np.where(sig["requested_heating_power_w"] > 0.0, sig["heating_power_w"], 0.0)
            elif "heating_power_w" in sig:
                h = sig["heating_power_w"].copy()
            else:
                return self.aux_power_w("can")
            return h + sig.get("aircon_power_w", np.zeros_like(self.time_s))
        choices = {"can": "heating_power_w", "lin": "heating_power_lin_w", "none": None}
        if heating not in choices:
            raise ValueError(f"aux_power_w: heating = {heating!r}, expected one of {list(choices)}")
        h_name = choices[heating]
        if heating == "lin" and h_name not in self.signals:
            raise KeyError(f"log {self.name!r} has no signal 'heating_power_lin_w' (heating='lin'); "
                           f"it has {sorted(self.signals)}")
        have_h = h_name is not None and h_name in self.signals
        if heating == "can" and not have_h and "aircon_power_w" not in self.signals and "aux_power_w" in self.signals:
            return self.signals["aux_power_w"].copy()  # a signal table of the simulator: its aux load
        if not have_h and "aircon_power_w" not in self.signals and heating != "none":
            raise KeyError(f"log {self.name!r} has no auxiliary power signals ('heating_power_w', "
                           f"'aircon_power_w'); it has {sorted(self.signals)}")
        p = np.zeros_like(self.time_s)
        if have_h:
            p = p + self.signals[h_name]
        if "aircon_power_w" in self.signals:
            p = p + self.signals["aircon_power_w"]
        return p

    def aux_energy_kwh(self, heating: str = "can") -> float:
        """Integral of aux_power_w(heating) over time, kWh."""
        return self._integral(self.aux_power_w(heating)) / 3.6e6

    def standstill_power_w(self, max_speed_mps: float = 0.01, heating: str = "can") -> dict[str, float]:
        """Mean battery and aux power at rest (speed <= max_speed_mps, and |motor torque| < 1 Nm where
        logged), and the time at rest. At rest the battery feeds only the auxiliaries (plus the 12 V
        system), so aux_w well above battery_w means the aux signals overstate the drawn power."""
        rest = self.signal("speed_mps") <= max_speed_mps
        if "motor_torque_nm" in self.signals:
            rest &= np.abs(self.signals["motor_torque_nm"]) < 1.0
        dt = np.gradient(self.time_s)
        t_rest = float(np.sum(dt[rest]))
        if not np.any(rest):
            return {"duration_s": 0.0, "battery_w": math.nan, "aux_w": math.nan}
        w = dt[rest] / np.sum(dt[rest])
        return {"duration_s": t_rest, "battery_w": float(np.sum(self.battery_power_w()[rest] * w)),
                "aux_w": float(np.sum(self.aux_power_w(heating)[rest] * w))}

    # ------------------------------------------------------------------ distance and grade

    def distance_trace_m(self) -> np.ndarray:
        """(K,) distance travelled since the first sample (trapezoidal integral of speed_mps)."""
        v = self.signal("speed_mps")
        out = np.zeros_like(v)
        out[1:] = np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(self.time_s))
        return out

    def distance_m(self) -> float:
        """Distance travelled over the whole log (m)."""
        return float(self.distance_trace_m()[-1])

    def smoothed_elevation_m(self, window_m: float = GRADE_WINDOW_M, step_m: float = GRADE_STEP_M,
                             min_speed_mps: float = GRADE_MIN_SPEED_MPS,
                             knot_tol_m: float = GRADE_KNOT_TOL_M) -> tuple[np.ndarray, np.ndarray]:
        """Elevation as a function of distance, smoothed: (distance grid (M,), elevation (M,)).

        1. Only samples with speed > min_speed_mps are used: at rest the car travels no distance, and the
           BMW logger keeps interpolating the elevation in time across a stop.
        2. Their elevation over time is reduced to its knots (Ramer-Douglas-Peucker, vertical tolerance
           knot_tol_m): the BMW logs interpolate the 1 m GPS altitude linearly in time between changes,
           so the knots are the GPS fixes; a noisy signal keeps most of its samples as knots.
        3. The knots are placed at their distance (knots less than 1 m apart merged), interpolated linearly
           onto a uniform distance grid of step_m and averaged over a centred window of about window_m
           (edge values repeated at both ends).
        """
        for k, val in (("window_m", window_m), ("step_m", step_m), ("knot_tol_m", knot_tol_m)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"smoothed_elevation_m: {k} = {val!r}, expected a finite value > 0")
        elev = self.signal("elevation_m")
        s = self.distance_trace_m()
        moving = self.signal("speed_mps") > min_speed_mps
        tm, sm, em = self.time_s[moving], s[moving], elev[moving]
        if sm.shape[0] < 2 or sm[-1] - sm[0] < step_m:
            e0 = float(np.mean(em)) if em.size else float(elev[0])
            return np.array([s[0], max(s[-1], s[0] + step_m)]), np.array([e0, e0])
        k = _knots(tm, em, knot_tol_m)
        sk, ek = _merge_close(sm[k], em[k], 1.0)
        n = int(math.floor((sk[-1] - sk[0]) / step_m)) + 1
        sg = sk[0] + np.arange(max(n, 2), dtype=np.float64) * step_m
        eg = np.interp(sg, sk, ek)
        w = max(1, int(round(window_m / step_m)))
        w += 1 - w % 2  # odd, centred
        pad = w // 2
        padded = np.concatenate([np.full(pad, eg[0]), eg, np.full(pad, eg[-1])])
        es = np.convolve(padded, np.full(w, 1.0 / w), mode="valid")
        return sg, es

    def grade(self, source: str = "auto", window_m: float = GRADE_WINDOW_M, step_m: float = GRADE_STEP_M,
              min_speed_mps: float = GRADE_MIN_SPEED_MPS, max_abs_grade: float = GRADE_MAX_ABS,
              knot_tol_m: float = GRADE_KNOT_TOL_M) -> np.ndarray:
        """(K,) road grade, rise over run, per sample.

        source: "elevation": the slope d(elevation)/d(distance) of smoothed_elevation_m (see there), taken
        between neighbouring grid points and read at each sample's distance, clipped to +-max_abs_grade;
        at rest the grade of the spot where the car stands. "recorded": the log's own "grade" signal (the
        simulator's signal tables carry one). "auto": "recorded" when the log has a grade signal, else
        "elevation" when it has elevation_m, else a flat road (zeros).
        """
        if source not in ("auto", "elevation", "recorded"):
            raise ValueError(f"grade: source = {source!r}, expected 'auto', 'elevation' or 'recorded'")
        if source == "recorded" or (source == "auto" and "grade" in self.signals):
            return np.clip(self.signal("grade"), -max_abs_grade, max_abs_grade)
        if source == "auto" and "elevation_m" not in self.signals:
            return np.zeros_like(self.time_s)
        sg, es = self.smoothed_elevation_m(window_m=window_m, step_m=step_m, min_speed_mps=min_speed_mps,
                                           knot_tol_m=knot_tol_m)
        slope = np.diff(es) / np.diff(sg)
        mid = 0.5 * (sg[1:] + sg[:-1])
        g = np.interp(self.distance_trace_m(), mid, slope)
        return np.clip(g, -max_abs_grade, max_abs_grade)

    def accelerometer_grade(self, smooth_s: float = GRADE_RELIEF_SMOOTH_S) -> np.ndarray:
        """(K,) the grade the longitudinal accelerometer feels, (a_x - dv/dt) / g, low-passed at smooth_s.

        An accelerometer reads dv/dt + g sin(grade) (vehicle.signals): exact in its detail, but biased by the
        sensor's mounting and the body's pitch over a drive (rise over run for small angles)."""
        t = self.time_s
        raw = (self.signal("longitudinal_accel_mps2") - np.gradient(self.signal("speed_mps"), t)) / GRAVITY_MPS2
        return low_pass(raw, _sample_period_s(t, smooth_s, "accelerometer_grade"), smooth_s)

    def grade_relief(self, crossover_s: float = GRADE_RELIEF_CROSSOVER_S, smooth_s: float = GRADE_RELIEF_SMOOTH_S,
                     source: str = "auto") -> np.ndarray:
        """(K,) the road relief grade(source) misses, as the longitudinal accelerometer sees it.

        The GPS elevation holds the level (1 m steps, knots seconds apart) but not the short climbs; the
        accelerometer (accelerometer_grade) the detail but not the level. The relief is their complementary
        filter's fast part (Sahlholm and Johansson, Control Eng. Practice 18 (2010): road grade from GPS
        altitude fused with vehicle sensors): (a_x - dv/dt) / g - grade(), low-passed at smooth_s (sensor
        noise; low_pass) less its centred mean over crossover_s (the elevation's own time scale). grade() +
        relief is the fused grade. Zeros for a log of fewer than 8 samples.
        """
        if not (math.isfinite(crossover_s) and crossover_s > 0):
            raise ValueError(f"grade_relief: crossover_s = {crossover_s!r}, expected a finite value > 0")
        t = self.time_s
        if t.size < 8:
            return np.zeros_like(self.signal("longitudinal_accel_mps2"))
        dt = _sample_period_s(t, smooth_s, "grade_relief")
        fine = self.accelerometer_grade(smooth_s) - low_pass(self.grade(source), dt, smooth_s)
        # the slow part: the centred mean over crossover_s, over the samples there are at a drive's ends (a drive
        # shorter than that keeps no level of its own from the accelerometer)
        half = int(round(0.5 * crossover_s / dt))
        i = np.arange(fine.size)
        lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, fine.size)
        cum = np.concatenate([[0.0], np.cumsum(fine)])
        slow = (cum[hi] - cum[lo]) / (hi - lo)
        return np.clip(fine - slow, -GRADE_MAX_ABS, GRADE_MAX_ABS)

    # ------------------------------------------------------------------ scenario

    def to_scenario(self, dt_s: float = 0.1, name: str | None = None, heating: str = "can") -> Scenario:
        """A follow-mode Scenario on the uniform grid 0, dt_s, 2 dt_s, ... (time shifted to start at 0).

        target_speed_mps: the measured speed (negative values, if any, clipped to 0); grade: grade() per
        time (a flat road when the log has neither grade nor elevation_m); initial_speed_mps: the first
        speed. meta: log_name, source, file, format, citation, distance_m, and aux_power_w, the aux power
        trace (aux_power_w()) on the scenario grid (None when the log has no aux signals).
        """
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"to_scenario: dt_s = {dt_s!r}, expected a finite value > 0")
        if "speed_mps" not in self.signals:
            where = f" ({self.meta['file']})" if "file" in self.meta else ""
            raise ValueError(f"log {self.name!r}{where}: no signal 'speed_mps' for the scenario's target speed; "
                             f"it has {sorted(self.signals)}")
        v = np.clip(self.signal("speed_mps"), 0.0, MAX_SPEED_MPS)
        g = self.grade()
        try:
            aux = self.aux_power_w(heating)
        except KeyError:
            aux = None
        cols = np.stack([v, g] + ([aux] if aux is not None else []), axis=1)
        t, res = resample(self.time_s, cols, dt_s)
        speed = np.clip(res[:, 0], 0.0, MAX_SPEED_MPS)
        meta = {k: self.meta[k] for k in ("source", "file", "format", "citation") if k in self.meta}
        meta.update({"log_name": self.name, "distance_m": float(np.trapezoid(speed, t)),
                     "aux_power_w": res[:, 2].copy() if aux is not None else None})
        return Scenario(name=name or self.name, time_s=t, target_speed_mps=speed, grade=res[:, 1], mode="follow",
                        initial_speed_mps=float(speed[0]), meta=meta)

    def summary(self) -> dict[str, float | str]:
        """Headline figures: duration, distance, battery and aux energy, SoC, mean ambient temperature."""
        out: dict[str, float | str] = {"name": self.name, "duration_s": self.duration_s,
                                       "distance_km": self.distance_m() / 1000.0}
        for key, fn in (("battery_energy_kwh", self.battery_energy_kwh), ("aux_energy_kwh", self.aux_energy_kwh)):
            try:
                out[key] = fn()
            except KeyError:
                out[key] = math.nan
        soc = self.signals.get("soc_percent")
        out["soc_start_percent"] = float(soc[0]) if soc is not None else math.nan
        out["soc_end_percent"] = float(soc[-1]) if soc is not None else math.nan
        amb = self.signals.get("ambient_temperature_c")
        out["ambient_mean_c"] = self._integral(amb) / self.duration_s if amb is not None else math.nan
        return out


# --------------------------------------------------------------------------------------------- helpers


def _norm(text: str) -> str:
    return " ".join(text.replace("\ufeff", "").strip().strip('"').strip("'").lower().split())


def _unit_of(header: str) -> str:
    # tolerant of malformed brackets: "[km/h", "[km/h)", "[[km/h]]", "km/h]"
    m = re.search(r"[\[\(]+([^\[\]\(\)]*)[\]\)]*", header)
    if m:
        content = m.group(1)
    else:
        m = re.search(r"\s([^\s\[\]\(\)]+)[\]\)]+\s*$", header)
        if not m:
            return ""
        content = m.group(1)
    u = _norm(content).replace(" ", "")
    # a UTF-8 degree sign read as latin-1 ("Â°"), the ordinal "º", "deg" and "degc" all mean "°"
    u = u.replace("â°", "°").replace("º", "°").replace("degc", "°c").replace("deg", "°")
    return u


def _slug(header: str) -> str:
    s = _norm(header).replace("°", "").replace("%", " percent").replace("/", " per ")
    return re.sub(r"[^0-9a-z]+", "_", s).strip("_") or "column"


def _match_bmw(header: str) -> tuple[str, float] | None:
    """(signal name, scale to SI) for a BMW i3 column header, or None."""
    h = _norm(header)
    best: tuple[int, int] | None = None
    for j, (prefixes, _name, _units, _default) in enumerate(_BMW_COLUMNS):
        for p in prefixes:
            if h.startswith(p) and (len(h) == len(p) or h[len(p)] in " [("):
                if best is None or len(p) > best[0]:
                    best = (len(p), j)
    if best is None:
        return None
    _prefixes, name, units, default = _BMW_COLUMNS[best[1]]
    unit = _unit_of(header) or default
    if unit not in units:
        raise ValueError(f"unit [{unit}] of column {header.strip()!r} is not understood for {name}; "
                         f"expected one of {[u for u in units if u]}")
    return name, units[unit]


def _read_text_rows(p: Path, encoding: str, delimiter: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header and (line number, cells) of the non-blank data rows."""
    try:
        with p.open(encoding=encoding, newline="") as fh:
            reader = csv.reader(fh, delimiter=delimiter)
            header: list[str] | None = None
            rows: list[tuple[int, list[str]]] = []
            for cells in reader:
                if not any(c.strip() for c in cells):
                    continue
                if header is None:
                    header = cells
                else:
                    rows.append((reader.line_num, cells))
    except UnicodeDecodeError as e:
        raise ValueError(f"{p}: not a {encoding} text file ({e})") from None
    except csv.Error as e:
        raise ValueError(f"{p}: malformed CSV ({e})") from None
    if header is None:
        raise ValueError(f"{p}: empty file, expected a header row and at least 2 data rows")
    return header, rows


def _drop_truncated_tail(rows: list[tuple[int, list[str]]], width: int,
                         notes: list[str]) -> list[tuple[int, list[str]]]:
    """The rows without a last row cut short (fewer than `width` fields: a logger stopped mid-write), noted."""
    if len(rows) > 1 and len(rows[-1][1]) < width:
        notes.append(f"the last row (line {rows[-1][0]}) is truncated ({len(rows[-1][1])} of {width} fields): dropped")
        return rows[:-1]
    return rows


def _check_row_widths(p: Path, header: list[str], rows: list[tuple[int, list[str]]], cols: list[int]) -> None:
    """ValueError naming file, row and line for a row missing a chosen column or carrying extra filled fields."""
    n_named = max(cols) + 1 if cols else 0
    width = len(header)
    for r, (line, cells) in enumerate(rows, start=1):
        if len(cells) < n_named:
            miss = next(i for i in cols if i >= len(cells))
            raise ValueError(f"{p}: row {r} (line {line}): has {len(cells)} fields, expected {width}; column "
                             f"{header[miss].strip()!r} (field {miss + 1}) is missing (truncated row?)")
        if len(cells) > width and any(c.strip() for c in cells[width:]):
            raise ValueError(f"{p}: row {r} (line {line}): has {len(cells)} fields, the header has {width}")


def _parse_block(p: Path, header: list[str], rows: list[tuple[int, list[str]]], cols: list[int],
                 decimal_comma: bool) -> np.ndarray:
    """Numeric (R, len(cols)) array of the chosen columns; ValueError naming file, row, line and column."""
    _check_row_widths(p, header, rows, cols)
    if not rows:
        return np.zeros((0, len(cols)))
    try:
        arr = np.array([[cells[i] for i in cols] for _, cells in rows], dtype=np.str_)
        if decimal_comma:
            arr = np.char.replace(arr, ",", ".")
        out = arr.astype(np.float64)
        if np.all(np.isfinite(out)):
            return out
    except ValueError:
        pass
    # slow path: find the first bad cell
    for r, (line, cells) in enumerate(rows, start=1):
        for i in cols:
            s = cells[i].strip()
            try:
                val = float(s.replace(",", ".") if decimal_comma else s)
            except ValueError:
                what = "is empty" if not s else "is not a number"
                raise ValueError(f"{p}: row {r} (line {line}), column {header[i].strip()!r}: {cells[i]!r} "
                                 f"{what}") from None
            if not math.isfinite(val):
                raise ValueError(f"{p}: row {r} (line {line}), column {header[i].strip()!r}: {cells[i]!r} is "
                                 "not a finite number")
    raise AssertionError("unreachable")  # pragma: no cover


def _knots(x: np.ndarray, y: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the knots of y(x) (Ramer-Douglas-Peucker with vertical deviation tol): the polyline
    through them stays within tol of every sample."""
    n = x.shape[0]
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    segs = [(0, n - 1)]
    while segs:
        nxt = []
        for a, b in segs:
            if b - a < 2:
                continue
            xs = x[a + 1:b]
            dev = np.abs(y[a + 1:b] - (y[a] + (y[b] - y[a]) * (xs - x[a]) / (x[b] - x[a])))
            j = int(np.argmax(dev))
            if dev[j] > tol:
                m = a + 1 + j
                keep[m] = True
                nxt += [(a, m), (m, b)]
        segs = nxt
    return np.flatnonzero(keep)


def _merge_close(s: np.ndarray, e: np.ndarray, min_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge runs of points (s non-decreasing) closer than min_gap into their mean: strictly increasing s."""
    group = np.concatenate([[0], np.cumsum(np.diff(s) >= min_gap)])
    cnt = np.bincount(group)
    return np.bincount(group, s) / cnt, np.bincount(group, e) / cnt


def _check_time(p: Path, t: np.ndarray, lines: Sequence[int], t_name: str) -> np.ndarray:
    """Indices of the rows to keep: drop rows whose time repeats the previous kept row's, refuse reversals."""
    keep = np.ones(t.shape[0], dtype=bool)
    dt = np.diff(t)
    if np.all(dt > 0):
        return keep
    last = 0
    for r in range(1, t.shape[0]):
        if t[r] > t[last]:
            last = r
        elif t[r] == t[last]:
            keep[r] = False
        else:
            raise ValueError(f"{p}: row {r + 1} (line {lines[r]}), column {t_name!r}: time runs backwards, "
                             f"{float(t[r])!r} s after {float(t[last])!r} s at row {last + 1} (line {lines[last]})")
    return keep


class LogReadWarning(UserWarning):
    """A log was read with repairs (ignored columns, filled cells, gaps); one warning per file."""


GAP_FACTOR = 10.0  # a time step this many times the median step is reported as a gap


def _unit_malformed(header: str) -> bool:
    h = header.strip()
    opens, closes = h.count("[") + h.count("("), h.count("]") + h.count(")")
    return opens != closes or opens > 1 or bool(re.search(r"\[[^\]]*\)|\([^\)]*\]", h))


def _to_float(cell: str, decimal_comma: bool) -> float | None:
    """A cell's number, NaN for an empty cell, None for text that is not a number."""
    s = cell.strip()
    if not s:
        return math.nan
    try:
        return float(s.replace(",", ".") if decimal_comma else s)
    except ValueError:
        return None


def _parse_block_lenient(p: Path, header: list[str], rows: list[tuple[int, list[str]]], cols: list[int],
                         known: list[bool], decimal_comma: bool, notes: list[str]) -> tuple[np.ndarray, list[bool]]:
    """(R, len(cols)) values with NaN for empty cells, and which columns to keep. An unknown column with text
    in it is dropped (noted); text or a literal non-finite number in a known column raises ValueError naming
    the file, row, line and column."""
    try:
        return _parse_block(p, header, rows, cols, decimal_comma), [True] * len(cols)
    except ValueError:
        pass
    _check_row_widths(p, header, rows, cols)
    out = np.full((len(rows), len(cols)), np.nan)
    keep = [True] * len(cols)
    for j, (i, kn) in enumerate(zip(cols, known, strict=True)):
        for r, (line, cells) in enumerate(rows):
            v = _to_float(cells[i], decimal_comma)
            if v is None or (cells[i].strip() and not math.isfinite(v)):
                if not kn:
                    notes.append(f"column {header[i].strip()!r} is not numeric (row {r + 1}: {cells[i]!r}): ignored")
                    keep[j] = False
                    break
                what = "is not a number" if v is None else "is not a finite number"
                raise ValueError(f"{p}: row {r + 1} (line {line}), column {header[i].strip()!r}: {cells[i]!r} {what}")
            out[r, j] = v
    return out, keep


def _fill_gaps(arr: np.ndarray, names: list[str], j_t: int, notes: list[str]) -> None:
    """Fill empty cells in place by linear interpolation over time (edges: nearest value); note what was filled
    and any gap in time."""
    t = arr[:, j_t]
    for j, n in enumerate(names):
        bad = ~np.isfinite(arr[:, j])
        if j == j_t or not bad.any():
            continue
        if bad.all():
            arr[:, j] = 0.0
            notes.append(f"signal {n!r} is empty in every row: set to 0")
            continue
        arr[bad, j] = np.interp(t[bad], t[~bad], arr[~bad, j])
        notes.append(f"{int(bad.sum())} empty cell(s) of {n!r} filled by interpolation")
    dt = np.diff(t)
    if dt.size > 2:
        med = float(np.median(dt))
        gaps = np.flatnonzero(dt > GAP_FACTOR * med)
        if gaps.size:
            notes.append(f"{gaps.size} gap(s) in time (longest {float(dt[gaps].max()):.3g} s after t = "
                         f"{float(t[gaps[np.argmax(dt[gaps])]]):.6g} s), bridged by interpolation")


# --------------------------------------------------------------------------------------------- BMW i3


def _check_bmw_speed(p: Path, v_mps: np.ndarray, t_s: np.ndarray, row_no: np.ndarray, lines: np.ndarray,
                     v_header: str) -> None:
    """ValueError naming the file, row, line, time and value of the first speed (m/s; empty cells, NaN, are
    not checked) below -BMW_NEGATIVE_SPEED_TOL_MPS or above MAX_SPEED_MPS, as the cycle reader refuses."""
    bad = np.isfinite(v_mps) & ((v_mps < -BMW_NEGATIVE_SPEED_TOL_MPS) | (v_mps > MAX_SPEED_MPS))
    if not np.any(bad):
        return
    k = int(np.argmax(bad))
    v = float(v_mps[k])
    scale = _match_bmw(v_header)[1]
    unit = _unit_of(v_header) or "km/h"
    if v < 0:
        what = (f"is negative; expected a speed >= 0 (down to {-BMW_NEGATIVE_SPEED_TOL_MPS / _KMH:g} km/h is "
                "read as sensor noise and set to 0)")
    else:
        what = f"is above {MAX_SPEED_MPS} m/s; expected a speed in [0, {MAX_SPEED_MPS}] m/s"
    raise ValueError(f"{p}: row {int(row_no[k])} (line {int(lines[k])}), column {v_header.strip()!r}: speed "
                     f"{v / scale:g} {unit} ({v:.4g} m/s) at t = {float(t_s[k]):g} s {what}")


def read_bmw_i3(path: str | os.PathLike) -> MeasuredLog:
    """Read one BMW i3 drive (TripA01.csv, ...) of the Steinstraeter et al. data set into a MeasuredLog.

    ';'-separated, latin-1, decimal point (a decimal comma is accepted too). Headers are matched by prefix,
    case-insensitively (English names as in the data set, a few German ones), units from the brackets;
    unknown columns are kept under a slug of their header, unnamed (empty-header) columns are ignored.
    Values are converted to SI (km/h -> m/s, kW -> W, % throttle -> 0..1) and the battery current is
    negated to positive = discharge. Rows that repeat the previous row's time are dropped (counted in
    meta["dropped_duplicate_rows"]), and a last row cut short is dropped with a note; time running backwards,
    truncated rows within the file, non-numeric or non-finite cells and speeds below -0.5 km/h or above
    MAX_SPEED_MPS (as the cycle reader) raise ValueError naming the file, the data row (1-based), the line and
    the column; smaller negative speeds (sensor noise) are set to 0.
    """
    p = Path(path)
    header, rows = _read_text_rows(p, "latin-1", ";")
    notes: list[str] = []  # what was ignored or filled: one warning per file
    header_notes: list[str] = []  # how headers were read (the i3 data set itself has "max. SoC [%)")
    cols: list[int] = []
    names: list[str] = []
    scales: list[float] = []
    known: list[bool] = []
    source_cols: dict[str, str] = {}
    for i, h in enumerate(header):
        if not h.strip():
            continue
        try:
            m = _match_bmw(h)
        except ValueError as e:
            raise ValueError(f"{p}: column {i + 1}: {e}") from None
        name, scale = m if m is not None else (_slug(h), 1.0)
        if name in source_cols:
            notes.append(f"column {i + 1} {h.strip()!r} repeats signal {name!r} of column "
                         f"{source_cols[name]!r}: ignored")
            continue
        if m is not None and _unit_malformed(h):
            header_notes.append(f"column {h.strip()!r}: malformed unit brackets, read as [{_unit_of(h) or 'default'}]")
        source_cols[name] = h.strip()
        cols.append(i)
        names.append(name)
        scales.append(scale)
        known.append(m is not None)
    missing = [n for n in _BMW_REQUIRED if n not in source_cols]
    if missing:
        raise ValueError(f"{p}: no column for {missing} (time 'Time [s]', speed 'Velocity [km/h]'); found "
                         f"columns {[h.strip() for h in header]}; is this a BMW i3 log (';'-separated)?")
    if len(rows) < 2:
        raise ValueError(f"{p}: {len(rows)} data row(s), expected at least 2")
    rows = _drop_truncated_tail(rows, max(cols) + 1, notes)
    decimal_comma = not any("." in c for _, cells in rows[:50] for c in cells) and any(
        "," in c for _, cells in rows[:50] for c in cells)
    arr, keep_cols = _parse_block_lenient(p, header, rows, cols, known, decimal_comma, notes)
    cols = [c for c, k in zip(cols, keep_cols, strict=True) if k]
    names = [n for n, k in zip(names, keep_cols, strict=True) if k]
    arr = arr[:, keep_cols] * np.asarray([s_ for s_, k in zip(scales, keep_cols, strict=True) if k])
    j_t = names.index("time_s")
    lines_all = np.array([ln for ln, _ in rows])
    row_no = np.arange(1, len(rows) + 1)  # data row (1-based) of each kept row, for messages
    has_t = np.isfinite(arr[:, j_t])
    if not np.all(has_t):
        notes.append(f"{int((~has_t).sum())} row(s) without a time: dropped")
        arr, lines_all, row_no = arr[has_t], lines_all[has_t], row_no[has_t]
    keep = _check_time(p, arr[:, j_t], lines_all, header[cols[j_t]].strip())
    dropped = [int(r) for r in row_no[~keep]]
    arr, lines_all, row_no = arr[keep], lines_all[keep], row_no[keep]
    if arr.shape[0] < 2:
        raise ValueError(f"{p}: fewer than 2 rows with distinct times")
    j_v = names.index("speed_mps")
    _check_bmw_speed(p, arr[:, j_v], arr[:, j_t], row_no, lines_all, header[cols[j_v]])
    _fill_gaps(arr, names, j_t, notes)
    neg = arr[:, j_v] < 0.0
    if np.any(neg):  # within the tolerance (checked above): sensor noise at rest
        notes.append(f"{int(neg.sum())} sample(s) of 'speed_mps' slightly negative (down to "
                     f"{float(arr[neg, j_v].min()) / _KMH:.3g} km/h, sensor noise): set to 0")
        arr[neg, j_v] = 0.0
    signals = {n: arr[:, j].copy() for j, n in enumerate(names) if n != "time_s"}
    if "battery_current_a" in signals:
        signals["battery_current_a"] = -signals["battery_current_a"]  # the log has negative = discharge
    meta = {"source": BMW_I3_SOURCE, "file": str(p), "format": "bmw-i3", "citation": BMW_I3_CITATION,
            "doi": "10.21227/6jr9-5235", "vehicle": "BMW i3 (60 Ah)",
            "nominal_capacity_ah": BMW_I3_NOMINAL_CAPACITY_AH, "columns": source_cols,
            "battery_current_sign": "positive = discharge (negated from the log)",
            "dropped_duplicate_rows": len(dropped), "dropped_rows": dropped[:100], "reader_notes": notes,
            "header_notes": header_notes}
    if notes:
        warnings.warn(f"{p}: " + "; ".join(notes), LogReadWarning, stacklevel=2)
    return MeasuredLog(name=p.stem, time_s=arr[:, j_t].copy(), signals=signals, meta=meta)


# --------------------------------------------------------------------------------------------- signal table


def _split_envs(p: Path, cols: dict[str, np.ndarray], units: dict[str, str],
                lines: np.ndarray | None) -> MeasuredLog | list[MeasuredLog]:
    if "time_s" not in cols:
        raise ValueError(f"{p}: no 'time_s' column; found {list(cols)}; is this a signal table written by "
                         "SimResult.write_csv / write_parquet?")
    n = cols["time_s"].shape[0]
    env = cols.get("env")
    if env is None:
        env = np.zeros(n)
    envs = list(dict.fromkeys(env.tolist()))
    logs = []
    for e in envs:
        idx = np.flatnonzero(env == e)
        t = cols["time_s"][idx]

        def where(k: int, idx: np.ndarray = idx) -> str:
            return f"row {idx[k] + 1}" + (f" (line {int(lines[idx[k]])})" if lines is not None else "")

        dt = np.diff(t)
        if np.any(dt <= 0):
            k = int(np.argmax(dt <= 0)) + 1
            raise ValueError(f"{p}: {where(k)}, column 'time_s' (env {e:g}): time {float(t[k])!r} s does not increase "
                             f"after {float(t[k - 1])!r} s at {where(k - 1)}")
        if t.shape[0] < 2:
            raise ValueError(f"{p}: env {e:g} has {t.shape[0]} row(s), expected at least 2")
        signals = {k: v[idx].copy() for k, v in cols.items() if k not in ("env", "time_s")}
        e_int = int(e) if float(e).is_integer() else e
        name = p.stem if len(envs) == 1 else f"{p.stem}_env{e_int}"
        meta = {"source": "vehicle.sim signal table", "file": str(p), "format": "table", "env": e_int,
                "units": {k: units.get(k, "") for k in signals}}
        logs.append(MeasuredLog(name=name, time_s=t.copy(), signals=signals, meta=meta))
    return logs[0] if len(logs) == 1 else logs


def read_signal_table(path: str | os.PathLike) -> MeasuredLog | list[MeasuredLog]:
    """Read the project's own signal table (SimResult.write_csv -> .csv, write_parquet -> .parquet).

    Every column except env and time_s is kept as a signal under its own name. The env column splits the
    table into one log per env (in order of appearance, named "<stem>_env<i>"); a table with a single env
    (or no env column) gives one MeasuredLog, several give a list. Units come from vehicle.signals (CSV) or
    the parquet field metadata and land in meta["units"]. Empty cells of a signal (the hardware runner's table
    before a frame carried it, a gap) are filled by interpolation over time per env, and a last row cut short
    is dropped, with one LogReadWarning; text, a literal non-finite number, an empty time or env, and time not
    increasing per env raise ValueError naming the file, row and column.
    """
    p = Path(path)
    from vehicle.signals import LOG_SIGNALS

    if p.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        try:
            table = pq.read_table(p)
        except Exception as e:  # pyarrow raises several types for broken files
            raise ValueError(f"{p}: not a readable parquet file ({e})") from None
        cols: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        for f in table.schema:
            try:
                a = table.column(f.name).to_numpy().astype(np.float64)
            except Exception as e:  # arrow conversion errors vary
                raise ValueError(f"{p}: column {f.name!r} ({f.type}) is not numeric ({e})") from None
            if np.any(~np.isfinite(a)):
                r = int(np.argmax(~np.isfinite(a)))
                raise ValueError(f"{p}: row {r + 1}, column {f.name!r}: {float(a[r])!r} is not a finite number")
            cols[f.name] = a
            md = f.metadata or {}
            units[f.name] = md.get(b"unit", b"").decode()
        return _split_envs(p, cols, units, None)

    header, rows = _read_text_rows(p, "utf-8-sig", ",")
    header = [h.strip() for h in header]
    if "time_s" not in header:
        raise ValueError(f"{p}: no 'time_s' column; found {header[:10]}{' ...' if len(header) > 10 else ''}; "
                         "is this a signal table written by SimResult.write_csv?")
    dup = [h for h in header if header.count(h) > 1]
    if dup:
        raise ValueError(f"{p}: column {dup[0]!r} appears more than once")
    notes: list[str] = []
    rows = _drop_truncated_tail(rows, len(header), notes)
    if len(rows) < 2:
        raise ValueError(f"{p}: {len(rows)} data row(s), expected at least 2")
    arr, _ = _parse_block_lenient(p, header, rows, list(range(len(header))), [True] * len(header), False, notes)
    for key in ("time_s", "env"):  # these must be in every row
        if key in header and not np.all(np.isfinite(arr[:, header.index(key)])):
            r = int(np.argmax(~np.isfinite(arr[:, header.index(key)])))
            raise ValueError(f"{p}: row {r + 1} (line {rows[r][0]}), column {key!r}: {rows[r][1][header.index(key)]!r} "
                             "is empty")
    if not np.all(np.isfinite(arr)):  # empty cells (a signal not yet received, a gap): filled per env
        env = arr[:, header.index("env")] if "env" in header else np.zeros(len(arr))
        envs = list(dict.fromkeys(env.tolist()))
        for e in envs:
            idx = np.flatnonzero(env == e)
            part, got = arr[idx], []
            _fill_gaps(part, header, header.index("time_s"), got)
            arr[idx] = part
            notes += [f"env {e:g}: {n}" if len(envs) > 1 else n for n in got]
    cols = {h: arr[:, j] for j, h in enumerate(header)}
    units = {s.name: s.unit for s in LOG_SIGNALS}
    logs = _split_envs(p, cols, units, np.array([ln for ln, _ in rows]))
    if notes:  # (once the file has passed every check)
        warnings.warn(f"{p}: " + "; ".join(notes), LogReadWarning, stacklevel=2)
    return logs


# --------------------------------------------------------------------------------------------- dispatch


def detect_format(path: str | os.PathLike) -> str:
    """The format of a log file, "bmw-i3" or "table", from its suffix (.parquet) or header; ValueError otherwise."""
    p = Path(path)
    if p.suffix.lower() == ".parquet":
        return "table"
    try:
        with p.open("rb") as fh:
            first = fh.readline(1 << 16)
            while first and not first.strip():
                first = fh.readline(1 << 16)
    except OSError as e:
        raise ValueError(f"{p}: cannot read ({e})") from None
    line = first.decode("latin-1").lstrip("\ufeff").replace("ï»¿", "").strip()
    by_comma = [_norm(c) for c in line.split(",")]
    if "time_s" in by_comma:
        return "table"
    by_semi = line.split(";")
    if len(by_semi) > 1:
        mapped = set()
        for h in by_semi:
            try:
                m = _match_bmw(h)
            except ValueError:
                m = None
            if m is not None:
                mapped.add(m[0])
        if {"time_s", "speed_mps"} <= mapped:
            return "bmw-i3"
    raise ValueError(f"{p}: cannot tell the log format from the header {line[:120]!r}; expected a BMW i3 log "
                     "(';'-separated, 'Time [s];Velocity [km/h];...') or a signal table ('env,time_s,...' or "
                     ".parquet); pass format='bmw-i3' or format='table'")


def read_log(path: str | os.PathLike, format: str = "auto") -> MeasuredLog | list[MeasuredLog]:
    """Read one log file. format: "bmw-i3" (read_bmw_i3), "table" or "signals" (read_signal_table) or "auto"
    (from the suffix and header, see detect_format). A table with several envs gives a list."""
    if format not in FORMATS:
        raise ValueError(f"read_log: format = {format!r}, expected one of {list(FORMATS)}")
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such file")
    fmt = detect_format(p) if format == "auto" else format
    return read_bmw_i3(p) if fmt == "bmw-i3" else read_signal_table(p)


def read_logs(path_or_folder: str | os.PathLike, format: str = "auto") -> list[MeasuredLog]:
    """Logs of a file, or of every *.csv and *.parquet file of a folder (not recursive), sorted by file name;
    tables with several envs contribute one log per env."""
    p = Path(path_or_folder)
    if p.is_dir():
        files = sorted((f for f in p.iterdir() if f.is_file() and f.suffix.lower() in (".csv", ".parquet")),
                       key=lambda f: f.name)
        if not files:
            raise ValueError(f"{p}: no *.csv or *.parquet files in this folder")
    elif p.is_file():
        files = [p]
    else:
        raise ValueError(f"{p}: no such file or folder")
    out: list[MeasuredLog] = []
    for f in files:
        got = read_log(f, format)
        out.extend(got if isinstance(got, list) else [got])
    return out


def read_logs_report(path_or_folder: str | os.PathLike, format: str = "auto",
                     strict: bool = False) -> tuple[list[MeasuredLog], list[tuple[str, str]]]:
    """Like read_logs, but a folder's unreadable file is skipped, not fatal: returns (logs, [(file, reason)]).

    strict=True raises on the first unreadable file instead. A single file that cannot be read raises. A file whose
    measured conditions no replay can take (MeasuredLog.preset_values: an ambient or air density out of range)
    counts as unreadable.
    Each file warns at most once (LogReadWarning) about what its reader ignored or filled.
    """
    p = Path(path_or_folder)
    if not p.is_dir():
        return read_logs(p, format), []
    files = sorted((f for f in p.iterdir() if f.is_file() and f.suffix.lower() in (".csv", ".parquet")),
                   key=lambda f: f.name)
    if not files:
        raise ValueError(f"{p}: no *.csv or *.parquet files in this folder")
    out: list[MeasuredLog] = []
    skipped: list[tuple[str, str]] = []
    for f in files:
        try:
            got = read_log(f, format)
            got = got if isinstance(got, list) else [got]
            for lg in got:  # conditions a replay cannot take (an ambient out of range): this file, not the folder
                lg.preset_values()
        except ValueError as e:
            if strict:
                raise
            skipped.append((str(f), str(e)))
            continue
        out.extend(got)
    return out, skipped
