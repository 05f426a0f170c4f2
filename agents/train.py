"""`regen train`: stable-baselines3 (+ sb3-contrib) training on the native vector envs, rl-zoo3 conventions.

Hyper-parameters live in agents/hyperparams/<algo>.yml, one entry per env id, in rl-zoo3's format
(`n_timesteps`, `policy`, `n_envs`, `normalize`, schedules as "lin_<x>", `policy_kwargs` as a "dict(...)"
string, `env_kwargs`); `-params key:value` overrides them as rl-zoo3's `--hyperparams` does. A run directory
holds, as rl-zoo3's log folders do: the model (model.zip), its VecNormalize statistics (vecnormalize.pkl),
meta.json (what was trained, on what, with which command), checkpoints/, tb/ (TensorBoard), evaluations.npz and
curve.png (the evaluation callback on held-out drives). Why SB3 directly and not rl-zoo3: docs/training.md.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import shlex
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.runfiles import ALGOS, algo_class, find_model_files, rear_cap_spec, residual_spec

HYPERPARAMS_DIR = Path(__file__).parent / "hyperparams"
ENV_IDS = {"saab-93-ehb": "RegenBraking-v0", "bev-compact": "RegenBrakingBEV-v0"}
CARS = {v: k for k, v in ENV_IDS.items()}
# keys of a hyper-parameter entry that are not arguments of the algorithm's constructor (rl-zoo3's own)
_ZOO_KEYS = ("n_timesteps", "policy", "n_envs", "normalize", "env_kwargs", "noise_type", "noise_std",
             "initial_action", "residual_of", "residual_scale", "residual_mode", "rear_cap",
             "rear_cap_floor_gain")
# constructor arguments of the algorithm that `train` sets itself (policy and env positionally), never a hyper-parameter
_TRAIN_SETS = {"env": "the env is built from --env/--car and --env-kwargs", "seed": "--seed",
               "device": "training runs on the cpu", "verbose": "set by train's verbose argument",
               "tensorboard_log": "--no-tensorboard and --out", "_init_setup_model": "internal to SB3",
               "action_noise": "give noise_type (normal, ornstein-uhlenbeck) and noise_std instead"}
# arguments of the env's constructor that `make_venv` sets itself
_ENV_SETS = {"num_envs": "--n-envs", "seed": "--seed"}
HELD_OUT_WINDOW_S = 120.0


def add_train_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of `regen train` (rl-zoo3's names) on parser `p`; returns p. The zoo parses a model's
    train_command with them again."""
    p.add_argument("--car", default="saab-93-ehb", help="saab-93-ehb (RegenBraking-v0) or bev-compact")
    p.add_argument("--env", default=None, help="env id instead of --car (an entry of the hyper-parameter YAML)")
    p.add_argument("--algo", default="ppo", choices=ALGOS)
    p.add_argument("-n", "--n-timesteps", type=int, default=None, help="timesteps (default: the YAML's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=None, help="envs of the batched vector env (default: the YAML's)")
    p.add_argument("-params", "--hyperparams", dest="params", nargs="+", default=None, metavar="KEY:VALUE",
                   help="override hyper-parameters, e.g. -params learning_rate:1e-4 n_steps:256")
    p.add_argument("--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE",
                   help="env arguments, e.g. --env-kwargs control_period_s:0.1 "
                        "reward_weights:\"{decel_error_per_mps2_sq_s: 4}\"")
    p.add_argument("--eval-freq", type=int, default=20_000, help="timesteps between held-out evaluations (0: none)")
    p.add_argument("--n-eval-episodes", type=int, default=None, help="default: one per held-out window")
    p.add_argument("--save-freq", type=int, default=100_000, help="timesteps between checkpoints (0: none)")
    p.add_argument("-i", "--trained-agent", default=None, metavar="PATH",
                   help="resume from a run directory or checkpoint .zip (trains --n-timesteps more)")
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--overwrite", action="store_true", help="replace a trained run already in --out")
    p.add_argument("--out", default=None, help="run directory (default out/train/<algo>_<env>_<seed>)")
    p.add_argument("--json", action="store_true", help="print the run's meta as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


# ------------------------------------------------------------------------------------------ hyper-parameters
def parse_overrides(items: Sequence[str] | None, flag: str = "-params") -> dict[str, Any]:
    """rl-zoo3's `-params key:value ...`: values read as YAML (numbers, booleans, lists); strings stay strings
    ("lin_3e-4", "dict(net_arch=[64, 64])" are interpreted where the hyper-parameter is used). `flag` names the
    option in the error for a malformed item (-params, --env-kwargs)."""
    import yaml

    example = "control_period_s:0.1" if flag == "--env-kwargs" else "learning_rate:1e-4"
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition(":")
        if not sep or not key.strip():
            raise ValueError(f"{flag} {item!r}: expected key:value, e.g. {example}")
        try:
            value = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError:
            value = raw
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        out[key.strip()] = value
    return out


def load_hyperparams(algo: str, env_id: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The YAML entry of env_id in agents/hyperparams/<algo>.yml, with overrides applied."""
    import yaml

    algo_class(algo)
    path = HYPERPARAMS_DIR / f"{algo}.yml"
    table = yaml.safe_load(path.read_text())
    if env_id not in table:
        raise ValueError(f"env {env_id!r} has no entry in {path.name}; it has {sorted(table)}")
    hp = dict(table[env_id])
    hp.update(overrides or {})
    return hp


def _signature_names(fn) -> tuple[dict[str, Any], bool]:
    """{name: default} of the keyword-passable parameters of a callable (a class: its __init__, without self),
    and whether it takes **kwargs."""
    import inspect

    params = inspect.signature(fn).parameters.values()
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    names = {p.name: p.default for p in params if p.kind in kinds and p.name != "self"}
    return names, any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def _unknown(what: str, key: str, value: Any, accepted: Sequence[str], owner: str) -> ValueError:
    import difflib

    close = difflib.get_close_matches(key, accepted, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return ValueError(f"{what} {key} = {value!r}: not an argument of {owner}{hint}; expected one of "
                      f"{', '.join(sorted(accepted))}")


def hyperparam_names(algo: str) -> list[str]:
    """The keys a hyper-parameter entry of `algo` may have: the constructor arguments of its SB3 / sb3-contrib
    class that `train` does not set itself, and rl-zoo3's own keys that train handles (_ZOO_KEYS)."""
    names, _ = _signature_names(algo_class(algo))
    return sorted({*(n for n in names if n not in _TRAIN_SETS and n not in ("policy", "env")), *_ZOO_KEYS})


def check_hyperparams(algo: str, hp: dict[str, Any]) -> None:
    """Refuse, before anything is built, a hyper-parameter key (YAML entry or -params) that the algorithm's
    constructor does not take and rl-zoo3's conventions do not name, or one that `train` sets itself."""
    cls = algo_class(algo)
    _, open_ended = _signature_names(cls)
    accepted = hyperparam_names(algo)
    for key, value in hp.items():
        if key in _TRAIN_SETS:
            raise ValueError(f"hyper-parameter {key} = {value!r}: set by regen train itself ({_TRAIN_SETS[key]}); "
                             f"expected it out of -params and the YAML entry")
        if key not in accepted and not open_ended:
            raise _unknown("hyper-parameter", key, value, accepted, f"{cls.__name__} ({algo}) nor an rl-zoo3 key")


def env_kwargs_of(hp: dict[str, Any]) -> dict[str, Any]:
    """The YAML entry's (or -params') env_kwargs as a dict ("dict(...)" strings as rl-zoo3 writes them)."""
    raw = _literal("env_kwargs", hp.get("env_kwargs"))
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"hyper-parameter env_kwargs = {hp.get('env_kwargs')!r}: expected a mapping of env "
                         "arguments, e.g. {control_period_s: 0.1}")
    return dict(raw)


def env_kwarg_names(env_id: str) -> tuple[dict[str, Any] | None, str]:
    """({name: default} of the arguments the env id's vector env takes from --env-kwargs, or None where its
    entry point takes any **kwargs it does not forward to a known class), the constructor's name). The ids of
    regen_env forward to regen_env.envs.RegenBrakingVectorEnv."""
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    import regen_env  # noqa: F401  (registers the ids)

    try:
        spec = gym.spec(env_id)
    except gym.error.Error as e:
        raise ValueError(f"env {env_id!r}: not a registered gymnasium id ({e})") from None
    ep = spec.vector_entry_point
    if ep is None:
        raise ValueError(f"env {env_id!r}: has no vector entry point; regen train needs a native vector env")
    creator = load_env_creator(ep) if isinstance(ep, str) else ep
    names, open_ended = _signature_names(creator)
    owner = getattr(creator, "__qualname__", str(creator))
    if open_ended:
        if not str(getattr(creator, "__module__", "")).startswith("regen_env"):
            return None, owner
        from regen_env.envs import RegenBrakingVectorEnv

        cls_names, _ = _signature_names(RegenBrakingVectorEnv)
        names = {**cls_names, **names}
        owner = RegenBrakingVectorEnv.__name__
    return {k: v for k, v in names.items() if k not in _ENV_SETS}, owner


def check_env_kwargs(env_id: str, ekw: dict[str, Any]) -> None:
    """Refuse, before any env is built, an env argument (--env-kwargs or the YAML's env_kwargs) that the env's
    constructor does not take, one that `train` sets itself, or a non-number where the constructor's default
    is a number."""
    names, owner = env_kwarg_names(env_id)
    for key, value in ekw.items():
        if key in _ENV_SETS:
            raise ValueError(f"env kwarg {key} = {value!r}: set by regen train itself ({_ENV_SETS[key]}); "
                             "expected it out of --env-kwargs and the YAML's env_kwargs")
        if names is None:
            continue
        if key not in names:
            raise _unknown("env kwarg", key, value, list(names), f"{owner} ({env_id})")
        default = names[key]
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if ok and isinstance(default, int) and not float(value).is_integer():
                ok = False
            if not ok:
                kind = "an integer" if isinstance(default, int) else "a finite number"
                raise ValueError(f"env kwarg {key} = {value!r}: expected {kind} (default {default!r})")


# train's integer arguments: (the `regen train` flag, what the value counts, its least value)
_COUNTS = {"n_timesteps": ("-n/--n-timesteps", "a number of timesteps", 1),
           "n_envs": ("--n-envs", "a number of envs", 1),
           "seed": ("--seed", "a seed", 0),
           "torch_threads": ("--torch-threads", "a number of threads", 1),
           "eval_freq": ("--eval-freq", "a number of timesteps (0: no evaluation)", 0),
           "checkpoint_freq": ("--save-freq", "a number of timesteps (0: no checkpoints)", 0),
           "n_eval_episodes": ("--n-eval-episodes", "a number of episodes", 1)}


def _count(name: str, value: Any) -> int:
    """An integer argument of train (or its YAML default) checked against _COUNTS; ValueError naming the
    argument, its `regen train` flag and the value."""
    flag, what, lo = _COUNTS[name]
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    hi = 2**32 if name == "seed" else math.inf  # numpy's and torch's seeds are 32-bit
    if isinstance(value, bool) or not (math.isfinite(x) and lo <= x < hi and x == int(x)):
        bound = f"an integer in [{lo}, 2**32 - 1]" if name == "seed" else f"an integer >= {lo}"
        raise ValueError(f"{name} = {value!r} ({flag}): expected {what}, {bound}")
    return int(x)


def _schedule(value: Any) -> Any:
    """rl-zoo3's "lin_<x>": a linear schedule from x to 0 over the run; numbers as they are."""
    if isinstance(value, str) and value.startswith("lin_"):
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(float(value[4:]), 0.0, 1.0)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"schedule {value!r}: expected a number or 'lin_<number>'") from None
    return value


def _literal(key: str, value: Any) -> Any:
    """A "dict(...)" / "(1, 'step')" string of rl-zoo3's YAML, evaluated with only dict, nn and tuples in scope."""
    if not isinstance(value, str):
        return value
    import torch.nn as nn

    try:
        return eval(value, {"__builtins__": {}}, {"dict": dict, "nn": nn, "list": list, "tuple": tuple})  # noqa: S307
    except Exception as e:  # noqa: BLE001 - any error here is a bad hyper-parameter string
        raise ValueError(f"hyper-parameter {key} = {value!r}: not a valid expression ({e})") from None


def algo_kwargs(algo: str, hp: dict[str, Any], n_actions: int) -> dict[str, Any]:
    """Constructor arguments of the algorithm from a hyper-parameter entry (rl-zoo3's conversions); ValueError
    for a key the algorithm does not take (check_hyperparams)."""
    check_hyperparams(algo, hp)
    kw = {k: v for k, v in hp.items() if k not in _ZOO_KEYS}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in kw:
            kw[key] = _schedule(kw[key])
    for key in ("policy_kwargs", "train_freq"):
        if key in kw:
            kw[key] = _literal(key, kw[key])
    if isinstance(kw.get("train_freq"), list):
        kw["train_freq"] = tuple(kw["train_freq"])
    if hp.get("noise_type") is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        std = float(hp.get("noise_std", 0.1)) * np.ones(n_actions)
        noise = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if hp["noise_type"] not in noise:
            raise ValueError(f"noise_type = {hp['noise_type']!r}: expected one of {sorted(noise)}")
        kw["action_noise"] = noise[hp["noise_type"]](np.zeros(n_actions), std)
    return kw


def _normalize_kwargs(hp: dict[str, Any]) -> dict[str, Any] | None:
    norm = _literal("normalize", hp.get("normalize", False))
    if norm is True:
        return {}
    if not norm:
        return None
    if not isinstance(norm, dict):
        raise ValueError(f"normalize = {hp['normalize']!r}: expected true, false or a dict of VecNormalize arguments")
    return dict(norm)


def set_initial_action(model, fraction: float) -> None:
    """Start a fresh model's deterministic action at `fraction` of peak regen torque (the env's [0, 1]) in
    every state, instead of the symmetric box's 0, which is half of peak: the output layer's bias is set
    (through atanh for tanh-squashed actors), its weights are left as initialised (SB3's orthogonal init
    makes the PPO action layer's weights ~0.01, so the mean starts at the bias everywhere)."""
    import torch

    from regen_env.sb3 import to_symmetric

    f = float(fraction)
    if not (math.isfinite(f) and 0.0 <= f <= 1.0):
        raise ValueError(f"initial_action = {fraction!r}: expected a fraction of peak regen torque in [0, 1]")
    a = float(to_symmetric(f, 0.0, 1.0))  # the box SB3VecEnv(symmetric_actions=True) gives the model
    policy = model.policy
    with torch.no_grad():
        if hasattr(policy, "action_net"):  # PPO / A2C: an unsquashed Gaussian mean; the env clips
            policy.action_net.bias.fill_(a)
            return
        actors = [getattr(policy, n) for n in ("actor", "actor_target") if getattr(policy, n, None) is not None]
        z = math.atanh(min(max(a, -0.95), 0.95))  # tanh-squashed actors (SAC, TQC, TD3)
        for actor in actors:
            mu = actor.mu
            layer = mu if isinstance(mu, torch.nn.Linear) else [m for m in mu if isinstance(m, torch.nn.Linear)][-1]
            layer.bias.fill_(z)
            layer.weight.mul_(0.01)


# ------------------------------------------------------------------------------------------ envs
def held_out_windows(window_s: float = HELD_OUT_WINDOW_S):
    """The held-out cycles (regen_env.scenarios.HELD_OUT_CYCLES) cut into consecutive windows: the evaluation
    callback's drives during training (whole cycles are the final evaluation's)."""
    from regen_env.scenarios import Drive, evaluation_suite, window

    drives = []
    for d in evaluation_suite("held-out"):
        sc = d.scenario
        for start in np.arange(0.0, max(sc.duration_s - window_s, 0.0) + 1e-9, window_s):
            drives.append(Drive(window(sc, float(start), window_s), d.roads))
    return drives


def make_venv(env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any] | None = None,
              residual: tuple[str, float, str] | None = None, rear_cap: tuple[float, float] | None = None):
    """SB3 VecEnv on the native vector env (one batched core for all n_envs), symmetric actions, VecMonitor;
    with `residual` (base strategy, scale, mode) the model's actions are residuals on that strategy's, the sum
    under `rear_cap` ((max_utilisation, floor_gain) of agents.baselines.RearAdhesionLimit) where given."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecMonitor

    import regen_env  # noqa: F401  (registers the ids)
    from regen_env.sb3 import SB3VecEnv

    vec = gym.make_vec(env_id, num_envs=int(n_envs), vectorization_mode="vector_entry_point", seed=int(seed),
                       **(env_kwargs or {}))
    inner = SB3VecEnv(vec, symmetric_actions=True)
    venv = VecMonitor(residual_actions(inner, *residual, rear_cap=rear_cap) if residual else inner)
    venv.seed(int(seed))
    return venv


@functools.cache
def _residual_wrapper_class():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ResidualActions(VecEnvWrapper):
        """The model's action in [-1, 1] is a residual on a base strategy's (agents.runfiles.residual_action),
        which sees the raw observation and is reset with each episode; the inner SB3VecEnv gets the sum in
        its symmetric box. A fresh model starting at residual 0 drives as its base does. With `rear_cap` the
        sum passes RearAdhesionLimit, as it does when the model is deployed (agents.trained)."""

        def __init__(self, venv, base: str, scale: float, mode: str = "add",
                     rear_cap: tuple[float, float] | None = None) -> None:
            from agents.baselines import RearAdhesionLimit, make_baseline

            super().__init__(venv)
            spec = venv.vector_env.unwrapped.core.spec
            self.base = make_baseline(base)
            self.base.bind(spec, venv.num_envs)
            self.cap = RearAdhesionLimit(*rear_cap).bind(spec, venv.num_envs) if rear_cap else None
            self.scale, self.mode = float(scale), str(mode)
            self._obs: np.ndarray | None = None

        def reset(self):
            self._obs = self.venv.reset()
            self.base.reset()
            return self._obs

        def step_async(self, actions: np.ndarray) -> None:
            from agents.runfiles import compose_residual
            from regen_env.sb3 import to_symmetric

            a = compose_residual(self._obs, self.base.act(self._obs), np.asarray(actions).reshape(self.num_envs, -1),
                                 (self.base.name, self.scale, self.mode), self.cap)
            self.venv.step_async(to_symmetric(a, 0.0, 1.0))

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            if np.any(dones):  # SB3 autoresets: obs of a done env is its next episode's first
                self.base.reset(mask=np.asarray(dones, dtype=bool))
            self._obs = obs
            return obs, rewards, dones, infos

    return ResidualActions


def residual_actions(venv, base: str, scale: float, mode: str = "add", rear_cap: tuple[float, float] | None = None):
    """`venv` (an SB3VecEnv) with its actions as residuals on the strategy `base` (ResidualActions; the class
    subclasses SB3's VecEnvWrapper, so it is built on first use: stable-baselines3 is the rl extra)."""
    return _residual_wrapper_class()(venv, base, scale, mode, rear_cap)


@dataclass
class TrainResult:
    """Where a run wrote its files, and what it did."""

    out_dir: Path
    model_path: Path
    vecnormalize_path: Path | None
    meta: dict[str, Any]


def _json_safe(hp: dict[str, Any]) -> dict[str, Any]:
    return {k: (v if isinstance(v, (int, float, str, bool, type(None), list)) else repr(v)) for k, v in hp.items()}


RUN_FILES = ("model.zip", "vecnormalize.pkl", "meta.json", "evaluations.npz", "curve.png", "checkpoints",
             "tb")  # what a run writes into its directory


def train(env_id: str = "RegenBraking-v0", algo: str = "ppo", n_timesteps: int | None = None, seed: int = 0,
          n_envs: int | None = None, hyperparams: dict[str, Any] | None = None, out: str | Path = "out/train",
          env_kwargs: dict[str, Any] | None = None, eval_freq: int = 20_000, n_eval_episodes: int | None = None,
          checkpoint_freq: int = 100_000, resume: str | Path | None = None, progress: bool = True,
          tensorboard: bool = True, verbose: int = 0, command: str | None = None,
          torch_threads: int = 1, overwrite: bool = False) -> TrainResult:
    """Train `algo` on `env_id` and save model, normalisation, meta, checkpoints, logs and curve under `out`.

    Arguments:
        env_id: RegenBraking-v0 (thesis car) or RegenBrakingBEV-v0 (or any id with an entry in the YAML).
        algo: ppo, sac, td3 or tqc (sb3-contrib).
        n_timesteps, n_envs: override the YAML's (env steps, summed over the envs).
        hyperparams: overrides of the YAML entry (`-params`).
        env_kwargs: arguments of the env (control_period_s, reward_weights, ...), over the YAML's env_kwargs.
        eval_freq: timesteps between evaluations on held-out windows (0: none).
        n_eval_episodes: episodes per evaluation (default: one per held-out window).
        checkpoint_freq: timesteps between checkpoints (model and VecNormalize; 0: none).
        resume: a run directory or a checkpoint .zip to continue from (n_timesteps more, same normalisation).
        command: the command line recorded in meta.json as `train_command`.
        torch_threads: torch's intra-op threads (1: the simulation keeps the other core).
        overwrite: replace a model already in `out` (without it, and without `resume`, that is an error).
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    # every argument checked before anything is built or written
    cls = algo_class(algo)
    hp = load_hyperparams(algo, env_id, hyperparams)
    check_hyperparams(algo, hp)
    if n_timesteps is None and "n_timesteps" not in hp:
        raise ValueError(f"n_timesteps: not given and the {algo}.yml entry of {env_id} has none; expected "
                         "-n/--n-timesteps")
    total = _count("n_timesteps", n_timesteps if n_timesteps is not None else hp["n_timesteps"])
    n_envs = _count("n_envs", n_envs if n_envs is not None else hp.get("n_envs", 1))
    seed = _count("seed", seed)
    torch_threads = _count("torch_threads", torch_threads)
    eval_freq = _count("eval_freq", eval_freq)
    checkpoint_freq = _count("checkpoint_freq", checkpoint_freq)
    if n_eval_episodes is not None:
        n_eval_episodes = _count("n_eval_episodes", n_eval_episodes)
    if env_kwargs is not None and not isinstance(env_kwargs, dict):
        raise ValueError(f"env_kwargs = {env_kwargs!r}: expected a mapping of env arguments")
    ekw = {**env_kwargs_of(hp), **dict(env_kwargs or {})}
    check_env_kwargs(env_id, ekw)
    residual = residual_spec(hp)
    rear_cap = rear_cap_spec(hp)
    norm = _normalize_kwargs(hp)
    if resume is not None:
        find_model_files(resume)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out = {str(out)!r} is a file: expected a directory to write the run into")
    continues = resume is not None and out.resolve() in (Path(resume).resolve(), *Path(resume).resolve().parents)
    if (out / "model.zip").exists() and not continues and not overwrite:
        raise ValueError(f"out = {str(out)!r} already holds a trained model (model.zip): expected a new "
                         "directory, --overwrite to replace it, or -i/--trained-agent from it to continue it")
    if overwrite and not continues:  # nothing of the replaced run may pass for the new one's (a normaliser, a curve)
        for name in RUN_FILES:
            f = out / name
            shutil.rmtree(f) if f.is_dir() else f.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(torch_threads)

    venv = make_venv(env_id, n_envs, seed, ekw, residual, rear_cap)
    start_steps = 0
    if resume is not None:
        model_zip, vn_path = find_model_files(resume)
        if vn_path is not None:
            venv = VecNormalize.load(str(vn_path), venv)
            venv.training, venv.norm_reward = True, bool((norm or {}).get("norm_reward", True))
        model = cls.load(str(model_zip), env=venv, device="cpu", seed=seed,
                         tensorboard_log=str(out / "tb") if tensorboard else None)
        start_steps = int(model.num_timesteps)
    else:
        if norm is not None:
            venv = VecNormalize(venv, gamma=float(hp.get("gamma", 0.99)), **norm)
        model = cls(hp.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", verbose=verbose,
                    tensorboard_log=str(out / "tb") if tensorboard else None,
                    **algo_kwargs(algo, hp, venv.action_space.shape[0]))
        if residual:  # a residual run starts at its base (the box's middle: residual 0); initial_action is not used
            set_initial_action(model, 0.5)
        elif hp.get("initial_action") is not None:
            set_initial_action(model, hp["initial_action"])
    if not tensorboard:  # SB3's default logger would leave an empty SB3-<date> folder in the temp dir per run
        from stable_baselines3.common.logger import configure

        model.set_logger(configure(str(out), ["stdout"] if verbose else []))

    callbacks = []
    if checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(max(checkpoint_freq // n_envs, 1), str(out / "checkpoints"),
                                            name_prefix="model", save_vecnormalize=norm is not None))
    windows = held_out_windows() if eval_freq > 0 else []
    if eval_freq > 0:
        from regen_env.scenarios import Randomisation

        n_eval = int(n_eval_episodes or len(windows))
        eval_env = make_venv(env_id, max(min(len(windows), n_eval, 16), 1), seed + 10_000,
                             {**ekw, "suite": windows, "randomisation": Randomisation.none()}, residual, rear_cap)
        if norm is not None:
            eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                    **{k: v for k, v in norm.items() if k not in ("norm_reward", "gamma")})
        eval_seed = seed + 10_000

        class _Reseed(BaseCallback):  # the same episodes at every evaluation
            def _on_step(self) -> bool:
                eval_env.seed(eval_seed)
                return True

        eval_env.seed(eval_seed)
        callbacks.append(EvalCallback(eval_env, n_eval_episodes=n_eval, eval_freq=max(eval_freq // n_envs, 1),
                                      # no best_model: it would be a model chosen on the held-out windows
                                      log_path=str(out), best_model_save_path=None,
                                      deterministic=True, verbose=verbose, callback_after_eval=_Reseed()))
    def meta_now(wall_s: float) -> dict[str, Any]:
        return run_meta(_core_of(model.get_env()), env_id, algo, hp, ekw, seed, n_envs, norm is not None,
                        [d.scenario.name for d in windows],
                        command or _default_command(env_id, algo, total, seed, n_envs, hyperparams, out), wall_s,
                        int(model.num_timesteps), start_steps, resume)

    if checkpoint_freq > 0:  # the run's settings beside its checkpoints (a residual model needs its base to act)
        (out / "checkpoints").mkdir(parents=True, exist_ok=True)
        pre = meta_now(0.0)
        pre["checkpoints_note"] = "the run's meta at its start; each checkpoint's timesteps are in its file name"
        (out / "checkpoints" / "meta.json").write_text(json.dumps(pre, indent=1))
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=CallbackList(callbacks), progress_bar=progress,
                reset_num_timesteps=resume is None, tb_log_name=f"{algo}_{env_id}")
    wall = time.perf_counter() - t0

    model_path = out / "model.zip"
    model.save(str(model_path))
    vn_path = None
    if isinstance(model.get_env(), VecNormalize):
        vn_path = out / "vecnormalize.pkl"
        model.get_env().save(str(vn_path))
    meta = meta_now(wall)
    (out / "meta.json").write_text(json.dumps(meta, indent=1))
    if (out / "evaluations.npz").exists():
        plot_curve(out / "evaluations.npz", out / "curve.png", title=f"{algo.upper()} on {env_id}",
                   tb_dir=out / "tb" if tensorboard else None)
    model.get_env().close()
    return TrainResult(out, model_path, vn_path, meta)


def run_meta(core, env_id: str, algo: str, hp: dict, ekw: dict, seed: int, n_envs: int, normalize: bool,
             eval_drives: list[str], command: str, wall_s: float, num_timesteps: int, start_steps: int = 0,
             resume: str | Path | None = None) -> dict[str, Any]:
    """meta.json of a run: what was trained, on which env (its observation names and control period), how."""
    import stable_baselines3
    import torch

    return {
        "env_id": env_id, "car": CARS.get(env_id, core.setup.car.name), "algo": algo,
        "n_timesteps": int(num_timesteps), "trained_timesteps_this_run": int(num_timesteps) - int(start_steps),
        "seed": int(seed), "n_envs": int(n_envs), "hyperparams": _json_safe(hp),
        "env_kwargs": _json_safe({k: v for k, v in ekw.items() if k != "suite"}),
        "reward_weights": dict(zip(_weight_names(), core.weights.as_array().tolist(), strict=True)),
        "control_period_s": float(core.control_period_s), "observation_names": list(core.observation_names),
        "n_motors": int(core.n_motors),
        "action": "SB3 acts on Box(-1, 1); the env's action is (a + 1) / 2 of peak wheel torque",
        "normalize": bool(normalize), "held_out_eval_drives": list(eval_drives), "train_command": command,
        "wall_time_s": round(float(wall_s), 1), "resumed_from": str(resume) if resume is not None else None,
        "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def _weight_names() -> list[str]:
    from dataclasses import fields

    from regen_env.reward import RewardWeights

    return [f.name for f in fields(RewardWeights)]


def _core_of(venv):
    """The RegenCore under an SB3 VecEnv stack (VecNormalize / VecMonitor / SB3VecEnv / native vector env)."""
    v = venv
    while not hasattr(v, "vector_env"):
        v = v.venv
    return v.vector_env.unwrapped.core


def _default_command(env_id, algo, total, seed, n_envs, hyperparams, out) -> str:
    cmd = ["regen", "train", "--env", env_id, "--algo", algo, "--n-timesteps", str(total), "--seed", str(seed),
           "--n-envs", str(n_envs), "--out", str(out)]
    if hyperparams:
        cmd += ["-params", *(f"{k}:{v}" for k, v in hyperparams.items())]
    return shlex.join(cmd)


def training_curve(tb_dir: str | Path, tag: str = "rollout/ep_rew_mean", max_step: int | None = None):
    """(timesteps, values) of a scalar in a run's TensorBoard logs (SB3 logs the training episodes' mean
    return as rollout/ep_rew_mean); empty arrays where there is none."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    steps, values = [], []
    for f in sorted(Path(tb_dir).rglob("events.out.tfevents.*")):
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags().get("scalars", []):
            for e in acc.Scalars(tag):
                if max_step is None or e.step <= max_step:
                    steps.append(e.step)
                    values.append(e.value)
    return np.asarray(steps), np.asarray(values)


def plot_curve(npz_path: str | Path, png_path: str | Path, title: str = "", tb_dir: str | Path | None = None,
               max_step: int | None = None) -> Path:
    """The evaluation callback's curve (mean episode return on the held-out windows, +- one std) and, from the
    TensorBoard logs where given, the training episodes' mean return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.load(npz_path)
    t, r = d["timesteps"], d["results"]
    mean, std = r.mean(axis=1), r.std(axis=1)
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    if tb_dir is not None:
        ts, vs = training_curve(tb_dir, max_step=max_step)
        if ts.size:
            ax.plot(ts, vs, color="C1", lw=1, label="training episodes (rollout/ep_rew_mean)")
    ax.plot(t, mean, marker="o", ms=4, color="C0", label=f"held-out windows ({r.shape[1]} episodes)")
    ax.fill_between(t, mean - std, mean + std, alpha=0.25, color="C0")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode return")
    ax.legend(fontsize=8)
    ax.set_title(title or "evaluation on held-out drives")
    ax.grid(alpha=0.3)
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return Path(png_path)


def command_line() -> str:
    """This process's command line as `regen ...` (for meta.json)."""
    return shlex.join(["regen", *sys.argv[1:]])
