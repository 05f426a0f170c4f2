"""Physical facts the batched plant must respect, checked against independent calculations.

Every expected value comes from physics, the parameters or the thesis (Lai & Madas 2011), never from an
earlier run of the simulator: energy conservation of the vehicle and of each brake thermal network, an
analytic constant-torque stop, wheel lock on ice, step-size convergence, batch independence, seeded
noise, and the EHB / OEM / torque-wheel figures of the thesis.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle import cycles
from vehicle.params import PlantParams
from vehicle.plant import Plant
from vehicle.road import SURFACES, peak_mu
from vehicle.scenario import Scenario
from vehicle.signals import CORNERS, LOG_INDEX, LOG_NAMES, MEASURED_INDEX, MEASURED_NAMES
from vehicle.sim import SimResult, simulate

MODELS = ("lumped", "pie", "radial")
TRUE_COLUMNS = [j for j, n in enumerate(LOG_NAMES) if not n.startswith("meas_")]  # the plant's own state


# ---------------------------------------------------------------------------------------------- helpers


def corner_stack(result: SimResult, stem: str, unit: str = "") -> np.ndarray:
    """(N, 4, T) of a per-corner signal, e.g. corner_stack(r, "slip") or corner_stack(r, "ehb_pressure", "pa")."""
    names = [f"{stem}_{c}_{unit}" if unit else f"{stem}_{c}" for c in CORNERS]
    return np.stack([result.signal(n) for n in names], axis=1)


def wheel_arrays(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner (FL, FR, RL, RR) rolling radius (m) and wheel inertia (kg m^2) of scalar parameters."""
    w = p.wheel
    radius = np.array([w.front_rolling_radius_m] * 2 + [w.rear_rolling_radius_m] * 2, dtype=float)
    inertia = np.array([w.front_inertia_kg_m2] * 2 + [w.rear_inertia_kg_m2] * 2, dtype=float)
    return radius, inertia


def effective_mass_kg(p: PlantParams) -> float:
    """Translating mass plus the wheels' rotational inertia seen at the road, m + sum J / r^2."""
    radius, inertia = wheel_arrays(p)
    return float(p.chassis.mass_kg + np.sum(inertia / radius**2))


def caliper_gain_m3(pistons_per_pad: float, piston_diameter_m: float, effective_radius_m: float) -> float:
    """Thesis Eq 3.1: brake torque = n * p * A * (2 mu) * r_eff, i.e. gain * mu * p with two pads."""
    return pistons_per_pad * math.pi * piston_diameter_m**2 / 4.0 * 2.0 * effective_radius_m


def time_integral(t: np.ndarray, y: np.ndarray) -> float:
    """Integral of a logged signal from t = 0 (the first log row is one log period in)."""
    return float(np.trapezoid(y, t) + y[0] * t[0])


def crossing_time(t: np.ndarray, y: np.ndarray, level: float, after_s: float = -np.inf,
                  rising: bool = True) -> float:
    """First time after after_s where y crosses level (linear interpolation between samples)."""
    ok = t > after_s
    hit = (y >= level) if rising else (y <= level)
    idx = np.flatnonzero(ok & hit)
    assert idx.size, f"signal never {'reaches' if rising else 'falls to'} {level} after {after_s} s"
    k = int(idx[0])
    if k == 0 or not ok[k - 1]:
        return float(t[k])
    y0, y1 = y[k - 1], y[k]
    return float(t[k - 1] + (t[k] - t[k - 1]) * (level - y0) / (y1 - y0))


def enthalpy_rise_j_per_kg(table: tuple, t0_c: float, t1_c: np.ndarray) -> np.ndarray:
    """int_{t0}^{t1} c(T) dT for a piecewise-linear c(T) table held constant beyond its ends."""
    tab = np.asarray(table, dtype=float)
    lo = min(float(np.min(t1_c)), t0_c, float(tab[0, 0])) - 1.0
    hi = max(float(np.max(t1_c)), t0_c, float(tab[-1, 0])) + 1.0
    grid = np.linspace(lo, hi, 200_001)
    c = np.interp(grid, tab[:, 0], tab[:, 1])
    h = np.concatenate([[0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * np.diff(grid))])
    return np.interp(t1_c, grid, h) - np.interp(t0_c, grid, h)


# ============================================================================ 1. whole-vehicle energy


@pytest.fixture(scope="module")
def cycle_run(preset: PlantParams) -> SimResult:
    """300 s of three drives in one batch: the graded TSDC trip, the same with EHB pressure added whenever
    the trace decelerates (the driver compensates with less pedal), and the first 300 s of WLTC 3b."""
    tsdc = cycles.load_cycle("tsdc")
    braking = np.gradient(tsdc.target_speed_mps, tsdc.time_s) < -0.3
    ehb = np.zeros((tsdc.time_s.size, 4))
    ehb[braking] = 5.0e5
    tsdc_ehb = dataclasses.replace(tsdc, name="tsdc_ehb", ehb_pressure_pa=ehb)
    wltc = cycles.load_cycle("wltc3b")
    return simulate(preset, [tsdc, tsdc_ehb, wltc], n_envs=3, log_period_s=0.01, duration_s=300.0)


def _mechanical_change_from_log(p: PlantParams, r: SimResult, i: int) -> float:
    """Kinetic (translation + wheel rotation) plus potential energy at the end minus at the start."""
    radius, inertia = wheel_arrays(p)
    m, g = p.chassis.mass_kg, p.chassis.gravity_mps2
    v0 = r.scenarios[i].initial_speed_mps
    e0 = 0.5 * m * v0**2 + 0.5 * np.sum(inertia * (v0 / radius) ** 2)
    omega = corner_stack(r, "wheel_speed", "rad_s")[i, :, -1]
    v1, z1 = r.signal("speed_mps")[i, -1], r.signal("elevation_m")[i, -1]
    e1 = 0.5 * m * v1**2 + 0.5 * np.sum(inertia * omega**2) + m * g * z1
    return float(e1 - e0)


def test_cycle_run_covers_the_intended_physics(cycle_run: SimResult) -> None:
    assert cycle_run.signal("time_s")[0, -1] == pytest.approx(300.0, abs=0.02)
    grade = cycle_run.signal("grade")
    assert np.ptp(grade[0]) > 0.05, "the TSDC trip should climb and descend"
    z = cycle_run.signal("elevation_m")
    assert np.ptp(z[0]) > 10.0
    e = cycle_run.energy_balance()
    assert e["brake_ehb"][1] > 1e4 and e["brake_ehb"][0] == 0.0 and e["brake_ehb"][2] == 0.0
    for i in range(3):  # the driver follows each trace (the balance is not checked on a car at rest)
        v, tgt = cycle_run.signal("speed_mps")[i], cycle_run.signal("target_speed_mps")[i]
        assert np.max(v) > 15.0
        assert np.sqrt(np.mean((v - tgt) ** 2)) < 1.5


@pytest.mark.parametrize("env", [0, 1, 2], ids=["tsdc", "tsdc_ehb", "wltc3b_300s"])
def test_vehicle_energy_balance_closes(preset: PlantParams, cycle_run: SimResult, env: int) -> None:
    """d(kinetic + rotational + potential) = drive - brake heat (OEM + EHB) - tyre slip - drag - rolling."""
    e = {k: float(v[env]) for k, v in cycle_run.energy_balance().items()}
    d_mech = _mechanical_change_from_log(preset, cycle_run, env)
    assert d_mech == pytest.approx(e["mechanical_change"], rel=1e-9, abs=1e-3)
    work = e["drive"] - e["brake_oem"] - e["brake_ehb"] - e["tyre"] - e["drag"] - e["rolling"]
    scale = sum(abs(e[k]) for k in ("drive", "brake_oem", "brake_ehb", "tyre", "drag", "rolling")) + abs(d_mech)
    residual = d_mech - work
    assert abs(residual) < 0.005 * scale, (residual, scale, e)


@pytest.mark.parametrize("env", [0, 1, 2], ids=["tsdc", "tsdc_ehb", "wltc3b_300s"])
def test_energy_accounts_have_physical_signs(cycle_run: SimResult, env: int) -> None:
    e = {k: float(v[env]) for k, v in cycle_run.energy_balance().items()}
    scale = e["drive"]
    assert scale > 1e5  # a 300 s drive does real work
    assert e["brake_oem"] > 0.0  # the driver brakes in every one of these traces
    assert e["brake_ehb"] >= 0.0
    assert e["drag"] > 0.0 and e["rolling"] > 0.0
    assert e["tyre"] >= -1e-6 * scale  # slip dissipates; it never returns energy


@pytest.mark.parametrize("env", [0, 1, 2], ids=["tsdc", "tsdc_ehb", "wltc3b_300s"])
def test_energy_accounts_match_logged_forces(preset: PlantParams, cycle_run: SimResult, env: int) -> None:
    """Each account equals the time integral of its power, recomputed from the logged signals (10 ms)."""
    r, c = cycle_run, preset.chassis
    e = {k: float(v[env]) for k, v in r.energy_balance().items()}
    t, v = r.signal("time_s")[env], r.signal("speed_mps")[env]
    cos_th = 1.0 / np.sqrt(1.0 + r.signal("grade")[env] ** 2)
    drag = time_integral(t, 0.5 * c.air_density_kg_m3 * c.drag_area_m2 * np.abs(v) ** 3)
    assert drag == pytest.approx(e["drag"], rel=0.005)
    rolling = time_integral(t, c.rolling_resistance_coefficient * c.mass_kg * c.gravity_mps2 * cos_th * np.abs(v))
    assert rolling == pytest.approx(e["rolling"], rel=0.005)
    omega = corner_stack(r, "wheel_speed", "rad_s")[env]
    brake_torque = corner_stack(r, "oem_torque", "nm")[env] + corner_stack(r, "ehb_torque", "nm")[env]
    brake = time_integral(t, np.sum(brake_torque * np.abs(omega), axis=0))
    assert brake == pytest.approx(e["brake_oem"] + e["brake_ehb"], rel=0.005)
    drive = time_integral(t, np.sum(corner_stack(r, "drive_torque", "nm")[env] * omega, axis=0))
    assert drive == pytest.approx(e["drive"], rel=0.005)
    radius, _ = wheel_arrays(preset)
    slip_power = corner_stack(r, "tyre_force", "n")[env] * (omega * radius[:, None] - v[None, :])
    assert time_integral(t, np.sum(slip_power, axis=0)) == pytest.approx(e["tyre"], rel=0.01)
    # elevation is the integral of the climb rate v sin(theta)
    rise = time_integral(t, v * r.signal("grade")[env] * cos_th)
    assert rise == pytest.approx(r.signal("elevation_m")[env, -1], abs=0.005 * max(np.ptp(r.signal("elevation_m")[env]),
                                                                                   1.0))


# ============================================================================ 2. thermal networks


THERMAL_START_C = 250.0  # hot discs, so that convection is a large share of the heat budget


def _thermal_run(preset: PlantParams, front_model: str, rear_model: str) -> Plant:
    """From hot brakes, 20 s at 27.8 m/s, a stop with the OEM brakes (driver) and 10 bar EHB on every corner,
    then a heat soak at rest; a whole number of thermal periods, so the last thermal update is at the end."""
    p = preset.replace(**{"front_disc.model": front_model, "rear_disc.model": rear_model})
    plant = Plant(p)
    plant.reset(cycles.stop(27.8, 5.0, hold_s=20.0), initial_temperature_c=THERMAL_START_C)
    k = round(p.sim.thermal_period_s / p.sim.physics_dt_s)
    assert k * p.sim.physics_dt_s == pytest.approx(p.sim.thermal_period_s)
    plant.advance(2000 * k)
    plant.advance(500 * k, ehb_request_pa=np.full((1, 4), 1.0e6))
    plant.advance(300 * k, ehb_request_pa=np.zeros((1, 4)))
    assert plant.time_s[0] == pytest.approx(2800 * k * p.sim.physics_dt_s)
    return plant


@pytest.mark.parametrize(("front_model", "rear_model"), list(itertools.product(MODELS, MODELS)))
def test_thermal_network_conserves_energy(preset: PlantParams, front_model: str, rear_model: str) -> None:
    plant = _thermal_run(preset, front_model, rear_model)
    assert plant.net.models == (front_model, rear_model)
    e = {k: float(v[0]) for k, v in plant.energy_accounts_j().items()}
    stored = float(plant.stored_heat_j()[0])
    brake = e["brake_oem"] + e["brake_ehb"]
    assert e["brake_oem"] > 1e5 and e["brake_ehb"] > 1e4  # both pad pairs heated their discs
    assert e["convected"] > 0.2 * brake  # hot discs at speed shed a good part of it
    assert stored > 0.2 * brake
    # friction heat enters the networks completely ...
    assert e["heat_in"] == pytest.approx(brake, rel=0.005)
    # ... and stays there unless convected away
    assert stored == pytest.approx(e["heat_in"] - e["convected"], rel=0.005)


@pytest.mark.parametrize("model", MODELS)
def test_stored_heat_matches_node_temperatures(preset: PlantParams, model: str) -> None:
    """Stored heat = sum over nodes of m * int c(T) dT from the start temperature, with the preset's c(T)
    tables; the node masses add up to the disc and pad masses of the parameters."""
    plant = _thermal_run(preset, model, model)
    p, net = plant.params, plant.net
    t0 = THERMAL_START_C
    total = 0.0
    for corner in range(4):
        d = p.front_disc if corner < 2 else p.rear_disc
        mat_axle = 0 if corner < 2 else 1
        nd = int(net.n_disc[corner])
        masses = net.mass_kg[0, corner]
        temps = plant.state["temp"][0, corner]
        assert np.sum(masses[:nd]) == pytest.approx(d.mass_kg, rel=1e-12)
        tables = {mat_axle: d.specific_heat_j_per_kg_k, 2 + 2 * mat_axle: d.oem_pad_specific_heat_j_per_kg_k,
                  3 + 2 * mat_axle: d.ehb_pad_specific_heat_j_per_kg_k}
        pad_mass = {2 + 2 * mat_axle: d.oem_pad_mass_kg, 3 + 2 * mat_axle: d.ehb_pad_mass_kg}
        for j in range(masses.size):
            mat = int(net.material[corner, j])
            if mat < 0:
                continue
            if mat in pad_mass:
                assert masses[j] == pytest.approx(pad_mass[mat], rel=1e-12)
            assert temps[j] >= p.sim.ambient_temperature_c  # convection cannot cool below the air
            total += masses[j] * float(enthalpy_rise_j_per_kg(tables[mat], t0, np.array([temps[j]]))[0])
    assert total == pytest.approx(float(plant.stored_heat_j()[0]), rel=0.005)


# ============================================================================ 3. analytic stop


def _analytic_params(preset: PlantParams) -> PlantParams:
    """No rolling resistance, the least drag allowed, no engine braking, pad friction constant in T."""
    mu_f = preset.oem_brake.front_pad_mu_vs_temperature[1][1]
    mu_r = preset.oem_brake.rear_pad_mu_vs_temperature[0][1]
    return preset.replace(**{
        "chassis.rolling_resistance_coefficient": 0.0, "chassis.drag_area_m2": 0.1,
        "chassis.air_density_kg_m3": 0.9, "engine.drag_torque_nm": 0.0, "engine.drag_torque_per_krpm_nm": 0.0,
        "oem_brake.front_pad_mu_vs_temperature": [[-40.0, mu_f], [800.0, mu_f]],
        "oem_brake.rear_pad_mu_vs_temperature": [[-40.0, mu_r], [800.0, mu_r]],
    })


ANALYTIC_STOPS = [(25.0, 0.050), (25.0, 0.065)]  # (v0 m/s, pedal travel m): 30 and 55 bar front


@pytest.fixture(scope="module")
def analytic_stops(preset: PlantParams) -> tuple[PlantParams, list[Scenario], SimResult]:
    p = _analytic_params(preset)
    scen = [cycles.constant_pedal_stop(v0, pedal, hold_s=0.5, pedal_rate_mps=0.5) for v0, pedal in ANALYTIC_STOPS]
    r = simulate(p, scen, n_envs=len(scen), log_period_s=0.001, duration_s=9.0)
    return p, scen, r


@pytest.mark.parametrize("env", range(len(ANALYTIC_STOPS)))
def test_constant_pedal_stop_matches_analytic_distance(analytic_stops, env: int) -> None:
    """Eq 3.1 brake torques at the mapped circuit pressures, decelerating m + sum J / r^2 against quadratic
    drag: v' = -(B + k v^2) / M, so from v1 the car stops in M / (2k) ln(1 + k v1^2 / B) metres and
    M / sqrt(B k) atan(v1 sqrt(k / B)) seconds."""
    p, scen, r = analytic_stops
    ob, c, w = p.oem_brake, p.chassis, p.wheel
    pedal = ANALYTIC_STOPS[env][1]
    pm = np.asarray(ob.pedal_map_front_pa)
    p_front = float(np.interp(pedal, pm[:, 0], pm[:, 1]))
    p_rear = p_front if p_front <= ob.rear_knee_pa else ob.rear_knee_pa + ob.rear_slope_above_knee * (
        p_front - ob.rear_knee_pa)
    mu_f = ob.front_pad_mu_vs_temperature[0][1]
    mu_r = ob.rear_pad_mu_vs_temperature[0][1]
    t_front = caliper_gain_m3(ob.front_pistons_per_pad, ob.front_piston_diameter_m, ob.front_effective_radius_m) \
        * mu_f * p_front
    t_rear = caliper_gain_m3(ob.rear_pistons_per_pad, ob.rear_piston_diameter_m, ob.rear_effective_radius_m) \
        * mu_r * p_rear
    force_b = 2.0 * t_front / w.front_rolling_radius_m + 2.0 * t_rear / w.rear_rolling_radius_m
    k_drag = 0.5 * c.air_density_kg_m3 * c.drag_area_m2
    m_eff = effective_mass_kg(p)

    t, v, x = r.signal("time_s")[env], r.signal("speed_mps")[env], r.signal("distance_m")[env]
    assert r.signal("oem_pressure_front_pa")[env].max() == pytest.approx(p_front, rel=1e-3)
    # from 10 hydraulic time constants after the pedal reached its travel, the torques are constant
    meta = scen[env].meta
    t1 = meta["pedal_full_s"] + 10.0 * ob.hydraulic_time_constant_s
    k1 = int(np.searchsorted(t, t1))
    v1 = float(v[k1])
    assert v1 > 0.8 * ANALYTIC_STOPS[env][0]
    a_expected = -(force_b + k_drag * v1**2) / m_eff
    assert r.signal("accel_mps2")[env, k1] == pytest.approx(a_expected, rel=0.005)
    t_stop = crossing_time(t, v, 1e-3, after_s=t1, rising=False)
    s_sim = float(np.interp(t_stop, t, x) - x[k1])
    s_analytic = m_eff / (2.0 * k_drag) * math.log(1.0 + k_drag * v1**2 / force_b)
    assert s_sim == pytest.approx(s_analytic, rel=0.005)
    ts_analytic = m_eff / math.sqrt(force_b * k_drag) * math.atan(v1 * math.sqrt(k_drag / force_b))
    assert t_stop - t[k1] == pytest.approx(ts_analytic, rel=0.005)
    assert np.all(np.abs(v[t > t_stop + 0.5]) < 1e-3)  # and it stays stopped


# ============================================================================ 4. wheel lock on ice


@pytest.fixture(scope="module")
def ice_and_dry(preset: PlantParams) -> tuple[Scenario, SimResult]:
    sc = cycles.constant_pedal_stop(20.0, 0.055)  # ~39 bar front, ~41 bar rear circuit demand
    # the brakes without ABS (tests/test_abs.py has the ABS): the tyre and wheel physics of a locked wheel
    no_abs = preset.replace(**{"abs.enabled": "no"})
    return sc, simulate(no_abs, [sc, sc], n_envs=2, road=["ice", "dry"], log_period_s=0.01, duration_s=5.0)


def test_moderate_pedal_pressure(preset: PlantParams, ice_and_dry) -> None:
    _, r = ice_and_dry
    pm = np.asarray(preset.oem_brake.pedal_map_front_pa)
    expected = float(np.interp(0.055, pm[:, 0], pm[:, 1]))
    assert 3.0e6 <= expected <= 4.0e6
    assert r.signal("oem_pressure_front_pa")[:, -1] == pytest.approx([expected, expected], rel=1e-3)


def test_wheels_lock_on_ice(preset: PlantParams, ice_and_dry) -> None:
    _, r = ice_and_dry
    v = r.signal("speed_mps")[0]
    omega = corner_stack(r, "wheel_speed", "rad_s")[0]
    slip = corner_stack(r, "slip")[0]
    moving = v > 2.0
    assert np.all(moving), "on ice the car must still be sliding along after 5 s"
    locked = np.any(np.abs(omega[:, moving]) < 1e-9, axis=1)
    assert np.all(locked), f"wheels locked: {locked}"
    assert np.max(np.abs(slip)) >= 0.99
    # a sliding car decelerates no faster than the ice's adhesion allows
    c = preset.chassis
    resist = 0.5 * c.air_density_kg_m3 * c.drag_area_m2 * v**2 + c.rolling_resistance_coefficient * c.mass_kg \
        * c.gravity_mps2
    max_decel = (1.02 * peak_mu("ice") * c.mass_kg * c.gravity_mps2 + resist) / c.mass_kg
    assert np.all(-r.signal("accel_mps2")[0] <= max_decel)


def test_wheels_roll_on_dry_asphalt(ice_and_dry) -> None:
    _, r = ice_and_dry
    v = r.signal("speed_mps")[1]
    slip = corner_stack(r, "slip")[1]
    assert v[-1] < 0.05, "the same pedal stops the car on dry asphalt within 5 s"
    moving = v > 2.0
    assert moving.sum() > 100
    assert np.max(np.abs(slip[:, moving])) < 0.1
    omega = corner_stack(r, "wheel_speed", "rad_s")[1]
    assert np.all(omega[:, moving] > 0.0)


# ============================================================================ 5. step-size convergence


DT_CASES = {
    "stop_27.8mps_5mps2": lambda: cycles.stop(27.8, 5.0),
    "constant_pedal_27.8mps": lambda: cycles.constant_pedal_stop(27.8, 0.07, min_decel_mps2=3.0),
}


@pytest.fixture(scope="module")
def dt_runs(preset: PlantParams) -> dict[tuple[str, float], tuple[Scenario, SimResult]]:
    out = {}
    for name, make in DT_CASES.items():
        sc = make()
        for dt in (1e-3, 5e-4):
            p = preset.replace(**{"sim.physics_dt_s": dt})
            out[name, dt] = sc, simulate(p, sc, log_period_s=0.01)
    return out


@pytest.mark.parametrize("case", list(DT_CASES))
def test_halving_the_step_changes_little(preset: PlantParams, dt_runs, case: str) -> None:
    def figures(sc: Scenario, r: SimResult) -> tuple[float, float]:
        t, x, v = r.signal("time_s")[0], r.signal("distance_m")[0], r.signal("speed_mps")[0]
        t_brake = sc.meta.get("brake_start_s", sc.meta.get("pedal_start_s"))
        assert v[-1] < 0.01, "the manoeuvre must end at rest"
        dist = float(x[-1] - np.interp(t_brake, t, x))
        rise = float(np.max(corner_stack(r, "disc_temperature", "c")[0]) - preset.sim.ambient_temperature_c)
        return dist, rise

    d1, rise1 = figures(*dt_runs[case, 1e-3])
    d2, rise2 = figures(*dt_runs[case, 5e-4])
    assert d1 > 30.0 and rise1 > 20.0
    assert d2 == pytest.approx(d1, rel=0.01)
    assert rise2 == pytest.approx(rise1, rel=0.01)


# ============================================================================ 6. batch independence


N_BATCH = 64
BATCH_S = 10.0  # the trace of the stop from 25 m/s at 4 m/s^2 reaches rest at 7.25 s
MASSES_KG = tuple(float(m) for m in np.linspace(1200.0, 2500.0, N_BATCH))


def _batch_scenario() -> Scenario:
    """A follow-mode stop with EHB pressure during the braking, so seeded ripple phases matter."""
    sc = cycles.stop(25.0, 4.0, hold_s=1.0)
    ehb = np.zeros((sc.time_s.size, 4))
    ehb[(sc.time_s > 1.5) & (sc.time_s < 4.0)] = 1.0e6
    return dataclasses.replace(sc, ehb_pressure_pa=ehb)


@pytest.fixture(scope="module")
def noisy_preset(preset: PlantParams) -> PlantParams:
    return preset.replace(**{"sensors.pressure_noise_pa": 2.0e4, "sensors.torque_wheel_noise_nm": 5.0})


@pytest.fixture(scope="module")
def batch_run(noisy_preset: PlantParams) -> SimResult:
    p = noisy_preset.replace(**{"chassis.mass_kg": MASSES_KG})
    assert p.n_envs == N_BATCH
    return simulate(p, _batch_scenario(), seeds=range(N_BATCH), log_period_s=0.01, duration_s=BATCH_S)


def test_batch_envs_differ_by_mass(batch_run: SimResult) -> None:
    """Every car stops from the same speed, so the heavier it is, the more heat its brakes take."""
    assert np.all(np.abs(batch_run.signal("speed_mps")[:, -1]) < 0.01)
    e = batch_run.energy_balance()
    assert np.all(np.diff(e["brake_oem"] + e["brake_ehb"]) > 0.0)


@pytest.mark.parametrize("k", [0, 1, 31, 63])
def test_single_env_equals_its_batch_member(noisy_preset: PlantParams, batch_run: SimResult, k: int) -> None:
    single = simulate(noisy_preset.replace(**{"chassis.mass_kg": MASSES_KG[k]}), _batch_scenario(), seeds=[k],
                      log_period_s=0.01, duration_s=BATCH_S)
    a, b = single.log[0], batch_run.log[k]
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(single.plant.meas[0], batch_run.plant.meas[k], rtol=1e-12, atol=1e-9)
    for name, acc in single.plant.energy_accounts_j().items():
        assert acc[0] == pytest.approx(batch_run.plant.energy_accounts_j()[name][k], rel=1e-12, abs=1e-9)


# ============================================================================ 7. seeds


def _measured_history(p: PlantParams, seed: int, n_samples: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """(measured samples (T, M) read after every sensor period, true log at the same instants (T, S))."""
    plant = Plant(p, seeds=[seed])
    plant.reset(cycles.constant_pedal_stop(20.0, 0.06))  # OEM brakes only: no seeded EHB ripple phase
    per = round(p.sensors.period_s / p.sim.physics_dt_s)
    log = plant.new_log(n_samples)
    hist = np.empty((n_samples, len(MEASURED_NAMES)))
    for j in range(n_samples):
        plant.advance(per, log=log, log_stride=per)
        hist[j] = plant.meas[0]
    return hist, log[0]


@pytest.fixture(scope="module")
def seeded_histories(noisy_preset: PlantParams) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {"a": _measured_history(noisy_preset, 11), "a_again": _measured_history(noisy_preset, 11),
            "b": _measured_history(noisy_preset, 12)}


def test_same_seed_repeats_exactly(seeded_histories) -> None:
    (m1, l1), (m2, l2) = seeded_histories["a"], seeded_histories["a_again"]
    assert np.array_equal(m1, m2)
    assert np.array_equal(l1, l2)


def test_other_seed_changes_only_the_noise(noisy_preset: PlantParams, seeded_histories) -> None:
    (ma, la), (mb, lb) = seeded_histories["a"], seeded_histories["b"]
    assert np.array_equal(la[:, TRUE_COLUMNS], lb[:, TRUE_COLUMNS]), "the seed must not change the true signals"
    noisy = [MEASURED_INDEX[n] for n in MEASURED_NAMES if "pressure" in n or "torque_wheel" in n]
    clean = [j for j in range(len(MEASURED_NAMES)) if j not in noisy]
    for j in noisy:
        assert np.mean(ma[:, j] != mb[:, j]) > 0.95, MEASURED_NAMES[j]
    assert np.array_equal(ma[:, clean], mb[:, clean])
    # the pressure sensor's error has the configured standard deviation (no delay on that channel)
    err = ma[:, MEASURED_INDEX["oem_pressure_front_pa"]] - la[:, LOG_INDEX["oem_pressure_front_pa"]]
    assert np.std(err) == pytest.approx(noisy_preset.sensors.pressure_noise_pa, rel=0.2)
    assert abs(np.mean(err)) < 0.2 * noisy_preset.sensors.pressure_noise_pa


# ============================================================================ 8. (tests/test_params.py)
# ============================================================================ 9. random inputs stay finite


@settings(max_examples=15, deadline=None)
@given(
    mass_kg=st.floats(800.0, 3000.0),
    grade=st.floats(-0.3, 0.3),
    road=st.sampled_from(sorted(SURFACES) + ["split:dry:ice", "split:wet:snow"]),
    pedal_m=st.floats(0.0, 0.12),
    throttle=st.floats(0.0, 1.0),
    ehb_pa=st.lists(st.floats(0.0, 1.6e7), min_size=4, max_size=4),
    v0_mps=st.floats(0.0, 50.0),
    ambient_c=st.floats(-40.0, 50.0),
    neutral=st.booleans(),
)
def test_random_valid_inputs_stay_finite(preset: PlantParams, mass_kg: float, grade: float, road: str,
                                         pedal_m: float, throttle: float, ehb_pa: list[float], v0_mps: float,
                                         ambient_c: float, neutral: bool) -> None:
    p = preset.replace(**{"chassis.mass_kg": mass_kg, "sim.ambient_temperature_c": ambient_c})
    t = cycles.uniform_time_s(2.0, 0.01)
    ramp = np.clip((t - 0.2) / 0.2, 0.0, 1.0)
    ehb = np.where((t >= 0.5)[:, None], np.asarray(ehb_pa)[None, :], 0.0)
    sc = Scenario(name="random", time_s=t, target_speed_mps=np.full_like(t, v0_mps), grade=np.full_like(t, grade),
                  mode="replay", pedal_travel_m=pedal_m * ramp, throttle=throttle * ramp, ehb_pressure_pa=ehb,
                  initial_speed_mps=v0_mps, neutral=neutral)
    r = simulate(p, sc, road=road, log_period_s=0.01)
    assert r.log.shape[1] == 200
    assert np.all(np.isfinite(r.log)), [n for j, n in enumerate(r.names) if not np.all(np.isfinite(r.log[..., j]))]
    assert np.all(np.isfinite(r.plant.meas))
    e = r.energy_balance()
    assert all(np.all(np.isfinite(a)) for a in e.values())
    assert np.all(np.isfinite(r.plant.stored_heat_j()))
    # energy still balances, and heat never cools a brake below the air around it
    terms = ("drive", "brake_oem", "brake_ehb", "tyre", "drag", "rolling", "mechanical_change")
    scale = sum(abs(float(e[k][0])) for k in terms)
    assert abs(float(e["residual"][0])) <= 0.005 * scale + 1e-6
    temps = np.concatenate([corner_stack(r, s, "c")[0].ravel() for s in ("disc_temperature", "oem_pad_temperature",
                                                                           "ehb_pad_temperature")])
    assert np.min(temps) >= ambient_c - 1e-6


# ============================================================================ 10. physics edges


@pytest.fixture(scope="module")
def hill_runs(preset: PlantParams) -> dict[str, SimResult]:
    th = math.atan(0.1)
    e = preset.ehb
    mu = max(e.pad_mu_peak - e.pad_mu_curvature_per_k2 * (preset.sim.ambient_temperature_c
                                                          - e.pad_mu_peak_temperature_c) ** 2, e.pad_mu_floor)
    gain = caliper_gain_m3(e.front_pistons_per_pad, e.front_piston_diameter_m, e.front_effective_radius_m)
    # front EHB pressure whose two calipers just balance the downhill pull m g sin(theta) r
    p_hold = preset.chassis.mass_kg * preset.chassis.gravity_mps2 * math.sin(th) \
        * preset.wheel.front_rolling_radius_m / (2.0 * gain * mu)
    return {"free": simulate(preset, cycles.hill_hold(0.1, 0.0), log_period_s=0.01),
            "held": simulate(preset, cycles.hill_hold(0.1, 1.5 * p_hold), log_period_s=0.01)}


def test_car_rolls_back_on_a_hill_with_brakes_off(preset: PlantParams, hill_runs) -> None:
    r = hill_runs["free"]
    t, v, a = r.signal("time_s")[0], r.signal("speed_mps")[0], r.signal("accel_mps2")[0]
    assert v[-1] < -1.0 and r.signal("distance_m")[0, -1] < -1.0
    assert r.signal("elevation_m")[0, -1] < 0.0
    c = preset.chassis
    th = math.atan(0.1)
    force = -c.mass_kg * c.gravity_mps2 * math.sin(th) \
        - c.rolling_resistance_coefficient * c.mass_kg * c.gravity_mps2 * math.cos(th) * np.sign(v) \
        - 0.5 * c.air_density_kg_m3 * c.drag_area_m2 * v * np.abs(v)
    rolling = (t > 1.0) & (np.abs(v) > 0.3)
    assert rolling.sum() > 100
    np.testing.assert_allclose(a[rolling], (force / effective_mass_kg(preset))[rolling], rtol=0.01)
    e = {k: float(val[0]) for k, val in r.energy_balance().items()}
    assert e["mechanical_change"] < 0.0  # potential energy lost exceeds kinetic energy gained
    scale = sum(abs(e[k]) for k in ("drive", "brake_oem", "brake_ehb", "tyre", "drag", "rolling",
                                    "mechanical_change"))
    assert abs(e["residual"]) < 0.005 * scale


def test_brakes_hold_the_car_on_a_hill(hill_runs) -> None:
    """1.5 times the holding pressure: the front wheels stick and the car stays (within tyre creep)."""
    r = hill_runs["held"]
    omega = corner_stack(r, "wheel_speed", "rad_s")[0]
    t = r.signal("time_s")[0]
    late = t > 1.0
    assert np.all(omega[:2, late] == 0.0)
    assert np.max(np.abs(r.signal("speed_mps")[0, late])) < 0.01
    assert abs(r.signal("distance_m")[0, -1]) < 0.05


def test_coast_down_deceleration_is_drag_plus_rolling(preset: PlantParams) -> None:
    r = simulate(preset, cycles.coast_down(v0_mps=33.3), log_period_s=0.01, duration_s=3.0)
    t, v, a = r.signal("time_s")[0], r.signal("speed_mps")[0], r.signal("accel_mps2")[0]
    assert np.all(r.signal("gear")[0] == 0.0), "coast-down is in neutral"
    c = preset.chassis
    expected = -(0.5 * c.air_density_kg_m3 * c.drag_area_m2 * v**2
                 + c.rolling_resistance_coefficient * c.mass_kg * c.gravity_mps2) / effective_mass_kg(preset)
    early = (t >= 0.2) & (t <= 2.0)
    np.testing.assert_allclose(a[early], expected[early], rtol=0.01)
    assert v[-1] == pytest.approx(33.3 + np.trapezoid(expected, t) + expected[0] * t[0], rel=0.002)


@pytest.fixture(scope="module")
def ehb_step_run(preset: PlantParams) -> tuple[Scenario, SimResult]:
    sc = cycles.ehb_step(6.0e6, corners=(0, 1, 2, 3), t_on_s=0.5, t_off_s=1.5, duration_s=2.0)
    return sc, simulate(preset, sc, log_period_s=0.001)


@pytest.mark.parametrize("corner", range(4), ids=CORNERS)
def test_ehb_step_response_matches_thesis(preset: PlantParams, ehb_step_run, corner: int) -> None:
    """Thesis 6.4.1: 60 bar at four corners rises 10-90 % in 0.06 s, 0.05 s after the request; release to
    zero takes 0.18 s including the reaction."""
    sc, r = ehb_step_run
    t = r.signal("time_s")[0]
    p = corner_stack(r, "ehb_pressure", "pa")[0, corner]
    req = corner_stack(r, "ehb_request", "pa")[0, corner]
    t_on, t_off, p_step = sc.meta["t_on_s"], sc.meta["t_off_s"], sc.meta["pressure_pa"]
    assert crossing_time(t, req, 0.5 * p_step) == pytest.approx(t_on, abs=0.0011)
    assert np.all(p[t < t_on] == 0.0)
    t_first = float(t[np.flatnonzero(p > 0.0)[0]])
    assert t_first - t_on == pytest.approx(0.05, abs=0.002)
    assert t_first - t_on == pytest.approx(preset.ehb.dead_time_s, abs=0.002)
    t10 = crossing_time(t, p, 0.1 * p_step, after_s=t_on)
    t90 = crossing_time(t, p, 0.9 * p_step, after_s=t_on)
    assert t90 - t10 == pytest.approx(0.06, abs=0.006)
    held = (t > t_on + 0.3) & (t < t_off)
    assert np.mean(p[held]) == pytest.approx(p_step, rel=0.01)
    assert np.max(np.abs(p[held] - p_step)) <= preset.ehb.ripple_all_corners_pa * 1.0001
    # release: nothing for the dead time, then down to (nearly) zero 0.18 s after switch-off
    assert np.all(p[(t >= t_off) & (t < t_off + 0.045)] > 0.9 * p_step)
    t_zero = crossing_time(t, p, 0.01 * p_step, after_s=t_off, rising=False)
    assert t_zero - t_off == pytest.approx(0.18, abs=0.02)


def test_oem_pad_friction_in_thesis_range(preset: PlantParams) -> None:
    """Thesis 6.3.2: OEM pads 0.41-0.43 at low to medium temperature, checked over 20-200 degC."""
    temps = [20.0, 50.0, 80.0, 110.0, 140.0, 170.0, 200.0]
    r = simulate(preset, cycles.constant_pedal_stop(20.0, 0.05), n_envs=len(temps), initial_temperature_c=temps,
                 log_period_s=0.01, duration_s=1.0)
    for stem in ("fl", "fr", "rl", "rr"):
        temp = r.signal(f"disc_surface_temperature_{stem}_c")
        mu = r.signal(f"mu_oem_{stem}")
        band = (temp >= 20.0) & (temp <= 200.0)
        assert np.min(temp[band]) < 25.0 and np.max(temp[band]) > 190.0
        assert np.all((mu[band] >= 0.41 - 1e-9) & (mu[band] <= 0.43 + 1e-9)), stem


def test_torque_wheel_reads_the_hub_torque_with_the_thesis_delay(preset: PlantParams) -> None:
    """Thesis 6.2.2: the wireless torque wheel delivers the hub torque (drive minus brake: the tyre's rolling
    moment and the wheel's inertia are outboard of it) 244 ms late."""
    plant = Plant(preset)
    plant.reset(cycles.constant_pedal_stop(20.0, 0.06, hold_s=0.5, pedal_rate_mps=0.3))
    per = round(preset.sensors.period_s / preset.sim.physics_dt_s)
    n = 300
    log = plant.new_log(n * per)
    t_meas, tw = np.empty(n), np.empty((n, 4))
    for j in range(n):
        plant.advance(per, log=log, log_stride=1)
        t_meas[j] = plant.time_s[0]
        tw[j] = [plant.meas[0, MEASURED_INDEX[f"torque_wheel_{c}_nm"]] for c in CORNERS]
    t = log[0, :, LOG_INDEX["time_s"]]
    radius, _ = wheel_arrays(preset)
    lags = np.arange(0.150, 0.350, 0.001)
    for ci, c in enumerate(CORNERS):
        true_torque = log[0, :, LOG_INDEX[f"drive_torque_{c}_nm"]] - (log[0, :, LOG_INDEX[f"oem_torque_{c}_nm"]]
                                                                       + log[0, :, LOG_INDEX[f"ehb_torque_{c}_nm"]])
        assert np.ptp(true_torque) > 200.0  # the brake application is a clear edge
        use = t_meas > 0.4
        err = [np.sum((tw[use, ci] - np.interp(t_meas[use] - lag, t, true_torque)) ** 2) for lag in lags]
        best = float(lags[int(np.argmin(err))])
        assert best == pytest.approx(0.244, abs=0.002), c
        assert min(err) < 1e-3 * np.sum((tw[use, ci] - np.mean(tw[use, ci])) ** 2)
    # before the pedal moves, an undriven wheel rolls freely: its tyre carries the rolling-resistance moment
    # (f Fz r, about 12 Nm), which the hub does not transmit, so the torque wheel reads nothing
    free_meas = (t_meas > 0.3) & (t_meas < 0.5 + 0.2)
    free_true = (t > 0.1) & (t < 0.45)
    for ci, c in enumerate(CORNERS[2:], start=2):
        tyre_moment = log[0, free_true, LOG_INDEX[f"tyre_force_{c}_n"]] * radius[ci]
        assert np.all(np.abs(tyre_moment) > 5.0), c
        assert np.max(np.abs(tw[free_meas, ci])) < 0.5, c
