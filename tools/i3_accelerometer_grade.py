"""Does the i3's elevation miss road relief? Its longitudinal accelerometer says so; the battery energy does not care.

An accelerometer reads specific force, dv/dt + g sin(theta), so (a_x - dv/dt) / g is the road grade seen by the
car (Sahlholm and Johansson, Control Eng. Practice 18 (2010): road grade from GPS altitude fused with vehicle
sensors). Per trip this prints the least-squares slope of that grade (low-passed, 10 s) on the grade the replay
takes from the GPS elevation (vehicle/logs.py grade()), their correlation and spreads. With --replay it also
replays every trip with the fused grade, grade() plus the accelerometer's relief above --tau-s
(MeasuredLog.grade_relief, what the calibration's grade_relief effect weighs), and prints the per-trip
shaft-work (motor_power) and battery-energy errors with the elevation's grade and the fused one, at the
preset's mass and at --mass. Not the calibration: no fit, no selection (docs/bmw_i3_replay.md, "The
accelerometer's grade").

    .venv/bin/python tools/i3_accelerometer_grade.py [--replay] [--tau-s 60] [--mass 1541]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from vehicle.identify import fit as F
from vehicle.identify.replay import EnvSpec, prepare_drives, run_envs
from vehicle.logs import low_pass, read_logs
from vehicle.params import load_preset


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", default="../shared/data/bmw_i3_summer")
    ap.add_argument("--replay", action="store_true")
    ap.add_argument("--tau-s", type=float, default=60.0)
    ap.add_argument("--mass", type=float, default=1541.0, help="a second mass to replay at (kg; the shaft "
                    "work's calibrated 1541)")
    args = ap.parse_args(argv)
    logs = read_logs(args.log, "bmw-i3")
    xs, ys = [], []
    print("trip     slope   r     std(elevation grade) std(accelerometer grade)   (10 s low-pass, above 5 m/s)")
    for lg in logs:
        dt = float(np.median(np.diff(lg.time_s)))
        ge = low_pass(lg.grade(), dt, 10.0 / (2 * np.pi))
        ga = low_pass(lg.accelerometer_grade(), dt, 10.0 / (2 * np.pi))
        ok = low_pass(lg.signal("speed_mps"), dt, 10.0 / (2 * np.pi)) > 5.0
        x, y = ge[ok], ga[ok]
        if x.std() < 1e-4:
            print(f"{lg.name:8s} (no elevation relief logged) std(accelerometer grade) {y.std():.4f}")
            continue
        slope = float(np.polyfit(x, y, 1)[0])
        print(f"{lg.name:8s} {slope:6.3f} {np.corrcoef(x, y)[0, 1]:5.2f}   {x.std():.4f}               {y.std():.4f}")
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    print(f"pooled: slope {np.polyfit(x, y, 1)[0]:.3f}, r {np.corrcoef(x, y)[0, 1]:.2f}, "
          f"std {x.std():.4f} (elevation) against {y.std():.4f} (accelerometer)")
    if not args.replay:
        return 0
    params = load_preset("bev-compact")
    masses = {"preset mass": {}, f"{args.mass:g} kg": {"chassis.mass_kg": args.mass}}
    for target in ("motor_power", "battery_energy"):
        drives = prepare_drives(params, logs, target)
        fused = [dataclasses.replace(d, scenario=dataclasses.replace(d.scenario, grade=np.interp(
            d.scenario.time_s + lg.time_s[0], lg.time_s, lg.grade() + lg.grade_relief(args.tau_s))))
            for lg, d in zip(logs, drives, strict=True)]
        allds = drives + fused
        specs, tags = [], []
        for src, off in (("elevation", 0), ("fused", len(drives))):
            for mt, vals in masses.items():
                specs += [EnvSpec.of(off + i, vals) for i in range(len(drives))]
                tags.append(f"{src}, {mt}")
        preds = run_envs(params, allds, specs, progress=True)
        errs = F.drive_errors([allds[s.drive] for s in specs], [p.target for p in preds]).reshape(len(tags), -1)
        even = np.arange(1, len(drives), 2)
        print(f"\n{target}: per-drive error (%), median over all trips / the even (held-out) ones")
        for tag, e in zip(tags, errs, strict=True):
            print(f"  {tag:28s} {np.median(np.abs(e)):6.2f} / {np.median(np.abs(e[even])):6.2f}   mean {e.mean():+.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
