"""The `regen` command line: simulate, validate, replay, evaluate, demo, calibrate, train, zoo, pareto, sil,
deploy."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings
from pathlib import Path


def _out_dir(path: str) -> Path:
    """--out as a writable folder, created if need be, checked before any work; ValueError naming it otherwise."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {path}: is a file, expected a folder to write the results into")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".regen-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"--out {path}: cannot write there ({e.strerror or e}); expected a writable folder") from None
    return out


def _check_simulate_args(a: argparse.Namespace, params, scenario) -> None:
    """Refuse --n, --duration and --log-period values the run cannot honour, before it starts: one line each."""
    if a.n < 1:
        raise ValueError(f"--n {a.n}: expected a batch size of at least 1")
    if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
        raise ValueError(f"--duration {a.duration}: expected a number of seconds > 0")
    if not (math.isfinite(a.log_period) and a.log_period > 0):
        raise ValueError(f"--log-period {a.log_period}: expected a number of seconds > 0")
    import numpy as np

    from vehicle.plant import Plant
    from vehicle.signals import LOG_NAMES

    one = Plant(params, n_envs=1)
    one.reset(scenario, road=a.road)
    per_env = sum(v.nbytes for v in vars(one).values() if isinstance(v, np.ndarray) and v.shape[:1] == (1,))
    total_s = a.duration if a.duration is not None else scenario.duration_s
    rows = int(round(total_s / one.dt_s)) // max(1, int(round(a.log_period / one.dt_s)))
    per_env += rows * len(LOG_NAMES) * 8
    need = per_env * a.n
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    if need > 0.8 * have:
        raise ValueError(f"--n {a.n}: the run needs about {need / 2**30:.1f} GiB ({per_env / 1e6:.2f} MB per env, "
                         f"its state and signal log), more than 80 % of this machine's {have / 2**30:.1f} GiB; "
                         "expected a smaller --n, a shorter --duration or a longer --log-period")


def _cmd_simulate(a: argparse.Namespace) -> int:
    from vehicle.cycles import scenario_by_name
    from vehicle.identify.cli import preset_from_args
    from vehicle.plotting import plot_run
    from vehicle.sim import simulate

    params = preset_from_args(a)
    scenario = scenario_by_name(a.cycle)
    _check_simulate_args(a, params, scenario)
    out = _out_dir(a.out)
    res = simulate(params, scenario, n_envs=a.n, road=a.road, log_period_s=a.log_period, seed=a.seed,
                   duration_s=a.duration, progress=not a.quiet)
    # the file name keeps the whole --cycle spec, dots included (27.8, -0.5): "stop:v0_mps=27.8" ->
    # "<preset>_stop_v0_mps=27.8.csv". Where other characters had to be replaced ("/", spaces, brackets) or the
    # name is too long, a hash of the spec keeps two specs from sharing a file.
    import hashlib
    import re

    spec = a.cycle.strip().replace(":", "_", 1)
    safe = re.sub(r"[^A-Za-z0-9._=,+-]", "_", spec)
    name = re.sub(r"[^A-Za-z0-9._=,+-]", "_", params.name) + "_" + safe
    if safe != spec or len(name) > 200:
        name = name[:180] + "_" + hashlib.sha1(a.cycle.strip().encode()).hexdigest()[:10]
    stem = str(out / name)
    csv_path = res.write_csv(stem + ".csv")
    pq_path = res.write_parquet(stem + ".parquet")
    png_path = plot_run(res, stem + ".png")
    summary = res.summary()
    if a.json:
        print(json.dumps({"summary": summary, "csv": str(csv_path), "parquet": str(pq_path),
                          "plot": str(png_path)}))
        return 0
    keys = list(summary[0])
    print(f"{params.name} over {scenario.name} ({a.n} env{'s' if a.n > 1 else ''}, road {a.road})")
    for k in keys[1:]:
        vals = [s[k] for s in summary]
        shown = f"{vals[0]:.4g}" if len(vals) == 1 else f"mean {sum(vals) / len(vals):.4g} " \
            f"(min {min(vals):.4g}, max {max(vals):.4g})"
        print(f"  {k:28s} {shown}")
    mb = lambda f: f"{Path(f).stat().st_size / 1e6:.1f} MB"  # noqa: E731
    print(f"signals: {csv_path} ({mb(csv_path)})\n         {pq_path} ({mb(pq_path)}, the same signals)\n"
          f"plot:    {png_path}")
    return 0


def _cmd_validate(a: argparse.Namespace) -> int:
    from vehicle.validation import format_table, run_validation

    checks = run_validation(a.preset, progress=not a.json)
    if a.json:
        print(json.dumps([c.as_dict() for c in checks]))
    else:
        print(format_table(checks))
        n_pass = sum(c.passed is True for c in checks)
        n_na = sum(c.passed is None for c in checks)
        print(f"\n{n_pass} of {len(checks) - n_na} checks pass" + (f" ({n_na} do not apply to this car)"
                                                                     if n_na else ""))
    return 1 if any(c.passed is False for c in checks) else 0


def _cmd_replay(a: argparse.Namespace) -> int:
    from vehicle.identify.cli import air_from_log, ambient_from_log, preset_from_args
    from vehicle.logs import read_logs_report
    from vehicle.replay import median_abs_error_percent, replay

    params = preset_from_args(a)
    # a folder's unreadable file is skipped with its reason (--strict: an error), as in regen calibrate
    logs, skipped = read_logs_report(a.log, a.format, strict=a.strict)
    usable = []
    for lg in logs:  # a signal table without a speed cannot be replayed: skipped as unreadable
        if "speed_mps" in lg:
            usable.append(lg)
            continue
        f = str(lg.meta.get("file", lg.name))
        why = f"log {lg.name!r} has no signal 'speed_mps'; it has {sorted(lg.signals)}"
        if a.strict or not Path(a.log).is_dir():
            raise ValueError(f"{f}: {why}")
        if f not in (s_ for s_, _ in skipped):  # one entry per file, not per env
            skipped.append((f, why))
    for f, why in skipped:  # the warning, once per file
        print(f"regen replay: skipped {f}: {why.removeprefix(f'{f}: ')}", file=sys.stderr)
    if not usable:
        raise ValueError(f"{a.log}: no usable log ({len(skipped)} skipped)")
    results = replay(params, usable, progress=not a.json, heating=a.heating, air_from_log=air_from_log(a),
                      ambient_from_log=ambient_from_log(a))
    rows = [r.as_dict() for r in results]
    if a.json:
        if Path(a.log).is_dir():
            print(json.dumps({"logs": rows, "skipped": [{"file": f, "reason": why} for f, why in skipped]}))
        else:
            print(json.dumps(rows[0] if len(rows) == 1 else rows))
        return 0
    head = ("log", "km", "measured kWh", "predicted kWh", "error %", "aux kWh", "speed rms m/s")
    print(" | ".join(head))
    for r in results:
        fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
        print(" | ".join([r.log, f"{r.distance_km:.2f}", fmt(r.measured_battery_energy_kwh),
                          fmt(r.predicted_battery_energy_kwh), fmt(r.battery_energy_error_percent),
                          fmt(r.measured_aux_energy_kwh), f"{r.speed_rms_error_mps:.3f}"]))
    med = median_abs_error_percent(results)
    if med == med:
        print(f"median |battery energy error|: {med:.1f} % over {len(results)} log(s)")
    for f, why in skipped:
        print(f"skipped {f}: {why.removeprefix(f'{f}: ')}")
    return 0


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from agents.evaluate import json_safe_row

    car = a.car
    if getattr(a, "preset", None) or getattr(a, "set_values", None):
        from regen_env.core import car_setup
        from vehicle.identify.cli import preset_from_args

        a.preset = a.preset or a.car
        car = car_setup(preset_from_args(a))
    ev = _evaluate(a.policies.split(","), a.suite, car, a.control_period, progress=not (a.json or a.quiet),
                   out=a.out)
    paths = ev.write(a.out)
    if a.json:
        print(json.dumps([json_safe_row(r) for r in ev.summary]))
        return 0
    print(f"{ev.car} over suite {a.suite!r} ({len(ev.suite)} drive(s), control period {ev.control_period_s} s)")
    print(ev.table())
    print("\n".join(f"{k}: {v}" for k, v in paths.items()))
    return 0


def _evaluate(policies: list[str], suite: str, car, control_period: float, progress: bool, out: str):
    """The arguments checked (strategy names, then --out) before the rollout, then the evaluation."""
    from agents.evaluate import evaluate
    from agents.registry import make_policy_of_flag

    names = [p.strip() for p in policies if p.strip()]
    if not names:
        raise ValueError(f"--policies {','.join(policies)!r}: no strategy named; expected comma-separated names "
                         "such as no-regen,proportional-0.4")
    pols = [make_policy_of_flag(n, "--policies") for n in names]
    _out_dir(out)
    return evaluate(pols, suite, car, control_period, progress=progress)


def _cmd_demo(a: argparse.Namespace) -> int:
    from agents.evaluate import DEMO_POLICIES
    from agents.modelzoo import demo_models

    zoo = demo_models("saab-93-ehb")
    a.policies, a.suite, a.car = ",".join([*DEMO_POLICIES, *zoo]), "wltc", "saab-93-ehb"
    if not a.json:
        print("regen demo: the thesis car (SAAB 9-3 with EHB-emulated regen) on the WLTC with the baseline "
              "strategies" + (f" and the zoo's {', '.join(zoo)}" if zoo else ""))
    return _cmd_evaluate(a)


def build_parser() -> argparse.ArgumentParser:
    from vehicle.logs import FORMATS

    ap = argparse.ArgumentParser(prog="regen", description="regen-env: additive regenerative braking research")
    sub = ap.add_subparsers(dest="command", required=True)
    from vehicle.identify.cli import add_air_arg, add_calibrate_parser, add_preset_args

    s = sub.add_parser("simulate", help="run a preset over a cycle or manoeuvre; write signals and a plot")
    add_preset_args(s, "saab-93-ehb")
    s.add_argument("--cycle", default="wltc3b",
                   help="shipped cycle (udds, hwfet, us06, wltc3a, wltc3b, nedc, ftp75, tsdc), a CSV path, "
                        "or a manoeuvre such as 'stop:v0_mps=27.8,decel_mps2=4', 'panic_stop:v0_mps=30', "
                        "'repeated_stops', 'downhill', 'coast_down', 'synthetic:seed=3'")
    s.add_argument("--n", type=int, default=1, help="batch size")
    s.add_argument("--road", default="dry", help="dry, wet, snow, ice, cobble_dry, cobble_wet or split:L:R")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    s.add_argument("--log-period", type=float, default=0.05, help="signal table sample period (s)")
    s.add_argument("--out", default="out")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_simulate)
    v = sub.add_parser("validate", help="the plant against the thesis's measured figures")
    v.add_argument("--preset", default="saab-93-ehb")
    v.add_argument("--json", action="store_true", help="print a JSON list of checks")
    v.set_defaults(func=_cmd_validate)
    r = sub.add_parser("replay", help="drive the plant with measured logs and compare predicted with measured")
    add_preset_args(r, "bev-compact")
    r.add_argument("--log", required=True, help="a log file or a folder of logs")
    r.add_argument("--format", default="auto", choices=FORMATS,
                   help="log format: bmw-i3, signals (the project's own signal tables; 'table' is the same)")
    r.add_argument("--heating", default="can", choices=("can", "lin", "auto", "none"),
                   help="which heating signal counts as auxiliary load (BMW i3 logs)")
    add_air_arg(r)
    r.add_argument("--strict", action="store_true", help="fail on any unreadable log instead of skipping it")
    r.add_argument("--json", action="store_true",
                   help='last line: one JSON object; for a folder {"logs": [...], "skipped": [{"file", "reason"}]}')
    r.set_defaults(func=_cmd_replay)
    from agents.baselines import BASELINES, NEGATIVE_CONTROLS, REAR_CAP_DEFAULT_UTILISATION, known_names
    from regen_env.core import DEFAULT_CONTROL_PERIOD_S
    from regen_env.scenarios import SUITES

    for name, helptext in (("evaluate", "strategies over a scenario suite: metrics table, CSV, JSON, scatter plot"),
                           ("demo", "the thesis car on the WLTC with the baseline strategies (the README's job)")):
        e = sub.add_parser(name, help=helptext)
        if name == "evaluate":
            e.add_argument("--policies", default=",".join(BASELINES),
                           help="comma-separated strategy names: "  # make_baseline's names, as it lists them
                                + known_names().translate(str.maketrans("", "", "[]'"))
                                + f" ({', '.join(NEGATIVE_CONTROLS)}: adversaries, built to score badly); trained "
                                "models: sb3:RUN_DIR_OR_ZIP, zoo:NAME (regen zoo), with the same suffixes "
                                "(+braking-only: regen only while the brake pedal is pressed, +lift-off-only: only "
                                "while it is released, +rear-cap: the rear friction and the added regen within "
                                f"{REAR_CAP_DEFAULT_UTILISATION:g} of the rear axle's load)")
            e.add_argument("--suite", default="standard", choices=SUITES)
            e.add_argument("--car", default="saab-93-ehb", help="saab-93-ehb (EHB emulation) or bev-compact")
            add_preset_args(e, None)
        e.add_argument("--control-period", type=float, default=DEFAULT_CONTROL_PERIOD_S,
                       help=f"strategy period (s), whole 1 ms steps (default {DEFAULT_CONTROL_PERIOD_S}, as training)")
        e.add_argument("--out", default=f"out/{name}")
        e.add_argument("--json", action="store_true", help="print one JSON list of objects, one per policy")
        e.add_argument("--quiet", action="store_true", help="no progress bar")
        e.set_defaults(func=_cmd_evaluate if name == "evaluate" else _cmd_demo)
    from agents.cli import add_commands  # train, zoo, pareto
    from hardware.cli import add_subparsers  # sil, deploy

    add_calibrate_parser(sub)
    add_commands(sub)
    add_subparsers(sub)
    return ap


_PROJECT_DIRS = tuple(str(Path(__file__).resolve().parents[1] / d) + os.sep
                      for d in ("vehicle", "regen_env", "agents", "hardware"))


def _plain_warning(message, category, filename, lineno, line=None) -> str:
    """A UserWarning the project raises (what a user's input or data caused) as one line, without the
    project's source line; other libraries' warnings keep Python's format, which names their origin."""
    if issubclass(category, UserWarning) and str(Path(filename).resolve()).startswith(_PROJECT_DIRS):
        return f"regen: warning: {message}\n"
    return _default_formatwarning(message, category, filename, lineno, line)


_default_formatwarning = warnings.formatwarning


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    fmt, warnings.formatwarning = warnings.formatwarning, _plain_warning
    try:
        return a.func(a)
    except (ValueError, KeyError) as e:
        print(f"regen: error: {e}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = fmt


if __name__ == "__main__":
    raise SystemExit(main())
