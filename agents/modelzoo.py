"""The model zoo shipped in the package (agents/zoo/<name>/): listing (`regen zoo`) and publishing a run.

Each entry is what `regen train` wrote, less its checkpoints and logs: model.zip, vecnormalize.pkl, meta.json
(car, algo, train_command, wall time, ...), curve.png and evaluations.npz (the held-out evaluation callback) and,
added by `publish`, the held-out metrics of the model beside the thesis's proportional-0.4 rule.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from agents.trained import ZOO_DIR, zoo_names

ZOO_FILES = ("model.zip", "vecnormalize.pkl", "meta.json", "curve.png", "evaluations.npz")
MAX_MODEL_BYTES = 1_000_000
# what `regen zoo --json` reports of each policy's held-out metrics
ZOO_METRICS = ("energy_saved_share", "energy_saved_kwh_per_100km", "regen_energy_kwh", "recovered_share",
               "consumption_kwh_per_100km", "pedal_map_deviation_mps2",
               "lift_off_deviation_mps2", "feel_deviation_mps2",
               "pedal_predictability", "jerk_rms", "peak_rear_slip", "rear_adhesion_excess_s",
               "rear_share_excess_max", "episode_return")
OPTIONAL_METRICS = ("braking_reference_kwh", "trace_violation_s", "valid")


def zoo_entries(zoo_dir: Path = ZOO_DIR) -> list[dict[str, Any]]:
    """One dict per shipped model: name, car, algo, train_command, metrics, how it was chosen among its
    command's seeds (`selection`, where meta.json says), and the rest of its meta."""
    out = []
    for name in (zoo_names() if zoo_dir == ZOO_DIR else sorted(p.name for p in zoo_dir.iterdir()
                                                                 if (p / "meta.json").is_file())):
        meta = json.loads((zoo_dir / name / "meta.json").read_text())
        out.append({"name": name, "car": meta.get("car"), "algo": meta.get("algo"),
                    "train_command": meta.get("train_command"), "metrics": meta.get("metrics", {}),
                    "env_id": meta.get("env_id"), "n_timesteps": meta.get("n_timesteps"),
                    "wall_time_s": meta.get("wall_time_s"), "control_period_s": meta.get("control_period_s"),
                    "stopped_at_checkpoint": meta.get("stopped_at_checkpoint"), "selection": meta.get("selection"),
                    "size_bytes": sum(f.stat().st_size for f in (zoo_dir / name).iterdir() if f.is_file())})
    return out


def zoo_model_for(car: str) -> list[str]:
    """The zoo: names of the shipped models of `car` (for `regen demo` and `regen pareto`)."""
    return [f"zoo:{e['name']}" for e in zoo_entries() if e["car"] == car]


def demo_models(car: str) -> list[str]:
    """The zoo models `regen demo` shows beside the baselines: the car's, where stable-baselines3 is installed."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return []
    return zoo_model_for(car)


def held_out_metrics(policy: str, car: str, control_period_s: float, baseline: str = "proportional-0.4",
                     suite: str = "held-out") -> dict[str, Any]:
    """The policy's and the baseline's suite metrics on the held-out drives (agents.evaluate), at the
    policy's training control period."""
    from agents.evaluate import evaluate

    ev = evaluate([policy, baseline], suite, car, control_period_s)
    keep = ZOO_METRICS + OPTIONAL_METRICS
    rows = {r["policy"]: {k: r[k] for k in keep if k in r} for r in ev.summary}
    return {"suite": suite, "drives": ev.suite, "control_period_s": ev.control_period_s, "policy": rows[policy],
            baseline: rows[baseline]}


def select_on_training_pool(run_dirs: list[str | Path], suite: str | list = "train",
                            progress: bool = False) -> list[dict[str, Any]]:
    """Rank runs of one training command (seeds) without the held-out drives: each run's return under the
    command's own reward weights (its meta.json), summed over `suite` (the training pool by default), highest
    first. The runs must share car, control period and reward weights; choosing among seeds by held-out
    figures would choose on the test set (docs/training.md). Each row: run, seed, episode_return, rank, and
    the suite's energy_saved_share, feel_deviation_mps2 and valid for context."""
    from agents.evaluate import evaluate
    from agents.trained import TrainedPolicy
    from regen_env.reward import RewardWeights
    from regen_env.scenarios import evaluation_suite, refuse_held_out

    if not run_dirs:
        raise ValueError("run_dirs: empty; expected the directories of one command's runs")
    if isinstance(suite, str):
        suite = evaluation_suite(suite)
    refuse_held_out(suite, "--suite")
    pols, metas = [], []
    for k, d in enumerate(run_dirs):
        p = TrainedPolicy(d, name=f"run{k}:{Path(d).name}")
        pols.append(p)
        metas.append(p.meta)
    for key in ("car", "control_period_s", "reward_weights"):
        values = {json.dumps(m.get(key), sort_keys=True) for m in metas}
        if len(values) > 1:
            raise ValueError(f"runs {[str(d) for d in run_dirs]}: {key} differs between them ({sorted(values)}); "
                             "expected runs of one command")
    m0 = metas[0]
    ev = evaluate(pols, suite, m0["car"], float(m0["control_period_s"]),
                  reward_weights=RewardWeights.from_mapping(m0.get("reward_weights")), progress=progress)
    by = {r["policy"]: r for r in ev.summary}
    rows = [{"run": str(d), "seed": m.get("seed"), "episode_return": by[p.name]["episode_return"],
             **{k: by[p.name][k] for k in ("energy_saved_share", "feel_deviation_mps2", "valid")}}
            for d, p, m in zip(run_dirs, pols, metas, strict=True)]
    rows.sort(key=lambda r: -r["episode_return"])
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return rows


def checkpoint_meta(checkpoint: str | Path, command: str) -> dict[str, Any]:
    """meta.json for a checkpoint of a run that was stopped before its end: the run's `regen train` command
    (parsed again for its env, hyper-parameters and seed), the checkpoint's timesteps, and the wall time from
    the run's first TensorBoard event to the checkpoint's file."""
    import shlex

    from agents.runfiles import find_model_files
    from agents.train import ENV_IDS, add_train_arguments, load_hyperparams, make_venv, parse_overrides, run_meta

    model_zip, vn = find_model_files(checkpoint)
    argv = shlex.split(command)
    if argv[:2] != ["regen", "train"]:
        raise ValueError(f"command {command!r}: expected the run's `regen train ...` command")
    a = add_train_arguments(argparse.ArgumentParser(prog="regen train")).parse_args(argv[2:])
    env_id = a.env or ENV_IDS[a.car]
    hp = load_hyperparams(a.algo, env_id, parse_overrides(a.params))
    ekw = {**dict(hp.get("env_kwargs") or {}), **parse_overrides(a.env_kwargs)}
    n_envs = int(a.n_envs or hp.get("n_envs", 1))
    venv = make_venv(env_id, 1, a.seed, ekw)
    core = venv.venv.vector_env.unwrapped.core
    steps = int(model_zip.stem.split("_")[-2])
    run = model_zip.parent.parent
    events = sorted(run.glob("tb/*/events.out.tfevents.*"))
    start = float(events[0].name.split(".")[3]) if events else model_zip.stat().st_mtime
    from agents.train import held_out_windows

    meta = run_meta(core, env_id, a.algo, hp, ekw, a.seed, n_envs, vn is not None,
                    [d.scenario.name for d in held_out_windows()] if a.eval_freq > 0 else [], command,
                    model_zip.stat().st_mtime - start, steps)
    venv.close()
    meta["stopped_at_checkpoint"] = (f"{model_zip.name} of a run of {a.n_timesteps} timesteps, stopped there for "
                                     "time; its learning-rate schedule had not reached its end")
    return meta


def publish(run_dir: str | Path, name: str, zoo_dir: Path = ZOO_DIR, evaluate: bool = True,
            command: str | None = None) -> Path:
    """Copy a `regen train` run (or, with its `command`, a checkpoint .zip of a run stopped early) into the zoo
    as `name`, with its held-out metrics in meta.json."""
    run = Path(run_dir)
    if run.suffix == ".zip":
        if command is None:
            raise ValueError("publishing a checkpoint needs the run's `regen train` command (--command)")
        from agents.runfiles import find_model_files

        model_zip, vn = find_model_files(run)
        staging = zoo_dir / f".{name}.staging"
        staging.mkdir(parents=True, exist_ok=True)
        shutil.copy2(model_zip, staging / "model.zip")
        if vn is not None:
            shutil.copy2(vn, staging / "vecnormalize.pkl")
        src = model_zip.parent.parent
        if (src / "evaluations.npz").is_file():
            from agents.train import plot_curve

            ev = np.load(src / "evaluations.npz")
            keep = ev["timesteps"] <= int(model_zip.stem.split("_")[-2])
            np.savez(staging / "evaluations.npz", **{k: ev[k][keep] for k in ev.files})
            plot_curve(staging / "evaluations.npz", staging / "curve.png", title=f"{name}", tb_dir=src / "tb",
                       max_step=int(model_zip.stem.split("_")[-2]))
        (staging / "meta.json").write_text(json.dumps(checkpoint_meta(run, command), indent=1))
        try:
            return publish(staging, name, zoo_dir, evaluate)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    meta_path = run / "meta.json"
    if not meta_path.is_file():
        raise ValueError(f"run_dir {str(run)!r}: no meta.json (expected a directory `regen train` wrote)")
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"name = {name!r}: expected a plain directory name")
    model = run / "model.zip"
    if model.stat().st_size > MAX_MODEL_BYTES:
        raise ValueError(f"{model}: {model.stat().st_size} bytes; a zoo model must stay under {MAX_MODEL_BYTES}")
    dest = zoo_dir / name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ZOO_FILES:
        if (run / f).is_file():
            shutil.copy2(run / f, dest / f)
    meta = json.loads(meta_path.read_text())
    if evaluate:
        meta["metrics"] = held_out_metrics(f"sb3:{dest}", meta["car"], float(meta["control_period_s"]))
    (dest / "meta.json").write_text(json.dumps(meta, indent=1))
    return dest
