"""A generator of "measured" BEV drives for the calibration tests: the plant with an effect the nominal preset
lacks, realistic sensor noise and quantisation, several drives of different cycles and ambient temperatures.

The effect, its size and the noise come from a seed; the code under test (vehicle.identify) never sees them.
Effects are injected by the generator's own means (preset fields, the logged signals), not through the
library under test. `TRUTH` names each effect by the library name the pipeline should report.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vehicle.cycles import load_cycle
from vehicle.logs import MeasuredLog
from vehicle.params import load_preset
from vehicle.sim import simulate

SEGMENT_S = 30.0
# twelve 30 s stretches of seven cycles, each with an acceleration and a deceleration from >= 45 km/h (every
# real drive starts and ends somewhere): (cycle, start s)
CYCLES = (("udds", 385.0), ("hwfet", 615.0), ("us06", 560.0), ("wltc3b", 770.0), ("nedc", 1100.0), ("tsdc", 235.0),
          ("udds", 585.0), ("hwfet", 135.0), ("us06", 115.0), ("wltc3b", 1365.0), ("tsdc", 80.0), ("wltc3a", 900.0))
# library name -> (how the generator injects it, low, high); sizes chosen to move drive energy by >= ~5 %
TRUTH = {
    "auxiliary_base_load": ("propulsion.auxiliary_power_w+", 500.0, 900.0),
    "auxiliary_load_vs_ambient": ("aux_per_k", 40.0, 70.0),
    "heating_signal_gain": ("heating_gain", 0.3, 0.6),
    "mass": ("chassis.mass_kg", 1600.0, 1700.0),
    "aero_drag": ("chassis.drag_area_m2", 0.95, 1.1),
    "rolling_resistance": ("chassis.rolling_resistance_coefficient", 0.013, 0.016),
    "grade_offset": ("grade_offset", 0.006, 0.009),
    "inverter_efficiency": ("power_electronics.efficiency", 0.82, 0.85),
    "drivetrain_efficiency": ("propulsion.motor_drivetrain_efficiency", 0.88, 0.91),
    "regen_lift_off": ("propulsion.regen_lift_off_decel_mps2", 0.5, 0.7),
    "regen_charge_power_limit": ("battery.max_charge_c_rate_per_h", 0.5, 0.6),
    "battery_current_sensor": ("current_gain", 1.07, 1.10),
    "speed_sensor_gain": ("speed_gain", 1.05, 1.08),
    # added 2026-12-25 (seeds 13-15, so that seeds 0-12 keep their effects)
    "regen_limit_vs_soc": ("battery.charge_derate_start_soc_percent", 52.0, 58.0),
    "regen_limit_vs_temperature": ("battery.charge_derate_per_k", 0.04, 0.06),
    "regen_fade_speed": ("propulsion.regen_fade_speed_mps", 5.0, 7.0),
    # added 2026-12-25 later (seed 16): a hill of this amplitude (rise over run, one sine period per drive,
    # zero mean) that the logged grade lacks and the logged accelerometer sees; the truth is its weight, 1
    "grade_relief": ("relief", 0.03, 0.04),
    # added 2026-12-25, evening (seed 17): the road load scaled by s as the i3's force balance has it, mass
    # (1 + s), rolling resistance (1 + 5 s), drag area (1 - 3 s); the truth is the mass
    "road_load": ("road_load", 0.08, 0.12),
}
ADDED = ("regen_limit_vs_soc", "regen_limit_vs_temperature", "regen_fade_speed", "grade_relief", "road_load")
ACCEL_NOISE_MPS2, ACCEL_STEP_MPS2 = 0.05, 0.01  # the logged accelerometer's noise and resolution
# stop-and-go stretches for the fade speed (only a stop shows where the lift-off regen fades out): 30 s ending
# 5 s after a stop from >= 40 km/h, found in the cycles' speed traces
STOP_CYCLES = (("udds", 99.9), ("us06", 15.9), ("wltc3a", 960.8), ("udds", 307.9), ("nedc", 1133.9),
               ("tsdc", 182.9), ("udds", 479.8), ("us06", 467.9), ("wltc3b", 1426.8), ("udds", 740.7),
               ("wltc3b", 1769.9), ("udds", 594.9))
# effects of the electric-side library (electric_energy target) that the battery_energy library does not have
ELECTRIC_TRUTH = {
    "motor_copper_loss": ("motor.winding_resistance_ohm", 0.08, 0.12),
    "inverter_conduction_loss": ("power_electronics.conduction_drop_v", 4.0, 8.0),
    "inverter_regen_efficiency": ("power_electronics.regen_efficiency", 0.95, 0.99),
}
DRIFT_W = 9000.0
AMBIENT_C = (-7.0, -3.0, 1.0, 5.0, 9.0, 13.0, 17.0, 21.0, 25.0, 29.0, 33.0, 36.0)
HEATING_BELOW_C, AIRCON_ABOVE_C = 15.0, 24.0  # heating logged in the cold drives, A/C in the hot ones


def effect_of_seed(seed: int) -> str:
    """Seeds 0..len(TRUTH)-1 draw every effect once: the first thirteen in an order fixed by the generator's own
    master seed, then the ones ADDED later, in their order."""
    names = sorted(n for n in TRUTH if n not in ADDED)
    k = seed % len(TRUTH)
    if k >= len(names):
        return ADDED[k - len(names)]
    return names[int(np.random.default_rng(20261216).permutation(len(names))[k])]


def make_drives(seed: int, effect: str | None, n_drives: int = 12) -> tuple[list[MeasuredLog], dict]:
    """n_drives measured logs and the truth {"effect", "value", "values"}; effect None: no effect, "drift": a
    slow power disturbance in the battery current signal, one sine period over each drive (outside the
    library); a tuple of TRUTH names: all of them at once ("values": name -> value)."""
    rng = np.random.default_rng([seed, 991])
    base = load_preset("bev-compact").replace(**{"sim.physics_dt_s": 0.005})
    truth: dict = {"effect": effect, "value": None}
    sets: dict = {}
    aux_per_k = heating_gain = current_gain = 0.0
    grade_offset, speed_gain, relief = 0.0, 1.0, 0.0
    several = isinstance(effect, tuple)
    for eff in (effect if several else (effect,)):
        if eff not in TRUTH and eff not in ELECTRIC_TRUTH:
            continue
        how, lo, hi = TRUTH.get(eff) or ELECTRIC_TRUTH[eff]
        val = float(rng.uniform(lo, hi))
        truth.setdefault("values", {})[eff] = val
        truth["value"] = val
        if how.endswith("+"):
            key = how[:-1]
            sets[key] = float(np.mean(getattr(base.propulsion, key.split(".")[1]))) + val
        elif "." in how:
            sets[how] = val
        elif how == "aux_per_k":
            aux_per_k = val
        elif how == "heating_gain":
            heating_gain = val
        elif how == "current_gain":
            current_gain = val
        elif how == "grade_offset":
            grade_offset = val
        elif how == "speed_gain":
            speed_gain = val
        elif how == "road_load":
            c = base.chassis
            sets["chassis.mass_kg"] = float(c.mass_kg) * (1.0 + val)
            sets["chassis.rolling_resistance_coefficient"] = float(c.rolling_resistance_coefficient) * (1.0 + 5.0 * val)
            sets["chassis.drag_area_m2"] = float(c.drag_area_m2) * (1.0 - 3.0 * val)
            truth["values"][eff] = truth["value"] = sets["chassis.mass_kg"]
        elif how == "relief":
            relief = val
            truth["values"][eff] = truth["value"] = 1.0  # the accelerometer sees all of it
    params = base.replace(**sets) if sets else base
    # a derating shows only where it acts: a winter campaign (20 K colder) for the cold derating, drives that
    # start near full for the high-SOC one (the pipeline is not told)
    winter = 20.0 if effect == "regen_limit_vs_temperature" else 0.0
    soc_lo, soc_hi = (80.0, 94.0) if effect == "regen_limit_vs_soc" else (50.0, 90.0)
    amb = np.array(AMBIENT_C[:n_drives]) - winter + rng.uniform(-1.5, 1.5, n_drives)
    scen, heat, ac, hills = [], [], [], []
    for k in range(n_drives):
        name, t0 = (STOP_CYCLES if effect == "regen_fade_speed" else CYCLES)[k % len(CYCLES)]
        cyc = load_cycle(name, dt_s=0.1)
        i0 = int(t0 / 0.1)
        n = int(SEGMENT_S / 0.1) + 1
        v = cyc.target_speed_mps[i0:i0 + n]
        t = np.arange(len(v)) * 0.1
        g = np.full_like(v, float(rng.uniform(-0.01, 0.01)))
        hill = relief * np.sin(2.0 * np.pi * t / t[-1])
        hills.append(hill)
        h_log = np.full_like(v, 2500.0 if amb[k] < HEATING_BELOW_C else 0.0)
        a_c = np.full_like(v, 600.0 if amb[k] > AIRCON_ABOVE_C else 0.0)
        h_true = h_log * (heating_gain if heating_gain else 1.0)
        aux_extra = aux_per_k * abs(amb[k] - 20.0)  # conditioning load, V-shaped around 20 degC
        sc = dataclasses.replace(cyc, name=f"{name}_{k}", time_s=t, target_speed_mps=v, grade=g + hill + grade_offset,
                                 initial_speed_mps=float(v[0]),
                                 meta={"aux_power_w": np.maximum(h_true + a_c + aux_extra, 0.0)})
        scen.append(sc)
        heat.append(h_log)
        ac.append(a_c)
    res = simulate(params, scen, n_envs=n_drives, log_period_s=0.1, seeds=[seed * 100 + k for k in range(n_drives)],
                   initial_temperature_c=list(amb), initial_soc_percent=list(rng.uniform(soc_lo, soc_hi, n_drives)))
    logs = []
    for k in range(n_drives):
        t = res.signal("time_s")[k]
        m = t <= SEGMENT_S + 1e-9
        t = t[m]
        cur = res.signal("meas_battery_current_a")[k][m]
        if current_gain:
            cur = cur * current_gain
        if effect == "drift":
            # a slow power disturbance, one sine period over each drive (4.5 kW amplitude): zero mean, zero at
            # both ends (so the scored windows keep the drive's energy), and no library effect can express it
            phase = 2.0 * np.pi * (t - t[0]) / (t[-1] - t[0])
            cur = cur + DRIFT_W / 2 * np.sin(phase) / res.signal("meas_battery_voltage_v")[k][m]
            truth["value"] = DRIFT_W
        cur = np.round((cur + rng.normal(0, 0.5, cur.shape)) / 0.1) * 0.1
        volt = np.round((res.signal("meas_battery_voltage_v")[k][m] + rng.normal(0, 0.2, cur.shape)) / 0.1) * 0.1
        speed = np.round(np.maximum(speed_gain * res.signal("speed_mps")[k][m] + rng.normal(0, 0.03, cur.shape), 0)
                         * 360) / 360
        accel = res.signal("meas_longitudinal_accel_mps2")[k][m]
        noise = np.random.default_rng([seed, 992, k]).normal(0, ACCEL_NOISE_MPS2, accel.shape)  # the others' draws kept
        accel = np.round((accel + noise) / ACCEL_STEP_MPS2) * ACCEL_STEP_MPS2
        sig = {"speed_mps": speed, "battery_current_a": cur, "battery_voltage_v": volt,
               "grade": scen[k].grade[: len(t)] - grade_offset - hills[k][: len(t)],
               "longitudinal_accel_mps2": accel,
               "heating_power_w": heat[k][: len(t)], "aircon_power_w": ac[k][: len(t)],
               "ambient_temperature_c": np.full(len(t), amb[k]),
               "battery_temperature_c": np.round(res.signal("battery_temperature_c")[k][m]),
               "soc_percent": np.round(res.signal("soc_percent")[k][m], 1),
               "motor_torque_nm": res.signal("meas_motor_torque_nm")[k][m],
               "motor_speed_rad_s": res.signal("meas_motor_speed_rad_s")[k][m]}
        logs.append(MeasuredLog(name=f"drive{k}", time_s=t, signals=sig, meta={"format": "table"}))
    return logs, truth


def print_hidden_table(made: list, results: list, digits: int = 2) -> None:
    """The docs' Markdown table of hidden-effect seeds: made [(logs, truth)], results the calibrations."""
    print("| seed | injected | value | top finding | estimate [95 % CI] | not separable | median held-out error "
          "before -> after (%) | p |")
    print("|---|---|---|---|---|---|---|---|")
    for s, ((_, truth), r) in enumerate(zip(made, results, strict=True)):
        j = r.as_json()
        f = j["findings"][0] if j["findings"] else None
        row = next(c for c in j["candidates"] if c["effect"] == truth["effect"])
        p = (f["parameters"] if f and f["effect"] == truth["effect"] else row["parameters"])[0]
        print(f"| {s} | {truth['effect']} | {truth['value']:.4g} | {f['effect'] if f else 'none'} | "
              f"{p['value']:.4g} [{p['ci'][0]:.4g}, {p['ci'][1]:.4g}] | "
              f"{'; '.join('/'.join(x) for x in j['not_separable']) or '-'} | "
              f"{j['baseline']['median_held_out_error']:.{digits}f} -> "
              f"{j['final']['median_held_out_error']:.{digits}f} | "
              f"{f['p_value'] if f else row['p_value']:.4f} |")


def _table() -> None:
    """Print what the pipeline finds per seed (docs/calibration.md): `python tests/identify_synth.py`."""
    import time

    from vehicle.identify import calibrate_many

    bev = load_preset("bev-compact")
    t0 = time.perf_counter()
    made = [make_drives(s, effect_of_seed(s)) for s in range(len(TRUTH))]
    res = calibrate_many(bev, [m[0] for m in made])
    print_hidden_table(made, res)
    t1 = time.perf_counter()
    sets = [make_drives(s, None)[0] for s in range(20)] + [make_drives(7, "drift")[0]]
    res = calibrate_many(bev, sets)
    for s, r in enumerate(res):
        j = r.as_json()
        best = min(j["candidates"], key=lambda c: c["p_value"])
        print(f"{'drift' if s == 20 else f'effect-free {s}'}: findings {[f['effect'] for f in j['findings']]}, "
              f"median error {j['baseline']['median_held_out_error']:.2f} %, smallest screening p "
              f"{best['p_value']:.4f} ({best['effect']}, mean error {best['mean_held_out_error']:.2f} % from "
              f"{np.mean(np.abs(list(j['baseline']['per_drive'].values()))):.2f} %), unexplained "
              f"{[u['signal'] for u in j['unexplained']]}")
    print(f"wall: hidden {t1 - t0:.0f} s, effect-free + drift {time.perf_counter() - t1:.0f} s")


if __name__ == "__main__":
    _table()
