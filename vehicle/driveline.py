"""Electric driveline of the regen-emulation chain (thesis 3.2-3.4, 4.5-4.7, 4.10) as batched models.

Models, one implementation each, with a leading batch axis N and one parameter record per env:

* electric motor (thesis 3.2, 4.5, 4.6): a DC-equivalent machine with k_t = k_e = k and winding resistance R,
  field weakening above base speed, the torque envelope from the current limits (`motor_limits`), the
  voltage and current drawn for a torque (`motor_electrical`) and a three-node winding/rotor/housing thermal
  network with current derating (`motor_thermal_step`);
* power electronics (thesis 3.4, 4.6.3): one user-defined efficiency in both directions plus an optional
  conduction loss V0 |I| (`inverter_battery_power`, `inverter_motor_power_limits`);
* battery (thesis 3.3, 4.7): OCV(SOC) table, internal resistance, C-rate limits, an SOC window, linear
  capacity fade in equivalent full cycles, coulomb counting and energy bookkeeping (`battery_step`,
  `battery_limits`);
* economy (thesis 4.10): range and consumption from the SOC swing (`electric_range_m`,
  `consumption_kwh_per_100km`).

Sign conventions. Motor torque and speed are signed in one frame, so T * omega > 0 is motoring and
T * omega < 0 is braking (generating); `motor_limits` returns magnitudes relative to the direction of
rotation. Electrical power is positive when drawn from the supply (DC bus), negative when fed into it.
Battery current and power are positive when discharging. SOC is in percent, as in the thesis.

The numba kernels (@njit(cache=True), prange over envs) work on record arrays: per-env parameters built by
`motor_records` / `battery_records` from the validated dataclasses, per-env state (`MOTOR_THERMAL_DTYPE`,
`BATTERY_STATE_DTYPE`) and output buffers. `Motor`, `PowerElectronics` and `Battery` are thin Python classes
that hold those arrays. Parameters load from the TOML preset vehicle/presets/driveline/default.toml (a
sub-folder, so `vehicle.params.preset_names()` keeps listing plant presets only).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from .params import (
    BatteryParams,
    MotorParams,
    ParameterError,
    PowerElectronicsParams,
    _build_section,
    _Validated,
    group_overrides,
    per_env,
    rebuild_section,
)

# binding limit codes reported by motor_limits (which limit set the current)
LIMIT_RATED, LIMIT_THERMAL, LIMIT_VOLTAGE, LIMIT_POWER, LIMIT_BATTERY, LIMIT_SPEED = range(6)
LIMIT_NAMES = ("rated", "thermal", "voltage", "power", "battery", "speed")
FIELD_FACTOR_FLOOR = 1e-9  # numerical floor of k_f when the supply cannot sustain any e.m.f.
CAPACITY_FLOOR_FRACTION = 0.01  # linear fade stops here, so the capacity never reaches zero
SECONDS_PER_HOUR = 3600.0
GAS_CONSTANT_J_PER_MOL_K = 8.314462618  # CODATA 2018
KELVIN_OFFSET_K = 273.15
PARALLEL_MIN_ENVS = 1024  # the Python wrappers run smaller batches on one thread (no thread-launch overhead)


# ------------------------------------------------------------------------------------------ parameters
# MotorParams, PowerElectronicsParams and BatteryParams live in vehicle.params (parameters import no model)

SECTIONS: dict[str, type] = {"motor": MotorParams, "power_electronics": PowerElectronicsParams,
                             "battery": BatteryParams}


@dataclass(frozen=True, kw_only=True)
class DrivelineParams:
    """Motor, power electronics and battery of one virtual electric driveline."""

    name: str
    description: str
    motor: MotorParams
    power_electronics: PowerElectronicsParams
    battery: BatteryParams
    sources: dict = field(default_factory=dict)

    def sections(self) -> dict[str, _Validated]:
        return {k: getattr(self, k) for k in SECTIONS}

    @property
    def n_envs(self) -> int:
        """Batch size implied by per-env fields (1 when all are scalars)."""
        return _n_envs(*self.sections().values())

    def replace(self, **overrides: Any) -> DrivelineParams:
        """Copy with overrides given as "section.field" = value (validated), e.g. "motor.rated_current_a"."""
        new = {sec: rebuild_section(sec, SECTIONS[sec], getattr(self, sec), vals)
               for sec, vals in group_overrides(overrides, SECTIONS).items()}
        out = dataclasses.replace(self, **new)
        _ = out.n_envs
        return out


def _n_envs(*sections: _Validated, n_envs: int | None = None) -> int:
    sizes = set().union(*(s.per_env_sizes() for s in sections))
    if len(sizes) > 1:
        raise ParameterError(f"per-env parameters have different lengths {sorted(sizes)}")
    implied = sizes.pop() if sizes else None
    if n_envs is None:
        return implied or 1
    if n_envs < 1 or (implied is not None and implied != n_envs):
        raise ParameterError(f"n_envs = {n_envs}: per-env parameters give {implied} envs")
    return int(n_envs)


def driveline_params_from_dict(data: dict, origin: str = "<dict>") -> DrivelineParams:
    """Build and validate DrivelineParams from a preset's parsed TOML."""
    meta = data.get("preset", {})
    unknown = sorted(set(data) - set(SECTIONS) - {"preset", "sources"})
    if unknown:
        raise ParameterError(f"{origin}: unknown section(s) {unknown}; known: {sorted(SECTIONS)}")
    missing = sorted(set(SECTIONS) - set(data))
    if missing:
        raise ParameterError(f"{origin}: missing section(s) {missing}")
    built = {k: _build_section(k, cls, data[k]) for k, cls in SECTIONS.items()}
    p = DrivelineParams(name=str(meta.get("name", origin)), description=str(meta.get("description", "")),
                        sources=dict(data.get("sources", {})), **built)
    _ = p.n_envs
    return p


def _preset_dir():
    return resources.files("vehicle.presets").joinpath("driveline")


def driveline_preset_names() -> list[str]:
    """Shipped driveline presets (vehicle/presets/driveline/*.toml)."""
    return sorted(p.name.removesuffix(".toml") for p in _preset_dir().iterdir() if p.name.endswith(".toml"))


def load_driveline_preset(name_or_path: str | Path = "default", **overrides: Any) -> DrivelineParams:
    """Load a shipped driveline preset by name or a TOML file, then apply "section.field" overrides."""
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.exists():
        text, origin = path.read_text(encoding="utf-8"), str(path)
    else:
        names = driveline_preset_names()
        if str(name_or_path) not in names:
            raise ParameterError(f"driveline preset {str(name_or_path)!r} not found; shipped: {names}")
        text = _preset_dir().joinpath(f"{name_or_path}.toml").read_text(encoding="utf-8")
        origin = f"driveline preset {name_or_path}"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"{origin}: invalid TOML: {e}") from None
    p = driveline_params_from_dict(data, origin)
    return p.replace(**overrides) if overrides else p


# ------------------------------------------------------------------------------------ record layouts
def _scalar_fields(cls: type) -> list[str]:
    return [f.name for f in fields(cls) if "range" in f.metadata]


MOTOR_PARAM_DTYPE = np.dtype([(n, "f8") for n in _scalar_fields(MotorParams)], align=True)
BATTERY_PARAM_DTYPE = np.dtype([(n, "f8") for n in _scalar_fields(BatteryParams)], align=True)

MOTOR_LIMITS_DTYPE = np.dtype([
    ("max_drive_torque_nm", "f8"), ("max_regen_torque_nm", "f8"),  # magnitudes, >= 0
    ("drive_current_limit_a", "f8"), ("regen_current_limit_a", "f8"),  # magnitudes, >= 0
    ("field_factor", "f8"), ("emf_v", "f8"), ("emf_peak_v", "f8"), ("base_speed_rad_s", "f8"),
    ("drive_limit", "i8"), ("regen_limit", "i8"),  # LIMIT_* code of the binding current limit
], align=True)

MOTOR_ELECTRICAL_DTYPE = np.dtype([
    ("current_a", "f8"), ("voltage_v", "f8"), ("emf_v", "f8"), ("field_factor", "f8"),
    ("electrical_power_w", "f8"),  # V * I: > 0 drawn from the supply, < 0 fed into it
    ("mechanical_power_w", "f8"), ("copper_loss_w", "f8"),
    ("regenerating", "i8"),  # 1 when energy flows into the supply (V * I < 0)
], align=True)

MOTOR_THERMAL_DTYPE = np.dtype([
    ("winding_temperature_c", "f8"), ("rotor_temperature_c", "f8"), ("housing_temperature_c", "f8"),
    ("thermal_current_limit_a", "f8"),
    ("heat_generated_j", "f8"), ("heat_to_coolant_j", "f8"), ("heat_to_ambient_j", "f8"),
], align=True)

BATTERY_STATE_DTYPE = np.dtype([
    ("soc_percent", "f8"), ("capacity_ah", "f8"), ("throughput_ah", "f8"), ("equivalent_full_cycles", "f8"),
    ("current_a", "f8"), ("terminal_voltage_v", "f8"), ("delivered_power_w", "f8"),
    ("open_circuit_voltage_v", "f8"),  # the thesis's "maximum voltage" output (Fig 11)
    ("discharge_current_limit_a", "f8"), ("charge_current_limit_a", "f8"),
    ("discharge_power_limit_w", "f8"), ("charge_power_limit_w", "f8"),
    ("chemical_energy_j", "f8"), ("resistive_loss_j", "f8"), ("terminal_energy_j", "f8"),
    ("temperature_c", "f8"), ("resistance_ohm", "f8"),  # lumped pack temperature and its R(T)
    ("polarisation_voltage_v", "f8"),  # the Thevenin RC branch's voltage (discharge positive)
], align=True)


def _records(section: _Validated, dtype: np.dtype, n: int) -> np.ndarray:
    rec = np.zeros(n, dtype=dtype)
    for name in dtype.names:
        rec[name] = per_env(getattr(section, name), n, f"{type(section).SECTION}.{name}")
    return rec


def motor_records(p: MotorParams, n: int) -> np.ndarray:
    """Per-env kernel parameter records (MOTOR_PARAM_DTYPE) of a motor."""
    return _records(p, MOTOR_PARAM_DTYPE, n)


def battery_records(p: BatteryParams, n: int) -> np.ndarray:
    """Per-env kernel parameter records (BATTERY_PARAM_DTYPE) of a battery."""
    return _records(p, BATTERY_PARAM_DTYPE, n)


# ------------------------------------------------------------------------------------ motor kernels
# Each model is one per-env function (`*_env`, njit, usable from other kernels such as a fused step
# loop) and one batch kernel: a prange loop over envs calling it.
@nb.njit(cache=True)
def _field(k, r, i_rated, speed_abs, supply_v):
    """E_peak (Eq 3.10 at rated current and the supply voltage), base speed and k_f = E_peak/(k_e omega) (4.5)."""
    e_peak = max(supply_v - i_rated * r, 0.0)
    base = e_peak / k
    kf = 1.0
    if k * speed_abs > e_peak:
        kf = max(e_peak / (k * speed_abs), FIELD_FACTOR_FLOOR)
    return e_peak, base, kf


@nb.njit(cache=True)
def motor_limits_env(p, speed_rad_s, supply_voltage_v, thermal_current_limit_a, drive_power_limit_w,
                     regen_power_limit_w, o):
    """One env of `motor_limits`: p a MOTOR_PARAM_DTYPE record, o a MOTOR_LIMITS_DTYPE record (written)."""
    k, r, i_rated = p.torque_constant_nm_per_a, p.winding_resistance_ohm, p.rated_current_a
    w = abs(speed_rad_s)
    v = max(supply_voltage_v, 0.0)
    e_peak, base, kf = _field(k, r, i_rated, w, v)
    e = kf * k * w
    i_th = max(thermal_current_limit_a, 0.0)
    i_pow = p.power_limit_w / e if e > 0.0 else math.inf
    # drive
    i_d, code_d = i_rated, LIMIT_RATED
    if i_th < i_d:
        i_d, code_d = i_th, LIMIT_THERMAL
    i_v = max((v - e) / r, 0.0)
    if i_v < i_d:
        i_d, code_d = i_v, LIMIT_VOLTAGE
    if i_pow < i_d:
        i_d, code_d = i_pow, LIMIT_POWER
    pd = drive_power_limit_w
    i_bat = 0.0 if pd <= 0.0 else (math.inf if pd == math.inf else 2.0 * pd / (e + math.sqrt(e * e + 4.0 * r * pd)))
    if i_bat < i_d:
        i_d, code_d = i_bat, LIMIT_BATTERY
    # regen (braking)
    i_b, code_b = i_rated, LIMIT_RATED
    if i_th < i_b:
        i_b, code_b = i_th, LIMIT_THERMAL
    i_v = e / r
    if i_v < i_b:
        i_b, code_b = i_v, LIMIT_VOLTAGE
    if i_pow < i_b:
        i_b, code_b = i_pow, LIMIT_POWER
    pr = max(regen_power_limit_w, 0.0)
    if pr < e * e / (4.0 * r):  # delivered power (E - I R) I peaks at E^2 / 4R
        i_bat = 2.0 * pr / (e + math.sqrt(e * e - 4.0 * r * pr))
        if i_bat < i_b:
            i_b, code_b = i_bat, LIMIT_BATTERY
    if w > p.max_speed_rad_s:
        i_d, code_d, i_b, code_b = 0.0, LIMIT_SPEED, 0.0, LIMIT_SPEED
    o.drive_current_limit_a = i_d
    o.regen_current_limit_a = i_b
    o.max_drive_torque_nm = kf * k * i_d
    o.max_regen_torque_nm = kf * k * i_b
    o.field_factor = kf
    o.emf_v = e
    o.emf_peak_v = e_peak
    o.base_speed_rad_s = base
    o.drive_limit = code_d
    o.regen_limit = code_b


@nb.njit(cache=True, parallel=True)
def motor_limits(mp, speed_rad_s, supply_voltage_v, thermal_current_limit_a, drive_power_limit_w,
                 regen_power_limit_w, out):
    """Max drive and regen torque at a speed: lowest current limit times k_f k (thesis 4.5, Eq 3.11, 3.14, 4.1).

    Current limits (magnitudes): rated, thermal (from `motor_thermal_step`), supply voltage (drive
    I <= (V - E)/R, Eq 3.11; braking I <= E/R, Eq 3.11 at V = 0: beyond it V < 0 brakes without
    regenerating, thesis 3.2.1), shaft power |T omega| = E I <= P_max, and the electrical power the supply
    accepts at the motor terminals (drive V I <= P_drive; regen -V I <= P_regen on the efficient branch).
    `drive_power_limit_w` / `regen_power_limit_w` may be inf. `supply_voltage_v` is the battery's maximum
    (open-circuit) voltage as fed back in thesis 4.7; E_peak and the base speed follow it. Writes
    MOTOR_LIMITS_DTYPE records to `out`.
    """
    for i in nb.prange(mp.shape[0]):
        motor_limits_env(mp[i], speed_rad_s[i], supply_voltage_v[i], thermal_current_limit_a[i],
                         drive_power_limit_w[i], regen_power_limit_w[i], out[i])


@nb.njit(cache=True)
def motor_electrical_env(p, torque_nm, speed_rad_s, supply_voltage_v, o):
    """One env of `motor_electrical`: o a MOTOR_ELECTRICAL_DTYPE record (written)."""
    k, r = p.torque_constant_nm_per_a, p.winding_resistance_ohm
    w, t = speed_rad_s, torque_nm
    _, _, kf = _field(k, r, p.rated_current_a, abs(w), max(supply_voltage_v, 0.0))
    cur = t / (kf * k)
    e = kf * k * w
    v = e + cur * r
    o.current_a = cur
    o.voltage_v = v
    o.emf_v = e
    o.field_factor = kf
    o.electrical_power_w = v * cur
    o.mechanical_power_w = t * w
    o.copper_loss_w = cur * cur * r
    o.regenerating = 1 if v * cur < 0.0 else 0


@nb.njit(cache=True, parallel=True)
def motor_electrical(mp, torque_nm, speed_rad_s, supply_voltage_v, out):
    """Current and voltage for a torque and speed: I = T/(k_f k_t) (Eq 4.1), V = k_e k_f omega + I R (Eq 3.16).

    Torque and speed are signed in one frame. V * I = T omega + I^2 R; a braking torque beyond the V = 0
    limit gives V < 0 and V * I > 0: the machine brakes but draws energy (`regenerating` = 0, thesis 3.2.1).
    Writes MOTOR_ELECTRICAL_DTYPE records to `out`.
    """
    for i in nb.prange(mp.shape[0]):
        motor_electrical_env(mp[i], torque_nm[i], speed_rad_s[i], supply_voltage_v[i], out[i])


@nb.njit(cache=True)
def _derated_current(p, winding_c):
    frac = (p.winding_temperature_limit_c + p.derating_band_k - winding_c) / p.derating_band_k
    return p.rated_current_a * min(max(frac, 0.0), 1.0)


@nb.njit(cache=True)
def motor_thermal_env(p, s, current_a, ambient_temperature_c, dt_s):
    """One env of `motor_thermal_step`: s a MOTOR_THERMAL_DTYPE record (updated)."""
    q = current_a * current_a * p.winding_resistance_ohm
    gwh, gwr, grh = (p.winding_housing_conductance_w_per_k, p.winding_rotor_conductance_w_per_k,
                     p.rotor_housing_conductance_w_per_k)
    gc, ga = p.coolant_conductance_w_per_k, p.ambient_conductance_w_per_k
    tc, ta = p.coolant_temperature_c, ambient_temperature_c
    cw, cr, ch = (p.winding_heat_capacity_j_per_k / dt_s, p.rotor_heat_capacity_j_per_k / dt_s,
                  p.housing_heat_capacity_j_per_k / dt_s)
    b1 = cw * s.winding_temperature_c + q
    b2 = cr * s.rotor_temperature_c
    b3 = ch * s.housing_temperature_c + gc * tc + ga * ta
    a22 = cr + gwr + grh
    # eliminate the rotor: T_r = (b2 + gwr T_w + grh T_h) / a22, leaving a symmetric 2x2 system
    pp = cw + gwh + gwr - gwr * gwr / a22
    qq = -gwh - gwr * grh / a22
    ss = ch + gwh + grh + gc + ga - grh * grh / a22
    u = b1 + gwr * b2 / a22
    vv = b3 + grh * b2 / a22
    det = pp * ss - qq * qq
    tw = (u * ss - qq * vv) / det
    th = (pp * vv - qq * u) / det
    tr = (b2 + gwr * tw + grh * th) / a22
    s.winding_temperature_c = tw
    s.rotor_temperature_c = tr
    s.housing_temperature_c = th
    s.heat_generated_j += q * dt_s
    s.heat_to_coolant_j += gc * (th - tc) * dt_s
    s.heat_to_ambient_j += ga * (th - ta) * dt_s
    s.thermal_current_limit_a = _derated_current(p, tw)


@nb.njit(cache=True, parallel=True)
def motor_thermal_step(mp, ms, current_a, ambient_temperature_c, dt_s):
    """Winding heat I^2 R (thesis 4.6.2) into winding/rotor/housing nodes, housing to coolant and ambient.

    Backward Euler (unconditionally stable; its fixed point is the exact steady state of the conductance
    network, and sum C dT = heat in - heat out holds per step). Then the cooling strategy: above
    winding_temperature_limit_c the allowed current falls linearly to zero over derating_band_k.
    Updates the MOTOR_THERMAL_DTYPE records `ms` in place.
    """
    for i in nb.prange(mp.shape[0]):
        motor_thermal_env(mp[i], ms[i], current_a[i], ambient_temperature_c[i], dt_s)


@nb.njit(cache=True)
def motor_thermal_limits(mp, ms):
    """Refresh thermal_current_limit_a from the winding temperature (cooling strategy of thesis 4.6.2)."""
    for i in range(mp.shape[0]):
        ms[i].thermal_current_limit_a = _derated_current(mp[i], ms[i].winding_temperature_c)


# ---------------------------------------------------------------------------- power electronics kernels
@nb.njit(cache=True)
def inverter_battery_power_env(efficiency, regen_efficiency, conduction_drop_v, motor_electrical_power_w,
                               motor_current_a):
    """Battery power = motor electrical power / eta when motoring, * eta_regen when regenerating (thesis 4.6.3,
    one efficiency when eta_regen = eta), plus the conduction loss V0 |I| in both directions (SEMIKRON
    application manual 3.3.2)."""
    pm = motor_electrical_power_w
    return (pm / efficiency if pm > 0.0 else pm * regen_efficiency) + conduction_drop_v * abs(motor_current_a)


def regen_efficiencies(efficiency: Any, regen_efficiency: Any, n: int) -> np.ndarray:
    """Per-env regenerating efficiency: power_electronics.regen_efficiency, or the efficiency where it is 0."""
    eta = per_env(efficiency, n, "power_electronics.efficiency")
    eta_r = per_env(regen_efficiency, n, "power_electronics.regen_efficiency")
    return np.where(eta_r > 0.0, eta_r, eta)


@nb.njit(cache=True)
def inverter_battery_power(efficiency, regen_efficiency, conduction_drop_v, motor_electrical_power_w, motor_current_a,
                           out_battery_power_w):
    """Battery power per env (inverter_battery_power_env)."""
    for i in range(efficiency.shape[0]):
        out_battery_power_w[i] = inverter_battery_power_env(efficiency[i], regen_efficiency[i], conduction_drop_v[i],
                                                            motor_electrical_power_w[i], motor_current_a[i])


@nb.njit(cache=True)
def inverter_motor_power_limits(efficiency, regen_efficiency, battery_discharge_power_limit_w,
                                battery_charge_power_limit_w, out_drive_power_limit_w, out_regen_power_limit_w):
    """Battery power limits seen at the motor terminals through the inverter efficiency (thesis 4.6.3); the
    conduction loss is not in the limit (a draw beyond it is booked as unserved by the battery step)."""
    for i in range(efficiency.shape[0]):
        out_drive_power_limit_w[i] = battery_discharge_power_limit_w[i] * efficiency[i]
        out_regen_power_limit_w[i] = battery_charge_power_limit_w[i] / regen_efficiency[i]


# ---------------------------------------------------------------------------------- battery kernels
OCV_CORRECTION_PIVOT_PERCENT = 50.0  # the SOC about which battery.ocv_slope_cell_v_per_percent turns the table


@nb.njit(cache=True)
def _ocv(soc, p, soc_table, ocv_table):
    """Pack open-circuit voltage: cells * (piecewise-linear cell OCV(SOC), clamped at the table ends, + the
    preset's correction offset + slope (SOC - 50 %))."""
    n = soc_table.shape[0]
    if soc <= soc_table[0]:
        cell = ocv_table[0]
    elif soc >= soc_table[n - 1]:
        cell = ocv_table[n - 1]
    else:
        j = 1
        while soc_table[j] < soc:
            j += 1
        x0, x1 = soc_table[j - 1], soc_table[j]
        cell = ocv_table[j - 1] + (ocv_table[j] - ocv_table[j - 1]) * (soc - x0) / (x1 - x0)
    corr = p.ocv_offset_cell_v + p.ocv_slope_cell_v_per_percent * (soc - OCV_CORRECTION_PIVOT_PERCENT)
    return p.cells_in_series * (cell + corr)


@nb.njit(cache=True)
def _ocv_each(records, soc, soc_table, ocv_table, out):
    for k in range(soc.shape[0]):
        out[k] = _ocv(soc[k], records[k], soc_table, ocv_table)


def pack_ocv_v(records: np.ndarray, soc_percent: Any, soc_table_percent: np.ndarray,
               cell_ocv_table_v: np.ndarray) -> np.ndarray:
    """Pack OCV (V) at these SOCs by the kernels' own _ocv: records BATTERY_PARAM_DTYPE (one, or one per env
    broadcast against the SOCs), the cell table (SOC %, V); the broadcast shape of records and SOCs."""
    rec = np.asarray(records).reshape(-1)
    idx, soc = np.broadcast_arrays(np.arange(rec.size), np.asarray(soc_percent, dtype=np.float64))
    out = np.empty(soc.size)
    _ocv_each(rec[idx.ravel()], soc.ravel().copy(), np.ascontiguousarray(soc_table_percent,
              dtype=np.float64), np.ascontiguousarray(cell_ocv_table_v, dtype=np.float64), out)
    return out.reshape(soc.shape)


@nb.njit(cache=True)
def battery_resistance_ohm(p, temperature_c):
    """R(T) = R_ref exp(Ea / R_gas (1/T - 1/T_ref)), T in K: the Arrhenius law of a Li-ion cell's resistance
    (Waag, Kaebitz, Sauer 2013, Applied Energy 102, 885-897); the exponent is held within +-5 (x150)."""
    ea = p.resistance_activation_energy_j_per_mol
    if ea == 0.0:
        return p.internal_resistance_ohm
    x = ea / GAS_CONSTANT_J_PER_MOL_K * (1.0 / (temperature_c + KELVIN_OFFSET_K)
                                         - 1.0 / (p.resistance_reference_temperature_c + KELVIN_OFFSET_K))
    return p.internal_resistance_ohm * math.exp(min(max(x, -5.0), 5.0))


@nb.njit(cache=True)
def charge_derating(p, soc, temperature_c):
    """Share of the C-rate charge current a BMS allows: falling linearly from 1 at
    charge_derate_start_soc_percent to 0 at soc_max_percent, and by charge_derate_per_k per K below
    charge_derate_below_temperature_c (floored at 0); regen derating at high SOC and in the cold (BMW i3
    owner's handbook 2014, 'energy recovery is limited when the battery is full or cold')."""
    f = 1.0
    span = p.soc_max_percent - p.charge_derate_start_soc_percent
    if span > 0.0 and soc > p.charge_derate_start_soc_percent:
        f = max((p.soc_max_percent - soc) / span, 0.0)
    cold = p.charge_derate_below_temperature_c - temperature_c
    if p.charge_derate_per_k > 0.0 and cold > 0.0:
        f *= max(1.0 - p.charge_derate_per_k * cold, 0.0)
    return f


@nb.njit(cache=True)
def battery_limits_env(p, s, soc_table, ocv_table, dt_s):
    """C-rate and SOC-window current limits and the matching terminal power limits (thesis 3.3.3, 3.3.2)."""
    soc, q, r = s.soc_percent, s.capacity_ah, battery_resistance_ohm(p, s.temperature_c)
    s.resistance_ohm = r
    ocv = _ocv(soc, p, soc_table, ocv_table)
    to_a = 36.0 * q / dt_s  # 1 % of SOC in one step, in A (Q in Ah, SOC in %)
    i_dis = min(p.max_discharge_c_rate_per_h * q, max(soc - p.soc_min_percent, 0.0) * to_a)
    i_chg = min(p.max_charge_c_rate_per_h * q * charge_derating(p, soc, s.temperature_c),
                max(p.soc_max_percent - soc, 0.0) * to_a)
    s.open_circuit_voltage_v = ocv
    s.discharge_current_limit_a = i_dis
    s.charge_current_limit_a = i_chg
    e = ocv - s.polarisation_voltage_v  # the source behind R this step
    if i_dis <= e / (2.0 * r):
        s.discharge_power_limit_w = (e - i_dis * r) * i_dis
    else:  # terminal power (E - I R) I peaks at E^2 / 4R
        s.discharge_power_limit_w = e * e / (4.0 * r)
    s.charge_power_limit_w = (e + i_chg * r) * i_chg


@nb.njit(cache=True, parallel=True)
def battery_limits(bp, bs, soc_table_percent, cell_ocv_table_v, dt_s):
    """Refresh OCV and the current and power limits of `bs` for a step of dt_s (thesis 3.3, 4.7)."""
    for i in nb.prange(bp.shape[0]):
        battery_limits_env(bp[i], bs[i], soc_table_percent, cell_ocv_table_v, dt_s)


@nb.njit(cache=True)
def battery_step_env(p, s, soc_table, ocv_table, power_request_w, dt_s, ambient_c):
    """One env of `battery_step`: p a BATTERY_PARAM_DTYPE record, s a BATTERY_STATE_DTYPE record (updated),
    ambient_c the temperature the pack exchanges heat with (degC)."""
    battery_limits_env(p, s, soc_table, ocv_table, dt_s)
    r, q, soc0 = s.resistance_ohm, s.capacity_ah, s.soc_percent
    ocv0 = s.open_circuit_voltage_v
    e0 = ocv0 - s.polarisation_voltage_v
    pw = power_request_w
    disc = e0 * e0 - 4.0 * r * pw
    cur = 2.0 * pw / (e0 + math.sqrt(disc)) if disc >= 0.0 else e0 / (2.0 * r)
    cur = min(max(cur, -s.charge_current_limit_a), s.discharge_current_limit_a)
    soc1 = soc0 - cur * dt_s / (36.0 * q)
    if cur > 0.0 and soc0 >= p.soc_min_percent:
        soc1 = max(soc1, p.soc_min_percent)
    elif cur < 0.0 and soc0 <= p.soc_max_percent:
        soc1 = min(soc1, p.soc_max_percent)
    soc1 = min(max(soc1, 0.0), 100.0)
    ocv1 = _ocv(soc1, p, soc_table, ocv_table)
    ocv_mean = 0.5 * (ocv0 + ocv1)
    # RC branch (Plett, Battery Management Systems I, 2015, sec. 2.6): dV1/dt = (I R1 - V1) / tau, exact at
    # constant I; its step mean enters the voltage. R1 follows the same temperature factor as R.
    r1 = p.polarisation_resistance_ohm * r / p.internal_resistance_ohm
    v1_end, v1_mean = s.polarisation_voltage_v, s.polarisation_voltage_v
    if r1 > 0.0:
        x = dt_s / p.polarisation_time_constant_s
        v_ss = cur * r1
        decay = math.exp(-x)
        v1_end = v_ss + (s.polarisation_voltage_v - v_ss) * decay
        v1_mean = v_ss + (s.polarisation_voltage_v - v_ss) * (1.0 - decay) / x
    v = ocv_mean - cur * r - v1_mean
    s.chemical_energy_j += ocv_mean * cur * dt_s
    # loss: I^2 R and the RC branch's V1 I (its resistor's heat and its capacitor's store, which returns)
    s.resistive_loss_j += (cur * cur * r + v1_mean * cur) * dt_s
    s.terminal_energy_j += v * cur * dt_s
    s.current_a = cur
    s.terminal_voltage_v = v
    s.delivered_power_w = v * cur
    s.soc_percent = soc1
    s.throughput_ah += abs(cur) * dt_s / SECONDS_PER_HOUR
    s.equivalent_full_cycles = s.throughput_ah / (2.0 * p.capacity_ah)
    s.capacity_ah = p.capacity_ah * max(1.0 - p.capacity_fade_per_cycle * s.equivalent_full_cycles,
                                        CAPACITY_FLOOR_FRACTION)
    s.polarisation_voltage_v = v1_end
    # lumped pack temperature, C dT/dt = I^2 R + V1^2 / R1 - G (T - T_amb), exact over the step (stable for any dt)
    heat_w, g, c = cur * cur * r + (v1_mean * v1_mean / r1 if r1 > 0.0 else 0.0), p.thermal_conductance_w_per_k, \
        p.heat_capacity_j_per_k
    if g > 0.0:
        t_inf = ambient_c + heat_w / g
        s.temperature_c = t_inf + (s.temperature_c - t_inf) * math.exp(-g * dt_s / c)
    else:
        s.temperature_c += heat_w * dt_s / c
    battery_limits_env(p, s, soc_table, ocv_table, dt_s)


@nb.njit(cache=True, parallel=True)
def battery_step(bp, bs, soc_table_percent, cell_ocv_table_v, power_request_w, dt_s, ambient_temperature_c):
    """Terminal power request -> current (V = OCV - I R(T)), limits, coulomb counting, fade, pack temperature
    (thesis 3.3, 4.7).

    Current solves (OCV - V1 - I R) I = P (discharge positive; V1 the RC branch's voltage at the step's
    start), or sits at the maximum-power point when P is beyond it, then is clamped to the C-rate (derated:
    charge_derating) and SOC-window limits, so the SOC stays inside the window. SOC -= I dt / (36 Q) with Q in
    Ah and SOC in %. Energies over the step use the step-mean OCV (trapezoid) and V1: chemical += OCV I dt,
    resistive loss += (I^2 R + V1 I) dt, terminal += (OCV - I R - V1) I dt, so terminal = chemical - loss
    exactly. Capacity fades linearly in equivalent full cycles = throughput Ah / (2 Q_i);
    the SOC (a fraction of the present capacity) is kept as the capacity fades. The limits in `bs` are then
    refreshed for the next step of the same dt_s. R(T) is battery_resistance_ohm at the pack temperature, which
    follows I^2 R + V1^2 / R1 heating and the conductance to ambient_temperature_c (per env). Updates `bs` in
    place.
    """
    for i in nb.prange(bp.shape[0]):
        battery_step_env(bp[i], bs[i], soc_table_percent, cell_ocv_table_v, power_request_w[i], dt_s,
                         ambient_temperature_c[i])


@nb.njit(cache=True, parallel=True)
def battery_follow(bp, bs, soc_table_percent, cell_ocv_table_v, power_w, temperature_c, steps, dt_s,
                   ambient_temperature_c, out_voltage_v, out_current_a, out_soc_percent):
    """The pack driven by a terminal power trace at a prescribed pack temperature (a measured one): per env i
    and step k < steps[i], the temperature is set to temperature_c[i, k], then battery_step_env draws
    power_w[i, k] for dt_s; out_voltage_v / out_current_a / out_soc_percent (n, K) get the step's terminal
    voltage, current and end SOC (0 past steps[i]). The battery side of a log replay (vehicle.identify.replay,
    target battery_voltage)."""
    for i in nb.prange(bp.shape[0]):
        for k in range(steps[i]):
            bs[i].temperature_c = temperature_c[i, k]
            battery_step_env(bp[i], bs[i], soc_table_percent, cell_ocv_table_v, power_w[i, k], dt_s,
                             ambient_temperature_c[i])
            out_voltage_v[i, k] = bs[i].terminal_voltage_v
            out_current_a[i, k] = bs[i].current_a
            out_soc_percent[i, k] = bs[i].soc_percent


# ------------------------------------------------------------------------------------------ economy
def electric_range_m(distance_m, soc_initial_percent, soc_percent, soc_max_percent, soc_min_percent):
    """Range R = d / (SOC_i - SOC) * (SOC_max - SOC_min) (thesis 4.10), d in m, SOC in %: gives m.

    inf where the battery was not net discharged (SOC >= SOC_i).
    """
    d = np.asarray(distance_m, dtype=np.float64)
    dsoc = np.asarray(soc_initial_percent, dtype=np.float64) - np.asarray(soc_percent, dtype=np.float64)
    window = np.asarray(soc_max_percent, dtype=np.float64) - np.asarray(soc_min_percent, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(dsoc > 0.0, d / np.where(dsoc > 0.0, dsoc, 1.0) * window, np.inf)
    return out[()] if out.ndim == 0 else out


def consumption_kwh_per_100km(distance_m, soc_initial_percent, soc_percent, max_voltage_v, initial_capacity_ah):
    """Consumption C = (SOC_i - SOC) / (100000 d) * (V_b,max Q_b,max,i) (thesis 4.10), in kWh/100 km.

    Units: with SOC in %, V_b,max in V and Q_b,max,i in Ah the factor 100000 = 100 (% -> fraction) * 1000
    (Wh -> kWh), so C comes in kWh per unit of d. Taking d in units of 100 km (d = distance_m / 1e5) makes
    it kWh/100 km; in SI terms C = (SOC_i - SOC)[%] * V[V] * Q[Ah] / distance[m]. Negative when the battery
    gained charge; nan for zero distance. Example: 10 % of 10 Ah at 400 V over 5 km -> 8 kWh/100 km.
    """
    d_100km = np.asarray(distance_m, dtype=np.float64) / 1e5
    dsoc = np.asarray(soc_initial_percent, dtype=np.float64) - np.asarray(soc_percent, dtype=np.float64)
    vq = np.asarray(max_voltage_v, dtype=np.float64) * np.asarray(initial_capacity_ah, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(d_100km > 0.0, dsoc / (100000.0 * np.where(d_100km > 0.0, d_100km, 1.0)) * vq, np.nan)
    return out[()] if out.ndim == 0 else out


# ------------------------------------------------------------------------------------ Python wrappers
def _arr(x: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} has shape {a.shape}, expected () or ({n},)")
    return np.ascontiguousarray(a)


@contextlib.contextmanager
def _threads_for(n: int):
    """Run a batch kernel single-threaded below PARALLEL_MIN_ENVS envs: per-env work is tens of flops, so
    for small batches the parallel launch would cost far more than the loop."""
    if n >= PARALLEL_MIN_ENVS:
        yield
        return
    old = nb.get_num_threads()
    nb.set_num_threads(1)
    try:
        yield
    finally:
        nb.set_num_threads(old)


class Motor:
    """Batched motor: parameter records, thermal state, and the limit/electrical/thermal kernels."""

    def __init__(self, params: MotorParams, n_envs: int | None = None, initial_temperature_c: Any = None):
        self.params = params
        self.n = _n_envs(params, n_envs=n_envs)
        self.records = motor_records(params, self.n)
        self.thermal = np.zeros(self.n, dtype=MOTOR_THERMAL_DTYPE)
        t0 = self.records["coolant_temperature_c"] if initial_temperature_c is None else initial_temperature_c
        self.set_temperatures(t0)

    def set_temperatures(self, winding_c: Any, rotor_c: Any = None, housing_c: Any = None) -> None:
        """Set node temperatures (degC; rotor and housing default to the winding's) and refresh the derating."""
        w = _arr(winding_c, self.n, "winding_c")
        self.thermal["winding_temperature_c"] = w
        self.thermal["rotor_temperature_c"] = w if rotor_c is None else _arr(rotor_c, self.n, "rotor_c")
        self.thermal["housing_temperature_c"] = w if housing_c is None else _arr(housing_c, self.n, "housing_c")
        motor_thermal_limits(self.records, self.thermal)

    def limits(self, speed_rad_s: Any, supply_voltage_v: Any, drive_power_limit_w: Any = math.inf,
               regen_power_limit_w: Any = math.inf) -> np.ndarray:
        """MOTOR_LIMITS_DTYPE records at these speeds; the thermal limit comes from the present winding state."""
        n = self.n
        out = np.zeros(n, dtype=MOTOR_LIMITS_DTYPE)
        args = (self.records, _arr(speed_rad_s, n, "speed_rad_s"), _arr(supply_voltage_v, n, "supply_voltage_v"),
                np.ascontiguousarray(self.thermal["thermal_current_limit_a"]),
                _arr(drive_power_limit_w, n, "drive_power_limit_w"),
                _arr(regen_power_limit_w, n, "regen_power_limit_w"))
        with _threads_for(n):
            motor_limits(*args, out)
        return out

    def electrical(self, torque_nm: Any, speed_rad_s: Any, supply_voltage_v: Any) -> np.ndarray:
        """MOTOR_ELECTRICAL_DTYPE records for these torques and speeds."""
        n = self.n
        out = np.zeros(n, dtype=MOTOR_ELECTRICAL_DTYPE)
        args = (self.records, _arr(torque_nm, n, "torque_nm"), _arr(speed_rad_s, n, "speed_rad_s"),
                _arr(supply_voltage_v, n, "supply_voltage_v"))
        with _threads_for(n):
            motor_electrical(*args, out)
        return out

    def thermal_step(self, current_a: Any, ambient_temperature_c: Any, dt_s: float) -> None:
        """Advance the thermal network by dt_s with this winding current (RMS over the step)."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s = {dt_s!r}: expected a finite number above 0")
        args = (_arr(current_a, self.n, "current_a"), _arr(ambient_temperature_c, self.n, "ambient_temperature_c"))
        with _threads_for(self.n):
            motor_thermal_step(self.records, self.thermal, *args, float(dt_s))

    @property
    def winding_temperature_c(self) -> np.ndarray:
        return self.thermal["winding_temperature_c"].copy()

    @property
    def thermal_current_limit_a(self) -> np.ndarray:
        return self.thermal["thermal_current_limit_a"].copy()


class PowerElectronics:
    """Batched inverter with one efficiency and conduction drop per env (thesis 4.6.3)."""

    def __init__(self, params: PowerElectronicsParams, n_envs: int | None = None):
        self.params = params
        self.n = _n_envs(params, n_envs=n_envs)
        self.efficiency = per_env(params.efficiency, self.n, "power_electronics.efficiency")
        self.regen_efficiency = regen_efficiencies(params.efficiency, params.regen_efficiency, self.n)
        self.conduction_drop_v = per_env(params.conduction_drop_v, self.n, "power_electronics.conduction_drop_v")

    def battery_power_w(self, motor_electrical_power_w: Any, motor_current_a: Any = None) -> np.ndarray:
        """Battery power for the motor's electrical power and current (the current only feeds the conduction
        loss: it may be left out where conduction_drop_v is 0, never silently dropped where it is not)."""
        if motor_current_a is None:
            if np.any(self.conduction_drop_v != 0.0):
                raise ValueError("motor_current_a: required where power_electronics.conduction_drop_v = "
                                 f"{self.conduction_drop_v.tolist()} is not 0 (the conduction loss is V0 |I|)")
            motor_current_a = 0.0
        out = np.zeros(self.n)
        inverter_battery_power(self.efficiency, self.regen_efficiency, self.conduction_drop_v,
                               _arr(motor_electrical_power_w, self.n, "motor_electrical_power_w"),
                               _arr(motor_current_a, self.n, "motor_current_a"), out)
        return out

    def motor_power_limits_w(self, battery_discharge_power_limit_w: Any,
                             battery_charge_power_limit_w: Any) -> tuple[np.ndarray, np.ndarray]:
        """(drive, regen) electrical power limits at the motor terminals."""
        drive, regen = np.zeros(self.n), np.zeros(self.n)
        inverter_motor_power_limits(self.efficiency, self.regen_efficiency,
                                    _arr(battery_discharge_power_limit_w, self.n, "discharge"),
                                    _arr(battery_charge_power_limit_w, self.n, "charge"), drive, regen)
        return drive, regen


class Battery:
    """Batched battery pack: parameter records, the OCV table and BATTERY_STATE_DTYPE state."""

    def __init__(self, params: BatteryParams, n_envs: int | None = None, initial_soc_percent: Any = None,
                 dt_s: float = 0.01, initial_temperature_c: Any = None):
        self.params = params
        self.n = _n_envs(params, n_envs=n_envs)
        self.records = battery_records(params, self.n)
        table = np.asarray(params.ocv_vs_soc_cell_v, dtype=np.float64)
        self.soc_table_percent = np.ascontiguousarray(table[:, 0])
        self.cell_ocv_table_v = np.ascontiguousarray(table[:, 1])
        self.state = np.zeros(self.n, dtype=BATTERY_STATE_DTYPE)
        soc0 = self.records["initial_soc_percent"] if initial_soc_percent is None else initial_soc_percent
        soc0 = _arr(soc0, self.n, "initial_soc_percent")
        if np.any(~np.isfinite(soc0)) or np.any(soc0 < 0.0) or np.any(soc0 > 100.0):
            raise ParameterError(f"initial_soc_percent = {soc0.tolist()}: expected numbers in [0, 100]")
        self.state["soc_percent"] = soc0
        self.state["capacity_ah"] = self.records["capacity_ah"]
        self.state["temperature_c"] = self._temperature(
            self.records["resistance_reference_temperature_c"] if initial_temperature_c is None
            else initial_temperature_c, "initial_temperature_c")
        self.initial_soc_percent = soc0.copy()
        self.refresh_limits(dt_s)

    def refresh_limits(self, dt_s: float) -> None:
        """Recompute OCV and the limits for a step of dt_s (the SOC-window limit depends on it)."""
        with _threads_for(self.n):
            battery_limits(self.records, self.state, self.soc_table_percent, self.cell_ocv_table_v, self._dt(dt_s))

    def step(self, power_request_w: Any, dt_s: float, ambient_temperature_c: Any = None) -> np.ndarray:
        """Draw this terminal power (W, discharge positive) for dt_s with the pack exchanging heat with
        ambient_temperature_c (degC, default: the resistance's reference temperature); returns the delivered
        power (W)."""
        amb = self._temperature(self.records["resistance_reference_temperature_c"] if ambient_temperature_c is None
                                else ambient_temperature_c, "ambient_temperature_c")
        args = (_arr(power_request_w, self.n, "power_request_w"), self._dt(dt_s), amb)
        with _threads_for(self.n):
            battery_step(self.records, self.state, self.soc_table_percent, self.cell_ocv_table_v, *args)
        return self.state["delivered_power_w"].copy()

    def _temperature(self, value: Any, name: str) -> np.ndarray:
        t = _arr(value, self.n, name)
        if np.any(~np.isfinite(t)) or np.any(t < -60.0) or np.any(t > 150.0):
            raise ParameterError(f"{name} = {t.tolist()}: expected degC in [-60, 150]")
        return t

    @staticmethod
    def _dt(dt_s: float) -> float:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s = {dt_s!r}: expected a finite number above 0")
        return float(dt_s)

    def ocv_v(self, soc_percent: Any) -> np.ndarray:
        """Pack open-circuit voltage at these SOCs (the corrected cell table times cells in series, per env)."""
        return pack_ocv_v(self.records, soc_percent, self.soc_table_percent, self.cell_ocv_table_v)

    @property
    def max_pack_voltage_v(self) -> np.ndarray:
        """V_b,max of the economy model: the pack OCV at 100 % SOC."""
        return pack_ocv_v(self.records, 100.0, self.soc_table_percent, self.cell_ocv_table_v)

    @property
    def soc_percent(self) -> np.ndarray:
        return self.state["soc_percent"].copy()

    def economy(self, distance_m: Any) -> tuple[np.ndarray, np.ndarray]:
        """(range in m, consumption in kWh/100 km) since construction, thesis 4.10 with V_b,max and Q_b,max,i."""
        r = electric_range_m(distance_m, self.initial_soc_percent, self.state["soc_percent"],
                             self.records["soc_max_percent"], self.records["soc_min_percent"])
        c = consumption_kwh_per_100km(distance_m, self.initial_soc_percent, self.state["soc_percent"],
                                      self.max_pack_voltage_v, self.records["capacity_ah"])
        return r, c
