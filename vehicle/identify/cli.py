"""`regen calibrate` and the shared preset options (--preset NAME|PATH.toml, repeatable --set KEY=VALUE)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path


def add_preset_args(p: argparse.ArgumentParser, default: str) -> None:
    """--preset (a shipped preset's name or a TOML file) and repeatable --set section.field=value."""
    p.add_argument("--preset", default=default, help="shipped preset name or a preset TOML file (path/to/file.toml)")
    p.add_argument("--set", dest="set_values", action="append", default=[], metavar="KEY=VALUE",
                   help="override one dotted preset parameter, e.g. --set chassis.mass_kg=1450 (repeatable)")


def add_air_arg(p: argparse.ArgumentParser) -> None:
    """--air: each log in the air its elevation and ambient temperature give, or the preset's for every log."""
    p.add_argument("--air", choices=("log", "preset"), default=None,
                   help="air density: 'log' (from each log's mean elevation and ambient temperature, ISO 2533) or "
                        "'preset' (chassis.air_density_kg_m3 for every log); default log, preset where --set "
                        "gives chassis.air_density_kg_m3")


def air_from_log(a: argparse.Namespace) -> bool:
    """--air as a flag: log unless asked for the preset's, or --set gives the density."""
    if a.air is not None:
        return a.air == "log"
    return "chassis.air_density_kg_m3" not in parse_sets(a.set_values)


def ambient_from_log(a: argparse.Namespace) -> bool:
    """Each log's plant in the ambient it measured, unless --set gives sim.ambient_temperature_c."""
    return "sim.ambient_temperature_c" not in parse_sets(a.set_values)


def parse_sets(items: list[str]) -> dict:
    """["chassis.mass_kg=1450", ...] -> {"chassis.mass_kg": 1450.0}; values are JSON (numbers, lists, strings)
    or a bare string. ValueError naming the item on a malformed one."""
    out = {}
    for item in items:
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or not key or "." not in key:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE with a dotted key, e.g. chassis.mass_kg=1450")
        try:
            val = json.loads(raw)
        except json.JSONDecodeError:
            val = raw.strip()
        out[key] = val
    return out


def check_out_dir(path: str | Path, flag: str = "--out") -> Path:
    """An output folder checked before any work, nothing created: an existing folder, or a path whose nearest
    existing parent is a folder this process may write into. ValueError naming the flag and the path otherwise
    (a file there, a file above it, a folder it cannot write in)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {path}: is a file, expected a folder to write the results into (or a path "
                         "that does not exist yet)")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{flag} {path}: cannot be created, {probe} is a file; expected a folder to write the "
                         "results into (or a path that does not exist yet)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {path}: cannot write in {probe}; expected a writable folder")
    return out


def preset_from_args(a: argparse.Namespace):
    """The preset named by a.preset with a.set_values applied (vehicle.params validates every value)."""
    from vehicle.params import apply_overrides, load_preset

    p = load_preset(a.preset)
    sets = parse_sets(getattr(a, "set_values", []) or [])
    return apply_overrides(p, sets) if sets else p


def add_calibrate_parser(sub) -> None:
    """Register `regen calibrate` on the command line's subparsers."""
    from vehicle.logs import FORMATS

    c = sub.add_parser("calibrate", help="find what the simulation gets wrong against measured logs, name the "
                                         "cause, extend the model and measure the held-out gain")
    add_preset_args(c, "bev-compact")
    c.add_argument("--log", required=True, help="a log file or a folder of logs")
    c.add_argument("--format", default="auto", choices=FORMATS,
                   help="log format: bmw-i3, signals (the project's own signal tables; 'table' is the same)")
    c.add_argument("--target", default=None,
                   help="signal to score: battery_energy, motor_power (a BEV log with the inverter's torque), "
                        "electric_energy, battery_voltage (the battery alone: its resistance, OCV curve, "
                        "polarisation, capacity), torque_wheel or disc_temperature (a brake rig's disc "
                        "temperatures); "
                        "comma-separated targets run as stages, each from the model the ones before "
                        "extended (e.g. motor_power,battery_energy: road load on the shaft power, then the electric "
                        "side on the energy). Default: battery_energy for a BEV, torque_wheel for the thesis car")
    c.add_argument("--candidates", default="all", help="'all' or comma-separated library effect names")
    c.add_argument("--folds", type=int, default=None, help="k folds by drive (default: leave-one-drive-out up to "
                                                           "12 drives, else 8; k at or above the drives: "
                                                           "leave-one-drive-out)")
    c.add_argument("--train", default=None, help="comma-separated training drive names, or 'odd'/'even' (trip "
                                                 "order); the rest is held out")
    add_air_arg(c)
    c.add_argument("--heating", default="can", choices=("can", "lin", "auto", "none"),
                   help="which heating signal counts as auxiliary load (BMW i3 logs; as regen replay --heating)")
    c.add_argument("--strict", action="store_true", help="fail on any unreadable log instead of skipping it")
    c.add_argument("--out", default="out/calibrate")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=cmd_calibrate)


def _train_names(spec: str | None, names: list[str]) -> list[str] | None:
    if spec is None:
        return None
    if spec in ("odd", "even"):
        return [n for i, n in enumerate(sorted(names)) if (i % 2 == 0) == (spec == "odd")]
    return [s.strip() for s in spec.split(",") if s.strip()]


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def cmd_calibrate(a: argparse.Namespace) -> int:
    from vehicle.logs import read_logs_report

    from .pipeline import calibrate_stages, stages_json
    from .replay import TARGETS, default_target
    from .report import stages_summary, write_stage_outputs

    check_out_dir(a.out)  # before the logs are read and the calibration runs: it writes only at the end
    if a.folds is not None and a.folds < 2:
        raise ValueError(f"--folds {a.folds}: expected at least 2 folds (or leave it out for the default)")
    params = preset_from_args(a)
    fmt = a.format
    logs, skipped = read_logs_report(a.log, fmt, strict=a.strict)
    for f, why in skipped:
        print(f"regen calibrate: skipped {f}: {why}", file=sys.stderr)
    if not logs:
        raise ValueError(f"{a.log}: no usable log ({len(skipped)} skipped)")
    cands = "all" if a.candidates == "all" else [s.strip() for s in a.candidates.split(",") if s.strip()]
    targets = [t.strip() for t in (a.target or default_target(params)).split(",") if t.strip()]
    bad = [t for t in targets if t not in TARGETS]
    if bad or not targets:
        raise ValueError(f"--target {a.target!r}: expected one or more of {list(TARGETS)}, comma-separated")
    results = calibrate_stages(params, logs, targets, candidates=cands, folds=a.folds,
                               train=_train_names(a.train, [lg.name for lg in logs]), heating=a.heating,
                               air_from_log=air_from_log(a), ambient_from_log=ambient_from_log(a),
                               progress=not a.json)
    write_stage_outputs(results, params, a.preset, Path(a.out))
    out = stages_json(results)
    out["skipped"] = [{"file": f, "reason": why} for f, why in skipped]
    if a.json:
        print(json.dumps(_json_safe(out)))
        return 0
    print(stages_summary(results))
    return 0
