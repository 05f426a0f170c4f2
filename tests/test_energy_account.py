"""The emulated car's energy account (issue 8): every propulsion joule paid by the emulated powertrain, regen
under propulsion no gain, the books closed each step whatever limit binds, consumption that does not saturate
at the battery's SOC floor, and the reward's terms against hand calculations on scripted states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.evaluate import evaluate
from regen_env.core import EMULATED_DRIVELINE, car_setup
from regen_env.reward import RewardWeights, consumed_energy_j, jerk_lag, reward_env, trace_band
from regen_env.scenarios import Drive, window
from vehicle import cycles
from vehicle import kernels as K
from vehicle.chain import ChainParams, EmulationChain
from vehicle.driveline import load_driveline_preset
from vehicle.params import load_preset
from vehicle.plant import Plant
from vehicle.signals import CORNERS

RADIUS_M = 0.3168  # the SAAB's front rolling radius (preset)


@pytest.fixture(scope="module")
def car():
    return load_preset("saab-93-ehb")


def signals(v_mps=15.0, t_engine_nm=0.0, w_engine=250.0):
    s = {"vehicle_speed_mps": v_mps, "oem_pressure_front_pa": 0.0, "oem_pressure_rear_pa": 0.0,
         "engine_torque_nm": t_engine_nm, "engine_speed_rad_s": w_engine}
    s.update({f"wheel_speed_{c}_rad_s": v_mps / RADIUS_M for c in CORNERS})
    return s


def closure(acc: dict) -> tuple[float, float]:
    """(what the motors and auxiliaries asked of the battery, what the battery account booked for it)."""
    asked = acc["motor_electrical"] + acc["inverter_loss"] + acc["auxiliary"]
    booked = acc["battery_out"] - acc["battery_in"] + acc["battery_unserved"] - acc["charge_refused"]
    return float(asked[0]), float(booked[0])


def test_regen_under_propulsion_nets_against_the_drive_and_the_ehb_brakes_by_it(car):
    """Engine propelling with 600 Nm at the wheels, regen request 250 Nm: the emulated motor (booked as an
    electric car's, hybrid_share 1) gives 600 - 250 Nm of drive, nothing charges, and the EHB brakes the real
    car by the 250 Nm, so the real car's wheels get what the emulated car's get."""
    dl = load_driveline_preset(EMULATED_DRIVELINE)
    free = ChainParams(hybrid_share=1.0, auxiliary_power_w=0.0, regen_rise_limit_nm_per_s=0.0)  # one period
    ch = EmulationChain(car, dl, free)
    w_w = 15.0 / RADIUS_M
    t_engine = 600.0 * w_w / 250.0  # Eq 4.3: wheel torque = engine power / wheel speed
    mu = ch.outputs()["chain_mu_ehb_fl"][0]
    p = ch.step(signals(t_engine_nm=t_engine), regen_request_nm=[[250.0]])
    out, acc = ch.outputs(), ch.energy_accounts_j()
    assert out["motor0_wheel_torque_nm"][0] == pytest.approx(350.0, rel=1e-9)
    assert out["motor0_regen_wheel_torque_nm"][0] == pytest.approx(250.0, rel=1e-9)
    gain = math.pi * 0.04128**2 / 4 * 2 * 0.137  # Eq 3.1: n A m r of the front caliper
    assert p[0, 0] * gain * mu == pytest.approx(125.0, rel=1e-9) and p[0, 1] == pytest.approx(p[0, 0])
    assert acc["battery_in"][0] == 0.0 and acc["battery_out"][0] > 0.0
    # the same drive without the request draws more; with it, the difference is the 250 Nm of drive not given
    ref = EmulationChain(car, dl, free)
    ref.step(signals(t_engine_nm=t_engine), regen_request_nm=[[0.0]])
    assert ref.energy_accounts_j()["battery_out"][0] > acc["battery_out"][0]
    assert ref.outputs()["motor0_wheel_torque_nm"][0] == pytest.approx(600.0, rel=1e-9)


def test_the_engines_share_is_booked_at_the_stated_efficiency(car):
    """hybrid_share 0.3: the motor gives 30 % of the wheel propulsion; the engine's 70 % is booked as battery
    energy at booked_propulsion_efficiency, so the account still pays every propulsion joule."""
    dl = load_driveline_preset(EMULATED_DRIVELINE)
    ch = EmulationChain(car, dl, ChainParams(hybrid_share=0.3, auxiliary_power_w=0.0,
                                             booked_propulsion_efficiency=0.8))
    w_w = 15.0 / RADIUS_M
    n = 50
    for _ in range(n):
        ch.step(signals(t_engine_nm=400.0 * w_w / 250.0), regen_request_nm=[[0.0]])
    out, acc = ch.outputs(), ch.energy_accounts_j()
    assert out["motor0_wheel_torque_nm"][0] == pytest.approx(0.3 * 400.0, rel=1e-9)
    wheel_j = 0.7 * 400.0 * w_w * ch.dt_s * n
    assert acc["propulsion_booked_wheel"][0] == pytest.approx(wheel_j, rel=1e-9)
    assert acc["propulsion_booked"][0] == pytest.approx(wheel_j / 0.8, rel=1e-9)


def test_accounts_close_each_step_whatever_limit_binds(car):
    """The hybrid's small pack (40-60 % SOC) started at 40.3 %: propulsion drains it to its floor within
    seconds, then the motor cannot drive and the propulsion and auxiliaries are booked; then heavy regen. Each
    step the battery account books exactly what motors and auxiliaries asked, and consumption never stalls."""
    dl = load_driveline_preset("default")
    ch = EmulationChain(car, dl, ChainParams(hybrid_share=1.0, auxiliary_power_w=300.0))
    ch.reset(initial_soc_percent=40.3)
    w_w = 20.0 / RADIUS_M
    cs = ch.state[0:1]
    bev = False
    consumed, floor_seen = [], False
    for k in range(1500):
        if k < 1000:
            s, req = signals(v_mps=20.0, t_engine_nm=1000.0 * w_w / 300.0, w_engine=300.0), 0.0
        else:
            s, req = signals(v_mps=20.0), 3000.0  # beyond the motor's regen limit
        ch.step(s, regen_request_nm=[[req]])
        asked, booked = closure(ch.energy_accounts_j())
        assert booked == pytest.approx(asked, rel=1e-9, abs=1e-6), k
        consumed.append(float(consumed_energy_j(np.zeros(1, K.STATE_DTYPE)[0], cs[0], bev)))
        floor_seen |= ch.battery_state["soc_percent"][0] <= dl.battery.soc_min_percent + 1e-9
    acc = ch.energy_accounts_j()
    assert floor_seen and acc["propulsion_booked"][0] > 0.0 and acc["battery_unserved"][0] > 0.0
    d = np.diff(consumed)
    assert np.all(d[:999] > 0.0)  # every propelling step costs, at the floor too
    assert np.all(d[1000:] < 0.0)  # regen charges again once it comes


def test_consumption_does_not_saturate_at_the_soc_floor(car):
    """Issue 8's saturation: with the thesis's 2.8 kWh hybrid pack and every propulsion joule electric, the
    floor is reached within minutes; the account still books what the car uses, within the booked efficiency's
    difference from the motor's own (0.85 vs ~0.9), of what the big pack reports."""
    drive = [Drive(window(cycles.load_cycle("wltc3b"), 0.0, 600.0))]
    small = car_setup("saab-93-ehb", driveline="default", chain=ChainParams(hybrid_share=1.0))
    ev_small = evaluate(["no-regen"], drive, small)
    ev_big = evaluate(["no-regen"], drive, "saab-93-ehb")
    tr = ev_small.traces["no-regen"][0]
    assert tr.soc_percent.min() <= 40.0 + 1e-6  # it did reach the floor
    c_small, c_big = (e.summary[0]["consumption_kwh_per_100km"] for e in (ev_small, ev_big))
    assert c_big > 8.0
    assert c_small == pytest.approx(c_big, rel=0.10)


# ------------------------------------------------------------------------------------------ reward terms
def _one_env(car):
    """A plant kernel record with no road load and a reference map of zero (gain 0), one env's state and chain
    records, so each term's expected value is a hand calculation."""
    plant = Plant(car)
    plant.reset(cycles.stop(v0_mps=10.0, decel_mps2=2.0, dt_s=0.1))
    kp = plant.kp.copy()
    kp["c_roll"], kp["half_rho_cda"] = 0.0, 0.0
    state = np.zeros(1, K.STATE_DTYPE)
    cs = np.zeros(1, K.CHAIN_STATE_DTYPE)
    return plant, kp, state, cs


def _reward(plant, kp, state, cs, w, period, prev_e, prev_a, band, step):
    terms, out_band, reward = np.zeros((1, 4)), np.zeros((1, 2)), np.zeros(1)
    reward_env(0, state, kp, cs, False, w.as_array(), period, np.zeros(1, np.int64), np.zeros((1, 2)),
               np.array([1.0]), np.array([2], np.int64), plant._tables[0], plant._tables[1], prev_e, prev_a,
               band, step, terms, out_band, reward)
    return terms[0].copy(), reward[0]


def test_each_reward_term_is_its_weight_times_a_hand_integral(car):
    """Scripted states, period 0.02 s (jerk over 5 periods = 0.1 s): a 5 kJ draw, a deceleration of 3 m/s^2
    against a reference of 0 while braking, an acceleration step of 1.5 m/s^2, rear slip 0.25 (0.15 beyond
    0.10) and a speed 3 km/h below the band: each term is w x^2 dt (or w x dt) by hand."""
    plant, kp, state, cs = _one_env(car)
    w = RewardWeights(energy_per_kj=1.5, decel_error_per_mps2_sq_s=2.0, jerk_per_mps3_sq_s=0.05, slip_per_s=80.0,
                      trace_per_s=100.0, reference_gain=0.0)
    period = 0.02
    lag = jerk_lag(period)
    assert lag == 5
    prev_e, prev_a = np.zeros(1), np.zeros((1, lag))
    band = np.full((2, 1, 2), 10.0)
    band[0], band[1] = 10.0, 12.0  # the band: 10..12 m/s
    state["v"], state["a"], state["pedal"] = 11.0, 0.0, 0.0
    cs["acc_j"][0, K.A_BATTERY_OUT] = 5000.0
    terms, r = _reward(plant, kp, state, cs, w, period, prev_e, prev_a, band, 0)
    assert terms == pytest.approx([-1.5 * 5.0, 0.0, 0.0, 0.0], abs=1e-12)
    # braking at 3 m/s^2 (pedal 30 mm, reference 0): error 3; the step from 0 to -3 is jerk 3 / 0.1 s = 30
    state["a"], state["pedal"] = -3.0, 0.03
    terms, r = _reward(plant, kp, state, cs, w, period, prev_e, prev_a, band, 1)
    assert terms[0] == 0.0  # nothing drawn since
    assert terms[1] == pytest.approx(2.0 * 3.0**2 * period + 0.05 * 30.0**2 * period, rel=1e-12)
    # held: the 0.1 s window (a(t) - a(t - 0.1 s)) spans the step for 4 more periods, 5 in all
    for step in (2, 3, 4, 5):
        terms, _ = _reward(plant, kp, state, cs, w, period, prev_e, prev_a, band, step)
        assert terms[1] == pytest.approx(2.0 * 9.0 * period + 0.05 * 900.0 * period, rel=1e-12)
    # then only the error remains; rear slip 0.25 on the right rear wheel, speed 9.2 m/s: below the band
    state["slip"][0, 3], state["v"] = -0.25, 9.2
    terms, r = _reward(plant, kp, state, cs, w, period, prev_e, prev_a, band, 6)
    assert terms[1] == pytest.approx(2.0 * 9.0 * period, rel=1e-12)
    assert terms[2] == pytest.approx(80.0 * 0.15 * period, rel=1e-12)
    assert terms[3] == pytest.approx(100.0 * period, rel=1e-12)
    assert r == pytest.approx(terms[0] - terms[1] - terms[2] - terms[3], rel=1e-12)


def test_trace_band_is_the_wltp_tolerance():
    """+-2 km/h around the lowest and highest point of the trace within +-1 s (UN GTR 15)."""
    v = np.array([0.0, 0.0, 5.0, 10.0, 10.0, 10.0, 4.0, 4.0])  # 1 s samples
    lo, hi = trace_band(v, 1.0)
    tol = 2.0 / 3.6
    assert lo == pytest.approx(np.array([0, 0, 0, 5, 10, 4, 4, 4]) - tol)
    assert hi == pytest.approx(np.array([0, 5, 10, 10, 10, 10, 10, 4]) + tol)
    lo, hi = trace_band(np.linspace(0.0, 10.0, 101), 0.1)  # a ramp: the band is +-1 s of it, +-2 km/h
    assert lo[50] == pytest.approx(4.0 - tol) and hi[50] == pytest.approx(6.0 + tol)
