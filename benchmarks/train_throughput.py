"""Env steps per second during `learn` for PPO and SAC through regen_env.sb3.SB3VecEnv, at the default control
period, with the shipped hyper-parameters (agents/hyperparams/*.yml) and the VecNormalize / VecMonitor stack
`regen train` uses.

    python benchmarks/train_throughput.py              # ~2 min on 2 quiet cores (plus compile on a fresh cache)
    python benchmarks/train_throughput.py --quick      # smoke test

Each case: one warm-up `learn` (compiles, fills SAC's learning_starts), then `--repeats` timed `learn` calls of
`--steps` timesteps each (reset_num_timesteps=False, so PPO keeps its schedule and SAC its replay buffer);
reported: the best and the median timesteps per second, and the CPU seconds other processes used meanwhile
(read from /proc/stat: these machines are shared). Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _busy_cpu_s() -> float:
    with open("/proc/stat") as f:
        parts = [float(x) for x in f.readline().split()[1:]]
    return (sum(parts) - parts[3] - parts[4]) / os.sysconf("SC_CLK_TCK")


def _case(algo: str, env_id: str, steps: int, repeats: int, n_envs: int | None, overrides: dict) -> dict:
    import torch

    from agents.train import algo_class, algo_kwargs, load_hyperparams, make_venv

    hp = load_hyperparams(algo, env_id, overrides)
    n = int(n_envs or hp["n_envs"])
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_venv(env_id, n, seed=0), gamma=float(hp.get("gamma", 0.99)))
    model = algo_class(algo)(hp["policy"], venv, seed=0, device="cpu",
                             **algo_kwargs(algo, hp, venv.action_space.shape[0]))
    torch.set_num_threads(1)  # after numba's pool started (it resets torch's count), as regen train does
    warm = max(int(hp.get("learning_starts", 0)) + steps // 4, int(hp.get("n_steps", 1)) * n)
    model.learn(warm)
    rates, others = [], []
    for _ in range(repeats):
        cpu0, t0 = _busy_cpu_s(), time.perf_counter()
        own0 = time.process_time()
        model.learn(steps, reset_num_timesteps=False)
        dt = time.perf_counter() - t0
        own = time.process_time() - own0
        rates.append(steps / dt)
        others.append(max(_busy_cpu_s() - cpu0 - own, 0.0) / dt)
    venv.close()
    return {"algo": algo, "env_id": env_id, "n_envs": n, "steps_per_repeat": steps,
            "best_steps_per_s": round(max(rates)), "median_steps_per_s": round(statistics.median(rates)),
            "others_cores_mean": round(statistics.mean(others), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env-id", default="RegenBraking-v0")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ppo-steps", type=int, default=32_768)
    ap.add_argument("--sac-steps", type=int, default=4_000)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.quick:
        a.repeats, a.ppo_steps, a.sac_steps = 1, 4096, 400
    cases = [_case("ppo", a.env_id, a.ppo_steps, a.repeats, None, {}),
             _case("sac", a.env_id, a.sac_steps, a.repeats, None, {"learning_starts": 1000} if a.quick else {})]
    import numba
    import stable_baselines3
    import torch

    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                         cwd=Path(__file__).parent).stdout.strip()
    print(f"{'case':34s} {'n_envs':>6s} {'best steps/s':>13s} {'median':>9s} {'others (cores)':>15s}")
    for c in cases:
        print(f"{c['algo'].upper() + ' learn, ' + c['env_id']:34s} {c['n_envs']:6d} {c['best_steps_per_s']:13d} "
              f"{c['median_steps_per_s']:9d} {c['others_cores_mean']:15.2f}")
    print(json.dumps({"ppo_learn_steps_per_s": cases[0]["best_steps_per_s"],
                      "sac_learn_steps_per_s": cases[1]["best_steps_per_s"], "cases": cases,
                      "statistic": "best repeat", "repeats": a.repeats, "commit": rev,
                      "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "python": platform.python_version(),
                      "sb3": stable_baselines3.__version__, "torch": torch.__version__,
                      "numba_threads": numba.get_num_threads(), "nproc": os.cpu_count()}))


if __name__ == "__main__":
    main()
