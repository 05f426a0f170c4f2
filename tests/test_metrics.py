"""Episode metrics (regen_env.metrics) on synthetic analytic traces: energy, pedal feel, transitions, slip,
brake share, economy, suite pooling and validation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from regen_env.metrics import (
    CONTEXT_METRICS,
    METRIC_BETTER,
    METRIC_UNITS,
    TRACE_ARRAYS,
    MetricSettings,
    Trace,
    episode_metrics,
    json_safe,
    suite_metrics,
)
from regen_env.reward import RewardWeights

DT = 0.01
MASS = 1500.0
META = dict(front_static_load_fraction=0.6, cg_height_m=0.55, wheelbase_m=2.7, gravity_mps2=9.81,
            soc_max_percent=90.0, soc_min_percent=10.0, battery_max_voltage_v=400.0, battery_capacity_ah=10.0)


def make(n: int, dt: float = DT, meta: dict | None = None, **arrays) -> Trace:
    """A trace of n samples: a car cruising at 15 m/s on 20 % throttle, no brake pedal, no slip, SOC 80 %, no
    trace to follow (a band of +-1 km/s), overridden by arrays."""
    base = {k: np.zeros(n) for k in TRACE_ARRAYS}
    base["speed_mps"] = np.full(n, 15.0)
    base["throttle"] = np.full(n, 0.2)
    base["soc_percent"] = np.full(n, 80.0)
    base["trace_low_mps"], base["trace_high_mps"] = np.full(n, -1e3), np.full(n, 1e3)
    base.update({k: np.asarray(v, dtype=float) * np.ones(n) for k, v in arrays.items()})
    return Trace.from_arrays(dt, base, {**META, **(meta or {})})


def stop_trace(v0=20.0, a=4.0, pedal=0.05, regen_fraction=0.4, efficiency=0.8, rest_s=1.0, dt=DT) -> Trace:
    """Constant-deceleration stop at constant pedal; regen takes regen_fraction of the braking force and charges
    the battery with the given efficiency; the cumulative energies are the analytic ones, and the drive demands
    the braking power MASS a v."""
    t_stop = v0 / a
    t = np.arange(round((t_stop + rest_s) / dt)) * dt
    v = np.maximum(v0 - a * t, 0.0)
    moving = v > 0.0
    e_brake = 0.5 * MASS * (v0**2 - v**2)
    return make(t.size, dt, speed_mps=v, accel_mps2=np.where(moving, -a, 0.0), pedal_travel_m=pedal,
                reference_decel_mps2=a, brake_force_front_n=np.where(moving, 0.6 * MASS * a, 0.0),
                brake_force_rear_n=np.where(moving, 0.4 * MASS * a, 0.0),
                regen_wheel_torque_nm=np.where(moving, regen_fraction * MASS * a * 0.3, 0.0),
                distance_m=(v0**2 - v**2) / (2 * a), braking_energy_j=e_brake,
                battery_charged_j=regen_fraction * efficiency * e_brake, braking_demand_w=MASS * a * v)


# ------------------------------------------------------------------------------------------ energy, feel
def test_constant_decel_stop_is_predictable_with_analytic_energy_share():
    tr = stop_trace(v0=20.0, a=4.0, regen_fraction=0.4, efficiency=0.8)
    m = episode_metrics(tr)
    assert m["pedal_predictability"] == 0.0
    assert m["pedal_map_deviation_mps2"] == 0.0
    assert m["available_braking_energy_kwh"] == pytest.approx(0.5 * MASS * 20.0**2 / 3.6e6, rel=1e-12)
    assert m["regen_energy_kwh"] == pytest.approx(0.32 * 0.5 * MASS * 20.0**2 / 3.6e6, rel=1e-12)
    # every joule charged lies under the demand: all of it counts; the reference is the demand's Riemann sum
    assert m["recovered_energy_kwh"] == pytest.approx(m["regen_energy_kwh"], rel=1e-12)
    v = tr.speed_mps
    reference_j = MASS * 4.0 * np.sum(v[1:]) * DT
    assert m["braking_reference_kwh"] == pytest.approx(reference_j / 3.6e6, rel=1e-12)
    assert reference_j == pytest.approx(0.5 * MASS * 20.0**2, rel=2e-3)  # ~ the kinetic energy
    assert m["recovered_share"] == pytest.approx(100 * 0.32 * 0.5 * MASS * 20.0**2 / reference_j, rel=1e-12)
    assert m["distance_km"] == pytest.approx(20.0**2 / 8.0 / 1e3, rel=1e-12)
    assert m["n_brake_applications"] == 0.0  # the pedal was already down at the start


def test_two_events_same_pedal_spread_is_analytic_std():
    n = 1000
    pedal, decel, speed = np.zeros(n), np.zeros(n), np.full(n, 20.0)
    pedal[100:400], decel[100:400], speed[100:400] = 0.04, 2.0, 25.0  # same pedal, different speed and decel
    pedal[600:700], decel[600:700], speed[600:700] = 0.04, 5.0, 8.0
    m = episode_metrics(make(n, pedal_travel_m=pedal, accel_mps2=-decel, speed_mps=speed))
    # the first and last sample of each event see the pedal step (|rate| = 2 m/s): 298 and 98 steady samples
    n1, n2 = 298, 98
    assert m["pedal_predictability"] == pytest.approx(3.0 * math.sqrt(n1 * n2) / (n1 + n2), rel=1e-12)
    assert m["n_brake_applications"] == 2.0


def test_spread_pools_events_across_episodes():
    a = make(500, pedal_travel_m=0.04, accel_mps2=-2.0)
    b = make(300, pedal_travel_m=0.04, accel_mps2=-5.0)
    assert episode_metrics(a)["pedal_predictability"] == 0.0
    assert episode_metrics(b)["pedal_predictability"] == 0.0
    assert suite_metrics([a, b])["pedal_predictability"] == pytest.approx(3.0 * math.sqrt(500 * 300) / 800)


def test_spread_ignores_different_bins_slow_and_unsteady_samples():
    n = 600
    pedal = np.concatenate([np.full(200, 0.03), np.full(200, 0.10), np.full(200, 0.03)])
    decel = np.concatenate([np.full(200, 2.0), np.full(200, 7.0), np.full(200, 2.0)])
    speed = np.full(n, 20.0)
    speed[500:] = 0.5  # coming to a stop: left out, whatever its deceleration
    decel[500:] = 9.0
    m = episode_metrics(make(n, pedal_travel_m=pedal, accel_mps2=-decel, speed_mps=speed))
    assert m["pedal_predictability"] == pytest.approx(0.0, abs=1e-12)


def test_pedal_map_deviation_is_rms_not_mean():
    n = 400
    ref = 3.0 - 0.3 + 0.4 * (-1.0) ** np.arange(n)  # deviation 0.3 -+ 0.4: mean 0.3, RMS 0.5
    m = episode_metrics(make(n, pedal_travel_m=0.05, accel_mps2=-3.0, reference_decel_mps2=ref))
    assert m["pedal_map_deviation_mps2"] == pytest.approx(0.5, rel=1e-12)


# ------------------------------------------------------------------------------------------ transitions
def test_linear_regen_ramp_gives_known_jerk():
    rate, jerk = 500.0, 2.0  # N m/s (above the 300 threshold), m/s^3
    ramp = np.clip(np.arange(400) - 100, 0, 100) * DT  # 0 -> 1 s between samples 100 and 200
    m = episode_metrics(make(400, regen_wheel_torque_nm=rate * ramp, accel_mps2=-jerk * ramp, speed_mps=25.0))
    # flagged: samples 101..199 (the knots see half the rate); +-30 samples of window -> 71..229 = 159 samples
    # jerk there: 2.0 on 101..199, 1.0 at the knots 100 and 200, 0 elsewhere
    assert m["jerk_peak"] == pytest.approx(jerk, rel=1e-9)
    # over the time base: the drive demands no braking here, so all 400 samples
    assert m["jerk_rms"] == pytest.approx(jerk * math.sqrt((99 + 2 * 0.25) / 400), rel=1e-9)


def test_regen_chatter_can_never_lower_the_jerk_metric():
    """A strategy that adds small, fast regen wobbles in calm driving marks more samples as transitions; the
    jerk metric's time base is the drive's braking demand, not the marked samples, so it rises (an RMS over
    the marked samples would fall from 1.58 to 0.90 m/s^3 here, a chattering strategy scoring smoother)."""
    n, rate, jerk = 600, 500.0, 2.0
    ramp = np.clip(np.arange(n) - 100, 0, 100) * DT
    demand = np.where(np.arange(n) < 300, 5e3, 0.0)  # the drive brakes over its first 3 s
    kw = dict(speed_mps=25.0, braking_demand_w=demand)
    calm = episode_metrics(make(n, regen_wheel_torque_nm=rate * ramp, accel_mps2=-jerk * ramp, **kw))
    wobble = np.where(np.arange(n) >= 300, np.sin(2 * np.pi * 5.0 * np.arange(n) * DT), 0.0)
    chatter = episode_metrics(make(n, regen_wheel_torque_nm=rate * ramp + 20.0 * wobble,
                                   accel_mps2=-jerk * ramp - 0.002 * wobble, **kw))
    assert calm["jerk_rms"] == pytest.approx(jerk * math.sqrt((99 + 2 * 0.25) / 300), rel=1e-9)
    assert chatter["jerk_rms"] > calm["jerk_rms"]


def test_slow_regen_change_is_no_transition():
    ramp = np.arange(400) * DT
    m = episode_metrics(make(400, regen_wheel_torque_nm=100.0 * ramp, accel_mps2=-2.0 * ramp, speed_mps=25.0))
    assert m["jerk_rms"] == 0.0 and m["jerk_peak"] == 0.0


def test_sinusoidal_accel_jerk_rms():
    dt, amp, omega = 0.001, 1.5, 2 * math.pi * 2.0
    t = np.arange(5000) * dt  # 10 periods
    tr = make(t.size, dt, accel_mps2=amp * np.sin(omega * t), regen_wheel_torque_nm=200.0 + 150.0 * np.sin(omega * t),
              speed_mps=20.0)
    m = episode_metrics(tr)
    assert m["jerk_rms"] == pytest.approx(amp * omega / math.sqrt(2), rel=0.02)
    assert m["jerk_peak"] == pytest.approx(amp * omega, rel=0.02)


def test_stop_window_counts_only_with_regen():
    kw = dict(v0=20.0, a=4.0, regen_fraction=0.0)
    no_regen = stop_trace(**kw)
    assert episode_metrics(no_regen)["jerk_peak"] == 0.0
    base = {k: getattr(no_regen, k) for k in TRACE_ARRAYS}
    regen = make(no_regen.n_samples, **{**base, "regen_wheel_torque_nm": 100.0})  # steady regen: no rate flags
    m = episode_metrics(regen)
    # at rest (<= 0.05 m/s) from sample 499 (0.04 m/s); accel steps -4 -> 0 there: jerk 4 / (2 dt) at 499
    assert m["jerk_peak"] == pytest.approx(4.0 / (2 * DT), rel=1e-9)
    # one marked sample of jerk (window 399..499, jerk 0 elsewhere in it) over the 500 samples of the stop in
    # which the drive demands braking (moving: 20 m/s - 4 m/s^2 t > 0 up to sample 499)
    assert m["jerk_rms"] == pytest.approx(4.0 / (2 * DT) / math.sqrt(500), rel=1e-9)


# ------------------------------------------------------------------------------------------ step-in
def step_in_trace(apps: list[tuple[int, int, float, float]], n: int = 1500) -> Trace:
    """Pedal steps (start, length, travel) with the deceleration ramping 0 -> decel over 0.2 s."""
    pedal, decel = np.zeros(n), np.zeros(n)
    for start, length, travel, d in apps:
        pedal[start:start + length] = travel
        j = np.arange(length)
        decel[start:start + length] = d * np.minimum(j / 20.0, 1.0)
    return make(n, pedal_travel_m=pedal, accel_mps2=-decel, speed_mps=20.0)


def test_step_in_gain_is_median_over_applications():
    tr = step_in_trace([(100, 200, 0.04, 2.0),     # 2 / 0.04 = 50
                        (400, 200, 0.05, 4.0),     # 80
                        (700, 200, 0.08, 2.4),     # 30
                        (1000, 10, 0.03, 1.0),     # a tap: released within the 0.5 s window, skipped
                        (1480, 20, 0.05, 1.0)])    # window runs past the end, skipped
    m = episode_metrics(tr)
    assert m["n_brake_applications"] == 5.0
    assert m["step_in_gain_mps2_per_m"] == pytest.approx(50.0, rel=1e-12)


def test_step_in_gain_on_a_ramped_pedal_divides_by_the_pedal_at_the_window_end():
    """Pedal ramping at 0.1 m/s through the 12 mm threshold, deceleration 50 m/s^2 per m of pedal: the gain over
    the 0.5 s window is the deceleration gained over the pedal at the window's end, 50 (0.0625 - 0.0125) /
    0.0625 = 40 (not 50, the map's slope, nor 200, over the pedal at the start)."""
    n = 400
    t = np.arange(n) * DT
    pedal = np.maximum(0.1 * (t - 0.995), 0.0)  # 11.5 mm at 1.11 s, 12.5 mm at 1.12 s: the application
    m = episode_metrics(make(n, pedal_travel_m=pedal, accel_mps2=-50.0 * pedal, speed_mps=20.0))
    assert m["n_brake_applications"] == 1.0
    assert m["step_in_gain_mps2_per_m"] == pytest.approx(40.0, rel=1e-9)


def test_step_in_gain_nan_without_application():
    m = episode_metrics(make(200))
    assert math.isnan(m["step_in_gain_mps2_per_m"]) and m["n_brake_applications"] == 0.0


# ------------------------------------------------------------------------------------------ safety
def test_slip_excursions_count_and_time():
    n = 1000
    rl, rr = np.zeros(n), np.zeros(n)
    rl[100:130] = -0.2    # one ABS excursion, with the other wheel overlapping it:
    rr[110:140] = -0.16   # together samples 100..139 above 0.15
    rr[300:320] = -0.3    # second ABS excursion, the peak
    rl[500:510] = -0.12   # above slip_threshold only
    rr[600:650] = 0.5     # drive slip: not braking slip
    rl[700:705] = -0.05   # below both thresholds
    m = episode_metrics(make(n, slip_rl=rl, slip_rr=rr))
    assert m["abs_interventions"] == 2.0
    assert m["peak_rear_slip"] == pytest.approx(0.3)
    assert m["time_above_slip_threshold_s"] == pytest.approx((40 + 20 + 10) * DT, rel=1e-12)


def test_slip_run_at_start_counts():
    rl = np.zeros(100)
    rl[:5] = -0.2
    assert episode_metrics(make(100, slip_rl=rl))["abs_interventions"] == 1.0


def test_slip_figures_leave_out_walking_pace():
    """A wheel locked below slip_min_speed_mps (2 m/s: the ABS has let go, the car is at walking pace) is no
    safety figure; the same lock at speed is."""
    n = 400
    v = np.linspace(10.0, 0.0, n)
    rl = np.zeros(n)
    rl[v < 1.5] = -1.0  # locked at the end of a stop
    crawl = episode_metrics(make(n, speed_mps=v, slip_rl=rl))
    assert crawl["peak_rear_slip"] == 0.0 and crawl["abs_interventions"] == 0.0
    assert crawl["time_above_slip_threshold_s"] == 0.0
    rl2 = np.zeros(n)
    rl2[(v > 4.0) & (v < 5.0)] = -1.0
    fast = episode_metrics(make(n, speed_mps=v, slip_rl=rl2))
    assert fast["peak_rear_slip"] == 1.0 and fast["abs_interventions"] == 1.0
    assert fast["time_above_slip_threshold_s"] == pytest.approx(np.count_nonzero(rl2) * DT, rel=1e-12)


def rear_share_trace(rear_share) -> Trace:
    n = 300
    decel, force = np.full(n, 5.0), np.full(n, MASS * 5.0)
    decel[:100] = 0.5      # below ideal_share_min_decel_mps2: left out
    force[100:150] = 0.0   # no brake force: left out
    rear = np.asarray(rear_share) * force
    rear[:100] = force[:100]  # all-rear at low decel: would show if counted
    return make(n, accel_mps2=-decel, brake_force_front_n=force - rear, brake_force_rear_n=rear)


def test_rear_share_ideal_gives_zero_excess_and_all_rear_positive():
    ideal = 0.4 - 0.55 / 2.7 * 5.0 / 9.81
    m = episode_metrics(rear_share_trace(ideal))
    assert m["rear_share_excess"] == pytest.approx(0.0, abs=1e-12)
    assert m["rear_share_excess_max"] == pytest.approx(0.0, abs=1e-12)
    m = episode_metrics(rear_share_trace(1.0))
    assert m["rear_share_excess"] == pytest.approx(1.0 - ideal, rel=1e-12) and 1.0 - ideal > 0.5
    assert m["rear_share_excess_max"] == pytest.approx(1.0 - ideal, rel=1e-12)
    m = episode_metrics(rear_share_trace(0.0))  # all-front: under-braked rear, negative
    assert m["rear_share_excess"] == pytest.approx(-ideal, rel=1e-12)


def test_rear_adhesion_excess_is_the_r13_utilisation_gap_by_hand():
    """UN R13-H Annex 5, 3.1.1: at braking rates z of 0.15-0.8 the rear axle's adhesion utilisation f = z share /
    load share must not exceed the front's. All-rear braking at 2 m/s^2 (z = 0.204) counts f_rear in full;
    the ideal split and all-front count nothing; all-rear below z = 0.15 and above 0.8 are outside the rule."""
    g, f0, hl = 9.81, 0.6, 0.55 / 2.7
    segments = [(2.0, 1.0), (2.0, None), (2.0, 0.0), (1.2, 1.0), (8.5, 1.0)]  # (decel, rear share; None: ideal)
    decel, rear_share = [], []
    for d, share in segments:
        ideal = 1.0 - f0 - hl * d / g
        decel += [d] * 100
        rear_share += [ideal if share is None else share] * 100
    decel, rear_share = np.array(decel), np.array(rear_share)
    force = MASS * decel
    tr = make(decel.size, accel_mps2=-decel, brake_force_front_n=(1 - rear_share) * force,
              brake_force_rear_n=rear_share * force)
    z = 2.0 / g
    by_hand = z / (1.0 - f0 - hl * z)  # all-rear: f_rear = z / psi_rear, f_front = 0
    # the first sample is the start row, not counted (the reward counts after each step): 99 of 100
    assert episode_metrics(tr)["rear_adhesion_excess_s"] == pytest.approx(99 * by_hand * DT, rel=1e-12)
    w = RewardWeights(rear_adhesion_per_s=50.0)
    m = episode_metrics(tr)
    m.update(energy_kwh=0.0, trace_violation_s=0.0)
    assert w.episode_return(m) == pytest.approx(-50.0 * 99 * by_hand * DT - w.jerk_per_mps3_sq_s * m["jerk_sq_s"],
                                                rel=1e-12)


def test_ideal_rear_share_clips_at_zero():
    # at 2 g the load transfer takes all load off the rear (ideal share 0): all-front braking is ideal
    m = episode_metrics(make(100, accel_mps2=-2 * 9.81, brake_force_front_n=1e4, brake_force_rear_n=0.0))
    assert m["rear_share_excess"] == 0.0 and m["rear_share_excess_max"] == 0.0


# ------------------------------------------------------------------------------------------ energy edge cases
def test_no_regen_and_nothing_available():
    tr = stop_trace(regen_fraction=0.0)
    m = episode_metrics(tr)
    assert m["regen_energy_kwh"] == 0.0 and m["recovered_share"] == 0.0
    assert m["available_braking_energy_kwh"] == pytest.approx(0.5 * MASS * 20.0**2 / 3.6e6)
    assert m["braking_reference_kwh"] > 0.0
    m = episode_metrics(make(100))
    assert m["available_braking_energy_kwh"] == 0.0 and m["recovered_share"] == 0.0
    assert m["braking_reference_kwh"] == 0.0


def test_recovered_energy_counts_only_charge_the_drive_demands():
    """Charge while the drive demands no braking (coast regen made up by the throttle) and charge beyond the
    demand (braking harder than the drive asks) do not raise the recovered energy or share."""
    n = 1000  # 10 s at 0.01 s; the drive demands 20 kW from 4 s to 6 s
    t = np.arange(n) * DT
    demand = np.where((t >= 4.0) & (t < 6.0), 20e3, 0.0)
    honest = np.cumsum(np.r_[0.0, np.where((t[1:] >= 4.0) & (t[1:] < 6.0), 15e3, 0.0)]) * DT
    base = episode_metrics(make(n, braking_demand_w=demand, battery_charged_j=honest))
    assert base["recovered_energy_kwh"] == pytest.approx(15e3 * 2.0 / 3.6e6, rel=1e-9)
    assert base["recovered_share"] == pytest.approx(75.0, rel=1e-9)
    # + 10 kW of coast regen from 0 to 2 s (more than 1 s before the demand) and + 30 kW within the demand
    extra = np.r_[0.0, np.where(t[1:] < 2.0, 10e3, 0.0) + np.where((t[1:] >= 4.0) & (t[1:] < 6.0), 30e3, 0.0)]
    greedy = episode_metrics(make(n, braking_demand_w=demand, battery_charged_j=honest + np.cumsum(extra) * DT))
    assert greedy["regen_energy_kwh"] > 3 * base["regen_energy_kwh"]  # it charged more ...
    assert greedy["recovered_energy_kwh"] == pytest.approx(20e3 * 2.0 / 3.6e6, rel=1e-9)  # ... capped at demand
    assert greedy["recovered_share"] == pytest.approx(100.0, rel=1e-9)
    assert greedy["braking_reference_kwh"] == base["braking_reference_kwh"]  # the reference is the drive's
    # within the +-1 s time tolerance charge counts against the demand nearby (a car 0.5 s behind the trace)
    late = np.cumsum(np.r_[0.0, np.where((t[1:] >= 4.5) & (t[1:] < 6.5), 15e3, 0.0)]) * DT
    assert episode_metrics(make(n, braking_demand_w=demand, battery_charged_j=late))["recovered_share"] == \
        pytest.approx(75.0, rel=1e-9)


def test_trace_violation_time_and_validity_budget():
    n = 2000  # 20 s at 0.01 s on a band of 10 +- 0.556 m/s
    lo, hi = np.full(n, 10.0 - 2 / 3.6), np.full(n, 10.0 + 2 / 3.6)
    v = np.full(n, 10.0)
    v[100:400] = 9.0  # 3 s below
    v[1000:1150] = 11.0  # 1.5 s above
    v[0] = 20.0  # the start row is not counted (the reward counts after each step)
    tr = make(n, speed_mps=v, trace_low_mps=lo, trace_high_mps=hi)
    m = episode_metrics(tr)
    assert m["trace_violation_s"] == pytest.approx(4.5, rel=1e-12)
    assert m["valid"] == 1.0
    assert episode_metrics(tr, MetricSettings(trace_budget_s=4.0))["valid"] == 0.0
    ms = suite_metrics([tr, make(n)], MetricSettings(trace_budget_s=4.0))  # invalid if any episode is
    assert ms["valid"] == 0.0 and ms["trace_violation_s"] == pytest.approx(4.5, rel=1e-12)


def test_reward_term_totals_are_hand_sums():
    """decel_error_sq_s, jerk_sq_s and rear_slip_excess_s of a scripted trace, each w x^2 dt by hand."""
    n, dt = 400, 0.02  # jerk over 0.1 s: lag 5 samples
    a = np.zeros(n)
    a[100:] = -2.0  # one step of -2 m/s^2 at sample 100
    pedal = np.where(np.arange(n) >= 100, 0.03, 0.0)
    ref = np.full(n, 1.5)  # the map asks 1.5 m/s^2, the car gives 2: error 0.5 while braking (300 samples)
    slip = np.where((np.arange(n) >= 200) & (np.arange(n) < 250), -0.25, 0.0)  # 0.15 beyond 0.10 for 1 s
    m = episode_metrics(make(n, dt, accel_mps2=a, pedal_travel_m=pedal, reference_decel_mps2=ref, slip_rr=slip))
    assert m["decel_error_sq_s"] == pytest.approx(300 * 0.5**2 * dt, rel=1e-12)
    # the step is seen by the 5 samples whose 0.1 s window spans it: jerk 2 / 0.1 = 20 m/s^3 each
    assert m["jerk_sq_s"] == pytest.approx(5 * 20.0**2 * dt, rel=1e-12)
    assert m["rear_slip_excess_s"] == pytest.approx(50 * 0.15 * dt, rel=1e-12)
    w = RewardWeights()
    m.update(energy_kwh=0.5, trace_violation_s=2.0)
    assert w.episode_return(m) == pytest.approx(-1800.0 - 2.0 * 300 * 0.25 * dt - 0.05 * 5 * 400 * dt
                                                - 100.0 * 50 * 0.15 * dt - 200.0, rel=1e-12)
    assert m["rear_adhesion_excess_s"] == 0.0  # no brake force in this trace


def test_economy_is_the_energy_account_over_distance():
    n = 500
    d, used = np.linspace(0.0, 5000.0, n), np.linspace(0.0, 3.6e6, n)  # 1 kWh over 5 km
    m = episode_metrics(make(n, distance_m=d, energy_consumed_j=used, soc_percent=np.linspace(80.0, 10.0, n)))
    assert m["energy_kwh"] == pytest.approx(1.0, rel=1e-12)
    assert m["consumption_kwh_per_100km"] == pytest.approx(20.0, rel=1e-12)  # whatever the SOC did
    # usable energy (90 - 10) % of 400 V x 10 Ah = 3.2 kWh at 20 kWh/100 km: 16 km
    assert m["range_km"] == pytest.approx(16.0, rel=1e-12)


def test_economy_edge_cases_and_json():
    m = episode_metrics(make(100, energy_consumed_j=np.linspace(0.0, -1e4, 100), distance_m=np.linspace(0, 100, 100)))
    assert m["range_km"] == math.inf and m["consumption_kwh_per_100km"] < 0.0
    m = episode_metrics(make(100))  # at rest, no distance
    assert math.isnan(m["consumption_kwh_per_100km"])
    safe = json_safe(m)
    assert safe["range_km"] is None and safe["consumption_kwh_per_100km"] is None
    json.dumps(safe, allow_nan=False)
    undefined = {"consumption_kwh_per_100km", "range_km", "step_in_gain_mps2_per_m"}
    assert all(math.isfinite(v) for k, v in m.items() if k not in undefined)


# ------------------------------------------------------------------------------------------ pooling
def test_suite_pools_energies_counts_and_economy():
    a = stop_trace(v0=20.0, regen_fraction=0.4)
    b = stop_trace(v0=12.0, a=3.0, regen_fraction=0.2, efficiency=0.9)
    n = 400
    c = make(n, distance_m=np.linspace(0, 3000.0, n), energy_consumed_j=np.linspace(0.0, 2e6, n),
             slip_rl=np.where(np.arange(n) % 100 < 10, -0.2, 0.0))
    ma, mb, mc = (episode_metrics(x) for x in (a, b, c))
    ms = suite_metrics([a, b, c])
    for k in ("regen_energy_kwh", "available_braking_energy_kwh", "distance_km", "time_above_slip_threshold_s",
              "abs_interventions", "n_brake_applications", "energy_kwh", "recovered_energy_kwh",
              "braking_reference_kwh", "trace_violation_s", "decel_error_sq_s", "jerk_sq_s", "rear_slip_excess_s"):
        assert ms[k] == pytest.approx(ma[k] + mb[k] + mc[k], rel=1e-12), k
    assert ms["abs_interventions"] == 4.0
    assert ms["recovered_share"] == pytest.approx(100 * (ma["recovered_energy_kwh"] + mb["recovered_energy_kwh"])
                                                  / (ma["braking_reference_kwh"] + mb["braking_reference_kwh"]),
                                                  rel=1e-12)
    assert ms["peak_rear_slip"] == max(ma["peak_rear_slip"], mb["peak_rear_slip"], mc["peak_rear_slip"])
    d_total = 1e3 * ms["distance_km"]
    assert ms["consumption_kwh_per_100km"] == pytest.approx(100 * (2e6 / 3.6e6) / (d_total / 1e3), rel=1e-12)
    usable_kwh = 0.8 * 400.0 * 10.0 / 1e3
    assert ms["range_km"] == pytest.approx(usable_kwh / (2e6 / 3.6e6) * d_total / 1e3, rel=1e-12)


def test_episode_equals_suite_of_one():
    tr = step_in_trace([(100, 300, 0.04, 2.0), (700, 300, 0.06, 3.0)])
    base = {k: getattr(tr, k) for k in TRACE_ARRAYS}
    rl = np.where((np.arange(1500) > 800) & (np.arange(1500) < 830), -0.2, 0.0)
    rich = make(1500, **{**base, "slip_rl": rl, "regen_wheel_torque_nm": 50.0 * base["pedal_travel_m"] * 1e2,
                         "brake_force_rear_n": 800.0 * base["pedal_travel_m"] * 1e2,
                         "brake_force_front_n": 1200.0 * base["pedal_travel_m"] * 1e2,
                         "reference_decel_mps2": 40.0 * base["pedal_travel_m"]})
    for tr in (rich, stop_trace(), make(50)):
        e, s = episode_metrics(tr), suite_metrics([tr])
        assert e.keys() == s.keys() == METRIC_UNITS.keys()
        for k in e:
            assert e[k] == s[k] or (math.isnan(e[k]) and math.isnan(s[k])), k


def test_metric_tables_cover_every_key():
    keys = set(episode_metrics(stop_trace()))
    assert keys == set(METRIC_UNITS) == set(METRIC_BETTER) and CONTEXT_METRICS <= keys
    assert set(METRIC_BETTER.values()) == {"higher", "lower"}


def test_long_episode_runs_vectorised():
    n = 180_000
    t = np.arange(n) * DT
    tr = make(n, accel_mps2=np.sin(t), pedal_travel_m=0.03 + 0.03 * np.sin(0.1 * t), speed_mps=10 + 5 * np.sin(t),
              regen_wheel_torque_nm=300 + 300 * np.sin(3 * t), slip_rl=-0.2 * np.sin(0.5 * t) ** 8,
              brake_force_rear_n=1e3, brake_force_front_n=2e3)
    m = episode_metrics(tr)
    assert m["n_brake_applications"] > 10 and m["abs_interventions"] > 10
    assert all(math.isfinite(v) for k, v in m.items() if k not in {"consumption_kwh_per_100km", "range_km"})


# ------------------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(("field", "value", "fragment"), [
    ("accel_mps2", np.r_[np.zeros(5), np.nan, np.zeros(4)], "non-finite"),
    ("soc_percent", np.r_[np.zeros(9), np.inf], "non-finite"),
    ("slip_rl", np.zeros(9), "length 9, expected 10"),
    ("pedal_travel_m", np.zeros((10, 2)), "shape (10, 2)"),
])
def test_invalid_arrays_name_the_field(field, value, fragment):
    arrays = {k: np.zeros(10) for k in TRACE_ARRAYS}
    arrays[field] = value
    with pytest.raises(ValueError, match=field) as e:
        Trace.from_arrays(DT, arrays, META)
    assert fragment in str(e.value)


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan])
def test_invalid_dt_names_the_field(dt):
    with pytest.raises(ValueError, match="dt_s"):
        make(10, dt=dt)


def test_invalid_length_meta_and_names():
    with pytest.raises(ValueError, match="speed_mps.*length T >= 2"):
        make(1)
    with pytest.raises(ValueError, match="soc_max_percent"):
        make(10, meta={"soc_max_percent": 5.0})
    with pytest.raises(ValueError, match="front_static_load_fraction"):
        make(10, meta={"front_static_load_fraction": 1.5})
    arrays = {k: np.zeros(10) for k in TRACE_ARRAYS if k != "slip_rr"}
    with pytest.raises(ValueError, match="slip_rr"):
        Trace.from_arrays(DT, {**arrays, "bogus": np.zeros(10)}, META)
    with pytest.raises(ValueError, match="traces"):
        suite_metrics([])


@pytest.mark.parametrize(("field", "value"), [("pedal_bins", 0), ("pedal_bins", 2.5), ("slip_threshold", -0.1),
                                               ("transition_window_s", math.nan),
                                               ("pedal_full_travel_m", 0.01)])
def test_invalid_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        MetricSettings(**{field: value})


def test_settings_change_the_metrics():
    tr = stop_trace()
    loose = episode_metrics(tr, MetricSettings(min_speed_mps=0.0, steady_pedal_rate_mps=10.0))
    assert loose["pedal_predictability"] > 0.0  # the sample at rest (decel 0) joins the constant-decel ones
