"""`regen pareto`: energy against pedal feel for trained sweeps, zoo models and baselines, with both fronts.

A sweep of pedal-feel weights is trained (each factor w scales the reward's pedal-feel weights,
decel_error_per_mps2_sq_s and jerk_per_mps3_sq_s), on local processes or on Ray Tune; the trained policies,
the car's zoo models and the baselines (the proportional gain, its gain per speed, the coast deceleration and
the retarder's deceleration per speed swept, speed-scheduled, no-regen) are then evaluated together on
held-out drives (one batched rollout, agents.evaluate). Two fronts are drawn: the baselines' and the
learned strategies' (trained and zoo); each point is marked dominated or not (against all valid points), and
each front gets its hypervolume against one reference point.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

FEEL_WEIGHTS = ("decel_error_per_mps2_sq_s", "jerk_per_mps3_sq_s")
# net of the propulsion a strategy's braking causes (agents.evaluate.energy_saved): the recovered share
# rose for a policy that braked beyond the driver's demand and consumed more than every baseline
DEFAULT_ENERGY_METRIC = "energy_saved_share"
# deceleration off the car's own at the brake pedal and off both pedals (regen_env.metrics): the pedal map
# alone rated coast regen that is released when the driver brakes as perfect feel, and such a trivial strategy
# dominated proportional-0.4 on the thesis car (18.8 % saved at 0.064 m/s^2 against 14.5 % at 0.273)
DEFAULT_FEEL_METRIC = "feel_deviation_mps2"
# the coast deceleration swept like the proportional gain: coast at 0.6 m/s^2 alone left the baseline front
# low, while on the thesis car coast at 0.25 saves 21.6 % at 0.207 m/s^2 against proportional-0.4's 14.5 % at 0.223
DEFAULT_COAST_DECELS_MPS2 = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
# and coast regen that grows with speed (agents.baselines.RetarderRegen): more energy per unit of feel than
# either (thesis car, held out: retarder-0.02 25.0 % at 0.219 m/s^2)
DEFAULT_RETARDERS_PER_S = (0.005, 0.01, 0.015, 0.02, 0.03)
# the same argument at the driver's braking (agents.baselines.SpeedGainRegen): regen only where the friction
# brakes act, so a rear-driven car never brakes the rear axle alone
DEFAULT_SPEED_GAINS_S_PER_M = (0.01, 0.02, 0.04, 0.06)
# the speed-gain sweep under the rear-axle adhesion cap ("+rear-cap"), on cars whose motors brake the rear
# axle only: there the uncapped sweep raises the peak rear slip above proportional-0.4's (docs/training.md)
DEFAULT_REAR_CAPPED_SPEED_GAINS_S_PER_M = (0.04, 0.06, 0.08, 0.1)


# ------------------------------------------------------------------------------------------ fronts
def nondominated(feel: Sequence[float], energy: Sequence[float]) -> np.ndarray:
    """Mask of the points no other point dominates (lower feel and higher energy are better; a point is
    dominated by one at least as good on both axes and better on one)."""
    x, y = np.asarray(feel, dtype=float), np.asarray(energy, dtype=float)
    keep = np.ones(x.size, dtype=bool)
    for i in range(x.size):
        better_eq = (x <= x[i]) & (y >= y[i])
        strictly = (x < x[i]) | (y > y[i])
        keep[i] = not np.any(better_eq & strictly)
    return keep


def hypervolume(feel: Sequence[float], energy: Sequence[float], ref_feel: float, ref_energy: float) -> float:
    """Area of the (feel, energy) region the points dominate, bounded by the reference point (worst feel,
    worst energy): sum over the front sorted by feel of (next feel - feel) x (energy - ref_energy)."""
    x, y = np.asarray(feel, dtype=float), np.asarray(energy, dtype=float)
    ok = (x < ref_feel) & (y > ref_energy)
    x, y = x[ok], y[ok]
    if x.size == 0:
        return 0.0
    front = nondominated(x, y)
    x, y = x[front], y[front]
    order = np.argsort(x)
    x, y = x[order], y[order]
    nxt = np.append(x[1:], ref_feel)
    return float(np.sum((nxt - x) * (y - ref_energy)))


# ------------------------------------------------------------------------------------------ training sweep
def feel_weights(factor: float) -> dict[str, float]:
    """The reward weights with the pedal-feel terms scaled by `factor` (the rest at their defaults)."""
    from regen_env.reward import RewardWeights

    if not (math.isfinite(factor) and factor >= 0):
        raise ValueError(f"pedal-feel weight factor {factor!r}: expected a finite number >= 0")
    base = RewardWeights()
    return {f.name: getattr(base, f.name) * (factor if f.name in FEEL_WEIGHTS else 1.0) for f in fields(base)
            if f.name in FEEL_WEIGHTS}


def train_trial(config: dict[str, Any]) -> dict[str, Any]:
    """One trained point of the sweep (a plain function of a dict: local processes and Ray run the same)."""
    from agents.train import train

    w = float(config["weight"])
    t0 = time.perf_counter()
    res = train(config["env_id"], config["algo"], int(config["n_timesteps"]), int(config["seed"]),
                config.get("n_envs"), config.get("hyperparams"), config["out"],
                env_kwargs={"reward_weights": feel_weights(w), **config.get("env_kwargs", {})},
                eval_freq=int(config.get("eval_freq", 0)), checkpoint_freq=0, progress=False,
                tensorboard=bool(config.get("tensorboard", False)),
                command=config.get("command"), overwrite=True)  # the sweep's folder is its own: a rerun replaces it
    return {"weight": w, "run_dir": str(res.out_dir), "wall_time_s": time.perf_counter() - t0,
            "n_timesteps": res.meta["n_timesteps"]}


def _ray_trainable(config: dict[str, Any]) -> None:
    from ray import tune

    tune.report(train_trial(config["trial"]))


def run_sweep(configs: list[dict[str, Any]], backend: str = "local", address: str | None = None,
              workers: int = 1, storage: str | Path | None = None, ray_cpus: int | None = None) -> list[dict]:
    """Run train_trial over configs: one after another (workers=1) or in a process pool (forkserver), or as
    Ray Tune trials (one CPU each) on the cluster at `address` or on a local Ray (ray_cpus CPUs)."""
    if backend == "local":
        if workers <= 1:
            return [train_trial(c) for c in configs]
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
            return list(pool.map(train_trial, configs))
    if backend != "ray":
        raise ValueError(f"backend = {backend!r}: expected 'local' or 'ray'")
    try:
        import ray
        from ray import tune
    except ImportError:
        raise ValueError("backend 'ray' needs Ray Tune: pip install 'regen-env[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            # the workers import this checkout's packages, as the driver does
            root = str(Path(__file__).resolve().parents[1])
            ray.init(num_cpus=ray_cpus or max(workers, 1), include_dashboard=False,
                     runtime_env={"env_vars": {"PYTHONPATH": root}})
        started = True
    try:
        storage_path = str(Path(storage or "out/ray").resolve())
        tuner = tune.Tuner(tune.with_resources(_ray_trainable, {"cpu": 1}),
                           param_space={"trial": tune.grid_search(configs)},
                           run_config=tune.RunConfig(storage_path=storage_path, name="pareto", verbose=0))
        grid = tuner.fit()
        out = []
        for r in grid:
            if r.error is not None:
                raise RuntimeError(f"Ray trial failed: {r.error}")
            out.append({k: r.metrics[k] for k in ("weight", "run_dir", "wall_time_s", "n_timesteps")})
        return sorted(out, key=lambda d: d["weight"])
    finally:
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------------------------ suites
def load_drives(suite: str | Sequence, format: str = "auto", dt_s: float = 0.1, conditions: bool = True):
    """A suite name (regen_env.scenarios.SUITES) or a folder (or file) of speed traces / measured logs: the
    formats `regen replay` reads (bmw-i3, table), or "cycle": CSVs with a time and a speed column; or a list
    of Drives, as it is. A measured log's drive keeps its measured conditions (MeasuredLog.drive_conditions:
    air density, ambient temperature, first SOC) unless `conditions` is False (the preset's for every drive)."""
    from regen_env.scenarios import SUITES, Drive, evaluation_suite
    from vehicle import cycles
    from vehicle.logs import read_logs

    if not isinstance(suite, str | Path):
        return list(suite), "drives"
    p = Path(suite)
    if suite in SUITES and not p.exists():
        return evaluation_suite(suite), suite
    if not p.exists():
        raise ValueError(f"--suite {suite!r}: neither a suite ({', '.join(SUITES)}) nor a file or folder")
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in (".csv", ".parquet")) if p.is_dir() else [p]
    if format == "cycle":
        return [Drive(cycles.load_cycle(f)) for f in files], str(p)
    drives = []
    for f in files:
        try:
            logs = read_logs(f, format)
        except ValueError:
            if format != "auto":
                raise
            logs = None
        # format auto: a file that is no log, or a table without speed_mps (TSDC: time_s, mps, grade), is a
        # speed-trace cycle
        if format == "auto" and (logs is None or any("speed_mps" not in lg for lg in logs)):
            drives.append(Drive(cycles.load_cycle(f)))
        else:
            drives.extend(Drive(lg.to_scenario(dt_s), conditions=lg.drive_conditions() if conditions else {})
                          for lg in logs)
    return drives, str(p)


# ------------------------------------------------------------------------------------------ the benchmark
@dataclass
class ParetoResult:
    """Points (one per strategy), the fronts, dominated points and hypervolumes."""

    car: str
    suite: str
    drives: list[str]
    feel_metric: str
    energy_metric: str
    points: list[dict[str, Any]]
    hypervolume: dict[str, float]
    reference: dict[str, float]
    trained: list[dict[str, Any]] = field(default_factory=list)
    targets: dict[str, Any] = field(default_factory=dict)
    plot_path: Path | None = None
    json_path: Path | None = None

    def as_dict(self) -> dict[str, Any]:
        from agents.evaluate import json_safe_row

        d = {k: getattr(self, k) for k in ("car", "suite", "drives", "feel_metric", "energy_metric", "hypervolume",
                                           "reference", "trained", "targets")}
        d["points"] = [{**{k: v for k, v in p.items() if k != "metrics"}, "metrics": json_safe_row(p["metrics"])}
                       for p in self.points]
        d["plot"], d["json"] = str(self.plot_path), str(self.json_path)
        return json.loads(json.dumps(d, default=str))

    def table(self) -> str:
        lines = [f"{self.car} on {self.suite} ({len(self.drives)} drives): {self.energy_metric} (higher better) "
                 f"against {self.feel_metric} (lower better)",
                 f"{'policy':34s} {'kind':9s} {'energy':>9s} {'feel':>9s}  front  dominated  valid"]
        for p in sorted(self.points, key=lambda p: (p["kind"], p["feel"])):
            lines.append(f"{p['name']:34s} {p['kind']:9s} {p['energy']:9.4g} {p['feel']:9.4g}  "
                         f"{'yes' if p['on_front'] else '   '}    {'yes' if p['dominated'] else 'no ':9s}  "
                         f"{'yes' if p['valid'] else 'no'}")
        lines.append("hypervolume: " + ", ".join(f"{k} {v:.4g}" for k, v in self.hypervolume.items())
                     + f" (reference: feel {self.reference['feel']:.4g}, energy {self.reference['energy']:.4g})")
        for k, v in self.targets.items():
            lines.append(f"{k}: {v}")
        return "\n".join(lines)


def baseline_policies(gains: Sequence[float], coast_decels: Sequence[float] = DEFAULT_COAST_DECELS_MPS2,
                      retarders: Sequence[float] = DEFAULT_RETARDERS_PER_S,
                      speed_gains: Sequence[float] = DEFAULT_SPEED_GAINS_S_PER_M,
                      rear_capped_speed_gains: Sequence[float] = ()) -> list[str]:
    """no-regen, the proportional sweep, the speed-gain sweep, the speed-gain sweep under the rear-axle
    adhesion cap, without and with its proportional floor ("speed-gain-<c>+rear-cap", "+rear-cap-floor"), the
    coast sweep ("coast" is 0.6 m/s^2), the retarder sweep, coast released at the brake pedal (the trivial
    strategy that a feel axis blind to lift-off rated perfect) and speed-scheduled."""
    from agents.baselines import CoastRegen, RearAdhesionCap, RearAdhesionCapFloor, RetarderRegen, SpeedGainRegen

    return ["no-regen", *(f"proportional-{k:g}" for k in gains), *(SpeedGainRegen(c).name for c in speed_gains),
            *(SpeedGainRegen(c).name + w.suffix for w in (RearAdhesionCap, RearAdhesionCapFloor)
              for c in rear_capped_speed_gains),
            *(CoastRegen(d).name for d in coast_decels), *(RetarderRegen(c).name for c in retarders),
            "coast+lift-off-only", "speed-scheduled"]


def brakes_rear_axle(car: str) -> bool:
    """Whether the car's motors brake the rear axle (its chain layout rwd1 / rwd2, thesis 4.8)."""
    from regen_env.core import car_setup

    return car_setup(car).regen_axle == "rear"


def score(summary: list[dict], kinds: dict[str, str], feel_metric: str, energy_metric: str) -> tuple[list, dict, dict]:
    """Points with front / dominated flags, hypervolume of each front, and the reference point."""
    pts = []
    for r in summary:
        if feel_metric not in r or energy_metric not in r:
            raise ValueError(f"metric {feel_metric!r} or {energy_metric!r} not in the evaluation's metrics "
                             f"{sorted(k for k in r if k != 'policy')}")
        valid = bool(r.get("valid", True)) and all(math.isfinite(float(r[m])) for m in (feel_metric, energy_metric))
        pts.append({"name": r["policy"], "kind": kinds[r["policy"]], "feel": float(r[feel_metric]),
                    "energy": float(r[energy_metric]), "valid": valid, "metrics": r})
    ok = [p for p in pts if p["valid"]]
    all_front = nondominated([p["feel"] for p in ok], [p["energy"] for p in ok])
    for p, f in zip(ok, all_front, strict=True):
        p["dominated"] = not bool(f)
    groups = {"baselines": [p for p in ok if p["kind"] == "baseline"],
              "learned": [p for p in ok if p["kind"] in ("trained", "zoo")]}
    for name, g in groups.items():
        front = nondominated([p["feel"] for p in g], [p["energy"] for p in g]) if g else []
        for p, f in zip(g, front, strict=True):
            p["on_front"] = bool(f)
            p["front"] = name
    for p in pts:
        p.setdefault("dominated", None)
        p.setdefault("on_front", False)
        p.setdefault("front", None)
    ref = {"feel": max((p["feel"] for p in ok), default=1.0) * 1.05,
           "energy": min((p["energy"] for p in ok), default=0.0)}
    hv = {name: hypervolume([p["feel"] for p in g], [p["energy"] for p in g], ref["feel"], ref["energy"])
          for name, g in groups.items()}
    return pts, hv, ref


SAFETY_FIGURES = ("peak_rear_slip", "abs_interventions", "time_above_slip_threshold_s", "rear_adhesion_excess_s")
# signed (regen_env.metrics): > 0 is the rear over-braked against the ideal share; below 0 the rear is
# under-braked, the stable side, so only an excess above both the baseline's and 0 is worse
REAR_SHARE_FIGURES = ("rear_share_excess", "rear_share_excess_max")
TARGET_MARGIN = 0.10  # issue 11: at least 10 % more energy than the baseline at equal or better feel


def worse_safety_figures(m: dict, b: dict, own: dict) -> list[str]:
    """The safety figures of metrics `m` worse than the baseline's `b`, each judged against the larger of the
    baseline's figure, the car's own (`own`, no-regen's metrics; {} where unknown) and 0 (targets)."""
    def limit(s: str) -> float:
        return max(float(b.get(s, 0.0)), float(own.get(s, 0.0)), 0.0)

    def worse(s: str) -> bool:  # a NaN figure is never "no worse"
        return not float(m[s]) <= limit(s) + 1e-9

    return ([s for s in SAFETY_FIGURES if s in m and worse(s)]
            + [s for s in REAR_SHARE_FIGURES if s in m and s in b and worse(s)])


def targets(points: list[dict], baseline: str = "proportional-0.4", margin: float = TARGET_MARGIN) -> dict[str, Any]:
    """The issue's targets for the learned points: none dominated by a baseline (valid, and no safety metric
    worse than the baseline's: rear slip, ABS, time above the slip threshold, the rear axle's adhesion
    utilisation beyond the front's (UN R13-H), and the rear brake share beyond the ideal where it is above 0;
    each judged against the larger of the baseline's figure and the car's own, no-regen's, where no-regen is a
    point: regen only adds braking, so a baseline below the car alone is the drive's noise, not a safer rule),
    and >= margin more energy than `baseline` at equal or better feel, without
    consuming more than it (a gross energy axis such as recovered_share can rise with consumption: braking
    harder and driving to make it up; a point whose rows lack consumption is judged without it). The energy
    ratio needs the baseline's energy above 0; it is None otherwise and the 10 % target is not met.
    `dominated_by_baselines_less_safe` names the dominating baselines that fail that safety rule themselves.
    `energy_over_baseline_line`: the energy above the straight line between the two valid front baselines
    that bracket the point's feel (beyond the gentlest one's feel: the strongest one's energy; None below the
    gentlest feel). Undominated is judged on the swept levels alone, so a point between two levels can be
    undominated and still lie under that line: the line tells what the policy adds over the rules."""
    base = next((p for p in points if p["name"] == baseline), None)
    baselines = [p for p in points if p["kind"] == "baseline" and p["valid"]]
    out: dict[str, Any] = {}
    own = next((p["metrics"] for p in points if p["name"] == "no-regen"), {})
    keep = nondominated([b["feel"] for b in baselines], [b["energy"] for b in baselines])
    front = sorted((b["feel"], b["energy"]) for b, k in zip(baselines, keep, strict=True) if k)

    def over_line(p: dict) -> float | None:
        if not front or p["feel"] < front[0][0]:
            return None
        return float(p["energy"] - np.interp(p["feel"], [f for f, _ in front], [e for _, e in front]))

    def safety_no_worse(m: dict, b: dict) -> bool:
        return not worse_safety_figures(m, b, own)

    for p in points:
        if p["kind"] not in ("trained", "zoo"):
            continue
        dominated_by = [b["name"] for b in baselines if b["feel"] <= p["feel"] and b["energy"] >= p["energy"]
                        and (b["feel"] < p["feel"] or b["energy"] > p["energy"])]
        entry: dict[str, Any] = {"valid": p["valid"], "dominated_by_baselines": dominated_by,
                                 "energy_over_baseline_line": over_line(p)}
        if base is not None:
            entry["safety_no_worse_than_" + baseline] = safety_no_worse(p["metrics"], base["metrics"])
            # dominance is on energy and feel alone (the rule); which of those baselines buy it unsafely
            entry["dominated_by_baselines_less_safe"] = [
                b["name"] for b in baselines if b["name"] in dominated_by
                and not safety_no_worse(b["metrics"], base["metrics"])]
            entry["energy_vs_" + baseline] = (p["energy"] / base["energy"] - 1.0) if base["energy"] > 0 else None
            entry["feel_no_worse"] = p["feel"] <= base["feel"]
            c_p, c_b = (float(x["metrics"].get("consumption_kwh_per_100km", math.nan)) for x in (p, base))
            entry["consumption_no_worse"] = not (math.isfinite(c_p) and math.isfinite(c_b)) or c_p <= c_b + 1e-12
            entry["target_10pct_met"] = bool(entry["feel_no_worse"] and entry["energy_vs_" + baseline] is not None
                                             and entry["energy_vs_" + baseline] >= margin and p["valid"]
                                             and entry["consumption_no_worse"])
        out[p["name"]] = entry
    return out


def run_pareto(car: str = "saab-93-ehb", suite: str | Sequence = "held-out",
               weights: Sequence[float] = (0.25, 1.0, 4.0),
               n_timesteps: int = 200_000, algo: str = "ppo", gains: Sequence[float] = tuple(np.arange(1, 11) / 10),
               backend: str = "local", address: str | None = None, out: str | Path = "out/pareto", seed: int = 0,
               feel_metric: str = DEFAULT_FEEL_METRIC, energy_metric: str = DEFAULT_ENERGY_METRIC,
               workers: int = 1, progress: bool = True, format: str = "auto", n_envs: int | None = None,
               hyperparams: dict[str, Any] | None = None, zoo: bool = True,
               control_period_s: float | None = None,
               coast_decels: Sequence[float] = DEFAULT_COAST_DECELS_MPS2,
               retarders: Sequence[float] = DEFAULT_RETARDERS_PER_S,
               speed_gains: Sequence[float] = DEFAULT_SPEED_GAINS_S_PER_M,
               runs: Sequence[str | Path] = (), conditions: bool = True,
               rear_capped_speed_gains: Sequence[float] = DEFAULT_REAR_CAPPED_SPEED_GAINS_S_PER_M) -> ParetoResult:
    """Train the weight sweep, evaluate it with the zoo, the baselines and any earlier `regen train` runs
    (`runs`: their directories, points named `run:<directory name>`) on the suite, score and plot. The
    rear-capped speed-gain sweep joins the baselines on a car whose motors brake the rear axle only (on a
    front-driven car the cap passes every request: the same points as the speed-gain sweep).
    conditions: measured logs' drives in their logged conditions (load_drives), else in the preset's."""
    from agents.evaluate import evaluate
    from agents.modelzoo import zoo_model_for
    from agents.train import ENV_IDS
    from agents.trained import TrainedPolicy

    if car not in ENV_IDS:
        raise ValueError(f"--car {car!r}: expected one of {sorted(ENV_IDS)}")
    if n_timesteps < 1:
        raise ValueError(f"--n-timesteps {n_timesteps}: expected a positive integer")
    for flag, levels, zero_ok, what in (("--gains", gains, True, "a gain >= 0"),
                                        ("--coast-decels", coast_decels, False, "a deceleration > 0 (m/s^2)"),
                                        ("--retarders", retarders, False, "a deceleration per speed > 0 (1/s)"),
                                        ("--speed-gains", speed_gains, False, "a gain per speed > 0 (s/m)"),
                                        ("--rear-capped-speed-gains", rear_capped_speed_gains, False,
                                         "a gain per speed > 0 (s/m)")):
        for x in levels:
            if not (math.isfinite(x) and (x > 0 or (zero_ok and x == 0))):
                raise ValueError(f"{flag}: {x!r} is not {what}")
    names = [f"run:{Path(r).name}" for r in runs]
    if len(set(names)) < len(names):
        raise ValueError(f"--runs {[str(r) for r in runs]}: two runs share a directory name; expected distinct names")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file: expected a directory")
    out.mkdir(parents=True, exist_ok=True)
    drives, suite_name = load_drives(suite, format, conditions=conditions)
    configs = [{"weight": float(w), "env_id": ENV_IDS[car], "algo": algo, "n_timesteps": int(n_timesteps),
                "seed": int(seed), "n_envs": n_envs, "hyperparams": hyperparams,
                "out": str((out / f"{algo}_feel_x{w:g}").resolve())} for w in weights]
    trained = run_sweep(configs, backend, address, workers, storage=out / "ray") if configs else []
    policies: list[Any] = []
    kinds: dict[str, str] = {}
    periods = []
    for t in trained:
        p = TrainedPolicy(t["run_dir"], name=f"{algo}-feel-x{t['weight']:g}")
        policies.append(p)
        kinds[p.name] = "trained"
        periods.append(p.meta.get("control_period_s"))
    for r, name in zip(runs, names, strict=True):
        p = TrainedPolicy(r, name=name)
        if p.meta.get("car") != car:
            raise ValueError(f"--runs {str(r)!r}: a run of car {p.meta.get('car')!r}; expected {car!r}")
        policies.append(p)
        kinds[name] = "trained"
        periods.append(p.meta.get("control_period_s"))
    for z in zoo_model_for(car) if zoo else []:
        p = TrainedPolicy(Path(__file__).parent / "zoo" / z[4:], name=z)
        policies.append(p)
        kinds[z] = "zoo"
        periods.append(p.meta.get("control_period_s"))
    capped = rear_capped_speed_gains if brakes_rear_axle(car) else ()
    for b in baseline_policies(gains, coast_decels, retarders, speed_gains, capped):
        policies.append(b)
        kinds[b] = "baseline"
    if control_period_s is None:
        known = {float(x) for x in periods if x is not None}
        control_period_s = known.pop() if len(known) == 1 else 0.1
    ev = evaluate(policies, drives, car, control_period_s, progress=progress)
    pts, hv, ref = score(ev.summary, kinds, feel_metric, energy_metric)
    res = ParetoResult(car=car, suite=suite_name, drives=ev.suite, feel_metric=feel_metric,
                       energy_metric=energy_metric, points=pts, hypervolume=hv, reference=ref, trained=trained,
                       targets=targets(pts))
    res.plot_path = plot_pareto(res, out / "pareto.png")
    res.json_path = out / "pareto.json"
    res.json_path.write_text(json.dumps(res.as_dict(), indent=1))
    return res


def select_by_targets(run_dirs: list[str | Path], suite: str | list = "train-flat-driving",
                      baseline: str = "proportional-0.4", out: str | Path = "out/select",
                      progress: bool = False) -> list[dict[str, Any]]:
    """Rank runs of one car, of any commands, by issue 11's targets on a training suite, never the held-out
    drives: each run is scored with `regen pareto`'s baseline sweeps on `suite` (agents.pareto.targets). Runs
    that meet every target there (valid, no baseline dominates them, no safety figure worse than `baseline`'s,
    >= 10 % more energy than it at equal or better feel and consumption) come first, the most energy over
    `baseline` first; then the rest: valid before invalid, undominated before dominated, safe before not,
    then by energy over `baseline`. The default suite is the training pool's driving
    windows as drawn and again on a flat road: the reward of `select_on_training_pool` is one command's own
    trade-off, and the windows' random grades alone favour a strategy that regenerates downhill
    (docs/training.md). Each row: run, seed, rank, meets_targets, missed (the targets it misses: valid,
    undominated, safety, feel, consumption, energy), energy, feel, valid, energy_vs_<baseline>,
    dominated_by_baselines, safety_no_worse_than_<baseline>, energy_over_baseline_line (targets); the
    suite's pareto.json and plot go to `out`."""
    from regen_env.scenarios import refuse_held_out

    if not run_dirs:
        raise ValueError("run_dirs: empty; expected the directories of `regen train` runs of one car")
    bare = [str(d) for d in run_dirs if not (Path(d) / "meta.json").is_file()]
    if bare:
        raise ValueError(f"--select: {bare} {'is not a run' if len(bare) == 1 else 'are not runs'} (no meta.json"
                         f"{'' if all(Path(d).is_dir() for d in bare) else '; no such directory'}); expected the "
                         "directories of `regen train` runs")
    drives, _ = load_drives(suite)
    refuse_held_out(drives, f"--suite {suite if isinstance(suite, str) else 'drives'}")
    metas = [json.loads((Path(d) / "meta.json").read_text()) if (Path(d) / "meta.json").is_file() else {}
             for d in run_dirs]
    cars = {m.get("car") for m in metas}
    if len(cars) != 1 or None in cars:
        raise ValueError(f"runs {[str(d) for d in run_dirs]}: cars {sorted(map(str, cars))}; expected runs of one "
                         "car, each with its meta.json")
    periods = {m.get("control_period_s") for m in metas}
    if len(periods) != 1:
        raise ValueError(f"runs {[str(d) for d in run_dirs]}: control periods {sorted(map(str, periods))} s; "
                         "expected runs of one control period (each is scored at it)")
    res = run_pareto(car=cars.pop(), suite=suite if isinstance(suite, str) else drives, weights=(), zoo=False,
                     runs=run_dirs, out=out, progress=progress)
    by = {p["name"]: p for p in res.points}
    if baseline not in by:
        raise ValueError(f"baseline {baseline!r}: not among the swept baselines {sorted(by)}")
    scored = targets(res.points, baseline)
    vs, safe = "energy_vs_" + baseline, "safety_no_worse_than_" + baseline
    rows = []
    for d, m in zip(run_dirs, metas, strict=True):
        name = f"run:{Path(d).name}"
        t, p = scored[name], by[name]
        missed = [what for what, ok in (("valid", p["valid"]), ("undominated", not t["dominated_by_baselines"]),
                                        ("safety", t.get(safe)), ("feel", t.get("feel_no_worse")),
                                        ("consumption", t.get("consumption_no_worse")),
                                        ("energy", t.get(vs) is not None and t[vs] >= TARGET_MARGIN)) if not ok]
        rows.append({"run": str(d), "seed": m.get("seed"), "meets_targets": not missed, "missed": missed,
                     "energy": p["energy"], "feel": p["feel"], "valid": p["valid"], vs: t.get(vs),
                     "dominated_by_baselines": t["dominated_by_baselines"], safe: t.get(safe),
                     "energy_over_baseline_line": t["energy_over_baseline_line"]})
    rows.sort(key=lambda r: (not r["meets_targets"], not r["valid"], bool(r["dominated_by_baselines"]),
                             not r[safe], -(r[vs] if r[vs] is not None else -math.inf)))
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return rows


_LINE_COLOURS = ("C3", "C4", "C8", "C9", "C6", "C5")  # apart from the points' C0-C2


def _baseline_families(points: list[dict]) -> dict[str, list[dict]]:
    """Baselines swept over one number ("proportional-0.2", "proportional-0.4", ...) by rule, where >= 2; a
    rule inside wrappers is its own family, named with the number's place ("speed-gain-<x>+rear-cap")."""
    fam: dict[str, list[dict]] = {}
    for p in points:
        base, plus, wrappers = p["name"].partition("+")
        head, _, level = base.rpartition("-")
        if p["kind"] == "baseline" and p["valid"] and head:
            try:
                float(level)
            except ValueError:
                continue
            fam.setdefault(f"{head}-<x>{plus}{wrappers}", []).append(p)
    for p in points:  # a rule's default level is its bare name ("coast" is coast at 0.6 m/s^2)
        if p["kind"] == "baseline" and p["valid"] and p["name"] + "-<x>" in fam:
            fam[p["name"] + "-<x>"].append(p)
    return {k: v for k, v in fam.items() if len(v) >= 2}


def plot_pareto(res: ParetoResult, path: str | Path) -> Path:
    """Energy against pedal feel: baselines and learned points, both fronts as staircases, dominated points
    hollow, invalid runs grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"baseline": "C0", "trained": "C1", "zoo": "C2"}
    fig, ax = plt.subplots(figsize=(9, 6), constrained_layout=True)
    families = _baseline_families(res.points)
    for k, (family, members) in enumerate(sorted(families.items())):  # each swept rule as one line
        members.sort(key=lambda p: p["feel"])
        ax.plot([p["feel"] for p in members], [p["energy"] for p in members], color=_LINE_COLOURS[k % 6], lw=0.9,
                alpha=0.7, zorder=2, label=f"{family} ({len(members)} levels)")
    swept = {p["name"] for m in families.values() for p in m}
    for k, p in enumerate(res.points):
        c = colours[p["kind"]] if p["valid"] else "0.7"
        face = "none" if p["dominated"] else c
        ax.scatter(p["feel"], p["energy"], s=60 if p["kind"] != "baseline" else 36, edgecolors=c, facecolors=face,
                   zorder=3, marker={"baseline": "o", "trained": "s", "zoo": "D"}[p["kind"]])
        if p["name"] not in swept or p["name"] == "proportional-0.4":  # a swept rule is named in the legend
            ax.annotate(p["name"], (p["feel"], p["energy"]), textcoords="offset points",
                        xytext=(5, 5 - 11 * (k % 2)), fontsize=7, color=c)
    for name, c in (("baselines", "C0"), ("learned", "C1")):
        f = sorted((p for p in res.points if p.get("front") == name and p["on_front"]), key=lambda p: p["feel"])
        if not f:
            continue
        xs, ys = [f[0]["feel"]], [res.reference["energy"]]
        for a, b in zip(f, f[1:] + [None], strict=True):
            xs += [a["feel"], b["feel"] if b else res.reference["feel"]]
            ys += [a["energy"], a["energy"]]
        ax.plot(xs, ys, color=c, lw=1.2, alpha=0.8,
                label=f"{name} front (hypervolume {res.hypervolume[name]:.3g})")
    for kind, c in colours.items():
        ax.scatter([], [], color=c, label=kind)
    ax.scatter([], [], facecolors="none", edgecolors="k", label="dominated")
    ax.scatter([], [], color="0.7", label="invalid (outside the trace tolerance)")
    ax.set_xlabel(f"{res.feel_metric} (lower is better)")
    ax.set_ylabel(f"{res.energy_metric} (higher is better)")
    ax.set_title(f"{res.car}: energy against pedal feel on {res.suite} ({len(res.drives)} drives)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
