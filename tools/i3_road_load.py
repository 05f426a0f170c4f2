"""The road load the i3 logs' own force balance gives: a coast-down regression on the drives, no plant run.

The longitudinal accelerometer reads specific force, dv/dt + g sin(grade), so the tractive force at the wheels
is m_eff a_x + F0 + CdA (rho/2) v^2 (+ F1 v) whatever the road's grade: a linear regression of the logged
motor torque's wheel force (torque x gear / rolling radius, through the preset's drivetrain efficiency in
each direction) on a_x, 1 and rho v^2 / 2 (each trip's own air density, MeasuredLog.preset_values) estimates
the effective mass, the constant resistance and the drag area from the logs alone; SAE J2263's coast-down
terms (A, B, C) on driving data. Samples: low-passed at 1 s, every 1 s, above 3 m/s and above -1.2 m/s^2
(harder braking may use the friction brakes, which the logs do not carry). Standard errors clustered by trip
(statsmodels OLS, cluster-robust). Fitted on the odd trips, on the even ones and on all, so the two halves
can be compared (docs/bmw_i3_replay.md, "Each direction on its own").

With --replay the odd trips' fit is put into the plant (chassis.mass_kg = m_eff less the wheels' and rotor's
rotating mass, c_rr = F0 / (chassis.mass_kg g), the drag area) and every trip replayed: the motor's work in
each direction and the battery energy, the electric side at the preset's, with the electric stage's finding
on the odd trips (`regen calibrate --target electric_energy --train odd`: the regenerating efficiency at its
bound 1) and with the inverter efficiency and the base load fitted on the odd trips' electric side (the
logged torque; scipy least squares, plain and robust); the even trips are the held-out ones. Not the
calibration: no selection.

    .venv/bin/python tools/i3_road_load.py [--log DIR] [--linear] [--replay]
"""

from __future__ import annotations

import argparse

import numpy as np
import statsmodels.api as sm
from scipy.optimize import least_squares

from regen_env.reward import effective_mass_kg
from vehicle.identify.replay import EnvSpec, drive_total, prepare_drives, run_envs
from vehicle.logs import GRAVITY_MPS2, low_pass, read_logs
from vehicle.params import load_preset
from vehicle.plant import kernel_params
from vehicle.road import surface_coefficients


def samples(logs, params, min_speed_mps: float = 3.0, min_decel_mps2: float = -1.2, every_s: float = 1.0):
    """(y, X columns a_x, 1, rho v^2 / 2, v; trip index) over every log's usable samples."""
    pr = params.propulsion
    ratio, radius, eta = float(pr.motor_gear_ratio), float(params.wheel.rear_rolling_radius_m), \
        float(pr.motor_drivetrain_efficiency)
    ys, xs, g = [], [], []
    for k, lg in enumerate(logs):
        dt = float(np.median(np.diff(lg.time_s)))
        v = low_pass(lg.signal("speed_mps"), dt, 1.0)
        ax = low_pass(lg.signal("longitudinal_accel_mps2"), dt, 1.0)
        force = low_pass(lg.signal("motor_torque_nm"), dt, 1.0) * ratio / radius
        force = np.where(force > 0, force * eta, force / eta)
        rho = lg.preset_values(ambient=False).get("chassis.air_density_kg_m3", float(params.chassis.air_density_kg_m3))
        ok = (v > min_speed_mps) & (np.gradient(v, dt) > min_decel_mps2)
        idx = np.flatnonzero(ok)[:: max(int(round(every_s / dt)), 1)]
        ys.append(force[idx])
        xs.append(np.c_[ax[idx], np.ones(idx.size), 0.5 * rho * v[idx] ** 2, v[idx]])
        g.append(np.full(idx.size, k))
    return np.concatenate(ys), np.vstack(xs), np.concatenate(g)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", default="../shared/data/bmw_i3_summer")
    ap.add_argument("--linear", action="store_true", help="add the F1 v term (J2263's B)")
    ap.add_argument("--replay", action="store_true", help="replay every trip with the odd trips' road load")
    args = ap.parse_args(argv)
    params = load_preset("bev-compact")
    logs = read_logs(args.log, "bmw-i3")
    y, x, trip = samples(logs, params)
    cols = [0, 1, 2, 3] if args.linear else [0, 1, 2]
    names = ["m_eff_kg", "F0_n", "CdA_m2", "F1_n_per_mps"][: len(cols)]
    kp = kernel_params(params, 1, surface_coefficients("dry", 1), np.zeros(1, dtype=np.int64))[0]
    rot_kg = float(effective_mass_kg(kp)) - float(kp["mass"])  # the plant's sum J / r^2
    print(f"{y.size} samples of {len(logs)} trips; the plant's wheels and rotor add {rot_kg:.0f} kg of rotating "
          f"mass to its chassis.mass_kg")
    fits = {}
    for part, label in ((trip % 2 == 0, "odd trips (A01, A03, ...)"), (trip % 2 == 1, "even trips (A02, ...)"),
                        (np.ones(trip.size, bool), "all trips")):
        res = sm.OLS(y[part], x[part][:, cols]).fit(cov_type="cluster", cov_kwds={"groups": trip[part]})
        ci = res.conf_int()
        est = "  ".join(f"{n} {b:.4g} [{lo:.4g}, {hi:.4g}]" for n, b, (lo, hi) in zip(names, res.params, ci,
                                                                                    strict=True))
        m = res.params[0] - rot_kg
        # the plant's rolling resistance is c_rr times the wheels' normal loads, m g: the chassis mass's
        fits[label] = {"chassis.mass_kg": m,
                       "chassis.rolling_resistance_coefficient": res.params[1] / (m * GRAVITY_MPS2),
                       "chassis.drag_area_m2": res.params[2]}
        print(f"{label:26s} {est}  residual RMS {np.sqrt(res.mse_resid):.0f} N")
        print(f"{'':26s} -> chassis.mass_kg {m:.0f}, rolling resistance F0 / (m g) = "
              f"{res.params[1] / (m * GRAVITY_MPS2):.4f}")
    c = params.chassis
    print(f"preset: chassis.mass_kg {float(c.mass_kg):.0f}, c_rr {float(c.rolling_resistance_coefficient):.4f}, "
          f"CdA {float(c.drag_area_m2):.3f} m^2")
    if args.replay:
        if args.linear:
            ap.error("--replay puts the three-term road load into the plant: leave out --linear")
        replay(params, logs, fits["odd trips (A01, A03, ...)"])
    return 0


def electric_side(params, logs, train: np.ndarray, loss: str) -> dict[str, float]:
    """Inverter efficiency and base load fitted on the training trips' electric side (logged torque): scipy
    least squares on the per-trip energy error (%), loss "linear" or "soft_l1" (at 3 %: the trips whose CAN
    heating is bogus, TripA03 and TripA05 among the odd ones, weigh less)."""
    drives = prepare_drives(params, logs, "electric_energy")
    keys = ("power_electronics.efficiency", "propulsion.auxiliary_power_w")

    def errors(x):
        preds = run_envs(params, drives, [EnvSpec.of(int(i), dict(zip(keys, x, strict=True))) for i in train])
        return np.array([100.0 * (p.energy_j / drives[i].measured_energy_j - 1.0)
                         for p, i in zip(preds, train, strict=True)])

    x0 = [float(params.power_electronics.efficiency), float(params.propulsion.auxiliary_power_w)]
    fit = least_squares(errors, x0, bounds=([0.8, 0.0], [0.99, 2000.0]), diff_step=1e-3, loss=loss, f_scale=3.0)
    return dict(zip(keys, (float(v) for v in fit.x), strict=True))


def replay(params, logs, road: dict[str, float]) -> None:
    n = len(logs)
    odd, even = np.arange(0, n, 2), np.arange(1, n, 2)
    electric = {"the electric stage's finding (regen efficiency 1.0)": {"power_electronics.regen_efficiency": 1.0}}
    for loss in ("linear", "soft_l1"):
        el = electric_side(params, logs, odd, loss)
        electric[f"efficiency {el['power_electronics.efficiency']:.3f}, base load "
                 f"{el['propulsion.auxiliary_power_w']:.0f} W ({loss})"] = el
    mech = {"preset": {}, "road load of the odd trips": road,
            "the same, grade relief 1": {**road, "input.grade_relief": 1.0}}
    shaft = prepare_drives(params, logs, "motor_power")
    specs = [EnvSpec.of(i, v) for v in mech.values() for i in range(n)]
    preds = run_envs(params, shaft, specs, progress=True)
    energy = prepare_drives(params, logs, "battery_energy")
    both = [(tag, v) for tag, v in mech.items()] + [(f"{tag}, {et}", {**v, **ev}) for tag, v in mech.items()
                                                    for et, ev in electric.items()]
    epreds = run_envs(params, energy, [EnvSpec.of(i, v) for _, v in both for i in range(n)], progress=True)
    e_batt = np.array([100.0 * (p.energy_j / energy[i % n].measured_energy_j - 1.0)
                       for i, p in enumerate(epreds)]).reshape(len(both), n)
    print("\nheld-out (even) trips, median |error| % (mean):   driving work   regenerated work   net / gross")
    for k, tag in enumerate(mech):
        rows = []
        for i in range(n):
            w, ref, norm = drive_total(shaft[i])
            got = w @ preds[k * n + i].target
            rows.append([100.0 * (got[0] / ref[0] - 1.0), 100.0 * (got[1] / ref[1] - 1.0),
                         100.0 * float(np.sum(got - ref)) / norm])
        e = np.array(rows)[even]
        print(f"  {tag:34s}" + "".join(f"   {np.median(np.abs(c)):5.2f} ({c.mean():+5.2f})" for c in e.T))
    print("\nbattery energy, median |error| %: all trips / training (odd) / held-out (even); mean over the even ones")
    for (tag, _), e in zip(both, e_batt, strict=True):
        print(f"  {tag:96s} {np.median(np.abs(e)):5.2f} / {np.median(np.abs(e[odd])):5.2f} / "
              f"{np.median(np.abs(e[even])):5.2f}   ({e[even].mean():+5.2f})")


if __name__ == "__main__":
    raise SystemExit(main())
