"""Rollouts of strategies over a scenario suite, batched, and their metrics: `regen evaluate` and `regen demo`.

All policies and drives run as the envs of one RegenCore (policy p drives envs p*D .. p*D+D-1); each env's
plant signals are logged at the control period and become one regen_env.metrics.Trace. A policy that leaves
the drive-trace tolerance on some drive beyond MetricSettings.trace_budget_s is invalid: it gets no rank and is
drawn grey.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.baselines import BASELINES
from agents.registry import make_policy
from regen_env.core import DEFAULT_CONTROL_PERIOD_S, CarSetup, RegenCore, car_setup
from regen_env.metrics import (
    CONTEXT_METRICS,
    METRIC_BETTER,
    METRIC_UNITS,
    MetricSettings,
    Trace,
    episode_metrics,
    json_safe,
    suite_metrics,
)
from regen_env.policy import Policy
from regen_env.reward import RewardWeights, corner_brake_force_n, effective_mass_kg, reference_decel_trace
from regen_env.scenarios import Drive, Randomisation, evaluation_suite
from vehicle.driveline import battery_records, pack_ocv_v
from vehicle.params import per_env
from vehicle.signals import LOG_INDEX

DEMO_POLICIES = tuple(BASELINES)
TABLE_COLUMNS = ("rank", "valid", "trace_violation_s", "consumption_kwh_per_100km", "energy_saved_share",
                 "recovered_share",
                 "braking_reference_kwh", "pedal_predictability", "pedal_map_deviation_mps2", "feel_deviation_mps2",
                 "jerk_rms",
                 "jerk_peak", "peak_rear_slip", "episode_return")
# the strategy every row's saved energy is measured against: the car's own brakes (and its own regen on a BEV)
REFERENCE_POLICY = "no-regen"
# the evaluation's own columns beside the metrics' (the saved energy needs the reference's run of each drive)
SAVED_UNITS = {"energy_saved_kwh_per_100km": "kWh/100 km", "energy_saved_share": "%"}
COLUMN_UNITS = {**METRIC_UNITS, **SAVED_UNITS, "episode_return": "-", "rank": ""}
COLUMN_BETTER = {**METRIC_BETTER, **dict.fromkeys(SAVED_UNITS, "higher"),
                 "episode_return": "higher"}  # the reward: -energy - feel - safety - trace


@dataclass
class Evaluation:
    """Metrics of each policy over the suite (`summary`: one dict per policy) and per drive (`per_drive`)."""

    car: str
    suite: list[str]
    control_period_s: float
    summary: list[dict] = field(default_factory=list)
    per_drive: list[dict] = field(default_factory=list)
    traces: dict[str, list[Trace]] = field(default_factory=dict)

    def table(self, columns: Sequence[str] = TABLE_COLUMNS) -> str:
        """A fixed-width text table of the summary, valid policies first by rank."""
        head = ["policy", *columns]
        units = ["", *(COLUMN_UNITS.get(c, "") for c in columns)]
        order = sorted(self.summary, key=lambda r: (r["rank"] is None, r["rank"] or 0))
        rows = [[r["policy"], *(_fmt(r[c]) for c in columns)] for r in order]
        widths = [max(len(str(x)) for x in col) for col in zip(head, units, *rows, strict=True)]
        line = lambda cells: "  ".join(str(c).rjust(w) if k else str(c).ljust(w)  # noqa: E731
                                       for k, (c, w) in enumerate(zip(cells, widths, strict=True)))
        better = ["", *("" if c == "rank" else "(context)" if c in CONTEXT_METRICS
                        else "(" + ("↑" if COLUMN_BETTER[c] == "higher" else "↓") + ")" for c in columns)]
        return "\n".join([line(head), line(units), line(better), *(line(r) for r in rows)])

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """Write summary and per-drive CSV, JSON (strict: NaN and inf as null) and the scatter PNG."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"summary_csv": out / "evaluation_summary.csv", "per_drive_csv": out / "evaluation_per_drive.csv",
                 "json": out / "evaluation.json", "plot": out / "energy_vs_pedal_feel.png"}
        for key, rows in (("summary_csv", self.summary), ("per_drive_csv", self.per_drive)):
            with open(paths[key], "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
        paths["json"].write_text(json.dumps({"car": self.car, "suite": self.suite,
                                             "control_period_s": self.control_period_s,
                                             "summary": [json_safe_row(r) for r in self.summary],
                                             "per_drive": [json_safe_row(r) for r in self.per_drive]}, indent=1))
        plot_scatter(self, paths["plot"])
        return paths


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    if isinstance(x, str):
        return x
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:.4g}"


def json_safe_row(row: dict) -> dict:
    """A summary or per-drive row for strict JSON: nan and inf as None; strings, flags and ranks as they are."""
    plain = {k: v for k, v in row.items() if isinstance(v, str | bool) or v is None or k == "rank"}
    return {**plain, **json_safe({k: v for k, v in row.items() if k not in plain})}


def _suite(suite: str | Sequence[Drive]) -> tuple[list[Drive], str]:
    if isinstance(suite, str):
        return evaluation_suite(suite), suite
    return list(suite), "custom"


ROLLOUT_LOG_BUDGET_BYTES = 3 * 2**30  # the plant log of one batched rollout; more is run in chunks


def rollout(policies: Sequence[str | Policy], suite: str | Sequence[Drive] = "standard",
            car: str | CarSetup = "saab-93-ehb",
            control_period_s: float = DEFAULT_CONTROL_PERIOD_S, reward_weights: RewardWeights | None = None,
            seed: int = 0, progress: bool = False) -> tuple[dict[str, list[Trace]], dict[str, np.ndarray]]:
    """Run every policy on every drive (each drive once, on its first road, no randomisation).

    Policies and drives are batched into one plant run while its log fits ROLLOUT_LOG_BUDGET_BYTES, else run
    in chunks (by policies, then by drives) with the same results: each drive meets the same sensor noise.
    Returns ({policy name: [Trace per drive]}, {policy name: episode return per drive}).
    """
    drives, _ = _suite(suite)
    pols = [make_policy(p) if isinstance(p, str) else p for p in policies]
    names = [p.name for p in pols]
    if not pols:
        raise ValueError("policies: none given; expected at least one strategy name (e.g. no-regen)")
    if len(set(names)) != len(names):
        raise ValueError(f"policies {names}: each policy must appear once")
    setup = car if isinstance(car, CarSetup) else car_setup(car)
    traces: dict[str, list] = {name: [None] * len(drives) for name in names}
    rets = {name: np.zeros(len(drives)) for name in names}
    for group, idx in _chunks(pols, drives, control_period_s):
        tr, rt = _rollout_batch(group, [drives[i] for i in idx], idx, setup, control_period_s, reward_weights,
                                seed, progress)
        for name in tr:
            for i, t, r in zip(idx, tr[name], rt[name], strict=True):
                traces[name][i], rets[name][i] = t, r
    return traces, rets


def _chunks(pols: list[Policy], drives: list[Drive], control_period_s: float):
    """(policies, suite indices of the drives) batches whose plant log fits ROLLOUT_LOG_BUDGET_BYTES."""
    from vehicle.signals import LOG_NAMES

    def log_bytes(ds: list[Drive]) -> float:
        steps = max(d.scenario.duration_s for d in ds) / control_period_s + 3
        return len(ds) * steps * len(LOG_NAMES) * 8.0

    per_policy = log_bytes(drives)
    if per_policy <= ROLLOUT_LOG_BUDGET_BYTES:
        k = max(int(ROLLOUT_LOG_BUDGET_BYTES // per_policy), 1)
        for i in range(0, len(pols), k):
            yield pols[i:i + k], list(range(len(drives)))
        return
    order = np.argsort([-d.scenario.duration_s for d in drives], kind="stable")  # long drives together
    batches, cur = [], []
    for j in order:
        if cur and log_bytes([drives[i] for i in [*cur, j]]) > ROLLOUT_LOG_BUDGET_BYTES:
            batches.append(cur)
            cur = []
        cur.append(int(j))
    batches.append(cur)
    for p in pols:
        for b in batches:
            yield [p], sorted(b)


def _rollout_batch(pols: list[Policy], drives: list[Drive], index: list[int], setup: CarSetup,
                   control_period_s: float, reward_weights: RewardWeights | None, seed: int,
                   progress: bool) -> tuple[dict[str, list[Trace]], dict[str, np.ndarray]]:
    """One batched rollout of `pols` over `drives`, whose suite indices are `index` (the sensor noise each
    drive meets)."""
    names = [p.name for p in pols]
    n_d = len(drives)
    n = n_d * len(pols)
    rows = np.tile(np.arange(n_d), len(pols))
    # every policy meets the same sensor noise on a drive: a comparison, not a draw of noise per policy
    core = RegenCore(setup, n, control_period_s, pool=drives, randomisation=Randomisation.none(),
                     reward_weights=reward_weights, max_episode_steps=0, seed=seed,
                     noise_index=np.tile(np.asarray(index), len(pols)))
    core.reset_envs(rows=rows)
    for p in pols:
        p.bind(core.spec, n_d)
        p.reset()
    durations = np.array([d.scenario.duration_s for d in drives])
    n_steps = int(math.ceil(durations.max() / core.control_period_s)) + 1
    log = core.plant.new_log(n_steps + 1)
    core.log_to(log, core.steps_per_action)
    rec = _Recorder(core, n_steps)
    end = np.full(n, -1, dtype=np.int64)
    returns = np.zeros(n)
    action = np.zeros((n, core.n_motors))
    from tqdm import tqdm

    bar = tqdm(total=n_steps, desc=f"evaluate {len(pols)} policies x {n_d} drives", unit="step",
               disable=not progress, mininterval=1.0)
    obs = core.obs.out
    for k in range(n_steps):
        for j, p in enumerate(pols):
            action[j * n_d:(j + 1) * n_d] = p.act(obs[j * n_d:(j + 1) * n_d])
        core.step(action)
        rec.record(k)
        running = end < 0
        returns[running] += core.reward[running]
        done = running & (core.terminated | core.truncated)
        end[done] = k
        bar.update(1)
        if (end >= 0).all():
            break
    bar.close()
    end[end < 0] = k
    traces = {name: [rec.trace(j * n_d + d, int(end[j * n_d + d]) + 1, log) for d in range(n_d)]
              for j, name in enumerate(names)}
    rets = {name: returns[j * n_d:(j + 1) * n_d].copy() for j, name in enumerate(names)}
    return traces, rets


class _Recorder:
    """Cumulative energies, SOC and the trace band after every control period (the plant log holds the rest)."""

    def __init__(self, core: RegenCore, n_steps: int) -> None:
        self.core = core
        self.e = np.zeros((6, core.n, n_steps + 1))  # charged, consumed, braking energy, soc, band low, high
        self.e[3, :, 0] = self._soc()
        for j, v0 in enumerate((-1e3, 1e3)):  # the start row: at the drive's own initial speed
            self.e[4 + j, :, 0] = v0
        car = core.setup.car
        n = core.n
        self.radius = core.plant.kp["radius"]
        chassis = {k: per_env(getattr(car.chassis, k), n) for k in ("front_static_load_fraction", "cg_height_m",
                                                                      "wheelbase_m", "gravity_mps2")}
        self.meta = [{k: float(v[i]) for k, v in chassis.items()} for i in range(n)]
        bat = core.setup.driveline.battery
        ocv = np.asarray(bat.ocv_vs_soc_cell_v, dtype=float)
        v_max = float(np.max(pack_ocv_v(battery_records(bat, n), 100.0, ocv[:, 0], ocv[:, 1])))
        for m in self.meta:
            m.update(soc_max_percent=float(np.max(per_env(bat.soc_max_percent, 1))),
                     soc_min_percent=float(np.max(per_env(bat.soc_min_percent, 1))),
                     battery_max_voltage_v=v_max,
                     battery_capacity_ah=float(np.max(per_env(bat.capacity_ah, 1))))

    def _soc(self) -> np.ndarray:
        c = self.core
        return c.plant.battery["soc_percent"] if c.setup.is_bev else c.chain.battery_state["soc_percent"]

    def record(self, k: int) -> None:
        e = self.core.energy_j()
        self.e[0, :, k + 1] = e["battery_charged"]
        self.e[1, :, k + 1] = e["consumed"]
        self.e[2, :, k + 1] = e["braking"]
        self.e[3, :, k + 1] = self._soc()
        self.e[4:6, :, k + 1] = self.core.trace_band_mps.T

    def trace(self, i: int, n_rows: int, log: np.ndarray) -> Trace:
        """Env i's first n_rows control periods, after a row for its start."""
        c = self.core
        lg = log[i, :n_rows]
        col = lambda name: lg[:, LOG_INDEX[name]]  # noqa: E731
        v0 = float(c.plant.pool[c.plant.sc_row[i]].initial_speed_mps)
        first = lambda name, x0=0.0: np.concatenate([[x0], col(name)])  # noqa: E731
        corners = ("fl", "fr", "rl", "rr")
        force = np.zeros((n_rows + 1, 4))
        prop = np.zeros(n_rows + 1)  # the propulsion's own braking force (the reference map's engine drag)
        for k, cn in enumerate(corners):
            drive, r = col(f"drive_torque_{cn}_nm"), float(self.radius[i, k])
            force[1:, k] = corner_brake_force_n(col(f"oem_torque_{cn}_nm"), col(f"ehb_torque_{cn}_nm"), drive, r)
            prop[1:] += corner_brake_force_n(0.0, 0.0, drive, r)
        if c.setup.is_bev:
            regen = sum(np.maximum(-col(f"drive_torque_{cn}_nm"), 0.0) for cn in corners)
        else:
            regen = sum(col(f"ehb_torque_{cn}_nm") for cn in corners)
        pedal, thr, v, grade = (first("pedal_travel_m"), first("throttle"), first("speed_mps", v0), first("grade"))
        ref = reference_decel_trace(pedal, thr, v, grade, prop, c.weights.reference_gain, c.plant.kp[i],
                                    c.plant._tables[0], c.plant._tables[1])
        demand = trace_braking_demand_w(c.plant.pool[c.plant.sc_row[i]], c.plant.kp[i], c.plant._tables,
                                        np.arange(n_rows + 1) * c.control_period_s)
        arrays = dict(speed_mps=v, accel_mps2=first("accel_mps2"), pedal_travel_m=pedal, throttle=thr,
                      reference_decel_mps2=ref,
                      slip_rl=first("slip_rl"), slip_rr=first("slip_rr"),
                      brake_force_front_n=force[:, 0] + force[:, 1], brake_force_rear_n=force[:, 2] + force[:, 3],
                      regen_wheel_torque_nm=np.concatenate([[0.0], regen]), distance_m=first("distance_m"),
                      battery_charged_j=self.e[0, i, : n_rows + 1], energy_consumed_j=self.e[1, i, : n_rows + 1],
                      braking_energy_j=self.e[2, i, : n_rows + 1], soc_percent=self.e[3, i, : n_rows + 1],
                      trace_low_mps=self.e[4, i, : n_rows + 1], trace_high_mps=self.e[5, i, : n_rows + 1],
                      braking_demand_w=demand)
        return Trace.from_arrays(c.control_period_s, arrays, self.meta[i])


def trace_braking_demand_w(scenario, kp, tables: tuple, times_s: np.ndarray) -> np.ndarray:
    """Braking power (W, >= 0) the drive's target trace demands at the wheels at `times_s`: -m_eff (dv/dt +
    road load) v where that is positive, m_eff = regen_env.reward.effective_mass_kg, the road load (rolling
    resistance, drag, grade, as a deceleration) from regen_env.reward.reference_decel with no pedal and no
    propulsion (kp: the env's plant kernel record)."""
    v = np.asarray(scenario.target_speed_mps, dtype=np.float64)
    grade = np.asarray(scenario.grade, dtype=np.float64)
    zeros = np.zeros_like(v)
    road = reference_decel_trace(zeros, zeros + 1.0, v, grade, zeros, 0.0, kp, tables[0], tables[1])
    force = effective_mass_kg(kp) * (np.gradient(v, scenario.dt_s) + road)
    return np.interp(times_s, scenario.time_s, np.maximum(-force, 0.0) * v)


def energy_saved(m: dict[str, float], ref: dict[str, float]) -> dict[str, float]:
    """The energy a strategy saved on the same drives against REFERENCE_POLICY's run (metrics `m`, `ref`).

    energy_saved_kwh_per_100km: the reference's consumption minus the strategy's [kWh/100 km].
    energy_saved_share [% of the drives' braking demand, braking_reference_kwh; 0 when they demand none]:
        the smaller of two savings, each honest where the other can be gamed:
        net: 100 x (reference consumption x distance - energy_kwh) / braking_reference_kwh, all the energy
            the strategy's run did not use, net of what its braking costs elsewhere (propulsion made up after
            braking harder than the drive asks, the battery's round trip); per distance, so that a run behind
            the trace is not credited the road it left out. It also credits driving slower inside the trace
            tolerance (less drag): a BEV residual policy learned to, 8.9 % "saved" at 1 % less distance.
        regen: recovered_share - the reference's, the extra charge the drive's braking demand accounts for,
            which the speed profile cannot raise (but braking beyond the demand can: it is gross).
        So the reference scores 0, a strategy that costs energy below 0, and one that recovers more only where
        that energy comes back.
    """
    saved = ref["consumption_kwh_per_100km"] - m["consumption_kwh_per_100km"]
    ref_kwh = ref["braking_reference_kwh"]
    if not (ref_kwh > 0 and math.isfinite(saved)):
        return {"energy_saved_kwh_per_100km": saved, "energy_saved_share": 0.0}
    net = 100.0 * saved * m["distance_km"] / 100.0 / ref_kwh
    regen = m["recovered_share"] - ref["recovered_share"]
    return {"energy_saved_kwh_per_100km": saved, "energy_saved_share": min(net, regen)}


def evaluate(policies: Sequence[str | Policy] = DEMO_POLICIES, suite: str | Sequence[Drive] = "standard",
             car: str | CarSetup = "saab-93-ehb", control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
             settings: MetricSettings | None = None, reward_weights: RewardWeights | None = None,
             progress: bool = False, seed: int = 0) -> Evaluation:
    """Roll the policies out over the suite and compute their metrics (suite-pooled and per drive).

    Each summary row: the policy, its metrics (regen_env.metrics.suite_metrics), the energy it saved against
    the reference strategy no-regen on the same drives (`energy_saved`; the reference is run beside the
    policies when it is not one of them, and left out of the rows), `valid` (bool: within the
    drive-trace budget on every drive), `episode_return` (the reward summed over all drives, higher is
    better) and `rank` (1 = highest return among the valid policies; None for an invalid one).
    """
    drives, _ = _suite(suite)
    settings = settings or MetricSettings()
    pols = [make_policy(p) if isinstance(p, str) else p for p in policies]
    hidden = REFERENCE_POLICY not in [p.name for p in pols]
    runs = [*pols, make_policy(REFERENCE_POLICY)] if hidden else pols
    traces, returns = rollout(runs, drives, car, control_period_s, reward_weights, seed=seed, progress=progress)
    ref = traces.pop(REFERENCE_POLICY) if hidden else traces[REFERENCE_POLICY]
    ev = Evaluation(car=car if isinstance(car, str) else car.car.name, suite=[d.scenario.name for d in drives],
                    control_period_s=control_period_s, traces=traces)
    ref_m = suite_metrics(ref, settings)
    ref_per_drive = [episode_metrics(t, settings) for t in ref]
    for name, tr in traces.items():
        m = suite_metrics(tr, settings)
        ev.summary.append({"policy": name, "rank": None, **m, **energy_saved(m, ref_m), "valid": bool(m["valid"]),
                           "episode_return": float(returns[name].sum())})
        for d, t, m_ref, ret in zip(drives, tr, ref_per_drive, returns[name], strict=True):
            m = episode_metrics(t, settings)
            ev.per_drive.append({"policy": name, "drive": d.scenario.name, "road": d.roads[0], **m,
                                 **energy_saved(m, m_ref),
                                 "valid": bool(m["valid"]), "episode_return": float(ret)})
    valid = sorted((r for r in ev.summary if r["valid"]), key=lambda r: -r["episode_return"])
    for k, r in enumerate(valid):
        r["rank"] = k + 1
    return ev


def plot_scatter(ev: Evaluation, path: str | Path) -> Path:
    """Energy against pedal feel: saved energy share over the feel deviation (the benchmark's feel axis: the
    car's own deceleration at the pedal and off both pedals), over predictability and over jerk RMS, one point
    per policy
    (marker area grows with the peak rear slip); invalid policies (outside the drive-trace budget) grey, hollow
    and labelled so, not part of the comparison."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(17, 5), constrained_layout=True)
    for ax, x_key in zip(axes, ("feel_deviation_mps2", "pedal_predictability", "jerk_rms"), strict=True):
        for k, r in enumerate(ev.summary):
            size = 40 + 2000 * float(r["peak_rear_slip"])
            label = r["policy"] if r["valid"] else f"{r['policy']} (invalid: off the trace)"
            style = dict(color=f"C{k % 10}", alpha=0.8, edgecolor="k") if r["valid"] else \
                dict(facecolor="none", edgecolor="0.6", alpha=0.6)
            ax.scatter(r[x_key], r["energy_saved_share"], s=size, label=label, **style)
            ax.annotate(label, (r[x_key], r["energy_saved_share"]), textcoords="offset points",
                        xytext=(6, 6 - 12 * (k % 2)), fontsize=8,  # alternate sides: close points stay legible
                        color="k" if r["valid"] else "0.6")
        ax.set_xlabel(f"{x_key} ({METRIC_UNITS.get(x_key, '')}, lower is better)")
        ax.set_ylabel(f"energy saved against {REFERENCE_POLICY}, % of the drive's braking demand")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(f"{ev.car}: energy against pedal feel over {len(ev.suite)} drive(s); marker size = peak rear slip")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
