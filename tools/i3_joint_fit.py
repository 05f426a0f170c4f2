"""How far can the battery-energy library's effects go on the BMW i3 summer trips at all? (docs/bmw_i3_replay.md)

One batched linearisation of several effects over all 32 trips (vehicle.identify.fit.linearise), then every
subset of up to --max-effects of them fitted (bounded least squares on the linearised model) on the odd trips
and scored on the even ones, the calibration's fixed split. --speed-gain S replays each trip at its logged
speed / S first (a speed signal that reads S times the true speed, as UN R39 lets a speedometer read high; the
grade from elevation over the logged distance is then S times too flat; the library's speed_sensor_gain
transform, held at S), to test that cause; --effects speed_sensor_gain fits it instead. Not the
calibration: no selection, no significance, the held-out half scores every subset (an upper bound on what the
pipeline could reach with these effects).

    .venv/bin/python tools/i3_joint_fit.py --speed-gain 1.0 --speed-gain 1.06
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import time

import numpy as np

from vehicle.identify import fit as F
from vehicle.identify.library import effects_for
from vehicle.identify.replay import _scenario_for, prepare_drives
from vehicle.logs import read_logs
from vehicle.params import load_preset

DEFAULT_EFFECTS = ("mass", "aero_drag", "rolling_resistance", "auxiliary_base_load", "heating_signal_gain",
                   "inverter_regen_efficiency")


def _library(params) -> dict:
    """The battery_energy effects and the electric side's (scored on battery energy here) by name."""
    lib = {e.name: e for e in effects_for(params, "battery_energy")}
    for e in effects_for(params, "electric_energy"):
        lib.setdefault(e.name, dataclasses.replace(e, target="battery_energy"))
    return lib


def _at_speed_gain(d, gain: float):
    """The drive replayed as if its logged speed read gain times the true one (the library's speed_sensor_gain
    input transform, held fixed here)."""
    return d if gain == 1.0 else dataclasses.replace(d, scenario=_scenario_for(d, {"input.speed_gain": gain}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", default="../shared/data/bmw_i3_summer")
    ap.add_argument("--effects", default=",".join(DEFAULT_EFFECTS))
    ap.add_argument("--speed-gain", type=float, action="append", default=None)
    ap.add_argument("--max-effects", type=int, default=3)
    ap.add_argument("--top", type=int, default=8)
    args = ap.parse_args(argv)
    params = load_preset("bev-compact")
    lib = _library(params)
    effs = [lib[n] for n in args.effects.split(",")]
    drives0 = prepare_drives(params, read_logs(args.log, "bmw-i3"), "battery_energy")
    train = list(range(0, len(drives0), 2))  # TripA01, A03, ...: the calibration's --train odd
    test = list(range(1, len(drives0), 2))
    for gain in args.speed_gain or [1.0]:
        drives = [_at_speed_gain(d, gain) for d in drives0]
        model = F.Model(effs, [e.theta0 for e in effs])
        t0 = time.time()
        lin = F.linearise(params, drives, [model], progress=True)[0]
        nominal = F.drive_errors(drives, lin.y0)
        print(f"speed gain {gain:g}: nominal median |error| held out {np.median(np.abs(nominal[test])):.2f} %, "
              f"training {np.median(np.abs(nominal[train])):.2f} % ({time.time() - t0:.0f} s)")
        cols, k = [], 0
        for e in effs:
            cols.append(list(range(k, k + len(e.params))))
            k += len(e.params)
        rows = []
        for r in range(1, args.max_effects + 1):
            for combo in itertools.combinations(range(len(effs)), r):
                free = [j for c in combo for j in cols[c]]
                sub = F.Linear(F.Model([effs[c] for c in combo], [model.thetas[c] for c in combo]), lin.x0[free],
                               lin.y0, [jac[:, free] for jac in lin.jac])
                x = F.fit_linear(sub, drives, train)
                err = F.drive_errors(drives, [F.predicted(sub, x, i) for i in range(len(drives))])
                rows.append((float(np.median(np.abs(err[test]))), float(np.median(np.abs(err[train]))),
                             [effs[c].name for c in combo], x))
        rows.sort(key=lambda row: row[0])
        for held, tr, names, x in rows[:args.top]:
            print(f"  held out {held:5.2f} %  training {tr:5.2f} %  " +
                  ", ".join(f"{n} {v:.4g}" for n, v in zip([p.name for c in names for p in lib[c].params], x,
                                                            strict=True)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
