"""Episode metrics from signal traces: energy, pedal feel and safety of additive regen braking.

The metrics read only recorded signals (a `Trace`), so they score RL episodes, scripted controllers, replayed
logs and test-rig measurements alike. Sources: thesis 2.1 (pedal feel, step-in), 2.2 (rear slip, brake
bias), 2.3 (friction/regen transitions), 4.10 (range, consumption), 7 (step-in torque, coming to a stop).

Public API:

* `Trace`: one episode of one car on a uniform time grid (validated on construction);
* `MetricSettings`: thresholds and windows (validated on construction);
* `suite_metrics(traces, settings)`: pools all episodes; `episode_metrics(trace, settings)` is
  `suite_metrics([trace], settings)`;
* `METRIC_UNITS`, `METRIC_BETTER`, `CONTEXT_METRICS` for tables and plots; `json_safe` for strict JSON.

Non-finite values. `consumption_kwh_per_100km` and `step_in_gain_mps2_per_m` are nan where undefined
(no distance; no usable brake application) and `range_km` is inf when the car consumed no energy.
Python's `json.dumps` writes these as the non-standard tokens NaN / Infinity (which `json.loads` reads back);
for strict JSON (browsers, jq, pyarrow) pass the dict through `json_safe`, which maps them to None.
Everything else is always a finite number.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .reward import LIFT_OFF_THROTTLE_MAX, TRACE_TIME_TOLERANCE_S, front_load_share, jerk_lag, rear_adhesion_excess

J_PER_KWH = 3.6e6

# signal arrays of a Trace, in field order; all 1-D float64 of one length T >= 2
TRACE_ARRAYS = (
    "speed_mps", "accel_mps2", "pedal_travel_m", "throttle", "reference_decel_mps2", "slip_rl", "slip_rr",
    "brake_force_front_n", "brake_force_rear_n", "regen_wheel_torque_nm",
    "distance_m", "battery_charged_j", "braking_energy_j", "energy_consumed_j", "soc_percent",
    "trace_low_mps", "trace_high_mps", "braking_demand_w",
)
# scalar vehicle/battery data of a Trace
TRACE_META = (
    "front_static_load_fraction", "cg_height_m", "wheelbase_m", "gravity_mps2",
    "soc_max_percent", "soc_min_percent", "battery_max_voltage_v", "battery_capacity_ah",
)


# ------------------------------------------------------------------------------------------------ trace
@dataclass(kw_only=True, eq=False)
class Trace:
    """One episode of one car, sampled every `dt_s` seconds (SI units).

    Arrays (1-D, one length T >= 2, finite; converted to float64):
        speed_mps: true speed. accel_mps2: true dv/dt (braking < 0). pedal_travel_m: brake pedal travel.
        throttle: accelerator pedal (0..1). reference_decel_mps2: deceleration the car itself gives at this
        pedal with the throttle released (regen_env.reward.reference_decel: pedal map, its own propulsion
        braking, road load). slip_rl, slip_rr: rear wheel slip (omega r - v) / max(v, floor), braking < 0.
        brake_force_front_n, brake_force_rear_n: axle braking force (>= 0), friction and regen together.
        regen_wheel_torque_nm: regen braking torque (>= 0) at the wheels, all motors.
        Cumulative since episode start (0 at start): distance_m, battery_charged_j (energy into the battery),
        braking_energy_j (energy taken by all brakes and regen at the wheels), energy_consumed_j (the energy
        account, regen_env.reward.consumed_energy_j: net terminal energy drawn plus unserved draws and
        booked propulsion, > 0 consumed); soc_percent: battery SOC in %.
        trace_low_mps, trace_high_mps: the drive trace's tolerance band at each sample (regen_env.reward
        .trace_band; +-1e3 where the drive has no trace to follow). braking_demand_w: braking power (>= 0)
        the drive trace demands at the wheels at each sample (agents.evaluate.trace_braking_demand_w),
        the same for every strategy on a drive.

    Scalars: front_static_load_fraction (static front axle load / weight), cg_height_m, wheelbase_m,
    gravity_mps2, soc_max_percent, soc_min_percent (usable SOC window), battery_max_voltage_v and
    battery_capacity_ah (V_b,max and Q_b,max,i of thesis 4.10).

    Raises ValueError naming the field, its value or shape and what was expected.
    """

    dt_s: float
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    pedal_travel_m: np.ndarray
    throttle: np.ndarray
    reference_decel_mps2: np.ndarray
    slip_rl: np.ndarray
    slip_rr: np.ndarray
    brake_force_front_n: np.ndarray
    brake_force_rear_n: np.ndarray
    regen_wheel_torque_nm: np.ndarray
    distance_m: np.ndarray
    battery_charged_j: np.ndarray
    braking_energy_j: np.ndarray
    energy_consumed_j: np.ndarray
    soc_percent: np.ndarray
    trace_low_mps: np.ndarray
    trace_high_mps: np.ndarray
    braking_demand_w: np.ndarray
    front_static_load_fraction: float
    cg_height_m: float
    wheelbase_m: float
    gravity_mps2: float = 9.81
    soc_max_percent: float
    soc_min_percent: float
    battery_max_voltage_v: float
    battery_capacity_ah: float

    def __post_init__(self) -> None:
        self.dt_s = _scalar("Trace.dt_s", self.dt_s, lo=0.0, lo_open=True, expected="a finite number > 0")
        n = None
        for name in TRACE_ARRAYS:
            raw = getattr(self, name)
            try:
                a = np.ascontiguousarray(raw, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise ValueError(f"Trace.{name}: cannot be read as a float array ({e}); expected a 1-D array") from e
            if a.ndim != 1 or a.size < 2:
                raise ValueError(f"Trace.{name} has shape {a.shape}, expected a 1-D array of length T >= 2")
            if n is None:
                n = a.size
            elif a.size != n:
                raise ValueError(f"Trace.{name} has length {a.size}, expected {n} (the length of speed_mps)")
            bad = ~np.isfinite(a)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"Trace.{name} has {int(bad.sum())} non-finite value(s) (first {a[i]} at index "
                                 f"{i}), expected finite values")
            setattr(self, name, a)
        self.front_static_load_fraction = _scalar("Trace.front_static_load_fraction",
                                                  self.front_static_load_fraction, lo=0.0, hi=1.0,
                                                  expected="a number in [0, 1]")
        self.cg_height_m = _scalar("Trace.cg_height_m", self.cg_height_m, lo=0.0, expected="a number >= 0")
        for name in ("wheelbase_m", "gravity_mps2", "battery_max_voltage_v", "battery_capacity_ah"):
            setattr(self, name, _scalar(f"Trace.{name}", getattr(self, name), lo=0.0, lo_open=True,
                                        expected="a finite number > 0"))
        self.soc_min_percent = _scalar("Trace.soc_min_percent", self.soc_min_percent, lo=0.0, hi=100.0,
                                       expected="a number in [0, 100]")
        self.soc_max_percent = _scalar("Trace.soc_max_percent", self.soc_max_percent, lo=0.0, hi=100.0,
                                       expected="a number in [0, 100]")
        if self.soc_max_percent <= self.soc_min_percent:
            raise ValueError(f"Trace.soc_max_percent = {self.soc_max_percent}, expected > soc_min_percent "
                             f"= {self.soc_min_percent}")

    @classmethod
    def from_arrays(cls, dt_s: float, arrays: Mapping[str, object], meta: Mapping[str, float]) -> Trace:
        """Build from a dict of the TRACE_ARRAYS signals and a dict of the TRACE_META scalars (gravity optional).

        Unknown or missing names raise ValueError listing them.
        """
        unknown = sorted(set(arrays) - set(TRACE_ARRAYS)) + sorted(set(meta) - set(TRACE_META))
        missing = sorted(set(TRACE_ARRAYS) - set(arrays)) + sorted(set(TRACE_META) - set(meta) - {"gravity_mps2"})
        if unknown or missing:
            raise ValueError(f"Trace.from_arrays: unknown fields {unknown}, missing fields {missing}; expected "
                             f"arrays {list(TRACE_ARRAYS)} and meta {list(TRACE_META)}")
        return cls(dt_s=dt_s, **arrays, **meta)

    @property
    def n_samples(self) -> int:
        return int(self.speed_mps.size)

    def head(self, n_samples: int) -> Trace:
        """The first n_samples (>= 2) of this trace (the whole trace where it is shorter)."""
        n = int(n_samples)
        if n < 2:
            raise ValueError(f"Trace.head: n_samples = {n_samples!r}, expected an integer >= 2")
        return Trace.from_arrays(self.dt_s, {k: getattr(self, k)[:n] for k in TRACE_ARRAYS},
                                 {k: getattr(self, k) for k in TRACE_META})

    @property
    def duration_s(self) -> float:
        return (self.n_samples - 1) * self.dt_s


def _scalar(name: str, value, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
            expected: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}, expected {expected}") from None
    if not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and v > hi):
        raise ValueError(f"{name} = {value!r}, expected {expected}")
    return v


# --------------------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class MetricSettings:
    """Thresholds and windows of the metrics (SI units). Raises ValueError naming a field out of range.

    Fields:
        braking_pedal_min_m: pedal travel above which the driver brakes (thesis car: ~10 mm dead travel).
        pedal_full_travel_m: full pedal travel (thesis car: 0.12 m); the predictability bins span
            [braking_pedal_min_m, pedal_full_travel_m] (fixed, so policies are compared on the same bins;
            travel beyond falls into the last bin).
        min_speed_mps: pedal-feel samples below this speed are coming-to-stop and are left out.
        pedal_bins: number of equal-width pedal travel bins for the predictability spread.
        steady_pedal_rate_mps: |d pedal/dt| below this counts as steady pedal (pedal-feel samples).
        transition_torque_rate_nm_per_s: |d regen torque/dt| above this marks a regen transition (thesis 2.3).
        transition_window_s: samples within this time of a marked sample count as transition.
        stop_window_s: the last seconds before the car comes to rest count as transition when regen > 0 there.
        rest_speed_mps: the car is at rest at or below this speed.
        slip_threshold: rear braking slip magnitude counted in time_above_slip_threshold_s.
        abs_slip_threshold: rear braking slip magnitude counted as an ABS intervention (thesis 2.2).
        slip_min_speed_mps: the safety figures of rear slip count samples at or above this speed: below it an
            ABS car's wheels may lock (its control ends at walking pace, ~1.5 m/s) and the slip ratio, a wheel
            speed difference over the speed, says nothing of stability.
        step_in_window_s: window after a brake application over which the step-in gain is taken (thesis 7).
        ideal_share_min_decel_mps2: brake-share samples need at least this deceleration.
        trace_budget_s: a drive with more time than this outside the drive-trace tolerance is invalid
            (`valid` 0): its energy figures come from a different drive and it is not ranked.
    """

    braking_pedal_min_m: float = 0.012
    pedal_full_travel_m: float = 0.12
    min_speed_mps: float = 1.0
    pedal_bins: int = 6
    steady_pedal_rate_mps: float = 0.02
    transition_torque_rate_nm_per_s: float = 300.0
    transition_window_s: float = 0.3
    stop_window_s: float = 1.0
    rest_speed_mps: float = 0.05
    slip_threshold: float = 0.10
    abs_slip_threshold: float = 0.15
    slip_min_speed_mps: float = 2.0
    step_in_window_s: float = 0.5
    ideal_share_min_decel_mps2: float = 1.0
    trace_budget_s: float = 10.0

    def __post_init__(self) -> None:
        nonneg = {"min_speed_mps", "slip_min_speed_mps", "transition_window_s", "stop_window_s", "rest_speed_mps",
                  "ideal_share_min_decel_mps2", "trace_budget_s"}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "pedal_bins":
                if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                    raise ValueError(f"MetricSettings.pedal_bins = {v!r}, expected an integer >= 1")
                continue
            if f.name in nonneg:
                _scalar(f"MetricSettings.{f.name}", v, lo=0.0, expected="a finite number >= 0")
            else:
                _scalar(f"MetricSettings.{f.name}", v, lo=0.0, lo_open=True, expected="a finite number > 0")
        if self.pedal_full_travel_m <= self.braking_pedal_min_m:
            raise ValueError(f"MetricSettings.pedal_full_travel_m = {self.pedal_full_travel_m}, expected > "
                             f"braking_pedal_min_m = {self.braking_pedal_min_m}")


# ------------------------------------------------------------------------------------------------- keys
METRIC_UNITS: dict[str, str] = {
    "valid": "-",
    "trace_violation_s": "s",
    "energy_kwh": "kWh",
    "consumption_kwh_per_100km": "kWh/100 km",
    "range_km": "km",
    "distance_km": "km",
    "regen_energy_kwh": "kWh",
    "recovered_energy_kwh": "kWh",
    "braking_reference_kwh": "kWh",
    "recovered_share": "%",
    "available_braking_energy_kwh": "kWh",
    "pedal_predictability": "m/s^2",
    "pedal_map_deviation_mps2": "m/s^2",
    "lift_off_deviation_mps2": "m/s^2",
    "feel_deviation_mps2": "m/s^2",
    "jerk_rms": "m/s^3",
    "jerk_peak": "m/s^3",
    "step_in_gain_mps2_per_m": "m/s^2 per m",
    "n_brake_applications": "-",
    "peak_rear_slip": "-",
    "time_above_slip_threshold_s": "s",
    "abs_interventions": "-",
    "rear_share_excess": "-",
    "rear_share_excess_max": "-",
    "decel_error_sq_s": "(m/s^2)^2 s",
    "jerk_sq_s": "(m/s^3)^2 s",
    "rear_slip_excess_s": "s",
    "rear_adhesion_excess_s": "s",
}
METRIC_BETTER: dict[str, str] = {
    "valid": "higher",
    "trace_violation_s": "lower",
    "energy_kwh": "lower",
    "consumption_kwh_per_100km": "lower",
    "range_km": "higher",
    "distance_km": "higher",  # context
    "regen_energy_kwh": "higher",  # context: braking that the drive did not ask for charges too
    "recovered_energy_kwh": "higher",
    "braking_reference_kwh": "higher",  # context: set by the drive
    "recovered_share": "higher",
    "available_braking_energy_kwh": "lower",  # context: set by the cycle, the driver and the strategy
    "pedal_predictability": "lower",
    "pedal_map_deviation_mps2": "lower",
    "lift_off_deviation_mps2": "lower",
    "feel_deviation_mps2": "lower",
    "jerk_rms": "lower",
    "jerk_peak": "lower",
    "step_in_gain_mps2_per_m": "lower",  # thesis 7: too much step-in is hard to modulate
    "n_brake_applications": "lower",  # context
    "peak_rear_slip": "lower",
    "time_above_slip_threshold_s": "lower",
    "abs_interventions": "lower",
    "rear_share_excess": "lower",
    "rear_share_excess_max": "lower",
    "decel_error_sq_s": "lower",
    "jerk_sq_s": "lower",
    "rear_slip_excess_s": "lower",
    "rear_adhesion_excess_s": "lower",
}
# keys that describe the scenario more than the controller: tabulate them, do not rank on them
CONTEXT_METRICS = frozenset({"available_braking_energy_kwh", "distance_km", "n_brake_applications",
                             "braking_reference_kwh", "regen_energy_kwh"})


def json_safe(metrics: Mapping[str, float]) -> dict[str, float | None]:
    """The metrics with nan / inf replaced by None, for strict JSON writers (see the module docstring)."""
    return {k: (float(v) if math.isfinite(v) else None) for k, v in metrics.items()}


# ---------------------------------------------------------------------------------------------- metrics
def episode_metrics(trace: Trace, settings: MetricSettings = MetricSettings()) -> dict[str, float]:
    """Metrics of one episode: `suite_metrics([trace], settings)`; keys as documented there."""
    return suite_metrics([trace], settings)


def suite_metrics(traces: Sequence[Trace], settings: MetricSettings = MetricSettings()) -> dict[str, float]:
    """Metrics pooled over episodes (energies and counts summed, shares sum/sum, spreads and RMS over all samples
    of all episodes, maxima max). Keys, in METRIC_UNITS order:

    Drive trace (UN GTR 15 tolerance, regen_env.reward.TRACE_SPEED_TOLERANCE_MPS / TRACE_TIME_TOLERANCE_S):
        valid: 1 when every episode spent at most trace_budget_s outside the band, else 0.
        trace_violation_s: time outside [trace_low_mps, trace_high_mps], samples after the first [s].
    Energy (one account, regen_env.reward.consumed_energy_j; thesis 4.10 for range):
        energy_kwh: energy consumed (energy_consumed_j, end - start) [kWh]; < 0 only for a net charge.
        consumption_kwh_per_100km: 100 * energy_kwh / distance_km; nan for zero distance.
        range_km: usable battery energy (soc_max - soc_min) % of battery_max_voltage_v x battery_capacity_ah
            (thesis 4.10's V_b,max Q_b,max) over the consumption per km; inf when nothing was consumed.
        distance_km: total distance [km].
        regen_energy_kwh: energy into the battery while charging (battery_charged_j, end - start) [kWh].
        recovered_energy_kwh: the charge that the drive's braking demand accounts for: per sample the charging
            power, at most the highest braking_demand_w within +-TRACE_TIME_TOLERANCE_S, integrated [kWh];
            braking that the drive did not ask for (coast regen made up by the throttle) does not count.
        braking_reference_kwh: braking energy the drive trace demands at the wheels (braking_demand_w
            integrated), the same for every strategy on a drive [kWh].
        recovered_share: 100 * recovered_energy / braking_reference [%]; 0 when the drive demands no braking.
        available_braking_energy_kwh: energy the run's own brakes and regen took at the wheels [kWh].
    Pedal feel (thesis 2.1, 2.3, 7), over pedal-feel samples: pedal >= braking_pedal_min_m, speed >=
    min_speed_mps and |d pedal/dt| < steady_pedal_rate_mps:
        pedal_predictability: pooled within-bin standard deviation of deceleration (-accel) over pedal-travel
            bins, sample-weighted: sqrt(sum_b sum_i (d_i - mean_b)^2 / N) [m/s^2]; spread across speeds and
            events at one pedal travel; 0 without samples.
        pedal_map_deviation_mps2: RMS of (-accel - reference_decel) [m/s^2]; 0 without samples.
        lift_off_deviation_mps2: the same RMS over lift-off samples: pedal < braking_pedal_min_m, throttle <=
            regen_env.reward.LIFT_OFF_THROTTLE_MAX, speed >= min_speed_mps (the car coasting; its reference is
            its own lift-off: engine drag or the BEV's one-pedal regen) [m/s^2]; 0 without samples.
        feel_deviation_mps2: the RMS over pedal-feel and lift-off samples together [m/s^2], the benchmark's
            feel axis: regen added off both pedals is a deceleration the driver did not ask for as much as
            regen added at the pedal (the pedal map alone rated coast regen released at the pedal perfect).
        jerk_rms: sqrt(sum of (d accel/dt)^2 over regen-transition samples / the number of braking-demand
            samples) [m/s^3], d accel/dt by np.gradient. Transition samples: within transition_window_s of
            |d regen torque/dt| > transition_torque_rate_nm_per_s, plus the last stop_window_s before the car
            comes to rest (speed <= rest_speed_mps) when regen > 0 in that window. Braking-demand samples:
            braking_demand_w > 0, the same for every strategy on a drive (all samples where the drive demands
            none), so that marking more calm samples (a strategy's chatter) can never lower it; 0 without
            transitions.
        jerk_peak: max |d accel/dt| over the transition samples [m/s^3]; 0 without samples.
        step_in_gain_mps2_per_m: median over brake applications of (decel(t_a + W) - decel(t_a)) /
            pedal(t_a + W), W = step_in_window_s [m/s^2 per m]; an application is the pedal rising through
            braking_pedal_min_m; those whose window runs past the trace end or which release the pedal below
            braking_pedal_min_m within it are skipped; nan when none is left.
        n_brake_applications: number of applications (all, skipped ones included).
    Safety (thesis 2.2), rear braking slip s = max(-slip_rl, -slip_rr, 0):
        peak_rear_slip: max s at speeds >= slip_min_speed_mps (as the two below).
        time_above_slip_threshold_s: time with s > slip_threshold [s].
        abs_interventions: number of runs of s > abs_slip_threshold (rising edges; a run at the start counts).
        rear_share_excess: mean of rear / (front + rear) brake force minus the ideal rear share
            clip((1 - front_static_load_fraction) - cg_height_m / wheelbase_m * decel / g, 0, 1), over samples
            with decel >= ideal_share_min_decel_mps2 and some brake force; > 0 is rear over-braked; 0 if none.
        rear_share_excess_max: max of that excess over the same samples; 0 if none.
    The reward's terms (regen_env.reward; each term's episode sum is its weight times one of these), over the
    samples after the first, k = 1..T-1, each weighted by dt_s:
        decel_error_sq_s: sum of (-accel - reference_decel)^2 dt where speed >= min_speed_mps (a car at rest
            cannot follow the map) and the pedal > braking_pedal_min_m or the throttle <= LIFT_OFF_THROTTLE_MAX
            [(m/s^2)^2 s].
        jerk_sq_s: sum of ((accel_k - accel_k-L) / (L dt))^2 dt, L = regen_env.reward.jerk_lag(dt), accel
            before the first sample 0 [(m/s^3)^2 s].
        rear_slip_excess_s: sum of max(s - slip_threshold, 0) dt [s].
        rear_adhesion_excess_s: sum of the rear axle's adhesion utilisation beyond the front's at braking rates
            0.15-0.8 g (regen_env.reward.rear_adhesion_excess, UN R13-H Annex 5, 3.1.1) dt [s].
    """
    traces = list(traces)
    if not traces:
        raise ValueError("traces: empty sequence, expected at least one Trace")
    for i, t in enumerate(traces):
        if not isinstance(t, Trace):
            raise ValueError(f"traces[{i}] is a {type(t).__name__}, expected a Trace")
    if not isinstance(settings, MetricSettings):
        raise ValueError(f"settings is a {type(settings).__name__}, expected MetricSettings")
    parts = [_episode_parts(t, settings) for t in traces]

    def cat(key: str) -> np.ndarray:
        return np.concatenate([p[key] for p in parts])

    def total(key: str) -> float:
        return float(sum(p[key] for p in parts))

    out: dict[str, float] = {}
    # drive trace
    out["trace_violation_s"] = total("violation_s")
    out["valid"] = float(all(p["violation_s"] <= settings.trace_budget_s for p in parts))
    # energy
    used_j, dist_m = total("used_j"), total("dist_m")
    out["energy_kwh"] = used_j / J_PER_KWH
    out["consumption_kwh_per_100km"] = 100.0 * used_j / (dist_m / 1e3) / J_PER_KWH if dist_m > 0.0 else math.nan
    t0 = traces[0]
    usable_j = (t0.soc_max_percent - t0.soc_min_percent) / 100.0 * t0.battery_max_voltage_v \
        * t0.battery_capacity_ah * 3600.0
    out["range_km"] = usable_j / used_j * dist_m / 1e3 if used_j > 0.0 else math.inf
    out["distance_km"] = dist_m / 1e3
    recovered_j, reference_j = total("recovered_j"), total("reference_j")
    out["regen_energy_kwh"] = total("regen_j") / J_PER_KWH
    out["recovered_energy_kwh"] = recovered_j / J_PER_KWH
    out["braking_reference_kwh"] = reference_j / J_PER_KWH
    out["recovered_share"] = 100.0 * recovered_j / reference_j if reference_j > 0.0 else 0.0
    out["available_braking_energy_kwh"] = total("avail_j") / J_PER_KWH
    # pedal feel
    decel, pedal_bin, dev = cat("feel_decel"), cat("feel_bin"), cat("feel_dev")
    out["pedal_predictability"] = _pooled_within_std(decel, pedal_bin, settings.pedal_bins)
    out["pedal_map_deviation_mps2"] = _rms(dev)
    lift_dev = cat("lift_dev")
    out["lift_off_deviation_mps2"] = _rms(lift_dev)
    out["feel_deviation_mps2"] = _rms(np.concatenate([dev, lift_dev]))
    jerk = cat("jerk")
    out["jerk_rms"] = math.sqrt(float(np.sum(np.square(jerk))) / total("jerk_base_samples"))
    out["jerk_peak"] = float(np.max(np.abs(jerk))) if jerk.size else 0.0
    gains = cat("step_in_gains")
    out["step_in_gain_mps2_per_m"] = float(np.median(gains)) if gains.size else math.nan
    out["n_brake_applications"] = total("n_apps")
    # safety
    out["peak_rear_slip"] = max(p["peak_slip"] for p in parts)
    out["time_above_slip_threshold_s"] = total("time_above_s")
    out["abs_interventions"] = total("abs_runs")
    excess = cat("share_excess")
    out["rear_share_excess"] = float(np.mean(excess)) if excess.size else 0.0
    out["rear_share_excess_max"] = float(np.max(excess)) if excess.size else 0.0
    # the reward's terms
    for key in ("decel_error_sq_s", "jerk_sq_s", "rear_slip_excess_s", "rear_adhesion_excess_s"):
        out[key] = total(key)
    return {k: float(out[k]) for k in METRIC_UNITS}


# -------------------------------------------------------------------------------------------- internals
def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def _pooled_within_std(x: np.ndarray, bins: np.ndarray, n_bins: int) -> float:
    """sqrt(sum over bins of sum (x - bin mean)^2 / N); 0 for no samples."""
    if x.size == 0:
        return 0.0
    count = np.bincount(bins, minlength=n_bins)
    mean = np.bincount(bins, weights=x, minlength=n_bins) / np.maximum(count, 1)
    return float(np.sqrt(np.mean(np.square(x - mean[bins]))))


def _dilate(mask: np.ndarray, half_width: int) -> np.ndarray:
    """True where some mask sample lies within half_width samples (vectorised via a running count)."""
    if half_width <= 0 or not mask.any():
        return mask.copy()
    n = mask.size
    cs = np.concatenate(([0], np.cumsum(mask, dtype=np.int64)))
    i = np.arange(n)
    return (cs[np.minimum(i + half_width + 1, n)] - cs[np.maximum(i - half_width, 0)]) > 0


def _samples(window_s: float, dt_s: float) -> int:
    return int(math.floor(window_s / dt_s + 1e-9))


def _episode_parts(t: Trace, s: MetricSettings) -> dict:
    """Per-episode sums, maxima and the per-sample extracts that suite_metrics pools."""
    dt, n = t.dt_s, t.n_samples
    decel = -t.accel_mps2
    pedal = t.pedal_travel_m
    parts: dict = {
        "regen_j": t.battery_charged_j[-1] - t.battery_charged_j[0],
        "avail_j": t.braking_energy_j[-1] - t.braking_energy_j[0],
        "dist_m": t.distance_m[-1] - t.distance_m[0],
        "used_j": t.energy_consumed_j[-1] - t.energy_consumed_j[0],
    }
    v = t.speed_mps[1:]
    parts["violation_s"] = float(np.count_nonzero((v < t.trace_low_mps[1:]) | (v > t.trace_high_mps[1:]))) * dt
    # recovered energy: charging power up to the drive's braking demand (its highest within the time tolerance)
    demand = t.braking_demand_w
    k = _samples(TRACE_TIME_TOLERANCE_S, dt)
    pad = np.concatenate([np.zeros(k), demand, np.zeros(k)])
    cap = np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1).max(axis=1)
    charge_w = np.diff(t.battery_charged_j) / dt
    parts["recovered_j"] = float(np.sum(np.minimum(np.maximum(charge_w, 0.0), cap[1:]))) * dt
    parts["reference_j"] = float(np.sum(demand[1:])) * dt
    # the reward's terms
    a = t.accel_mps2[1:]
    released = t.throttle <= LIFT_OFF_THROTTLE_MAX  # off the throttle: braking or coasting
    braking = ((pedal[1:] > s.braking_pedal_min_m) | released[1:]) & (t.speed_mps[1:] >= s.min_speed_mps)
    err = -a[braking] - t.reference_decel_mps2[1:][braking]
    parts["decel_error_sq_s"] = float(np.sum(err * err)) * dt
    lag = jerk_lag(dt)
    jerk = (a - np.concatenate([np.zeros(lag), a])[: a.size]) / (lag * dt)
    parts["jerk_sq_s"] = float(np.sum(jerk * jerk)) * dt
    slip_excess = np.maximum(np.maximum(np.maximum(-t.slip_rl[1:], -t.slip_rr[1:]), 0.0) - s.slip_threshold, 0.0)
    parts["rear_slip_excess_s"] = float(np.sum(slip_excess)) * dt
    adhesion = rear_adhesion_excess(-a, t.brake_force_front_n[1:], t.brake_force_rear_n[1:],
                                    t.front_static_load_fraction, t.cg_height_m, t.wheelbase_m, t.gravity_mps2)
    parts["rear_adhesion_excess_s"] = float(np.sum(adhesion)) * dt

    # pedal-feel samples (thesis 2.1, 7)
    feel = ((pedal >= s.braking_pedal_min_m) & (t.speed_mps >= s.min_speed_mps)
            & (np.abs(np.gradient(pedal, dt)) < s.steady_pedal_rate_mps))
    width = (s.pedal_full_travel_m - s.braking_pedal_min_m) / s.pedal_bins
    parts["feel_decel"] = decel[feel]
    parts["feel_bin"] = np.clip(((pedal[feel] - s.braking_pedal_min_m) / width).astype(np.int64), 0,
                                s.pedal_bins - 1)
    parts["feel_dev"] = decel[feel] - t.reference_decel_mps2[feel]
    lift = (pedal < s.braking_pedal_min_m) & released & (t.speed_mps >= s.min_speed_mps)
    parts["lift_dev"] = decel[lift] - t.reference_decel_mps2[lift]

    # regen transitions (thesis 2.3): fast regen torque changes, dilated, plus regen-assisted stops
    regen = t.regen_wheel_torque_nm
    trans = _dilate(np.abs(np.gradient(regen, dt)) > s.transition_torque_rate_nm_per_s,
                    _samples(s.transition_window_s, dt))
    moving = t.speed_mps > s.rest_speed_mps
    stops = np.flatnonzero(moving[:-1] & ~moving[1:]) + 1  # first sample at rest
    if stops.size:
        start = np.maximum(stops - _samples(s.stop_window_s, dt), 0)
        cs_regen = np.concatenate(([0], np.cumsum(regen > 0.0, dtype=np.int64)))
        assisted = cs_regen[stops + 1] > cs_regen[start]  # regen > 0 somewhere in the window
        start, stops = start[assisted], stops[assisted]
        marks = np.zeros(n + 1, dtype=np.int64)
        np.add.at(marks, start, 1)
        np.add.at(marks, stops + 1, -1)
        trans |= np.cumsum(marks[:-1]) > 0
    parts["jerk"] = np.gradient(t.accel_mps2, dt)[trans]
    n_demand = int(np.count_nonzero(t.braking_demand_w > 0.0))
    parts["jerk_base_samples"] = float(n_demand if n_demand else n)  # the strategy-independent time base

    # step-in gain (thesis 7): pedal rising through braking_pedal_min_m
    braking = pedal >= s.braking_pedal_min_m
    apps = np.flatnonzero(~braking[:-1] & braking[1:]) + 1
    parts["n_apps"] = float(apps.size)
    w = max(_samples(s.step_in_window_s, dt), 1)
    apps = apps[apps + w < n]
    if apps.size:
        cs_released = np.concatenate(([0], np.cumsum(~braking, dtype=np.int64)))
        apps = apps[cs_released[apps + w + 1] == cs_released[apps]]  # pedal stays down through the window
    parts["step_in_gains"] = (decel[apps + w] - decel[apps]) / pedal[apps + w]

    # rear slip (thesis 2.2)
    slip = np.maximum(np.maximum(-t.slip_rl, -t.slip_rr), 0.0) * (t.speed_mps >= s.slip_min_speed_mps)
    parts["peak_slip"] = float(np.max(slip))
    parts["time_above_s"] = float(np.count_nonzero(slip > s.slip_threshold)) * dt
    above = slip > s.abs_slip_threshold
    parts["abs_runs"] = float(np.count_nonzero(above[1:] & ~above[:-1]) + int(above[0]))

    # brake share against the ideal (load transfer) distribution (thesis 2.2)
    force = t.brake_force_front_n + t.brake_force_rear_n
    share_ok = (decel >= s.ideal_share_min_decel_mps2) & (force > 0.0)
    d = decel[share_ok]
    ideal = 1.0 - front_load_share(d / t.gravity_mps2, t.front_static_load_fraction, t.cg_height_m, t.wheelbase_m)
    parts["share_excess"] = t.brake_force_rear_n[share_ok] / force[share_ok] - ideal
    return parts
