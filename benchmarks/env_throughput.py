"""Env steps per second of a regen-env gymnasium env (default RegenBraking-v0) next to CartPole-v1, and PPO
training throughput through regen_env.sb3.SB3VecEnv next to stable-baselines3's DummyVecEnv.

Measures, in one process:

* single env: gym.make(ENV_ID, control_period_s=PHYS_DT) (one physics step per env step) and
  gym.make("CartPole-v1"); actions cycled from a pre-sampled array, reset() on terminated or truncated;
* native vector env at N = --n (default 4096): gym.make_vec(ENV_ID, num_envs=N,
  vectorization_mode="vector_entry_point", control_period_s=PHYS_DT) and CartPole-v1's own vector env;
  batched pre-sampled actions (the envs autoreset themselves); a vector step counts N env steps;
* where ENV_ID's native vector env autoresets in the same step: the same vector env stepped through
  SB3VecEnv (what the adapter adds), with per_env_infos "done" (its default) and "all";
* PPO("MlpPolicy", device="cpu") learning on N = --ppo-n (default 16) envs at the env's default control
  period: SB3VecEnv(gym.make_vec(ENV_ID, num_envs=N)) vs DummyVecEnv([lambda: gym.make(ENV_ID)] * N), each
  after a warm-up learn of one rollout; timesteps/s of model.learn(--ppo-steps) and, from callbacks, of
  its rollout collection alone (the rest is the gradient updates, the same work for both); torch on
  --torch-threads threads (default 1). A vector env that is not SAME_STEP (CartPole-v1's) is replaced by
  gymnasium's SyncVectorEnv in SAME_STEP mode, as the table says.

Cases that are compared run their repeats in turns (A, B, C, A, B, C, ...), so that a busy spell on a
shared machine hits them alike; env-step repeats last --seconds each. The figure reported is the BEST
repeat (the median alongside). "others" is how many cores other processes kept busy during that repeat
(/proc/stat minus this process; 0 = quiet machine); before each repeat the script waits for a quiet half
second (up to --wait-quiet s in all per case). Env ids other than RegenBraking* (e.g. --env-id CartPole-v1)
are made without control_period_s.

Progress goes to stderr; the table and, as the LAST line, one JSON object go to stdout.

    .venv/bin/python benchmarks/env_throughput.py                                 # full run (~3 min)
    .venv/bin/python benchmarks/env_throughput.py --env-id CartPole-v1 --quick    # smoke test (seconds)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

try:  # the reporting helpers of the plant benchmark (machine, date, commit, CPU used by others)
    from plant_throughput import REPO, _cpu_s, machine_info, progress, wait_quiet
except ImportError:  # imported as benchmarks.env_throughput
    from benchmarks.plant_throughput import REPO, _cpu_s, machine_info, progress, wait_quiet

if str(REPO) not in sys.path:
    sys.path.append(str(REPO))

CARTPOLE = "CartPole-v1"
DEFAULT_PHYS_DT = 1e-3


@dataclass
class Result:
    key: str
    label: str
    n_envs: int
    threads: int = 1  # cores the case keeps busy (to tell when other processes take one from it)
    steps: list[int] = field(default_factory=list)  # env steps per repeat
    times_s: list[float] = field(default_factory=list)
    others_cores: list[float] = field(default_factory=list)
    wait_left_s: float = 0.0
    note: str = ""

    def rates(self) -> list[float]:
        return [s / t for s, t in zip(self.steps, self.times_s, strict=True)]

    @property
    def i_best(self) -> int:
        return int(np.argmax(self.rates()))

    @property
    def best(self) -> float | None:
        return self.rates()[self.i_best] if self.times_s else None

    @property
    def median(self) -> float | None:
        return float(np.median(self.rates())) if self.times_s else None

    @property
    def spare_cores(self) -> float:
        return max((os.cpu_count() or 1) - self.threads, 0)


def timed(res: Result, body: Callable[[], int]) -> tuple[int, float, float]:
    """Wait for a quiet moment (within the case's budget), then run body() (returns env steps done).
    Records and returns (steps, seconds, cores other processes kept busy)."""
    if res.wait_left_s > 0:
        res.wait_left_s -= wait_quiet(res.wait_left_s, res.spare_cores)
    b0, s0 = _cpu_s()
    t0 = time.perf_counter()
    steps = body()
    dt = time.perf_counter() - t0
    b1, s1 = _cpu_s()
    others = max((b1 - b0) - (s1 - s0), 0.0) / dt if b0 >= 0 else float("nan")
    res.steps.append(steps)
    res.times_s.append(dt)
    res.others_cores.append(others)
    return steps, dt, others


def measure(cases: list[tuple[Result, Callable[[], int]]], seconds: float, repeats: int) -> None:
    """`repeats` rounds; in each, every case calls its run() (some env steps, returns how many) until
    `seconds` have passed."""
    for r in range(repeats):
        for res, run in cases:
            def body(run: Callable[[], int] = run) -> int:
                steps, t0 = 0, time.perf_counter()
                while time.perf_counter() - t0 < seconds:
                    steps += run()
                return steps

            steps, dt, others = timed(res, body)
            progress(f"    repeat {r + 1}/{repeats} {res.label.strip()[:48]:<48}: {steps:>11,} env steps in "
                     f"{dt:.3f} s = {steps / dt:13,.0f} steps/s  (others {others:.2f} cores)")


def warm_up(run: Callable[[], int], seconds: float) -> None:
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        run()


# --------------------------------------------------------------------------------------------- env steps


def single_runner(env: Any, seed: int = 0, chunk: int = 500) -> Callable[[], int]:
    """chunk env.step calls with actions cycled from a pre-sampled array (Discrete: Python ints), reset() on
    terminated or truncated."""
    space = env.action_space
    space.seed(seed)
    actions = [space.sample() for _ in range(4096)]
    if isinstance(actions[0], np.integer | int):
        actions = [int(a) for a in actions]
    step, reset = env.step, env.reset
    k_state = [0]
    n_act = len(actions)

    def run() -> int:
        k = k_state[0]
        for _ in range(chunk):
            _, _, terminated, truncated, _ = step(actions[k])
            k += 1
            if k == n_act:
                k = 0
            if terminated or truncated:
                reset()
        k_state[0] = k
        return chunk

    reset(seed=seed)
    return run


def vector_runner(env: Any, seed: int = 0, sb3: bool = False, chunk: int = 10) -> Callable[[], int]:
    """chunk steps of a gymnasium VectorEnv (or, sb3=True, an SB3 VecEnv) with 8 pre-sampled action batches."""
    n = env.num_envs
    if sb3:  # SB3's batch: the single action space sampled per env
        env.action_space.seed(seed)
        actions = [np.stack([env.action_space.sample() for _ in range(n)]) for _ in range(8)]
        env.seed(seed)
        env.reset()
    else:
        env.action_space.seed(seed)
        actions = [env.action_space.sample() for _ in range(8)]
        env.reset(seed=seed)
    step = env.step

    def run() -> int:
        for k in range(chunk):
            step(actions[k & 7])
        return chunk * n

    return run


# --------------------------------------------------------------------------------------------- PPO


def same_step_vec(env_id: str, n: int, kwargs: dict[str, Any]) -> tuple[Any, str]:
    """A SAME_STEP gymnasium vector env of env_id: its native one if that autoresets in the same step, else
    gymnasium's SyncVectorEnv in SAME_STEP mode. Returns (vector env, how it was made)."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
    mode = vec.metadata.get("autoreset_mode")
    if mode == AutoresetMode.SAME_STEP:
        return vec, "vector_entry_point"
    vec.close()
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="sync",
                       vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kwargs)
    return vec, f"sync SAME_STEP (native vector env is {getattr(mode, 'name', mode)})"


def bench_ppo(cases: list[tuple[Result, Result, Callable[[], Any]]], n_steps: int, batch_size: int,
              n_epochs: int, total: int, repeats: int) -> None:
    """For each (learn result, rollout result, make_venv): a PPO model, warmed up by a learn of one rollout;
    then `repeats` rounds in which each model learns `total` more timesteps, timed as a whole and (from
    callbacks) its rollout collection alone."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class RolloutClock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rollout_s = 0.0
            self._t = 0.0

        def _on_rollout_start(self) -> None:
            self._t = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout_s += time.perf_counter() - self._t

        def _on_step(self) -> bool:
            return True

    models = []
    for res, _, make_venv in cases:
        torch.manual_seed(0)
        venv = make_venv()
        per_rollout = venv.num_envs * n_steps
        model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=min(batch_size, per_rollout),
                    n_epochs=n_epochs, device="cpu", seed=0, verbose=0)
        t0 = time.perf_counter()
        model.learn(total_timesteps=per_rollout)
        progress(f"    warm-up learn {res.label.strip()}: {per_rollout:,} timesteps in "
                 f"{time.perf_counter() - t0:.2f} s")
        models.append(model)
    for r in range(repeats):
        for (res, rollout, _), model in zip(cases, models, strict=True):
            clock = RolloutClock()

            def body(model: Any = model, clock: Any = clock) -> int:
                start = model.num_timesteps
                model.learn(total_timesteps=total, reset_num_timesteps=False, callback=clock)
                return model.num_timesteps - start

            steps, dt, others = timed(res, body)
            rollout.steps.append(steps)
            rollout.times_s.append(clock.rollout_s)
            rollout.others_cores.append(others)
            progress(f"    learn {r + 1}/{repeats} {res.label.strip()[:44]:<44}: {steps:,} timesteps in {dt:.2f} s "
                     f"= {steps / dt:,.0f}/s; rollouts alone {steps / clock.rollout_s:,.0f}/s  (others "
                     f"{others:.2f} cores)")
    for model in models:
        model.get_env().close()


# --------------------------------------------------------------------------------------------- main


def tree_state() -> dict[str, object]:
    """Whether the measured code (regen_env/, vehicle/, benchmarks/) differs from the commit."""
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--", "regen_env", "vehicle", "benchmarks"],
                             cwd=REPO, capture_output=True, text=True, check=True).stdout
        return {"tree_dirty": bool(out.strip())}
    except (OSError, subprocess.CalledProcessError):
        return {"tree_dirty": None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env-id", default="RegenBraking-v0", help="env to measure (default RegenBraking-v0)")
    ap.add_argument("--n", type=int, default=4096, help="envs in the native vector env cases (default 4096)")
    ap.add_argument("--ppo-n", type=int, default=16, help="envs in the PPO cases (default 16)")
    ap.add_argument("--seconds", type=float, default=None,
                    help="seconds per repeat of an env-step case (default 3; quick 0.3)")
    ap.add_argument("--repeats", type=int, default=None, help="repeats per case (default 3; quick 1)")
    ap.add_argument("--ppo-steps", type=int, default=None,
                    help="timesteps per timed PPO learn (default 16 rollouts of --ppo-n x --ppo-n-steps; quick 2)")
    ap.add_argument("--ppo-n-steps", type=int, default=None, help="PPO n_steps (default 128; quick 32)")
    ap.add_argument("--ppo-batch", type=int, default=256, help="PPO batch_size (default 256)")
    ap.add_argument("--ppo-epochs", type=int, default=4, help="PPO n_epochs (default 4)")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch threads for PPO (default 1: a small MLP gains nothing from more, and several "
                         "threads slow down many-fold when another process takes a core)")
    ap.add_argument("--wait-quiet", type=float, default=None, metavar="S",
                    help="before each repeat wait up to S s in all per case for other processes to leave the "
                         "CPUs idle (default 20; quick 0 = don't wait)")
    ap.add_argument("--quick", action="store_true", help="short run, for smoke tests")
    args = ap.parse_args(argv)
    q = args.quick
    seconds = args.seconds if args.seconds is not None else (0.3 if q else 3.0)
    repeats = args.repeats or (1 if q else 3)
    n_steps = args.ppo_n_steps or (32 if q else 128)
    ppo_total = args.ppo_steps or args.ppo_n * n_steps * (2 if q else 16)
    wait_s = args.wait_quiet if args.wait_quiet is not None else (0.0 if q else 20.0)
    if min(args.n, args.ppo_n, repeats, n_steps, ppo_total, args.torch_threads) < 1 or seconds <= 0:
        ap.error("--n, --ppo-n, --repeats, --ppo-n-steps, --ppo-steps, --torch-threads and --seconds must be "
                 "positive")
    env_id, n, ppo_n = args.env_id, args.n, args.ppo_n

    regen = env_id.startswith("RegenBraking")
    regen_error = None
    if regen:
        try:
            import regen_env  # noqa: F401  (registers the RegenBraking envs)
        except Exception as e:  # noqa: BLE001  a package mid-edit: report it, gym.make will say what is missing
            regen_error = f"{type(e).__name__}: {e}"
            progress(f"warning: import regen_env failed ({regen_error})")
    import gymnasium as gym
    import numba
    import stable_baselines3
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from regen_env.sb3 import SB3VecEnv

    probe = gym.make(env_id)
    phys_dt = float(getattr(probe.unwrapped, "physics_dt_s", DEFAULT_PHYS_DT))
    default_period = getattr(probe.unwrapped, "control_period_s", None)
    probe.close()
    fast_kwargs: dict[str, Any] = {"control_period_s": phys_dt} if regen else {}
    kw_s = f", control_period_s={phys_dt:g}" if fast_kwargs else ""
    env_threads = numba.get_num_threads() if regen else 1  # the plant's kernels run on all numba threads

    def result(key: str, label: str, n_envs: int, threads: int) -> Result:
        return Result(key, label, n_envs, threads=threads, wait_left_s=wait_s)

    single_env = result("env_single_steps_per_s", f"{env_id} gym.make{kw_s}, N=1", 1, env_threads)
    single_cp = result("cartpole_single_steps_per_s", f"{CARTPOLE} gym.make, N=1", 1, 1)
    vec_env = result(f"env_vec{n}_steps_per_s", f"{env_id} make_vec vector_entry_point{kw_s}, N={n}", n, env_threads)
    adapter_done = result(f"adapter_vec{n}_steps_per_s", "  same through SB3VecEnv (per_env_infos 'done')", n,
                          env_threads)
    adapter_all = result(f"adapter_all_vec{n}_steps_per_s", "  same through SB3VecEnv (per_env_infos 'all')", n,
                         env_threads)
    vec_cp = result(f"cartpole_vec{n}_steps_per_s", f"{CARTPOLE} make_vec vector_entry_point, N={n}", n, 1)
    ppo_threads = max(env_threads, args.torch_threads)
    ppo_a = result("ppo_adapter_steps_per_s", f"PPO learn, SB3VecEnv(make_vec), N={ppo_n}", ppo_n, ppo_threads)
    ppo_a_roll = result("ppo_adapter_rollout_steps_per_s", "  rollout collection alone", ppo_n, ppo_threads)
    ppo_d = result("ppo_dummyvec_steps_per_s", f"PPO learn, DummyVecEnv([gym.make] x {ppo_n})", ppo_n, ppo_threads)
    ppo_d_roll = result("ppo_dummyvec_rollout_steps_per_s", "  rollout collection alone", ppo_n, ppo_threads)

    t_start = time.perf_counter()
    progress(f"[1/3] single env: {single_env.label} | {single_cp.label}; {repeats} x {seconds:g} s each")
    env1, cp1 = gym.make(env_id, **fast_kwargs), gym.make(CARTPOLE)
    cases = [(single_env, single_runner(env1)), (single_cp, single_runner(cp1))]
    for _, run in cases:
        warm_up(run, min(0.5, seconds))
    measure(cases, seconds, repeats)
    env1.close()
    cp1.close()

    progress(f"[2/3] vector envs, N={n}")
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **fast_kwargs)
    mode = venv.metadata.get("autoreset_mode")
    mode_s = getattr(mode, "name", str(mode))
    venv.reset(seed=0)
    info_keys = sorted(k for k in venv.step(venv.action_space.sample())[4] if not k.startswith("_"))
    cp_venv = gym.make_vec(CARTPOLE, num_envs=n, vectorization_mode="vector_entry_point")
    cases = [(vec_env, vector_runner(venv))]
    if mode == gym.vector.AutoresetMode.SAME_STEP:
        cases += [(adapter_done, vector_runner(SB3VecEnv(venv), sb3=True)),
                  (adapter_all, vector_runner(SB3VecEnv(venv, per_env_infos="all"), sb3=True))]
    else:
        for res in (adapter_done, adapter_all):
            res.note = f"n/a: native vector env autoresets {mode_s}"
    cases.append((vec_cp, vector_runner(cp_venv)))
    for _, run in cases:
        warm_up(run, min(0.5, seconds))
    measure(cases, seconds, repeats)
    venv.close()
    cp_venv.close()

    torch.set_num_threads(args.torch_threads)
    torch_threads = torch.get_num_threads()  # read now: machine_info() starts numba's threads, which resets it
    made: dict[str, str] = {}

    def adapter_venv() -> Any:
        vec, made["how"] = same_step_vec(env_id, ppo_n, {})
        return SB3VecEnv(vec)

    progress(f"[3/3] PPO, N={ppo_n}: n_steps {n_steps}, batch {args.ppo_batch}, epochs {args.ppo_epochs}, "
             f"{ppo_total:,} timesteps per learn, torch threads {torch_threads}")
    bench_ppo([(ppo_a, ppo_a_roll, adapter_venv),
               (ppo_d, ppo_d_roll, lambda: DummyVecEnv([lambda: gym.make(env_id)] * ppo_n))],
              n_steps, args.ppo_batch, args.ppo_epochs, ppo_total, repeats)
    ppo_a.note = made["how"]
    elapsed = time.perf_counter() - t_start

    info = machine_info()
    info.update(tree_state())
    results = [single_env, single_cp, vec_env, adapter_done, adapter_all, vec_cp, ppo_a, ppo_a_roll, ppo_d,
               ppo_d_roll]

    # ---- table
    print()
    print(f"Env throughput: {env_id} next to {CARTPOLE}; env steps per second (N envs advanced one step count N), "
          f"best of {repeats} repeats ({seconds:g} s each; PPO: one learn of {ppo_total:,} timesteps each, "
          f"after a warm-up), median alongside")
    print(f"cpu: {info['cpu']}  nproc {info['nproc']}  numba threads {info['numba_threads']}  torch threads (PPO) "
          f"{torch_threads}  python {info['python']}  gymnasium {info['gymnasium']}  "
          f"stable-baselines3 {stable_baselines3.__version__}  torch {torch.__version__}")
    print(f"code: commit {info['git_rev']} (regen_env/vehicle/benchmarks modified: {info['tree_dirty']});  "
          f"{info['date_utc']}")
    if fast_kwargs:
        print(f"{env_id}: physics step {phys_dt:g} s; env-step cases at control_period_s={phys_dt:g}, PPO at the "
              f"default control period ({default_period} s)")
    print(f"{env_id} native vector env: autoreset {mode_s}, info keys every step: {info_keys or 'none'}")
    width = max(len(r.label) for r in results)
    head = f"{'case':<{width}} {'steps/s':>13} {'median':>13} {'others':>7}  note"
    print(head)
    print("-" * len(head))
    for r in results:
        if r.best is None:
            print(f"{r.label:<{width}} {'-':>13} {'-':>13} {'':>7}  {r.note}")
        else:
            print(f"{r.label:<{width}} {r.best:>13,.0f} {r.median:>13,.0f} {r.others_cores[r.i_best]:>7.2f}  "
                  f"{r.note}")
    line = (f"PPO SB3VecEnv / DummyVecEnv: learn {ppo_a.best / ppo_d.best:.2f}x, rollouts "
            f"{ppo_a_roll.best / ppo_d_roll.best:.2f}x")
    if adapter_done.best is not None:
        line += (f";  SB3VecEnv / native at N={n}: 'done' {adapter_done.best / vec_env.best:.2f}x, "
                 f"'all' {adapter_all.best / vec_env.best:.2f}x")
    print(f"{line};  {env_id} / {CARTPOLE}: N=1 {single_env.best / single_cp.best:.3f}x, "
          f"N={n} {vec_env.best / vec_cp.best:.3f}x   (total {elapsed:.0f} s)")

    # ---- JSON (last line)
    def rnd(x: float | None) -> int | None:
        return None if x is None else round(x)

    out: dict[str, object] = {
        "env_single_steps_per_s": rnd(single_env.best),
        "env_vec4096_steps_per_s": rnd(vec_env.best) if n == 4096 else None,
        "cartpole_single_steps_per_s": rnd(single_cp.best),
        "cartpole_vec4096_steps_per_s": rnd(vec_cp.best) if n == 4096 else None,
        "ppo_adapter_steps_per_s": rnd(ppo_a.best),
        "ppo_dummyvec_steps_per_s": rnd(ppo_d.best),
    }
    for r in results:
        out.setdefault(r.key, rnd(r.best))
        out[r.key.replace("_steps_per_s", "_median_steps_per_s")] = rnd(r.median)
        out[r.key.replace("_steps_per_s", "_others_cores")] = \
            None if r.best is None else round(r.others_cores[r.i_best], 3)
    out.update({
        "machine": f"{info['cpu']}, {info['nproc']} CPUs", "date": info["date_utc"], "commit": info["git_rev"],
        "tree_dirty": info["tree_dirty"], "python": info["python"], "numba_threads": info["numba_threads"],
        "torch_threads": torch_threads, "gymnasium": info["gymnasium"],
        "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__, "numpy": info["numpy"],
        "env_id": env_id, "n": n, "ppo_n": ppo_n, "physics_dt_s": phys_dt if regen else None,
        "env_kwargs_env_step_cases": fast_kwargs, "default_control_period_s": default_period,
        "native_autoreset_mode": mode_s, "native_info_keys": info_keys,
        "ppo_adapter_vectorization": made["how"], "ppo_n_steps": n_steps, "ppo_batch_size": args.ppo_batch,
        "ppo_n_epochs": args.ppo_epochs, "ppo_timesteps_per_learn": ppo_a.steps[ppo_a.i_best],
        "seconds": seconds, "repeats": repeats, "wait_quiet_s": wait_s, "statistic": "best repeat", "quick": q,
        "regen_env_import_error": regen_error, "elapsed_s": round(elapsed, 1),
        "loadavg_1m": round(os.getloadavg()[0], 2),
    })
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
