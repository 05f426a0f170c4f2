"""The strategy interface shared by env rollouts, `regen evaluate` and the hardware runner."""

from __future__ import annotations

import math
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
        car: the car's preset name (PlantParams.name; "" where unknown): a trained model checks it.
        regen_axle: the axle the motors brake, "front" or "rear" ("" where unknown).
        cg_height_m, wheelbase_m, front_static_load_fraction: the chassis' load transfer (0 where unknown).
        oem_brake_gain_m3: (front, rear) OEM brake torque per caliper pressure per unit pad friction of one
            wheel (thesis Eq 3.1: pistons x piston area x 2 pads x effective radius; (0, 0) where unknown).
        gravity_mps2: gravitational acceleration.
    """

    observation_names: tuple[str, ...]
    n_motors: int
    peak_wheel_torque_nm: tuple[float, ...]
    peak_regen_power_w: tuple[float, ...]
    wheel_radius_m: float
    vehicle_mass_kg: float
    pedal_travel_max_m: float
    control_period_s: float
    car: str = ""
    regen_axle: str = ""
    cg_height_m: float = 0.0
    wheelbase_m: float = 0.0
    front_static_load_fraction: float = 0.0
    oem_brake_gain_m3: tuple[float, float] = (0.0, 0.0)
    gravity_mps2: float = 9.81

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


def check_number(name: str, value, *, gt: float | None = None, ge: float | None = None, le: float | None = None,
                 lt: float | None = None, bound_name: str | None = None) -> float:
    """`value` as a finite float within the stated bounds; ValueError naming the argument otherwise.

    `bound_name` names the argument a bound comes from, in the message ("> fade_speed_mps (1)").
    """
    parts = []
    if gt is not None:
        parts.append(f"> {bound_name} ({gt:g})" if bound_name else f"> {gt:g}")
    if ge is not None:
        parts.append(f">= {ge:g}")
    if lt is not None:
        parts.append(f"< {lt:g}")
    if le is not None:
        parts.append(f"<= {le:g}")
    expected = "a finite number" + (" " + " and ".join(parts) if parts else "")
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"{name} = {value!r}: expected {expected}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: expected {expected}") from None
    ok = math.isfinite(x)
    ok = ok and (gt is None or x > gt) and (ge is None or x >= ge)
    ok = ok and (lt is None or x < lt) and (le is None or x <= le)
    if not ok:
        raise ValueError(f"{name} = {value!r}: expected {expected}")
    return x


def check_spec(spec: ControlSpec, n_envs) -> int:
    """Refuse a spec or batch size no strategy here can work with; returns n_envs as an int."""
    if not isinstance(spec, ControlSpec):
        raise TypeError(f"spec = {spec!r}: expected a regen_env.policy.ControlSpec")
    if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
        raise ValueError(f"n_envs = {n_envs!r}: expected an integer >= 1")
    if isinstance(spec.n_motors, bool) or not isinstance(spec.n_motors, int | np.integer) or spec.n_motors < 1:
        raise ValueError(f"spec.n_motors = {spec.n_motors!r}: expected an integer >= 1")
    for field in ("peak_wheel_torque_nm", "peak_regen_power_w"):
        values = getattr(spec, field)
        if len(values) != spec.n_motors:
            raise ValueError(f"spec.{field} = {values!r}: expected {spec.n_motors} values (one per motor)")
    for m, t in enumerate(spec.peak_wheel_torque_nm):
        check_number(f"spec.peak_wheel_torque_nm[{m}]", t, gt=0.0)
    for m, p in enumerate(spec.peak_regen_power_w):
        check_number(f"spec.peak_regen_power_w[{m}]", p, ge=0.0)
    check_number("spec.wheel_radius_m", spec.wheel_radius_m, gt=0.0)
    check_number("spec.vehicle_mass_kg", spec.vehicle_mass_kg, gt=0.0)
    check_number("spec.control_period_s", spec.control_period_s, gt=0.0)
    return int(n_envs)
