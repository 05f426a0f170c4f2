"""The batched plant: state, kernel parameters and scenarios of N envs, advanced by vehicle.kernels."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from . import driveline as D
from . import kernels as K
from .params import PlantParams, per_env
from .road import surface_coefficients
from .scenario import Scenario
from .signals import LOG_NAMES, MEASURED_NAMES
from .thermal import build_network

# below this much work per call (envs x physics steps, ~2 us each) one thread beats the pool: a parallel region
# waits on every thread, and with another process on a core one wait costs a scheduler slice (ms). At 64 the
# 7-env demo ran 13 ms per control period instead of 1.2 ms beside one busy process (2 cores).
PARALLEL_MIN_ENV_STEPS = 8192
# parameters an env may change per episode (Plant.reset_envs overrides) -> their kernel record field
RANDOMISABLE = {"chassis.mass_kg": "mass", "sim.ambient_temperature_c": "ambient",
                "chassis.air_density_kg_m3": "half_rho_cda"}  # the density sets 0.5 rho CdA with the env's CdA


def _piston_area(d: np.ndarray) -> np.ndarray:
    return math.pi * d**2 / 4.0


def caliper_gain_m3(field, axle: str):
    """Thesis Eq 3.1's caliper gain of one wheel on `axle` ("front", "rear"), torque per pressure per unit
    pad friction: pistons per pad x piston area x 2 pads x effective radius [m^3]. `field(name)` gives a
    brake section's parameter (a number or a per-env array)."""
    return (field(f"{axle}_pistons_per_pad") * _piston_area(field(f"{axle}_piston_diameter_m")) * 2.0
            * field(f"{axle}_effective_radius_m"))


def _ehb_params(kp: np.ndarray, p: PlantParams, E, dt: np.ndarray, gain) -> None:
    """EHB calipers (Eq 3.1 gains) and the SBC actuator (thesis 6.4)."""
    kp["ehb_gain"] = gain("ehb")
    kp["ehb_pmax"] = E("ehb", "pressure_max_pa")
    kp["ehb_dead_steps"] = np.round(E("ehb", "dead_time_s") / dt).astype(np.int64)
    kp["alpha_apply"] = 1.0 - np.exp(-dt / E("ehb", "apply_time_constant_s"))
    kp["rate_apply_dt"] = E("ehb", "apply_rate_limit_pa_per_s") * dt
    kp["alpha_release"] = 1.0 - np.exp(-dt / E("ehb", "release_time_constant_s"))
    kp["rate_release_dt"] = E("ehb", "release_rate_limit_pa_per_s") * dt
    kp["ripple_1"] = E("ehb", "ripple_single_corner_pa")
    kp["ripple_4"] = E("ehb", "ripple_all_corners_pa")
    kp["ripple_f"] = E("ehb", "ripple_frequency_hz")
    kp["ripple_pfull"] = E("ehb", "ripple_full_pressure_pa")
    kp["ehb_mu_peak"] = E("ehb", "pad_mu_peak")
    kp["ehb_mu_tpeak"] = E("ehb", "pad_mu_peak_temperature_c")
    kp["ehb_mu_curv"] = E("ehb", "pad_mu_curvature_per_k2")
    kp["ehb_mu_floor"] = E("ehb", "pad_mu_floor")
    _load_factor_params(kp, "ehb", E, "ehb")


def _load_factor_params(kp: np.ndarray, system: str, E, sec: str) -> None:
    """Pad friction vs pressure and sliding speed (vehicle.kernels.pad_mu_load_factor), the speed term per wheel
    speed: c_v (|omega| r_eff - v_ref) = (c_v r_eff) (|omega| - v_ref / r_eff)."""
    r = [E(sec, f"{ax}_effective_radius_m") for ax in ("front", "rear")]
    r_eff = np.stack([r[0], r[0], r[1], r[1]], axis=1)
    kp[f"{system}_mu_cp"] = E(sec, "pad_mu_per_pa")
    kp[f"{system}_mu_pref"] = E(sec, "pad_mu_reference_pressure_pa")
    kp[f"{system}_mu_cw"] = E(sec, "pad_mu_per_sliding_mps")[:, None] * r_eff
    kp[f"{system}_mu_wref"] = E(sec, "pad_mu_reference_sliding_speed_mps")[:, None] / r_eff


def _abs_params(kp: np.ndarray, p: PlantParams, E, dt: np.ndarray) -> None:
    """OEM ABS modulator (vehicle.kernels._abs_control); a car without [abs], or with it off, passes the circuit
    pressures straight to the wheels."""
    kp["abs_period_steps"] = 1
    if p.abs is None or p.abs.enabled != "yes":
        kp["abs_on"] = 0
        return
    kp["abs_on"] = 1
    kp["abs_period_steps"] = np.maximum(np.round(E("abs", "control_period_s") / dt), 1).astype(np.int64)
    kp["abs_dump_slip"] = E("abs", "dump_slip")
    kp["abs_hold_slip"] = E("abs", "hold_slip")
    kp["abs_dump_dt"] = E("abs", "dump_rate_pa_per_s") * dt
    kp["abs_build_dt"] = E("abs", "build_rate_pa_per_s") * dt
    kp["abs_v_min"] = E("abs", "min_speed_mps")
    kp["abs_margin"] = E("abs", "reference_decel_margin_mps2")
    kp["abs_msr"] = 1 if p.abs.engine_drag_control == "yes" else 0


def _propulsion_params(kp: np.ndarray, p: PlantParams, n: int, E) -> None:
    """Engine and gearbox (kind "engine") or the battery-electric drive's scalars (kind "motor")."""
    prop = p.effective_propulsion
    P = lambda name: per_env(getattr(prop, name), n, f"propulsion.{name}")  # noqa: E731
    kp["prop_kind"] = K.PROP_MOTOR if prop.kind == "motor" else K.PROP_ENGINE
    kp["drive_axle"] = 1 if prop.driven_axle == "rear" else 0
    if prop.kind == "motor":
        kp["m_ratio"] = P("motor_gear_ratio")
        kp["m_eta"] = P("motor_drivetrain_efficiency")
        kp["aux_w"] = P("auxiliary_power_w")
        kp["lift_decel"] = P("regen_lift_off_decel_mps2")
        kp["fade_v"] = P("regen_fade_speed_mps")
        kp["inv_eta"] = per_env(p.power_electronics.efficiency, n, "power_electronics.efficiency")
        kp["inv_eta_r"] = D.regen_efficiencies(p.power_electronics.efficiency, p.power_electronics.regen_efficiency, n)
        kp["inv_vd"] = per_env(p.power_electronics.conduction_drop_v, n, "power_electronics.conduction_drop_v")
        kp["n_gears"] = 1
        kp["gears"][:, 0] = 1.0
        return
    kp["power_max"] = E("engine", "power_max_w")
    kp["w_idle"] = E("engine", "idle_speed_rpm") * K.RAD_PER_RPM
    kp["w_max"] = E("engine", "max_speed_rpm") * K.RAD_PER_RPM
    kp["final_drive"] = E("engine", "final_drive_ratio")
    kp["eta"] = E("engine", "driveline_efficiency")
    kp["drag0"] = E("engine", "drag_torque_nm")
    kp["drag_slope"] = E("engine", "drag_torque_per_krpm_nm")
    kp["w_up"] = E("engine", "upshift_speed_rpm") * K.RAD_PER_RPM
    kp["w_down"] = E("engine", "downshift_speed_rpm") * K.RAD_PER_RPM
    kp["n_gears"] = len(p.engine.gear_ratios)
    kp["gears"][:, :len(p.engine.gear_ratios)] = np.asarray(p.engine.gear_ratios)[None, :]


def kernel_params(p: PlantParams, n: int, road: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """Per-env kernel record from validated parameters (derived quantities computed once here)."""
    kp = np.zeros(n, dtype=K.kernel_param_dtype())
    E = lambda sec, name: per_env(getattr(getattr(p, sec), name), n, f"{sec}.{name}")  # noqa: E731
    dt = E("sim", "physics_dt_s")
    kp["dt"] = dt
    kp["mass"] = E("chassis", "mass_kg")
    kp["wheelbase"] = E("chassis", "wheelbase_m")
    kp["cg_height"] = E("chassis", "cg_height_m")
    kp["front_frac"] = E("chassis", "front_static_load_fraction")
    kp["half_rho_cda"] = 0.5 * E("chassis", "air_density_kg_m3") * E("chassis", "drag_area_m2")
    kp["c_roll"] = E("chassis", "rolling_resistance_coefficient")
    kp["g"] = E("chassis", "gravity_mps2")
    rf, rr = E("wheel", "front_rolling_radius_m"), E("wheel", "rear_rolling_radius_m")
    kp["radius"] = np.stack([rf, rf, rr, rr], axis=1)
    jf, jr = E("wheel", "front_inertia_kg_m2"), E("wheel", "rear_inertia_kg_m2")
    kp["inertia"] = np.stack([jf, jf, jr, jr], axis=1)
    kp["slip_floor"] = E("wheel", "slip_speed_floor_mps")
    kp["road"] = road
    # OEM brakes, Eq 3.1: T = n p A (m mu) r with m = 2 pads
    kp["pedal_max"] = E("oem_brake", "pedal_travel_max_m")
    kp["rear_knee"] = E("oem_brake", "rear_knee_pa")
    kp["rear_slope"] = E("oem_brake", "rear_slope_above_knee")
    kp["alpha_oem"] = 1.0 - np.exp(-dt / E("oem_brake", "hydraulic_time_constant_s"))

    def gain(sec: str) -> np.ndarray:
        g = [caliper_gain_m3(lambda name: E(sec, name), ax) for ax in ("front", "rear")]
        return np.stack([g[0], g[0], g[1], g[1]], axis=1)

    kp["oem_gain"] = gain("oem_brake")
    _load_factor_params(kp, "oem", E, "oem_brake")
    kp["mu_pad_w"] = E("oem_brake", "friction_pad_temperature_weight")
    kp["oem_mu_scale"] = E("oem_brake", "pad_mu_scale_ratio")
    kp["oem_mu_fade"] = E("oem_brake", "pad_mu_fade_per_k2")
    _abs_params(kp, p, E, dt)
    kp["ripple_phase"] = np.stack([np.random.default_rng([int(s), 7]).random(4) for s in seeds])
    if p.has_ehb:
        _ehb_params(kp, p, E, dt, gain)
    # else no EHB: zero gain and pressure bound; the actuator never leaves zero pressure
    _propulsion_params(kp, p, n, E)
    # driver
    dper = np.maximum(np.round(E("driver", "period_s") / dt), 1).astype(np.int64)
    kp["drv_period_steps"] = dper
    kp["drv_delay"] = np.round(E("driver", "reaction_delay_s") / (dper * dt)).astype(np.int64)
    kp["preview"] = E("driver", "preview_s")
    kp["k_speed"] = E("driver", "speed_gain_per_s")
    kp["k_int"] = E("driver", "integral_gain_per_s2")
    kp["pedal_rate_dt"] = E("driver", "pedal_rate_max_mps") * dt
    kp["throttle_rate_dt"] = E("driver", "throttle_rate_max_per_s") * dt
    kp["coast_band"] = E("driver", "coast_band_mps2")
    kp["nominal_gain"] = E("driver", "nominal_decel_per_pressure_mps2_per_pa")
    # sensors
    sper = np.maximum(np.round(E("sensors", "period_s") / dt), 1).astype(np.int64)
    kp["sens_period_steps"] = sper
    kp["tw_delay"] = E("sensors", "torque_wheel_delay_s") / (sper * dt)
    kp["sig_delay"] = E("sensors", "signal_delay_s") / (sper * dt)
    kp["tw_noise"] = E("sensors", "torque_wheel_noise_nm")
    kp["p_noise"] = E("sensors", "pressure_noise_pa")
    kp["p_quant"] = E("sensors", "pressure_quantum_pa")
    kp["a_noise"] = E("sensors", "accel_noise_mps2")
    kp["w_noise"] = E("sensors", "wheel_speed_noise_rad_s")
    kp["pedal_quant"] = E("sensors", "pedal_quantum_m")
    kp["thermal_steps"] = np.maximum(np.round(E("sim", "thermal_period_s") / dt), 1).astype(np.int64)
    kp["ambient"] = E("sim", "ambient_temperature_c")
    kp["seed"] = seeds
    return kp


def _aux_trace(s: Scenario) -> np.ndarray | None:
    """A scenario's optional auxiliary load trace meta["aux_power_w"], (K,) W >= 0 on its time grid."""
    a = s.meta.get("aux_power_w") if isinstance(s.meta, dict) else None
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape != s.time_s.shape or not np.all(np.isfinite(a)) or np.any(a < 0.0):
        raise ValueError(f"Scenario {s.name!r}: meta['aux_power_w'] must be finite, >= 0 W, shape "
                         f"{s.time_s.shape}, got shape {a.shape}")
    return a


def _no_chain() -> tuple:
    """Zero-length chain arrays of the kernel's chain types: the plant runs without an emulation chain."""
    from . import driveline as D

    z = np.zeros
    return (z(0, K.CHAIN_STATE_DTYPE), z(0, K.CHAIN_PARAM_DTYPE), z(0, D.MOTOR_PARAM_DTYPE),
            z((0, K.MAX_MOTORS), D.MOTOR_THERMAL_DTYPE), z((0, K.MAX_MOTORS), D.MOTOR_LIMITS_DTYPE),
            z((0, K.MAX_MOTORS), D.MOTOR_ELECTRICAL_DTYPE), z(0, D.BATTERY_PARAM_DTYPE), z(0, D.BATTERY_STATE_DTYPE),
            z(2), z(2), z((2, 2)), z((2, 2)), z((0, K.MAX_MOTORS)), 0.01, 1)


def kernel_tables(params: PlantParams) -> tuple:
    """Tables shared by all envs: pedal map, OEM pad friction per axle, engine torque curve (kernel order)."""
    ob = params.oem_brake
    mu_rows = [np.asarray(ob.front_pad_mu_vs_temperature), np.asarray(ob.rear_pad_mu_vs_temperature)]
    km = max(len(r) for r in mu_rows)
    mu = np.stack([np.vstack([r, np.repeat(r[-1:], km - len(r), axis=0)]) for r in mu_rows])
    pm = np.asarray(ob.pedal_map_front_pa)
    tc = np.asarray(params.engine.torque_curve_nm if params.engine is not None else ((0.0, 0.0), (1.0, 0.0)))
    return (np.ascontiguousarray(pm[:, 0]), np.ascontiguousarray(pm[:, 1]),
            np.ascontiguousarray(mu[:, :, 0]), np.ascontiguousarray(mu[:, :, 1]),
            np.ascontiguousarray(tc[:, 0]), np.ascontiguousarray(tc[:, 1]))


class Plant:
    """N simulated cars, each on its own scenario and road.

    Arguments:
        params: a validated PlantParams (per-env fields allowed).
        n_envs: batch size (default: what the params imply).
        seed: base seed; env i uses seed + i unless `seeds` gives one per env.

    A battery-electric car (params.propulsion_kind == "motor", `is_bev`) keeps its driveline state in
    vehicle.driveline records: `battery` (BATTERY_STATE_DTYPE: SOC, current, terminal voltage, energies) and
    `motor_thermal` (MOTOR_THERMAL_DTYPE), with `initial_soc_percent` from the last reset; hosts command
    regen through `advance(..., regen_torque_request_nm=...)`.
    """

    def __init__(self, params: PlantParams, n_envs: int | None = None, seed: int = 0,
                 seeds: Sequence[int] | None = None) -> None:
        implied = params.n_envs
        n = n_envs if n_envs is not None else implied
        if implied not in (1, n):
            raise ValueError(f"n_envs = {n} but the parameters hold per-env values for {implied} envs")
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n_envs = {n!r}: expected a positive integer")
        self.params = params
        self.n = int(n)
        self.seeds = (np.asarray(seeds, dtype=np.int64) if seeds is not None
                      else seed + np.arange(self.n, dtype=np.int64))
        if self.seeds.shape != (self.n,):
            raise ValueError(f"seeds has shape {self.seeds.shape}, expected ({self.n},)")
        self.dt_s = float(np.max(per_env(params.sim.physics_dt_s, self.n)))
        self.net = build_network(params, self.n)
        self._net_tuple = self.net.as_tuple()
        self._no_chain = _no_chain()
        self._tables = kernel_tables(params)
        self.state = np.zeros(self.n, dtype=K.STATE_DTYPE)
        self.kp: np.ndarray | None = None
        self.ext_request_pa = np.zeros((self.n, 4))
        self.ext_regen_nm = np.zeros(self.n)
        # battery-electric drive: vehicle.driveline parameter records and state (zeros for an engine car)
        self.is_bev = params.propulsion_kind == "motor"
        if self.is_bev:
            self.motor_records = D.motor_records(params.motor, self.n)
            self.battery_records = D.battery_records(params.battery, self.n)
            ocv = np.asarray(params.battery.ocv_vs_soc_cell_v, dtype=np.float64)
        else:
            self.motor_records = np.zeros(self.n, dtype=D.MOTOR_PARAM_DTYPE)
            self.battery_records = np.zeros(self.n, dtype=D.BATTERY_PARAM_DTYPE)
            ocv = np.array([[0.0, 0.0], [100.0, 0.0]])
        self._soc_table = np.ascontiguousarray(ocv[:, 0])
        self._ocv_table = np.ascontiguousarray(ocv[:, 1])
        self.motor_thermal = np.zeros(self.n, dtype=D.MOTOR_THERMAL_DTYPE)
        self.battery = np.zeros(self.n, dtype=D.BATTERY_STATE_DTYPE)
        self._motor_limits = np.zeros(self.n, dtype=D.MOTOR_LIMITS_DTYPE)
        self._motor_electrical = np.zeros(self.n, dtype=D.MOTOR_ELECTRICAL_DTYPE)
        self.sc_aux = np.zeros((1, 1))
        self.initial_soc_percent = np.zeros(self.n)
        self.meas = np.zeros((self.n, K.N_MEAS))
        self._no_log = np.zeros((self.n, 0, K.N_LOG))
        self._log_count = np.zeros(self.n, dtype=np.int64)

    # ------------------------------------------------------------------ set-up
    def reset(self, scenario: Scenario | Sequence[Scenario], road: str | Sequence = "dry",
              initial_temperature_c: float | Sequence[float] | None = None,
              initial_soc_percent: float | Sequence[float] | None = None,
              initial_battery_temperature_c: float | Sequence[float] | None = None) -> None:
        """Start every env at the beginning of its scenario (one for all, or one per env).

        A battery-electric car starts at `initial_soc_percent` (default battery.initial_soc_percent) with
        its motor at the coolant temperature and its battery pack at initial_battery_temperature_c (default:
        initial_temperature_c, the discs' start, itself each env's ambient by default); a scenario's
        meta["aux_power_w"] (K,) trace, if any, adds to propulsion.auxiliary_power_w.
        """
        scen = [scenario] * self.n if isinstance(scenario, Scenario) else list(scenario)
        if len(scen) != self.n:
            raise ValueError(f"{len(scen)} scenarios for {self.n} envs")
        uniq: dict[int, int] = {}
        rows = []
        for s in scen:
            if id(s) not in uniq:
                uniq[id(s)] = len(rows)
                rows.append(s)
        self.set_scenarios(rows)
        self.reset_envs(np.arange(self.n), np.array([uniq[id(s)] for s in scen]), road=road,
                        initial_temperature_c=initial_temperature_c, initial_soc_percent=initial_soc_percent,
                        initial_battery_temperature_c=initial_battery_temperature_c)

    def set_scenarios(self, pool: Sequence[Scenario]) -> None:
        """Load a pool of scenarios as kernel tables; `reset_envs` then starts envs on rows of it.

        All envs are placed on row 0 at rest until reset_envs starts them (the kernel parameters are rebuilt
        from the params, so per-env settings from earlier resets are cleared).
        """
        rows = list(pool)
        if not rows or not all(isinstance(s, Scenario) for s in rows):
            raise ValueError("set_scenarios: expected a non-empty sequence of vehicle.scenario.Scenario")
        self.pool = rows
        self.kp = kernel_params(self.params, self.n, surface_coefficients("dry", self.n), self.seeds)
        nr = len(rows)
        kmax = max(len(s.time_s) for s in rows)

        def table(get, width=None):
            present = [get(s) is not None for s in rows]
            shape = (nr, kmax if any(present) else 1) + ((width,) if width else ())
            out = np.zeros(shape)
            for r, s in enumerate(rows):
                src = get(s)
                if src is not None:
                    out[r, : len(src)] = src
                    out[r, len(src):] = src[-1]
            return out

        self.sc_speed = table(lambda s: s.target_speed_mps)
        self.sc_grade = table(lambda s: s.grade)
        self.sc_pedal = table(lambda s: s.pedal_travel_m)
        self.sc_throttle = table(lambda s: s.throttle)
        any_ehb = any(s.ehb_pressure_pa is not None for s in rows)
        self.sc_ehb = table(lambda s: s.ehb_pressure_pa, 4) if any_ehb else np.zeros((nr, 1, 1))
        self.sc_dt = np.array([s.dt_s for s in rows])
        self.sc_len = np.array([len(s.time_s) for s in rows], dtype=np.int64)
        self.sc_mode = np.array([1 if s.mode == "replay" else 0 for s in rows], dtype=np.int64)
        self.sc_neutral = np.array([1 if s.neutral else 0 for s in rows], dtype=np.int64)
        self.sc_aux = table(lambda s: _aux_trace(s))
        self.sc_row = np.zeros(self.n, dtype=np.int64)
        self.scenarios = [rows[0]] * self.n
        ke = int(self.kp["ehb_dead_steps"].max()) + 2
        kd = int(self.kp["drv_delay"].max()) + 2
        ks = int(math.ceil(max(self.kp["tw_delay"].max(), self.kp["sig_delay"].max()))) + 3
        self.ehb_buf = np.zeros((self.n, 4, ke))
        self.drv_buf = np.zeros((self.n, 2, kd))
        self.sens_buf = np.zeros((self.n, K.N_MEAS, ks))
        self.heat0_j = np.zeros(self.n)
        self.energy0_j = np.zeros(self.n)

    def reset_envs(self, env_ids: Sequence[int] | np.ndarray, rows: Sequence[int] | np.ndarray | int = 0,
                   road: str | Sequence | None = None, initial_temperature_c: float | Sequence[float] | None = None,
                   initial_soc_percent: float | Sequence[float] | None = None,
                   overrides: dict[str, Sequence[float]] | None = None,
                   initial_battery_temperature_c: float | Sequence[float] | None = None) -> None:
        """Restart envs `env_ids` at the start of pool rows `rows`, leaving every other env untouched.

        road: surface spec(s) for these envs (None keeps theirs); overrides: per-env values for the scalar
        parameters in RANDOMISABLE ("chassis.mass_kg", "sim.ambient_temperature_c", ...), range-checked.
        All inputs are validated before any state changes.
        """
        if self.kp is None:
            raise RuntimeError("Plant.set_scenarios(pool) or Plant.reset(scenario) must be called first")
        idx = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            return
        if np.any(idx < 0) or np.any(idx >= self.n) or len(np.unique(idx)) != idx.size:
            raise ValueError(f"env_ids = {idx.tolist()}: expected distinct indices in [0, {self.n})")
        m = idx.size
        r = np.broadcast_to(np.asarray(rows, dtype=np.int64), (m,)).copy()
        if np.any(r < 0) or np.any(r >= len(self.pool)):
            raise ValueError(f"rows = {r.tolist()}: expected pool rows in [0, {len(self.pool)})")
        road_c = surface_coefficients(road, m) if road is not None else None
        temp0 = None if initial_temperature_c is None else per_env(initial_temperature_c, m, "initial_temperature_c")
        if temp0 is not None and (not np.all(np.isfinite(temp0)) or np.any(temp0 < -60) or np.any(temp0 > 1000)):
            raise ValueError(f"initial_temperature_c = {np.asarray(temp0).tolist()}: expected degC in [-60, 1000]")
        tbat0 = None if initial_battery_temperature_c is None else \
            per_env(initial_battery_temperature_c, m, "initial_battery_temperature_c")
        if tbat0 is not None and (not np.all(np.isfinite(tbat0)) or np.any(tbat0 < -60) or np.any(tbat0 > 150)):
            raise ValueError(f"initial_battery_temperature_c = {np.asarray(tbat0).tolist()}: expected degC in "
                             "[-60, 150]")
        soc0 = self._check_soc(initial_soc_percent, m)
        kp_vals = {}
        for name, vals in (overrides or {}).items():
            if name not in RANDOMISABLE:
                raise ValueError(f"overrides: {name!r} cannot be set per reset; expected one of {list(RANDOMISABLE)}")
            sec, fld = name.split(".")
            lo, hi = type(getattr(self.params, sec)).__dataclass_fields__[fld].metadata["range"]
            v = per_env(vals, m, name)
            if not np.all(np.isfinite(v)) or np.any(v < lo) or np.any(v > hi):
                raise ValueError(f"{name} = {np.asarray(v).tolist()}: expected values in [{lo}, {hi}]")
            if name == "chassis.air_density_kg_m3":
                v = 0.5 * v * per_env(self.params.chassis.drag_area_m2, self.n)[idx]
            kp_vals[RANDOMISABLE[name]] = v
        # all inputs valid: change state
        kp, st = self.kp, self.state
        if road_c is not None:
            kp["road"][idx] = road_c
        for f, v in kp_vals.items():
            kp[f][idx] = v
        self.sc_row[idx] = r
        for j, i in enumerate(idx):
            self.scenarios[i] = self.pool[r[j]]
        st[idx] = np.zeros(1, dtype=K.STATE_DTYPE)[0]
        v0 = np.array([self.pool[k].initial_speed_mps for k in r])
        st["v"][idx] = v0
        st["omega"][idx] = v0[:, None] / kp["radius"][idx]
        st["abs_v_ref"][idx] = v0  # the ABS reference starts at the car's speed (then slope-limited)
        gear = np.ones(m, dtype=np.int64)  # start in the gear the shift schedule would hold at this speed
        for j, i in enumerate(idx):
            w_wh = v0[j] / kp["radius"][i, 0]
            while gear[j] < kp["n_gears"][i] and w_wh * kp["gears"][i, gear[j] - 1] * kp["final_drive"][i] \
                    > kp["w_up"][i]:
                gear[j] += 1
        st["gear"][idx] = gear
        t0 = np.zeros(self.n)
        t0[idx] = kp["ambient"][idx] if temp0 is None else temp0
        K.init_thermal(st, kp, self._net_tuple, t0, idx)
        K.update_friction_all(st, kp, self._net_tuple, self._tables[2], self._tables[3], idx)
        for buf in (self.ehb_buf, self.drv_buf, self.sens_buf, self.meas, self.ext_request_pa, self.ext_regen_nm):
            buf[idx] = 0.0
        self._reset_driveline(soc0, idx, t0[idx] if tbat0 is None else np.asarray(tbat0, dtype=np.float64))
        # until the first sensor sample the sensors read the initial state, noiseless
        self.meas[idx, K.M_SPEED] = v0
        self.meas[idx, K.M_OMEGA:K.M_OMEGA + 4] = st["omega"][idx]
        if self.is_bev:
            self.meas[idx, K.M_SOC] = self.battery["soc_percent"][idx]
            self.meas[idx, K.M_TWIND] = self.motor_thermal["winding_temperature_c"][idx]
        self.heat0_j[idx] = K.stored_heat(st, self._net_tuple, idx)
        self.energy0_j[idx] = self.mechanical_energy_j(idx)

    def _check_soc(self, initial_soc_percent, m: int) -> np.ndarray | None:
        if initial_soc_percent is None:
            return None
        if not self.is_bev:
            raise ValueError("initial_soc_percent: this car has no traction battery (propulsion.kind 'engine')")
        soc0 = per_env(initial_soc_percent, m, "initial_soc_percent")
        if np.any(~np.isfinite(soc0)) or np.any(soc0 < 0.0) or np.any(soc0 > 100.0):
            raise ValueError(f"initial_soc_percent = {np.asarray(soc0).tolist()}: expected numbers in [0, 100]")
        return np.asarray(soc0, dtype=np.float64)

    def _reset_driveline(self, soc0: np.ndarray | None, idx: np.ndarray, temp0: np.ndarray) -> None:
        """Motor at its coolant temperature, battery at SOC soc0 (None: its preset's) and temperature temp0."""
        for rec, dt in ((self.motor_thermal, D.MOTOR_THERMAL_DTYPE), (self.battery, D.BATTERY_STATE_DTYPE),
                        (self._motor_limits, D.MOTOR_LIMITS_DTYPE), (self._motor_electrical, D.MOTOR_ELECTRICAL_DTYPE)):
            rec[idx] = np.zeros(1, dtype=dt)[0]
        if not self.is_bev:
            return
        mr, br = self.motor_records, self.battery_records
        for f in ("winding_temperature_c", "rotor_temperature_c", "housing_temperature_c"):
            self.motor_thermal[f][idx] = mr["coolant_temperature_c"][idx]
        sub = self.motor_thermal[idx]
        D.motor_thermal_limits(mr[idx], sub)
        self.motor_thermal[idx] = sub
        self.battery["soc_percent"][idx] = br["initial_soc_percent"][idx] if soc0 is None else soc0
        self.battery["capacity_ah"][idx] = br["capacity_ah"][idx]
        self.battery["temperature_c"][idx] = temp0
        self.initial_soc_percent[idx] = self.battery["soc_percent"][idx]
        # the kernel refreshes the battery limits (OCV, current and power limits) at each advance

    # ------------------------------------------------------------------ stepping
    def advance(self, n_steps: int, ehb_request_pa: np.ndarray | None = None, log: np.ndarray | None = None,
                log_stride: int = 0, regen_torque_request_nm: np.ndarray | None = None,
                chain: tuple | None = None) -> None:
        """Advance all envs by n_steps physics steps, holding the given requests.

        ehb_request_pa: (N, 4) EHB pressure requests (ignored by a car without EHB).
        regen_torque_request_nm: (N,) regen braking torque at the motor, >= 0 (a magnitude, opposing the
            rotation), added to the car's own lift-off regen and saturated by the motor's limits; held
            until the next request. Battery-electric cars only (kind "motor"); an engine car ignores it
            (the thesis car emulates regen through the EHB).
        chain: (chain arrays, chain thermal network) as vehicle.chain.advance_plant_and_chain builds them; the
            chain then runs every chain period inside the step loop and its requests replace the ones above.
        """
        if self.kp is None:
            raise RuntimeError("Plant.reset(scenario) must be called before advance()")
        if regen_torque_request_nm is not None:
            rq = np.asarray(regen_torque_request_nm, dtype=np.float64)
            if rq.shape != (self.n,):
                raise ValueError(f"regen_torque_request_nm has shape {rq.shape}, expected ({self.n},)")
            if not np.all(np.isfinite(rq)) or np.any(rq < 0.0):
                raise ValueError("regen_torque_request_nm must be finite and >= 0 (a braking torque magnitude)")
            self.ext_regen_nm[...] = rq
        if ehb_request_pa is not None:
            req = np.asarray(ehb_request_pa, dtype=np.float64)
            if req.shape != (self.n, 4):
                raise ValueError(f"ehb_request_pa has shape {req.shape}, expected ({self.n}, 4)")
            if not np.all(np.isfinite(req)):
                raise ValueError("ehb_request_pa holds NaN or inf")
            self.ext_request_pa[...] = req
        self._kernel(int(n_steps))(*self.kernel_args(int(n_steps), log, log_stride, chain))

    def _kernel(self, n_steps: int):
        return K.advance if self.n > 1 and self.n * n_steps >= PARALLEL_MIN_ENV_STEPS else K.advance_serial

    def kernel_args(self, n_steps: int, log: np.ndarray | None = None, log_stride: int = 0,
                    chain: tuple | None = None) -> tuple:
        """The step kernel's arguments: the plant's arrays by reference, requests from ext_request_pa and
        ext_regen_nm (what `advance` validated into them)."""
        if self.kp is None:
            raise RuntimeError("Plant.reset(scenario) must be called before advance()")
        lg = self._no_log if log is None else log
        return (self.state, self.kp, int(n_steps), self.ext_request_pa, self.sc_row, self.sc_speed, self.sc_grade,
                self.sc_pedal, self.sc_throttle, self.sc_ehb, self.sc_dt, self.sc_len, self.sc_mode,
                self.sc_neutral, self.ehb_buf, self.drv_buf, self.sens_buf, self.meas, lg, int(log_stride),
                self._log_count, self._net_tuple, self._tables, self._ev(),
                self._no_chain if chain is None else chain[0], self._net_tuple if chain is None else chain[1])

    def _ev(self) -> tuple:
        return (self.motor_records, self.battery_records, self.motor_thermal, self.battery, self._motor_limits,
                self._motor_electrical, self._soc_table, self._ocv_table, self.ext_regen_nm, self.sc_aux)

    # ------------------------------------------------------------------ bookkeeping
    @property
    def time_s(self) -> np.ndarray:
        return self.state["t"].copy()

    def mechanical_energy_j(self, env_ids: np.ndarray | None = None) -> np.ndarray:
        """Kinetic (translation and wheel rotation) plus potential energy per env (of env_ids; None: all)."""
        st, kp = (self.state, self.kp) if env_ids is None else (self.state[env_ids], self.kp[env_ids])
        return (0.5 * kp["mass"] * st["v"] ** 2 + 0.5 * (kp["inertia"] * st["omega"] ** 2).sum(axis=1)
                + kp["mass"] * kp["g"] * st["z"])

    def energy_accounts_j(self) -> dict[str, np.ndarray]:
        """Energy accounts (J) per env; the battery-electric ones are 0 for an engine car.

        drive: work of the propulsion torque at the wheels; brake_oem/brake_ehb: brake heat; tyre: slip
        loss; drag, rolling: road load; heat_in, convected: brake thermal networks. Battery-electric drive:
        motor_shaft (T omega), drivetrain_loss (= motor_shaft - drive), motor_electrical (V I at the motor
        = motor_shaft + copper_loss), copper_loss (I^2 R), inverter_loss, aux, battery_terminal (V I),
        battery_chemical (OCV I = battery_terminal + battery_loss), battery_loss (I^2 R), battery_unserved
        (power the battery could not deliver at its limits; battery_terminal + battery_unserved =
        motor_electrical + inverter_loss + aux), battery_charged (terminal energy into the battery while it
        charged), wheel_regen (regen work at the driven wheels: drive work where it is negative).
        """
        e = self.state["energy_j"]
        return {"drive": e[:, K.E_DRIVE].copy(), "brake_oem": e[:, K.E_BRAKE_OEM].copy(),
                "brake_ehb": e[:, K.E_BRAKE_EHB].copy(), "tyre": e[:, K.E_TYRE].copy(),
                "drag": e[:, K.E_DRAG].copy(), "rolling": e[:, K.E_ROLL].copy(),
                "heat_in": e[:, K.E_HEAT_IN].copy(), "convected": e[:, K.E_CONVECTED].copy(),
                "motor_shaft": e[:, K.E_SHAFT].copy(), "drivetrain_loss": e[:, K.E_DRIVETRAIN].copy(),
                "motor_electrical": e[:, K.E_MOTOR_ELEC].copy(), "copper_loss": e[:, K.E_COPPER].copy(),
                "inverter_loss": e[:, K.E_INVERTER].copy(), "aux": e[:, K.E_AUX].copy(),
                "battery_terminal": e[:, K.E_BATT_TERMINAL].copy(), "battery_chemical": e[:, K.E_BATT_CHEM].copy(),
                "battery_loss": e[:, K.E_BATT_LOSS].copy(), "battery_unserved": e[:, K.E_BATT_UNSERVED].copy(),
                "battery_charged": e[:, K.E_BATT_CHARGED].copy(), "wheel_regen": e[:, K.E_WHEEL_REGEN].copy()}

    def stored_heat_j(self) -> np.ndarray:
        return K.stored_heat(self.state, self._net_tuple, np.arange(self.n)) - self.heat0_j

    def measured(self) -> dict[str, np.ndarray]:
        """The latest sensor sample of each measured signal (vehicle.signals.MEASURED_SIGNALS)."""
        return {n: self.meas[:, j].copy() for j, n in enumerate(MEASURED_NAMES)}

    def new_log(self, n_rows: int) -> np.ndarray:
        self._log_count[...] = 0
        return np.full((self.n, n_rows, len(LOG_NAMES)), np.nan)

    @property
    def log_rows(self) -> np.ndarray:
        return self._log_count.copy()
