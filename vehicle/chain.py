"""The emulation chain: the thesis's vehicle software (ch. 4, Fig 16-17) as one batched object.

A regen torque request per motor goes through the drivetrain layout (4.8), the motor controller (4.5: drivetrain
inertia, max torque from motor physics with field weakening, battery and thermal limits), the emulated motor,
power electronics and battery (4.6-4.7), the brake-only saturation (4.8.1) and the brake model (4.3-4.4) that
turns the wheel torque into an EHB pressure with the friction coefficient of its own online thermal model, fed
by the OEM torque from the OEM pressures (Fig 25), the EHB torque and the wheel speeds. Propulsion (4.9, Eq 4.3)
with a hybridisation share makes the emulated motor drive as well, so the emulated battery discharges and
charges. Economy (4.10) and energy bookkeeping per component.

The chain is software that estimates: its car parameters are a PlantParams set of its own (equal to the
plant's by default) and it reads only named measured signals, so it runs with the simulated plant or in the
car. Its models are the same implementations the plant uses (vehicle.thermal, vehicle.kernels, vehicle.driveline).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from . import driveline as D
from . import kernels as K
from .kernels import (
    A_DISTANCE,
    ACCOUNT_NAMES,
    CHAIN_PARAM_DTYPE,
    CHAIN_STATE_DTYPE,
    MAX_MOTORS,
)
from .params import PlantParams, _choice, _f, _Validated, per_env
from .signals import CORNERS, MEASURED_INDEX
from .thermal import build_network

LAYOUTS = ("fwd1", "fwd2", "rwd1", "rwd2")  # thesis 4.8, Fig 31-34
# corner -> motor index for each layout, and the share of that motor's wheel torque the corner carries
_CORNER_MOTOR = {"fwd1": (0, 0, -1, -1), "fwd2": (0, 1, -1, -1), "rwd1": (-1, -1, 0, 0), "rwd2": (-1, -1, 0, 1)}
_CORNER_SHARE = {"fwd1": (0.5, 0.5, 0, 0), "fwd2": (1, 1, 0, 0), "rwd1": (0, 0, 0.5, 0.5), "rwd2": (0, 0, 1, 1)}
@dataclass(frozen=True, kw_only=True)
class ChainParams(_Validated):
    """Layout and software settings of the emulated electric driveline."""

    SECTION = "chain"
    layout: str = _choice(LAYOUTS, "drivetrain layout of thesis 4.8 (front/rear, one or two motors)", default="fwd1")
    motor_gear_ratio: Any = _f(1.0, 30.0, "motor speed / wheel speed (thesis 4.8)", default=8.0)
    drivetrain_inertia_kg_m2: Any = _f(0.0, 50.0, "wheel-side inertia per motor; 0 in the car, where propulsion "
                                                  "comes from the measured engine torque (thesis 4.8)", default=0.0)
    hybrid_share: Any = _f(0.0, 1.0, "share of the wheel propulsion torque given to the motors (Fig 35)",
                           default=0.3)
    auxiliary_power_w: Any = _f(0.0, 1e4, "auxiliary electrical load on the emulated battery", default=300.0)
    period_s: Any = _f(1e-3, 0.1, "chain update period (100 Hz in the car)", default=0.01)
    min_wheel_speed_rad_s: Any = _f(0.01, 10.0, "Eq 4.3 is not evaluated below this wheel speed", default=1.0)
    thermal_period_s: Any = _f(1e-3, 0.5, "the chain's disc model updates at this period (a convergence test "
                                          "shows 100 ms changes its temperatures by < 0.5 K)", default=0.1)
    booked_propulsion_efficiency: Any = _f(0.3, 1.0, "wheel-to-battery efficiency at which propulsion the emulated "
                                                     "motor does not give (the engine's 1 - hybrid_share, demand "
                                                     "beyond its drive limit) is booked as battery energy",
                                           default=0.85)
    regen_rise_limit_nm_per_s: Any = _f(0.0, 1e7, "fastest rise of the regen torque given at the wheels, per motor: "
                                              "the motor controller's torque-demand gradient limit (US 11177760 "
                                              "B2); falls are not limited; 0: no limit. The default takes the "
                                              "thesis car's full regen (1656 N m) in 0.1 s, the EHB's own total "
                                              "step response (thesis 6.4.1, 0.11 s)", default=16000.0)


@nb.njit(cache=True)
def chain_step_measured(cs, ckp, mp, ms, ml, me, bp, bs, soc_t, ocv_t, net, mu_t, mu_v, meas, regen_req, dt,
                        n_steps, p_out):
    """Advance every env's chain n_steps periods on the plant's measured-signal array (MEASURED_SIGNALS order)."""
    omega = np.empty(4)
    p_oem = np.empty(2)
    scratch = np.empty(K.WORK_SHAPE)
    for i in range(cs.shape[0]):
        for _ in range(n_steps):
            K.chain_on_measured(i, cs[i], ckp[i], mp[i], ms, ml, me, bp[i], bs[i], soc_t, ocv_t, net, mu_t, mu_v,
                                meas, omega, p_oem, regen_req, dt, scratch)
        for c in range(4):
            p_out[i, c] = cs[i].p_req[c]


INPUT_SIGNALS = ("vehicle_speed_mps", *(f"wheel_speed_{c}_rad_s" for c in CORNERS), "oem_pressure_front_pa",
                 "oem_pressure_rear_pa", "engine_torque_nm", "engine_speed_rad_s")


class EmulationChain:
    """The thesis's emulation software for N envs.

    Description:
        Turns a regen torque request per motor into EHB pressure requests per corner, and keeps the emulated
        driveline's state (motor torque, speed and temperature, battery SOC, the chain's disc temperatures).

    Arguments:
        car: the chain's belief of the car (brakes, discs, pads; equal to the plant's preset by default).
        driveline: motor, power electronics and battery (vehicle.driveline presets).
        chain: layout and software settings.
        n_envs: batch size.
    """

    def __init__(self, car: PlantParams, driveline: D.DrivelineParams, chain: ChainParams | None = None,
                 n_envs: int = 1) -> None:
        self.car, self.driveline, self.params = car, driveline, chain or ChainParams()
        n = self.n = int(n_envs)
        self.n_motors = 1 if self.params.layout.endswith("1") else 2
        self.net = build_network(car, n)
        self._net = self.net.as_tuple()
        from .plant import kernel_params, kernel_tables  # the plant's Eq 3.1 gains and friction tables

        kp = kernel_params(car, n, np.zeros((n, 4, 3)), np.zeros(n, np.int64))
        tables = kernel_tables(car)
        self._mu_t, self._mu_v = tables[2], tables[3]
        ck = np.zeros(n, dtype=CHAIN_PARAM_DTYPE)
        for f in ("ambient", "ehb_mu_peak", "ehb_mu_tpeak", "ehb_mu_curv", "ehb_mu_floor", "oem_gain", "ehb_gain",
                  "ehb_pmax", "oem_mu_scale", "oem_mu_fade"):
            ck[f] = kp[f]
        cp = self.params
        ck["gear"] = per_env(cp.motor_gear_ratio, n, "chain.motor_gear_ratio")
        ck["inertia"] = per_env(cp.drivetrain_inertia_kg_m2, n, "chain.drivetrain_inertia_kg_m2")
        ck["share"] = per_env(cp.hybrid_share, n, "chain.hybrid_share")
        ck["aux_w"] = per_env(cp.auxiliary_power_w, n, "chain.auxiliary_power_w")
        ck["w_min"] = per_env(cp.min_wheel_speed_rad_s, n, "chain.min_wheel_speed_rad_s")
        ck["eta"] = per_env(driveline.power_electronics.efficiency, n, "power_electronics.efficiency")
        ck["eta_r"] = D.regen_efficiencies(driveline.power_electronics.efficiency,
                                           driveline.power_electronics.regen_efficiency, n)
        ck["inv_vd"] = per_env(driveline.power_electronics.conduction_drop_v, n, "power_electronics.conduction_drop_v")
        ck["book_eta"] = per_env(cp.booked_propulsion_efficiency, n, "chain.booked_propulsion_efficiency")
        ck["regen_rise"] = per_env(cp.regen_rise_limit_nm_per_s, n, "chain.regen_rise_limit_nm_per_s")
        ck["ehb_actuates"] = int(car.has_ehb and car.propulsion_kind != "motor")
        ck["n_motors"] = self.n_motors
        ck["corner_motor"] = np.asarray(_CORNER_MOTOR[cp.layout])[None, :]
        ck["corner_share"] = np.asarray(_CORNER_SHARE[cp.layout], dtype=float)[None, :]
        self.dt_s = float(np.max(per_env(cp.period_s, n)))
        ck["thermal_every"] = max(1, int(round(float(np.max(per_env(cp.thermal_period_s, n))) / self.dt_s)))
        self.kp = ck
        self.motor = D.motor_records(driveline.motor, n)
        self.battery = D.battery_records(driveline.battery, n)
        table = np.asarray(driveline.battery.ocv_vs_soc_cell_v, dtype=np.float64)
        self._soc_t, self._ocv_t = np.ascontiguousarray(table[:, 0]), np.ascontiguousarray(table[:, 1])
        self.reset()

    def reset(self, initial_soc_percent: Any = None, initial_temperature_c: Any = None,
              env_ids: Any = None) -> None:
        """Restart the chain of envs `env_ids` (None: all): disc model at initial_temperature_c (default the
        ambient), motor at its coolant temperature, battery at initial_soc_percent (default its preset's)."""
        n = self.n
        if not hasattr(self, "state"):  # allocated once: hosts may hold references to these arrays
            self.state = np.zeros(n, dtype=CHAIN_STATE_DTYPE)
            self.motor_thermal = np.zeros((n, MAX_MOTORS), dtype=D.MOTOR_THERMAL_DTYPE)
            self._limits = np.zeros((n, MAX_MOTORS), dtype=D.MOTOR_LIMITS_DTYPE)
            self._elec = np.zeros((n, MAX_MOTORS), dtype=D.MOTOR_ELECTRICAL_DTYPE)
            self.battery_state = np.zeros(n, dtype=D.BATTERY_STATE_DTYPE)
            self.initial_soc_percent = np.zeros(n)
            self.pressure_request_pa = np.zeros((n, 4))
        idx = np.arange(n) if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if np.any(idx < 0) or np.any(idx >= n):
            raise ValueError(f"env_ids = {idx.tolist()}: expected indices in [0, {n})")
        m = idx.size
        temp0 = np.zeros(n)
        temp0[idx] = (self.kp["ambient"][idx] if initial_temperature_c is None
                      else per_env(initial_temperature_c, m, "initial_temperature_c"))
        soc0 = self.battery["initial_soc_percent"][idx] if initial_soc_percent is None else \
            per_env(initial_soc_percent, m, "initial_soc_percent")
        if not np.all(np.isfinite(soc0)) or np.any(soc0 < 0.0) or np.any(soc0 > 100.0):
            raise ValueError(f"initial_soc_percent = {np.asarray(soc0).tolist()}: expected numbers in [0, 100]")
        self.state[idx] = np.zeros(1, dtype=CHAIN_STATE_DTYPE)[0]
        K.init_thermal(self.state, self.kp, self._net, temp0, idx)
        K.update_friction_all(self.state, self.kp, self._net, self._mu_t, self._mu_v, idx)
        for rec, dt in ((self.motor_thermal, D.MOTOR_THERMAL_DTYPE), (self._limits, D.MOTOR_LIMITS_DTYPE),
                        (self._elec, D.MOTOR_ELECTRICAL_DTYPE)):
            rec[idx] = np.zeros(1, dtype=dt)[0]
        for f in ("winding_temperature_c", "rotor_temperature_c", "housing_temperature_c"):
            self.motor_thermal[f][idx] = self.motor["coolant_temperature_c"][idx, None]
        self.motor_thermal["thermal_current_limit_a"][idx] = self.motor["rated_current_a"][idx, None]
        self.battery_state[idx] = np.zeros(1, dtype=D.BATTERY_STATE_DTYPE)[0]
        self.battery_state["soc_percent"][idx] = soc0
        self.battery_state["capacity_ah"][idx] = self.battery["capacity_ah"][idx]
        self.battery_state["temperature_c"][idx] = temp0[idx]
        self.initial_soc_percent[idx] = soc0
        sub_b, sub_s = self.battery[idx], self.battery_state[idx]
        D.battery_limits(sub_b, sub_s, self._soc_t, self._ocv_t, self.dt_s)
        self.battery_state[idx] = sub_s
        self.pressure_request_pa[idx] = 0.0

    # ------------------------------------------------------------------ stepping
    def _regen(self, regen_request_nm: Any) -> np.ndarray:
        r = np.asarray(regen_request_nm, dtype=np.float64)
        if r.ndim == 1 and self.n_motors == 1 and r.shape == (self.n,):
            r = r[:, None]
        if r.shape != (self.n, self.n_motors):
            raise ValueError(f"regen_request_nm has shape {r.shape}, expected ({self.n}, {self.n_motors}) "
                             f"for layout {self.params.layout!r}")
        if not np.all(np.isfinite(r)) or np.any(r < 0):
            raise ValueError("regen_request_nm must be finite and >= 0 (a brake torque magnitude at the wheel, Nm)")
        out = np.zeros((self.n, MAX_MOTORS))
        out[:, : self.n_motors] = r
        return out

    def step_measured(self, meas: np.ndarray, regen_request_nm: Any, n_steps: int = 1) -> np.ndarray:
        """Advance n_steps chain periods on a measured-signal array (vehicle.signals.MEASURED_SIGNALS order)."""
        meas = np.asarray(meas, dtype=np.float64)
        if meas.ndim != 2 or meas.shape[0] != self.n:
            raise ValueError(f"meas has shape {meas.shape}, expected ({self.n}, n_signals)")
        return self.advance_measured(meas, self._regen(regen_request_nm), n_steps).copy()

    def advance_measured(self, meas: np.ndarray, regen_wheel_nm: np.ndarray, n_steps: int = 1) -> np.ndarray:
        """step_measured without its argument checks, for a real-time host that keeps its inputs valid itself:
        meas (N, n_signals) float64, regen_wheel_nm (N, MAX_MOTORS) finite wheel torques >= 0 (Nm). Returns the
        chain's own (N, 4) pressure-request buffer (Pa; overwritten by the next step)."""
        chain_step_measured(self.state, self.kp, self.motor, self.motor_thermal, self._limits, self._elec,
                            self.battery, self.battery_state, self._soc_t, self._ocv_t, self._net, self._mu_t,
                            self._mu_v, meas, regen_wheel_nm, self.dt_s, int(n_steps), self.pressure_request_pa)
        return self.pressure_request_pa

    def step(self, signals: Mapping[str, Any], regen_request_nm: Any, n_steps: int = 1) -> np.ndarray:
        """Advance on named signals (INPUT_SIGNALS; e.g. decoded from CAN in the car); returns (N, 4) Pa."""
        missing = [s for s in INPUT_SIGNALS if s not in signals]
        if missing:
            raise ValueError(f"chain input lacks signal(s) {missing}; expected {list(INPUT_SIGNALS)}")
        meas = np.zeros((self.n, max(MEASURED_INDEX.values()) + 1))
        for name in INPUT_SIGNALS:
            v = np.broadcast_to(np.asarray(signals[name], dtype=np.float64), (self.n,))
            if not np.all(np.isfinite(v)):
                raise ValueError(f"chain input {name} holds NaN or inf")
            meas[:, MEASURED_INDEX[name]] = v
        return self.step_measured(meas, regen_request_nm, n_steps)

    def kernel_args(self, regen_wheel_nm: np.ndarray, physics_steps_per_period: int) -> tuple:
        """(chain arrays, chain thermal network) for Plant.advance(chain=...): the chain then runs inside the
        plant's step loop every physics_steps_per_period steps on the regen requests held in regen_wheel_nm,
        an (N, MAX_MOTORS) wheel-torque array (Nm, >= 0) the host may change in place between calls."""
        chn = (self.state, self.kp, self.motor, self.motor_thermal, self._limits, self._elec, self.battery,
               self.battery_state, self._soc_t, self._ocv_t, self._mu_t, self._mu_v, regen_wheel_nm, self.dt_s,
               int(physics_steps_per_period))
        return chn, self._net

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> dict[str, np.ndarray]:
        """The emulated driveline's named state."""
        s, b, nm = self.state, self.battery_state, self.n_motors
        out = {f"ehb_request_{c}_pa": s["p_req"][:, k].copy() for k, c in enumerate(CORNERS)}
        out.update({f"chain_oem_torque_{c}_nm": s["t_oem"][:, k].copy() for k, c in enumerate(CORNERS)})
        out.update({f"chain_ehb_torque_{c}_nm": s["t_ehb"][:, k].copy() for k, c in enumerate(CORNERS)})
        out.update({f"chain_mu_ehb_{c}": s["mu_ehb"][:, k].copy() for k, c in enumerate(CORNERS)})
        for k, c in enumerate(CORNERS):
            nd = int(self.net.n_disc[k])
            m = self.net.mass_kg[:, k, :nd]
            out[f"chain_disc_temperature_{c}_c"] = (m * s["temp"][:, k, :nd]).sum(axis=1) / m.sum(axis=1)
        for m in range(nm):
            out[f"motor{m}_torque_nm"] = s["motor_torque"][:, m].copy()
            out[f"motor{m}_speed_rad_s"] = s["motor_speed"][:, m].copy()
            out[f"motor{m}_wheel_torque_nm"] = s["wheel_torque"][:, m].copy()
            out[f"motor{m}_regen_wheel_torque_nm"] = s["regen_wheel"][:, m].copy()
            out[f"motor{m}_regen_available_wheel_nm"] = s["regen_available"][:, m].copy()
            out[f"motor{m}_current_a"] = s["motor_current"][:, m].copy()
            out[f"motor{m}_field_factor"] = s["field_factor"][:, m].copy()
            out[f"motor{m}_winding_temperature_c"] = self.motor_thermal["winding_temperature_c"][:, m].copy()
        out["propulsion_wheel_torque_nm"] = s["t_prop_wheel"].copy()
        out["soc_percent"] = b["soc_percent"].copy()
        out["battery_voltage_v"] = b["terminal_voltage_v"].copy()
        out["battery_current_a"] = b["current_a"].copy()
        out["battery_max_voltage_v"] = b["open_circuit_voltage_v"].copy()
        return out

    def energy_accounts_j(self) -> dict[str, np.ndarray]:
        """Energy per component (J; distance in m): motor work, losses, battery in/out and chemical energy."""
        acc = {n: self.state["acc_j"][:, k].copy() for k, n in enumerate(ACCOUNT_NAMES)}
        b = self.battery_state
        acc.update(battery_chemical=b["chemical_energy_j"].copy(), battery_resistive_loss=b["resistive_loss_j"].copy(),
                   battery_terminal=b["terminal_energy_j"].copy())
        return acc

    def economy(self) -> tuple[np.ndarray, np.ndarray]:
        """(range m, consumption kWh/100 km) by the thesis 4.10 formulas since reset."""
        d = self.state["acc_j"][:, A_DISTANCE]
        vmax = D.pack_ocv_v(self.battery, 100.0, self._soc_t, self._ocv_t)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = D.electric_range_m(d, self.initial_soc_percent, self.battery_state["soc_percent"],
                                   self.battery["soc_max_percent"], self.battery["soc_min_percent"])
            c = D.consumption_kwh_per_100km(d, self.initial_soc_percent, self.battery_state["soc_percent"], vmax,
                                            self.battery["capacity_ah"])
        return np.asarray(r), np.asarray(c)


def advance_plant_and_chain(plant, chain: EmulationChain, regen_request_nm: Any, n_periods: int,
                            log: np.ndarray | None = None, log_stride: int = 0) -> None:
    """Advance plant and chain together by n_periods chain periods with a held regen request (N, n_motors),
    all inside one compiled loop (what the environments call every control period)."""
    if chain.n != plant.n:
        raise ValueError(f"chain has {chain.n} envs, plant {plant.n}")
    steps = int(round(chain.dt_s / plant.dt_s))
    if steps < 1 or abs(steps * plant.dt_s - chain.dt_s) > 1e-9:
        raise ValueError(f"chain period {chain.dt_s} s must be a whole number of physics steps ({plant.dt_s} s)")
    if plant.kp is None:
        raise RuntimeError("Plant.reset(scenario) must be called first")
    chn = chain.kernel_args(chain._regen(regen_request_nm), steps)
    if plant.state["step"].min() % steps or plant.state["step"].max() % steps:
        raise ValueError("the plant must stand at a whole chain period (its step count a multiple of "
                         f"{steps}) when the chain joins it")
    plant.advance(int(n_periods) * steps, log=log, log_stride=log_stride, chain=chn)
    chain.pressure_request_pa[...] = chain.state["p_req"]


def run_with_plant(plant, chain: EmulationChain, regen_policy, duration_s: float, log_every: int = 10,
                   progress: bool = False) -> dict[str, np.ndarray]:
    """Close the loop: every chain period the plant's measured signals feed the policy and the chain, whose EHB
    pressure requests drive the plant. `regen_policy(meas, chain) -> (N, n_motors)` regen torque (Nm at wheel).
    Returns chain outputs logged every `log_every` periods, each (N, T)."""
    steps = max(1, int(round(chain.dt_s / plant.dt_s)))
    n_periods = int(round(duration_s / chain.dt_s))
    logs: dict[str, list] = {}
    from tqdm import tqdm

    for k in tqdm(range(n_periods), disable=not progress, desc="chain"):
        req = chain.step_measured(plant.meas, regen_policy(plant.meas, chain))
        plant.advance(steps, ehb_request_pa=req)
        if k % log_every == 0:
            for name, v in chain.outputs().items():
                logs.setdefault(name, []).append(v)
            logs.setdefault("time_s", []).append(plant.state["t"].copy())
    return {k: np.stack(v, axis=1) for k, v in logs.items()}


def proportional_regen(k: float = 0.4):
    """Thesis ch. 7: regen torque = k times the OEM brake torque (of all corners, split over the motors)."""
    if not (math.isfinite(k) and k >= 0):
        raise ValueError(f"k = {k!r}: expected a finite number >= 0")

    def policy(meas: np.ndarray, chain: EmulationChain) -> np.ndarray:
        t_oem = chain.state["t_oem"].sum(axis=1)
        return np.repeat((k * t_oem / chain.n_motors)[:, None], chain.n_motors, axis=1)

    return policy
