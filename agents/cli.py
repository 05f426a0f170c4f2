"""`regen train`, `regen zoo` and `regen pareto`: subcommands added to the `regen` command line."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def _env_id(a: argparse.Namespace) -> str:
    from agents.train import ENV_IDS

    if a.env:
        return a.env
    if a.car not in ENV_IDS:
        raise ValueError(f"--car {a.car!r}: expected one of {sorted(ENV_IDS)} (or give --env)")
    return ENV_IDS[a.car]


def _cmd_train(a: argparse.Namespace) -> int:
    from agents.train import command_line, parse_overrides, train
    from vehicle.identify.cli import check_out_dir

    out = Path(a.out) if a.out else Path("out/train") / f"{a.algo}_{_env_id(a)}_{a.seed}"
    check_out_dir(out)  # train checks every number, key and env argument before it builds or writes anything
    res = train(_env_id(a), a.algo, a.n_timesteps, a.seed, a.n_envs, parse_overrides(a.params), out,
                env_kwargs=parse_overrides(a.env_kwargs, "--env-kwargs"),
                eval_freq=a.eval_freq, n_eval_episodes=a.n_eval_episodes,
                checkpoint_freq=a.save_freq, resume=a.trained_agent, progress=not (a.quiet or a.json),
                tensorboard=not a.no_tensorboard, command=command_line(), torch_threads=a.torch_threads,
                overwrite=a.overwrite)
    if a.json:
        print(json.dumps({"out": str(res.out_dir), "model": str(res.model_path), **res.meta}))
    else:
        print(f"trained {res.meta['algo']} on {res.meta['env_id']} for {res.meta['n_timesteps']} timesteps in "
              f"{res.meta['wall_time_s']} s\nmodel: {res.model_path}  (use it as --policies sb3:{res.out_dir})")
    return 0


def _cmd_zoo(a: argparse.Namespace) -> int:
    from agents.modelzoo import publish, zoo_entries

    for flag, value in (("--publish", a.publish), ("--select", a.select)):
        if value is not None and not value.strip(" ,"):
            raise ValueError(f"{flag} {value!r}: names no run directory; expected "
                             + ("a run directory" if flag == "--publish" else "comma-separated run directories"))
    if a.publish:
        dest = publish(a.publish, a.name or Path(a.publish).name, command=a.command)
        print(f"published {a.publish} as zoo:{dest.name} ({dest})")
        return 0
    if a.select is not None:
        runs = [d.strip() for d in a.select.split(",") if d.strip()]
        suite = a.suite or ("train-flat-driving" if a.by == "targets" else "train")
        if a.by == "targets":
            from agents.pareto import select_by_targets

            ranked = select_by_targets(runs, suite, out=a.out, progress=not a.json)
        else:
            from agents.modelzoo import select_on_training_pool

            ranked = select_on_training_pool(runs, suite, progress=not a.json)
        if a.json:
            print(json.dumps(ranked))
            return 0
        for r in ranked:
            if a.by == "targets":
                vs = r["energy_vs_proportional-0.4"]
                verdict = "meets the targets" if r["meets_targets"] else f"misses {', '.join(r['missed'])}"
                print(f"{r['rank']}. {r['run']} (seed {r['seed']}): {verdict} on {suite}; "
                      f"saved {r['energy']:.2f} % at feel {r['feel']:.3f} m/s^2, "
                      f"{'n/a' if vs is None else f'{100 * vs:+.0f} %'} against proportional-0.4; dominated by "
                      f"{', '.join(r['dominated_by_baselines']) or 'none'}; "
                      + ("gentler than every baseline" if (d := r["energy_over_baseline_line"]) is None
                         else f"{d:+.2f} points against the baselines' line"))
                continue
            print(f"{r['rank']}. {r['run']} (seed {r['seed']}): return {r['episode_return']:.0f} on "
                  f"{suite}; saved {r['energy_saved_share']:.2f} % at feel "
                  f"{r['feel_deviation_mps2']:.3f} m/s^2{'' if r['valid'] else ' (off the trace)'}")
        return 0
    rows = zoo_entries()
    if a.json:
        print(json.dumps(rows))
        return 0
    for r in rows:
        m = r["metrics"].get("policy", {})
        print(f"zoo:{r['name']:24s} car {r['car']:12s} {r['algo']:4s} {r['n_timesteps']} steps, "
              f"{r['wall_time_s']} s; held-out saved {m.get('energy_saved_share', float('nan')):.1f} % of the "
              f"braking demand (recovered {m.get('recovered_share', float('nan')):.1f} %)")
        print(f"    {r['train_command']}")
    return 0


def _floats(flag: str, text: str | None) -> list[float]:
    """A comma-separated list of numbers ("0.1,0.2" -> [0.1, 0.2]; "" -> []); ValueError naming the flag."""
    out = []
    for x in (text or "").split(","):
        if not x.strip():
            continue
        try:
            out.append(float(x))
        except ValueError:
            raise ValueError(f"{flag} {text!r}: {x.strip()!r} is not a number; expected comma-separated "
                             "numbers, e.g. 0.1,0.2") from None
    return out


def pareto_metrics() -> tuple[list[str], list[str]]:
    """(the metrics an energy axis may use, the metrics a pedal-feel axis may use), from the evaluation's
    columns and their directions (agents.evaluate.COLUMN_BETTER): energy, the higher-is-better ones in an
    energy unit (kWh, %, km, kWh/100 km; not the validity flag or the reward); feel, the lower-is-better ones;
    neither a context metric (regen_env.metrics.CONTEXT_METRICS), which describes the drive more than the
    strategy."""
    from agents.evaluate import COLUMN_BETTER, COLUMN_UNITS
    from regen_env.metrics import CONTEXT_METRICS

    usable = {k: b for k, b in COLUMN_BETTER.items() if k not in CONTEXT_METRICS}
    energy = [k for k, b in usable.items() if b == "higher" and COLUMN_UNITS.get(k, "-") not in ("-", "")]
    feel = [k for k, b in usable.items() if b == "lower"]
    return energy, feel


def _check_pareto_args(a: argparse.Namespace) -> None:
    """The metrics, counts and weights of `regen pareto`, before any training."""
    energy, feel = pareto_metrics()
    if a.energy_metric not in energy:
        raise ValueError(f"--energy-metric {a.energy_metric!r}: expected a higher-is-better energy metric, one of "
                         f"{', '.join(energy)}")
    if a.feel_metric not in feel:
        raise ValueError(f"--feel-metric {a.feel_metric!r}: expected a lower-is-better metric, one of "
                         f"{', '.join(feel)}")
    if a.workers < 1:
        raise ValueError(f"--workers {a.workers}: expected a number of trainings at once >= 1")
    if a.n_timesteps < 1:
        raise ValueError(f"--n-timesteps {a.n_timesteps}: expected a number of timesteps >= 1")
    if not 0 <= a.seed < 2**32:
        raise ValueError(f"--seed {a.seed}: expected a seed in [0, 2**32 - 1]")
    for w in _floats("--weights", a.weights):
        if not (math.isfinite(w) and w >= 0):
            raise ValueError(f"--weights {a.weights!r}: {w!r} is not a pedal-feel weight factor; expected finite "
                             "numbers >= 0")
    from vehicle.identify.cli import check_out_dir

    check_out_dir(a.out)


def _cmd_pareto(a: argparse.Namespace) -> int:
    from agents.pareto import run_pareto

    _check_pareto_args(a)
    res = run_pareto(car=a.car, suite=a.suite, weights=_floats("--weights", a.weights), n_timesteps=a.n_timesteps,
                     algo=a.algo, gains=_floats("--gains", a.gains), backend=a.backend, address=a.address,
                     out=a.out, seed=a.seed, feel_metric=a.feel_metric, energy_metric=a.energy_metric,
                     workers=a.workers, progress=not (a.quiet or a.json), format=a.format,
                     coast_decels=_floats("--coast-decels", a.coast_decels),
                     retarders=_floats("--retarders", a.retarders),
                     speed_gains=_floats("--speed-gains", a.speed_gains),
                     rear_capped_speed_gains=_floats("--rear-capped-speed-gains", a.rear_capped_speed_gains),
                     runs=[r for r in (a.runs or "").split(",") if r.strip()],
                     conditions=a.conditions == "measured")
    if a.json:
        print(json.dumps(res.as_dict()))
        return 0
    print(res.table())
    print(f"plot: {res.plot_path}\njson: {res.json_path}")
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add train, zoo and pareto to the `regen` subparsers."""
    from agents.pareto import (
        DEFAULT_COAST_DECELS_MPS2,
        DEFAULT_ENERGY_METRIC,
        DEFAULT_FEEL_METRIC,
        DEFAULT_REAR_CAPPED_SPEED_GAINS_S_PER_M,
        DEFAULT_RETARDERS_PER_S,
        DEFAULT_SPEED_GAINS_S_PER_M,
    )
    from agents.runfiles import ALGOS
    from agents.train import add_train_arguments
    from vehicle.logs import FORMATS

    t = sub.add_parser("train", help="train a strategy with stable-baselines3 (rl-zoo3 conventions)")
    add_train_arguments(t)
    t.set_defaults(func=_cmd_train)

    z = sub.add_parser("zoo", help="list the shipped trained models (or publish a run into the zoo)")
    z.add_argument("--json", action="store_true", help="one JSON list: name, car, algo, train_command, metrics")
    z.add_argument("--publish", default=None, metavar="RUN_DIR", help="copy a `regen train` run into the zoo")
    z.add_argument("--name", default=None, help="zoo name for --publish (default: the run directory's name)")
    z.add_argument("--command", default=None,
                   help="with --publish CHECKPOINT.zip of a run stopped early: that run's `regen train` command")
    z.add_argument("--select", default=None, metavar="RUN_DIR,...",
                   help="rank runs on a training suite, never the held-out drives (see --by)")
    z.add_argument("--by", default="return", choices=("return", "targets"),
                   help="with --select: return (one command's seeds, by its own reward) or targets (runs of any "
                        "commands of one car, by issue 11's targets against the baseline sweeps)")
    z.add_argument("--suite", default=None,
                   help="with --select: the suite to rank on, never the held-out drives (default: train for "
                        "--by return, train-flat-driving for --by targets)")
    z.add_argument("--out", default="out/select", help="with --by targets: where the suite's pareto.json goes")
    z.set_defaults(func=_cmd_zoo)

    p = sub.add_parser("pareto", help="energy against pedal feel: trained sweeps, zoo models and baselines")
    p.add_argument("--car", default="saab-93-ehb")
    p.add_argument("--suite", default="held-out",
                   help="a suite name (held-out, standard, ...) or a folder of speed traces / measured logs")
    p.add_argument("--format", default="auto", choices=(*FORMATS, "cycle"),
                   help="format of the files in a --suite folder (as regen replay; cycle: speed-trace CSVs)")
    p.add_argument("--conditions", default="measured", choices=("measured", "preset"),
                   help="a --suite folder of measured logs: each drive in its logged air density (elevation and "
                        "ambient, ISO 2533), ambient temperature and first SOC, or every drive in the preset's")
    p.add_argument("--weights", default="0.25,1,4",
                   help="pedal-feel weight factors to train one policy each ('' for none)")
    p.add_argument("--n-timesteps", type=int, default=200_000, help="timesteps per trained policy")
    p.add_argument("--algo", default="ppo", choices=ALGOS)
    p.add_argument("--gains", default="0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0",
                   help="proportional gains of the baseline sweep")
    p.add_argument("--coast-decels", default=",".join(f"{d:g}" for d in DEFAULT_COAST_DECELS_MPS2),
                   help="coast decelerations (m/s^2) of the baseline sweep ('' for none)")
    p.add_argument("--retarders", default=",".join(f"{c:g}" for c in DEFAULT_RETARDERS_PER_S),
                   help="retarder decelerations per speed (1/s) of the baseline sweep ('' for none)")
    p.add_argument("--speed-gains", default=",".join(f"{c:g}" for c in DEFAULT_SPEED_GAINS_S_PER_M),
                   help="proportional gains per speed (s/m) of the baseline sweep ('' for none)")
    p.add_argument("--rear-capped-speed-gains",
                   default=",".join(f"{c:g}" for c in DEFAULT_REAR_CAPPED_SPEED_GAINS_S_PER_M),
                   help="gains per speed (s/m) of the speed-gain sweeps under the rear-axle cap, "
                        "speed-gain-<c>+rear-cap and +rear-cap-floor, on a car whose motors brake the rear axle "
                        "('' for none)")
    p.add_argument("--runs", default=None, metavar="RUN_DIR,...",
                   help="earlier `regen train` runs of --car to score beside the rest (points run:<dir name>)")
    p.add_argument("--feel-metric", default=DEFAULT_FEEL_METRIC,
                   help="the pedal-feel axis (a lower-is-better metric; default: the deceleration's RMS deviation "
                        "from the car's own at the brake pedal and off both pedals)")
    p.add_argument("--energy-metric", default=DEFAULT_ENERGY_METRIC,
                   help="the energy axis (a higher-is-better metric; default: the energy saved against no-regen, "
                        "net of the propulsion the strategy's braking causes)")
    p.add_argument("--backend", default="local", choices=("local", "ray"))
    p.add_argument("--address", default=None, help="Ray cluster address (default: a local Ray)")
    p.add_argument("--workers", type=int, default=1, help="local backend: trainings at once (>= 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/pareto")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_pareto)
