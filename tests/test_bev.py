"""The battery-electric plant (propulsion kind "motor", preset bev-compact, a BMW i3 60 Ah class car).

Expected values come from physics, the parameters and published figures, never from an earlier run:
the whole-vehicle and electrical energy balances, the battery's own identities (terminal = chemical - I^2 R,
chemical energy = the OCV curve integrated over the SOC swing, coulomb counting), lift-off regen against
the road-load equation, the motor envelope of vehicle.driveline at the logged operating points, the
manufacturer's acceleration and the EPA label, the unchanged thesis car, refused parameters and batch
independence.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from importlib import resources

import numpy as np
import pytest
from conftest import check_range_bounds

from vehicle import cycles
from vehicle import driveline as D
from vehicle.params import (
    SECTIONS,
    ParameterError,
    PlantParams,
    all_sections,
    load_preset,
    params_from_dict,
    preset_names,
)
from vehicle.plant import Plant
from vehicle.scenario import Scenario
from vehicle.signals import LOG_INDEX, LOG_NAMES, MEASURED_INDEX, MEASURED_NAMES
from vehicle.sim import SimResult, simulate

BEV = "bev-compact"
SAAB = "saab-93-ehb"
RPM = 2.0 * math.pi / 60.0


# ---------------------------------------------------------------------------------------------- helpers


def preset_data(name: str) -> dict:
    return tomllib.loads(resources.files("vehicle.presets").joinpath(f"{name}.toml").read_text(encoding="utf-8"))


def replay(v0_mps: float, throttle: float, duration_s: float, pedal_m: float = 0.0, grade: float = 0.0,
           meta: dict | None = None) -> Scenario:
    t = cycles.uniform_time_s(duration_s, 0.01)
    return Scenario(name="replay", time_s=t, target_speed_mps=np.full_like(t, v0_mps), grade=np.full_like(t, grade),
                    mode="replay", throttle=np.full_like(t, throttle), pedal_travel_m=np.full_like(t, pedal_m),
                    initial_speed_mps=v0_mps, meta=meta or {})


def effective_mass_kg(p: PlantParams) -> float:
    w = p.wheel
    return float(p.chassis.mass_kg + 2 * w.front_inertia_kg_m2 / w.front_rolling_radius_m**2
                 + 2 * w.rear_inertia_kg_m2 / w.rear_rolling_radius_m**2)


def lift_off_torque_nm(p: PlantParams) -> float:
    """Motor torque giving the braking force mass * regen_lift_off_decel_mps2 at the driven wheels."""
    pr = p.propulsion
    return (p.chassis.mass_kg * pr.regen_lift_off_decel_mps2 * p.wheel.rear_rolling_radius_m
            * pr.motor_drivetrain_efficiency / pr.motor_gear_ratio)


def ocv_antiderivative(p: PlantParams, soc: np.ndarray) -> np.ndarray:
    """Pack F(soc) = int_0^soc OCV(s) ds (V %), exact for the piecewise-linear cell table."""
    tab = np.asarray(p.battery.ocv_vs_soc_cell_v)
    x, y = tab[:, 0], tab[:, 1] * p.battery.cells_in_series
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))])
    soc = np.atleast_1d(np.asarray(soc, dtype=float))
    j = np.clip(np.searchsorted(x, soc, side="right") - 1, 0, len(x) - 2)
    d = soc - x[j]
    slope = (y[j + 1] - y[j]) / (x[j + 1] - x[j])
    return cum[j] + y[j] * d + 0.5 * slope * d * d


def time_integral(t: np.ndarray, y: np.ndarray) -> float:
    """Integral of a logged signal from t = 0 (the first row is one log period in; rectangle before it)."""
    return float(np.trapezoid(y, t) + y[0] * t[0])


@pytest.fixture(scope="module")
def bev() -> PlantParams:
    return load_preset(BEV)


@pytest.fixture(scope="module")
def saab() -> PlantParams:
    return load_preset(SAAB)


# ============================================================================ 1. preset and parameters


def test_preset_is_shipped_and_is_a_bev(bev: PlantParams) -> None:
    assert BEV in preset_names() and SAAB in preset_names()
    assert bev.name == BEV and bev.n_envs == 1
    assert bev.propulsion_kind == "motor" and bev.propulsion.driven_axle == "rear"
    assert bev.engine is None and not bev.has_ehb and bev.ehb is None
    assert isinstance(bev.motor, D.MotorParams) and isinstance(bev.battery, D.BatteryParams)
    assert isinstance(bev.power_electronics, D.PowerElectronicsParams)
    assert set(bev.sections()) == (set(SECTIONS) - {"engine", "ehb"}) | {"propulsion", "motor", "power_electronics",
                                                                         "battery", "abs"}
    assert bev.abs.enabled == "yes" and bev.abs.engine_drag_control == "yes"  # ABS, and regen suspended under it


def test_preset_sources_cover_every_number(bev: PlantParams) -> None:
    data = preset_data(BEV)
    secs = all_sections()
    for key, text in bev.sources.items():
        sec, _, name = key.partition(".")
        assert sec in secs and name in {f.name for f in dataclasses.fields(secs[sec])}, key
        assert isinstance(text, str) and len(text) > 10, key
    given = {f"{sec}.{k}" for sec, tab in data.items() if sec not in ("preset", "sources") for k in tab}
    assert not sorted(given - set(bev.sources)), "fields without a source"
    assert "doi:10.21227/6jr9-5235" in " ".join(bev.sources.values())


def test_preset_matches_the_published_car(bev: PlantParams) -> None:
    m, b, pr, c = bev.motor, bev.battery, bev.propulsion, bev.chassis
    assert m.torque_constant_nm_per_a * m.rated_current_a == pytest.approx(250.0, rel=0.002)  # 250 Nm
    assert m.power_limit_w == 125e3 and m.max_speed_rad_s == pytest.approx(11400 * RPM, rel=1e-3)
    assert pr.motor_gear_ratio == 9.665 and c.drag_area_m2 == pytest.approx(0.29 * 2.38, rel=1e-4)
    assert c.rolling_resistance_coefficient == 0.0085 and b.cells_in_series == 96 and b.capacity_ah == 60.0
    soc = np.linspace(0.0, 100.0, 1001)
    ocv = D.Battery(b).ocv_v(soc)
    assert np.mean(ocv) == pytest.approx(360.0, abs=10.0)  # ~360 V nominal
    assert np.mean(ocv) * b.capacity_ah / 1e3 == pytest.approx(21.6, abs=0.6)  # 21.6 kWh gross
    # the base speed, where the 125 kW begin, sits near 4775 rpm at the nominal voltage
    lim = D.Motor(m).limits(100.0, float(np.mean(ocv)))
    assert lim["base_speed_rad_s"][0] / RPM == pytest.approx(4775.0, rel=0.05)
    # 150 km/h (the i3's governed top speed) fits under the motor's maximum speed
    assert 150 / 3.6 / bev.wheel.rear_rolling_radius_m * pr.motor_gear_ratio < m.max_speed_rad_s
    # the driver's belief of the brakes is the Eq 3.1 gain of both axles at pad mu 0.40
    ob = bev.oem_brake
    gain = sum(2 * math.pi * d**2 / 4 * 2 * r for d, r in ((ob.front_piston_diameter_m, ob.front_effective_radius_m),
                                                         (ob.rear_piston_diameter_m, ob.rear_effective_radius_m)))
    decel = gain * 0.40 / bev.wheel.front_rolling_radius_m / c.mass_kg
    assert bev.driver.nominal_decel_per_pressure_mps2_per_pa == pytest.approx(decel, rel=0.01)


def test_saab_loads_unchanged_as_an_engine_car(saab: PlantParams) -> None:
    assert saab.propulsion is None and saab.propulsion_kind == "engine" and saab.has_ehb
    assert saab.effective_propulsion.driven_axle == "front"
    assert saab.motor is None and saab.battery is None and saab.power_electronics is None
    assert set(saab.sections()) == set(SECTIONS) | {"abs"}  # the OEM ABS, the one optional section it has
    assert saab.abs.enabled == "yes"


def _edit(data: dict, path: str, value) -> dict:
    out = copy.deepcopy(data)
    sec, _, name = path.partition(".")
    if value is _DROP:
        out[sec].pop(name) if name else out.pop(sec)
    else:
        out.setdefault(sec, {})[name] = value
    return out


_DROP = object()


@pytest.mark.parametrize(
    ("preset", "path", "value", "patterns"),
    [
        (BEV, "propulsion.kind", "hybrid", ["propulsion.kind", "'hybrid'", "engine", "motor"]),
        (BEV, "propulsion.driven_axle", "middle", ["propulsion.driven_axle", "'middle'", "front", "rear"]),
        (BEV, "propulsion.motor_gear_ratio", 0.5, ["propulsion.motor_gear_ratio", "0.5", "[1.0, 30.0]"]),
        (BEV, "propulsion.motor_gear_ratio", 45.0, ["propulsion.motor_gear_ratio", "45.0"]),
        (BEV, "propulsion.motor_gear_ratio", _DROP, ["[propulsion]", "'motor_gear_ratio'", "motor"]),
        (BEV, "propulsion.motor_drivetrain_efficiency", 1.2, ["propulsion.motor_drivetrain_efficiency", "1.2"]),
        (BEV, "propulsion.auxiliary_power_w", -300.0, ["propulsion.auxiliary_power_w", "-300.0"]),
        (BEV, "propulsion.regen_lift_off_decel_mps2", 9.0, ["propulsion.regen_lift_off_decel_mps2", "9.0"]),
        (BEV, "propulsion.regen_fade_speed_mps", float("nan"), ["propulsion.regen_fade_speed_mps", "nan"]),
        (BEV, "propulsion.motor_gear_ratio", "ten", ["propulsion.motor_gear_ratio", "'ten'"]),
        (BEV, "propulsion.gear_ratio", 9.0, ["[propulsion]", "unknown field", "'gear_ratio'"]),
        (BEV, "battery", _DROP, ["missing section", "'battery'", "motor"]),
        (BEV, "motor", _DROP, ["missing section", "'motor'"]),
        (BEV, "battery.capacity_ah", -60.0, ["battery.capacity_ah", "-60.0"]),
        (BEV, "motor.rated_current_a", 0.0, ["motor.rated_current_a", "0.0"]),
        (BEV, "power_electronics.efficiency", 1.5, ["power_electronics.efficiency", "1.5"]),
        (BEV, "front_disc.ehb_pad_area_m2", 0.0025, ["[front_disc]", "ehb_pad_area_m2", "no [ehb]"]),
        (SAAB, "motor.rated_current_a", 100.0, ["'motor'", "do not apply", "'engine'"]),
        (SAAB, "propulsion.kind", "motor", ["missing section", "'battery'", "'motor'"]),
        (SAAB, "engine", _DROP, ["missing section", "'engine'"]),
        (SAAB, "propulsion.driven_axle", "left", ["propulsion.driven_axle", "'left'"]),
    ],
    ids=["kind", "axle", "ratio_low", "ratio_high", "ratio_missing", "eta", "aux", "decel", "fade_nan",
         "ratio_string", "unknown_field", "no_battery", "no_motor", "capacity", "current", "inverter",
         "ehb_pad_without_ehb", "motor_on_engine_car", "motor_kind_without_sections", "no_engine", "saab_axle"],
)
def test_bad_propulsion_refused_naming_the_field(preset: str, path: str, value, patterns: list[str]) -> None:
    with pytest.raises(ParameterError) as e:
        params_from_dict(_edit(preset_data(preset), path, value))
    msg = str(e.value)
    for pat in patterns:
        assert pat in msg, (pat, msg)


def test_every_optional_range_bound_is_enforced(bev: PlantParams) -> None:
    """Just outside each [propulsion], [motor], [power_electronics] and [battery] range is refused naming the
    field; the bounds themselves are accepted (unless a cross-field check refuses them)."""
    secs = {s: all_sections()[s] for s in ("propulsion", "motor", "power_electronics", "battery")}
    assert check_range_bounds(bev, secs) > 25


def test_engine_section_refused_on_the_bev() -> None:
    data = preset_data(BEV)
    data["engine"] = preset_data(SAAB)["engine"]
    with pytest.raises(ParameterError, match=r"\['engine'\].*do not apply.*'motor'"):
        params_from_dict(data)


def test_overrides_reach_the_optional_sections(bev: PlantParams, saab: PlantParams) -> None:
    q = bev.replace(**{"battery.capacity_ah": 94.0, "propulsion.auxiliary_power_w": 500.0})
    assert q.battery.capacity_ah == 94.0 and q.propulsion.auxiliary_power_w == 500.0
    assert bev.battery.capacity_ah == 60.0
    with pytest.raises(ParameterError, match=r"ehb\.pressure_max_pa.*no \[ehb\] section"):
        bev.replace(**{"ehb.pressure_max_pa": 1e7})
    with pytest.raises(ParameterError, match=r"engine\.power_max_w.*no \[engine\] section"):
        bev.replace(**{"engine.power_max_w": 1e5})
    with pytest.raises(ParameterError, match=r"propulsion\.motor_gear_ratio.*0\.1"):
        bev.replace(**{"propulsion.motor_gear_ratio": 0.1})
    with pytest.raises(ParameterError, match="different lengths"):
        bev.replace(**{"battery.capacity_ah": (60.0, 94.0), "chassis.mass_kg": (1300.0, 1400.0, 1500.0)})
    # the engine car takes a [propulsion] section by override, but kind "motor" needs the motor sections
    assert saab.replace(**{"propulsion.driven_axle": "rear"}).effective_propulsion.driven_axle == "rear"
    with pytest.raises(ParameterError, match="missing section"):
        saab.replace(**{"propulsion.kind": "motor"})


# ============================================================================ 2. the thesis car is unchanged


@pytest.fixture(scope="module")
def saab_pair(saab: PlantParams) -> tuple[SimResult, SimResult]:
    """The graded TSDC trip with EHB pressure on braking, without and with an explicit [propulsion] engine/front."""
    tsdc = cycles.load_cycle("tsdc")
    ehb = np.zeros((tsdc.time_s.size, 4))
    ehb[np.gradient(tsdc.target_speed_mps, tsdc.time_s) < -0.3] = 5.0e5
    sc = dataclasses.replace(tsdc, ehb_pressure_pa=ehb)
    data = preset_data(SAAB)
    data["propulsion"] = {"kind": "engine", "driven_axle": "front", "auxiliary_power_w": 900.0}
    explicit = params_from_dict(data)
    a = simulate(saab, sc, log_period_s=0.05, duration_s=200.0)
    b = simulate(explicit, sc, log_period_s=0.05, duration_s=200.0)
    return a, b


def test_explicit_engine_propulsion_changes_nothing(saab_pair) -> None:
    a, b = saab_pair
    assert np.array_equal(a.log, b.log)
    assert np.array_equal(a.plant.meas, b.plant.meas)
    for k, v in a.plant.energy_accounts_j().items():
        assert np.array_equal(v, b.plant.energy_accounts_j()[k]), k


def test_engine_car_balances_and_has_no_electric_drive(saab: PlantParams, saab_pair) -> None:
    a, _ = saab_pair
    e = {k: float(v[0]) for k, v in a.energy_balance().items()}
    scale = sum(abs(e[k]) for k in ("drive", "brake_oem", "brake_ehb", "tyre", "drag", "rolling"))
    assert e["drive"] > 0.0 and e["brake_ehb"] > 0.0
    assert abs(e["residual"]) <= 1e-6 * scale
    for k in ("motor_shaft", "drivetrain_loss", "motor_electrical", "copper_loss", "inverter_loss", "aux",
              "battery_terminal", "battery_chemical", "battery_loss", "battery_unserved", "electrical_residual",
              "powertrain_residual"):
        assert e[k] == 0.0, k
    for name in ("motor_torque_nm", "battery_current_a", "soc_percent", "aux_power_w"):
        assert np.all(a.signal(name) == 0.0), name
    assert np.all(a.signal("gear")[0, -100:] >= 1.0)  # the engine car still shifts its gearbox


def test_engine_car_ignores_the_regen_request(saab: PlantParams) -> None:
    logs = []
    for req in (None, np.array([800.0])):
        plant = Plant(saab)
        plant.reset(cycles.stop(20.0, 3.0, hold_s=0.5))
        log = plant.new_log(300)
        for _ in range(30):
            plant.advance(100, log=log, log_stride=10, regen_torque_request_nm=req)
        logs.append(log)
    assert np.array_equal(logs[0], logs[1], equal_nan=True)


def test_new_signals_are_appended_by_name() -> None:
    for name in ("motor_torque_nm", "motor_speed_rad_s", "battery_voltage_v", "battery_current_a", "battery_power_w",
                 "soc_percent", "motor_winding_temperature_c", "aux_power_w", "motor_max_drive_torque_nm",
                 "motor_max_regen_torque_nm", "regen_request_nm"):
        assert name in LOG_INDEX, name
    for name in ("motor_torque_nm", "motor_speed_rad_s", "battery_voltage_v", "battery_current_a", "soc_percent",
                 "motor_winding_temperature_c"):
        assert name in MEASURED_INDEX and f"meas_{name}" in LOG_INDEX, name
    # the measured block keeps its original signals first (their noise channels and delays are unchanged)
    assert MEASURED_NAMES.index("torque_wheel_rr_nm") < MEASURED_NAMES.index("motor_torque_nm")
    assert LOG_NAMES.index("gear") < LOG_NAMES.index("motor_torque_nm") < LOG_NAMES.index("meas_vehicle_speed_mps")


# ============================================================================ 3. energy on drive cycles


@pytest.fixture(scope="module")
def cycle_runs(bev: PlantParams) -> SimResult:
    """Whole WLTC 3b, the graded TSDC trip, UDDS and HWFET in one batch (coarse log: accounts only)."""
    scen = [cycles.load_cycle(n) for n in ("wltc3b", "tsdc", "udds", "hwfet")]
    return simulate(bev, scen, n_envs=4, log_period_s=1.0)


@pytest.mark.parametrize("env", [0, 1, 2, 3])
def test_bev_energy_balances_close(cycle_runs: SimResult, env: int) -> None:
    e = {k: float(v[env]) for k, v in cycle_runs.energy_balance().items()}
    mech = sum(abs(e[k]) for k in ("drive", "brake_oem", "tyre", "drag", "rolling", "mechanical_change"))
    assert abs(e["residual"]) <= 0.005 * mech and abs(e["residual"]) <= 1e-6 * mech
    # electrical side: battery terminal = motor electrical + inverter loss + aux (nothing left unserved)
    assert abs(e["battery_unserved"]) <= 1e-6 * e["battery_terminal"]
    assert abs(e["electrical_residual"]) <= 1e-6 * e["battery_terminal"]
    # the chain from the battery's chemistry to the wheels, and each link
    assert abs(e["powertrain_residual"]) <= 1e-6 * e["battery_chemical"]
    assert e["battery_chemical"] - e["battery_loss"] == pytest.approx(e["battery_terminal"], rel=1e-9)
    assert e["motor_shaft"] + e["copper_loss"] == pytest.approx(e["motor_electrical"], rel=1e-6)
    assert e["motor_shaft"] - e["drivetrain_loss"] == pytest.approx(e["drive"], rel=1e-6)
    for k in ("copper_loss", "inverter_loss", "drivetrain_loss", "battery_loss", "aux", "tyre", "drag", "rolling"):
        assert e[k] > 0.0, k
    assert e["brake_ehb"] == 0.0  # no EHB fitted


def test_losses_match_their_models(bev: PlantParams, cycle_runs: SimResult) -> None:
    """Aux = P_aux * T; inverter loss between (1/eta - 1) and (1 - eta) of the motor's electrical throughput;
    drivetrain loss the same for the gear efficiency."""
    e = cycle_runs.energy_balance()
    t_end = cycle_runs.plant.time_s
    np.testing.assert_allclose(e["aux"], bev.propulsion.auxiliary_power_w * t_end, rtol=1e-9)
    eta, eta_g = bev.power_electronics.efficiency, bev.propulsion.motor_drivetrain_efficiency
    # with motoring energy M and regen energy R: loss = M (1/eta - 1) + R (1 - eta) >= (1 - eta) (M - R)
    assert np.all(e["inverter_loss"] > (1 - eta) * e["motor_electrical"])
    assert np.all(e["drivetrain_loss"] > (1 - eta_g) * e["drive"])


def test_bev_consumption_in_the_published_range(bev: PlantParams, cycle_runs: SimResult) -> None:
    e = cycle_runs.energy_balance()
    d_100km = cycle_runs.signal("distance_m")[:, -1] / 1e5
    kwh = e["battery_terminal"] / 3.6e6 / d_100km
    # every cycle follows its trace and every drive takes net energy from the battery
    assert np.all(np.array([s["speed_rms_error_kmh"] for s in cycle_runs.summary()]) < 1.0)
    # WLTC 3b: the i3's 13-16 kWh/100 km class (real-world figures include HVAC, left out here). A plausibility
    # band only: no battery-side WLTC figure of the i3 is at hand, so the consumption is pinned by the EPA city
    # and highway figures below (+-15 %), which a 10-point error in the inverter efficiency already breaks
    # (UDDS 9.4 -> 11.4 kWh/100 km against 9.3). WLTC 3b with its extra-high phase costs more than HWFET.
    assert 10.0 < kwh[0] < 16.0
    assert kwh[0] > kwh[3]
    # EPA label of the 2014 i3 (fueleconomy.gov): 137 / 111 MPGe city / highway, 33.7 kWh per gallon; the
    # unadjusted dyno value is the label x 0.7 and the wall-to-battery charging efficiency ~0.87 (estimate)
    for env, mpge in ((2, 137.0), (3, 111.0)):
        epa_battery = 33.7 / mpge * 100.0 / 1.609344 * 0.7 * 0.87
        assert kwh[env] == pytest.approx(epa_battery, rel=0.15), (env, kwh[env], epa_battery)
    summ = cycle_runs.summary()[0]
    assert summ["battery_kwh_per_100km"] == pytest.approx(kwh[0], rel=1e-9)
    assert summ["soc_change_percent"] < 0.0


# ============================================================================ 4. battery identities


@pytest.fixture(scope="module")
def wltc_fine(bev: PlantParams) -> SimResult:
    """The first 300 s of WLTC 3b with a 10 ms log, plus a 1 kW aux trace in its second half."""
    sc = cycles.load_cycle("wltc3b")
    aux = np.where(sc.time_s >= 150.0, 1000.0, 0.0)
    sc = dataclasses.replace(sc, meta={**sc.meta, "aux_power_w": aux})
    return simulate(bev, sc, log_period_s=0.01, duration_s=300.0)


def test_pack_temperature_closes_its_heat_balance(bev: PlantParams, wltc_fine: SimResult) -> None:
    """The logged pack temperature: C (T_end - T_0) = int I^2 R dt - G int (T - T_amb) dt over 300 s of WLTC
    (bev-compact: C 2.3e5 J/K, G 30 W/K, R constant, no RC branch), within the log's trapezoid rule."""
    r = wltc_fine
    t = r.signal("time_s")[0]
    temp, i = r.signal("battery_temperature_c")[0], r.signal("battery_current_a")[0]
    amb = float(np.mean(bev.sim.ambient_temperature_c))
    b = bev.battery
    assert temp[0] == pytest.approx(amb, abs=0.01)  # starts at the ambient (the reset's default)
    heat = float(np.trapezoid(i ** 2 * b.internal_resistance_ohm, t))
    lost = b.thermal_conductance_w_per_k * float(np.trapezoid(temp - amb, t))
    assert heat > 5e3  # a real rise: ~0.05 K
    assert b.heat_capacity_j_per_k * (temp[-1] - temp[0]) == pytest.approx(heat - lost, rel=0.01)


def test_battery_terminal_energy_is_chemical_change_minus_loss(bev: PlantParams, wltc_fine: SimResult) -> None:
    """int V I dt (logged) = 36 Q int_{SOC_end}^{SOC_0} OCV dSOC (from the OCV table) - R int I^2 dt (logged)."""
    r = wltc_fine
    t = r.signal("time_s")[0]
    v, i = r.signal("battery_voltage_v")[0], r.signal("battery_current_a")[0]
    soc0, soc1 = float(r.plant.initial_soc_percent[0]), float(r.plant.battery["soc_percent"][0])
    q = float(r.plant.battery["capacity_ah"][0])
    chem = 36.0 * q * float(ocv_antiderivative(bev, soc0)[0] - ocv_antiderivative(bev, soc1)[0])
    loss = bev.battery.internal_resistance_ohm * time_integral(t, i * i)
    terminal = time_integral(t, v * i)
    assert chem > 0.0 and loss > 0.0
    assert terminal == pytest.approx(chem - loss, rel=0.005)
    e = {k: float(x[0]) for k, x in r.plant.energy_accounts_j().items()}
    assert e["battery_chemical"] == pytest.approx(chem, rel=1e-4)  # fade over the drive ~1e-5
    assert e["battery_terminal"] == pytest.approx(terminal, rel=0.005)
    assert e["battery_loss"] == pytest.approx(loss, rel=0.01)
    # coulomb counting: SOC change = -int I dt / (36 Q)
    assert soc1 - soc0 == pytest.approx(-time_integral(t, i) / (36.0 * q), rel=0.005)


def test_soc_falls_in_propulsion_and_rises_in_regen(wltc_fine: SimResult) -> None:
    r = wltc_fine
    soc, i, tm = r.signal("soc_percent")[0], r.signal("battery_current_a")[0], r.signal("motor_torque_nm")[0]
    dsoc = np.diff(soc)
    drive, regen = (i[1:] > 5.0) & (tm[1:] > 0.0), (i[1:] < -5.0) & (tm[1:] < 0.0)
    assert drive.sum() > 1000 and regen.sum() > 500
    assert np.all(dsoc[drive] < 0.0) and np.all(dsoc[regen] > 0.0)
    # current and motor power agree in sign whenever the motor works hard (the aux load only discharges)
    hard = np.abs(tm * r.signal("motor_speed_rad_s")[0]) > 5000.0
    assert np.all(np.sign(i[hard]) == np.sign(tm[hard]))


def test_aux_trace_adds_to_the_constant_load(bev: PlantParams, wltc_fine: SimResult) -> None:
    r = wltc_fine
    aux = r.signal("aux_power_w")[0]
    t = r.signal("time_s")[0]
    base = bev.propulsion.auxiliary_power_w
    assert np.allclose(aux[t < 149.9], base) and np.allclose(aux[t > 150.1], base + 1000.0)
    # the trace steps between its 0.1 s samples at 149.9 and 150.0 s: a linear ramp there (50 J)
    assert float(r.plant.energy_accounts_j()["aux"][0]) == pytest.approx(base * 300.0 + 1000.0 * 150.05, rel=1e-5)


def test_measured_battery_signals_follow_the_truth(wltc_fine: SimResult) -> None:
    r = wltc_fine
    for name in ("battery_voltage_v", "battery_current_a", "soc_percent", "motor_torque_nm", "motor_speed_rad_s",
                 "motor_winding_temperature_c"):
        np.testing.assert_allclose(r.signal(f"meas_{name}")[0], r.signal(name)[0], rtol=1e-12, atol=1e-9,
                                   err_msg=name)
    assert r.plant.meas[0, MEASURED_INDEX["soc_percent"]] == pytest.approx(float(r.plant.battery["soc_percent"][0]))
    # the vehicle speed sensor reads the undriven (front) wheels of the rear-driven car
    np.testing.assert_allclose(r.signal("meas_vehicle_speed_mps")[0], r.signal("speed_mps")[0], atol=0.05)


# ============================================================================ 5. lift-off regen


@pytest.fixture(scope="module")
def lift_off(bev: PlantParams) -> SimResult:
    """Throttle and brake released at 25 m/s on a flat road: the car's own regen brings it to rest."""
    return simulate(bev, replay(25.0, 0.0, 20.0), log_period_s=0.01)


def test_lift_off_regen_decelerates_as_the_road_load_equation(bev: PlantParams, lift_off: SimResult) -> None:
    r = lift_off
    t, v, a = r.signal("time_s")[0], r.signal("speed_mps")[0], r.signal("accel_mps2")[0]
    c = bev.chassis
    for tt in (2.0, 5.0, 9.0, 12.0):
        k = int(np.argmin(np.abs(t - tt)))
        assert v[k] > 2.5
        force = (c.mass_kg * bev.propulsion.regen_lift_off_decel_mps2
                 + 0.5 * c.air_density_kg_m3 * c.drag_area_m2 * v[k] ** 2 + c.rolling_resistance_coefficient
                 * c.mass_kg * c.gravity_mps2)
        assert a[k] == pytest.approx(-force / effective_mass_kg(bev), rel=0.02), tt
    assert np.all(np.abs(v[t > 19.0]) < 0.05)  # comes to rest (fade, then rolling resistance)
    assert float(r.plant.energy_accounts_j()["brake_oem"][0]) == 0.0  # no pedal: regen and road load only


def test_lift_off_regen_charges_the_battery(bev: PlantParams, lift_off: SimResult) -> None:
    r = lift_off
    v, i, soc = r.signal("speed_mps")[0], r.signal("battery_current_a")[0], r.signal("soc_percent")[0]
    tm, w = r.signal("motor_torque_nm")[0], r.signal("motor_speed_rad_s")[0]
    fast = v > 3.0
    assert np.all(i[fast] < 0.0)  # charging (discharge is positive)
    assert np.all(np.diff(soc[fast]) > 0.0) and soc[fast][-1] > float(r.plant.initial_soc_percent[0])
    assert np.all(r.signal("battery_power_w")[0][fast] < 0.0)
    # the regen torque is the lift-off torque above the fade speed and fades linearly below it
    t_lift = lift_off_torque_nm(bev)
    np.testing.assert_allclose(tm[v > 2.5], -t_lift, rtol=1e-9)
    slow = (v > 0.3) & (v < 1.8)
    v_wheel = w[slow] / bev.propulsion.motor_gear_ratio * bev.wheel.rear_rolling_radius_m
    np.testing.assert_allclose(tm[slow], -t_lift * v_wheel / bev.propulsion.regen_fade_speed_mps, rtol=0.02)
    e = {k: float(x[0]) for k, x in r.plant.energy_accounts_j().items()}
    assert e["battery_terminal"] < 0.0 and e["drive"] < 0.0  # net energy back into the battery
    # recovered at the battery: the kinetic energy less road load and every loss on the way
    ke = 0.5 * effective_mass_kg(bev) * 25.0**2
    assert 0.4 * ke < -e["battery_terminal"] < 0.8 * ke


def test_brake_pedal_adds_friction_on_top_of_lift_off_regen(bev: PlantParams, lift_off: SimResult) -> None:
    braked = simulate(bev, replay(25.0, 0.0, 4.0, pedal_m=0.05), log_period_s=0.01)
    tm = braked.signal("motor_torque_nm")[0]
    np.testing.assert_allclose(tm[braked.signal("speed_mps")[0] > 2.5], -lift_off_torque_nm(bev), rtol=1e-9)
    assert float(braked.plant.energy_accounts_j()["brake_oem"][0]) > 0.0
    assert braked.signal("speed_mps")[0, -1] < lift_off.signal("speed_mps")[0, 399]


# ============================================================================ 6. host regen request


def _regen_request_run(p: PlantParams, request_nm: float, v0: float = 25.0, seconds: float = 20.0) -> np.ndarray:
    plant = Plant(p)
    plant.reset(replay(v0, 0.0, seconds))
    n = int(seconds / 0.01)
    log = plant.new_log(n)
    for _ in range(n // 10):
        plant.advance(100, log=log, log_stride=10, regen_torque_request_nm=np.array([request_nm]))
    return log[0]


@pytest.fixture(scope="module")
def regen_request(bev: PlantParams) -> tuple[PlantParams, np.ndarray]:
    p = bev.replace(**{"propulsion.regen_lift_off_decel_mps2": 0.0})  # the host's request alone
    return p, _regen_request_run(p, 120.0)


def test_regen_request_saturates_at_the_motor_envelope(regen_request) -> None:
    p, lg = regen_request
    L = LOG_INDEX
    tm, tmax, req = lg[:, L["motor_torque_nm"]], lg[:, L["motor_max_regen_torque_nm"]], lg[:, L["regen_request_nm"]]
    assert np.all(req == 120.0)
    np.testing.assert_allclose(-tm, np.minimum(120.0, tmax), rtol=1e-12, atol=1e-12)
    # at speed the battery's charge limit binds: the current sits at max_charge_c_rate * capacity
    fast = lg[:, L["speed_mps"]] > 22.0
    assert fast.sum() > 50 and np.all(tmax[fast] < 120.0)
    np.testing.assert_allclose(lg[fast, L["battery_current_a"]],
                               -p.battery.max_charge_c_rate_per_h * p.battery.capacity_ah, rtol=0.01)
    # and the envelope is vehicle.driveline's, at the logged speed, battery state and inverter efficiency
    k = int(np.flatnonzero(fast)[10])
    bat = D.Battery(p.battery, initial_soc_percent=lg[k - 1, L["soc_percent"]], dt_s=p.sim.physics_dt_s)
    bs, aux, eta = bat.state, p.propulsion.auxiliary_power_w, p.power_electronics.efficiency
    lim = D.Motor(p.motor).limits(lg[k, L["motor_speed_rad_s"]], bs["open_circuit_voltage_v"],
                                  max(bs["discharge_power_limit_w"][0] - aux, 0.0) * eta,
                                  (bs["charge_power_limit_w"][0] + aux) / eta)
    assert tmax[k] == pytest.approx(float(lim["max_regen_torque_nm"][0]), rel=2e-3)
    assert lim["regen_limit"][0] == D.LIMIT_BATTERY


def test_regen_request_saturates_at_low_speed_and_never_reverses(regen_request) -> None:
    p, lg = regen_request
    L = LOG_INDEX
    w, tm = lg[:, L["motor_speed_rad_s"]], lg[:, L["motor_torque_nm"]]
    k, r = p.motor.torque_constant_nm_per_a, p.motor.winding_resistance_ohm
    slow = (w > 0.05) & (w < 5.0)
    assert slow.sum() >= 1
    # braking current at most E / R (Eq 3.11 at V = 0): torque k^2 omega / R, below the request
    np.testing.assert_allclose(-tm[slow], k * k * w[slow] / r, rtol=0.05)
    assert np.all(-tm[slow] < 120.0)
    v = lg[:, L["speed_mps"]]
    assert np.min(v) > -1e-3 and abs(v[-1]) < 0.01 and abs(tm[-1]) < 1.0


def test_regen_request_adds_to_lift_off(bev: PlantParams) -> None:
    lg = _regen_request_run(bev, 20.0, v0=15.0, seconds=2.0)
    tm = lg[:, LOG_INDEX["motor_torque_nm"]]
    np.testing.assert_allclose(tm[5:], -(lift_off_torque_nm(bev) + 20.0), rtol=1e-9)


def test_regen_request_validated(bev: PlantParams) -> None:
    plant = Plant(bev)
    plant.reset(replay(10.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="shape"):
        plant.advance(1, regen_torque_request_nm=np.zeros(2))
    with pytest.raises(ValueError, match=">= 0"):
        plant.advance(1, regen_torque_request_nm=np.array([-5.0]))
    with pytest.raises(ValueError, match="finite"):
        plant.advance(1, regen_torque_request_nm=np.array([np.nan]))


# ============================================================================ 7. motor, brakes, performance


@pytest.fixture(scope="module")
def full_throttle(bev: PlantParams) -> SimResult:
    return simulate(bev, replay(0.0, 1.0, 12.0), log_period_s=0.01)


def test_acceleration_matches_the_manufacturer(full_throttle: SimResult) -> None:
    t, v = full_throttle.signal("time_s")[0], full_throttle.signal("speed_mps")[0]
    # BMW: 0-60 km/h in 3.7 s, 0-100 km/h in 7.2 s (no traction control, no driveline compliance here)
    assert np.interp(60 / 3.6, v, t) == pytest.approx(3.7, rel=0.1)
    assert np.interp(100 / 3.6, v, t) == pytest.approx(7.2, rel=0.1)
    assert np.max(full_throttle.signal("motor_torque_nm")[0]) == pytest.approx(250.0, rel=1e-3)
    assert np.max(full_throttle.signal("motor_torque_nm")[0] * full_throttle.signal("motor_speed_rad_s")[0]) \
        <= 125e3 * (1 + 1e-3)


def test_motor_heat_is_its_copper_loss(bev: PlantParams, full_throttle: SimResult) -> None:
    th = full_throttle.plant.motor_thermal
    e = full_throttle.plant.energy_accounts_j()
    assert float(th["heat_generated_j"][0]) == pytest.approx(float(e["copper_loss"][0]), rel=0.01)
    tw = full_throttle.signal("motor_winding_temperature_c")[0]
    assert tw[0] >= bev.motor.coolant_temperature_c and tw[-1] > tw[0] + 1.0


def test_friction_brakes_without_ehb(bev: PlantParams) -> None:
    """A firm stop from 20 m/s: the OEM brakes do most of the work next to the lift-off regen, the absent EHB
    pads neither brake nor take heat, and the brake thermal networks still conserve energy."""
    r = simulate(bev, cycles.constant_pedal_stop(20.0, 0.05), log_period_s=0.01)
    plant = r.plant
    e = {k: float(v[0]) for k, v in plant.energy_accounts_j().items()}
    ke = 0.5 * effective_mass_kg(bev) * 20.0**2
    assert e["brake_oem"] > 0.4 * ke and e["brake_ehb"] == 0.0 and e["battery_terminal"] < 0.0
    for c in ("fl", "fr", "rl", "rr"):
        assert np.all(r.signal(f"ehb_torque_{c}_nm") == 0.0)
        assert np.all(r.signal(f"ehb_pad_temperature_{c}_c") == bev.sim.ambient_temperature_c)
    assert float(plant.stored_heat_j()[0]) == pytest.approx(e["heat_in"] - e["convected"], rel=1e-9)
    assert e["heat_in"] == pytest.approx(e["brake_oem"], rel=0.01)
    assert r.summary()[0]["peak_decel_mps2"] > 4.0


# ============================================================================ 8. batch


N_BATCH = 8
MASSES_KG = tuple(float(m) for m in np.linspace(1250.0, 1650.0, N_BATCH))


@pytest.fixture(scope="module")
def batch(bev: PlantParams) -> SimResult:
    p = bev.replace(**{"chassis.mass_kg": MASSES_KG})
    return simulate(p, cycles.stop(20.0, 3.0, hold_s=1.0), seeds=range(N_BATCH), log_period_s=0.01)


def test_batch_envs_differ_by_mass(batch: SimResult) -> None:
    e = batch.energy_balance()
    assert np.all(np.abs(batch.signal("speed_mps")[:, -1]) < 0.01)
    # heavier cars recover more and brake more: the same stop holds more kinetic energy
    assert np.all(np.diff(-e["battery_terminal"]) > 0.0)
    assert np.all(np.diff(e["brake_oem"]) > 0.0)


@pytest.mark.parametrize("k", [0, 3, 7])
def test_single_env_equals_its_batch_member(bev: PlantParams, batch: SimResult, k: int) -> None:
    single = simulate(bev.replace(**{"chassis.mass_kg": MASSES_KG[k]}), cycles.stop(20.0, 3.0, hold_s=1.0),
                      seeds=[k], log_period_s=0.01)
    np.testing.assert_allclose(single.log[0], batch.log[k], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(single.plant.meas[0], batch.plant.meas[k], rtol=1e-12, atol=1e-9)
    for name, acc in single.plant.energy_accounts_j().items():
        assert acc[0] == pytest.approx(batch.plant.energy_accounts_j()[name][k], rel=1e-12, abs=1e-9), name
    for f in ("soc_percent", "chemical_energy_j", "terminal_energy_j"):
        assert single.plant.battery[f][0] == pytest.approx(batch.plant.battery[f][k], rel=1e-12, abs=1e-9), f


def test_initial_soc_per_env_and_refused_for_the_engine_car(bev: PlantParams, saab: PlantParams) -> None:
    plant = Plant(bev, n_envs=3)
    plant.reset(replay(10.0, 0.0, 1.0), initial_soc_percent=[30.0, 50.0, 90.0])
    np.testing.assert_array_equal(plant.battery["soc_percent"], [30.0, 50.0, 90.0])
    with pytest.raises(ValueError, match="initial_soc_percent"):
        plant.reset(replay(10.0, 0.0, 1.0), initial_soc_percent=120.0)
    with pytest.raises(ValueError, match="no traction battery"):
        Plant(saab).reset(replay(10.0, 0.0, 1.0), initial_soc_percent=50.0)
    sc = replay(10.0, 0.0, 1.0, meta={"aux_power_w": np.full(5, 100.0)})
    with pytest.raises(ValueError, match=re.escape("meta['aux_power_w']")):
        Plant(bev).reset(sc)
