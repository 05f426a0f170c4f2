"""Electric driveline models (vehicle.driveline): motor envelope and electrics, thermal network, inverter,
battery, economy, parameter validation, robustness and batch equivalence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vehicle import driveline as D
from vehicle.params import ParameterError, preset_names


@pytest.fixture(scope="module")
def dl() -> D.DrivelineParams:
    return D.load_driveline_preset("default")


def chain_step(motor: D.Motor, pe: D.PowerElectronics, battery: D.Battery, torque_request_nm, speed_rad_s,
               ambient_c, dt_s):
    """One pass of the thesis chain: battery limits -> motor controller saturation -> electrics -> inverter ->
    battery -> motor heat. Torque requests are relative to the direction of rotation (> 0 motoring)."""
    bs = battery.state
    drive_w, regen_w = pe.motor_power_limits_w(bs["discharge_power_limit_w"], bs["charge_power_limit_w"])
    v_sup = bs["open_circuit_voltage_v"].copy()
    lim = motor.limits(speed_rad_s, v_sup, drive_w, regen_w)
    t_dir = np.clip(torque_request_nm, -lim["max_regen_torque_nm"], lim["max_drive_torque_nm"])
    torque = np.where(np.asarray(speed_rad_s) >= 0.0, t_dir, -t_dir)
    el = motor.electrical(torque, speed_rad_s, v_sup)
    p_bat = pe.battery_power_w(el["electrical_power_w"])
    battery.step(p_bat, dt_s)
    motor.thermal_step(el["current_a"], ambient_c, dt_s)
    return lim, el, p_bat


# ------------------------------------------------------------------------------------------ preset
def test_preset_loads_and_plant_presets_unaffected(dl):
    assert D.driveline_preset_names() == ["default", "emulated-ev"]
    assert "default" not in preset_names() and "driveline" not in preset_names()
    assert dl.n_envs == 1
    m = dl.motor
    assert m.torque_constant_nm_per_a * m.rated_current_a == pytest.approx(207.0, rel=0.01)
    assert m.power_limit_w == 60000.0
    assert all(key.split(".")[0] in D.SECTIONS for key in dl.sources)


# ------------------------------------------------------------------------------------ motor envelope
@pytest.mark.parametrize("power_limited", [False, True])
def test_field_weakening_envelope(dl, power_limited):
    p = dl.motor if power_limited else dl.replace(**{"motor.power_limit_w": 1e6}).motor
    k, r, i_r = p.torque_constant_nm_per_a, p.winding_resistance_ohm, p.rated_current_a
    v = 350.0
    e_peak = v - i_r * r
    w = np.linspace(0.0, p.max_speed_rad_s, 400)
    m = D.Motor(p, len(w))
    lim = m.limits(w, v)
    t_peak = k * i_r
    power = e_peak * i_r if not power_limited else p.power_limit_w
    corner = min(e_peak / k, power / t_peak)
    below, above = w <= corner * 0.999, w >= corner * 1.001
    np.testing.assert_allclose(lim["max_drive_torque_nm"][below], t_peak, rtol=1e-9)
    np.testing.assert_allclose(lim["max_drive_torque_nm"][above] * w[above], power, rtol=0.03)
    np.testing.assert_allclose(lim["base_speed_rad_s"], e_peak / k)
    base = w > e_peak / k
    np.testing.assert_allclose(lim["field_factor"][~base], 1.0)
    np.testing.assert_allclose(lim["field_factor"][base], e_peak / (k * w[base]), rtol=1e-12)
    assert np.all(np.diff(lim["max_drive_torque_nm"]) <= 1e-9)  # never rises with speed
    # the torque at the envelope needs no more than the supply voltage (Eq 3.16)
    el = m.electrical(lim["max_drive_torque_nm"], w, v)
    assert np.all(el["voltage_v"] <= v + 1e-9)
    # past the maximum speed: no torque
    over = D.Motor(p, 1).limits(p.max_speed_rad_s * 1.01, v)
    assert over["max_drive_torque_nm"][0] == 0.0 and over["regen_limit"][0] == D.LIMIT_SPEED


def test_power_balance_of_electrics(dl):
    m = D.Motor(dl.motor, 4)
    el = m.electrical([150.0, -150.0, 40.0, -40.0], [100.0, 100.0, 900.0, 900.0], 350.0)
    np.testing.assert_allclose(el["electrical_power_w"], el["mechanical_power_w"] + el["copper_loss_w"], rtol=1e-12)
    assert el["current_a"][0] > 0 and el["current_a"][1] < 0  # Eq 4.1 sign: braking torque, negative current
    # by hand: I = T / (k_f k), V = k_f k omega + I R; k_f = 1 below base speed, E_peak / (k omega) above it,
    # E_peak = V_supply - I_rated R (4.5): 100 rad/s is below the ~297 rad/s base speed, 900 rad/s above
    p = dl.motor
    k, r = p.torque_constant_nm_per_a, p.winding_resistance_ohm
    e_peak = 350.0 - p.rated_current_a * r
    w = np.array([100.0, 100.0, 900.0, 900.0])
    kf = np.where(k * w > e_peak, e_peak / (k * w), 1.0)
    assert kf[2] == pytest.approx(0.3303, abs=1e-4)
    current = np.array([150.0, -150.0, 40.0, -40.0]) / (kf * k)
    np.testing.assert_allclose(el["field_factor"], kf, rtol=1e-12)
    np.testing.assert_allclose(el["current_a"], current, rtol=1e-12)
    np.testing.assert_allclose(el["voltage_v"], kf * k * w + current * r, rtol=1e-12)
    assert el["regenerating"].tolist() == [0, 1, 0, 1]


# ------------------------------------------------------------------------------------------ regen
def test_regen_current_negative_and_v0_limit(dl):
    p = dl.motor
    k, r = p.torque_constant_nm_per_a, p.winding_resistance_ohm
    w = 3.0  # low speed: E/R is below the rated current, so the V = 0 condition binds
    m = D.Motor(p, 1)
    lim = m.limits(w, 350.0)
    e = k * w
    assert lim["regen_limit"][0] == D.LIMIT_VOLTAGE
    assert lim["regen_current_limit_a"][0] == pytest.approx(e / r, rel=1e-12)
    assert lim["max_regen_torque_nm"][0] == pytest.approx(k * e / r, rel=1e-12)
    t_max = lim["max_regen_torque_nm"][0]
    at = m.electrical(-t_max, w, 350.0)
    assert at["current_a"][0] == pytest.approx(-e / r, rel=1e-12)
    assert abs(at["voltage_v"][0]) < 1e-9  # the maximum regen current is reached at V = 0 (Eq 3.11)
    half = m.electrical(-0.5 * t_max, w, 350.0)
    assert half["current_a"][0] < 0 and half["voltage_v"][0] > 0 and half["electrical_power_w"][0] < 0
    assert half["regenerating"][0] == 1
    # beyond the limit the terminal voltage turns negative: braking, but energy is drawn from the battery
    plug = m.electrical(-1.5 * t_max, w, 350.0)
    assert plug["current_a"][0] < 0 and plug["voltage_v"][0] < 0
    assert plug["electrical_power_w"][0] > 0 and plug["regenerating"][0] == 0
    pe = D.PowerElectronics(dl.power_electronics, 1)
    eta = dl.power_electronics.efficiency
    # plugging draws from the battery (P / eta), the half-limit regen charges it (P eta), thesis 4.6.3
    assert pe.battery_power_w(plug["electrical_power_w"])[0] == pytest.approx(plug["electrical_power_w"][0] / eta)
    assert pe.battery_power_w(half["electrical_power_w"])[0] == pytest.approx(half["electrical_power_w"][0] * eta)
    bat = D.Battery(dl.battery, 1)
    soc0 = bat.soc_percent[0]
    bat.step(pe.battery_power_w(plug["electrical_power_w"]), 1.0)
    assert bat.state["current_a"][0] > 0 and bat.soc_percent[0] < soc0
    # standstill: no regen torque at all
    assert D.Motor(p, 1).limits(0.0, 350.0)["max_regen_torque_nm"][0] == 0.0


def test_inverter_efficiency_both_directions(dl):
    pe = D.PowerElectronics(dl.power_electronics.__class__(efficiency=0.9), 3)
    np.testing.assert_allclose(pe.battery_power_w([9000.0, -9000.0, 0.0]), [10000.0, -8100.0, 0.0])
    drive, regen = pe.motor_power_limits_w([10000.0] * 3, [8100.0] * 3)
    np.testing.assert_allclose(drive, 9000.0)
    np.testing.assert_allclose(regen, 9000.0)


def test_battery_limits_fed_back_to_motor(dl):
    """Full regen at speed: the torque is cut so that the battery sees its charge-current limit, no more."""
    m, pe, bat = D.Motor(dl.motor, 1), D.PowerElectronics(dl.power_electronics, 1), D.Battery(dl.battery, 1)
    i_chg = bat.state["charge_current_limit_a"][0]
    lim, el, p_bat = chain_step(m, pe, bat, -1000.0, 500.0, 20.0, 0.01)
    assert lim["regen_limit"][0] == D.LIMIT_BATTERY
    assert bat.state["current_a"][0] == pytest.approx(-i_chg, rel=2e-3)
    assert bat.state["current_a"][0] >= -i_chg - 1e-9
    assert el["regenerating"][0] == 1
    lim, el, p_bat = chain_step(m, pe, bat, 1000.0, 500.0, 20.0, 0.01)
    assert bat.state["delivered_power_w"][0] == pytest.approx(p_bat[0], rel=2e-3)


# ------------------------------------------------------------------------------------------ battery
def _ocv_integral(bat: D.Battery, s_from: float, s_to: float) -> float:
    """Exact integral of the pack OCV over SOC (V %) of the piecewise-linear table."""
    grid = np.union1d(bat.soc_table_percent, [s_from, s_to])
    grid = grid[(grid >= min(s_from, s_to)) & (grid <= max(s_from, s_to))]
    return float(np.trapezoid(bat.ocv_v(grid), grid)) * (1.0 if s_to >= s_from else -1.0)


@pytest.mark.parametrize("power_w", [30000.0, -20000.0])
def test_battery_energy_conservation(dl, power_w):
    p = dl.replace(**{"battery.soc_min_percent": 5.0, "battery.soc_max_percent": 95.0,
                      "battery.capacity_fade_per_cycle": 0.0}).battery
    soc0 = 80.0 if power_w > 0 else 20.0
    bat = D.Battery(p, 1, initial_soc_percent=soc0, dt_s=1.0)
    i2_sum = 0.0
    for _ in range(150):
        bat.step(power_w, 1.0)
        i2_sum += float(bat.state["current_a"][0]) ** 2
    s = bat.state[0]
    assert abs(s["soc_percent"] - soc0) > 20.0  # a long swing through the curve
    q_as = p.capacity_ah * 3600.0
    chem_expected = q_as / 100.0 * _ocv_integral(bat, s["soc_percent"], soc0)  # delta SOC * Q * OCV
    assert s["chemical_energy_j"] == pytest.approx(chem_expected, rel=0.005)
    assert s["terminal_energy_j"] == pytest.approx(s["chemical_energy_j"] - s["resistive_loss_j"], rel=1e-10)
    assert s["terminal_energy_j"] == pytest.approx(power_w * 150.0, rel=1e-3)  # the request was met
    # the loss is I^2 R dt summed over the steps' currents (and a real share of the energy: R is not lost)
    assert s["resistive_loss_j"] == pytest.approx(p.internal_resistance_ohm * i2_sum * 1.0, rel=1e-9)
    assert s["resistive_loss_j"] > 1e-3 * abs(power_w) * 150.0


@pytest.mark.parametrize("temperature_c", [0.0, 25.0, 40.0])
def test_battery_resistance_follows_arrhenius(dl, temperature_c):
    """V = OCV - I R(T) with R(T) = R_ref exp(Ea / R_gas (1/T - 1/T_ref)) (T in K): 30 kJ/mol makes the
    resistance 3.0 times R_ref at 0 degC for T_ref 25 degC; the pack held at temperature_c (no heat flow)."""
    ea, t_ref, r_ref = 30000.0, 25.0, 0.1
    p = dl.replace(**{"battery.resistance_activation_energy_j_per_mol": ea, "battery.internal_resistance_ohm": r_ref,
                      "battery.resistance_reference_temperature_c": t_ref, "battery.heat_capacity_j_per_k": 1e7,
                      "battery.thermal_conductance_w_per_k": 0.0, "battery.capacity_fade_per_cycle": 0.0}).battery
    bat = D.Battery(p, 1, initial_soc_percent=60.0, dt_s=0.01, initial_temperature_c=temperature_c)
    r_expected = r_ref * math.exp(ea / 8.314462618 * (1.0 / (temperature_c + 273.15) - 1.0 / (t_ref + 273.15)))
    ocv0 = float(bat.state["open_circuit_voltage_v"][0])
    bat.step(20000.0, 0.01, ambient_temperature_c=temperature_c)
    s = bat.state[0]
    ocv_mean = 0.5 * (ocv0 + float(bat.ocv_v(s["soc_percent"])[0]))
    assert (ocv_mean - s["terminal_voltage_v"]) / s["current_a"] == pytest.approx(r_expected, rel=1e-6)
    assert s["terminal_voltage_v"] * s["current_a"] == pytest.approx(20000.0, rel=1e-5)  # met (OCV step mean)
    if temperature_c == 0.0:
        assert r_expected / r_ref == pytest.approx(3.03, abs=0.01)


def test_battery_temperature_lumped_heat_balance(dl):
    """C dT/dt = I^2 R - G (T - T_amb) at constant current (R constant): T(t) = T_inf + (T_0 - T_inf)
    exp(-G t / C), T_inf = T_amb + I^2 R / G; and with G = 0 the heat I^2 R t all stays, T rises by it / C.
    A flat OCV keeps the current of a constant power request constant."""
    p = dl.replace(**{"battery.ocv_vs_soc_cell_v": [[0.0, 3.7], [100.0, 3.7]], "battery.capacity_ah": 500.0,
                      "battery.heat_capacity_j_per_k": 2.0e4, "battery.thermal_conductance_w_per_k": 10.0,
                      "battery.resistance_activation_energy_j_per_mol": 0.0, "battery.soc_min_percent": 0.0,
                      "battery.capacity_fade_per_cycle": 0.0}).battery
    adiabatic = dataclasses.replace(p, thermal_conductance_w_per_k=0.0)
    bat = D.Battery(p, 1, initial_soc_percent=90.0, dt_s=0.5, initial_temperature_c=30.0)
    amb, t_end = 10.0, 1800.0
    heat = 0.0
    for _ in range(int(t_end / 0.5)):
        bat.step(15000.0, 0.5, ambient_temperature_c=amb)
        heat += float(bat.state["current_a"][0]) ** 2 * p.internal_resistance_ohm * 0.5
    i_mean_sq = heat / (p.internal_resistance_ohm * t_end)
    t_inf = amb + i_mean_sq * p.internal_resistance_ohm / 10.0
    expected = t_inf + (30.0 - t_inf) * math.exp(-10.0 * t_end / 2.0e4)
    assert bat.state["current_a"][0] == pytest.approx(math.sqrt(i_mean_sq), rel=1e-12)  # constant throughout
    assert bat.state["temperature_c"][0] == pytest.approx(expected, abs=1e-9)
    assert bat.state["resistive_loss_j"][0] == pytest.approx(heat, rel=1e-9)
    b2 = D.Battery(adiabatic, 1, initial_soc_percent=90.0, dt_s=0.5, initial_temperature_c=30.0)
    for _ in range(int(t_end / 0.5)):
        b2.step(15000.0, 0.5, ambient_temperature_c=amb)
    assert b2.state["temperature_c"][0] == pytest.approx(30.0 + b2.state["resistive_loss_j"][0] / 2.0e4, rel=1e-9)


def test_battery_polarisation_builds_and_relaxes_as_a_first_order_rc(dl):
    """Thevenin RC branch: under a steady current the terminal voltage settles at OCV - I (R + R1); when the
    current stops the voltage recovers as OCV - V1(0) exp(-t / tau) (flat OCV, no temperature dependence);
    the energy account still closes (terminal = chemical - loss)."""
    r1, tau = 0.04, 20.0
    p = dl.replace(**{"battery.ocv_vs_soc_cell_v": [[0.0, 3.7], [100.0, 3.7]], "battery.capacity_ah": 500.0,
                      "battery.polarisation_resistance_ohm": r1, "battery.polarisation_time_constant_s": tau,
                      "battery.capacity_fade_per_cycle": 0.0}).battery
    bat = D.Battery(p, 1, initial_soc_percent=60.0, dt_s=0.1)
    ocv = float(bat.ocv_v(60.0)[0])
    for _ in range(int(15 * tau / 0.1)):
        bat.step(20000.0, 0.1)
    s = bat.state[0]
    assert s["terminal_voltage_v"] == pytest.approx(ocv - s["current_a"] * (p.internal_resistance_ohm + r1), abs=1e-6)
    assert s["polarisation_voltage_v"] == pytest.approx(s["current_a"] * r1, rel=1e-6)
    assert s["terminal_energy_j"] == pytest.approx(s["chemical_energy_j"] - s["resistive_loss_j"], rel=1e-10)
    v1_0 = float(s["polarisation_voltage_v"])
    for k in range(1, 101):
        bat.step(0.0, 0.1)
        assert bat.state["current_a"][0] == 0.0
        assert bat.state["polarisation_voltage_v"][0] == pytest.approx(v1_0 * math.exp(-0.1 * k / tau), rel=1e-9)
    # the step's terminal voltage is OCV minus V1's mean over the step: the exact integral of the decay
    v1_prev = v1_0 * math.exp(-0.1 * 99 / tau)
    assert bat.state["terminal_voltage_v"][0] == pytest.approx(ocv - v1_prev * tau / 0.1 * (1 - math.exp(-0.1 / tau)),
                                                               abs=1e-9)


@pytest.mark.parametrize(("soc", "temperature_c", "share"), [(60.0, 25.0, 1.0), (85.0, 25.0, 0.5), (94.0, 25.0, 0.0),
                                                             (60.0, 0.0, 0.6), (85.0, 0.0, 0.3), (60.0, -20.0, 0.0)])
def test_charge_limit_derates_at_high_soc_and_in_the_cold(dl, soc, temperature_c, share):
    """The charge current limit is the C-rate limit times (soc_max - SOC) / (soc_max - start) above the
    start SOC, times 1 - k (T_onset - T) below the onset temperature (floored at 0): start 76 %, soc_max 94 %,
    onset 10 degC, k 0.04 /K; the discharge limit is untouched."""
    p = dl.replace(**{"battery.soc_max_percent": 94.0, "battery.soc_min_percent": 5.0,
                      "battery.charge_derate_start_soc_percent": 76.0, "battery.charge_derate_per_k": 0.04,
                      "battery.charge_derate_below_temperature_c": 10.0}).battery
    bat = D.Battery(p, 1, initial_soc_percent=soc, dt_s=1.0, initial_temperature_c=temperature_c)
    nominal = D.Battery(dataclasses.replace(p, charge_derate_per_k=0.0, charge_derate_start_soc_percent=100.0), 1,
                        initial_soc_percent=soc, dt_s=1.0, initial_temperature_c=temperature_c)
    c_rate_a = p.max_charge_c_rate_per_h * p.capacity_ah
    window_a = (94.0 - soc) * 36.0 * p.capacity_ah / 1.0
    assert bat.state["charge_current_limit_a"][0] == pytest.approx(min(c_rate_a * share, window_a), abs=1e-9)
    assert nominal.state["charge_current_limit_a"][0] == pytest.approx(min(c_rate_a, window_a), abs=1e-9)
    assert bat.state["discharge_current_limit_a"][0] == nominal.state["discharge_current_limit_a"][0]
    bat.step(-1e6, 1.0, ambient_temperature_c=temperature_c)  # a regen beyond every limit takes the derated one
    assert -bat.state["current_a"][0] == pytest.approx(min(c_rate_a * share, window_a), rel=1e-9, abs=1e-9)


def test_battery_temperature_input_refused(dl):
    bat = D.Battery(dl.battery, 1)
    before = bat.state.copy()
    with pytest.raises(ParameterError, match=r"ambient_temperature_c = \[nan\]: expected degC in \[-60, 150\]"):
        bat.step(1000.0, 0.1, ambient_temperature_c=float("nan"))
    assert bat.state.tobytes() == before.tobytes()  # refused before any state changed
    with pytest.raises(ParameterError, match="initial_temperature_c"):
        D.Battery(dl.battery, 1, initial_temperature_c=400.0)


def test_c_rate_limits(dl):
    p = dl.replace(**{"battery.soc_min_percent": 0.0, "battery.soc_max_percent": 100.0}).battery
    bat = D.Battery(p, 2, dt_s=0.01)
    bat.step([1e6, -1e6], 0.01)
    q = p.capacity_ah
    cur = bat.state["current_a"]
    assert cur[0] == pytest.approx(p.max_discharge_c_rate_per_h * q, rel=1e-12)
    assert cur[1] == pytest.approx(-p.max_charge_c_rate_per_h * q, rel=1e-12)
    # the reported power limits are what the limits allow at the terminals
    bat2 = D.Battery(p, 2, dt_s=0.01)
    lim = bat2.state[["discharge_power_limit_w", "charge_power_limit_w"]].copy()
    bat2.step([lim["discharge_power_limit_w"][0], -lim["charge_power_limit_w"][1]], 0.01)
    np.testing.assert_allclose(np.abs(bat2.state["current_a"]), np.abs(cur), rtol=1e-3)


def test_soc_window_edges(dl):
    p = dl.battery
    lo, hi = p.soc_min_percent, p.soc_max_percent
    bat = D.Battery(p, 2, initial_soc_percent=[lo + 1e-3, hi - 1e-3], dt_s=1.0)
    bat.step([50000.0, -50000.0], 1.0)
    assert bat.soc_percent[0] == lo and bat.soc_percent[1] == hi  # stops at the edge, does not cross
    assert bat.state["discharge_current_limit_a"][0] == 0.0 and bat.state["charge_current_limit_a"][1] == 0.0
    bat.step([50000.0, -50000.0], 1.0)
    assert bat.state["current_a"].tolist() == [0.0, 0.0]
    assert bat.soc_percent.tolist() == [lo, hi]
    bat.step([-5000.0, 5000.0], 1.0)  # the other way is allowed
    assert bat.state["current_a"][0] < 0 and bat.state["current_a"][1] > 0
    assert lo < bat.soc_percent[0] < hi and lo < bat.soc_percent[1] < hi
    # outside the window: only the way back in
    out = D.Battery(p, 2, initial_soc_percent=[lo - 5.0, hi + 5.0])
    out.step([10000.0, -10000.0], 1.0)
    assert out.state["current_a"].tolist() == [0.0, 0.0]


def test_capacity_fade_linear_in_cycles(dl):
    fade = 1e-3
    p = dl.replace(**{"battery.soc_min_percent": 0.0, "battery.soc_max_percent": 100.0,
                      "battery.capacity_fade_per_cycle": fade}).battery
    bat = D.Battery(p, 1, initial_soc_percent=50.0, dt_s=60.0)
    efc, cap = [], []
    for j in range(400):
        bat.step(30000.0 if (j // 10) % 2 == 0 else -30000.0, 60.0)
        s = bat.state[0]
        assert s["equivalent_full_cycles"] == pytest.approx(s["throughput_ah"] / (2 * p.capacity_ah), rel=1e-12)
        efc.append(s["equivalent_full_cycles"])
        cap.append(s["capacity_ah"])
    efc, cap = np.array(efc), np.array(cap)
    assert efc[-1] > 15.0
    np.testing.assert_allclose(cap, p.capacity_ah * (1.0 - fade * efc), rtol=1e-12)
    slope, icpt = np.polyfit(efc, cap, 1)
    assert slope == pytest.approx(-fade * p.capacity_ah, rel=1e-9) and icpt == pytest.approx(p.capacity_ah)


# ------------------------------------------------------------------------------------------ economy
def test_economy_hand_example():
    # 10 % of a 10 Ah pack at 400 V = 0.4 kWh over 5 km -> 8 kWh/100 km; range 5 km / 10 % * 20 % = 10 km
    assert D.consumption_kwh_per_100km(5000.0, 50.0, 40.0, 400.0, 10.0) == pytest.approx(8.0)
    assert D.electric_range_m(5000.0, 50.0, 40.0, 60.0, 40.0) == pytest.approx(10000.0)
    # as written in thesis 4.10 with d in units of 100 km
    d = 5000.0 / 1e5
    assert D.consumption_kwh_per_100km(5000.0, 50.0, 40.0, 400.0, 10.0) == pytest.approx(
        (50.0 - 40.0) / (100000 * d) * (400.0 * 10.0))
    assert D.electric_range_m(5000.0, 50.0, 50.0, 60.0, 40.0) == math.inf
    assert D.consumption_kwh_per_100km(5000.0, 50.0, 55.0, 400.0, 10.0) < 0
    assert math.isnan(D.consumption_kwh_per_100km(0.0, 50.0, 40.0, 400.0, 10.0))
    r = D.electric_range_m([1000.0, 2000.0], [50.0, 50.0], [49.0, 50.0], 60.0, 40.0)
    assert r.tolist() == [20000.0, math.inf]


def test_battery_economy_method(dl):
    bat = D.Battery(dl.battery, 1)
    for _ in range(100):
        bat.step(20000.0, 1.0)
    dsoc = 50.0 - bat.soc_percent[0]
    rng, cons = bat.economy(2000.0)
    assert rng[0] == pytest.approx(2000.0 / dsoc * 20.0)
    assert cons[0] == pytest.approx(dsoc * bat.max_pack_voltage_v[0] * dl.battery.capacity_ah / 2000.0)


# ------------------------------------------------------------------------------------------ thermal
def _analytic_steady(p: D.MotorParams, q: float, ambient: float):
    gc, ga = p.coolant_conductance_w_per_k, p.ambient_conductance_w_per_k
    th = (q + gc * p.coolant_temperature_c + ga * ambient) / (gc + ga)
    gwr, grh = p.winding_rotor_conductance_w_per_k, p.rotor_housing_conductance_w_per_k
    g_eff = p.winding_housing_conductance_w_per_k + gwr * grh / (gwr + grh)
    tw = th + q / g_eff
    tr = (gwr * tw + grh * th) / (gwr + grh)
    return tw, tr, th


def test_motor_thermal_steady_state_and_energy(dl):
    p = dl.motor
    cur, amb = 100.0, 25.0
    q = cur**2 * p.winding_resistance_ohm
    tw, tr, th = _analytic_steady(p, q, amb)
    assert tw < p.winding_temperature_limit_c  # no derating in this case
    m = D.Motor(p, 2)
    c = np.array([p.winding_heat_capacity_j_per_k, p.rotor_heat_capacity_j_per_k, p.housing_heat_capacity_j_per_k])
    t0 = np.array([m.thermal[n][0] for n in ("winding_temperature_c", "rotor_temperature_c", "housing_temperature_c")])
    for _ in range(300):
        m.thermal_step(cur, amb, 100.0)
    s = m.thermal[0]
    np.testing.assert_allclose([s["winding_temperature_c"], s["rotor_temperature_c"], s["housing_temperature_c"]],
                               [tw, tr, th], atol=1e-3)
    stored = float(np.dot(c, [s["winding_temperature_c"], s["rotor_temperature_c"], s["housing_temperature_c"]] - t0))
    assert stored == pytest.approx(s["heat_generated_j"] - s["heat_to_coolant_j"] - s["heat_to_ambient_j"],
                                   rel=1e-6)
    one = D.Motor(p, 1)
    one.thermal_step(cur, amb, 1e9)  # backward Euler: one huge step lands on the steady state
    assert one.winding_temperature_c[0] == pytest.approx(tw, abs=1e-4)


def test_thermal_derating(dl):
    p = dl.motor
    lim_c, band, i_r = p.winding_temperature_limit_c, p.derating_band_k, p.rated_current_a
    temps = np.array([lim_c - 10.0, lim_c, lim_c + 0.25 * band, lim_c + 0.5 * band, lim_c + band, lim_c + 2 * band])
    m = D.Motor(p, len(temps), initial_temperature_c=temps)
    np.testing.assert_allclose(m.thermal_current_limit_a, [i_r, i_r, 0.75 * i_r, 0.5 * i_r, 0.0, 0.0], atol=1e-9)
    lim = m.limits(50.0, 350.0)
    k = p.torque_constant_nm_per_a
    np.testing.assert_allclose(lim["max_drive_torque_nm"], k * m.thermal_current_limit_a, atol=1e-9)
    assert lim["drive_limit"][2:].tolist() == [D.LIMIT_THERMAL] * 4
    # sustained peak current heats the winding past the limit and the allowed current falls
    hot = D.Motor(p, 1)
    limits = []
    for _ in range(120):
        hot.thermal_step(i_r, 25.0, 5.0)
        limits.append(hot.thermal_current_limit_a[0])
    assert hot.winding_temperature_c[0] > lim_c and limits[-1] < i_r and limits[0] == i_r
    assert np.all(np.diff(limits) <= 1e-12)


# ------------------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("section,name,value,expect", [
    ("motor", "torque_constant_nm_per_a", -1.0, "motor.torque_constant_nm_per_a = -1.0"),
    ("motor", "winding_resistance_ohm", float("nan"), "motor.winding_resistance_ohm"),
    ("motor", "rated_current_a", [100.0, 0.0], "motor.rated_current_a[1]"),
    ("motor", "coolant_conductance_w_per_k", 0.0, "motor.ambient_conductance_w_per_k"),
    ("power_electronics", "efficiency", 1.2, "power_electronics.efficiency = 1.2"),
    ("battery", "cells_in_series", 95.5, "battery.cells_in_series = 95.5"),
    ("battery", "soc_min_percent", 70.0, "battery.soc_min_percent = 70.0"),
    ("battery", "ocv_vs_soc_cell_v", [[5.0, 3.0], [100.0, 4.2]], "battery.ocv_vs_soc_cell_v"),
    ("battery", "ocv_vs_soc_cell_v", [[0.0, 4.0], [100.0, 3.0]], "battery.ocv_vs_soc_cell_v"),
    ("battery", "capacity_ah", "lots", "battery.capacity_ah = 'lots'"),
])
def test_bad_parameters_refused(dl, section, name, value, expect):
    overrides = {f"{section}.{name}": value}
    if name == "coolant_conductance_w_per_k":
        overrides["motor.ambient_conductance_w_per_k"] = 0.0
    with pytest.raises(ParameterError) as e:
        dl.replace(**overrides)
    assert expect in str(e.value)


def test_bad_preset_and_batches_refused(dl):
    with pytest.raises(ParameterError, match="unknown field"):
        dl.replace(**{"motor.torque_nm": 1.0})
    with pytest.raises(ParameterError, match="lacks required field"):
        D.driveline_params_from_dict({"motor": {}, "battery": {}, "power_electronics": {}})
    with pytest.raises(ParameterError, match="unknown section"):
        D.driveline_params_from_dict({"motr": {}})
    with pytest.raises(ParameterError, match="not found"):
        D.load_driveline_preset("nope")
    with pytest.raises(ParameterError, match="different lengths"):
        dl.replace(**{"motor.rated_current_a": [100.0, 150.0], "battery.capacity_ah": [8.0, 9.0, 10.0]})
    with pytest.raises(ParameterError, match="n_envs = 3"):
        D.Motor(dl.replace(**{"motor.rated_current_a": [100.0, 150.0]}).motor, 3)


# ------------------------------------------------------------------------------------------ robustness
finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(k=st.floats(0.05, 5.0), r=st.floats(1e-3, 1.0), i_r=st.floats(5.0, 1000.0), eta=st.floats(0.5, 1.0),
       r_bat=st.floats(1e-3, 2.0), cap=st.floats(0.5, 100.0), soc0=st.floats(0.0, 100.0),
       speed=st.lists(st.floats(-1600.0, 1600.0, **finite), min_size=4, max_size=4),
       torque=st.lists(st.floats(-5000.0, 5000.0, **finite), min_size=4, max_size=4),
       dt=st.floats(1e-3, 100.0), ambient=st.floats(-40.0, 50.0))
def test_random_valid_inputs_stay_finite(dl, k, r, i_r, eta, r_bat, cap, soc0, speed, torque, dt, ambient):
    p = dl.replace(**{"motor.torque_constant_nm_per_a": k, "motor.winding_resistance_ohm": r,
                      "motor.rated_current_a": i_r, "power_electronics.efficiency": eta,
                      "battery.internal_resistance_ohm": r_bat, "battery.capacity_ah": cap})
    m, pe = D.Motor(p.motor, 4), D.PowerElectronics(p.power_electronics, 4)
    bat = D.Battery(p.battery, 4, initial_soc_percent=soc0, dt_s=dt)
    for _ in range(3):
        lim, el, p_bat = chain_step(m, pe, bat, np.array(torque), np.array(speed), ambient, dt)
        for rec in (lim, el, bat.state, m.thermal):
            for name in rec.dtype.names:
                assert np.all(np.isfinite(rec[name])), name
        assert np.all(np.isfinite(p_bat))
        assert np.all((bat.soc_percent >= 0.0) & (bat.soc_percent <= 100.0))
    # the raw electrics at any torque (unsaturated) and any supply voltage stay finite too
    raw = m.electrical(np.array(torque), np.array(speed), np.array([0.0, 1.0, 400.0, 800.0]))
    for name in raw.dtype.names:
        assert np.all(np.isfinite(raw[name])), name


def _run_chain(p: D.DrivelineParams, n: int, steps: int = 40):
    m, pe, bat = D.Motor(p.motor, n), D.PowerElectronics(p.power_electronics, n), D.Battery(p.battery, n)
    t = np.arange(steps) * 0.1
    for j, tj in enumerate(t):
        speed = np.full(n, 200.0 + 150.0 * math.sin(0.3 * tj))
        req = np.full(n, 250.0 * math.sin(0.7 * tj + 0.5))
        chain_step(m, pe, bat, req, speed, 20.0, 0.1)
        if j == steps // 2:
            lim = m.limits(speed, bat.state["open_circuit_voltage_v"])
    return m.thermal.copy(), bat.state.copy(), lim


def test_batch_equivalence_1_vs_16(dl, monkeypatch):
    n = 16
    rng = np.random.default_rng(3)
    overrides = {
        "motor.torque_constant_nm_per_a": tuple(rng.uniform(0.8, 1.4, n)),
        "motor.rated_current_a": tuple(rng.uniform(120.0, 220.0, n)),
        "motor.winding_housing_conductance_w_per_k": tuple(rng.uniform(8.0, 30.0, n)),
        "power_electronics.efficiency": tuple(rng.uniform(0.85, 0.98, n)),
        "battery.capacity_ah": tuple(rng.uniform(5.0, 12.0, n)),
        "battery.initial_soc_percent": tuple(rng.uniform(42.0, 58.0, n)),
    }
    batch = dl.replace(**overrides)
    assert batch.n_envs == n
    th16, bs16, lim16 = _run_chain(batch, n)
    for i in range(n):
        one = dl.replace(**{key: v[i] for key, v in overrides.items()})
        th1, bs1, lim1 = _run_chain(one, 1)
        for rec16, rec1 in ((th16, th1), (bs16, bs1), (lim16, lim1)):
            for name in rec1.dtype.names:
                np.testing.assert_array_equal(rec16[name][i], rec1[name][0], err_msg=name)
    assert np.ptp(bs16["soc_percent"]) > 0.0  # the envs really differ
    # the same batch through the multi-threaded prange path
    monkeypatch.setattr(D, "PARALLEL_MIN_ENVS", 1)
    th16p, bs16p, lim16p = _run_chain(batch, n)
    for rec16, rec16p in ((th16, th16p), (bs16, bs16p), (lim16, lim16p)):
        for name in rec16.dtype.names:
            np.testing.assert_array_equal(rec16[name], rec16p[name], err_msg=name)
