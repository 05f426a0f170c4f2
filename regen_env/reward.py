"""Reward per control period, the emulated car's energy account, the drive-trace tolerance and the pedal map.

Every term is an integral over the control period of a rate (per second), so an episode's return does not
depend on the control period, and each term's episode sum is a metric that regen_env.metrics reports from the
same signals: energy: -energy_per_kj x the account's consumed energy (`energy_kwh`); pedal feel:
decel_error_per_mps2_sq_s x `decel_error_sq_s` + jerk_per_mps3_sq_s x `jerk_sq_s`; safety: slip_per_s x
`rear_slip_excess_s` + rear_adhesion_per_s x `rear_adhesion_excess_s`; trace: trace_per_s x `trace_violation_s`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numba as nb
import numpy as np

from vehicle import kernels as K

TERMS = ("energy", "pedal_feel", "safety", "trace")

# drive-trace tolerance of type approval (UN GTR 15 / WLTP, 2.6.8.3.1.2): the speed must stay within 2 km/h of
# the highest (above) and lowest (below) point of the trace within +-1 s
TRACE_SPEED_TOLERANCE_MPS = 2.0 / 3.6
TRACE_TIME_TOLERANCE_S = 1.0
# jerk is the change of acceleration over this window (or the control period, if longer), so its scale does
# not grow as the control period shrinks (a step in acceleration would otherwise cost 1/period)
JERK_WINDOW_S = 0.1
# braking distribution of type approval (UN R13-H Annex 5, 3.1.1, category M1): for braking rates z between 0.15
# and 0.8 the rear axle's adhesion utilisation curve shall not lie above the front axle's
R13_Z_MIN, R13_Z_MAX = 0.15, 0.8
# throttle (0..1) at or below which the driver is off it (the +no-throttle gate's): with the brake pedal
# released too, the car coasts, and the feel term compares its deceleration with the car's own lift-off
LIFT_OFF_THROTTLE_MAX = 0.02


@dataclass(frozen=True)
class RewardWeights:
    """Weights and thresholds of the reward (thesis 2.1-2.3: energy against pedal feel and stability).

    Arguments:
        energy_per_kj: cost per kJ the emulated car's energy account consumes (regen_env.reward
            .consumed_energy_j: battery out - in, unserved draws, booked propulsion); a net charge earns it.
        decel_error_per_mps2_sq_s: cost per (m/s^2)^2 s of deceleration off the reference map (the car's own)
            while braking or coasting (throttle at most LIFT_OFF_THROTTLE_MAX): regen added off both pedals is
            a lift-off the driver does not know, and without it coast regen released at the brake pedal was
            free energy at a perfect pedal feel.
        jerk_per_mps3_sq_s: cost per (m/s^3)^2 s of jerk (change of acceleration over JERK_WINDOW_S).
        slip_per_s: cost per second and unit of rear braking slip beyond slip_threshold.
        trace_per_s: cost per second outside the drive-trace tolerance (TRACE_SPEED_TOLERANCE_MPS,
            TRACE_TIME_TOLERANCE_S); the default, 100, outweighs the ~60 kJ/s the car could save by not driving.
        slip_threshold: rear braking slip above which the safety term counts (thesis 2.2).
        braking_pedal_min_m: pedal travel above which the driver brakes (past the OEM dead travel).
        reference_gain: the reference map is this times the car's own OEM pedal-to-deceleration map.
        feel_min_speed_mps: the decel error counts from this speed up (the metrics' min_speed_mps): a car held
            at rest on the pedal cannot follow the map, and that error, the same for every strategy, was 99.9 %
            of the term on the held-out drives and hid the pedal feel a strategy changes.
        rear_adhesion_per_s: cost per second and unit of the rear axle's adhesion utilisation beyond the
            front's at braking rates 0.15-0.8 g (rear_adhesion_excess, UN R13-H Annex 5): the rear locking
            first, the unstable side, long before any wheel slips past slip_threshold on a dry road (there the
            slip term never fires, and a policy was free to brake the rear alone at 2 m/s^2).
    """

    energy_per_kj: float = 1.0
    decel_error_per_mps2_sq_s: float = 2.0
    jerk_per_mps3_sq_s: float = 0.05
    slip_per_s: float = 100.0
    slip_threshold: float = 0.10  # the metrics' time-above-threshold uses the same
    braking_pedal_min_m: float = 0.012
    reference_gain: float = 1.0
    trace_per_s: float = 100.0
    feel_min_speed_mps: float = 1.0
    rear_adhesion_per_s: float = 100.0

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

    def episode_return(self, m: dict) -> float:
        """The return these weights give an episode with the metrics `m` (regen_env.metrics keys): the sum of
        its step rewards, term by term."""
        return (-self.energy_per_kj * m["energy_kwh"] * 3600.0
                - self.decel_error_per_mps2_sq_s * m["decel_error_sq_s"] - self.jerk_per_mps3_sq_s * m["jerk_sq_s"]
                - self.slip_per_s * m["rear_slip_excess_s"] - self.rear_adhesion_per_s * m["rear_adhesion_excess_s"]
                - self.trace_per_s * m["trace_violation_s"])


def jerk_lag(control_period_s: float) -> int:
    """Control periods over which jerk is taken: JERK_WINDOW_S (or one period, if longer) in whole periods."""
    return max(1, int(round(JERK_WINDOW_S / control_period_s)))


def trace_band(speed_mps: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) allowed speed at each sample of a target trace sampled every dt_s: the lowest
    (highest) point of the trace within +-TRACE_TIME_TOLERANCE_S, minus (plus) TRACE_SPEED_TOLERANCE_MPS."""
    v = np.asarray(speed_mps, dtype=np.float64)
    k = max(int(round(TRACE_TIME_TOLERANCE_S / dt_s)), 0)
    pad = np.concatenate([np.full(k, v[0]), v, np.full(k, v[-1])])
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1)
    return win.min(axis=1) - TRACE_SPEED_TOLERANCE_MPS, win.max(axis=1) + TRACE_SPEED_TOLERANCE_MPS


def trace_band_rows(speed: np.ndarray, dt: np.ndarray, length: np.ndarray, replay: np.ndarray) -> np.ndarray:
    """(2, rows, K) band of every scenario row of a plant's tables (vehicle.plant.Plant.sc_speed etc.);
    replayed drives (no trace to follow) get a band no speed leaves."""
    band = np.empty((2,) + speed.shape)
    band[0], band[1] = -1e3, 1e3
    for r in range(speed.shape[0]):
        n = int(length[r])
        if not replay[r]:
            band[0, r, :n], band[1, r, :n] = trace_band(speed[r, :n], float(dt[r]))
            band[:, r, n:] = band[:, r, n - 1:n]
    return band


@nb.vectorize(["float64(float64, float64, float64, float64)"], cache=True)
def corner_brake_force_n(t_oem_nm, t_ehb_nm, t_drive_nm, radius_m):
    """A wheel's braking force: OEM and EHB friction torque plus regen (negative drive torque), over its
    rolling radius (the brake force of the reward's R13 term and of regen_env.metrics.Trace)."""
    return (t_oem_nm + t_ehb_nm + max(-t_drive_nm, 0.0)) / radius_m


@nb.njit(cache=True)
def effective_mass_kg(kp):
    """The car's mass plus its wheels' rotating inertia, m + sum J / r^2: what every force at the wheels or on
    the body decelerates while the wheels roll with the car (the plant integrates each wheel's J)."""
    m = kp.mass
    for c in range(4):
        m += kp.inertia[c] / (kp.radius[c] * kp.radius[c])
    return m


@nb.njit(cache=True)
def reference_decel(pedal_m, throttle, v, grade, propulsion_brake_n, gain, kp, pedal_x, pedal_y):
    """Deceleration (m/s^2) the car gives without additive regen: `gain` x the OEM pedal map (pedal map ->
    front pressure x the driver's nominal decel per pressure, thesis 3.2.1), the car's own propulsion braking
    (thesis car: the engine's drag, `propulsion_brake_n`, the plant's drive torques as a braking force, the sum
    of corner_brake_force_n(0, 0, T_drive, r); the BEV's drive torque carries the host's regen too, so its own
    lift-off regen map stands in), rolling resistance, drag and grade; every force over effective_mass_kg."""
    cos_th = 1.0 / math.sqrt(1.0 + grade * grade)
    m = kp.mass
    f = gain * kp.nominal_gain * K.interp_table(pedal_m, pedal_x, pedal_y) * m
    if kp.prop_kind == K.PROP_MOTOR:
        f += (1.0 - throttle) * kp.lift_decel * min(abs(v) / kp.fade_v, 1.0) * m
    else:
        f += propulsion_brake_n
    f += kp.c_roll * m * kp.g * cos_th + kp.half_rho_cda * v * abs(v) + m * kp.g * grade * cos_th
    return f / effective_mass_kg(kp)


@nb.njit(cache=True)
def reference_decel_trace(pedal_m, throttle, v, grade, propulsion_brake_n, gain, kp, pedal_x, pedal_y):
    """reference_decel over arrays of one env (kp: its kernel record)."""
    out = np.empty(pedal_m.shape[0])
    for k in range(out.shape[0]):
        out[k] = reference_decel(pedal_m[k], throttle[k], v[k], grade[k], propulsion_brake_n[k], gain, kp,
                                 pedal_x, pedal_y)
    return out


def _front_load_share(z, front_frac, cg_height_m, wheelbase_m):
    """The front axle's share of the load at braking rate z = decel / g on a flat road, with the load
    transfer h / L z (Gillespie ch. 2; UN R13-H Annex 5's psi_f); at most 1 (the rear axle lifted)."""
    return min(front_frac + cg_height_m / wheelbase_m * z, 1.0)


_front_load_share_nb = nb.njit(cache=True)(_front_load_share)
front_load_share = nb.vectorize(["float64(float64, float64, float64, float64)"], cache=True)(_front_load_share)
"""_front_load_share over arrays (the metrics' ideal brake share, the strategies' rear-axle adhesion cap)."""


@nb.vectorize(["float64(float64, float64, float64, float64, float64, float64, float64)"], cache=True)
def rear_adhesion_excess(decel, force_front_n, force_rear_n, front_frac, cg_height_m, wheelbase_m, g):
    """The rear axle's adhesion utilisation minus the front's, where > 0 and the braking rate z = decel / g is
    within [R13_Z_MIN, R13_Z_MAX] (UN R13-H Annex 5, 3.1.1), else 0: f_i = z share_i / psi_i, share_i the
    axle's share of the brake force (friction and regen), psi_i its share of the load with the load transfer
    of a flat road (front: front_frac + h / L z; rear: 1 - that)."""
    z = decel / g
    total = force_front_n + force_rear_n
    if z < R13_Z_MIN or z > R13_Z_MAX or total <= 0.0:
        return 0.0
    psi_f = _front_load_share_nb(z, front_frac, cg_height_m, wheelbase_m)
    if psi_f >= 1.0:
        return 0.0  # the rear axle has lifted: no rear adhesion to use
    f_front = z * force_front_n / total / psi_f
    f_rear = z * force_rear_n / total / (1.0 - psi_f)
    return max(f_rear - f_front, 0.0)


@nb.njit(cache=True)
def consumed_energy_j(st, cs, bev):
    """The emulated car's energy account since reset (J at the battery terminals; > 0 consumed).

    BEV (the plant's own battery): terminal energy drawn (discharge - charge) + what the battery could not
    deliver at its limits. Thesis car (the emulated battery, every propulsion joule through the emulated motor
    and inverter): battery out - battery in + unserved draws + propulsion the emulated motor did not give,
    booked at chain.booked_propulsion_efficiency. The net terminal energy is the SOC-balance term (SAE J1711's
    net energy change, the integral of V I at the terminals), so a run that ends with more charge is
    credited exactly what it stored, and a run whose battery hit a limit still pays for what it used."""
    if bev:
        return st.energy_j[K.E_BATT_TERMINAL] + st.energy_j[K.E_BATT_UNSERVED]
    a = cs.acc_j
    return a[K.A_BATTERY_OUT] - a[K.A_BATTERY_IN] + a[K.A_BATTERY_UNSERVED] + a[K.A_PROP_BOOKED]


@nb.njit(cache=True)
def consumed_energy_all_j(state, cs, bev, out):
    """consumed_energy_j of every env into out (N,)."""
    for i in range(state.shape[0]):
        out[i] = consumed_energy_j(state[i], cs[i], bev)


@nb.njit(cache=True)
def reward_env(i, state, kp, cs, bev, w, period_s, sc_row, sc_grade, sc_dt, sc_len, pedal_x, pedal_y, prev_e,
               prev_a, band, step, terms, out_band, reward):
    """Env i after its control period `step` (0 the first): terms[i] = (energy, pedal_feel >= 0, safety >= 0,
    trace >= 0), reward[i] = energy - pedal_feel - safety - trace; out_band[i] = the trace band now.
    prev_a[i] holds the last jerk_lag accelerations (a ring)."""
    st = state[i]
    e = consumed_energy_j(st, cs[i], bev)
    r_energy = -w[0] * (e - prev_e[i]) / 1000.0
    prev_e[i] = e
    a = st.a
    lag = prev_a.shape[1]
    slot = step % lag
    window = max(lag * period_s, period_s)
    jerk = (a - prev_a[i, slot]) / window
    prev_a[i, slot] = a
    feel = w[2] * jerk * jerk * period_s
    row = sc_row[i]
    if st.v >= w[8] and (st.pedal > w[5] or st.throttle <= LIFT_OFF_THROTTLE_MAX):
        grade = K.sample(sc_grade, row, st.t, sc_dt[row], sc_len[row])
        f_prop = 0.0
        for c in range(4):
            f_prop += corner_brake_force_n(0.0, 0.0, st.td[c], kp[i].radius[c])
        err = -a - reference_decel(st.pedal, st.throttle, st.v, grade, f_prop, w[6], kp[i], pedal_x, pedal_y)
        feel += w[1] * err * err * period_s
    s_rear = max(-st.slip[2], -st.slip[3], 0.0)
    safety = w[3] * max(s_rear - w[4], 0.0) * period_s
    k = kp[i]
    if w[9] > 0.0 and R13_Z_MIN * k.g <= -a <= R13_Z_MAX * k.g:  # (the hot path: most steps brake less)
        f_front = f_rear = 0.0
        for c in range(4):
            f = corner_brake_force_n(st.t_oem[c], st.t_ehb[c], st.td[c], k.radius[c])
            if c < 2:
                f_front += f
            else:
                f_rear += f
        safety += w[9] * rear_adhesion_excess(-a, f_front, f_rear, k.front_frac, k.cg_height, k.wheelbase,
                                              k.g) * period_s
    lo = K.sample(band[0], row, st.t, sc_dt[row], sc_len[row])
    hi = K.sample(band[1], row, st.t, sc_dt[row], sc_len[row])
    out_band[i, 0] = lo
    out_band[i, 1] = hi
    trace = w[7] * period_s if (st.v < lo or st.v > hi) else 0.0
    terms[i, 0] = r_energy
    terms[i, 1] = feel
    terms[i, 2] = safety
    terms[i, 3] = trace
    reward[i] = r_energy - feel - safety - trace
