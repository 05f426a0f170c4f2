"""Gymnasium environments: additive regenerative braking on the thesis car (EHB emulation) and on a BEV."""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import DEFAULT_CONTROL_PERIOD_S, RegenCore, car_setup
from .reward import TERMS, RewardWeights
from .scenarios import Drive, Randomisation, evaluation_suite

DEFAULT_MAX_EPISODE_STEPS = 2400  # 120 s at the default control period (core.DEFAULT_CONTROL_PERIOD_S)

_DOC = """
    ## Description
    A driver model drives {car} through a drive drawn from a scenario pool (windows of the standard cycles on
    random grades, panic stops, stops on wet, snow and ice, repeated stops, a long descent). The agent adds
    regenerative braking torque on top of whatever the driver does: {regen}. The question is the thesis's:
    how much additive regen recovers energy before the pedal feels unpredictable or the car unstable
    (thesis ch. 2, 7).

    ## Action Space
    `Box(0, 1, (n_motors,), float32)`: the additive regen torque request per motor as a fraction of the
    motor's peak wheel torque (`spec.peak_wheel_torque_nm`). The emulation chain saturates it to what
    motor, inverter and battery allow now (thesis 4.5-4.8). Values outside [0, 1] are clipped; NaN, inf or a
    wrong shape raise ValueError and leave the env untouched.

    ## Observation Space
    A bounded `Box` of named signals in SI units (`env.unwrapped.observation_names`), built by
    regen_env.observation.ObservationBuilder, the one builder the hardware runner uses as well: speed,
    longitudinal acceleration, brake pedal travel and rate, throttle, OEM pressures, the chain's OEM torque
    estimate, four wheel slips, SOC, per motor winding temperature, regen torque available and given, the
    chain's four disc temperatures, and `abs_active`, the ABS/ESC unit's active flag (0 or 1; thesis 2.2).
    Values are clipped into the bounds.

    ## Rewards
    Per control period: energy - pedal_feel - safety - trace (regen_env.reward.RewardWeights), each an
    integral over the period, so the return does not depend on the control period: minus the energy the
    emulated car's account consumes, per kJ (battery out - in, unserved draws, on the thesis car every
    propulsion joule through the emulated motor: regen under throttle nets against the drive and saves
    nothing); squared deviation of the deceleration from the reference pedal map (the car's own deceleration
    without added regen, regen_env.reward.reference_decel) while braking or coasting (throttle at most 0.02:
    a lift-off the driver does not know counts as much as a pedal off its map) plus squared jerk over 0.1 s;
    rear braking slip beyond a threshold and the rear axle's adhesion utilisation beyond the front's at
    0.15-0.8 g (UN R13-H); 100 per second outside the drive-trace tolerance
    (WLTP: +-2 km/h, +-1 s), which outweighs any energy saved by not following the drive.
    `info["reward_energy" | "reward_pedal_feel" | "reward_safety" | "reward_trace"]` carry the terms; their
    episode sums are the metrics energy_kwh, decel_error_sq_s + jerk_sq_s, rear_slip_excess_s +
    rear_adhesion_excess_s and
    trace_violation_s times the weights (RewardWeights.episode_return).

    ## Starting State
    The drive's start (its speed) on a drawn road, with payload, ambient temperature, brake temperatures
    and SOC drawn from `randomisation` (regen_env.scenarios.Randomisation), all from the reset seed.

    ## Episode End
    Terminated when the drive's trace ends with the car at rest; truncated when it ends with the car moving
    or after `max_episode_steps` control periods (registered: 2400, 120 s at the default period).

    ## Arguments
    `gym.make("{env_id}", control_period_s=0.05, suite="train", randomisation=None, reward_weights=None,
    render_mode=None, layout=None, seed=None)`: control period, a multiple of the 1 ms physics step; suite: a name of
    regen_env.scenarios.evaluation_suite or a list of Drive; randomisation: Randomisation or None (default
    ranges); reward_weights: RewardWeights or a dict of its fields; render_mode: "rgb_array" (dashboard image
    of the last seconds) or "human"; layout: {layout}; seed: seeds the training pool's windows, the sensor noise and,
    where the first reset() gives none, the episode draws (so `gym.make(..., seed=s)` then reset() repeats).

    ## Vectorized environment
    `gym.make_vec("{env_id}", num_envs=N, vectorization_mode="vector_entry_point")` gives the native
    {vec_cls}: all N envs on the same batched kernels in one call, autoreset mode SAME_STEP (the final
    observation in `info["final_obs"]`). regen_env.sb3.SB3VecEnv adapts it to stable-baselines3.

    ## Version History
    * v0: initial version.
"""


def _pool(suite: str | Sequence[Drive], seed: int | None) -> list[Drive]:
    if isinstance(suite, str):  # the training pool's suites are seeded like the env
        return evaluation_suite(suite, 0 if seed is None else seed)
    return list(suite)


def _weights(w: RewardWeights | dict | None) -> RewardWeights:
    return w if isinstance(w, RewardWeights) else RewardWeights.from_mapping(w)


class _Common:
    """What single and vector env share: spaces, spec, rendering history."""

    core: RegenCore
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def _spaces(self) -> tuple[spaces.Box, spaces.Box]:
        c = self.core
        act = spaces.Box(0.0, 1.0, (c.n_motors,), dtype=np.float32)
        obs = spaces.Box(c.obs.low, c.obs.high, dtype=np.float32)
        return act, obs

    @property
    def observation_names(self) -> tuple[str, ...]:
        return self.core.observation_names

    @property
    def control_spec(self):
        """regen_env.policy.ControlSpec of this env (what strategies may know)."""
        return self.core.spec

    @property
    def physics_dt_s(self) -> float:
        return self.core.physics_dt_s

    @property
    def control_period_s(self) -> float:
        return self.core.control_period_s


class RegenBrakingEnv(_Common, gym.Env):
    __doc__ = "Additive regen braking on the thesis car (SAAB 9-3 with an EHB emulating the motor)." + _DOC.format(
        car="the thesis's test car", env_id="RegenBraking-v0", vec_cls="RegenBrakingVectorEnv",
        regen="the emulation chain turns it into EHB pressure so the calipers give the torque a motor would",
        layout="thesis 4.8 drivetrain layout of the emulated motors (fwd1, fwd2, rwd1, rwd2; two motors give a "
        "two-entry action)")

    def __init__(self, car: str = "saab-93-ehb", control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
                 suite: str | Sequence[Drive] = "train",
                 randomisation: Randomisation | None = None, reward_weights: RewardWeights | dict | None = None,
                 render_mode: str | None = None, layout: str | None = None, seed: int | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: expected None or one of {self.metadata['render_modes']}")
        self.core = RegenCore(car_setup(car, layout=layout), 1, control_period_s, _pool(suite, seed), randomisation,
                              _weights(reward_weights), max_episode_steps=0, seed=seed)
        self.action_space, self.observation_space = self._spaces()
        self.render_mode = render_mode
        self._started = False
        self._init_seed = seed
        from .render import History

        self.history = History(self.core, seconds=20.0) if render_mode else None
        self._viewer = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None and not self._started:  # the constructor's seed seeds the first episode's draw
            seed = self._init_seed
        super().reset(seed=seed)
        rows = None
        if options and "drive" in options:
            d = options["drive"]
            if isinstance(d, bool) or not isinstance(d, numbers.Integral):
                raise ValueError(f"options['drive'] = {d!r}: expected an integer pool row (drive index)")
            rows = [int(d)]
        self.core.reset_envs(None, rows=rows, rng=self.np_random)
        self._started = True
        if self.history is not None:
            self.history.reset()
            self.history.record(0)
        return self.core.obs.out[0].copy(), {"episode_draw": dict(self.core.draws[0])}

    def step(self, action):
        if not self._started:
            raise RuntimeError("reset() must be called before step()")
        c = self.core
        c.step(action)
        if self.history is not None:
            self.history.record(0)
        info = {f"reward_{k}": v for k, v in zip(TERMS, c.terms[0].tolist(), strict=True)}
        return c.obs.out[0].copy(), c.reward.item(), c.terminated.item(), c.truncated.item(), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        from .render import dashboard, show

        img = dashboard(self.history, 0)
        if self.render_mode == "human":
            self._viewer = show(img, self._viewer)
            return None
        return img

    def close(self) -> None:
        if self._viewer is not None:
            from .render import close_viewer

            close_viewer(self._viewer)
            self._viewer = None


class RegenBrakingBEVEnv(RegenBrakingEnv):
    __doc__ = "Additive regen braking on a battery-electric compact car (BMW i3 class)." + _DOC.format(
        car="a battery-electric compact car (bev-compact)", env_id="RegenBrakingBEV-v0",
        vec_cls="RegenBrakingVectorEnv with car='bev-compact'", regen="its own motor gives it, on top of the "
        "car's lift-off regen", layout='None or "rwd1", the car\'s own single rear motor (another layout would '
        "give it motors it does not have: ValueError)")

    def __init__(self, car: str = "bev-compact", **kwargs: Any) -> None:
        super().__init__(car=car, **kwargs)


class RegenBrakingVectorEnv(_Common, VectorEnv):
    """N regen-braking envs in one batched simulation (see RegenBrakingEnv), autoreset SAME_STEP.

    Arguments:
        num_envs: batch size.
        car: "saab-93-ehb" (RegenBraking-v0) or "bev-compact" (RegenBrakingBEV-v0), or any preset.
        layout: as RegenBrakingEnv (a battery-electric car takes only its own).
        max_episode_steps: truncation after this many control periods (0: only at the drive's end).
        control_period_s, suite, randomisation, reward_weights, render_mode: as RegenBrakingEnv.

    `step` returns info with the reward terms (N,) each and, where an episode ended, `final_obs` and
    `final_info` (object arrays) with masks `_final_obs`, `_final_info`, as gymnasium's SyncVectorEnv does.
    """

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.SAME_STEP, "render_fps": 10}

    def __init__(self, num_envs: int = 1, car: str = "saab-93-ehb",
                 control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
                 suite: str | Sequence[Drive] = "train", randomisation: Randomisation | None = None,
                 reward_weights: RewardWeights | dict | None = None,
                 max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS, render_mode: str | None = None,
                 layout: str | None = None, seed: int | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: expected None or one of {self.metadata['render_modes']}")
        self.core = RegenCore(car_setup(car, layout=layout), num_envs, control_period_s, _pool(suite, seed),
                              randomisation, _weights(reward_weights), max_episode_steps=max_episode_steps, seed=seed)
        self.num_envs = self.core.n
        self.single_action_space, self.single_observation_space = self._spaces()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = render_mode
        self._started = False
        self._init_seed = seed
        self._term_names = tuple(f"reward_{t}" for t in TERMS)
        from .render import History

        self.history = History(self.core, seconds=20.0) if render_mode else None

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        """Start new episodes in all envs. seed: one int (seeds the shared generator all envs draw from), or one
        seed per env as SyncVectorEnv takes them: env i's first episode is drawn from its own seed[i] (None:
        from the shared generator), and the shared generator for the autoresets after it is seeded from the
        whole list."""
        if seed is None and not self._started:  # the constructor's seed seeds the first episodes' draws
            seed = self._init_seed
        per_env = None
        if isinstance(seed, (list, tuple, np.ndarray)):
            per_env = list(seed)
            if len(per_env) != self.num_envs:
                raise ValueError(f"seed: a list of {len(per_env)} seeds for {self.num_envs} envs; expected one "
                                 "seed per env (or one int)")
            given = [int(s) for s in per_env if s is not None]
            seed = int(np.random.SeedSequence(given).generate_state(1)[0]) if given else None
        super().reset(seed=seed)
        if per_env is None:
            self.core.reset_envs(None, rng=self.np_random)
        else:
            shared = [i for i, s in enumerate(per_env) if s is None]
            if shared:
                self.core.reset_envs(shared, rng=self.np_random)
            for i, s in enumerate(per_env):
                if s is not None:
                    self.core.reset_envs([i], rng=np.random.default_rng(int(s)))
        self._started = True
        if self.history is not None:
            self.history.reset()
            self.history.record_all()
        return self.core.obs.out.copy(), {}

    def step(self, actions):
        if not self._started:
            raise RuntimeError("reset() must be called before step()")
        c = self.core
        c.step(actions)
        obs = c.obs.out.copy()
        rew = c.reward.copy()
        term, trunc = c.terminated.copy(), c.truncated.copy()
        info: dict[str, Any] = {k: c.terms[:, j].copy() for j, k in enumerate(self._term_names)}
        done = term | trunc
        if done.any():
            ids = np.flatnonzero(done)
            final_obs = np.empty(self.num_envs, dtype=object)
            final_info = np.empty(self.num_envs, dtype=object)
            for i in ids:
                final_obs[i] = obs[i].copy()
                final_info[i] = {k: info[k][i] for k in self._term_names}
            info.update(final_obs=final_obs, _final_obs=done, final_info=final_info, _final_info=done)
            c.reset_envs(ids, rng=self.np_random)
            obs[ids] = c.obs.out[ids]
        if self.history is not None:
            self.history.record_all()
        return obs, rew, term, trunc, info

    def render(self):
        if self.render_mode is None:
            return None
        from .render import dashboard

        return dashboard(self.history, 0)


def make_vector(num_envs: int = 1, **kwargs: Any) -> RegenBrakingVectorEnv:
    """vector_entry_point of RegenBraking-v0."""
    return RegenBrakingVectorEnv(num_envs=num_envs, **kwargs)


def make_vector_bev(num_envs: int = 1, car: str = "bev-compact", **kwargs: Any) -> RegenBrakingVectorEnv:
    """vector_entry_point of RegenBrakingBEV-v0."""
    return RegenBrakingVectorEnv(num_envs=num_envs, car=car, **kwargs)
