"""The batched engine behind every regen environment: plant, emulation chain, observation, reward, episodes.

RegenCore runs N envs on one vehicle.plant.Plant with the vehicle.chain.EmulationChain inside its step loop;
the single env (N = 1), the native vector env and the evaluation rollouts are thin hosts around it.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from regen_env.policy import ControlSpec
from vehicle import kernels as K
from vehicle.chain import ChainParams, EmulationChain
from vehicle.driveline import DrivelineParams, load_driveline_preset
from vehicle.params import PlantParams, load_preset, per_env
from vehicle.plant import PARALLEL_MIN_ENV_STEPS, Plant, caliper_gain_m3

from .observation import ObservationBuilder, build_observation, observe_env
from .reward import TERMS, RewardWeights, consumed_energy_all_j, jerk_lag, reward_env, trace_band_rows
from .scenarios import Drive, EpisodeSampler, Randomisation, training_pool

DEFAULT_CONTROL_PERIOD_S = 0.05
"""The control period of the environments, `regen evaluate` and training unless told otherwise (20 Hz: five
chain periods; the strategies' ramps, the step-in window and the jerk window are whole multiples of it)."""

EMULATED_DRIVELINE = "emulated-ev"
"""The thesis car's default emulated driveline: the emulated car is booked as a battery-electric car (every
propulsion joule from its battery through the emulated motor and inverter, hybrid_share = 1), on a battery sized
so that its limits do not bind on the evaluation drives (docs/environments.md, "The energy account")."""


@dataclass(frozen=True)
class CarSetup:
    """A car and its emulated driveline: what an environment id stands for."""

    car: PlantParams
    driveline: DrivelineParams
    chain: ChainParams
    measured_driveline: bool  # SOC and motor temperature from the car's own sensors (a BEV)

    @property
    def is_bev(self) -> bool:
        return self.car.propulsion_kind == "motor"

    @property
    def regen_axle(self) -> str:
        """The axle the emulated motors brake, "front" or "rear" (the chain's layout, thesis 4.8)."""
        return "rear" if self.chain.layout.startswith("rwd") else "front"


def car_setup(car: str | PlantParams = "saab-93-ehb", driveline: str | DrivelineParams | None = None,
              chain: ChainParams | None = None, layout: str | None = None) -> CarSetup:
    """The thesis car with the emulated driveline (default EMULATED_DRIVELINE, booked as an electric car:
    hybrid_share = 1), or a battery-electric car whose chain models its own motor, inverter and battery (regen
    through its motor). layout: a thesis 4.8 drivetrain layout
    (fwd1, fwd2, rwd1, rwd2) for the emulated driveline, instead of chain's."""
    params = load_preset(car) if isinstance(car, str) else car
    if layout is not None:
        chain = dataclasses.replace(chain or (ChainParams() if params.propulsion_kind != "motor" else
                                              car_setup(params).chain), layout=layout)
        own = "rwd1" if params.effective_propulsion.driven_axle == "rear" else "fwd1"
        if params.propulsion_kind == "motor" and layout != own:  # rwd2 would give it two copies of its one motor
            raise ValueError(f"layout = {layout!r}: the {params.name} regenerates through its own motor on its "
                             f"{params.effective_propulsion.driven_axle} axle, layout {own!r}; expected None or "
                             f"{own!r}")
    if params.propulsion_kind == "motor":
        dl = driveline if isinstance(driveline, DrivelineParams) else (
            load_driveline_preset(driveline) if driveline else
            DrivelineParams(name=params.name, description="the car's own driveline", motor=params.motor,
                            power_electronics=params.power_electronics, battery=params.battery))
        prop = params.effective_propulsion
        ch = chain or ChainParams(layout="rwd1" if prop.driven_axle == "rear" else "fwd1",
                                  motor_gear_ratio=prop.motor_gear_ratio, hybrid_share=0.0, auxiliary_power_w=0.0)
        return CarSetup(params, dl, ch, measured_driveline=True)
    if not params.has_ehb:
        raise ValueError(f"car {params.name!r} has neither an EHB to emulate regen nor a traction motor")
    dl = driveline if isinstance(driveline, DrivelineParams) else load_driveline_preset(
        driveline or EMULATED_DRIVELINE)
    return CarSetup(params, dl, chain or ChainParams(hybrid_share=1.0), measured_driveline=False)


@nb.njit(cache=True)
def _post_env(i, obs_args, rew_args, state, sc_row, sc_len, sc_dt, ep_steps, max_steps, terminated, truncated):
    """After a control period, env i: observation, reward terms, episode end."""
    (meas, cs, mot_th, bat, radius, floor, prev_pedal, inv_dt, measured, net, low, high, out) = obs_args
    observe_env(i, meas, cs, mot_th, bat, radius, floor, prev_pedal, inv_dt, measured, net, low, high, out)
    (kp, bev, w, period, sc_grade, pedal_x, pedal_y, prev_e, prev_a, band, terms, out_band, reward) = rew_args
    reward_env(i, state, kp, cs, bev, w, period, sc_row, sc_grade, sc_dt, sc_len, pedal_x, pedal_y, prev_e, prev_a,
               band, ep_steps[i], terms, out_band, reward)
    ep_steps[i] += 1
    st = state[i]
    row = sc_row[i]
    over = st.t >= (sc_len[row] - 1) * sc_dt[row] - 1e-9
    terminated[i] = over and abs(st.v) < 0.1  # the drive is done: at rest at its end
    truncated[i] = (over and not terminated[i]) or (max_steps > 0 and ep_steps[i] >= max_steps)


@nb.njit(cache=True, _nrt=False)  # no reference counting (see vehicle.kernels.advance_range)
def _post_range(lo, hi, obs_args, rew_args, state, sc_row, sc_len, sc_dt, ep_steps, max_steps, terminated,
                truncated):
    for i in range(lo, hi):
        _post_env(i, obs_args, rew_args, state, sc_row, sc_len, sc_dt, ep_steps, max_steps, terminated, truncated)


@nb.njit(cache=True, parallel=True)
def _post_parallel(obs_args, rew_args, state, sc_row, sc_len, sc_dt, ep_steps, max_steps, terminated, truncated):
    # a parfor cannot capture nested tuples: unpack here, repack per range
    (meas, cs, mot_th, bat, radius, floor, prev_pedal, inv_dt, measured, net, low, high, out) = obs_args
    (kp, bev, w, period, sc_grade, pedal_x, pedal_y, prev_e, prev_a, band, terms, out_band, reward) = rew_args
    n = state.shape[0]
    n_ranges = min(n, 64)  # a constant: nb.get_num_threads() here would make the function uncacheable
    for r in nb.prange(n_ranges):
        oa = (meas, cs, mot_th, bat, radius, floor, prev_pedal, inv_dt, measured, net, low, high, out)
        ra = (kp, bev, w, period, sc_grade, pedal_x, pedal_y, prev_e, prev_a, band, terms, out_band, reward)
        _post_range(r * n // n_ranges, (r + 1) * n // n_ranges, oa, ra, state, sc_row, sc_len, sc_dt, ep_steps,
                    max_steps, terminated, truncated)


@nb.njit(cache=True)
def _apply_action(action, peak, regen):
    """regen (N, MAX_MOTORS) = clip(action, 0, 1) * peak; False, touching nothing, if action holds NaN or inf."""
    n, nm = action.shape
    for i in range(n):
        for m in range(nm):
            if not np.isfinite(action[i, m]):
                return False
    for i in range(n):
        for m in range(nm):
            regen[i, m] = min(max(action[i, m], 0.0), 1.0) * peak[m]
    return True


@nb.njit(cache=True)
def control_step_parallel(action, peak, regen, pa, obs_args, rew_args, ep_steps, max_steps, terminated, truncated):
    """One control period of every env, envs spread over the numba threads (large batches): `action`
    (N, n_motors) -> regen requests, plant and chain, then observation and reward. Returns 1 without touching
    any state when the action holds NaN or inf, else 0."""
    if not _apply_action(action, peak, regen):
        return 1
    (state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt, sc_len, sc_mode,
     sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count, net, tables, ev, chn, c_net) = pa
    K.advance(state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt, sc_len,
              sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count, net, tables, ev, chn,
              c_net)
    _post_parallel(obs_args, rew_args, state, sc_row, sc_len, sc_dt, ep_steps, max_steps, terminated, truncated)
    return 0


@nb.njit(cache=True, _nrt=False)
def control_loop(action, peak, regen, pa, obs_args, rew_args, ep_steps, max_steps, terminated, truncated, work,
                 stuck):
    """A compiled generator for small batches on one thread: each next() runs one control period on the
    action the host holds in place in `action` and yields its status (as control_step_parallel returns it).
    Its arguments are unboxed once, at creation: a plain call types and unboxes about a hundred arrays every
    time, microseconds that would dominate a single env's step. Compiled without reference counting (see
    vehicle.kernels.advance_range): the host keeps every argument alive and `work` (kernels.WORK_SHAPE),
    `stuck` (4,) bool are its scratch space."""
    while True:
        if not _apply_action(action, peak, regen):
            yield 1
            continue
        (state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt, sc_len,
         sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count, net, tables, ev, chn,
         c_net) = pa
        # the plant's own compiled range function (inlining its body here would compile it once more per car)
        K.advance_range(np.int64(0), state.shape[0], state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade,
                        sc_pedal, sc_throttle, sc_ehb, sc_dt, sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf,
                        meas, log, log_stride, log_count, net, tables, ev, chn, c_net, work, stuck)
        for i in range(state.shape[0]):
            _post_env(i, obs_args, rew_args, state, sc_row, sc_len, sc_dt, ep_steps, max_steps, terminated,
                      truncated)
        yield 0


def _or_preset(drawn: np.ndarray | None, preset: np.ndarray) -> np.ndarray | None:
    """A drawn per-env value with its NaN entries (neither the drive nor the draw fixes one) at the preset's."""
    return None if drawn is None else np.where(np.isnan(drawn), preset, drawn)


class RegenCore:
    """N regen-braking envs on the batched kernels.

    Arguments:
        setup: car, driveline and chain (car_setup).
        n_envs: batch size.
        control_period_s: time between actions, a whole number of physics steps (>= one).
        pool: the drives episodes are drawn from (default regen_env.scenarios.training_pool(seed)).
        randomisation: per-episode ranges (default Randomisation(); Randomisation.none() for none).
        reward_weights: RewardWeights.
        max_episode_steps: truncate after this many control periods (0: only at the drive's end).
        seed: seeds the plant's sensor noise and the episode draws.
        noise_index: per env, the index of the sensor-noise stream it draws (default its own index; envs given
            one index meet the same noise, as agents.evaluate.rollout gives every policy on a drive).
    """

    def __init__(self, setup: CarSetup, n_envs: int = 1, control_period_s: float = DEFAULT_CONTROL_PERIOD_S,
                 pool: Sequence[Drive] | None = None, randomisation: Randomisation | None = None,
                 reward_weights: RewardWeights | None = None, max_episode_steps: int = 0,
                 seed: int | None = None, noise_index: Sequence[int] | None = None) -> None:
        if not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs = {n_envs!r}: expected a positive integer")
        if not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 0:
            raise ValueError(f"max_episode_steps = {max_episode_steps!r}: expected an integer >= 0")
        self.setup = setup
        self.n = n = int(n_envs)
        car = setup.car
        self.physics_dt_s = float(np.max(per_env(car.sim.physics_dt_s, 1)))
        steps = round(float(control_period_s) / self.physics_dt_s) if np.isfinite(control_period_s) else 0
        if steps < 1 or abs(steps * self.physics_dt_s - control_period_s) > 1e-9:
            raise ValueError(f"control_period_s = {control_period_s!r}: expected a whole number (>= 1) of physics "
                             f"steps of {self.physics_dt_s} s")
        self.control_period_s = steps * self.physics_dt_s
        self.steps_per_action = steps
        chain_steps = round(setup.chain.period_s / self.physics_dt_s)
        if chain_steps < 1 or abs(chain_steps * self.physics_dt_s - setup.chain.period_s) > 1e-9:
            raise ValueError(f"chain.period_s = {setup.chain.period_s!r}: expected a whole number of physics steps")
        self.max_episode_steps = int(max_episode_steps)
        self.weights = reward_weights or RewardWeights()
        self.sampler = EpisodeSampler(pool if pool is not None else training_pool(0), randomisation)
        self.rng = np.random.default_rng(seed)
        base_seed = int(self.rng.integers(0, 2**31)) if seed is not None else 0
        if noise_index is None:
            seeds = None
        else:
            idx = np.asarray(noise_index)
            if idx.shape != (n,) or idx.dtype.kind not in "iu" or (idx.size and idx.min() < 0):
                raise ValueError(f"noise_index: expected {n} integers >= 0 (one per env), got {noise_index!r}")
            seeds = base_seed + idx.astype(np.int64)
        self.plant = Plant(car, n, seed=base_seed, seeds=seeds)
        self.plant.set_scenarios(self.sampler.scenarios)
        self.chain = EmulationChain(car, setup.driveline, setup.chain, n)
        self.n_motors = self.chain.n_motors
        self.obs = ObservationBuilder(car, self.chain, self.control_period_s, setup.measured_driveline)
        self.observation_names = self.obs.names
        self.spec = self._control_spec()
        self.peak_wheel_torque_nm = np.asarray(self.spec.peak_wheel_torque_nm, dtype=np.float64)
        self.action = np.zeros((n, self.n_motors))
        self.regen_wheel_nm = np.zeros((n, K.MAX_MOTORS))
        self.terms = np.zeros((n, len(TERMS)))
        self.reward = np.zeros(n)
        self.terminated = np.zeros(n, dtype=np.bool_)
        self.truncated = np.zeros(n, dtype=np.bool_)
        self.ep_steps = np.zeros(n, dtype=np.int64)
        self._prev_e = np.zeros(n)
        self._prev_a = np.zeros((n, jerk_lag(self.control_period_s)))
        self.trace_band_mps = np.zeros((n, 2))  # the drive trace's tolerance band after the last step
        p = self.plant
        self._band = trace_band_rows(p.sc_speed, p.sc_dt, p.sc_len, p.sc_mode == 1)
        self._all = np.arange(n, dtype=np.int64)
        self.preset_mass_kg = per_env(car.chassis.mass_kg, n).copy()
        self.draws: list = [None] * n
        self._bind()

    def _control_spec(self) -> ControlSpec:
        dl, car, ch = self.setup.driveline, self.setup.car, self.setup.chain
        peak = float(np.max(per_env(dl.motor.torque_constant_nm_per_a, 1) * per_env(dl.motor.rated_current_a, 1)
                            * per_env(ch.motor_gear_ratio, 1)))
        power = float(np.max(per_env(dl.motor.power_limit_w, 1)))
        rear = self.setup.regen_axle == "rear"
        radius = car.wheel.rear_rolling_radius_m if rear else car.wheel.front_rolling_radius_m
        brake = car.oem_brake
        gain = [float(np.max(per_env(caliper_gain_m3(lambda name: getattr(brake, name), ax), 1)))
                for ax in ("front", "rear")]
        return ControlSpec(observation_names=self.obs.names, n_motors=self.n_motors,
                           peak_wheel_torque_nm=(peak,) * self.n_motors, peak_regen_power_w=(power,) * self.n_motors,
                           wheel_radius_m=float(np.max(per_env(radius, 1))),
                           vehicle_mass_kg=float(np.max(per_env(car.chassis.mass_kg, 1))),
                           pedal_travel_max_m=float(np.max(per_env(car.oem_brake.pedal_travel_max_m, 1))),
                           control_period_s=self.control_period_s, car=str(car.name),
                           regen_axle=self.setup.regen_axle,
                           cg_height_m=float(np.max(per_env(car.chassis.cg_height_m, 1))),
                           wheelbase_m=float(np.max(per_env(car.chassis.wheelbase_m, 1))),
                           front_static_load_fraction=float(np.max(per_env(car.chassis.front_static_load_fraction, 1))),
                           oem_brake_gain_m3=(gain[0], gain[1]),
                           gravity_mps2=float(np.max(per_env(car.chassis.gravity_mps2, 1))))

    def _bind(self, log: np.ndarray | None = None, log_stride: int = 0) -> None:
        """(Re)create the compiled control loop on the present arrays (they are only changed in place)."""
        p = self.plant
        chain_steps = round(self.setup.chain.period_s / self.physics_dt_s)
        chn = self.chain.kernel_args(self.regen_wheel_nm, chain_steps)
        pa = p.kernel_args(self.steps_per_action, log, log_stride, chain=chn)
        rew = (p.kp, self.setup.is_bev, self.weights.as_array(), self.control_period_s, p.sc_grade, p._tables[0],
               p._tables[1], self._prev_e, self._prev_a, self._band, self.terms, self.trace_band_mps, self.reward)
        args = (self.action, self.peak_wheel_torque_nm, self.regen_wheel_nm, pa, self.obs.args(p.meas), rew,
                self.ep_steps, self.max_episode_steps, self.terminated, self.truncated)
        # threads pay off once a call holds enough physics (N envs x steps); one typed call is then cheap
        if self.n > 1 and self.n * self.steps_per_action >= PARALLEL_MIN_ENV_STEPS:
            self._next = functools.partial(control_step_parallel, *args)
        else:
            args += (np.zeros(K.WORK_SHAPE), np.zeros(4, dtype=np.bool_))
            self._next = control_loop(*args).__next__
        self._loop_args = args  # the compiled loop holds these without references of its own

    def log_to(self, log: np.ndarray | None, log_stride: int = 0) -> None:
        """Log plant signals into `log` (Plant.new_log) every log_stride physics steps from now (None: stop)."""
        self._bind(log, log_stride)

    # ------------------------------------------------------------------ episodes
    def reset_envs(self, env_ids: np.ndarray | Sequence[int] | None = None, rows: Sequence[int] | None = None,
                   rng: np.random.Generator | None = None) -> None:
        """Start new episodes in envs env_ids (None: all), drawn from the pool (or on pool `rows`)."""
        idx = self._all if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            return
        if rows is not None:
            r = np.asarray(rows).reshape(-1)
            n_pool = len(self.sampler.pool)
            if r.size and (not np.issubdtype(r.dtype, np.integer) or r.min() < 0 or r.max() >= n_pool):
                raise ValueError(f"drive = {np.asarray(rows).tolist()}: expected pool rows (drive indices) in "
                                 f"[0, {n_pool})")
        d = self.sampler.draw(rng or self.rng, idx.size, rows)
        p = self.plant
        overrides = {}
        if d.added_mass_kg is not None:
            overrides["chassis.mass_kg"] = self.preset_mass_kg[idx] + d.added_mass_kg
        amb = _or_preset(d.ambient_temperature_c, per_env(self.setup.car.sim.ambient_temperature_c, self.n)[idx])
        if amb is not None:
            overrides["sim.ambient_temperature_c"] = amb
        rho = _or_preset(d.air_density_kg_m3, per_env(self.setup.car.chassis.air_density_kg_m3, self.n)[idx])
        if rho is not None:
            overrides["chassis.air_density_kg_m3"] = rho
        amb_now = amb if amb is not None else per_env(self.setup.car.sim.ambient_temperature_c, self.n)[idx]
        temp0 = amb_now + (d.disc_temperature_above_ambient_c if d.disc_temperature_above_ambient_c is not None
                           else 0.0)
        soc = _or_preset(d.initial_soc_percent, self.chain.battery["initial_soc_percent"][idx])
        p.reset_envs(idx, d.rows, road=d.roads, initial_temperature_c=temp0,
                     initial_soc_percent=soc if self.setup.is_bev else None, overrides=overrides)
        self.chain.kp["ambient"][idx] = p.kp["ambient"][idx]
        self.chain.reset(initial_soc_percent=soc, initial_temperature_c=temp0, env_ids=idx)
        self.regen_wheel_nm[idx] = 0.0
        self.ep_steps[idx] = 0
        self._prev_e[idx] = 0.0
        self._prev_a[idx] = 0.0
        for j, i in enumerate(idx):
            self.draws[i] = {"drive": self.sampler.pool[d.rows[j]].scenario.name, "road": d.roads[j],
                             "mass_kg": float(p.kp["mass"][i]), "ambient_temperature_c": float(p.kp["ambient"][i]),
                             "air_density_kg_m3": float(rho[j]) if rho is not None
                             else float(per_env(self.setup.car.chassis.air_density_kg_m3, self.n)[i]),
                             "initial_temperature_c": float(temp0[j]),
                             "initial_soc_percent": float(self.chain.battery_state["soc_percent"][i])}
        self.obs.reset(p.meas, idx)
        build_observation(idx, *self.obs.args(p.meas))

    # ------------------------------------------------------------------ stepping
    def step(self, action: np.ndarray) -> None:
        """Apply an (N, n_motors) action, fractions of peak wheel torque (clipped to [0, 1]), for one control
        period; results in obs.out, reward, terms, terminated, truncated. A wrong shape or NaN or inf raises
        ValueError naming the problem, with every state untouched."""
        a = action if type(action) is np.ndarray else np.asarray(action)
        if a.shape != self.action.shape:
            if a.size == self.action.size and (a.ndim == 1 or self.n == 1) and a.ndim <= 2:
                a = a.reshape(self.action.shape)
            else:
                raise ValueError(f"action has shape {np.shape(action)}, expected ({self.n}, {self.n_motors}): the "
                                 "regen torque request per env and motor, a fraction of peak wheel torque")
        try:
            self.action[...] = a
        except (TypeError, ValueError) as e:
            raise ValueError(f"action {action!r} is not numeric: {e}") from None
        if self._next():
            bad = np.argwhere(~np.isfinite(self.action))[0]
            raise ValueError(f"action holds {self.action[tuple(bad)]} at index {tuple(int(b) for b in bad)}: expected "
                             "finite numbers in [0, 1] (fractions of each motor's peak wheel torque)")

    # ------------------------------------------------------------------ state for hosts
    def energy_j(self) -> dict[str, np.ndarray]:
        """Per env since its episode start (J): energy into the traction battery while charging
        (`battery_charged`), the energy account's consumption (`consumed`, regen_env.reward.consumed_energy_j:
        what the reward's energy term and the metrics' consumption count) and the braking energy at the wheels
        (`braking`: friction heat plus regen)."""
        e = self.plant.state["energy_j"]
        consumed = np.empty(self.n)
        consumed_energy_all_j(self.plant.state, self.chain.state, self.setup.is_bev, consumed)
        if self.setup.is_bev:
            charged = e[:, K.E_BATT_CHARGED].copy()
            braking = e[:, K.E_BRAKE_OEM] + e[:, K.E_BRAKE_EHB] + e[:, K.E_WHEEL_REGEN]
        else:
            charged = self.chain.state["acc_j"][:, K.A_BATTERY_IN].copy()
            braking = e[:, K.E_BRAKE_OEM] + e[:, K.E_BRAKE_EHB]  # the EHB's heat is the emulated regen
        return {"battery_charged": charged, "consumed": consumed, "braking": braking}
