"""The strategy interface shared by env rollouts, `regen evaluate` and the hardware runner."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class ControlSpec:
    """What a strategy may know about the car it controls (built by the env from its parameters).

    Arguments:
        observation_names: the observation vector's signal names, in order (regen_env.observation).
        n_motors: number of emulated motors; an action has one entry per motor.
        peak_wheel_torque_nm: (n_motors,) peak regen torque of each motor at the wheels; action 1.0 requests it.
        peak_regen_power_w: (n_motors,) each motor's power limit (field weakening bounds its torque by P / omega).
        wheel_radius_m: rolling radius of the motor-driven wheels.
        vehicle_mass_kg: the car's nominal mass.
        pedal_travel_max_m: full brake pedal travel.
        control_period_s: time between two actions.
    """

    observation_names: tuple[str, ...]
    n_motors: int
    peak_wheel_torque_nm: tuple[float, ...]
    peak_regen_power_w: tuple[float, ...]
    wheel_radius_m: float
    vehicle_mass_kg: float
    pedal_travel_max_m: float
    control_period_s: float

    def index(self, name: str) -> int:
        """Column of a named observation signal; KeyError naming the known signals otherwise."""
        try:
            return self.observation_names.index(name)
        except ValueError:
            raise KeyError(f"observation {name!r} is not in this env's observation; it has "
                           f"{list(self.observation_names)}") from None


@runtime_checkable
class Policy(Protocol):
    """A batched regen strategy.

    `bind(spec, n_envs)` once before use (returns self), `reset(mask)` at episode starts (mask: (n_envs,) bool,
    None = all), `act(obs)` maps (n_envs, n_obs) observations to (n_envs, n_motors) actions in [0, 1] of each
    motor's peak wheel torque.
    """

    name: str

    def bind(self, spec: ControlSpec, n_envs: int) -> Policy: ...

    def reset(self, mask: np.ndarray | None = None) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...
