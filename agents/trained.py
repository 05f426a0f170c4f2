"""Trained stable-baselines3 models as strategies: `make_policy("sb3:PATH")` and `make_policy("zoo:NAME")`.

A `TrainedPolicy` carries the model and its VecNormalize statistics, so that whoever runs it (regen evaluate,
the hardware runner, the simulated car behind CAN) gives it raw observations and gets actions in the env's
[0, 1] of peak wheel torque: observations are normalised inside the policy, the model acts deterministically
in its own action box (SB3's symmetric [-1, 1] for the models `regen train` makes) and its action is mapped
back affinely onto [0, 1].
"""

from __future__ import annotations

import json
import pickle
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from agents.runfiles import compose_residual
from regen_env.policy import ControlSpec, Policy, check_spec

ZOO_DIR = Path(__file__).parent / "zoo"


def zoo_path(name: str) -> Path:
    """The directory of the shipped zoo model `name`; ValueError naming the shipped ones otherwise."""
    p = ZOO_DIR / name
    if not name or "/" in name or not (p / "meta.json").is_file():
        raise ValueError(f"zoo model {name!r} is not shipped; known: {sorted(zoo_names())}")
    return p


def zoo_names() -> list[str]:
    return sorted(d.name for d in ZOO_DIR.iterdir() if (d / "meta.json").is_file()) if ZOO_DIR.is_dir() else []


def _load_model(model_zip: Path, algo: str | None):
    from agents.runfiles import ALGOS, algo_class

    order = [algo] if algo else list(ALGOS)
    errors = []
    for a in order:
        try:
            cls = algo_class(a)
        except ValueError as e:  # sb3-contrib missing
            errors.append(str(e))
            continue
        try:
            return cls.load(str(model_zip), device="cpu"), a
        except Exception as e:  # noqa: BLE001 - a zip of another algorithm fails in many ways
            errors.append(f"{a}: {type(e).__name__}: {e}")
    raise ValueError(f"model {str(model_zip)!r}: not a stable-baselines3 model of {order} ({'; '.join(errors)})")


class TrainedPolicy:
    """A saved SB3 model (and its VecNormalize statistics) run through the Policy protocol.

    Description:
        `act` normalises the raw observation with the training run's VecNormalize statistics (mean, variance,
        clip; not updated), asks the model for its deterministic action in its action box and maps that box
        affinely onto [0, 1] (for `regen train`'s models, SB3's symmetric [-1, 1]: a = (a_sb3 + 1) / 2).
        `bind` refuses an env whose observation names or motor count differ from the training env's (from
        meta.json) and warns when its control period does. A residual run's model (hyper-parameter
        `residual_of`) gives a residual in [-1, 1] on its base strategy's action, composed as in
        training (agents.runfiles.compose_residual: residual_action, then the rear cap where the run has
        `rear_cap`), and the base, loaded by its name, travels inside the policy; reset resets the base. A
        plain model is stateless (reset does nothing).

    Arguments:
        path: a run directory of `regen train` (model.zip, vecnormalize.pkl, meta.json) or a model .zip
            (normalisation from a vecnormalize.pkl or checkpoint pickle beside it, if any).
        name: the policy's name (default "sb3:<path>").
    """

    def __init__(self, path: str | Path, name: str | None = None) -> None:
        from agents.runfiles import find_model_files

        model_zip, vn_path = find_model_files(path)
        meta_path = model_zip.with_name("meta.json")
        self.meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
        self.model, self.algo = _load_model(model_zip, self.meta.get("algo"))
        self.model.policy.set_training_mode(False)  # model.predict sets it on every call; act does not
        self.normalizer = None
        if vn_path is not None:
            with open(vn_path, "rb") as f:
                self.normalizer = pickle.load(f)  # a VecNormalize without its venv: normalize_obs works alone
        elif self.meta.get("normalize"):
            raise ValueError(f"model {str(path)!r} was trained with VecNormalize but no vecnormalize.pkl is beside "
                             f"{model_zip.name}")
        box = self.model.action_space
        self._low = np.asarray(box.low, dtype=np.float64)
        self._high = np.asarray(box.high, dtype=np.float64)
        self.name = name or f"sb3:{path}"
        from agents.runfiles import rear_cap_spec, residual_spec

        self.residual = residual_spec(self.meta.get("hyperparams") or {})
        rear_cap = rear_cap_spec(self.meta.get("hyperparams") or {})
        self.base: Policy | None = None
        self.cap = None
        if self.residual is not None:
            from agents.baselines import make_baseline

            self.base = make_baseline(self.residual[0])
            if rear_cap is not None:
                from agents.baselines import RearAdhesionLimit

                self.cap = RearAdhesionLimit(*rear_cap)
            if not (np.all(self._low == -1.0) and np.all(self._high == 1.0)):
                raise ValueError(f"model {str(path)!r}: a residual model acts in [-1, 1], its box is "
                                 f"[{self._low}, {self._high}]")
        self.spec: ControlSpec | None = None
        self.n_envs = 0

    def bind(self, spec: ControlSpec, n_envs: int) -> TrainedPolicy:
        """Attach to an env's ControlSpec and batch size; returns self."""
        n_envs = check_spec(spec, n_envs)
        names = self.meta.get("observation_names")
        n_obs = int(np.prod(self.model.observation_space.shape))
        have = list(spec.observation_names)
        if (names is not None and tuple(names) != tuple(have)) or n_obs != len(have):
            diff = ""
            if names is not None:
                diff = (f" (the env adds {[n for n in have if n not in names]}, lacks "
                        f"{[n for n in names if n not in have]})")
            what = "observation size mismatch" if n_obs != len(have) else "observation names differ"
            raise ValueError(f"{self.name}: {what}: the model takes {n_obs} observations, this "
                             f"env gives {len(have)}{diff}; retrain it on this env (regen train)")
        if self._low.size != spec.n_motors:
            raise ValueError(f"{self.name}: the model gives {self._low.size} action(s), this env has "
                             f"{spec.n_motors} motor(s)")
        trained_on, here = str(self.meta.get("car") or ""), spec.car
        if trained_on and here and trained_on != here:
            msg = (f"{self.name}: trained on the car {trained_on!r}, bound to {here!r}; its actions are fractions "
                   f"of that car's peak regen torque and its normalisation that car's observations")
            if not (here.startswith(trained_on) or trained_on.startswith(here)):
                raise ValueError(msg + "; retrain it on this car (regen train --car ...)")
            warnings.warn(msg, stacklevel=2)  # a variant of the same preset (a calibrated copy)
        period = self.meta.get("control_period_s")
        if period is not None and abs(float(period) - spec.control_period_s) > 1e-9:
            warnings.warn(f"{self.name}: trained at a control period of {period} s, run at "
                          f"{spec.control_period_s} s", stacklevel=2)
        if self.base is not None:
            self.base.bind(spec, n_envs)
        if self.cap is not None:
            self.cap.bind(spec, n_envs)
        self.spec, self.n_envs = spec, n_envs
        return self

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Reset a residual model's base strategy (where mask is True; all without a mask); a plain model has
        nothing to clear (the mask's shape is checked)."""
        if self.spec is None:
            raise RuntimeError(f"{type(self).__name__}.reset() before bind(spec, n_envs)")
        if mask is not None and np.shape(mask) != (self.n_envs,):
            raise ValueError(f"mask: expected a ({self.n_envs},) bool array, got shape {np.shape(mask)}")
        if self.base is not None:
            self.base.reset(mask)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Raw (n_envs, n_obs) observations as the model saw them in training (float32)."""
        o = np.asarray(obs, dtype=np.float32)
        return o if self.normalizer is None else np.asarray(self.normalizer.normalize_obs(o), dtype=np.float32)

    def _predict(self, obs32: np.ndarray) -> np.ndarray:
        """The model's deterministic action in its box: what `model.predict` gives (its Box branch: unscale a
        squashed action, else clip, which `act` does after the affine map), without predict's per-call checks
        and conversions (~0.4 ms of a ~1 ms call: the car's loop has 5 ms for the policy)."""
        import torch as th

        pol = self.model.policy
        with th.inference_mode():
            a = pol._predict(th.as_tensor(obs32, device=pol.device), deterministic=True).cpu().numpy()
        return pol.unscale_action(a) if pol.squash_output else a

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(n_envs, n_obs) raw observations -> (n_envs, n_motors) float64 actions in [0, 1] of peak torque."""
        if self.spec is None:
            raise RuntimeError(f"{type(self).__name__}.act() before bind(spec, n_envs)")
        obs = np.asarray(obs)
        if obs.shape != (self.n_envs, len(self.spec.observation_names)):
            raise ValueError(f"obs: expected shape ({self.n_envs}, {len(self.spec.observation_names)}) "
                             f"(n_envs, n_obs), got {obs.shape}")
        a = self._predict(self.normalize(obs))
        a = np.asarray(a, dtype=np.float64).reshape(self.n_envs, -1)
        if self.base is not None:
            return compose_residual(obs, self.base.act(obs), np.nan_to_num(a, nan=0.0), self.residual, self.cap)
        out = (a - self._low) / (self._high - self._low)
        np.nan_to_num(out, copy=False, nan=0.0)
        return np.clip(out, 0.0, 1.0, out=out)

    def __repr__(self) -> str:
        return f"<TrainedPolicy {self.name!r} ({self.algo})>"


def load_trained(name: str) -> TrainedPolicy:
    """make_policy's "sb3:PATH" and "zoo:NAME"."""
    kind, _, ref = name.partition(":")
    if not ref:
        raise ValueError(f"name = {name!r}: expected sb3:PATH (a run directory or model .zip) or zoo:NAME "
                         f"(one of {zoo_names()})")
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise ValueError(f"name = {name!r}: trained policies need stable-baselines3: pip install "
                         f"'regen-env[rl]'") from None
    if kind == "zoo":
        return TrainedPolicy(zoo_path(ref), name=name)
    return TrainedPolicy(ref, name=name)
