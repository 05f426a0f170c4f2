"""Wall time of `regen calibrate` on the BMW i3 summer drives with the full candidate library.

Usage (from the repository root, data beside it in ../shared):

    .venv/bin/python benchmarks/calibrate_throughput.py [--log ../shared/data/bmw_i3_summer] [--train odd]
        [--target battery_energy|motor_power,electric_energy|...] [--out out/calibrate_bench]

Times reading, and the whole pipeline (replay, diagnose, every candidate fitted and cross-validated, forward
selection, verification, report) after a warm-up that compiles or loads the numba kernels. The last line of
stdout is one JSON object: wall times, env-steps run, drives, the medians before and after, machine.
Target (issue 10): all 32 drives, full library, <= 300 s on 2 cores. `--target` with several comma-separated
targets times the staged calibration (`calibrate_stages`, its whole-car scoring included).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default=str(Path(__file__).resolve().parents[2] / "shared/data/bmw_i3_summer"))
    ap.add_argument("--train", default=None, help="'odd', 'even' or None (cross-validate the whole folder)")
    ap.add_argument("--folds", type=int, default=None)
    ap.add_argument("--target", default="battery_energy", help="target, or comma-separated targets as stages")
    ap.add_argument("--out", default="out/calibrate_bench")
    a = ap.parse_args()

    import numba

    from vehicle.identify import calibrate_stages, stages_json
    from vehicle.identify import replay as R
    from vehicle.identify.cli import _train_names
    from vehicle.identify.report import write_stage_outputs
    from vehicle.logs import read_logs_report
    from vehicle.params import load_preset

    params = load_preset("bev-compact")
    t0 = time.perf_counter()
    logs, skipped = read_logs_report(a.log, "bmw-i3")
    t_read = time.perf_counter() - t0
    print(f"read {len(logs)} logs in {t_read:.1f} s ({len(skipped)} skipped)", file=sys.stderr)
    # warm-up: compile or load the kernels on a tiny run
    tw = time.perf_counter()
    d = R.prepare_drives(params, logs[:1])
    R.run_envs(params, d, [R.EnvSpec.of(0), R.EnvSpec.of(0, {"chassis.mass_kg": 1400.0})])
    t_warm = time.perf_counter() - tw
    steps = {"n": 0}
    orig = R._run_group

    def counting(p, drives, specs, dt, bar):
        steps["n"] += int(len(specs) * max(drives[s.drive].duration_s for s in specs) / dt)
        return orig(p, drives, specs, dt, bar)

    R._run_group = counting
    t1 = time.perf_counter()
    targets = [t.strip() for t in a.target.split(",") if t.strip()]
    results = calibrate_stages(params, logs, targets, train=_train_names(a.train, [lg.name for lg in logs]),
                               folds=a.folds, progress=True)
    t_cal = time.perf_counter() - t1
    write_stage_outputs(results, params, "bev-compact", Path(a.out))
    j = stages_json(results)
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        rev = "?"
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    out = {"calibrate_wall_s": round(t_cal, 1), "read_wall_s": round(t_read, 1), "warmup_wall_s": round(t_warm, 1),
           "env_steps": steps["n"], "env_steps_per_s": round(steps["n"] / t_cal), "drives": len(logs),
           "train": a.train, "targets": targets, "findings": [f["effect"] for f in j["findings"]],
           "baseline_median_percent": j["baseline"]["median_held_out_error"],
           "final_median_percent": j["final"]["median_held_out_error"], "numba_threads": numba.get_num_threads(),
           "cpus_available": len(os.sched_getaffinity(0)), "cpu": cpu, "python": platform.python_version(),
           "git_rev": rev, "date": time.strftime("%Y-%m-%d %H:%MZ", time.gmtime()), "report": j["report"]}
    if j.get("battery_energy"):
        b = j["battery_energy"]
        out["whole_car_median_percent"] = [b["median_nominal"], b["median_extended"]]
    print(f"calibrate: {t_cal:.1f} s for {len(logs)} drives, {steps['n'] / 1e6:.0f} M env-steps; median "
          f"{out['baseline_median_percent']:.2f} % -> {out['final_median_percent']:.2f} %; findings {out['findings']}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
