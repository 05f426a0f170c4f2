"""Explain stage: the library of named candidate extensions.

Each `Effect` is a small physical change with a meaning, a parameter vector with bounds, and a one-line
source. It is never a second copy of the physics: a "plant" effect sets parameters of the one plant model
(dotted preset keys, per env), an "input" effect transforms a measured input the replay feeds the plant
(grade, logged heating power), and a "sensor" effect transforms the predicted measured signal (gain, offset,
delay of a channel). Effects compose: each returns parameter changes relative to the preset (deltas), and
the changes of several effects on one key add up.

`effects_for(params, target)` lists the effects that apply to a car and target; `by_name` finds one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vehicle.params import PlantParams

from .replay import INPUT_NOMINAL, Drive, Prediction

REFERENCE_TEMPERATURE_C = 20.0


@dataclass(frozen=True)
class Param:
    """One fitted parameter: name with its unit, the no-effect value and bounds."""

    name: str
    nominal: float
    lo: float
    hi: float
    doc: str = ""
    probe: float | None = None  # linearise at the nominal value by a secant to here (limits: see fit.linearise)


@dataclass(frozen=True)
class Effect:
    """A named candidate extension.

    Arguments:
        name: library name (what findings report).
        kind: "plant", "input" or "sensor".
        target: the target it applies to (vehicle.identify.replay.TARGETS).
        meaning: one line on what it models.
        source: one line on where the form comes from.
        params: the parameter vector (Param per entry).
        deltas: (theta, drive, preset) -> {dotted key: change against the preset} (plant and input effects).
        transform: (theta, drive, prediction, predicted target) -> transformed predicted target (sensor effects).
        preset_keys: (theta, preset) -> {dotted key: value} to write into an extended preset (plant effects
            that are plain preset parameters); None when the effect is not a preset parameter.
        signals: the measured signals it explains.
    """

    name: str
    kind: str
    target: str
    meaning: str
    source: str
    params: tuple[Param, ...]
    deltas: Callable | None = None
    transform: Callable | None = None
    preset_keys: Callable | None = None
    signals: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)

    @property
    def theta0(self) -> np.ndarray:
        return np.array([p.nominal for p in self.params])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([p.lo for p in self.params]), np.array([p.hi for p in self.params])


def _scalar(params: PlantParams, key: str) -> float:
    sec, name = key.split(".", 1)
    return float(np.mean(getattr(getattr(params, sec), name)))


def _absolute(name: str, key: str, lo: float, hi: float, target: str, meaning: str, source: str,
              params: PlantParams, signals: tuple[str, ...], probe: str | None = None) -> Effect:
    """An effect that is one preset parameter, fitted as its absolute value (nominal: the preset's).
    probe "lo" ("hi"): a limit that acts only beyond the level a drive reaches; linearised at the preset's
    value by the secant to the lower (upper) bound (a small step there sees no change)."""
    nom = _scalar(params, key)
    lo, hi = min(lo, nom), max(hi, nom)
    return Effect(name=name, kind="plant", target=target, meaning=meaning, source=source,
                  params=(Param(key, nom, lo, hi, "preset parameter", {"lo": lo, "hi": hi}.get(probe or "")),),
                  deltas=lambda th, d, p, k=key, n=nom: {k: float(th[0]) - n},
                  preset_keys=lambda th, p, k=key: {k: float(th[0])}, signals=signals)


BEV_SIGNALS = ("battery_current_a", "battery_energy")
BRAKE_SIGNALS = ("torque_wheel", "ehb_pressure", "disc_temperature")


# Battery resistance (constant or vs temperature) is not in the battery_energy library: the battery's terminal
# energy V * I is what the motor, inverter and auxiliaries draw, whatever the internal resistance (it changes
# the terminal voltage and current, not their product), so per-drive energy cannot see it; the battery_voltage
# target does (_battery_voltage_effects).
VOLTAGE_SIGNALS = ("battery_voltage_v",)


def _battery_voltage_effects(params: PlantParams) -> list[Effect]:
    """What the pack's terminal voltage under the logged power sees: its resistance, the resistance's
    temperature dependence, its OCV curve and the capacity the SOC follows."""
    t = "battery_voltage"
    r = _scalar(params, "battery.internal_resistance_ohm")
    q = _scalar(params, "battery.capacity_ah")
    return [
        _absolute("battery_resistance", "battery.internal_resistance_ohm", 0.3 * r, 3.0 * r, t,
                  "the pack's internal resistance at its reference temperature (V = OCV - I R)",
                  "thesis 3.3 (internal resistance battery model)", params, VOLTAGE_SIGNALS),
        # Ea with the resistance at its reference: a temperature dependence turns R about T_ref, one shape
        _preset_vector("battery_resistance_vs_temperature", params, t,
                       "the pack resistance falling as the pack warms: Arrhenius activation energy Ea, with the "
                       "resistance at the reference temperature",
                       "Waag, Kaebitz, Sauer 2013 (Applied Energy 102): Li-ion impedance vs temperature, Arrhenius",
                       (("battery.resistance_activation_energy_j_per_mol", 0.0, 80000.0),
                        ("battery.internal_resistance_ohm", 0.3 * r, 3.0 * r)), VOLTAGE_SIGNALS),
        _preset_vector("battery_ocv_curve", params, t,
                       "the cells' open-circuit curve off the preset's table: an offset (V per cell) and a tilt "
                       "about 50 % SOC (V per cell per %)",
                       "the preset's OCV table is a representative NMC curve, not this pack's (bev-compact sources)",
                       (("battery.ocv_offset_cell_v", -0.5, 0.5),
                        ("battery.ocv_slope_cell_v_per_percent", -0.01, 0.01)),
                       VOLTAGE_SIGNALS),
        _absolute("battery_polarisation", "battery.polarisation_resistance_ohm", 0.0, 3.0 * r, t,
                  "a voltage that builds and decays with the current (diffusion, charge transfer): the resistance "
                  "R1 of a first-order RC branch at the preset's time constant",
                  "Thevenin equivalent circuit (Plett, Battery Management Systems I, 2015, sec. 2.6; He, Xiong, Fan "
                  "2011, Energies 4: the one-RC model)", params, VOLTAGE_SIGNALS),
        _absolute("battery_capacity", "battery.capacity_ah", 0.7 * q, 1.3 * q, t,
                  "the capacity the SOC (and so the OCV) follows as charge flows", "coulomb counting, thesis 3.3",
                  params, VOLTAGE_SIGNALS)]


def _bev_effects(params: PlantParams) -> list[Effect]:
    t = "battery_energy"
    aux_key = "propulsion.auxiliary_power_w"
    road = _road_load(params, t, BEV_SIGNALS)
    out = [
        Effect("auxiliary_base_load", "plant", t,
               "low-voltage and thermal-management load beyond the logged heating and air-con (DC/DC, pumps, fans)",
               "Steinstraeter et al. 2020 (i3 data set): battery power at rest exceeds logged heating + A/C",
               (Param("auxiliary_power_change_w", 0.0, -_scalar(params, aux_key), 3000.0,
                      "added to propulsion.auxiliary_power_w"),),
               deltas=lambda th, d, p: {aux_key: float(th[0])},
               preset_keys=lambda th, p: {aux_key: _scalar(p, aux_key) + float(th[0])}, signals=BEV_SIGNALS),
        Effect("auxiliary_load_vs_ambient", "plant", t,
               "auxiliary load that grows as the ambient temperature leaves 20 degC (cabin and battery conditioning)",
               "Liu et al. 2018 (Applied Energy 227, 'EV energy vs ambient temperature'): HVAC/auxiliary power rises "
               "away from ~20 degC on both sides",
               (Param("auxiliary_power_per_k_w", 0.0, 0.0, 150.0,
                      "W per K of |drive mean ambient - 20 degC|"),),
               deltas=lambda th, d, p: {aux_key: float(th[0]) * abs(d.conditions["ambient_temperature_c"]
                                                                    - REFERENCE_TEMPERATURE_C)},
               signals=BEV_SIGNALS),
        Effect("heating_signal_gain", "input", t,
               "the logged heater power overstates (or understates) what the heater drew: drawn = gain * logged",
               "vehicle/logs.py notes: the i3 summer logs' CAN heating power often exceeds the battery power at rest",
               (Param("heating_gain", 1.0, 0.0, 1.5, "drawn heating power / logged"),),
               deltas=lambda th, d, p: {"input.heating_gain": float(th[0]) - 1.0}, signals=BEV_SIGNALS),
        road["mass"], road["aero_drag"], road["rolling_resistance"], road["road_load"], road["grade_offset"],
        road["grade_relief"], road["speed_sensor_gain"],
        _absolute("inverter_efficiency", "power_electronics.efficiency", 0.80, 0.99, t,
                  "power electronics efficiency (constant-efficiency inverter)", "thesis 3.4 / 4.6.3", params,
                  BEV_SIGNALS),
        road["drivetrain_efficiency"], road["regen_lift_off"], road["regen_charge_power_limit"],
        road["regen_limit_vs_soc"], road["regen_limit_vs_temperature"], road["regen_fade_speed"],
        Effect("battery_current_sensor", "sensor", t,
               "battery current sensor gain and offset: measured I = gain * I + offset",
               "current sensor calibration (BMS shunt / Hall sensor gain and offset error)",
               (Param("current_gain", 1.0, 0.9, 1.1, "measured / true current"),
                Param("current_offset_a", 0.0, -10.0, 10.0, "A")),
               transform=lambda th, d, pr, y: th[0] * y + th[1] * _window_voltage(pr), signals=("battery_current_a",)),
    ]
    return out


def _road_load(params: PlantParams, t: str, signals: tuple[str, ...]) -> dict[str, Effect]:
    """The mechanical side of a battery-electric car (road load, drivetrain, regen strategy), by name: effects
    that battery energy and the motor torque both see."""
    m = _scalar(params, "chassis.mass_kg")
    cda = _scalar(params, "chassis.drag_area_m2")
    mass = _absolute("mass", "chassis.mass_kg", 0.8 * m, 1.3 * m, t, "vehicle mass with occupants and load",
                     "Newton: inertial and climbing force m (dv/dt + g sin theta)", params, signals)
    aero = _absolute("aero_drag", "chassis.drag_area_m2", 0.5 * cda, 1.6 * cda, t, "aerodynamic drag area Cd*A",
                     "road load 0.5 rho CdA v^2 (Gillespie, Fundamentals of Vehicle Dynamics, ch. 4)", params, signals)
    rolling = _absolute("rolling_resistance", "chassis.rolling_resistance_coefficient", 0.004, 0.02, t,
                        "tyre rolling resistance coefficient", "road load c_rr m g (Gillespie ch. 4)", params, signals)
    out = [
        mass, aero, rolling,
        # the three together, each in its own bounds: a road load that needs all of them moved (a heavier car
        # that rolls harder and cleaves the air better, as the i3's own force balance says) is no single
        # effect, nor any pair
        _preset_vector("road_load", params, t,
                       "the road load as a coast-down measures it: the inertial mass, the constant (rolling) "
                       "resistance and the drag area fitted as one set",
                       "SAE J2263 / UN R154 road-load determination: f0 + f2 v^2 at the test mass, one set",
                       tuple((q.name, q.lo, q.hi) for e in (mass, rolling, aero) for q in e.params), signals),
        Effect("grade_offset", "input", t, "a constant bias of the grade derived from GPS elevation",
               "GPS altitude bias over distance (elevation-derived grade, vehicle/logs.py grade())",
               (Param("grade_offset", 0.0, -0.01, 0.01, "added to the grade, rise over run"),),
               deltas=lambda th, d, p: {"input.grade_offset": float(th[0])}, signals=signals),
        Effect("grade_relief", "input", t,
               "road relief the GPS elevation misses: w times the longitudinal accelerometer's grade above a minute",
               "accelerometer reads dv/dt + g sin(grade); its grade fused with GPS altitude (Sahlholm and "
               "Johansson, Control Eng. Practice 18, 2010); vehicle/logs.py grade_relief()",
               (Param("relief_weight", 0.0, 0.0, 1.5, "weight of the accelerometer's relief added to the grade"),),
               deltas=lambda th, d, p: {"input.grade_relief": float(th[0])},
               signals=(*signals, "longitudinal_accel_mps2")),
        Effect("speed_sensor_gain", "input", t,
               "the logged speed reads gain times the true speed (a speedometer or a rolling radius off its value)",
               "UN ECE R39: a speedometer may read high, never low, by up to 10 % + 4 km/h; tyre wear shrinks the "
               "radius a wheel-speed signal assumes",
               (Param("speed_gain", 1.0, 0.95, 1.1, "logged / true speed"),),
               deltas=lambda th, d, p: {"input.speed_gain": float(th[0]) - 1.0},
               # the shaft power a log without motor speed gives is logged torque x logged speed: gain x true
               transform=(lambda th, d, pr, y: y * (1.0 if "motor_speed_rad_s" in d.log.names else float(th[0])))
               if t == "motor_power" else None, signals=(*signals, "speed_mps")),
        _absolute("drivetrain_efficiency", "propulsion.motor_drivetrain_efficiency", 0.85, 1.0, t,
                  "reduction gear and differential efficiency", "single-speed EV gearbox losses (Gillespie ch. 2)",
                  params, signals),
        _absolute("regen_lift_off", "propulsion.regen_lift_off_decel_mps2", 0.3, 3.0, t,
                  "strength of the one-pedal lift-off regeneration", "BMW i3 one-pedal regen (bev-compact sources)",
                  params, signals),
        _absolute("regen_charge_power_limit", "battery.max_charge_c_rate_per_h", 0.5, 5.0, t,
                  "regen power limit through the battery charge current limit", "BMS charge current limit",
                  params, signals, probe="lo"),
        _absolute("regen_limit_vs_soc", "battery.charge_derate_start_soc_percent", 50.0, 100.0, t,
                  "the charge (regen) current limit falling from this SOC to zero at the top of the window",
                  "BMS high-SOC charge derating (BMW i3 owner's handbook 2014: recovery limited with a full battery)",
                  params, signals, probe="lo"),
        _absolute("regen_limit_vs_temperature", "battery.charge_derate_per_k", 0.0, 0.2, t,
                  "the charge (regen) current limit falling per K of pack temperature below the preset's onset",
                  "BMS cold charge derating against lithium plating (BMW i3 handbook 2014: recovery limited when "
                  "the battery is cold)", params, signals, probe="hi"),
        _absolute("regen_fade_speed", "propulsion.regen_fade_speed_mps", 0.5, 8.0, t,
                  "the speed below which the lift-off regen fades out (regen vs speed at the low end; the motor's "
                  "envelope and field weakening set it at the high end)", "one-pedal regen blending to the "
                  "friction brakes near standstill (bev-compact sources)", params, signals),
    ]
    return {e.name: e for e in out}


def _electric_side_effects(params: PlantParams) -> list[Effect]:
    """What the battery sees of a motor driven at the logged torque and speed: auxiliaries, the heating log,
    the inverter, the motor's copper loss, the current sensor, the speed sensor (the battery_energy effects of
    the electric side, scored on this target)."""
    t = "electric_energy"
    bev = {e.name: e for e in _bev_effects(params)}
    names = ("auxiliary_base_load", "auxiliary_load_vs_ambient", "heating_signal_gain", "inverter_efficiency",
             "battery_current_sensor", "speed_sensor_gain")  # the last: the motor speed a log without one gives
    r = _scalar(params, "motor.winding_resistance_ohm")
    return [dataclasses.replace(bev[n], target=t) for n in names] + [
        _absolute("motor_copper_loss", "motor.winding_resistance_ohm", 0.25 * r, 6.0 * r, t,
                  "the DC-equivalent machine's loss growing with torque squared (I^2 R, I = T / k)",
                  "thesis Eq 3.16 (V = k omega + I R); the lumped R also holds the stator iron's load-dependent part",
                  params, BEV_SIGNALS),
        _absolute("inverter_conduction_loss", "power_electronics.conduction_drop_v", 0.0, 15.0, t,
                  "the inverter's conduction loss V0 |I| on top of its constant efficiency",
                  "SEMIKRON application manual 3.3.2 (forward voltage of IGBT and diode)", params, BEV_SIGNALS),
        _regen_efficiency(params, t)]


def _regen_efficiency(params: PlantParams, t: str) -> Effect:
    """The inverter's efficiency while regenerating, apart from the motoring one (nominal: the effective value,
    the motoring efficiency where power_electronics.regen_efficiency is 0)."""
    key = "power_electronics.regen_efficiency"
    stored = _scalar(params, key)
    nom = stored if stored > 0.0 else _scalar(params, "power_electronics.efficiency")
    return Effect("inverter_regen_efficiency", "plant", t,
                  "the inverter's efficiency regenerating, apart from motoring (losses differ by direction)",
                  "thesis 4.6.3 constant efficiency, one per direction (a converter's switching and diode "
                  "conduction shares differ motoring and regenerating: SEMIKRON application manual 3.3)",
                  (Param(key, nom, min(0.7, nom), 1.0, "regenerating efficiency"),),
                  deltas=lambda th, d, p: {key: float(th[0]) - stored},
                  preset_keys=lambda th, p: {key: float(th[0])}, signals=BEV_SIGNALS)


def _motor_power_effects(params: PlantParams) -> list[Effect]:
    """What the shaft power from the inverter's torque signal sees: the mechanical side, and the signal's own
    gain and offset."""
    t = "motor_power"
    sig = ("motor_torque_nm",)
    return [*_road_load(params, t, sig).values(),
            Effect("motor_torque_sensor", "sensor", t,
                   "the inverter's torque estimate: measured = gain * shaft torque + offset",
                   "an inverter reports a flux-model torque estimate, not a torque measurement (Krishnan, "
                   "Electric Motor Drives, 2001, ch. 8)",
                   (Param("torque_gain", 1.0, 0.8, 1.25, "measured / shaft torque"),
                    Param("torque_offset_nm", 0.0, -20.0, 20.0, "Nm")),
                   transform=lambda th, d, pr, y: th[0] * y + th[1] * d.signals["speed_mps"]
                   * d.conditions["motor_speed_per_speed"], signals=sig)]

def _window_voltage(pr: Prediction) -> np.ndarray:
    v = pr.signals["meas_battery_voltage_v"]
    return 0.5 * (v[1:] + v[:-1])


def _delay(d: Drive, y: np.ndarray, delay_s: float) -> np.ndarray:
    t = d.t_s[1:]
    return np.interp(t - delay_s, t, y)


def _preset_vector(name: str, params: PlantParams, t: str, meaning: str, source: str,
                   keys_bounds: tuple[tuple[str, float, float], ...],
                   signals: tuple[str, ...] = BRAKE_SIGNALS) -> Effect:
    """An effect that is several preset parameters fitted together as one shape (absolute values; nominal: the
    preset's; each bound widened to hold it)."""
    keys = tuple(k for k, _, _ in keys_bounds)
    nom = [_scalar(params, k) for k in keys]
    return Effect(name, "plant", t, meaning, source,
                  tuple(Param(k, n, min(lo, n), max(hi, n), "preset parameter")
                        for (k, lo, hi), n in zip(keys_bounds, nom, strict=True)),
                  deltas=lambda th, d, p: {k: float(v) - n for k, v, n in zip(keys, th, nom, strict=True)},
                  preset_keys=lambda th, p: {k: float(v) for k, v in zip(keys, th, strict=True)}, signals=signals)


def _ehb_friction_vs_temperature(params: PlantParams, t: str) -> Effect:
    """The EHB pad's parabola mu = peak - curvature (T - T_peak)^2: its curvature and, with it, its peak level
    (a constant friction is the parabola's mean, below its peak: the two are one shape)."""
    return _preset_vector("ehb_pad_friction_vs_temperature", params, t,
                          "how the EHB pad friction varies with temperature: curvature of its parabola and its peak "
                          "level", "thesis 6.3.1 (figs. 53-54): mu = peak - curvature (T - T_peak)^2, no pressure "
                          "dependence", (("ehb.pad_mu_curvature_per_k2", 0.0, 1e-5), ("ehb.pad_mu_peak", 0.2, 0.6)))


def _oem_friction_vs_temperature(params: PlantParams, t: str) -> Effect:
    """The OEM pads' friction as scale * table(T) * (1 - q max(T - 20 degC, 0)^2): its fade and, with it, its
    level (a constant friction is the curve's mean, below its cold value: the two are one shape)."""
    return _preset_vector("oem_pad_friction_vs_temperature", params, t,
                          "how the OEM pad friction falls with temperature: a fade ~ (T - 20 degC)^2 and its level",
                          "thesis 6.3.2 (fig. 56): OEM pad friction falling continuously with temperature",
                          (("oem_brake.pad_mu_fade_per_k2", 0.0, 5e-6), ("oem_brake.pad_mu_scale_ratio", 0.7, 1.3)))


def _friction_load(params: PlantParams, t: str, sec: str, label: str) -> list[Effect]:
    """A brake system's pad friction vs caliper pressure and vs sliding speed (the plant's load factor on mu(T),
    vehicle.kernels.pad_mu_load_factor), one effect each."""
    src = "Eriksson and Jacobson, Tribol. Int. 33 (2000): organic pad friction falls with pressure and speed"
    if sec == "ehb":
        src += "; thesis 6.3.1 varied the EHB pressure and found no dependence"
    return [_absolute(f"{label.lower()}_pad_friction_vs_pressure", f"{sec}.pad_mu_per_pa", -2e-7, 2e-7, t,
                      f"{label} pad friction changing with caliper pressure (relative change per Pa)", src, params,
                      BRAKE_SIGNALS),
            _absolute(f"{label.lower()}_pad_friction_vs_sliding_speed", f"{sec}.pad_mu_per_sliding_mps", -0.04, 0.04,
                      t, f"{label} pad friction changing with sliding speed (relative change per m/s)", src, params,
                      BRAKE_SIGNALS)]


def _scale(name: str, keys: list[str], t: str, meaning: str, source: str, param: Param) -> Effect:
    """A plant effect that scales several preset parameters by one factor (nominal 1)."""
    return Effect(name, "plant", t, meaning, source, (param,),
                  deltas=lambda th, d, p: {k: (float(th[0]) - 1.0) * _scalar(p, k) for k in keys},
                  preset_keys=lambda th, p: {k: float(th[0]) * _scalar(p, k) for k in keys}, signals=BRAKE_SIGNALS)


def _brake_effects(params: PlantParams, t: str = "torque_wheel") -> list[Effect]:
    """The brake rig's library for the torque wheel or the disc temperature (t): friction, actuator and heat
    model effects on both, and each target's own sensor effects."""
    out = [_oem_friction_vs_temperature(params, t), *_friction_load(params, t, "oem_brake", "OEM"),
           _absolute("pad_friction_contact_temperature", "oem_brake.friction_pad_temperature_weight", 0.0, 1.0, t,
                     "the temperature both systems' pad friction follows, T_disc + w (T_pad - T_disc): how far it "
                     "lags the disc with the pad's own heating and cooling",
                     "thesis 6.3.1 (figs. 53-54: the same parabola over pad and over disc temperature) and 6.5 (a "
                     "friction transient the disc-temperature model misses)", params, BRAKE_SIGNALS)]
    if params.has_ehb:
        out += [
            _absolute("ehb_dead_time", "ehb.dead_time_s", 0.0, 0.2, t, "EHB actuator dead time",
                      "thesis 6.4.1 (0.05 s reaction)", params, BRAKE_SIGNALS),
            _absolute("ehb_apply_lag", "ehb.apply_time_constant_s", 0.005, 0.2, t,
                      "EHB pressure build-up time constant (asymmetric lag, apply side)", "thesis 6.4.2", params,
                      BRAKE_SIGNALS),
            _absolute("ehb_release_lag", "ehb.release_time_constant_s", 0.005, 0.2, t,
                      "EHB pressure release time constant (asymmetric lag, release side)", "thesis 6.4.2", params,
                      BRAKE_SIGNALS),
            _absolute("ehb_pad_friction_level", "ehb.pad_mu_peak", 0.2, 0.6, t, "EHB pad friction coefficient level",
                      "thesis 6.3.1 parabolic mu(T)", params, BRAKE_SIGNALS),
            _ehb_friction_vs_temperature(params, t),
            *_friction_load(params, t, "ehb", "EHB"),
        ]
    conv_keys = [f"{ax}_disc.{f}_convection_{c}" for ax in ("front", "rear") for f in ("face", "vent")
                 for c in ("x_w_per_m2_k", "y_w_s05_per_m25_k")]
    mass_keys = [f"{ax}_disc.mass_kg" for ax in ("front", "rear")]
    out += [
        _scale("convection_scale", conv_keys, t, "disc convective cooling scaled by a factor (faces and vents)",
               "thesis Eq 3.7 h = X + Y sqrt(v) - v; the constants from Limpert are estimates",
               Param("convection_scale", 1.0, 0.3, 3.0, "factor on X and Y")),
        _scale("disc_heat_capacity", mass_keys, t, "the discs' heat capacity m c scaled by a factor (their mass)",
               "thesis 6.3.3.1: the specific heat needed tuning on the HIL rig (fig. 58); the masses are estimates",
               Param("heat_capacity_scale", 1.0, 0.5, 2.0, "factor on the disc masses")),
    ]
    if t == "disc_temperature":
        return out + [
            Effect("disc_temperature_sensor", "sensor", t,
                   "disc temperature sensor gain and offset: measured rise = gain * rise + offset",
                   "an IR pyrometer reads with the emissivity it assumes (gain) and its zero (offset), thesis 6.3.3",
                   (Param("temperature_gain", 1.0, 0.7, 1.3, "measured / true rise"),
                    Param("temperature_offset_k", 0.0, -30.0, 30.0, "K")),
                   transform=lambda th, d, pr, y: th[0] * y + th[1], signals=("disc_temperature",))]
    out += [
        Effect("torque_wheel_sensor", "sensor", t, "torque-wheel gain and offset: measured = gain * torque + offset",
               "torque wheel calibration (Kistler RoadDyn data sheet: gain and zero errors)",
               (Param("torque_gain", 1.0, 0.8, 1.2, "measured / true"),
                Param("torque_offset_nm", 0.0, -200.0, 200.0, "Nm")),
               transform=lambda th, d, pr, y: th[0] * y + th[1], signals=("torque_wheel",)),
        Effect("torque_wheel_delay", "sensor", t, "extra transmission delay of the torque-wheel signal",
               "thesis 6.2.2: wireless torque-wheel delay", (Param("torque_delay_s", 0.0, 0.0, 0.5, "s"),),
               transform=lambda th, d, pr, y: _delay(d, y, float(th[0])), signals=("torque_wheel",)),
    ]
    return out


def effects_for(params: PlantParams, target: str) -> list[Effect]:
    """The library's effects that apply to this car and target."""
    if target == "motor_power":
        return _motor_power_effects(params)
    if target == "electric_energy":
        return _electric_side_effects(params)
    if target == "disc_temperature":
        return _brake_effects(params, target)
    if target == "battery_voltage":
        return _battery_voltage_effects(params)
    return _bev_effects(params) if target == "battery_energy" else _brake_effects(params)


def library_names(params: PlantParams, target: str) -> list[str]:
    return [e.name for e in effects_for(params, target)]


def by_name(params: PlantParams, target: str, names: list[str] | str) -> list[Effect]:
    """Effects by name ("all" or a list); ValueError naming an unknown one and the known names."""
    lib = effects_for(params, target)
    if names == "all":
        return lib
    known = {e.name: e for e in lib}
    out = []
    for n in names:
        if n not in known:
            raise ValueError(f"candidate {n!r} is not in the library for target {target!r}; known: {sorted(known)}")
        out.append(known[n])
    return out


def env_values(effects: list[Effect], thetas: list[np.ndarray], drive: Drive, params: PlantParams) -> dict[str, float]:
    """Absolute values of every key the (plant and input) effects touch, for one drive."""
    delta: dict[str, float] = {}
    for e, th in zip(effects, thetas, strict=True):
        if e.deltas is None:
            continue
        for k, v in e.deltas(th, drive, params).items():
            delta[k] = delta.get(k, 0.0) + float(v)
    out = {}
    for k, v in delta.items():
        if k.startswith("input."):
            out[k] = INPUT_NOMINAL[k] + v
        else:
            out[k] = _scalar(params, k) + v
    return _clip_to_ranges(out, params)


def _clip_to_ranges(values: dict[str, float], params: PlantParams) -> dict[str, float]:
    """Keep composed values inside the preset fields' validated ranges (sums of deltas may leave them)."""
    out = {}
    for k, v in values.items():
        if not k.startswith("input."):
            sec, name = k.split(".", 1)
            meta = type(getattr(params, sec)).__dataclass_fields__[name].metadata
            lo, hi = meta["range"]
            v = min(max(v, lo), hi)
        out[k] = v
    return out


def apply_sensors(effects: list[Effect], thetas: list[np.ndarray], drive: Drive, pred: Prediction,
                  y: np.ndarray) -> np.ndarray:
    for e, th in zip(effects, thetas, strict=True):
        if e.transform is not None:
            y = e.transform(th, drive, pred, y)
    return y
