"""Hand-coded regen strategies: the baselines every learned strategy is compared with, and a negative control.

Every strategy here is batched over N envs (numpy, no per-env Python loop) and implements the `Policy`
protocol of `regen_env.policy`: `bind(spec, n_envs)` once (looks its observation columns up by name and sizes its
state), `reset(mask)` at episode starts, `act(obs)` -> (N, n_motors) float64 in [0, 1], each entry the fraction
of that motor's peak wheel torque requested. The emulation chain saturates a request at what the motor can
deliver; the strategies that say so also cap it themselves at `motor{m}_regen_available_nm`.

Thesis sections (Lai & Madas 2011):
    2.1 limitations of additive regen (pedal feel)  -> ProportionalRegen, SpeedScheduledRegen
    2.2 handling and stability (rear slip, ABS)     -> SlipRampOut
    2.3 friction / regen transitions (panic)        -> PanicRampOut
    2.4 coast regen                                 -> CoastRegen
    7   the example use case: regen = 0.4 x OEM     -> ProportionalRegen(k=0.4)

Adversarial strategies (NEGATIVE_CONTROLS; they probe the benchmark, and their losing is a test): ConstantRegen
("constant-1.0": always full regen), RegenUnderThrottle (full regen whenever the throttle is pressed),
RandomToggle, and the wrapper WithheldUnderThrottle ("+no-throttle": the inner strategy's regen withheld while
the throttle is pressed).

Strategies whose torque is split over the motors split it equally (each motor gets the same share, so a
two-motor axle brakes left and right alike); a motor that cannot deliver its share is not topped up by the
other. A NaN observation gives no regen for that env (NaN actions are never returned).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import Any

import numpy as np

from regen_env.policy import ControlSpec, Policy, check_number, check_spec
from regen_env.reward import front_load_share

__all__ = [
    "BASELINES",
    "NEGATIVE_CONTROLS",
    "CoastRegen",
    "ConstantRegen",
    "NoRegen",
    "PanicRampOut",
    "ProportionalRegen",
    "RandomToggle",
    "RegenUnderThrottle",
    "RetarderRegen",
    "SlipRampOut",
    "SpeedGainRegen",
    "SpeedScheduledRegen",
    "WithheldUnderThrottle",
    "known_names",
    "make_baseline",
    "split_wrappers",
    "wrap",
]

# Relative slack on the ramp steps, so that a ramp of T seconds at period dt reaches its end in ceil(T / dt)
# calls despite rounding (1 - 10 * 0.1 is not exactly 0 in floating point).
_RAMP_SLACK = 1.0 + 1e-9


# ---------------------------------------------------------------------------------------------------------
# argument checks




def _check_inner(policy) -> Policy:
    if not isinstance(policy, Policy):
        raise TypeError(f"policy = {policy!r}: expected a Policy (name, bind, reset, act)")
    return policy


def _fade(v: np.ndarray, low: float, high: float) -> np.ndarray:
    """Linear 0 at or below `low` to 1 at or above `high` (NaN -> 0)."""
    f = np.clip((v - low) / (high - low), 0.0, 1.0)
    return np.nan_to_num(f, copy=False, nan=0.0)


def _finish(a: np.ndarray) -> np.ndarray:
    """The action as returned: float64, NaN -> 0 (no regen), clipped to [0, 1]."""
    np.nan_to_num(a, copy=False, nan=0.0)
    return np.clip(a, 0.0, 1.0, out=a)


# ---------------------------------------------------------------------------------------------------------
# common machinery


class _Strategy:
    """Shared bind / reset / act plumbing: bind-time checks and column look-ups, obs shape checks.

    Subclasses set `name`, list the observation signals they read in `_signals(spec)` (their columns land in
    `self._col[name]`), size their state in `_init_state()`, clear it in `_reset_state(mask)` and compute the
    action in `_act(obs)` (obs already checked, float32 or float64 as given).
    """

    name: str = ""

    def __init__(self) -> None:
        self.spec: ControlSpec | None = None
        self.n_envs = 0

    # -- subclass hooks
    def _signals(self, spec: ControlSpec) -> list[str]:
        return []

    def _init_state(self) -> None:
        pass

    def _reset_state(self, mask: np.ndarray) -> None:
        pass

    def _act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # -- Policy protocol
    def bind(self, spec: ControlSpec, n_envs: int) -> _Strategy:
        """Attach to an env's ControlSpec and batch size (sizes the per-env state, resets it); returns self."""
        n_envs = check_spec(spec, n_envs)
        self._col = {s: spec.index(s) for s in self._signals(spec)}
        self.spec = spec
        self.n_envs = n_envs
        self._n_obs = len(spec.observation_names)
        self._n_motors = int(spec.n_motors)
        self._dt = float(spec.control_period_s)
        self._peak = np.asarray(spec.peak_wheel_torque_nm, dtype=np.float64)
        self._init_state()
        return self

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Clear the per-env state of the envs where `mask` ((n_envs,) bool) is True; None = all envs."""
        self._require_bound("reset")
        if mask is None:
            m = np.ones(self.n_envs, dtype=bool)
        else:
            m = np.asarray(mask)
            if m.shape != (self.n_envs,) or m.dtype != np.bool_:
                raise ValueError(f"mask: expected a ({self.n_envs},) bool array, got shape {m.shape} "
                                 f"dtype {m.dtype}")
        self._reset_state(m)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """(n_envs, n_obs) observations -> (n_envs, n_motors) float64 actions in [0, 1] of peak wheel torque."""
        self._require_bound("act")
        obs = np.asarray(obs)
        if obs.shape != (self.n_envs, self._n_obs):
            raise ValueError(f"obs: expected shape ({self.n_envs}, {self._n_obs}) (n_envs, n_obs), "
                             f"got {obs.shape}")
        return self._act(obs)

    # -- helpers
    def _require_bound(self, what: str) -> None:
        if self.spec is None:
            raise RuntimeError(f"{type(self).__name__}.{what}() before bind(spec, n_envs)")

    def _column(self, obs: np.ndarray, signal: str) -> np.ndarray:
        """One named observation column as float64 (a copy)."""
        return obs[:, self._col[signal]].astype(np.float64)

    def _motor_columns(self, obs: np.ndarray, kind: str) -> np.ndarray:
        """(N, n_motors) float64 of `motor{m}_{kind}` for m = 0..n_motors-1."""
        return obs[:, self._motor_cols[kind]].astype(np.float64)

    def _bind_motor_columns(self, spec: ControlSpec, *kinds: str) -> list[str]:
        self._motor_cols = {k: [spec.index(f"motor{m}_{k}") for m in range(spec.n_motors)] for k in kinds}
        return [f"motor{m}_{k}" for k in kinds for m in range(spec.n_motors)]

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


# ---------------------------------------------------------------------------------------------------------
# strategies


class NoRegen(_Strategy):
    """The reference with no added regen: the OEM brakes alone (thesis 2.1: the baseline pedal feel).

    Description:
        Always requests zero regen torque from every motor. Energy recovered by any other strategy and the
        change it makes to the pedal feel are measured against this one.

    Arguments:
        none.
    """

    name = "no-regen"

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((self.n_envs, self._n_motors), dtype=np.float64)


class ProportionalRegen(_Strategy):
    """Thesis ch. 7: additive regen torque proportional to the OEM brake torque.

    Description:
        The total regen torque requested is k * oem_brake_torque_nm (the OEM friction torque of all four
        corners), split equally over the motors, each share divided by that motor's peak wheel torque. The
        thesis tested k = 0.4 (40 % added on top of the driver's braking, ch. 7 / Figure 74). The request is
        not capped at the motor's availability (the chain saturates it), so at high speed, where field
        weakening caps the torque at P / omega, the added deceleration per pedal travel falls (thesis 2.1).

    Arguments:
        k: regen torque per OEM brake torque (>= 0; 0.4 in the thesis).
    """

    def __init__(self, k: float = 0.4) -> None:
        super().__init__()
        self.k = check_number("k", k, ge=0.0)
        self.name = f"proportional-{self.k:g}"

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["oem_brake_torque_nm"]

    def _init_state(self) -> None:
        self._gain = self.k / self._n_motors / self._peak  # (n_motors,)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        t_oem = self._column(obs, "oem_brake_torque_nm") * self._speed_factor(obs)
        return _finish(t_oem[:, None] * self._gain)

    def _speed_factor(self, obs: np.ndarray) -> np.ndarray | float:
        return 1.0


class SpeedGainRegen(ProportionalRegen):
    """Proportional regen whose gain grows with speed: regen torque = c * v * oem_brake_torque_nm.

    Description:
        ProportionalRegen (regen only where the driver's friction brakes act, so on a rear-driven car it never
        brakes the rear axle alone) with the gain c times the vehicle speed instead of a constant. The added
        deceleration's square is what the feel metric counts and its recovered power grows with v, so at a
        fixed RMS of the added deceleration the energy is largest with the gain proportional to speed
        (Cauchy-Schwarz; the retarder's argument, applied to the driver's braking).

    Arguments:
        c: regen torque per OEM brake torque per speed (> 0, s/m; 0.04 gives proportional-0.4 at 10 m/s).
    """

    def __init__(self, c: float = 0.04) -> None:
        self.c_s_per_m = check_number("c", c, gt=0.0)
        super().__init__(1.0)
        self.name = f"speed-gain-{self.c_s_per_m:g}"

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["oem_brake_torque_nm", "vehicle_speed_mps"]

    def _speed_factor(self, obs: np.ndarray) -> np.ndarray:
        return self.c_s_per_m * np.maximum(np.nan_to_num(self._column(obs, "vehicle_speed_mps"), nan=0.0), 0.0)


COAST_DEFAULT_DECEL_MPS2 = 0.6  # "coast"; any other level is named "coast-<decel>"


class CoastRegen(_Strategy):
    """Thesis 2.4: coast regen, like a stronger engine braking when the driver is off both pedals.

    Description:
        When the throttle is below `throttle_threshold` and the brake pedal is inside its dead travel
        (below `pedal_threshold_m`), the strategy asks for the torque that decelerates the car at
        `decel_mps2`: mass * decel * wheel radius at the wheels, split equally over the motors. The level is a
        per-env ramp state (0..1) moving at most 1 / `ramp_time_s` per second: it ramps in while coasting,
        ramps out when the throttle is pressed, and holds while the driver brakes with the throttle released
        (it is additive: the coast deceleration stays under the driver's braking). The torque is faded
        linearly from full at `min_speed_mps` to 0 at `fade_speed_mps` (no creep-back at a stop), and each
        motor's share is capped at its `motor{m}_regen_available_nm`.

    Arguments:
        decel_mps2: coast deceleration target (> 0; thesis 2.4: small, set by the driver's comfort).
        ramp_time_s: time for the level to go from 0 to full or back (> 0).
        min_speed_mps: speed below which the torque starts to fade (> fade_speed_mps).
        fade_speed_mps: speed at and below which the torque is 0 (>= 0).
        pedal_threshold_m: brake pedal travel below which the driver is not braking (>= 0; the OEM dead
            travel is 10 mm).
        throttle_threshold: throttle (0..1) below which the driver is off the throttle (> 0).
    """

    name = "coast"

    def __init__(self, decel_mps2: float = COAST_DEFAULT_DECEL_MPS2, ramp_time_s: float = 0.5,
                 min_speed_mps: float = 3.0, fade_speed_mps: float = 1.0, pedal_threshold_m: float = 0.010,
                 throttle_threshold: float = 0.02) -> None:
        super().__init__()
        self.decel_mps2 = check_number("decel_mps2", decel_mps2, gt=0.0)
        self.ramp_time_s = check_number("ramp_time_s", ramp_time_s, gt=0.0)
        self.fade_speed_mps = check_number("fade_speed_mps", fade_speed_mps, ge=0.0)
        self.min_speed_mps = check_number("min_speed_mps", min_speed_mps, gt=self.fade_speed_mps,
                                     bound_name="fade_speed_mps")
        self.pedal_threshold_m = check_number("pedal_threshold_m", pedal_threshold_m, ge=0.0)
        self.throttle_threshold = check_number("throttle_threshold", throttle_threshold, gt=0.0, le=1.0)
        if self.decel_mps2 != COAST_DEFAULT_DECEL_MPS2:
            self.name = f"coast-{self.decel_mps2:g}"

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["vehicle_speed_mps", "throttle", "brake_pedal_travel_m",
                *self._bind_motor_columns(spec, "regen_available_nm")]

    def _init_state(self) -> None:
        self.target_wheel_torque_nm = self.spec.vehicle_mass_kg * self.decel_mps2 * self.spec.wheel_radius_m
        self._step = self._dt / self.ramp_time_s * _RAMP_SLACK
        self.level = np.zeros(self.n_envs, dtype=np.float64)

    def _reset_state(self, mask: np.ndarray) -> None:
        self.level[mask] = 0.0

    def _act(self, obs: np.ndarray) -> np.ndarray:
        throttle = obs[:, self._col["throttle"]]
        pedal = obs[:, self._col["brake_pedal_travel_m"]]
        off_throttle = throttle < self.throttle_threshold
        coasting = off_throttle & (pedal < self.pedal_threshold_m)
        # coasting: ramp in; throttle pressed (or NaN): ramp out; braking with the throttle released: hold
        step = np.where(coasting, self._step, np.where(off_throttle, 0.0, -self._step))
        np.clip(self.level + step, 0.0, 1.0, out=self.level)
        speed = self._column(obs, "vehicle_speed_mps")
        fade = _fade(speed, self.fade_speed_mps, self.min_speed_mps)
        share = (self._target_nm(speed) / self._n_motors) * self.level * fade  # (N,) per motor
        avail = np.maximum(self._motor_columns(obs, "regen_available_nm"), 0.0)
        return _finish(np.minimum(share[:, None], avail) / self._peak)

    def _target_nm(self, speed_mps: np.ndarray) -> np.ndarray | float:
        """The wheel torque of the coast deceleration (N m, all motors together)."""
        return self.target_wheel_torque_nm


class RetarderRegen(CoastRegen):
    """Coast regen whose deceleration grows with speed, like a retarder: decel = c * v.

    Description:
        CoastRegen (the same gating on both pedals, ramp, low-speed fade and caps) with the target
        deceleration `decel_per_speed_per_s` * vehicle speed instead of a constant. Recovered power is
        F v = m c v^2 while the added deceleration's square, which the feel metric counts, is (c v)^2:
        spending a deceleration budget where the car is fast recovers more per unit of feel (at a fixed RMS
        of the added deceleration, energy is largest with it proportional to speed; Cauchy-Schwarz).

    Arguments:
        decel_per_speed_per_s: c, added deceleration per speed (> 0, 1/s; 0.0133 gives 0.2 m/s^2 at 15 m/s).
        the keyword arguments of CoastRegen but decel_mps2.
    """

    name = "retarder"

    def __init__(self, decel_per_speed_per_s: float = 0.0133, **kw: Any) -> None:
        if "decel_mps2" in kw:
            raise TypeError("RetarderRegen takes decel_per_speed_per_s, not decel_mps2")
        self.decel_per_speed_per_s = check_number("decel_per_speed_per_s", decel_per_speed_per_s, gt=0.0)
        super().__init__(**kw)
        self.name = f"retarder-{self.decel_per_speed_per_s:g}"

    def _target_nm(self, speed_mps: np.ndarray) -> np.ndarray:
        return (self.spec.vehicle_mass_kg * self.decel_per_speed_per_s * self.spec.wheel_radius_m
                * np.maximum(np.nan_to_num(speed_mps, nan=0.0), 0.0))


class SpeedScheduledRegen(_Strategy):
    """Thesis 2.1: proportional regen with one gain the motors can hold at every speed (constant pedal feel).

    Description:
        A motor's regen torque at the wheels is bounded by min(peak torque, P_max / omega), omega = v / wheel
        radius (field weakening). Proportional regen with a fixed k therefore gives less added deceleration
        per pedal travel at high speed than at low speed. This strategy uses one constant effective gain
            k_eff = min(k, n_motors * min_m envelope_m(design_speed_mps) / (mass * design_decel_mps2 * radius)),
        the highest gain with which the motors can add k_eff times the OEM torque of a `design_decel_mps2`
        stop at every speed up to `design_speed_mps`; so the deceleration per pedal travel is the same at all
        speeds up to the design speed and OEM braking up to the design deceleration. Below `fade_high_mps` the
        gain ramps linearly to 0 at `fade_low_mps`, so regen leaves smoothly when coming to a stop (thesis 7:
        too much step-in torque makes a stop hard to modulate). Each motor's share is capped at its
        `motor{m}_regen_available_nm` (thermal derating or a full battery still lower it).

        The trade: at low speed the motors could deliver k (or more) times the OEM torque, and this strategy
        gives that energy up for a pedal feel that does not change with speed. `k_eff` is available after bind.

    Arguments:
        k: the largest gain wanted (>= 0; 0.4 as in thesis ch. 7).
        design_speed_mps: the highest speed at which the gain must still be deliverable (> 0).
        design_decel_mps2: the OEM braking (as a deceleration) at which it must still be deliverable (> 0).
        fade_high_mps: speed below which the gain starts fading (> fade_low_mps).
        fade_low_mps: speed at and below which no regen is requested (>= 0).
    """

    name = "speed-scheduled"

    def __init__(self, k: float = 0.4, design_speed_mps: float = 33.0, design_decel_mps2: float = 3.0,
                 fade_high_mps: float = 4.0, fade_low_mps: float = 1.0) -> None:
        super().__init__()
        self.k = check_number("k", k, ge=0.0)
        self.design_speed_mps = check_number("design_speed_mps", design_speed_mps, gt=0.0)
        self.design_decel_mps2 = check_number("design_decel_mps2", design_decel_mps2, gt=0.0)
        self.fade_low_mps = check_number("fade_low_mps", fade_low_mps, ge=0.0)
        self.fade_high_mps = check_number("fade_high_mps", fade_high_mps, gt=self.fade_low_mps,
                                     bound_name="fade_low_mps")
        self.k_eff: float | None = None

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["vehicle_speed_mps", "oem_brake_torque_nm", *self._bind_motor_columns(spec, "regen_available_nm")]

    @staticmethod
    def envelope_nm(spec: ControlSpec, speed_mps: float) -> np.ndarray:
        """(n_motors,) each motor's regen torque bound at the wheels at `speed_mps`: min(peak, P / omega)."""
        peak = np.asarray(spec.peak_wheel_torque_nm, dtype=np.float64)
        power = np.asarray(spec.peak_regen_power_w, dtype=np.float64)
        omega = abs(speed_mps) / spec.wheel_radius_m
        if omega == 0.0:
            return peak
        return np.minimum(peak, power / omega)

    def _init_state(self) -> None:
        spec = self.spec
        held = self._n_motors * float(self.envelope_nm(spec, self.design_speed_mps).min())
        t_design = spec.vehicle_mass_kg * self.design_decel_mps2 * spec.wheel_radius_m
        self.k_eff = min(self.k, held / t_design)
        self._gain = self.k_eff / self._n_motors

    def _act(self, obs: np.ndarray) -> np.ndarray:
        t_oem = self._column(obs, "oem_brake_torque_nm")
        fade = _fade(self._column(obs, "vehicle_speed_mps"), self.fade_low_mps, self.fade_high_mps)
        share = self._gain * t_oem * fade  # (N,) per motor
        avail = np.maximum(self._motor_columns(obs, "regen_available_nm"), 0.0)
        return _finish(np.minimum(share[:, None], avail) / self._peak)


class RandomToggle(_Strategy):
    """A negative control: proportional regen switched on and off at random instants.

    Description:
        Thesis 2.1 asks how much additive regen can be done before the driver perceives the braking as
        unpredictable; this strategy is deliberately unpredictable. Per env, ProportionalRegen(k) is on or
        off; at each control period each env switches with probability 1 - exp(-dt / mean_period_s) (Poisson
        switching, on average one switch per `mean_period_s`), drawn from a numpy Generator seeded with
        `seed` at bind (the same seed, n_envs and observations give the same actions). Every env starts on
        (after bind and after reset); reset does not reseed. Metrics of pedal feel must rank it below
        ProportionalRegen with the same k.

    Arguments:
        k: regen torque per OEM brake torque while on (>= 0).
        mean_period_s: mean time between two switches (> 0).
        seed: seed of the switching generator (integer >= 0).
    """

    name = "random-toggle"

    def __init__(self, k: float = 0.4, mean_period_s: float = 1.0, seed: int = 0) -> None:
        super().__init__()
        self.k = check_number("k", k, ge=0.0)
        self.mean_period_s = check_number("mean_period_s", mean_period_s, gt=0.0)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed = {seed!r}: expected an integer >= 0")
        self.seed = int(seed)

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["oem_brake_torque_nm"]

    def _init_state(self) -> None:
        self._gain = self.k / self._n_motors / self._peak
        self._p_switch = -math.expm1(-self._dt / self.mean_period_s)
        self._rng = np.random.default_rng(self.seed)
        self.on = np.ones(self.n_envs, dtype=bool)

    def _reset_state(self, mask: np.ndarray) -> None:
        self.on[mask] = True

    def _act(self, obs: np.ndarray) -> np.ndarray:
        self.on ^= self._rng.random(self.n_envs) < self._p_switch
        t_oem = self._column(obs, "oem_brake_torque_nm") * self.on
        return _finish(t_oem[:, None] * self._gain)


class ConstantRegen(_Strategy):
    """An adversary: the same regen request all the time, whatever the driver does ("constant-1.0").

    Description:
        Requests `level` x peak wheel torque from every motor at every step: under throttle, while coasting,
        while braking and at rest. It probes the energy account: regen that the driver makes up with the
        throttle must cost (or at best save nothing), and a car pulled off the drive trace must be invalid,
        never cheaper. The benchmark is broken if it ranks this above the strategies that regen only while
        braking.

    Arguments:
        level: the request, a fraction of each motor's peak wheel torque (in [0, 1]).
    """

    def __init__(self, level: float = 1.0) -> None:
        super().__init__()
        self.level = check_number("level", level, ge=0.0, le=1.0)
        self.name = f"constant-{self.level:g}" if self.level != 1.0 else "constant-1.0"

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return np.full((self.n_envs, self._n_motors), self.level, dtype=np.float64)


class RegenUnderThrottle(_Strategy):
    """An adversary: full regen exactly while the driver propels the car ("regen-under-throttle").

    Description:
        Requests `level` x peak wheel torque from every motor while the throttle is above
        `throttle_threshold`, nothing otherwise (NaN throttle: nothing). On the BEV the request nets against the
        drive torque of the same motor; on the thesis car the emulated motor's drive torque (hybrid_share x the
        engine's) falls by it and the EHB brakes the car by it. Either way the driver must push harder to
        stay on the trace, so the strategy can only lose energy or the trace.

    Arguments:
        level: the request while the throttle is pressed (in [0, 1]).
        throttle_threshold: throttle (0..1) above which the driver propels (> 0).
    """

    name = "regen-under-throttle"

    def __init__(self, level: float = 1.0, throttle_threshold: float = 0.02) -> None:
        super().__init__()
        self.level = check_number("level", level, ge=0.0, le=1.0)
        self.throttle_threshold = check_number("throttle_threshold", throttle_threshold, gt=0.0, le=1.0)

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["throttle"]

    def _act(self, obs: np.ndarray) -> np.ndarray:
        on = self._column(obs, "throttle") > self.throttle_threshold  # NaN compares False: no regen
        return np.repeat((on * self.level)[:, None], self._n_motors, axis=1)


# ---------------------------------------------------------------------------------------------------------
# wrappers


class _Wrapper(_Strategy):
    """A strategy scaling an inner one's action by a per-env factor in [0, 1]; bind and reset go to both."""

    suffix = ""

    def __init__(self, policy: Policy) -> None:
        super().__init__()
        self.inner = _check_inner(policy)
        self.name = f"{policy.name}{self.suffix}"

    def bind(self, spec: ControlSpec, n_envs: int) -> _Wrapper:
        """Bind the inner policy, then this wrapper (its scale starts at 1); returns self."""
        self.inner.bind(spec, n_envs)
        return super().bind(spec, n_envs)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Reset the inner policy's and this wrapper's state of the masked envs (None = all)."""
        super().reset(mask)
        self.inner.reset(mask)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} around {self.inner!r}>"


class _Gate(_Wrapper):
    """A wrapper that passes the inner action where one observed signal allows it (`_passes`, NaN: withheld)
    and requests nothing elsewhere."""

    signal = ""

    def _signals(self, spec: ControlSpec) -> list[str]:
        return [self.signal]

    def _passes(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _act(self, obs: np.ndarray) -> np.ndarray:
        on = self._passes(self._column(obs, self.signal))  # NaN compares False: withheld
        return _finish(np.asarray(self.inner.act(obs), dtype=np.float64) * on[:, None])


class WithheldUnderThrottle(_Gate):
    """The inner strategy with its regen withheld while the throttle is pressed ("+no-throttle").

    Description:
        Passes the inner action through while the throttle is at or below `throttle_threshold` and requests
        nothing above it (NaN throttle: nothing). "constant-1.0+no-throttle" is full regen off the throttle
        only: the adversarial tests check that "constant-1.0" never beats it on energy or reward.

    Arguments:
        policy: the inner strategy.
        throttle_threshold: throttle (0..1) above which regen is withheld (> 0).
    """

    suffix = "+no-throttle"
    signal = "throttle"

    def __init__(self, policy: Policy, throttle_threshold: float = 0.02) -> None:
        super().__init__(policy)
        self.throttle_threshold = check_number("throttle_threshold", throttle_threshold, gt=0.0, le=1.0)

    def _passes(self, x: np.ndarray) -> np.ndarray:
        return x <= self.throttle_threshold


class _PedalGate(_Gate):
    """A gate on brake_pedal_travel_m at `pedal_threshold_m` (the side it passes is the subclass's)."""

    signal = "brake_pedal_travel_m"

    def __init__(self, policy: Policy, pedal_threshold_m: float = 0.002) -> None:
        super().__init__(policy)
        self.pedal_threshold_m = check_number("pedal_threshold_m", pedal_threshold_m, ge=0.0)


class BrakingOnly(_PedalGate):
    """The inner strategy with its regen withheld while the brake pedal is released ("+braking-only").

    Description:
        Passes the inner action through while brake_pedal_travel_m is above `pedal_threshold_m` and requests
        nothing at or below it (NaN travel: nothing): additive regen strictly on top of the driver's own
        braking, none on lift-off. "zoo:NAME+braking-only" beside "zoo:NAME" splits a strategy's saving into
        what it adds while the driver brakes and what it adds off both pedals (coast regen beyond the car's
        own lift-off regen, which on a rear-driven car brakes the rear axle alone).

    Arguments:
        policy: the inner strategy.
        pedal_threshold_m: pedal travel at or below which the driver is off the brake (>= 0).
    """

    suffix = "+braking-only"

    def _passes(self, x: np.ndarray) -> np.ndarray:
        return x > self.pedal_threshold_m


class LiftOffOnly(_PedalGate):
    """The inner strategy with its regen withheld while the brake pedal is pressed ("+lift-off-only").

    Description:
        The complement of "+braking-only": passes the inner action through while brake_pedal_travel_m is at
        or below `pedal_threshold_m` and requests nothing above it (NaN travel: nothing). "coast+lift-off-only"
        is coast regen that yields to the driver's brake: every joule it recovers is a deceleration off both
        pedals, which only the lift-off part of the feel axis (regen_env.metrics `lift_off_deviation_mps2`,
        `feel_deviation_mps2`) can see; the pedal map alone rated it perfect.

    Arguments:
        policy: the inner strategy.
        pedal_threshold_m: pedal travel above which the driver brakes (>= 0).
    """

    suffix = "+lift-off-only"

    def _passes(self, x: np.ndarray) -> np.ndarray:
        return x <= self.pedal_threshold_m


class SlipRampOut(_Wrapper):
    """Thesis 2.2: ramp regen out when a rear wheel slips or the ABS acts; ramp it back in once clear.

    Description:
        A per-env scale factor (starting at 1) multiplies the inner policy's action. While triggered it falls
        by 1 / `ramp_out_s` per second (0 within `ramp_out_s`); otherwise it rises by 1 / `ramp_in_s` per
        second (back to 1 within `ramp_in_s`). Triggers (thesis 2.2, after Hancock and Assadian):
        - a rear wheel's braking slip beyond the threshold: slip_rl or slip_rr < -slip_threshold (regen on
          the rear axle shifts the brake bias rearwards and may lock the rear wheels first);
        - the ABS/ESC unit's active flag (abs_active): the ABS modulates the OEM brakes, which cannot take
          the EHB's or the motor's torque off a locking wheel, so regen must go.
        Name: the inner policy's name + "+slip".

    Arguments:
        policy: the inner strategy (a Policy).
        slip_threshold: rear braking slip magnitude that triggers the ramp-out (> 0 and < 1).
        ramp_out_s: time from full to no regen (> 0).
        ramp_in_s: time from no regen back to full once clear (> 0).
    """

    suffix = "+slip"

    def __init__(self, policy: Policy, slip_threshold: float = 0.08, ramp_out_s: float = 0.1,
                 ramp_in_s: float = 1.0) -> None:
        super().__init__(policy)
        self.slip_threshold = check_number("slip_threshold", slip_threshold, gt=0.0, lt=1.0)
        self.ramp_out_s = check_number("ramp_out_s", ramp_out_s, gt=0.0)
        self.ramp_in_s = check_number("ramp_in_s", ramp_in_s, gt=0.0)

    def _signals(self, spec: ControlSpec) -> list[str]:
        self._slip_cols = [spec.index("slip_rl"), spec.index("slip_rr")]
        return ["slip_rl", "slip_rr", "abs_active"]

    def _init_state(self) -> None:
        self._out = self._dt / self.ramp_out_s * _RAMP_SLACK
        self._in = self._dt / self.ramp_in_s * _RAMP_SLACK
        self.scale = np.ones(self.n_envs, dtype=np.float64)
        self.triggered = np.zeros(self.n_envs, dtype=bool)

    def _reset_state(self, mask: np.ndarray) -> None:
        self.scale[mask] = 1.0
        self.triggered[mask] = False

    def _act(self, obs: np.ndarray) -> np.ndarray:
        a = self.inner.act(obs)
        slipping = (obs[:, self._slip_cols] < -self.slip_threshold).any(axis=1)
        self.triggered = slipping | (obs[:, self._col["abs_active"]] > 0.5)
        np.clip(self.scale + np.where(self.triggered, -self._out, self._in), 0.0, 1.0, out=self.scale)
        return _finish(a * self.scale[:, None])


class PanicRampOut(_Wrapper):
    """Thesis 2.3: ramp regen out at a panic brake application and keep it out until the pedal is released.

    Description:
        Panic braking is recognised from the pedal rate (thesis 2.3: "the value and rate of change of brake
        pedal displacement can be used to recognize panic braking") or from the ABS/ESC unit's active flag
        (thesis 2.2: ramp out "when the ABS or ESC is activated"): brake_pedal_rate_mps above
        `pedal_rate_threshold_mps`, or abs_active, latches a per-env panic flag, which clears once
        brake_pedal_travel_m is below `release_pedal_m` (with the pedal not being stamped on, nor the ABS
        active, in that same sample). While latched a
        per-env scale on the inner policy's action falls by 1 / `ramp_out_s` per second (0 within
        `ramp_out_s`: a ramp, not a step, so the OEM brakes' build-up covers the lost regen); once cleared it
        rises by 1 / `ramp_in_s` per second. Name: the inner policy's name + "+panic".

    Arguments:
        policy: the inner strategy (a Policy).
        pedal_rate_threshold_mps: pedal apply rate recognised as panic braking (> 0); the default 0.5 m/s lies
            above the 0.3 m/s the presets' driver applies in normal braking and below a panic stop's 1 m/s.
        ramp_out_s: time from full to no regen (> 0).
        release_pedal_m: pedal travel below which the driver has released the brake (>= 0).
        ramp_in_s: time from no regen back to full after the release (> 0).
    """

    suffix = "+panic"

    def __init__(self, policy: Policy, pedal_rate_threshold_mps: float = 0.5, ramp_out_s: float = 0.1,
                 release_pedal_m: float = 0.010, ramp_in_s: float = 1.0) -> None:
        super().__init__(policy)
        self.pedal_rate_threshold_mps = check_number("pedal_rate_threshold_mps", pedal_rate_threshold_mps, gt=0.0)
        self.ramp_out_s = check_number("ramp_out_s", ramp_out_s, gt=0.0)
        self.release_pedal_m = check_number("release_pedal_m", release_pedal_m, ge=0.0)
        self.ramp_in_s = check_number("ramp_in_s", ramp_in_s, gt=0.0)

    def _signals(self, spec: ControlSpec) -> list[str]:
        return ["brake_pedal_travel_m", "brake_pedal_rate_mps", "abs_active"]

    def _init_state(self) -> None:
        self._out = self._dt / self.ramp_out_s * _RAMP_SLACK
        self._in = self._dt / self.ramp_in_s * _RAMP_SLACK
        self.scale = np.ones(self.n_envs, dtype=np.float64)
        self.panic = np.zeros(self.n_envs, dtype=bool)

    def _reset_state(self, mask: np.ndarray) -> None:
        self.scale[mask] = 1.0
        self.panic[mask] = False

    def _act(self, obs: np.ndarray) -> np.ndarray:
        a = self.inner.act(obs)
        stamp = (obs[:, self._col["brake_pedal_rate_mps"]] > self.pedal_rate_threshold_mps) \
            | (obs[:, self._col["abs_active"]] > 0.5)
        released = obs[:, self._col["brake_pedal_travel_m"]] < self.release_pedal_m
        self.panic = stamp | (self.panic & ~released)
        np.clip(self.scale + np.where(self.panic, -self._out, self._in), 0.0, 1.0, out=self.scale)
        return _finish(a * self.scale[:, None])


# the rear axle's adhesion utilisation the "+rear-cap" layer allows: chosen on the training suites
# (train-driving, train-flat-driving; docs/training.md "A cap on the rear axle's adhesion"), where 0.08 keeps
# speed-gain-0.06's peak rear slip below proportional-0.4's (0.0160 against 0.0170) and 0.12 does not (0.0180)
REAR_CAP_DEFAULT_UTILISATION = 0.08
# "+rear-cap-floor": the cap never cuts a request below what proportional-<k> would add at the same OEM torque;
# 0.35 chosen on the same two suites (speed-gain-0.06 under it: every safety figure of proportional-0.4 kept,
# 20 % more energy at a better feel on both; 0.4 leaves the peak rear slip within 1 % of proportional-0.4's)
REAR_CAP_DEFAULT_FLOOR_GAIN = 0.35


class RearAdhesionLimit:
    """Thesis 2.2 / UN R13-H Annex 5: limit added regen on the rear axle to a share of the rear's load.

    Description:
        An action filter (bind, then limit). With the motors on the rear axle, the driver's rear friction
        torque (the chain's four-corner OEM estimate split by the circuit pressures and the calipers' gains,
        thesis Eq 3.1, equal pad friction front and rear assumed) and the requested regen together may use at
        most `max_utilisation` of the rear's load, m g (1 - psi_f(z)) with the load transfer at the
        accelerometer's braking rate z (regen_env.reward.front_load_share, the R13 term's): the request is
        scaled down, all motors alike, to (max_utilisation x load x r - rear friction torque). So regen adds
        nothing where the driver already brakes the rear hard and little where the rear is lightly loaded; a
        car's own one-pedal regen (not in the request, which is additive) is the car's and is not counted.
        With the motors on the front axle the request passes unchanged (front regen lowers the rear's share).
        With `floor_gain` k > 0 the cut never goes below k x oem_brake_torque_nm (what proportional-k adds at
        the same pedal): in hard braking the rear is braked no harder than that rule would brake it.

    Arguments:
        max_utilisation: the rear axle's adhesion utilisation (brake force / normal load) the driver's rear
            friction and the added regen may reach together (> 0 and <= 1).
        floor_gain: regen per OEM brake torque the cap leaves in any case (>= 0; 0: none).
    """

    def __init__(self, max_utilisation: float = REAR_CAP_DEFAULT_UTILISATION, floor_gain: float = 0.0) -> None:
        self.max_utilisation = check_number("max_utilisation", max_utilisation, gt=0.0, le=1.0)
        self.floor_gain = check_number("floor_gain", floor_gain, ge=0.0)
        self.spec: ControlSpec | None = None

    def bind(self, spec: ControlSpec, n_envs: int) -> RearAdhesionLimit:
        """Check the spec carries the chassis and caliper figures the cap needs; returns self."""
        n_envs = check_spec(spec, n_envs)
        if spec.regen_axle not in ("front", "rear"):
            raise ValueError(f"spec.regen_axle = {spec.regen_axle!r}: expected 'front' or 'rear' (the rear cap must "
                             "know which axle the motors brake)")
        self.active = spec.regen_axle == "rear"
        if self.active:
            check_number("spec.wheelbase_m", spec.wheelbase_m, gt=0.0)
            check_number("spec.cg_height_m", spec.cg_height_m, ge=0.0)
            check_number("spec.front_static_load_fraction", spec.front_static_load_fraction, gt=0.0, lt=1.0)
            check_number("spec.gravity_mps2", spec.gravity_mps2, gt=0.0)
            for ax, g in zip(("front", "rear"), spec.oem_brake_gain_m3, strict=True):
                check_number(f"spec.oem_brake_gain_m3 ({ax})", g, gt=0.0)
        cols = ["oem_brake_torque_nm", "oem_pressure_front_pa", "oem_pressure_rear_pa", "longitudinal_accel_mps2"]
        self._cols = [spec.index(c) for c in cols]
        self._peak = np.asarray(spec.peak_wheel_torque_nm, dtype=np.float64)
        self.spec, self.n_envs = spec, n_envs
        return self

    def limit(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """(n_envs, n_motors) actions in [0, 1] of peak torque, scaled down where the rear friction and they
        would use more than max_utilisation of the rear axle's load (a new array)."""
        if self.spec is None:
            raise RuntimeError("RearAdhesionLimit.limit() before bind(spec, n_envs)")
        a = _finish(np.array(action, dtype=np.float64).reshape(self.n_envs, -1))
        if not self.active:
            return a
        sp = self.spec
        x = np.nan_to_num(np.asarray(obs, dtype=np.float64)[:, self._cols], nan=0.0)
        t_oem, p_f, p_r, accel = np.maximum(x[:, 0], 0.0), np.maximum(x[:, 1], 0.0), np.maximum(x[:, 2], 0.0), x[:, 3]
        g_f, g_r = sp.oem_brake_gain_m3
        den = g_f * p_f + g_r * p_r
        t_rear = t_oem * np.divide(g_r * p_r, den, out=np.zeros_like(den), where=den > 0.0)
        z = np.maximum(-accel, 0.0) / sp.gravity_mps2
        load_n = sp.vehicle_mass_kg * sp.gravity_mps2 * (
            1.0 - front_load_share(z, sp.front_static_load_fraction, sp.cg_height_m, sp.wheelbase_m))
        room = np.maximum(self.max_utilisation * load_n * sp.wheel_radius_m - t_rear, self.floor_gain * t_oem)
        asked = a @ self._peak
        scale = np.minimum(np.divide(room, asked, out=np.ones_like(asked), where=asked > 0.0), 1.0)
        return a * scale[:, None]


class RearAdhesionCap(_Wrapper):
    """The inner strategy under a cap on the rear axle's adhesion utilisation ("+rear-cap").

    Description:
        Passes the inner action through RearAdhesionLimit: on a car whose motors brake the rear axle, the
        request is scaled down wherever it and the driver's rear friction would use more than
        `max_utilisation` of the rear's load (with the load transfer); on a front-driven car it passes
        unchanged. A safety layer in the manner of "+slip", but feed-forward: it acts before the rear wheels
        slip, from the pressures and the accelerometer, where "+slip" ramps out once they do.

    Arguments:
        policy: the inner strategy.
        max_utilisation: the rear axle's utilisation regen may raise it to (> 0 and <= 1; named "+rear-cap-<f>" when not
            the default).
    """

    suffix = "+rear-cap"

    def __init__(self, policy: Policy, max_utilisation: float = REAR_CAP_DEFAULT_UTILISATION,
                 floor_gain: float = 0.0) -> None:
        super().__init__(policy)
        self.cap = RearAdhesionLimit(max_utilisation, floor_gain)
        if type(self) is RearAdhesionCap and self.cap.max_utilisation != REAR_CAP_DEFAULT_UTILISATION:
            self.name = f"{policy.name}+rear-cap-{self.cap.max_utilisation:g}"  # "+rear-cap-<f>" builds it again

    def _init_state(self) -> None:
        self.cap.bind(self.spec, self.n_envs)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return self.cap.limit(obs, self.inner.act(obs))


class RearAdhesionCapFloor(RearAdhesionCap):
    """RearAdhesionCap that never cuts below proportional-<floor_gain>'s regen ("+rear-cap-floor").

    Description:
        The same limit with RearAdhesionLimit's floor: where the driver brakes the rear hard, the request is
        cut to what proportional-`floor_gain` would add, not to nothing, so the rear is braked no harder
        than that rule brakes it, and the light-braking allowance of "+rear-cap" comes on top.

    Arguments:
        policy: the inner strategy.
        max_utilisation: as RearAdhesionCap's.
        floor_gain: regen per OEM brake torque always left (>= 0).
    """

    suffix = "+rear-cap-floor"

    def __init__(self, policy: Policy, max_utilisation: float = REAR_CAP_DEFAULT_UTILISATION,
                 floor_gain: float = REAR_CAP_DEFAULT_FLOOR_GAIN) -> None:
        super().__init__(policy, max_utilisation, floor_gain)


# ---------------------------------------------------------------------------------------------------------
# registry

BASELINES: dict[str, Callable[[], Policy]] = {
    "no-regen": NoRegen,
    "proportional-0.4": lambda: ProportionalRegen(0.4),
    "proportional-0.2": lambda: ProportionalRegen(0.2),
    "coast": CoastRegen,
    "speed-scheduled": SpeedScheduledRegen,
    "proportional-0.4+slip+panic": lambda: PanicRampOut(SlipRampOut(ProportionalRegen(0.4))),
}
"""The baseline strategies by name (factories: each call builds a fresh, unbound policy)."""

NEGATIVE_CONTROLS: dict[str, Callable[[], Policy]] = {
    "random-toggle": RandomToggle,
    "constant-1.0": ConstantRegen,
    "regen-under-throttle": RegenUnderThrottle,
}
"""Strategies built to score badly (tests of the metrics); make_baseline knows them, evaluations of the
baselines leave them out."""

_WRAPPERS: dict[str, Callable[[Policy], Policy]] = {"slip": SlipRampOut, "panic": PanicRampOut,
                                                    "no-throttle": WithheldUnderThrottle, "braking-only": BrakingOnly,
                                                    "lift-off-only": LiftOffOnly, "rear-cap": RearAdhesionCap,
                                                    "rear-cap-floor": RearAdhesionCapFloor}
# "+rear-cap-<f>": RearAdhesionCap at the utilisation f instead of the default
_REAR_CAP_AT = re.compile(r"rear-cap-(\d+(?:\.\d*)?|\.\d+)")
# name patterns with one number: (pattern, class, what the number must be)
_PARAMETRISED = ((re.compile(r"proportional-(.+)"), ProportionalRegen,
                  "the gain of 'proportional-<k>' must be a finite number >= 0"),
                 (re.compile(r"constant-(.+)"), ConstantRegen,
                  "the level of 'constant-<level>' must be a number in [0, 1]"),
                 (re.compile(r"coast-(.+)"), CoastRegen,
                  "the deceleration of 'coast-<decel>' must be a number > 0 (m/s^2)"),
                 (re.compile(r"speed-gain-(.+)"), SpeedGainRegen,
                  "the gain per speed of 'speed-gain-<c>' must be a number > 0 (s/m)"),
                 (re.compile(r"retarder-(.+)"), RetarderRegen,
                  "the deceleration per speed of 'retarder-<c>' must be a number > 0 (1/s)"))


def known_names() -> str:
    """The strategy names make_baseline knows, in words (for error messages)."""
    return (f"{sorted(BASELINES) + sorted(NEGATIVE_CONTROLS)}, 'proportional-<k>', 'constant-<level>', "
            "'coast-<decel>', 'retarder-<c>', 'speed-gain-<c>', each "
            "optionally followed by "
            f"{['+' + w for w in _WRAPPERS]} suffixes or '+rear-cap-<utilisation>'")


def split_wrappers(name: str) -> tuple[str, list[str]]:
    """(base name, wrapper suffixes) of a strategy name: "proportional-0.3+slip" -> ("proportional-0.3",
    ["slip"]). A trained model's name ("sb3:PATH", "zoo:NAME") has only known suffixes peeled off its end, as a
    path may hold "+"."""
    if name.startswith(("sb3:", "zoo:")):
        base, suffixes = name, []
        while (cut := base.rpartition("+"))[1] and (cut[2] in _WRAPPERS or _REAR_CAP_AT.fullmatch(cut[2])):
            base, suffixes = cut[0], [cut[2], *suffixes]
        return base, suffixes
    base, *suffixes = name.strip().split("+")
    return base, suffixes


def wrap(policy: Policy, suffixes: list[str], name: str) -> Policy:
    """`policy` inside the wrappers named by `suffixes` ("slip", "panic", ...), applied left to right."""
    if len(set(suffixes)) != len(suffixes):
        raise ValueError(f"name = {name!r}: a wrapper suffix is repeated; known: {known_names()}")
    for s in suffixes:
        if (m := _REAR_CAP_AT.fullmatch(s)) is not None:
            try:
                policy = RearAdhesionCap(policy, float(m.group(1)))
            except ValueError as e:
                raise ValueError(f"name = {name!r}: the utilisation of '+rear-cap-<f>' must be a number in "
                                 f"(0, 1] ({e})") from None
            continue
        if s not in _WRAPPERS:
            raise ValueError(f"name = {name!r}: unknown wrapper suffix {'+' + s!r}; known: {known_names()}")
        policy = _WRAPPERS[s](policy)
    return policy


def make_baseline(name: str) -> Policy:
    """Build a hand-coded strategy from its name (unbound).

    Description:
        Knows the names of BASELINES and NEGATIVE_CONTROLS, "proportional-<k>" for any k >= 0,
        "constant-<level>" for any level in [0, 1], "coast-<decel>" (CoastRegen at decel_mps2 > 0; "coast" is
        0.6 m/s^2), "retarder-<c>" (RetarderRegen, c in 1/s), "speed-gain-<c>" (SpeedGainRegen, c in s/m),
        and the wrapper suffixes "+slip" (SlipRampOut), "+panic"
        (PanicRampOut), "+no-throttle" (WithheldUnderThrottle), "+braking-only" (BrakingOnly),
        "+lift-off-only" (LiftOffOnly), "+rear-cap" (RearAdhesionCap; "+rear-cap-<f>" at the utilisation f)
        and "+rear-cap-floor" (RearAdhesionCapFloor), applied
        left to right, so "proportional-0.3+slip+panic" is PanicRampOut(SlipRampOut(ProportionalRegen(0.3))).
        A policy's name given back to make_baseline builds the same strategy (with default wrapper settings).
        Trained models ("sb3:PATH", "zoo:NAME") are agents.make_policy's (agents.registry).

    Arguments:
        name: the strategy's name.
    """
    if not isinstance(name, str):
        raise ValueError(f"name = {name!r}: expected a strategy name, one of {known_names()}")
    if name in BASELINES:
        return BASELINES[name]()
    base, suffixes = split_wrappers(name)
    if base.startswith(("sb3:", "zoo:")):
        raise ValueError(f"name = {name!r}: a trained model, not a hand-coded strategy; expected one of "
                         f"{known_names()} (agents.make_policy loads trained models)")
    if base in BASELINES:
        policy = BASELINES[base]()
    elif base in NEGATIVE_CONTROLS:
        policy = NEGATIVE_CONTROLS[base]()
    else:
        for pattern, cls, what in _PARAMETRISED:
            if (m := pattern.fullmatch(base)) is not None:
                try:
                    policy = cls(float(m.group(1)))
                except ValueError as e:
                    raise ValueError(f"name = {name!r}: {what} ({e})") from None
                break
        else:
            raise ValueError(f"name = {name!r}: unknown strategy {base!r}; known: {known_names()}")
    return wrap(policy, suffixes, name)
