"""Plant parameters: frozen dataclasses in SI units (unit in every name), loaded from TOML presets.

Every scalar field may also be given per environment as a sequence of length N (domain randomisation);
`PlantParams.n_envs` tells the batch size such a set implies. Loading validates every field and refuses a
bad one with a message naming the field, the value and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

Scalar = float | tuple[float, ...]  # a value, or one per env


def _f(lo: float, hi: float, doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


def _table(doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"table": True, "doc": doc})


def _choice(options: tuple[str, ...], doc: str = "", default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"choice": options, "doc": doc})


class ParameterError(ValueError):
    """A parameter, preset or override was refused; the message names the field, value and expectation."""


def _check_value(path: str, value: Any, meta: dict) -> Any:
    if "choice" in meta:
        if value not in meta["choice"]:
            raise ParameterError(f"{path} = {value!r}: expected one of {meta['choice']}")
        return value
    if meta.get("table"):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ParameterError(f"{path} = {value!r}: expected a table [[x, y], ...] of numbers") from None
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
            raise ParameterError(f"{path} has shape {arr.shape}: expected a table of at least 2 [x, y] rows")
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{path} = {value!r}: table holds NaN or inf")
        if np.any(np.diff(arr[:, 0]) <= 0):
            raise ParameterError(f"{path}: the x column must increase strictly, got {arr[:, 0].tolist()}")
        return tuple(tuple(float(c) for c in row) for row in arr)
    lo, hi = meta["range"]
    if isinstance(value, bool):
        raise ParameterError(f"{path} = {value!r}: expected a number in [{lo}, {hi}]")
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value, dtype=np.float64).ravel()
        if arr.size == 0:
            raise ParameterError(f"{path} = []: expected a number or one number per env")
        for i, v in enumerate(arr):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"{path}[{i}] = {float(v)!r}: expected a finite number in [{lo}, {hi}]")
        return tuple(float(v) for v in arr)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{path} = {value!r}: expected a number in [{lo}, {hi}]") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ParameterError(f"{path} = {value!r}: expected a finite number in [{lo}, {hi}]")
    return v


class _Validated:
    """Mixin: validate and normalise every field on construction."""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            if {"range", "table", "choice"} & set(f.metadata):
                object.__setattr__(self, f.name, _check_value(f"{type(self).SECTION}.{f.name}",
                                                             getattr(self, f.name), f.metadata))
        self._check()

    def _check(self) -> None:
        """Cross-field checks (overridden where needed)."""

    def per_env_sizes(self) -> set[int]:
        return {len(getattr(self, f.name)) for f in fields(self)  # type: ignore[arg-type]
                if "range" in f.metadata and isinstance(getattr(self, f.name), tuple)}


@dataclass(frozen=True, kw_only=True)
class ChassisParams(_Validated):
    """Rigid body, load transfer, aerodynamic drag and rolling resistance."""

    SECTION = "chassis"
    mass_kg: Scalar = _f(300.0, 5000.0, "vehicle mass including driver and equipment")
    wheelbase_m: Scalar = _f(1.5, 4.5)
    cg_height_m: Scalar = _f(0.2, 1.5, "centre of gravity above ground")
    front_static_load_fraction: Scalar = _f(0.2, 0.8, "share of the weight on the front axle at rest")
    drag_area_m2: Scalar = _f(0.1, 3.0, "drag coefficient times frontal area, Cd*A")
    air_density_kg_m3: Scalar = _f(0.45, 1.8)  # every road's air (vehicle.road.air_density_kg_m3: 0.49 .. 1.68)
    rolling_resistance_coefficient: Scalar = _f(0.0, 0.05)
    gravity_mps2: Scalar = _f(9.7, 9.9, default=9.81)


@dataclass(frozen=True, kw_only=True)
class WheelParams(_Validated):
    """Wheels and tyres; the mu-slip curve is Burckhardt's (road surfaces in vehicle.road)."""

    SECTION = "wheel"
    front_rolling_radius_m: Scalar = _f(0.15, 0.6)
    rear_rolling_radius_m: Scalar = _f(0.15, 0.6)
    front_inertia_kg_m2: Scalar = _f(0.2, 10.0, "wheel, tyre, hub, disc and drive shaft")
    rear_inertia_kg_m2: Scalar = _f(0.2, 10.0)
    slip_speed_floor_mps: Scalar = _f(0.05, 2.0, "speed below which slip is normalised by this floor",
                                      default=0.5)


@dataclass(frozen=True, kw_only=True)
class _PadFrictionLoad(_Validated):
    """A brake system's pad friction vs pressure and sliding speed: mu(T) x (1 + c_p (p - p_ref) + c_v (|omega|
    r_eff - v_ref)), clipped to 0.2 .. 2 (organic pads lose friction with contact pressure and speed, Eriksson and
    Jacobson, Tribol. Int. 33 (2000); the thesis varied its EHB pressure and found none, 6.3.1)."""

    pad_mu_per_pa: Scalar = _f(-3e-7, 3e-7, "c_p: relative change of the pad friction per Pa of caliper pressure "
                                            "above the reference (1e-7: 0.1 per MPa); 0: none", default=0.0)
    pad_mu_reference_pressure_pa: Scalar = _f(0.0, 3e7, "p_ref: the pressure term is zero here", default=2e6)
    pad_mu_per_sliding_mps: Scalar = _f(-0.05, 0.05, "c_v: relative change per m/s of sliding speed (wheel speed x "
                                                     "effective radius) above the reference; 0: none", default=0.0)
    pad_mu_reference_sliding_speed_mps: Scalar = _f(0.0, 60.0, "v_ref: the speed term is zero here", default=5.0)


@dataclass(frozen=True, kw_only=True)
class OEMBrakeParams(_PadFrictionLoad):
    """Original hydraulic brakes: pedal map, master cylinder circuits, single-piston floating calipers."""

    SECTION = "oem_brake"
    pedal_travel_max_m: Scalar = _f(0.05, 0.25)
    pedal_map_front_pa: tuple = _table("pedal travel (m) -> front circuit pressure (Pa); holds dead travel")
    rear_knee_pa: Scalar = _f(0.0, 3e7, "rear circuit follows the front up to this pressure")
    rear_slope_above_knee: Scalar = _f(0.0, 1.0, "d p_rear / d p_front above the knee")
    hydraulic_time_constant_s: Scalar = _f(0.001, 0.2, "master cylinder to caliper lag")
    front_piston_diameter_m: Scalar = _f(0.02, 0.1)
    rear_piston_diameter_m: Scalar = _f(0.02, 0.1)
    front_pistons_per_pad: Scalar = _f(1.0, 6.0, default=1.0)
    rear_pistons_per_pad: Scalar = _f(1.0, 6.0, default=1.0)
    front_effective_radius_m: Scalar = _f(0.05, 0.25)
    rear_effective_radius_m: Scalar = _f(0.05, 0.25)
    front_pad_mu_vs_temperature: tuple = _table("temperature (degC) -> pad/disc friction coefficient")
    rear_pad_mu_vs_temperature: tuple = _table("temperature (degC) -> pad/disc friction coefficient")
    friction_pad_temperature_weight: Scalar = _f(
        0.0, 1.0, "the plant's pad friction (OEM and EHB) follows the pad-disc contact temperature T_disc + w "
        "(T_pad - T_disc); 0: the disc surface alone, as the thesis's software assumes (4.3.1)", default=0.0)
    pad_mu_scale_ratio: Scalar = _f(0.5, 1.5, "factor on both OEM pad mu(T) tables (a pad batch or bedding "
                                    "level)", default=1.0)
    pad_mu_fade_per_k2: Scalar = _f(
        0.0, 1e-5, "relative fall of the OEM pads' friction with the square of the temperature above 20 degC, on "
        "top of the tables: mu = scale * table(T) * max(1 - q max(T - 20, 0)^2, 0.1) (thesis 6.3.2: falling "
        "continuously with temperature); 0: the tables alone", default=0.0)


@dataclass(frozen=True, kw_only=True)
class EHBParams(_PadFrictionLoad):
    """Added electro-hydraulic brake: calipers on the same discs and the SBC pressure actuator (thesis 6.4)."""

    SECTION = "ehb"
    front_piston_diameter_m: Scalar = _f(0.02, 0.1)
    rear_piston_diameter_m: Scalar = _f(0.02, 0.1)
    front_pistons_per_pad: Scalar = _f(1.0, 6.0, default=1.0)
    rear_pistons_per_pad: Scalar = _f(1.0, 6.0, default=1.0)
    front_effective_radius_m: Scalar = _f(0.05, 0.25)
    rear_effective_radius_m: Scalar = _f(0.05, 0.25)
    pressure_max_pa: Scalar = _f(1e6, 3e7, "accumulator operating pressure bounds the output")
    dead_time_s: Scalar = _f(0.0, 0.2, "reaction time from request to first pressure change")
    apply_time_constant_s: Scalar = _f(0.001, 0.2)
    apply_rate_limit_pa_per_s: Scalar = _f(1e6, 1e9)
    release_time_constant_s: Scalar = _f(0.001, 0.2)
    release_rate_limit_pa_per_s: Scalar = _f(1e6, 1e9)
    ripple_single_corner_pa: Scalar = _f(0.0, 5e5, "regulation ripple amplitude, one corner regulating")
    ripple_all_corners_pa: Scalar = _f(0.0, 5e5, "regulation ripple amplitude, four corners regulating")
    ripple_frequency_hz: Scalar = _f(0.5, 100.0)
    ripple_full_pressure_pa: Scalar = _f(1e5, 3e7, "ripple grows linearly up to this pressure")
    pad_mu_peak: Scalar = _f(0.05, 1.0, "parabolic mu(T): peak value (thesis 6.3.1)")
    pad_mu_peak_temperature_c: Scalar = _f(0.0, 800.0)
    pad_mu_curvature_per_k2: Scalar = _f(0.0, 1e-4, "mu = peak - curvature * (T - T_peak)^2")
    pad_mu_floor: Scalar = _f(0.01, 1.0, default=0.1)
    pad_mu_manufacturer: Scalar = _f(0.05, 1.0, "the pad maker's friction coefficient (thesis 6.3.1 found about "
                                                "0.1 less); used by `regen validate` only", default=0.45)


@dataclass(frozen=True, kw_only=True)
class ABSParams(_Validated):
    """OEM anti-lock brakes: the hydraulic modulator's slip-threshold control of each corner's OEM wheel
    pressure (thesis 2.2; Bosch-type logic, Reif (ed.), Brakes, Brake Control and Driver Assistance Systems,
    Springer 2014). The EHB circuit bypasses it, as in the thesis car."""

    SECTION = "abs"
    enabled: str = _choice(("yes", "no"), "modulate the OEM wheel pressures (yes) or pass them through (no)")
    control_period_s: Scalar = _f(0.001, 0.05, "ECU loop: slip evaluated and valves switched at this rate")
    dump_slip: Scalar = _f(0.01, 0.6, "braking slip beyond which the outlet valve dumps pressure")
    hold_slip: Scalar = _f(0.005, 0.6, "braking slip beyond which the pressure is held (below it: build)")
    dump_rate_pa_per_s: Scalar = _f(1e6, 1e10, "pressure fall with the outlet valve open")
    build_rate_pa_per_s: Scalar = _f(1e5, 1e10, "pulsed pressure rise back towards the driver's pressure")
    min_speed_mps: Scalar = _f(0.0, 10.0, "no control below this reference speed (the wheels may stop)")
    reference_decel_margin_mps2: Scalar = _f(0.0, 5.0, "the reference speed falls at most this much faster than "
                                                       "the accelerometer's deceleration")
    engine_drag_control: str = _choice(("yes", "no"), "the ESC cancels the engine's drag torque (MSR), or suspends "
                                       "the motor's regen, while the ABS acts on a driven wheel, so engine braking or "
                                       "regen cannot hold a wheel locked", default="yes")

    def _check(self) -> None:
        if np.any(np.asarray(self.hold_slip) >= np.asarray(self.dump_slip)):
            raise ParameterError(f"abs.hold_slip = {self.hold_slip!r}: must be below abs.dump_slip = "
                                 f"{self.dump_slip!r}")


@dataclass(frozen=True, kw_only=True)
class DiscParams(_Validated):
    """One axle's disc and pads with the thesis heat model (3.1.1, 4.3); conduction by Eq 3.4/3.5."""

    SECTION = "disc"
    model: str = _choice(("lumped", "pie", "radial"), "disc temperature model of thesis 4.3.1")
    outer_radius_m: Scalar = _f(0.1, 0.25)
    inner_radius_m: Scalar = _f(0.03, 0.2, "inner edge of the friction ring")
    ring_thickness_m: Scalar = _f(0.005, 0.06, "total friction-ring thickness")
    vented: str = _choice(("yes", "no"))
    mass_kg: Scalar = _f(1.0, 30.0, "friction ring mass")
    conductivity_w_per_m_k: Scalar = _f(10.0, 100.0)
    specific_heat_j_per_kg_k: tuple = _table("temperature (degC) -> specific heat of the disc")
    vent_area_m2: Scalar = _f(0.0, 1.0, "vent channel wetted area (0 for a solid disc)")
    face_convection_x_w_per_m2_k: Scalar = _f(0.0, 500.0, "Eq 3.7 h = X + Y sqrt(v) - v (W/m^2/K), faces")
    face_convection_y_w_s05_per_m25_k: Scalar = _f(0.0, 200.0)
    vent_convection_x_w_per_m2_k: Scalar = _f(0.0, 500.0)
    vent_convection_y_w_s05_per_m25_k: Scalar = _f(0.0, 200.0)
    contact_conductance_w_per_m2_k: Scalar = _f(100.0, 1e6, "imperfect contact, third body to disc")
    oem_pad_area_m2: Scalar = _f(1e-3, 0.05, "one pad's friction area")
    oem_pad_thickness_m: Scalar = _f(0.003, 0.03)
    oem_pad_mass_kg: Scalar = _f(0.05, 2.0, "both pads")
    ehb_pad_area_m2: Scalar = _f(1e-3, 0.05)
    ehb_pad_thickness_m: Scalar = _f(0.003, 0.03)
    ehb_pad_mass_kg: Scalar = _f(0.05, 2.0)
    oem_pad_specific_heat_j_per_kg_k: tuple = _table()
    oem_pad_conductivity_w_per_m_k: tuple = _table()
    ehb_pad_specific_heat_j_per_kg_k: tuple = _table("thesis Fig 41: peak near 400 degC")
    ehb_pad_conductivity_w_per_m_k: tuple = _table("thesis Fig 41")
    pad_convection_x_w_per_m2_k: Scalar = _f(0.0, 500.0)
    pad_convection_y_w_s05_per_m25_k: Scalar = _f(0.0, 200.0)
    pad_exposed_area_m2: Scalar = _f(0.0, 0.05, "backplate and edges exposed to air, per pad pair")
    ehb_pad_inner_radius_m: Scalar = _f(0.03, 0.25, "EHB pads cover the ring from here outwards")
    ehb_caliper_angle_deg: Scalar = _f(0.0, 360.0, "EHB caliper position relative to the OEM caliper")
    radial_surface_mass_fraction: Scalar = _f(0.05, 0.6, "share of each ring in the two surface layers")
    radial_vent_mass_fraction: Scalar = _f(0.05, 0.6, "share of each ring in the vent layer")

    def _check(self) -> None:
        if np.any(np.asarray(self.inner_radius_m) >= np.asarray(self.outer_radius_m)):
            raise ParameterError(f"disc.inner_radius_m = {self.inner_radius_m!r}: must be below "
                                 f"outer_radius_m = {self.outer_radius_m!r}")
        fr = np.asarray(self.radial_surface_mass_fraction) + np.asarray(self.radial_vent_mass_fraction)
        if np.any(fr >= 0.95):
            raise ParameterError("disc.radial_surface_mass_fraction + radial_vent_mass_fraction = "
                                 f"{fr!r}: must stay below 0.95 so the core layer keeps mass")


@dataclass(frozen=True, kw_only=True)
class EngineParams(_Validated):
    """The thesis car's engine as a power-limited torque source behind a manual gearbox (FWD)."""

    SECTION = "engine"
    torque_curve_nm: tuple = _table("engine speed (rpm) -> full-load torque (Nm)")
    power_max_w: Scalar = _f(1e4, 1e6)
    idle_speed_rpm: Scalar = _f(400.0, 1500.0)
    max_speed_rpm: Scalar = _f(3000.0, 12000.0)
    gear_ratios: tuple[float, ...] = field(default=(), metadata={"doc": "gearbox ratios, first to top"})
    final_drive_ratio: Scalar = _f(1.0, 10.0)
    driveline_efficiency: Scalar = _f(0.5, 1.0)
    drag_torque_nm: Scalar = _f(0.0, 200.0, "closed-throttle friction torque at idle speed")
    drag_torque_per_krpm_nm: Scalar = _f(0.0, 100.0, "added drag torque per 1000 rpm")
    upshift_speed_rpm: Scalar = _f(1000.0, 8000.0)
    downshift_speed_rpm: Scalar = _f(500.0, 5000.0)

    def _check(self) -> None:
        g = self.gear_ratios
        if (not isinstance(g, (tuple, list)) or not 1 <= len(g) <= 8
                or not all(isinstance(x, (int, float)) and math.isfinite(x) and 0.2 <= x <= 8.0 for x in g)
                or any(b >= a for a, b in zip(g, g[1:], strict=False))):
            raise ParameterError(f"engine.gear_ratios = {g!r}: expected 1 to 8 decreasing ratios in [0.2, 8]")
        object.__setattr__(self, "gear_ratios", tuple(float(x) for x in g))
        if np.any(np.asarray(self.downshift_speed_rpm) * self.gear_ratios[0] / max(self.gear_ratios[-1], 1e-9)
                  < 0):
            raise ParameterError("engine.downshift_speed_rpm must be positive")
        if np.any(np.asarray(self.downshift_speed_rpm) >= np.asarray(self.upshift_speed_rpm)):
            raise ParameterError(f"engine.downshift_speed_rpm = {self.downshift_speed_rpm!r}: must be below "
                                 f"upshift_speed_rpm = {self.upshift_speed_rpm!r}")


@dataclass(frozen=True, kw_only=True)
class DriverParams(_Validated):
    """A human driver following a target speed with throttle and brake pedal."""

    SECTION = "driver"
    reaction_delay_s: Scalar = _f(0.0, 1.5, "delay from perception to pedal action")
    preview_s: Scalar = _f(0.0, 3.0, "how far ahead on the target trace the driver looks")
    speed_gain_per_s: Scalar = _f(0.0, 10.0, "desired acceleration per m/s of speed error")
    integral_gain_per_s2: Scalar = _f(0.0, 5.0)
    pedal_rate_max_mps: Scalar = _f(0.01, 5.0, "fastest foot movement on the brake pedal")
    throttle_rate_max_per_s: Scalar = _f(0.1, 20.0)
    coast_band_mps2: Scalar = _f(0.0, 1.0, "desired deceleration the driver leaves to coasting")
    nominal_decel_per_pressure_mps2_per_pa: Scalar = _f(1e-8, 1e-5, "driver's belief of deceleration per "
                                                                    "front circuit pressure")
    period_s: Scalar = _f(0.001, 0.1, default=0.01)


@dataclass(frozen=True, kw_only=True)
class SensorParams(_Validated):
    """Sample period and imperfections of the measured signals (vehicle.signals lists them)."""

    SECTION = "sensors"
    period_s: Scalar = _f(0.001, 0.1, "sample period of the measured signals", default=0.01)
    torque_wheel_delay_s: Scalar = _f(0.0, 1.0, "wireless transmission delay (thesis 6.2.2)", default=0.244)
    torque_wheel_noise_nm: Scalar = _f(0.0, 100.0, default=0.0)
    pressure_noise_pa: Scalar = _f(0.0, 1e5, default=0.0)
    pressure_quantum_pa: Scalar = _f(0.0, 1e5, default=0.0)
    accel_noise_mps2: Scalar = _f(0.0, 1.0, default=0.0)
    wheel_speed_noise_rad_s: Scalar = _f(0.0, 1.0, default=0.0)
    pedal_quantum_m: Scalar = _f(0.0, 0.005, default=0.0)
    signal_delay_s: Scalar = _f(0.0, 0.5, "delay of all other measured signals", default=0.0)


@dataclass(frozen=True, kw_only=True)
class SimParams(_Validated):
    """Time steps and the environment around the car."""

    SECTION = "sim"
    physics_dt_s: Scalar = _f(1e-4, 5e-3, default=1e-3)
    thermal_period_s: Scalar = _f(1e-3, 0.1, "thermal networks update at this period", default=0.01)
    ambient_temperature_c: Scalar = _f(-40.0, 50.0, default=20.0)


@dataclass(frozen=True, kw_only=True)
class PropulsionParams(_Validated):
    """What propels the car and where (optional section; absent means the thesis car's engine, FWD).

    kind "engine": EngineParams behind the manual gearbox. kind "motor": a battery-electric drive, the
    motor of vehicle.driveline (sections [motor], [power_electronics] and [battery], present only for this
    kind) through a single reduction gear and an open differential; it propels the car and brakes it by
    regeneration, and there is no [engine]. The motor_*, auxiliary and regen fields apply to kind "motor".
    """

    SECTION = "propulsion"
    kind: str = _choice(("engine", "motor"), "engine + gearbox, or battery-electric motor", default="engine")
    driven_axle: str = _choice(("front", "rear"), "axle the propulsion drives (open differential)",
                               default="front")
    motor_gear_ratio: Scalar = _f(1.0, 30.0, "motor speed / driven wheel speed (reduction gear and final "
                                             "drive); required for kind 'motor'", default=1.0)
    motor_drivetrain_efficiency: Scalar = _f(0.5, 1.0, "reduction gear and differential: wheel torque = "
                                                       "motor torque * ratio * eta driving, / eta regenerating",
                                             default=0.97)
    auxiliary_power_w: Scalar = _f(0.0, 2.0e4, "constant low-voltage and auxiliary load on the battery "
                                               "(a scenario may add a trace: meta['aux_power_w'])", default=0.0)
    regen_lift_off_decel_mps2: Scalar = _f(0.0, 5.0, "the car's own regen with the accelerator released "
                                                     "(one-pedal): motor braking force = mass * this", default=0.0)
    regen_fade_speed_mps: Scalar = _f(0.1, 10.0, "lift-off regen fades linearly to zero below this wheel "
                                                 "speed", default=2.0)


# ---------------------------------------------------- battery-electric drive (models in vehicle.driveline)
@dataclass(frozen=True, kw_only=True)
class MotorParams(_Validated):
    """DC-equivalent traction machine with a three-node thermal network (thesis 3.2, 4.5, 4.6)."""

    SECTION = "motor"
    torque_constant_nm_per_a: Scalar = _f(0.01, 10.0, "k = k_t = k_e at full field (Eq 3.14, 3.15; N m/A = V s/rad)")
    winding_resistance_ohm: Scalar = _f(1e-4, 5.0, "armature/winding resistance R of Eq 3.10")
    rated_current_a: Scalar = _f(1.0, 5000.0, "maximum (peak-rated) current; sets E_peak and the torque cap")
    power_limit_w: Scalar = _f(100.0, 1e6, "shaft power limit |T omega|")
    max_speed_rad_s: Scalar = _f(10.0, 5000.0, "the envelope ends here: no torque above this speed")
    winding_heat_capacity_j_per_k: Scalar = _f(1.0, 1e6, "copper and insulation")
    rotor_heat_capacity_j_per_k: Scalar = _f(1.0, 1e6)
    housing_heat_capacity_j_per_k: Scalar = _f(1.0, 1e6, "stator iron and housing")
    winding_housing_conductance_w_per_k: Scalar = _f(0.01, 1e5, "through slot insulation and stator iron")
    winding_rotor_conductance_w_per_k: Scalar = _f(0.0, 1e5, "across the air gap")
    rotor_housing_conductance_w_per_k: Scalar = _f(0.0, 1e5, "through shaft and bearings")
    coolant_conductance_w_per_k: Scalar = _f(0.0, 1e5, "housing to the water jacket")
    ambient_conductance_w_per_k: Scalar = _f(0.0, 1e4, "housing outer surface convection h*A")
    coolant_temperature_c: Scalar = _f(-40.0, 120.0)
    winding_temperature_limit_c: Scalar = _f(40.0, 250.0, "derating starts at this winding temperature")
    derating_band_k: Scalar = _f(0.1, 200.0, "allowed current falls linearly to zero over this band")

    def _check(self) -> None:
        sink = np.asarray(self.coolant_conductance_w_per_k) + np.asarray(self.ambient_conductance_w_per_k)
        if np.any(sink <= 0.0):
            raise ParameterError(f"motor.coolant_conductance_w_per_k = {self.coolant_conductance_w_per_k!r} and "
                                 f"motor.ambient_conductance_w_per_k = {self.ambient_conductance_w_per_k!r}: "
                                 "at least one must be above 0 so the housing can shed heat")


@dataclass(frozen=True, kw_only=True)
class PowerElectronicsParams(_Validated):
    """Inverter: one constant efficiency in both directions (thesis 3.4, 4.6.3) plus an optional conduction loss
    V0 |I| (semiconductor threshold voltage times motor current: Wintrich et al., Application Manual Power
    Semiconductors, SEMIKRON 2015, 3.3.2 P_cond = V_CE0 I + r_CE I^2), a loss that is a large share at low
    speed and small at high power (a part-load loss the constant efficiency cannot give)."""

    SECTION = "power_electronics"
    efficiency: Scalar = _f(0.5, 1.0, "battery power = motor power / eta motoring, * eta regenerating")
    regen_efficiency: Scalar = _f(0.0, 1.0, "battery power = motor power * this regenerating (a converter's losses "
                                            "differ by direction); 0: the same as efficiency", default=0.0)
    conduction_drop_v: Scalar = _f(0.0, 20.0, "conduction loss = this * |motor current|, on top of the efficiency "
                                              "(W per A); 0: constant efficiency only", default=0.0)


@dataclass(frozen=True, kw_only=True)
class BatteryParams(_Validated):
    """Li-ion pack: OCV(SOC), internal resistance (Arrhenius in the pack temperature), C-rate limits, SOC window,
    linear fade (thesis 3.3, 4.7), a lumped pack temperature."""

    SECTION = "battery"
    capacity_ah: Scalar = _f(0.1, 1000.0, "initial (fresh) capacity Q_b,max,i")
    cells_in_series: Scalar = _f(1.0, 1000.0, "pack OCV = cells_in_series * cell OCV; a whole number")
    ocv_vs_soc_cell_v: tuple = _table("SOC (%) -> open-circuit voltage of one cell (V), from 0 to 100 %")
    internal_resistance_ohm: Scalar = _f(1e-4, 10.0, "pack resistance: V = OCV - I R, discharge positive")
    max_discharge_c_rate_per_h: Scalar = _f(0.0, 200.0, "discharge current limit = this * capacity")
    max_charge_c_rate_per_h: Scalar = _f(0.0, 200.0, "charge current limit = this * capacity")
    soc_min_percent: Scalar = _f(0.0, 100.0, "no discharge below this SOC")
    soc_max_percent: Scalar = _f(0.0, 100.0, "no charge above this SOC")
    initial_soc_percent: Scalar = _f(0.0, 100.0)
    capacity_fade_per_cycle: Scalar = _f(0.0, 0.01, "fraction of the initial capacity lost per equivalent "
                                                    "full cycle (throughput Ah / (2 Q_i))")
    ocv_offset_cell_v: Scalar = _f(-0.5, 0.5, "correction of the cell OCV table: + offset + slope (SOC - 50 %)",
                                   default=0.0)
    ocv_slope_cell_v_per_percent: Scalar = _f(-0.01, 0.01, "see ocv_offset_cell_v (V per % of SOC)", default=0.0)
    polarisation_resistance_ohm: Scalar = _f(0.0, 1.0, "R1 of a first-order Thevenin RC branch in series with R "
                                                       "(the voltage that builds and decays with the current); 0: none",
                                             default=0.0)
    polarisation_time_constant_s: Scalar = _f(0.1, 3600.0, "tau = R1 C1 of the RC branch", default=30.0)
    charge_derate_start_soc_percent: Scalar = _f(0.0, 100.0, "above this SOC the charge current limit falls "
                                                             "linearly to 0 at soc_max_percent (a BMS's high-SOC "
                                                             "regen derating); at or above soc_max_percent: none",
                                                 default=100.0)
    charge_derate_below_temperature_c: Scalar = _f(-40.0, 60.0, "below this pack temperature the charge current "
                                                                "limit falls by charge_derate_per_k per K",
                                                   default=10.0)
    charge_derate_per_k: Scalar = _f(0.0, 1.0, "see charge_derate_below_temperature_c (lithium-plating protection "
                                               "in the cold); 0: none", default=0.0)
    resistance_activation_energy_j_per_mol: Scalar = _f(
        0.0, 1.0e5, "Arrhenius: R(T) = internal_resistance_ohm exp(Ea / R_gas (1/T - 1/T_ref)); 0: R independent "
                    "of temperature", default=0.0)
    resistance_reference_temperature_c: Scalar = _f(-40.0, 80.0, "T_ref: the temperature at which the resistance "
                                                                 "is internal_resistance_ohm", default=25.0)
    heat_capacity_j_per_k: Scalar = _f(1.0, 1.0e7, "pack heat capacity C of the lumped thermal model "
                                                   "C dT/dt = I^2 R(T) + V1^2 / R1 - G (T - T_ambient)", default=2.0e5)
    thermal_conductance_w_per_k: Scalar = _f(0.0, 1.0e4, "G: heat flow from the pack to the ambient per K",
                                             default=30.0)

    def _check(self) -> None:
        cells = np.atleast_1d(np.asarray(self.cells_in_series))
        if np.any(cells != np.round(cells)):
            raise ParameterError(f"battery.cells_in_series = {self.cells_in_series!r}: expected a whole number")
        table = np.asarray(self.ocv_vs_soc_cell_v)
        if table[0, 0] != 0.0 or table[-1, 0] != 100.0:
            raise ParameterError(f"battery.ocv_vs_soc_cell_v: the SOC column must run from 0 to 100 %, got "
                                 f"{table[0, 0]} to {table[-1, 0]}")
        if np.any(table[:, 1] <= 0.0) or np.any(table[:, 1] > 10.0) or np.any(np.diff(table[:, 1]) < 0.0):
            raise ParameterError(f"battery.ocv_vs_soc_cell_v: cell voltages {table[:, 1].tolist()} must lie in "
                                 "(0, 10] V and not fall with SOC")
        if np.any(np.asarray(self.soc_min_percent) >= np.asarray(self.soc_max_percent)):
            raise ParameterError(f"battery.soc_min_percent = {self.soc_min_percent!r}: must be below "
                                 f"soc_max_percent = {self.soc_max_percent!r}")


@dataclass(frozen=True, kw_only=True)
class PlantParams:
    """The whole simulated car. `front_disc` and `rear_disc` are DiscParams.

    Optional parts (None when the preset has no such section):

    * `propulsion` (PropulsionParams): None means kind "engine", front axle driven (the thesis car);
    * `engine`: present exactly for kind "engine";
    * `motor`, `power_electronics`, `battery` (vehicle.driveline MotorParams, PowerElectronicsParams,
      BatteryParams): present exactly for kind "motor";
    * `ehb`: the added electro-hydraulic brake; a car without an [ehb] section has no EHB (`has_ehb`):
      its EHB gain is zero, its disc sections leave out the ehb_* pad fields (the loader fills them with
      the OEM pad's values as unused placeholders) and the plant detaches the EHB pad from the thermal
      network.
    """

    name: str
    description: str
    chassis: ChassisParams
    wheel: WheelParams
    oem_brake: OEMBrakeParams
    ehb: EHBParams | None = None
    front_disc: DiscParams
    rear_disc: DiscParams
    engine: EngineParams | None = None
    driver: DriverParams
    sensors: SensorParams
    sim: SimParams
    sources: dict = field(default_factory=dict)
    propulsion: PropulsionParams | None = None
    abs: ABSParams | None = None
    motor: MotorParams | None = None
    power_electronics: PowerElectronicsParams | None = None
    battery: BatteryParams | None = None

    def __post_init__(self) -> None:
        kind = self.propulsion_kind
        required, forbidden = section_rules(kind)
        missing = sorted(k for k in required if getattr(self, k) is None)
        if missing:
            raise ParameterError(f"missing section(s) {missing} (propulsion.kind = {kind!r})")
        extra = sorted(k for k in forbidden if getattr(self, k) is not None)
        if extra:
            raise ParameterError(f"section(s) {extra} do not apply to propulsion.kind = {kind!r}")
        for k, cls in all_sections().items():
            v = getattr(self, k)
            if v is not None and not isinstance(v, cls):
                raise ParameterError(f"[{k}] must be a {cls.__name__}, got {type(v).__name__}")

    @property
    def propulsion_kind(self) -> str:
        """"engine" (the default when there is no [propulsion] section) or "motor"."""
        return self.propulsion.kind if self.propulsion is not None else "engine"

    @property
    def effective_propulsion(self) -> PropulsionParams:
        """The [propulsion] section, or its defaults (engine, front axle) when the preset has none."""
        return self.propulsion if self.propulsion is not None else PropulsionParams()

    @property
    def has_ehb(self) -> bool:
        """Whether the car carries the added EHB (an [ehb] section)."""
        return self.ehb is not None

    def sections(self) -> dict[str, _Validated]:
        """The sections this car has (for the thesis car exactly SECTIONS)."""
        return {k: getattr(self, k) for k in all_sections() if getattr(self, k) is not None}

    @property
    def n_envs(self) -> int:
        """Batch size implied by per-env fields (1 when all are scalars)."""
        sizes = set().union(*(s.per_env_sizes() for s in self.sections().values()))
        if len(sizes) > 1:
            raise ParameterError(f"per-env parameters have different lengths {sorted(sizes)}")
        return sizes.pop() if sizes else 1

    def replace(self, **overrides: Any) -> PlantParams:
        """Copy with overrides given as "section.field" = value (validated)."""
        return apply_overrides(self, overrides)


# The thesis car's sections (all present in saab-93-ehb); `ehb` is optional and `engine` applies to
# propulsion kind "engine" only (see section_rules).
SECTIONS: dict[str, type] = {
    "chassis": ChassisParams, "wheel": WheelParams, "oem_brake": OEMBrakeParams, "ehb": EHBParams,
    "front_disc": DiscParams, "rear_disc": DiscParams, "engine": EngineParams, "driver": DriverParams,
    "sensors": SensorParams, "sim": SimParams,
}
MOTOR_SECTIONS = ("motor", "power_electronics", "battery")
PROPULSION_KINDS = ("engine", "motor")


def optional_sections() -> dict[str, type]:
    """Sections beyond SECTIONS: [propulsion], [abs] and the battery-electric drive of vehicle.driveline."""
    return {"propulsion": PropulsionParams, "abs": ABSParams, "motor": MotorParams,
            "power_electronics": PowerElectronicsParams, "battery": BatteryParams}


def all_sections() -> dict[str, type]:
    return {**SECTIONS, **optional_sections()}


def section_rules(kind: str) -> tuple[set[str], set[str]]:
    """(required, forbidden) section names for a propulsion kind; the others are optional."""
    base = set(SECTIONS) - {"ehb", "engine"}
    if kind == "motor":
        return base | set(MOTOR_SECTIONS), {"engine"}
    return base | {"engine"}, set(MOTOR_SECTIONS)


def _ehb_disc_fields() -> list[str]:
    return [f.name for f in fields(DiscParams) if f.name.startswith("ehb_")]


def _no_ehb_placeholders(key: str, data: dict) -> dict:
    """A disc table of a car without EHB: refuse EHB pad fields, fill them from the OEM pad (unused)."""
    if not isinstance(data, dict):
        return data
    given = sorted(set(_ehb_disc_fields()) & set(data))
    if given:
        raise ParameterError(f"[{key}] has EHB pad field(s) {given} but the car has no [ehb] section (no EHB "
                             "fitted); drop them or add [ehb]")
    out = dict(data)
    for name in _ehb_disc_fields():
        src = {"ehb_pad_inner_radius_m": "inner_radius_m"}.get(name, name.replace("ehb_", "oem_", 1))
        if name == "ehb_caliper_angle_deg":
            out[name] = 0.0
        elif src in data:
            out[name] = data[src]
    return out


def _build_section(key: str, cls: type, data: dict) -> _Validated:
    if not isinstance(data, dict):
        raise ParameterError(f"[{key}] must be a table, got {type(data).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(f"[{key}] has unknown field(s) {unknown}; known: {sorted(known)}")
    missing = sorted(f.name for f in fields(cls) if f.name not in data
                     and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    if missing:
        raise ParameterError(f"[{key}] lacks required field(s) {missing}")
    try:
        obj = cls(**data)
    except ParameterError as e:
        raise ParameterError(str(e).replace(f"{cls.SECTION}.", f"{key}.", 1)) from None
    return obj


def params_from_dict(data: dict, origin: str = "<dict>") -> PlantParams:
    """Build and validate a PlantParams from a preset's parsed TOML."""
    meta = data.get("preset", {})
    allsec = all_sections()
    unknown = sorted(set(data) - set(allsec) - {"preset", "sources"})
    if unknown:
        raise ParameterError(f"{origin}: unknown section(s) {unknown}; known: {sorted(allsec)}")
    prop = _build_section("propulsion", PropulsionParams, data["propulsion"]) if "propulsion" in data else None
    kind = prop.kind if prop is not None else "engine"
    required, forbidden = section_rules(kind)
    missing = sorted(required - set(data))
    if missing:
        why = f" (propulsion.kind = {kind!r})" if set(missing) & ({"engine"} | set(MOTOR_SECTIONS)) else ""
        raise ParameterError(f"{origin}: missing section(s) {missing}{why}")
    extra = sorted(forbidden & set(data))
    if extra:
        raise ParameterError(f"{origin}: section(s) {extra} do not apply to propulsion.kind = {kind!r}")
    if kind == "motor" and "motor_gear_ratio" not in data["propulsion"]:
        raise ParameterError(f"{origin}: [propulsion] lacks required field(s) ['motor_gear_ratio'] for "
                             "kind 'motor'")
    tables = dict(data)
    if "ehb" not in data:
        for key in ("front_disc", "rear_disc"):
            tables[key] = _no_ehb_placeholders(key, data[key])
    built = {k: _build_section(k, cls, tables[k]) for k, cls in allsec.items() if k in tables}
    try:
        p = PlantParams(name=str(meta.get("name", origin)), description=str(meta.get("description", "")),
                        sources=dict(data.get("sources", {})), **built)
    except ParameterError as e:
        raise ParameterError(f"{origin}: {e}") from None
    _ = p.n_envs
    return p


def preset_names() -> list[str]:
    return sorted(p.name.removesuffix(".toml") for p in resources.files("vehicle.presets").iterdir()
                  if p.name.endswith(".toml"))


def load_preset(name_or_path: str | Path, **overrides: Any) -> PlantParams:
    """Load a shipped preset by name (see `preset_names`) or a TOML file, then apply overrides."""
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.is_file():
        text, origin = path.read_text(encoding="utf-8"), str(path)
    else:
        names = preset_names()
        if str(name_or_path) not in names:
            shipped = ", ".join(names)
            if path.suffix == ".toml" or len(path.parts) > 1:  # meant as a file
                what = ("no such file" if not path.exists() else "not a file" if not path.is_file()
                        else "not a .toml file")
                raise ParameterError(f"preset {str(name_or_path)!r}: {what} ({path.resolve()}) and no shipped "
                                     f"preset of that name; shipped: {shipped}")
            raise ParameterError(f"preset {str(name_or_path)!r}: no shipped preset of that name (a preset file "
                                 f"is a path ending in .toml); shipped: {shipped}")
        text = resources.files("vehicle.presets").joinpath(f"{name_or_path}.toml").read_text(encoding="utf-8")
        origin = f"preset {name_or_path}"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"{origin}: invalid TOML: {e}") from None
    p = params_from_dict(data, origin)
    return apply_overrides(p, overrides) if overrides else p


def group_overrides(overrides: dict[str, Any], sections: dict[str, type]) -> dict[str, dict[str, Any]]:
    """{"section.field": value} -> {section: {field: value}}, refusing unknown sections."""
    by_section: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        sec, _, name = key.replace("__", ".").partition(".")
        if sec not in sections or not name:
            raise ParameterError(f"override {key!r}: expected 'section.field' with section in {sorted(sections)}")
        by_section.setdefault(sec, {})[name] = value
    return by_section


def rebuild_section(sec: str, cls: type, obj: _Validated | None, vals: dict[str, Any]) -> _Validated:
    """A validated copy of one section (or a new one from `vals` when obj is None) with fields replaced."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(vals) - known)
    if unknown:
        raise ParameterError(f"override {sec}.{unknown[0]}: unknown field; known: {sorted(known)}")
    current = {f.name: getattr(obj, f.name) for f in fields(cls)} if obj is not None else {}
    current.update(vals)
    return _build_section(sec, cls, current)


def apply_overrides(p: PlantParams, overrides: dict[str, Any]) -> PlantParams:
    """Return a validated copy; keys are "section.field" (e.g. "chassis.mass_kg", "battery.capacity_ah")."""
    allsec = all_sections()
    new = {}
    for sec, vals in group_overrides(overrides, allsec).items():
        obj = getattr(p, sec)
        if obj is None and sec != "propulsion":
            raise ParameterError(f"override {sec}.{next(iter(vals))}: this car has no [{sec}] section")
        new[sec] = rebuild_section(sec, allsec[sec], obj, vals)
    out = dataclasses.replace(p, **new)
    _ = out.n_envs
    return out


def per_env(value: Any, n: int, path: str = "value") -> np.ndarray:
    """Broadcast a scalar or per-env tuple to shape (n,)."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape == (n,):
        return a.copy()
    raise ParameterError(f"{path} has {a.size} per-env values, expected 1 or {n}")
