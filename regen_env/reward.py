"""Reward per control period: energy term - pedal-feel term - safety term, and the reference pedal map.

Each term is an integral over the period, so an episode's return does not depend on the control period.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numba as nb
import numpy as np

from vehicle import kernels as K

TERMS = ("energy", "pedal_feel", "safety")


@dataclass(frozen=True)
class RewardWeights:
    """Weights and thresholds of the reward (thesis 2.1-2.3: energy against pedal feel and stability).

    Arguments:
        energy_per_kj: reward per kJ of net energy into the traction battery (charge minus discharge).
        decel_error_per_mps2_sq_s: cost per (m/s^2)^2 s of deceleration off the reference pedal map while braking.
        jerk_per_mps3_sq_s: cost per (m/s^3)^2 s of jerk (change of acceleration over the control period).
        slip_per_s: cost per second and unit of rear braking slip beyond slip_threshold.
        slip_threshold: rear braking slip above which the safety term counts (thesis 2.2).
        braking_pedal_min_m: pedal travel above which the driver brakes (past the OEM dead travel).
        reference_gain: the reference map is this times the car's own OEM pedal-to-deceleration map.
    """

    energy_per_kj: float = 1.0
    decel_error_per_mps2_sq_s: float = 2.0
    jerk_per_mps3_sq_s: float = 0.05
    slip_per_s: float = 100.0
    slip_threshold: float = 0.10  # the metrics' time-above-threshold uses the same
    braking_pedal_min_m: float = 0.012
    reference_gain: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {f.name} = {v!r}: expected a finite number >= 0")
        if not 0 < self.slip_threshold < 1:
            raise ValueError(f"reward weight slip_threshold = {self.slip_threshold!r}: expected 0 < value < 1")

    def as_array(self) -> np.ndarray:
        return np.array(list(asdict(self).values()), dtype=np.float64)

    @classmethod
    def from_mapping(cls, values: dict | None) -> RewardWeights:
        """From a dict of some of the fields (unknown names are refused, naming the known ones)."""
        values = dict(values or {})
        known = {f.name for f in fields(cls)}
        bad = sorted(set(values) - known)
        if bad:
            raise ValueError(f"reward weights: unknown name(s) {bad}; expected some of {sorted(known)}")
        return cls(**values)


@nb.njit(cache=True, inline="always")
def reference_decel(pedal_m, throttle, v, grade, gain, kp, pedal_x, pedal_y):
    """Deceleration (m/s^2) the car gives without additive regen: `gain` x the OEM pedal map (pedal map ->
    front pressure x the driver's nominal decel per pressure, thesis 3.2.1), the BEV's own lift-off regen,
    rolling resistance, drag and grade (engine braking of the engine car is not modelled here)."""
    cos_th = 1.0 / math.sqrt(1.0 + grade * grade)
    d = gain * kp.nominal_gain * K.interp_table(pedal_m, pedal_x, pedal_y)
    if kp.prop_kind == K.PROP_MOTOR:
        d += (1.0 - throttle) * kp.lift_decel * min(abs(v) / kp.fade_v, 1.0)
    d += kp.c_roll * kp.g * cos_th + kp.half_rho_cda * v * abs(v) / kp.mass + kp.g * grade * cos_th
    return d


@nb.njit(cache=True)
def reference_decel_trace(pedal_m, throttle, v, grade, gain, kp, pedal_x, pedal_y):
    """reference_decel over arrays of one env (kp: its kernel record)."""
    out = np.empty(pedal_m.shape[0])
    for k in range(out.shape[0]):
        out[k] = reference_decel(pedal_m[k], throttle[k], v[k], grade[k], gain, kp, pedal_x, pedal_y)
    return out


@nb.njit(cache=True, inline="always")
def net_battery_energy_j(st, cs, bev):
    """Net energy into the traction battery since reset: the plant's battery (BEV) or the emulated one."""
    if bev:
        return -st.energy_j[K.E_BATT_TERMINAL]
    return cs.acc_j[K.A_BATTERY_IN] - cs.acc_j[K.A_BATTERY_OUT]


@nb.njit(cache=True, inline="always")
def reward_env(i, state, kp, cs, bev, w, period_s, sc_row, sc_grade, sc_dt, sc_len, pedal_x, pedal_y, prev_e,
               prev_a, terms, reward):
    """Env i: terms[i] = (energy, pedal_feel >= 0, safety >= 0), reward[i] = energy - pedal_feel - safety."""
    st = state[i]
    e = net_battery_energy_j(st, cs[i], bev)
    r_energy = w[0] * (e - prev_e[i]) / 1000.0
    prev_e[i] = e
    a = st.a
    jerk = (a - prev_a[i]) / period_s
    prev_a[i] = a
    feel = w[2] * jerk * jerk * period_s
    if st.pedal > w[5]:
        row = sc_row[i]
        grade = K.sample(sc_grade, row, st.t, sc_dt[row], sc_len[row])
        err = -a - reference_decel(st.pedal, st.throttle, st.v, grade, w[6], kp[i], pedal_x, pedal_y)
        feel += w[1] * err * err * period_s
    s_rear = max(-st.slip[2], -st.slip[3], 0.0)
    safety = w[3] * max(s_rear - w[4], 0.0) * period_s
    terms[i, 0] = r_energy
    terms[i, 1] = feel
    terms[i, 2] = safety
    reward[i] = r_energy - feel - safety
