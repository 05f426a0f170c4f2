"""A `regen train` run's files and algorithms: what training (agents.train) writes and what loading a trained
model (agents.trained) reads, below both."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from agents.baselines import make_baseline

ALGOS = ("ppo", "sac", "td3", "tqc")
DEFAULT_RESIDUAL_SCALE = 0.5  # the residual's full range, +- half of peak regen torque
RESIDUAL_MODES = ("add", "gain")


def residual_action(base: np.ndarray, residual: np.ndarray, scale: float, mode: str = "add") -> np.ndarray:
    """A residual policy's action (Silver et al. 2018, "Residual Policy Learning"; Johannink et al. 2019) on
    the base strategy's action b in [0, 1], from the learned residual r in [-1, 1], clipped to [0, 1]:
    mode "add": b + scale x r; mode "gain": b x (1 + scale x r), the base's torque rescaled by a learned,
    state-dependent factor in [1 - scale, 1 + scale] (zero wherever the base asks for none: on a proportional
    base it schedules the proportional gain, and adds no regen where the driver's friction brakes do not act).
    One composition for training (agents.train.ResidualActions) and deployment (agents.trained)."""
    if mode not in RESIDUAL_MODES:
        raise ValueError(f"residual mode = {mode!r}: expected one of {RESIDUAL_MODES}")
    r = float(scale) * np.clip(np.asarray(residual, dtype=np.float64), -1.0, 1.0)
    b = np.asarray(base, dtype=np.float64)
    return np.clip(b + r if mode == "add" else b * (1.0 + r), 0.0, 1.0)


def algo_class(algo: str):
    """The stable-baselines3 / sb3-contrib class of an algorithm name (ppo, sac, td3, tqc)."""
    if algo == "ppo":
        from stable_baselines3 import PPO as cls
    elif algo == "sac":
        from stable_baselines3 import SAC as cls
    elif algo == "td3":
        from stable_baselines3 import TD3 as cls
    elif algo == "tqc":
        try:
            from sb3_contrib import TQC as cls
        except ImportError:
            raise ValueError("algo = 'tqc' needs sb3-contrib: pip install 'regen-env[rl]'") from None
    else:
        raise ValueError(f"algo = {algo!r}: expected one of {ALGOS}")
    return cls


def residual_spec(hp: dict[str, Any]) -> tuple[str, float, str] | None:
    """(base strategy, scale, mode) of a residual run's hyper-parameters (`residual_of`, `residual_scale`,
    `residual_mode`: agents.runfiles.residual_action), or None."""
    base = hp.get("residual_of")
    if base in (None, "", "none"):
        return None
    make_baseline(str(base))  # a clear error for an unknown strategy before any training
    scale = float(hp.get("residual_scale", DEFAULT_RESIDUAL_SCALE))
    if not (math.isfinite(scale) and 0.0 < scale <= 1.0):
        raise ValueError(f"residual_scale = {hp.get('residual_scale')!r}: expected a number in (0, 1]")
    mode = str(hp.get("residual_mode", "add"))
    if mode not in RESIDUAL_MODES:
        raise ValueError(f"residual_mode = {mode!r}: expected one of {RESIDUAL_MODES}")
    return str(base), scale, mode


def rear_cap_spec(hp: dict[str, Any]) -> tuple[float, float] | None:
    """(max_utilisation, floor_gain) of a residual run's rear-axle cap (`rear_cap`: the utilisation
    agents.baselines.RearAdhesionLimit keeps the composed action under, in training and deployment;
    `rear_cap_floor_gain`: its floor, proportional-k's regen, default 0), or None without `rear_cap`."""
    cap = hp.get("rear_cap")
    if cap in (None, 0, 0.0, "", "none"):
        if hp.get("rear_cap_floor_gain") not in (None, 0, 0.0):
            raise ValueError(f"rear_cap_floor_gain = {hp['rear_cap_floor_gain']!r}: a floor of the rear cap needs "
                             "rear_cap")
        return None
    if residual_spec(hp) is None:
        raise ValueError(f"rear_cap = {cap!r}: a cap on the composed action needs residual_of (a residual run)")
    if isinstance(cap, bool) or not isinstance(cap, int | float) or not (0.0 < float(cap) <= 1.0):
        raise ValueError(f"rear_cap = {cap!r}: expected a rear adhesion utilisation in (0, 1]")
    floor = hp.get("rear_cap_floor_gain", 0.0)
    if isinstance(floor, bool) or not isinstance(floor, int | float) or not (math.isfinite(floor) and floor >= 0.0):
        raise ValueError(f"rear_cap_floor_gain = {floor!r}: expected a regen per OEM brake torque >= 0")
    return float(cap), float(floor)


def compose_residual(obs, base_action, residual, spec: tuple[str, float, str], cap=None):
    """A residual run's action: agents.runfiles.residual_action on the base's action at the run's scale and
    mode, then the rear cap (a bound agents.baselines.RearAdhesionLimit, or None). The one composition of
    training (agents.train.ResidualActions) and deployment (agents.trained.TrainedPolicy)."""
    a = residual_action(base_action, residual, spec[1], spec[2])
    return a if cap is None else cap.limit(obs, a)


def find_model_files(path: str | Path) -> tuple[Path, Path | None]:
    """(model .zip, VecNormalize .pkl or None) of a run directory, a model .zip, or a checkpoint
    (checkpoints/model_<N>_steps.zip beside model_vecnormalize_<N>_steps.pkl)."""
    p = Path(path)
    if p.is_dir():
        model = p / "model.zip"
        vn = p / "vecnormalize.pkl"
    else:
        model = p if p.suffix == ".zip" else p.with_suffix(".zip")
        vn = model.with_name("vecnormalize.pkl")
        stem = model.stem
        if stem.endswith("_steps") and "_" in stem:
            prefix, _, rest = stem.partition("_")
            ck = model.with_name(f"{prefix}_vecnormalize_{rest}.pkl")
            vn = ck if ck.exists() else vn
    if not model.exists():
        raise ValueError(f"model {str(path)!r}: no {model.name} there (expected a run directory with model.zip, "
                         "or a model .zip file)")
    return model, (vn if vn.exists() else None)
