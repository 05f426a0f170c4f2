"""The one observation builder: measured signals and the emulation chain's state -> a bounded, named vector.

The environments call it every control period and the hardware runner calls it in the car, on the same inputs:
the sensor array in vehicle.signals.MEASURED_SIGNALS order (decoded from CAN in the car) and the running
vehicle.chain.EmulationChain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from vehicle import kernels as K
from vehicle.chain import EmulationChain
from vehicle.params import PlantParams, per_env
from vehicle.signals import CORNERS, MEASURED_INDEX


@dataclass(frozen=True)
class ObservationSignal:
    name: str
    unit: str
    low: float
    high: float
    meaning: str


def observation_signals(n_motors: int) -> list[ObservationSignal]:
    """The observation's signals in order (their bounds are the Box's; values are clipped into them)."""
    S = ObservationSignal
    sig = [
        S("vehicle_speed_mps", "m/s", 0.0, 80.0, "speed from the undriven wheel speeds"),
        S("longitudinal_accel_mps2", "m/s^2", -20.0, 20.0, "accelerometer (dv/dt + g sin grade; braking < 0)"),
        S("brake_pedal_travel_m", "m", 0.0, 0.2, "brake pedal travel"),
        S("brake_pedal_rate_mps", "m/s", -5.0, 5.0, "pedal travel change over the last control period / period"),
        S("throttle", "1", 0.0, 1.0, "accelerator position"),
        S("oem_pressure_front_pa", "Pa", 0.0, 3.0e7, "OEM front circuit pressure"),
        S("oem_pressure_rear_pa", "Pa", 0.0, 3.0e7, "OEM rear circuit pressure"),
        S("oem_brake_torque_nm", "Nm", 0.0, 5.0e4, "chain's OEM friction torque estimate, four corners (Fig 25)"),
        *(S(f"slip_{c}", "1", -1.0, 1.0, f"{c.upper()} slip (omega r - v_ref) / max(v_ref, floor); v_ref: the "
            "fastest wheel or the speed sensor")
          for c in CORNERS),
        S("soc_percent", "%", 0.0, 100.0, "battery state of charge (emulated battery, or the BMS on a BEV)"),
    ]
    for m in range(n_motors):
        sig += [
            S(f"motor{m}_winding_temperature_c", "degC", -60.0, 300.0, f"motor {m} winding temperature"),
            S(f"motor{m}_regen_available_nm", "Nm", 0.0, 1.0e5, f"regen torque motor {m} can give now, at the wheels"),
            S(f"motor{m}_regen_torque_nm", "Nm", 0.0, 1.0e5, f"regen torque motor {m} gives now, at the wheels"),
        ]
    sig += [S(f"chain_disc_temperature_{c}_c", "degC", -60.0, 1200.0, f"chain's {c.upper()} disc temperature "
              "estimate (mass-weighted)") for c in CORNERS]
    sig.append(S("abs_active", "1", 0.0, 1.0, "the ABS/ESC unit modulates the OEM brakes (thesis 2.2: monitor "
                 "its activation)"))
    return sig


_M_SPEED, _M_ACCEL, _M_PEDAL, _M_THR = (MEASURED_INDEX[n] for n in (
    "vehicle_speed_mps", "longitudinal_accel_mps2", "brake_pedal_travel_m", "throttle"))
_M_POEM_F, _M_POEM_R = MEASURED_INDEX["oem_pressure_front_pa"], MEASURED_INDEX["oem_pressure_rear_pa"]
_M_OMEGA = MEASURED_INDEX["wheel_speed_fl_rad_s"]
_M_SOC, _M_TWIND = MEASURED_INDEX["soc_percent"], MEASURED_INDEX["motor_winding_temperature_c"]
_M_ABS = MEASURED_INDEX["abs_active"]
N_FIXED = 18  # observation signals besides the three per motor


@nb.njit(cache=True)
def observe_env(i, meas, cs, mot_th, bat, radius, slip_floor, prev_pedal, inv_dt, measured_driveline, net, low,
                high, out):
    """Fill row i of out (N, n_obs) float32 from the sensors and the chain (order of observation_signals)."""
    n_motors = (out.shape[1] - N_FIXED) // 3
    mi = meas[i]
    c = cs[i]
    v = mi[_M_SPEED]
    ped = mi[_M_PEDAL]
    o = out[i]
    o[0] = v
    o[1] = mi[_M_ACCEL]
    o[2] = ped
    o[3] = (ped - prev_pedal[i]) * inv_dt
    prev_pedal[i] = ped
    o[4] = mi[_M_THR]
    o[5] = mi[_M_POEM_F]
    o[6] = mi[_M_POEM_R]
    o[7] = c.t_oem[0] + c.t_oem[1] + c.t_oem[2] + c.t_oem[3]
    # slips against a reference speed: the fastest wheel or the speed sensor, as an ABS estimates it (a
    # locking wheel pulls an average of wheel speeds down with it)
    v_ref = v
    for k in range(4):
        v_ref = max(v_ref, mi[_M_OMEGA + k] * radius[i, k])
    den = max(abs(v_ref), slip_floor[i])
    for k in range(4):
        o[8 + k] = (mi[_M_OMEGA + k] * radius[i, k] - v_ref) / den
    o[12] = mi[_M_SOC] if measured_driveline else bat[i].soc_percent
    j = 13
    for m in range(n_motors):
        o[j] = mi[_M_TWIND] if measured_driveline else mot_th[i, m].winding_temperature_c
        o[j + 1] = c.regen_available[m]
        o[j + 2] = max(-c.wheel_torque[m], 0.0)
        j += 3
    for k in range(4):
        o[j + k] = K.mean_disc_temperature(c, k, net, i)
    o[j + 4] = mi[_M_ABS]
    for k in range(out.shape[1]):
        x = o[k]
        if not (x >= low[k]):  # also catches NaN from a broken sensor
            x = low[k] if x < high[k] else high[k]
        if x > high[k]:
            x = high[k]
        o[k] = x


@nb.njit(cache=True)
def build_observation(rows, meas, cs, mot_th, bat, radius, slip_floor, prev_pedal, inv_dt, measured_driveline, net,
                      low, high, out):
    """observe_env for every env in rows."""
    for i in rows:
        observe_env(i, meas, cs, mot_th, bat, radius, slip_floor, prev_pedal, inv_dt, measured_driveline, net, low,
                    high, out)


class ObservationBuilder:
    """Builds the observation vector of N envs from measured signals and the emulation chain.

    Arguments:
        car: the chain's car parameters (wheel radii and slip floor for the slips).
        chain: the emulation chain whose state (OEM torque estimate, motor, battery, disc model) is observed.
        control_period_s: period of `build` calls (for the pedal rate).
        measured_driveline: take SOC and winding temperature from the sensors (a real traction battery, BEV)
            instead of the chain's emulated driveline.
    """

    def __init__(self, car: PlantParams, chain: EmulationChain, control_period_s: float,
                 measured_driveline: bool = False) -> None:
        self.chain = chain
        self.n = chain.n
        self.signals = observation_signals(chain.n_motors)
        self.names = tuple(s.name for s in self.signals)
        self.low = np.array([s.low for s in self.signals], dtype=np.float32)
        self.high = np.array([s.high for s in self.signals], dtype=np.float32)
        rf = per_env(car.wheel.front_rolling_radius_m, self.n)
        rr = per_env(car.wheel.rear_rolling_radius_m, self.n)
        self.radius_m = np.stack([rf, rf, rr, rr], axis=1)
        self.slip_floor_mps = per_env(car.wheel.slip_speed_floor_mps, self.n)
        self.inv_dt = 1.0 / float(control_period_s)
        self.measured_driveline = bool(measured_driveline)
        self.prev_pedal_m = np.zeros(self.n)
        self.out = np.zeros((self.n, len(self.names)), dtype=np.float32)
        self._all = np.arange(self.n, dtype=np.int64)

    def reset(self, meas: np.ndarray, env_ids: np.ndarray | None = None) -> None:
        """Start the pedal-rate memory of envs env_ids (None: all) from the present pedal travel."""
        sel = slice(None) if env_ids is None else env_ids
        self.prev_pedal_m[sel] = meas[sel, _M_PEDAL]

    def args(self, meas: np.ndarray) -> tuple:
        """The compiled builder's arguments after `rows` (arrays held by reference)."""
        ch = self.chain
        return (meas, ch.state, ch.motor_thermal, ch.battery_state, self.radius_m, self.slip_floor_mps,
                self.prev_pedal_m, self.inv_dt, self.measured_driveline, ch._net, self.low, self.high, self.out)

    def build(self, meas: np.ndarray) -> np.ndarray:
        """(N, n_obs) float32 observation; the returned array is the builder's buffer (copy to keep it)."""
        if meas.shape != (self.n, K.N_MEAS):
            raise ValueError(f"meas has shape {meas.shape}, expected ({self.n}, {K.N_MEAS}) "
                             "(vehicle.signals.MEASURED_SIGNALS order)")
        build_observation(self._all, *self.args(meas))
        return self.out
