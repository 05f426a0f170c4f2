"""Models against independent references worked here by hand (not the code's own expressions): a battery step,
the inverter on a drive and a regen step, disc cool-down against Eq 3.7 in the thesis's HIL calibration
procedure (6.3.3.1), and pad friction (EHB parabola, 6.3.1; OEM fade, 6.3.2) up to 600 degC.

These are the tests that kill the mutants of mutants/*.toml which the rest of the suite let through."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle.chain import ChainParams, EmulationChain
from vehicle.driveline import Battery, PowerElectronics, load_driveline_preset
from vehicle.params import load_preset
from vehicle.scenario import Scenario
from vehicle.signals import CORNERS
from vehicle.sim import simulate

SAAB = "saab-93-ehb"


# ------------------------------------------------------------------------------------------ battery
@pytest.fixture(scope="module")
def pack():
    return load_driveline_preset("default").battery


def ocv_by_hand(pack, soc_percent: float) -> float:
    """Pack OCV: cells in series x the cell table, linear between its rows (thesis Fig 11)."""
    rows = sorted(pack.ocv_vs_soc_cell_v)
    for (s0, v0), (s1, v1) in zip(rows, rows[1:], strict=False):
        if s0 <= soc_percent <= s1:
            return pack.cells_in_series * (v0 + (v1 - v0) * (soc_percent - s0) / (s1 - s0))
    raise AssertionError("SOC outside the table")


@pytest.mark.parametrize("power_w", [20e3, -15e3], ids=["discharge", "charge"])
def test_battery_step_worked_by_hand(pack, power_w):
    """V = OCV - I R with (OCV - I R) I = P; SOC falls by I dt / (3600 Q) as a fraction; loss = I^2 R dt."""
    soc0, dt = 50.0, 1.0
    bat = Battery(pack, n_envs=1, initial_soc_percent=soc0, dt_s=dt)
    r, q = pack.internal_resistance_ohm, pack.capacity_ah
    ocv0 = ocv_by_hand(pack, soc0)
    assert ocv0 == pytest.approx(96 * 3.76)
    # C-rate limits: 25C discharge, 15C charge of the 8 Ah pack (the SOC window allows more in 1 s)
    assert bat.state["discharge_current_limit_a"][0] == pytest.approx(pack.max_discharge_c_rate_per_h * q)
    assert bat.state["charge_current_limit_a"][0] == pytest.approx(pack.max_charge_c_rate_per_h * q)
    delivered = bat.step(power_w, dt)[0]
    s = bat.state[0]
    current = (ocv0 - math.sqrt(ocv0**2 - 4.0 * r * power_w)) / (2.0 * r)  # the root near P / OCV
    assert s["current_a"] == pytest.approx(current, rel=1e-9)
    assert abs(current) > 40.0 and np.sign(current) == np.sign(power_w)
    soc1 = soc0 - 100.0 * current * dt / (3600.0 * q)
    assert s["soc_percent"] == pytest.approx(soc1, rel=1e-12)
    ocv_mean = 0.5 * (ocv0 + ocv_by_hand(pack, soc1))
    v = ocv_mean - current * r
    assert s["terminal_voltage_v"] == pytest.approx(v, rel=1e-9)
    assert (v < ocv_mean) == (power_w > 0)  # the resistance drops the voltage discharging, raises it charging
    assert s["resistive_loss_j"] == pytest.approx(current**2 * r * dt, rel=1e-9)
    assert s["chemical_energy_j"] == pytest.approx(ocv_mean * current * dt, rel=1e-9)
    assert delivered == pytest.approx(v * current, rel=1e-9)
    # the step-mean OCV differs from the opening one by under 0.1 %, so the request is met that closely
    assert delivered == pytest.approx(power_w, rel=1e-3)


def test_inverter_power_on_a_drive_and_a_regen_step():
    """Thesis 4.6.3: battery power = P / eta when motoring, P eta when regenerating."""
    dl = load_driveline_preset("default", **{"power_electronics.efficiency": 0.9})
    pe = PowerElectronics(dl.power_electronics, n_envs=2)
    np.testing.assert_allclose(pe.battery_power_w([9e3, -9e3]), [1e4, -8.1e3], rtol=1e-12)


def test_inverter_conduction_loss_is_v0_times_current_both_ways():
    """SEMIKRON application manual 3.3.2: conduction loss V0 |I| on top of the constant efficiency, drawn from
    the battery whether the motor drives or regenerates (worked by hand: 2 V x 50 A = 100 W)."""
    dl = load_driveline_preset("default", **{"power_electronics.efficiency": 0.9,
                                             "power_electronics.conduction_drop_v": 2.0})
    pe = PowerElectronics(dl.power_electronics, n_envs=3)
    np.testing.assert_allclose(pe.battery_power_w([9e3, -9e3, 0.0], [50.0, -50.0, 0.0]),
                               [1e4 + 100.0, -8.1e3 + 100.0, 0.0], rtol=1e-12)


def test_inverter_regen_efficiency_applies_only_while_regenerating():
    """One efficiency per direction (power_electronics.regen_efficiency; 0: the motoring one), worked by hand:
    9 kW motoring / 0.9 = 10 kW drawn; 9 kW regenerating x 0.97 = 8.73 kW charged (x 0.9 = 8.1 kW by default);
    the battery's charge limit seen at the motor is limit / 0.97."""
    for eta_r, charged in ((0.97, -8.73e3), (0.0, -8.1e3)):
        dl = load_driveline_preset("default", **{"power_electronics.efficiency": 0.9,
                                                 "power_electronics.regen_efficiency": eta_r})
        pe = PowerElectronics(dl.power_electronics, n_envs=2)
        np.testing.assert_allclose(pe.battery_power_w([9e3, -9e3], [50.0, -50.0]), [1e4, charged], rtol=1e-12)
        drive, regen = pe.motor_power_limits_w([1e4, 1e4], [9e3, 9e3])
        np.testing.assert_allclose(drive, [9e3, 9e3], rtol=1e-12)
        np.testing.assert_allclose(regen, [9e3 / (eta_r or 0.9)] * 2, rtol=1e-12)


def test_inverter_conduction_loss_reaches_the_bev_energy_account():
    """The plant's BEV books V0 |I| as inverter loss: at 10 m/s under part throttle (below base speed, field
    factor 1, so I = T / k), a 3 V drop adds 3 V x the integral of |T| / k over the 500 physics steps to the
    inverter account and nothing to the motor's electrical energy."""
    from vehicle import cycles
    from vehicle.plant import Plant
    from vehicle.signals import LOG_NAMES

    car = load_preset("bev-compact")
    t = cycles.uniform_time_s(5.0, 0.01)
    sc = Scenario(name="replay", time_s=t, target_speed_mps=np.full_like(t, 10.0), grade=np.zeros_like(t),
                  mode="replay", throttle=np.full_like(t, 0.3), pedal_travel_m=np.zeros_like(t),
                  initial_speed_mps=10.0)
    acc, torque = {}, None
    for vd in (0.0, 3.0):
        plant = Plant(car.replace(**{"power_electronics.conduction_drop_v": vd}))
        plant.reset(sc)
        log = plant.new_log(500)
        plant.advance(500, log=log, log_stride=1)
        acc[vd] = plant.energy_accounts_j()
        torque = log[0, :, LOG_NAMES.index("motor_torque_nm")]
    assert np.all(np.abs(torque) > 10.0)  # the motor drives throughout
    dt = float(np.max(car.sim.physics_dt_s))  # one log row per physics step
    i_abs_as = float(np.sum(np.abs(torque)) * dt / car.motor.torque_constant_nm_per_a)
    d_inv = acc[3.0]["inverter_loss"][0] - acc[0.0]["inverter_loss"][0]
    assert d_inv == pytest.approx(3.0 * i_abs_as, rel=0.01)
    assert acc[3.0]["motor_electrical"][0] == pytest.approx(acc[0.0]["motor_electrical"][0], rel=1e-6)


def test_rear_circuit_follows_the_front_below_the_proportioning_knee():
    """Brake-force proportioning (the rear valve or EBD acts only above its switching pressure; Breuer & Bill,
    Brake Technology Handbook, 2008, 6.4): a light pedal holding the front circuit near 20 bar, below the
    SAAB's 40 bar knee, gives the rear circuit the same pressure; a hard pedal (about 100 bar) gives it less."""
    from vehicle import cycles
    from vehicle.plant import Plant
    from vehicle.signals import LOG_NAMES

    car = load_preset(SAAB)
    tab = np.asarray(car.oem_brake.pedal_map_front_pa)
    out = {}
    for p_target in (20e5, 100e5):
        pedal = float(np.interp(p_target, tab[:, 1], tab[:, 0]))
        t = cycles.uniform_time_s(2.0, 0.01)
        sc = Scenario(name="replay", time_s=t, target_speed_mps=np.full_like(t, 20.0), grade=np.zeros_like(t),
                      mode="replay", throttle=np.zeros_like(t), pedal_travel_m=np.full_like(t, pedal),
                      initial_speed_mps=20.0)
        plant = Plant(car)
        plant.reset(sc)
        n = int(round(1.0 / float(np.max(car.sim.physics_dt_s))))
        log = plant.new_log(n)
        plant.advance(n, log=log, log_stride=1)
        out[p_target] = (log[0, -1, LOG_NAMES.index("oem_pressure_front_pa")],
                         log[0, -1, LOG_NAMES.index("oem_pressure_rear_pa")])
    front, rear = out[20e5]
    assert front == pytest.approx(20e5, rel=0.02)  # the line lag has settled after 1 s
    assert rear == pytest.approx(front, rel=1e-6)
    front, rear = out[100e5]
    assert front == pytest.approx(100e5, rel=0.02) and rear < 0.9 * front


# ------------------------------------------------------------------------------------------ chain inverter
def chain_signals(v_mps: float, radius_m: float, t_engine_nm: float = 0.0, w_engine: float = 200.0) -> dict:
    s = {"vehicle_speed_mps": v_mps, "oem_pressure_front_pa": 0.0, "oem_pressure_rear_pa": 0.0,
         "engine_torque_nm": t_engine_nm, "engine_speed_rad_s": w_engine}
    s.update({f"wheel_speed_{c}_rad_s": v_mps / radius_m for c in CORNERS})
    return s


@pytest.mark.parametrize("mode", ["drive", "regen"])
def test_chain_battery_power_through_the_inverter(mode):
    """One chain period at 5 m/s (below base speed, no field weakening): motor torque from the request, the
    DC-equivalent machine I = T / k, V = k omega + I R (Eq 4.1, 3.16), battery power P / eta or P eta."""
    car = load_preset(SAAB)
    dl = load_driveline_preset("default")
    gear, v = 8.0, 5.0
    radius = car.wheel.front_rolling_radius_m
    w_wheel = v / radius
    if mode == "drive":  # Eq 4.3 with the full hybridisation share: 40 Nm at 150 rad/s of the engine
        params = ChainParams(layout="fwd1", hybrid_share=1.0, auxiliary_power_w=0.0, motor_gear_ratio=gear)
        sig, req = chain_signals(v, radius, t_engine_nm=40.0, w_engine=150.0), [[0.0]]
        t_motor = 40.0 * 150.0 / w_wheel / gear
    else:
        params = ChainParams(layout="fwd1", hybrid_share=0.0, auxiliary_power_w=0.0, motor_gear_ratio=gear,
                             regen_rise_limit_nm_per_s=0.0)  # the step given at once
        sig, req = chain_signals(v, radius), [[400.0]]
        t_motor = -400.0 / gear
    ch = EmulationChain(car, dl, params)
    ch.step(sig, regen_request_nm=req)
    m, eta = dl.motor, dl.power_electronics.efficiency
    w_motor = w_wheel * gear
    current = t_motor / m.torque_constant_nm_per_a
    p_el = (m.torque_constant_nm_per_a * w_motor + current * m.winding_resistance_ohm) * current
    p_batt = p_el / eta if mode == "drive" else p_el * eta
    out = ch.outputs()
    assert out["motor0_field_factor"][0] == 1.0
    assert out["motor0_torque_nm"][0] == pytest.approx(t_motor, rel=1e-9)
    assert out["motor0_current_a"][0] == pytest.approx(current, rel=1e-9)
    assert abs(p_el) > 5e3
    # the battery solves its current with the opening OCV and books V I with the step-mean OCV: < 1e-5 apart
    assert ch.battery_state["delivered_power_w"][0] == pytest.approx(p_batt, rel=1e-5)
    acc = ch.energy_accounts_j()
    assert acc["inverter_loss"][0] == pytest.approx((p_batt - p_el) * params.period_s, rel=1e-9)
    assert acc["inverter_loss"][0] > 0.0


# ------------------------------------------------------------------------------------------ disc cool-down
def constant_speed(v_mps: float, duration_s: float) -> Scenario:
    t = np.arange(int(round(duration_s / 0.1)) + 1) * 0.1
    return Scenario(name=f"constant_{v_mps:g}mps", time_s=t, target_speed_mps=np.full_like(t, v_mps),
                    grade=np.zeros_like(t), mode="follow", initial_speed_mps=v_mps)


def eq_3_7(x: float, y: float, v: np.ndarray) -> np.ndarray:
    """Thesis Eq 3.7, h = X + Y sqrt(v) - v (W/m^2/K, v in m/s), not below zero."""
    return np.maximum(x + y * np.sqrt(np.abs(v)) - np.abs(v), 0.0)


def lumped_cooling_by_hand(disc, t_log: np.ndarray, v_log: np.ndarray, t0_c: float, ambient_c: float) -> np.ndarray:
    """m c(T) dT/dt = -(A_faces h_face(v) + A_vents h_vent(v)) (T - T_amb), Newton's law (Eq 3.6) with Eq 3.7;
    both friction faces of the ring plus the vent channels; c(T) linear between the preset's rows. RK4 in 0.05 s
    steps (the time constant is minutes) for each row of v_log (n_runs, n_samples) on the time grid t_log."""
    faces = 2.0 * math.pi * (disc.outer_radius_m**2 - disc.inner_radius_m**2)
    ct = np.asarray(disc.specific_heat_j_per_kg_k, dtype=float)

    def rate(temp, t):
        v = np.array([np.interp(t, t_log, row) for row in v_log])
        ha = faces * eq_3_7(disc.face_convection_x_w_per_m2_k, disc.face_convection_y_w_s05_per_m25_k, v) \
            + disc.vent_area_m2 * eq_3_7(disc.vent_convection_x_w_per_m2_k, disc.vent_convection_y_w_s05_per_m25_k, v)
        return -ha * (temp - ambient_c) / (disc.mass_kg * np.interp(temp, ct[:, 0], ct[:, 1]))

    out = np.empty(v_log.shape)
    temp, t, h = np.full(v_log.shape[0], t0_c), 0.0, 0.05
    for k, t_next in enumerate(t_log):
        while t < t_next - 1e-9:
            step = min(h, t_next - t)
            k1 = rate(temp, t)
            k2 = rate(temp + 0.5 * step * k1, t + 0.5 * step)
            k3 = rate(temp + 0.5 * step * k2, t + 0.5 * step)
            k4 = rate(temp + step * k3, t + step)
            temp = temp + step * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
            t += step
        out[:, k] = temp
    return out


def test_convection_constants_give_the_cited_disc_cooling_data():
    """The thesis calibrates Eq 3.7 on its HIL rig (6.3.3.1) but prints no constants (Figs 57-58 are plots), so the
    preset's X, Y are held to the published disc cooling data its sources cite (Limpert, Brake Design and Safety,
    ch. 3): ~55 W/m^2/K on the faces at 28 m/s, vents ~1.8x the faces."""
    d = load_preset(SAAB).front_disc
    face = eq_3_7(d.face_convection_x_w_per_m2_k, d.face_convection_y_w_s05_per_m25_k, np.array([28.0]))[0]
    vent = eq_3_7(d.vent_convection_x_w_per_m2_k, d.vent_convection_y_w_s05_per_m25_k, np.array([28.0]))[0]
    assert face == pytest.approx(55.0, rel=0.1)
    assert vent / face == pytest.approx(1.8, rel=0.1)


COOL_S = 40.0
SPEEDS = (1.0, 10.0, 25.0)  # 6.3.3.1: a very low speed for X, then higher speeds for Y


@pytest.fixture(scope="module", params=["lumped", "pie", "radial"])
def cool_down(request):
    """6.3.3.1: discs heated to 550 degC, released, left to cool at constant speed, for several speeds."""
    model = request.param
    car = load_preset(SAAB, **{"front_disc.model": model, "rear_disc.model": model})
    r = simulate(car, [constant_speed(v, COOL_S) for v in SPEEDS], n_envs=len(SPEEDS), initial_temperature_c=550.0,
                 log_period_s=0.5, duration_s=COOL_S)
    return model, car, r


def test_disc_cool_down_follows_eq_3_7(cool_down):
    model, car, r = cool_down
    e = r.energy_balance()
    assert np.all(e["brake_oem"] == 0.0) and np.all(e["brake_ehb"] == 0.0)  # no heat enters: pure cool-down
    t, v = r.signal("time_s"), r.signal("speed_mps")
    assert np.max(np.abs(v - np.asarray(SPEEDS)[:, None])) < 0.3
    amb = car.sim.ambient_temperature_c
    # The reference is the disc alone. Its pads start as hot, convect little and feed the cooling disc through
    # the contact (their heat capacity is 15 % of the front disc's, 34 % of the rear's), and the radial disc's
    # surface layers cool ahead of its core: both only slow the mean disc down, by 1.0-2.6 % of the drop over
    # these 40 s (measured for all three models). So the model may cool up to 3 % less than Eq 3.7 alone, never
    # more; a 10 % error in h, area, mass or time step falls outside.
    for disc, stem in ((car.front_disc, "fl"), (car.rear_disc, "rl")):
        sim = r.signal(f"disc_temperature_{stem}_c")
        ref = lumped_cooling_by_hand(disc, t[0], v, 550.0, amb)
        for k, speed in enumerate(SPEEDS):
            drop_sim, drop_ref = 550.0 - sim[k, -1], 550.0 - ref[k, -1]
            assert drop_ref > 10.0, (stem, speed)  # a clear cool-down even at the lowest speed
            assert 0.0 < 1.0 - drop_sim / drop_ref < 0.03, (model, stem, speed, drop_sim, drop_ref)
    # faster air cools faster (Eq 3.7 rises with v up to v = Y^2 / 4, far above these speeds)
    drops = 550.0 - r.signal("disc_temperature_fl_c")[:, -1]
    assert np.all(np.diff(drops) > 0.0)


# ------------------------------------------------------------------------------------------ pad friction
HOT_C = (300.0, 400.0, 500.0, 600.0)


@pytest.fixture(scope="module")
def hot_discs():
    car = load_preset(SAAB)
    return car, simulate(car, constant_speed(15.0, 1.0), n_envs=len(HOT_C), initial_temperature_c=list(HOT_C),
                         log_period_s=0.1, duration_s=1.0)


def test_oem_pad_friction_fades_at_high_temperature(hot_discs):
    """Thesis 6.3.2: the OEM pad friction 'drops continuously as the temperature increases' beyond its
    0.41-0.43 level at low to medium temperature: strictly falling from 300 to 600 degC, well below 0.41."""
    _, r = hot_discs
    temp = r.signal("disc_surface_temperature_fl_c")[:, -1]
    mu = r.signal("mu_oem_fl")[:, -1]
    np.testing.assert_allclose(temp, HOT_C, atol=5.0)
    assert np.all(np.diff(mu) < -0.01), mu
    assert mu[0] <= 0.43 and mu[-1] < 0.41 - 0.05


def test_ehb_pad_friction_is_the_thesis_parabola(hot_discs):
    """Thesis 6.3.1: EHB pad friction parabolic in disc temperature, peak ~0.1 below the maker's ~0.45."""
    car, r = hot_discs
    e = car.ehb
    assert e.pad_mu_peak == pytest.approx(0.45 - 0.1)
    for c in CORNERS:
        temp = r.signal(f"disc_surface_temperature_{c}_c")[:, -1]
        mu = r.signal(f"mu_ehb_{c}")[:, -1]
        expected = np.maximum(e.pad_mu_peak - e.pad_mu_curvature_per_k2 * (temp - e.pad_mu_peak_temperature_c) ** 2,
                              e.pad_mu_floor)
        # the EHB pads sit on the outer part of the ring, a few tenths of a K off the OEM contact temperature
        np.testing.assert_allclose(mu, expected, atol=2e-3)
    assert mu[-1] < mu[0] - 0.05  # 600 degC is far past the 250 degC peak


@pytest.mark.parametrize("system", ["ehb", "oem_brake"])
def test_pad_friction_follows_pressure_and_sliding_speed(system):
    """<system>.pad_mu_per_pa and pad_mu_per_sliding_mps: the caliper torque is Eq 3.1 with the pad friction
    mu(T) (1 + c_p (p - p_ref) + c_v (|omega| r_eff - v_ref)), per env, while the car coasts from 25 m/s under a
    rising pressure (an EHB request ramp, or the pedal); both 0 is Eq 3.1 as it was."""
    from vehicle import cycles

    cp, cv = (0.0, -0.06e-6, 0.0, 0.05e-6), (0.0, 0.0, -0.012, 0.008)
    car = load_preset(SAAB).replace(**{f"{system}.pad_mu_per_pa": cp, f"{system}.pad_mu_per_sliding_mps": cv,
                                       f"{system}.pad_mu_reference_pressure_pa": 1.5e6,
                                       f"{system}.pad_mu_reference_sliding_speed_mps": 6.0})
    sc = cycles.ehb_ramp(5e5, corners=(0, 1, 2, 3), v0_mps=25.0, duration_s=8.0, max_pressure_pa=3.5e6)
    if system == "oem_brake":
        travel = np.minimum(0.012 * np.maximum(sc.time_s - 0.5, 0.0), 0.06)
        sc = Scenario(name="pedal_ramp", time_s=sc.time_s, target_speed_mps=sc.target_speed_mps, grade=sc.grade,
                      mode="replay", pedal_travel_m=travel, throttle=np.zeros_like(travel), initial_speed_mps=25.0,
                      neutral=True)
    r = simulate(car, sc, n_envs=4, log_period_s=0.05, duration_s=8.0)
    sec = getattr(car, system)
    name = "ehb" if system == "ehb" else "oem"
    pressure = "ehb_pressure" if system == "ehb" else "oem_wheel_pressure"
    for k, c in enumerate(CORNERS):
        ax = "front" if k < 2 else "rear"
        r_eff = float(getattr(sec, f"{ax}_effective_radius_m"))
        gain = float(getattr(sec, f"{ax}_pistons_per_pad")) * math.pi * float(
            getattr(sec, f"{ax}_piston_diameter_m")) ** 2 / 4.0 * 2.0 * r_eff
        p, w = r.signal(f"{pressure}_{c}_pa"), r.signal(f"wheel_speed_{c}_rad_s")
        torque, mu = r.signal(f"{name}_torque_{c}_nm"), r.signal(f"mu_{name}_{c}")
        on = (p > 3e5) & (w > 2.0)  # braking, the wheel turning (a held wheel brakes less than its capacity)
        assert on.sum(axis=1).min() > 40 and (p[on].max() - p[on].min()) > 2e6
        factor = 1.0 + np.array(cp)[:, None] * (p - 1.5e6) + np.array(cv)[:, None] * (w * r_eff - 6.0)
        np.testing.assert_allclose(torque[on], (gain * mu * p * factor)[on], rtol=2e-3)
        assert np.ptp(factor[1][on[1]]) > 0.1 and np.ptp(factor[2][on[2]]) > 0.04  # both terms at work
    with pytest.raises(ValueError, match="pad_mu_per_pa"):
        load_preset(SAAB).replace(**{f"{system}.pad_mu_per_pa": 5e-7})


def test_oem_pad_friction_level_and_temperature_coefficient_scale_the_table():
    """oem_brake.pad_mu_scale_ratio and pad_mu_fade_per_k2 (the calibration's OEM mu(T) extension): mu = scale *
    table(T) * (1 - q (T - 20 degC)^2), per env, at the temperature the friction follows (~300 degC here: pads
    and discs start there and nothing brakes)."""
    scale, fade = (1.0, 0.9, 1.0, 1.1), (0.0, 0.0, 2e-6, 1e-6)
    car = load_preset(SAAB).replace(**{"oem_brake.pad_mu_scale_ratio": scale, "oem_brake.pad_mu_fade_per_k2": fade})
    r = simulate(car, constant_speed(15.0, 1.0), n_envs=4, initial_temperature_c=300.0, log_period_s=0.1,
                 duration_s=1.0)
    for c in CORNERS:
        mu = r.signal(f"mu_oem_{c}")[:, -1]
        temp = r.signal(f"disc_surface_temperature_{c}_c")[:, -1]
        np.testing.assert_allclose(temp, temp[0], atol=0.5)
        expected = np.array(scale) * (1.0 - np.array(fade) * (temp - 20.0) ** 2)
        np.testing.assert_allclose(mu / mu[0], expected, rtol=6e-3)  # 5 K off 300 degC moves q (T - 20)^2 by 0.0056
    with pytest.raises(ValueError, match="pad_mu_fade_per_k2"):
        load_preset(SAAB).replace(**{"oem_brake.pad_mu_fade_per_k2": 1e-4})
