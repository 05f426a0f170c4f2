"""stable-baselines3 adapter for native gymnasium vector environments (`SB3VecEnv`).

stable-baselines3 trains on its own `VecEnv` API (N single envs behind `DummyVecEnv` / `SubprocVecEnv`, one
Python `step` per env). A native gymnasium `VectorEnv` steps all N envs in one call; `SB3VecEnv` lets SB3's
algorithms use one directly, without a Python loop over the envs on the hot path.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv, VectorWrapper
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

__all__ = ["SB3VecEnv", "from_symmetric", "to_symmetric"]

# info keys the adapter consumes itself instead of passing them through per env
_FINAL_OBS, _FINAL_INFO, _EPISODE = "final_obs", "final_info", "episode"


def _is_mask(key: Any, d: dict[str, Any]) -> bool:
    """gymnasium's vector infos pair every `key` with a boolean mask `_key` (which envs have an entry)."""
    return isinstance(key, str) and key.startswith("_") and key[1:] in d


def _scalar(x: Any) -> Any:
    return x.item() if isinstance(x, np.generic) else x


def _env_slice(d: dict[str, Any], i: int, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Env i's entries of a gymnasium dict-of-arrays info (recursively for nested dicts), as a plain dict;
    numpy scalars as Python ones."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        if key in skip or _is_mask(key, d):
            continue
        mask = d.get(f"_{key}")
        if mask is not None and not mask[i]:
            continue
        out[key] = _env_slice(value, i) if isinstance(value, dict) else _scalar(value[i])
    return out


def _column(value: Any, n: int) -> list[Any]:
    """A batched info entry as a list of its n per-env values (Python scalars where numeric); an entry that
    is not batched (0-d, or not n long) is given to every env as it is."""
    a = np.asarray(value)
    if a.ndim == 0 or len(a) != n:
        return [value] * n
    if a.ndim == 1 and a.dtype != object:
        return a.tolist()
    return list(a.copy() if a.dtype != object else a)


def _sb3_episode(ep: Any) -> Any:
    """An episode-statistics entry as SB3's `ep_info_buffer` wants it: {"r": float, "l": int, "t": float}."""
    if isinstance(ep, dict) and {"r", "l"} <= ep.keys():
        return {**ep, "r": float(ep["r"]), "l": int(ep["l"]), "t": float(ep.get("t", 0.0))}
    return ep


def from_symmetric(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """An action in SB3's symmetric box [-1, 1] as one in [low, high] (affine; clipped to the box)."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    return low + 0.5 * (a + 1.0) * (high - low)


def to_symmetric(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The inverse of from_symmetric: an action in [low, high] as one in [-1, 1]."""
    return 2.0 * (np.asarray(action, dtype=np.float64) - low) / (high - low) - 1.0


def _autoreset_mode(vector_env: VectorEnv) -> AutoresetMode | None:
    mode = vector_env.metadata.get("autoreset_mode")
    if isinstance(mode, str):
        try:
            return AutoresetMode(mode)
        except ValueError:
            return None
    return mode


class SB3VecEnv(VecEnv):
    """
    ## Description

    Presents a native gymnasium (>= 1.0) `VectorEnv` of N envs as a stable-baselines3 `VecEnv`, so that SB3's
    algorithms (PPO, A2C, SAC, ...) step all N envs with one call of the vector env's `step`, with no Python
    loop over the envs when no episode ends:

    ```python
    >>> import gymnasium as gym
    >>> from stable_baselines3 import PPO
    >>> from regen_env.sb3 import SB3VecEnv
    >>> venv = SB3VecEnv(gym.make_vec("RegenBraking-v0", num_envs=4096))  # doctest: +SKIP
    >>> model = PPO("MlpPolicy", venv, device="cpu").learn(100_000)       # doctest: +SKIP

    ```

    The vector env must autoreset in the same step (`metadata["autoreset_mode"]` is
    `gymnasium.vector.AutoresetMode.SAME_STEP`), which is SB3's convention: the observation `step_wait`
    returns for an env whose episode has just ended is already the first observation of its next episode,
    and the last observation of the finished episode travels in that env's info. Any other mode (gymnasium's
    default `NEXT_STEP` included) is refused with a `ValueError`. The single observation space must be a
    `Box` (or a `Discrete` starting at 0), as must the single action space.

    ## Observations, actions, rewards, dones

    - Observations: a `Box` observation space is presented as float32 (same bounds) and observations are
      returned as float32 arrays of shape (N, *obs_shape), copied unless `copy_obs=False`; a `Discrete` one as
      int64 arrays of shape (N,).
    - Actions: SB3's batch is passed to the vector env as an array of the single action space's dtype,
      shape (N, *action_shape) (shape (N,) for `Discrete`).
    - Rewards: float32, shape (N,). Dones: `terminated | truncated`, bool, shape (N,).

    ## Infos

    gymnasium's vector infos are one dict of arrays, each key `k` with a boolean mask `_k`; SB3 wants a list
    of N dicts. For each env whose episode ended in the step the dict holds (a done env missing from
    `info["final_obs"]` / `info["_final_obs"]` raises RuntimeError):

    - `"terminal_observation"`: the final observation (float32 for a `Box` space), a row of a fresh array;
    - `"TimeLimit.truncated"`: `truncated and not terminated`, so SB3 bootstraps from the final observation;
    - `"episode"`: `{"r": float, "l": int, "t": float}` where the vector env reports episode statistics
      (`info["episode"]` with mask `info["_episode"]`, as `gymnasium.wrappers.vector.RecordEpisodeStatistics`
      writes them), so that SB3's `ep_info_buffer` (and `rollout/ep_rew_mean`) fills;
    - the env's other entries for that step: those of `info["final_info"]` where the vector env reports one
      (gymnasium's dict of arrays, as `SyncVectorEnv` writes in SAME_STEP mode, whose top-level entries for
      the env are then the reset's info and go to `self.reset_infos[i]` as in SB3's `DummyVecEnv`; or an
      object array of per-env dicts, whose top-level entries are the step's and are kept too), else its
      top-level entries.

    With `per_env_infos="done"` (the default) every other env gets an empty dict, so a step in which no
    episode ends costs no per-env Python work whatever the vector env reports per step (two C-level passes
    over the list, about 30 us at N = 4096); those envs share a pool of N empty dicts (one per env index,
    reused from step to step; the list itself is new each step). With `per_env_infos="all"` every other env
    gets its entries of the step's info too, as `DummyVecEnv` gives them (numpy scalars as Python ones):
    dicts are built only for the envs that have entries, but a vector env reporting K entries for every env
    every step costs O(N K) Python work per step (0.1 to 0.3 us per env and entry on a 2-core Xeon; entries
    present for all envs are converted column-wise).
    Code that writes into the info of an env that did not finish writes into the pooled dict: the adapter
    notices at the next step (`any(pool)`, a C loop) and replaces it, but a list returned earlier and kept
    sees the write. SB3's own algorithms and wrappers only write into the infos of finished envs, which are
    always fresh; pass `fresh_infos=True` for a new dict per env per step regardless.

    ## Arguments

    - `vector_env`: the gymnasium `VectorEnv` (possibly wrapped, e.g. in
      `gymnasium.wrappers.vector.RecordEpisodeStatistics`), SAME_STEP autoreset. The adapter owns it:
      `close()` closes it.
    - `per_env_infos`: `"done"` (default) passes on the info entries of the envs whose episode ended in the
      step (all that SB3's algorithms, `VecMonitor` and `VecNormalize` read), keeping the step free of
      per-env Python work even for a vector env that reports per-env info every step (as RegenBraking-v0
      does); `"all"` passes every env's entries every step, as `DummyVecEnv` does (for callbacks that read
      them), at O(N x entries) Python work per step.
    - `copy_obs`: copy the observations the vector env returns (default True), so that a vector env reusing
      its observation buffer cannot change observations SB3 still holds (float32 observations are otherwise
      passed through as they are).
    - `fresh_infos`: build a new dict for every env every step instead of sharing pooled empty dicts
      (O(N) Python work per step; default False).
    - `symmetric_actions`: present a bounded `Box` action space as `Box(-1, 1)` of the same shape (what
      SB3's Gaussian and squashed policies are tuned for, as rl-zoo3 rescales) and map each action affinely
      onto the vector env's bounds (`from_symmetric`); default False (the space as it is).

    ## Seeding, reset options, attributes

    `seed(s)` stores seeds s, s+1, ... for the next `reset()`, as SB3 does. A `SyncVectorEnv` or
    `AsyncVectorEnv` gets that list; any other vector env one int, the first seed (such an env derives its
    N envs' randomness from one generator). Reset options (`set_options`) must be the same for all envs (a
    vector env's `reset` takes one options dict). `get_attr` / `set_attr` / `env_method` go through the
    vector env's `get_attr` / `set_attr` / `call` where it has them (`SyncVectorEnv`, `AsyncVectorEnv`: one
    value per env, honouring `indices`); a native vector env is one object for all N envs, so its attribute
    (looked up through the wrapper chain, outermost first) or its method's one result is given for every
    requested index, a method is called once whatever `indices`, and `set_attr` must cover all envs.
    `env_is_wrapped` checks a `SyncVectorEnv`'s envs and is False otherwise. `render()` tiles the frames
    of the vector env's `render()` when it returns one per env (render_mode "rgb_array").
    """

    def __init__(self, vector_env: VectorEnv, per_env_infos: Literal["done", "all"] = "done",
                 copy_obs: bool = True, fresh_infos: bool = False, symmetric_actions: bool = False):
        if not isinstance(vector_env, VectorEnv):
            raise TypeError(f"SB3VecEnv wraps a gymnasium.vector.VectorEnv, got {type(vector_env).__name__}")
        mode = _autoreset_mode(vector_env)
        if mode != AutoresetMode.SAME_STEP:
            found = "no metadata['autoreset_mode'] (gymnasium then assumes AutoresetMode.NEXT_STEP)" \
                if "autoreset_mode" not in vector_env.metadata else \
                f"metadata['autoreset_mode'] = {vector_env.metadata['autoreset_mode']!r}"
            raise ValueError(
                f"SB3VecEnv needs a vector env that autoresets in the same step "
                f"(metadata['autoreset_mode'] = {AutoresetMode.SAME_STEP!r}), as stable-baselines3 expects; "
                f"{vector_env} has {found}. Make it with autoreset_mode=AutoresetMode.SAME_STEP "
                f"(for gym.make_vec's sync/async modes: vector_kwargs={{'autoreset_mode': "
                f"AutoresetMode.SAME_STEP}}).")
        if per_env_infos not in ("all", "done"):
            raise ValueError(f"per_env_infos must be 'all' or 'done', got {per_env_infos!r}")

        obs_space = self._sb3_space(vector_env.single_observation_space, "observation")
        act_space = self._sb3_space(vector_env.single_action_space, "action")
        if isinstance(obs_space, spaces.Box):  # SB3 gets float32 observations
            low = np.asarray(obs_space.low, dtype=np.float32)
            high = np.asarray(obs_space.high, dtype=np.float32)
            obs_space = spaces.Box(low=low, high=high, shape=obs_space.shape, dtype=np.float32)
            self._obs_dtype: type = np.float32
        else:
            self._obs_dtype = np.int64

        self._act_bounds: tuple[np.ndarray, np.ndarray] | None = None
        if symmetric_actions:
            if not isinstance(act_space, spaces.Box) or not (np.all(np.isfinite(act_space.low))
                                                           and np.all(np.isfinite(act_space.high))):
                raise ValueError(f"SB3VecEnv: symmetric_actions needs a bounded Box action space, got {act_space}")
            self._act_bounds = (act_space.low.astype(np.float64), act_space.high.astype(np.float64))
            act_space = spaces.Box(-1.0, 1.0, act_space.shape, dtype=np.float32)
        self.vector_env = vector_env
        self.per_env_infos = per_env_infos
        self.copy_obs = copy_obs
        self.fresh_infos = fresh_infos
        n = int(vector_env.num_envs)
        self._act_dtype = act_space.dtype
        self._act_shape = (n, *act_space.shape)
        self._obs_shape = (n, *obs_space.shape)
        self._per_env_seeds = isinstance(vector_env.unwrapped, SyncVectorEnv | AsyncVectorEnv)
        self._actions: np.ndarray | None = None
        self._pool: list[dict[str, Any]] = [{} for _ in range(n)]
        super().__init__(num_envs=n, observation_space=obs_space, action_space=act_space)

    @staticmethod
    def _sb3_space(space: gym.Space, what: str) -> gym.Space:
        if isinstance(space, spaces.Box):
            return space
        if isinstance(space, spaces.Discrete):
            if int(space.start) != 0:
                raise ValueError(f"SB3VecEnv: a Discrete {what} space must start at 0 (stable-baselines3 "
                                 f"assumes it), got start={space.start}")
            return space
        raise ValueError(f"SB3VecEnv supports Box or Discrete single {what} spaces, got {space}")

    # ------------------------------------------------------------------------------------------ stepping

    def _obs(self, obs: Any) -> np.ndarray:
        out = np.array(obs, dtype=self._obs_dtype, copy=True) if self.copy_obs else \
            np.asarray(obs, dtype=self._obs_dtype)
        if out.shape != self._obs_shape:
            out = out.reshape(self._obs_shape)
        return out

    def _empty_infos(self) -> list[dict[str, Any]]:
        """A new list of N empty dicts: fresh ones, or the pooled ones (repaired where something wrote)."""
        if self.fresh_infos:
            return [{} for _ in range(self.num_envs)]
        pool = self._pool
        if any(pool):  # something wrote into a pooled dict handed out earlier
            for i, d in enumerate(pool):
                if d:
                    pool[i] = {}
        return pool.copy()

    def _per_env(self, info: dict[str, Any]) -> list[dict[str, Any]]:
        """gymnasium's dict-of-arrays info as N fresh dicts (for reset: every env's entries)."""
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if info:
            for i in self._rows_with_entries(info, ()):
                infos[i] = _env_slice(info, i)
        return infos

    def _rows_with_entries(self, info: dict[str, Any], skip: tuple[str, ...]) -> np.ndarray | range:
        """Indices of the envs that have at least one entry in info (keys in skip aside)."""
        any_row: np.ndarray | None = None
        for key in info:
            if key in skip or _is_mask(key, info):
                continue
            mask = info.get(f"_{key}")
            if mask is None:  # an unmasked entry: every env has one
                return range(self.num_envs)
            mask = np.asarray(mask, dtype=bool)
            any_row = mask.copy() if any_row is None else np.logical_or(any_row, mask, out=any_row)
        return np.flatnonzero(any_row) if any_row is not None else np.empty(0, dtype=np.intp)

    def reset(self) -> VecEnvObs:
        """Reset all envs (seeds from `seed()`, options from `set_options()`, both used once)."""
        seeds = self._seeds
        if all(s is None for s in seeds):
            seed: int | list[int | None] | None = None
        elif self._per_env_seeds:
            seed = list(seeds)
        else:
            seed = next(int(s) for s in seeds if s is not None)
        first = self._options[0]
        if any(o != first for o in self._options[1:]):
            raise ValueError("SB3VecEnv: a vector env's reset takes one options dict for all its envs; "
                             "set_options was given different options per env")
        obs, info = self.vector_env.reset(seed=seed, options=dict(first) if first else None)
        self._reset_seeds()
        self._reset_options()
        self._actions = None
        self.reset_infos = self._per_env(info)
        return self._obs(obs)

    def step_async(self, actions: np.ndarray) -> None:
        if self._act_bounds is not None:
            actions = from_symmetric(np.reshape(actions, self._act_shape), *self._act_bounds)
        self._actions = np.asarray(actions, dtype=self._act_dtype).reshape(self._act_shape)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("SB3VecEnv.step_wait called without step_async (or after reset)")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.vector_env.step(actions)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        done_idx = np.flatnonzero(dones)

        infos = self._empty_infos()
        if info and self.per_env_infos == "all":
            self._all_infos(infos, info, dones)
        if done_idx.size:
            self._finished(infos, info, done_idx, terminated, truncated)
        return self._obs(obs), np.array(rewards, dtype=np.float32), dones, infos

    def _all_infos(self, infos: list[dict[str, Any]], info: dict[str, Any], dones: np.ndarray) -> None:
        """Put every env's entries of the step's info into infos (the envs that ended are filled later)."""
        n = self.num_envs
        full_keys: list[str] = []
        columns: list[list[Any]] = []
        partial: dict[str, Any] = {}
        for key, value in info.items():
            if key in (_FINAL_OBS, _FINAL_INFO) or _is_mask(key, info):
                continue
            mask = info.get(f"_{key}")
            if not isinstance(value, dict) and (mask is None or np.all(mask)):  # an entry for every env
                full_keys.append(key)
                columns.append(_column(value, n))
            else:
                partial[key] = value
                if mask is not None:
                    partial[f"_{key}"] = mask
        if full_keys:  # N fresh dicts, built column-wise
            infos[:] = map(dict, map(zip, [full_keys] * n, zip(*columns, strict=True)))
        if partial:
            for i in self._rows_with_entries(partial, ()):
                if not dones[i]:
                    infos[i] = {**infos[i], **_env_slice(partial, i)}

    def _finished(self, infos: list[dict[str, Any]], info: dict[str, Any], done_idx: np.ndarray,
                  terminated: np.ndarray, truncated: np.ndarray) -> None:
        """Fill the infos of the envs whose episode ended this step (and their reset_infos)."""
        final_obs, final_mask = info.get(_FINAL_OBS), info.get(f"_{_FINAL_OBS}")
        if final_obs is None or final_mask is None or not np.all(np.asarray(final_mask)[done_idx]):
            raise RuntimeError(
                f"SB3VecEnv: envs {done_idx[:8].tolist()}{'...' if done_idx.size > 8 else ''} ended their "
                f"episode but the vector env's info has no 'final_obs' (masked by '_final_obs') for all of "
                f"them, as SAME_STEP autoreset must provide")
        final_obs = np.asarray(final_obs)
        if final_obs.dtype == object:  # SyncVectorEnv / AsyncVectorEnv: one object per env
            term = np.stack([np.asarray(final_obs[i]) for i in done_idx]).astype(self._obs_dtype, copy=False)
        else:
            term = np.asarray(final_obs[done_idx], dtype=self._obs_dtype)  # fancy indexing: a fresh array
        term = term.reshape((done_idx.size, *self._obs_shape[1:]))
        final_info, final_info_mask = info.get(_FINAL_INFO), info.get(f"_{_FINAL_INFO}")
        episode, episode_mask = info.get(_EPISODE), info.get(f"_{_EPISODE}")
        skip = (_FINAL_OBS, _FINAL_INFO)
        for j, i in enumerate(done_idx.tolist()):
            has_final_info = final_info is not None and (final_info_mask is None or bool(final_info_mask[i]))
            if has_final_info and isinstance(final_info, dict):  # gymnasium's dict of arrays (SyncVectorEnv)
                d = _env_slice(final_info, i)  # the terminal step's own info
                self.reset_infos[i] = _env_slice(info, i, skip=(*skip, _EPISODE))  # the reset's
            else:
                d = _env_slice(info, i, skip=skip)
                if has_final_info and isinstance(final_info[i], dict):  # an object array of per-env dicts
                    d.update(final_info[i])
                self.reset_infos[i] = {}
            if isinstance(episode, dict) and (episode_mask is None or episode_mask[i]):
                d[_EPISODE] = {k: v[i] for k, v in episode.items() if not _is_mask(k, episode)}
            if _EPISODE in d:
                d[_EPISODE] = _sb3_episode(d[_EPISODE])
            d["terminal_observation"] = term[j]
            d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i] = d

    def close(self) -> None:
        self.vector_env.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds seed, seed+1, ... (random if None) for the envs, used at the next `reset()`."""
        return super().seed(seed)

    # ---------------------------------------------------------------------------- attributes, methods

    def _layers(self) -> list[VectorEnv]:
        """The vector env and the envs it wraps, outermost first."""
        layers = [self.vector_env]
        while isinstance(layers[-1], VectorWrapper):
            layers.append(layers[-1].env)
        return layers

    def _per_env_layer(self, method: str) -> VectorEnv | None:
        """The outermost layer with a `method` (get_attr / set_attr / call) answering per env, if any."""
        for layer in self._layers():
            if callable(getattr(type(layer), method, None)):
                return layer
        return None

    def _owner(self, name: str) -> VectorEnv:
        for layer in self._layers():
            if hasattr(layer, name):
                return layer
        raise AttributeError(f"{self.vector_env} has no attribute {name!r}")

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        idx = [int(i) for i in self._get_indices(indices)]
        for i in idx:
            if not 0 <= i < self.num_envs:
                raise IndexError(f"env index {i} out of range for {self.num_envs} envs")
        return idx

    def _all(self, idx: list[int]) -> bool:
        return sorted(set(idx)) == list(range(self.num_envs))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        idx = self._indices(indices)
        layer = self._per_env_layer("get_attr")
        if layer is not None:
            values = layer.get_attr(attr_name)
            return [values[i] for i in idx]
        value = getattr(self._owner(attr_name), attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        idx = self._indices(indices)
        layer = self._per_env_layer("set_attr")
        if layer is not None:
            if self._all(idx):
                layer.set_attr(attr_name, [value] * self.num_envs)
            elif isinstance(layer, SyncVectorEnv):
                for i in idx:
                    layer.envs[i].set_wrapper_attr(attr_name, value)
            else:
                values = list(layer.get_attr(attr_name))
                for i in idx:
                    values[i] = value
                layer.set_attr(attr_name, values)
            return
        if not self._all(idx):
            raise ValueError(f"SB3VecEnv: {self.vector_env} is one object for all {self.num_envs} envs; "
                             f"set_attr({attr_name!r}) must cover all of them (indices=None), got {idx}")
        try:
            owner = self._owner(attr_name)
        except AttributeError:
            owner = self.vector_env.unwrapped
        setattr(owner, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        idx = self._indices(indices)
        layer = self._per_env_layer("call")
        if layer is not None:
            if self._all(idx):
                results = layer.call(method_name, *method_args, **method_kwargs)
                return [results[i] for i in idx]
            if isinstance(layer, SyncVectorEnv):
                out = []
                for i in idx:
                    f = layer.envs[i].get_wrapper_attr(method_name)
                    out.append(f(*method_args, **method_kwargs) if callable(f) else f)
                return out
            raise ValueError(f"SB3VecEnv: {layer} calls {method_name!r} on all its envs; env_method cannot "
                             f"restrict it to indices {idx}")
        f = getattr(self._owner(method_name), method_name)
        result = f(*method_args, **method_kwargs) if callable(f) else f
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        idx = self._indices(indices)
        base = self.vector_env.unwrapped
        if isinstance(base, SyncVectorEnv):
            from stable_baselines3.common.env_util import is_wrapped

            return [is_wrapped(base.envs[i], wrapper_class) for i in idx]
        return [False for _ in idx]

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            warnings.warn(f"SB3VecEnv.get_images needs render_mode 'rgb_array', the vector env has "
                          f"{self.render_mode!r}; no images", stacklevel=2)
            return [None for _ in range(self.num_envs)]
        frames = self.vector_env.render()
        if frames is None:
            return [None for _ in range(self.num_envs)]
        if isinstance(frames, np.ndarray):
            if frames.ndim == 4 and len(frames) == self.num_envs:
                return list(frames)
            if frames.ndim == 3:  # one frame for the whole batch
                return [frames]
        elif isinstance(frames, Iterable):
            frames = list(frames)
            if len(frames) == self.num_envs:
                return frames
        raise ValueError(f"SB3VecEnv: {self.vector_env}.render() returned {type(frames).__name__}, not one frame "
                         f"per env ({self.num_envs})")
