"""Replay stage: measured logs -> drives, and one batched plant run for many (drive, model variant) envs.

A `Drive` is one measured log made ready for the plant: its follow-mode scenario (measured speed, grade
from elevation, measured auxiliary load), its start state (first SOC, ambient temperature), its record
grid and, on that grid, the measured target and every other measured signal (for the diagnosis).

An `EnvSpec` is one env of a batched run: a drive plus a model variant, given as dotted preset parameters
("chassis.mass_kg": 1400.0; per-env parameter values, vehicle.params) and input transforms
(INPUT_NOMINAL: heating gain, grade offset, speed gain). `run_envs` puts every spec into a batched Plant (drives of
similar length share one Plant, so no env runs far past its drive's end) and returns the predicted signals
on each drive's grid. Measured-signal (sensor) transforms need no plant run; `vehicle.identify.library`
applies them to these predictions.

Targets (what the calibration scores):

- "battery_energy" (battery-electric cars): per record window the mean battery terminal power (W), from the
  plant's exact battery energy account and the measured integral of V * I; the per-drive error is the
  battery energy error in percent of the measured energy.
- "torque_wheel" (the thesis car's brake rig): the torque-wheel torque (sum of the corners the log has) at
  each record instant; the per-drive error is the RMS torque error in percent of the RMS measured torque
  over the samples where the car brakes.
- "motor_power" (battery-electric cars whose log has the inverter's torque, as the BMW i3 logs do): per
  record window the mean motor shaft power (W), from the plant's exact shaft energy account and, measured,
  the logged torque times the logged motor speed (or, where the log has none, the motor speed the logged
  speed gives through the preset's gear ratio and driven rolling radius); the per-drive error is the error
  of the motor's net work (driving less regenerating, phases by the measured power's sign; `drive_total`) in
  percent of its measured gross work, over the windows in motion. The shaft power sees the mechanical side
  alone (road load, mass, drivetrain, regen strategy), which battery energy mixes with the electric side (inverter,
  auxiliaries): errors of the two can cancel in a drive's energy, so a calibration can first fit the road
  load on the shaft power and then the electric side on the energy (pipeline.calibrate_stages).
- "disc_temperature" (a brake rig whose log has disc temperatures, as the thesis's HIL rig's IR sensor gave
  them, 6.3.3.1): the mean rise above ambient of the disc temperatures the log has (`disc_temperature_<c>_c`,
  against the plant's disc temperature of that corner) every 0.5 s; the per-drive error is the RMS error in
  percent of the RMS measured rise. It sees the heat model (convection, heat capacity) and, through the brake
  torque the replayed pressures give, the pad friction, which the torque wheel sees too.
- "battery_voltage" (battery-electric cars whose log has the pack voltage and current): per record window the
  mean terminal voltage (V) of the one battery model driven by the logged terminal power V * I at the logged
  pack temperature (vehicle.driveline.battery_follow, no plant run), from the logged first SOC; the per-drive
  error is the RMS voltage error in percent of the RMS measured voltage. It sees what battery energy cannot:
  the internal resistance (and its temperature dependence), the OCV curve, the capacity the SOC follows.
- "electric_energy" (the same logs): battery energy as for battery_energy, with the motor driven by the
  logged torque at the motor speed of the logged speed instead of by the plant's road load: the electric
  side alone (the motor's electrical model, the inverter, the auxiliary loads; vehicle.driveline's models
  per sample, no plant run), so a drive's error there is not the mechanical side's.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vehicle import kernels as K
from vehicle.logs import MeasuredLog
from vehicle.params import PlantParams
from vehicle.plant import Plant
from vehicle.scenario import Scenario
from vehicle.signals import LOG_INDEX

TARGETS = ("battery_energy", "torque_wheel", "motor_power", "electric_energy", "disc_temperature", "battery_voltage")
ELECTRIC_TARGETS = ("battery_energy", "motor_power", "electric_energy", "battery_voltage")  # battery-electric car
ENERGY_TARGETS = ("battery_energy", "electric_energy")  # scored by the drive's battery energy
ROAD_LOAD_TARGETS = ("battery_energy", "motor_power")  # the plant follows the measured speed on the road
BRAKE_TARGETS = ("torque_wheel", "disc_temperature")  # brake-rig logs: pedals and EHB requests replayed
# input transforms the replay applies to a drive's measured inputs, at their no-transform value
INPUT_NOMINAL = {"input.heating_gain": 1.0, "input.grade_offset": 0.0, "input.speed_gain": 1.0,
                 "input.grade_relief": 0.0}
TORQUE_WHEEL = tuple(f"torque_wheel_{c}_nm" for c in ("fl", "fr", "rl", "rr"))
DISC_TEMPERATURE = tuple(f"disc_temperature_{c}_c" for c in ("fl", "fr", "rl", "rr"))
PEDALS = ("brake_pedal_travel_m", "throttle")  # a torque_wheel log with both replays them (_pedal_replay)
SELECT_WINDOWS = 9  # torque_wheel: windows (0.45 s at 0.05 s) the braking selection averages over
BRAKING_FRACTION = 0.05  # torque_wheel error counts braking samples above this share of the peak braking torque
MOVING_SPEED_MPS = 2.0  # motor_power error counts the windows above this mean measured speed
# physics step each target replays at (run_envs): converged for what the target scores
REPLAY_STEP_S = {**dict.fromkeys(ELECTRIC_TARGETS, 0.005), "disc_temperature": 0.005, "torque_wheel": 0.002,
                 "battery_voltage": 0.1}  # the battery alone: algebraic but for SOC and temperature
# plant signals recorded per target (log columns; "meas_*" are the sensor outputs)
_RECORD = {
    "battery_energy": ("speed_mps", "meas_battery_voltage_v", "meas_battery_current_a", "soc_percent",
                       "motor_torque_nm"),
    "torque_wheel": ("speed_mps", "meas_ehb_pressure_fl_pa", "meas_ehb_pressure_rl_pa", "oem_pressure_front_pa",
                     "disc_temperature_fl_c", "disc_temperature_rl_c") + tuple(f"meas_{n}" for n in TORQUE_WHEEL),
    "disc_temperature": ("speed_mps", "meas_ehb_pressure_fl_pa", "meas_ehb_pressure_rl_pa", "oem_pressure_front_pa")
    + DISC_TEMPERATURE,
    "motor_power": ("speed_mps", "meas_motor_torque_nm", "meas_battery_voltage_v", "meas_battery_current_a",
                    "soc_percent"),
}
# measured signal -> predicted signal (for the diagnosis of every signal both sides have)
PREDICTED_AS = {"speed_mps": "speed_mps", "battery_voltage_v": "meas_battery_voltage_v",
                "battery_current_a": "meas_battery_current_a", "soc_percent": "soc_percent",
                "ehb_pressure_fl_pa": "meas_ehb_pressure_fl_pa", "ehb_pressure_rl_pa": "meas_ehb_pressure_rl_pa",
                "oem_pressure_front_pa": "oem_pressure_front_pa", "disc_temperature_fl_c": "disc_temperature_fl_c",
                "disc_temperature_rl_c": "disc_temperature_rl_c", "disc_temperature_fr_c": "disc_temperature_fr_c",
                "disc_temperature_rr_c": "disc_temperature_rr_c", "motor_torque_nm": "meas_motor_torque_nm"}


def motor_speed_per_speed(params: PlantParams) -> float:
    """Motor speed per vehicle speed (rad/s per m/s): the gear ratio over the driven axle's rolling radius."""
    axle = "rear" if params.propulsion.driven_axle == "rear" else "front"
    radius = float(np.mean(getattr(params.wheel, f"{axle}_rolling_radius_m")))
    return float(np.mean(params.propulsion.motor_gear_ratio)) / radius


def _logged_motor_speed(log: MeasuredLog, per_speed: float, speed_gain: float = 1.0) -> np.ndarray:
    """The logged motor speed (resolver) where the log has it, else the logged speed times `per_speed`
    (which misses the driven wheels' slip: about 1 % of the shaft power in town) over `speed_gain` (a speed
    signal that reads speed_gain times the true speed)."""
    if "motor_speed_rad_s" in log.names:
        return log.signal("motor_speed_rad_s")
    return log.signal("speed_mps") * (per_speed / speed_gain)


def default_target(params: PlantParams) -> str:
    """battery_energy for a battery-electric car, torque_wheel for the thesis car."""
    return "battery_energy" if params.propulsion_kind == "motor" else "torque_wheel"


def _cumulative(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


@dataclass
class Drive:
    """One measured drive prepared for replay.

    Arguments:
        name: the log's name.
        log: the measured log.
        scenario: follow-mode scenario (measured speed, grade, measured auxiliary load).
        t_s: (W + 1,) record instants from the drive's start; window w is (t_s[w], t_s[w + 1]].
        target: target name (TARGETS).
        measured: (W,) the measured target per window (W for battery_energy and motor_power, Nm for
            torque_wheel, K above ambient for disc_temperature).
        measured_energy_j: measured battery energy over the drive (battery_energy) or None.
        signals: measured signal name -> (W,) value per window (window mean for battery_energy, the
            value at the window's end for torque_wheel), plus "elapsed_time_s".
        conditions: drive-level conditions (ambient_temperature_c, battery_temperature_c) for library
            effects that depend on them.
        start: keyword arguments of Plant.reset for this drive (initial SOC, initial disc and pack temperatures).
        heating_w, other_aux_w: the scenario-grid parts of the measured auxiliary load (heating, the rest).
        preset_values: dotted preset values the drive's measured conditions fix (MeasuredLog.preset_values:
            the air density, the ambient temperature); an env's own model values take precedence.
        grade_relief: the scenario-grid road relief the log's grade misses, from its longitudinal accelerometer
            (MeasuredLog.grade_relief), for the road-load targets; None where the log has no accelerometer.
    """

    name: str
    log: MeasuredLog
    scenario: Scenario
    t_s: np.ndarray
    target: str
    measured: np.ndarray
    measured_energy_j: float | None
    signals: dict[str, np.ndarray]
    conditions: dict[str, float]
    start: dict[str, float] = field(default_factory=dict)
    heating_w: np.ndarray | None = None
    other_aux_w: np.ndarray | None = None
    preset_values: dict[str, float] = field(default_factory=dict)
    grade_relief: np.ndarray | None = None

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def counted(self) -> np.ndarray:
        """(W,) mask of the windows that count for the error: braking windows (torque_wheel), windows in
        motion (motor_power), all windows (battery_energy, disc_temperature)."""
        if self.target == "motor_power":
            return self.signals["speed_mps"] > MOVING_SPEED_MPS
        if self.target != "torque_wheel":
            return np.ones(self.measured.shape, dtype=bool)
        # the torque wheels read a braking hub torque as negative; the selection uses the measured torque averaged
        # over SELECT_WINDOWS windows, so that sensor noise does not pick the samples it pushed over the threshold
        k = min(SELECT_WINDOWS, self.measured.size)
        brake = -np.convolve(self.measured, np.ones(k) / k, mode="same")
        return brake > BRAKING_FRACTION * max(float(np.max(brake)), 1e-9)


def _window_values(log: MeasuredLog, t_rec: np.ndarray, mean: bool) -> dict[str, np.ndarray]:
    t = log.time_s - log.time_s[0]
    out = {}
    for k, v in log.signals.items():
        if mean:
            c = np.interp(t_rec, t, _cumulative(t, v))
            out[k] = np.diff(c) / np.diff(t_rec)
        else:
            out[k] = np.interp(t_rec[1:], t, v)
    out["elapsed_time_s"] = 0.5 * (t_rec[1:] + t_rec[:-1]) if mean else t_rec[1:].copy()
    return out


def prepare_drives(params: PlantParams, logs: Sequence[MeasuredLog], target: str | None = None,
                   record_period_s: float | None = None, heating: str = "can",
                   dt_s: float | None = None, air_from_log: bool = True,
                   ambient_from_log: bool = True) -> list[Drive]:
    """Drives of the logs for `target` (default: default_target(params)); record_period_s defaults to 2 s
    (battery_energy, motor_power), 0.05 s (torque_wheel) or 0.5 s (disc_temperature), dt_s (the scenario grid)
    0.1 s or, for a brake rig's log, 0.01 s. A log without the target's signals raises ValueError."""
    target = target or default_target(params)
    if target not in TARGETS:
        raise ValueError(f"target = {target!r}: expected one of {list(TARGETS)}")
    if target in ELECTRIC_TARGETS and params.propulsion_kind != "motor":
        raise ValueError(f"target {target!r} needs a battery-electric preset; {params.name!r} has "
                         f"propulsion.kind {params.propulsion_kind!r}")
    period = record_period_s or {"torque_wheel": 0.05, "disc_temperature": 0.5}.get(target, 2.0)
    # scenario grid: 0.1 s for a car's drive; a brake rig's EHB requests and pedals change within the actuator's 20 ms
    dt_s = dt_s or (0.01 if target in BRAKE_TARGETS else 0.1)
    drives = []
    for lg in logs:
        need = {"battery_energy": ("battery_voltage_v", "battery_current_a"),
                "motor_power": ("motor_torque_nm", "speed_mps"),
                "electric_energy": ("battery_voltage_v", "battery_current_a", "motor_torque_nm", "speed_mps"),
                "battery_voltage": ("battery_voltage_v", "battery_current_a")}.get(target, ())
        miss = [n for n in need if n not in lg.names]
        if target == "torque_wheel" and not any(n in lg.names for n in TORQUE_WHEEL):
            miss = [f"one of {list(TORQUE_WHEEL)}"]
        if target == "disc_temperature" and not any(n in lg.names for n in DISC_TEMPERATURE):
            miss = [f"one of {list(DISC_TEMPERATURE)}"]
        if miss:
            raise ValueError(f"log {lg.name!r}: target {target!r} needs signal(s) {miss}; it has {sorted(lg.names)}")
        sc = lg.to_scenario(dt_s, heating=heating)
        if target in BRAKE_TARGETS and all(n in lg.names for n in PEDALS):
            sc = _pedal_replay(lg, sc)
        if target in BRAKE_TARGETS and any(f"ehb_request_{c}_pa" in lg.names for c in ("fl", "fr", "rl", "rr")):
            t = lg.time_s - lg.time_s[0]
            req = np.stack([np.interp(sc.time_s, t, lg.signals.get(f"ehb_request_{c}_pa", np.zeros_like(t)))
                            for c in ("fl", "fr", "rl", "rr")], axis=1)
            sc = dataclasses.replace(sc, ehb_pressure_pa=np.maximum(req, 0.0))
        n_w = int(math.floor(sc.duration_s / period + 1e-9))
        if n_w < 2:
            raise ValueError(f"log {lg.name!r}: {sc.duration_s:.1f} s is shorter than two record periods ({period} s)")
        t_rec = np.arange(n_w + 1) * period
        t_log = lg.time_s - lg.time_s[0]
        signals = _window_values(lg, t_rec, mean=target in ELECTRIC_TARGETS)
        amb = float(np.mean(lg.signal("ambient_temperature_c"))) if "ambient_temperature_c" in lg.names else \
            float(np.mean(params.sim.ambient_temperature_c))
        e_meas = None
        if target in ENERGY_TARGETS:
            e_cum = np.interp(t_rec, t_log, _cumulative(t_log, lg.battery_power_w()))
            measured = np.diff(e_cum) / period
            e_meas = float(e_cum[-1])
        elif target == "battery_voltage":
            measured = signals["battery_voltage_v"]
        elif target == "motor_power":
            p_cum = np.interp(t_rec, t_log, _cumulative(t_log, lg.signal("motor_torque_nm") * _logged_motor_speed(
                lg, motor_speed_per_speed(params))))
            measured = np.diff(p_cum) / period
        elif target == "torque_wheel":
            measured = sum(signals[n] for n in TORQUE_WHEEL if n in signals)
        else:  # disc_temperature: the mean rise above ambient of the corners the log has
            measured = np.mean([signals[n] for n in DISC_TEMPERATURE if n in signals], axis=0) - amb
        start = lg.start_state(electric=params.propulsion_kind == "motor")
        cond = {"ambient_temperature_c": amb,
                "battery_temperature_c": float(np.mean(lg.signal("battery_temperature_c")))
                if "battery_temperature_c" in lg.names else amb}
        if target in ("motor_power", "electric_energy"):
            cond["motor_speed_per_speed"] = motor_speed_per_speed(params)
        heat = other = None
        if sc.meta.get("aux_power_w") is not None:
            h_name = {"can": "heating_power_w", "lin": "heating_power_lin_w"}.get(heating)
            if h_name and h_name in lg.names:
                heat = np.interp(sc.time_s, t_log, lg.signal(h_name))
                other = np.maximum(sc.meta["aux_power_w"] - heat, 0.0)
        relief = None
        if target in ROAD_LOAD_TARGETS and "longitudinal_accel_mps2" in lg.names:
            relief = np.interp(sc.time_s, t_log, lg.grade_relief())
        drives.append(Drive(name=lg.name, log=lg, scenario=sc, t_s=t_rec, target=target, measured=measured,
                            measured_energy_j=e_meas, signals=signals, conditions=cond, start=start,
                            heating_w=heat, other_aux_w=other,
                            preset_values=lg.preset_values(air=air_from_log, ambient=ambient_from_log),
                            grade_relief=relief))
    return drives


def _pedal_replay(lg: MeasuredLog, sc: Scenario) -> Scenario:
    """A brake-rig log with the measured pedals replays them (thesis car sensors: brake pedal travel and
    accelerator, vehicle.signals): the OEM pressures then come from the pedal as in the car, and no driver
    model's speed feedback answers a friction error with its own braking."""
    t = lg.time_s - lg.time_s[0]
    pedal = np.clip(np.interp(sc.time_s, t, lg.signal("brake_pedal_travel_m")), 0.0, 0.2)
    throttle = np.clip(np.interp(sc.time_s, t, lg.signal("throttle")), 0.0, 1.0)
    return dataclasses.replace(sc, mode="replay", pedal_travel_m=pedal, throttle=throttle)


@dataclass(frozen=True)
class EnvSpec:
    """One env of a batched run: drive index and model variant (dotted preset keys and input.* keys)."""

    drive: int
    values: tuple[tuple[str, float], ...] = ()

    @staticmethod
    def of(drive: int, values: dict[str, float] | None = None) -> EnvSpec:
        return EnvSpec(drive, tuple(sorted((values or {}).items())))


def _scenario_for(d: Drive, inputs: dict[str, float]) -> Scenario:
    """The drive's scenario with the input transforms: grade offset, heating gain, a logged speed that reads
    speed_gain times the true one (the plant follows logged / gain; a grade from elevation over the logged
    distance is gain times steeper) and grade_relief times the accelerometer's relief added to the grade."""
    g = inputs.get("input.grade_offset", 0.0)
    h = inputs.get("input.heating_gain", 1.0)
    s = inputs.get("input.speed_gain", 1.0)
    w = inputs.get("input.grade_relief", 0.0) if d.grade_relief is not None else 0.0
    sc = d.scenario
    if g == 0.0 and h == 1.0 and s == 1.0 and w == 0.0:
        return sc
    meta = dict(sc.meta)
    if h != 1.0 and d.heating_w is not None:
        meta["aux_power_w"] = np.maximum(d.other_aux_w + h * d.heating_w, 0.0)
    grade = sc.grade if s == 1.0 or "grade" in d.log.names else sc.grade * s
    if w != 0.0:
        grade = grade + w * d.grade_relief
    return dataclasses.replace(sc, grade=np.clip(grade + g, -0.5, 0.5), meta=meta,
                               target_speed_mps=sc.target_speed_mps / s, initial_speed_mps=sc.initial_speed_mps / s)


def _buckets(durations: np.ndarray, waste: float = 0.15) -> list[np.ndarray]:
    """Env indices grouped so that no env in a group is shorter than (1 - waste) of the group's longest."""
    order = np.argsort(-durations, kind="stable")
    groups, cur, top = [], [], None
    for i in order:
        if top is None or durations[i] >= (1.0 - waste) * top:
            cur.append(i)
            top = durations[i] if top is None else top
        else:
            groups.append(np.array(cur))
            cur, top = [i], durations[i]
    if cur:
        groups.append(np.array(cur))
    return groups


@dataclass
class Prediction:
    """Predicted signals of one env on its drive's record grid.

    target: (W,) the predicted target per window; signals: recorded plant signals (W + 1,) at t_s;
    energy_j: battery energy over the drive (battery_energy) or None.
    """

    target: np.ndarray
    signals: dict[str, np.ndarray]
    energy_j: float | None


def run_envs(params: PlantParams, drives: Sequence[Drive], specs: Sequence[EnvSpec], physics_dt_s: float | None = None,
             progress: bool = False, max_envs: int = 4096) -> list[Prediction]:
    """Run every spec as an env of batched plant runs (drives of similar length share a Plant) and return the
    predictions in spec order. physics_dt_s overrides sim.physics_dt_s (default REPLAY_STEP_S: 5 ms for battery_energy,
    converged for the energy within 0.01 % of 1 ms, also for motor_power; 5 ms for disc_temperature, whose
    calibrations of the hidden-effect sets give the same findings and errors within 0.01 points as at 1 ms, in
    half the time; 2 ms for torque_wheel, five steps of the EHB's fastest time constant (10 ms): the brake
    rig's hidden effects are found with every estimate within its test's tolerance, in half the time of 1 ms)."""
    from tqdm import tqdm

    if not specs:
        return []
    target = drives[specs[0].drive].target
    if target == "electric_energy":
        return [_electric_side(params, drives[s.drive], s) for s in specs]
    if target == "battery_voltage":
        return _battery_side(params, drives, specs, physics_dt_s or REPLAY_STEP_S[target])
    dt = physics_dt_s or REPLAY_STEP_S[target]
    base = params.replace(**{"sim.physics_dt_s": dt}) if dt != params.sim.physics_dt_s else params
    dur = np.array([drives[s.drive].duration_s for s in specs])
    out: list[Prediction | None] = [None] * len(specs)
    groups = [g[i:i + max_envs] for g in _buckets(dur) for i in range(0, len(g), max_envs)]
    total = int(sum(dur[g].max() / dt * len(g) for g in groups))
    with tqdm(total=total, unit="env-step", unit_scale=True, disable=not progress, desc="replay") as bar:
        for g in groups:
            for j, pred in zip(g, _run_group(base, drives, [specs[j] for j in g], dt, bar), strict=True):
                out[j] = pred
    return out  # type: ignore[return-value]


def _env_params(params: PlantParams, drives: Sequence[Drive], specs: Sequence[EnvSpec]) -> PlantParams:
    """The preset with per-env values: each spec's model values over its drive's measured conditions."""
    keys = sorted({k for s in specs for k, _ in s.values if not k.startswith("input.")}
                  | {k for s in specs for k in drives[s.drive].preset_values})
    over = {}
    for k in keys:
        sec, name = k.split(".", 1)
        nominal = float(np.mean(getattr(getattr(params, sec), name)))
        over[k] = tuple(dict(s.values).get(k, drives[s.drive].preset_values.get(k, nominal)) for s in specs)
    return params.replace(**over) if over else params


def _run_group(params: PlantParams, drives: Sequence[Drive], specs: Sequence[EnvSpec], dt: float,
               bar) -> list[Prediction]:
    n = len(specs)
    p = _env_params(params, drives, specs)
    cache: dict = {}
    scen = []
    for s in specs:
        inputs = {k: v for k, v in s.values if k.startswith("input.")}
        key = (s.drive, tuple(sorted(inputs.items())))
        if key not in cache:
            cache[key] = _scenario_for(drives[s.drive], inputs)
        scen.append(cache[key])
    plant = Plant(p, n_envs=n)
    starts = [drives[s.drive].start for s in specs]
    kw = {}
    ambient = float(np.mean(p.sim.ambient_temperature_c))
    for name in ("initial_soc_percent", "initial_temperature_c", "initial_battery_temperature_c"):
        if any(name in st for st in starts):
            kw[name] = [st.get(name, float(np.mean(p.battery.initial_soc_percent)) if name == "initial_soc_percent"
                               else st.get("initial_temperature_c", ambient)) for st in starts]
    plant.reset(scen, **kw)
    period = float(drives[specs[0].drive].t_s[1] - drives[specs[0].drive].t_s[0])
    stride = int(round(period / dt))
    if abs(stride * dt - period) > 1e-9 * period:
        raise ValueError(f"record period {period} s is not a multiple of the physics step {dt} s")
    target = drives[specs[0].drive].target
    cols = [LOG_INDEX[c] for c in _RECORD[target]]
    account = K.E_SHAFT if target == "motor_power" else K.E_BATT_TERMINAL
    n_rec = np.array([len(drives[s.drive].t_s) for s in specs])
    rows = int(n_rec.max())
    rec = np.zeros((n, rows, len(cols)))
    energy = np.zeros((n, rows))
    rec[:, 0] = _initial(plant, cols, kw.get("initial_temperature_c"))
    for r in range(1, rows):
        lg = plant.new_log(1)
        plant.advance(stride, log=lg, log_stride=stride)
        rec[:, r] = lg[:, 0, cols]
        energy[:, r] = plant.state["energy_j"][:, account]
        bar.update(stride * n)
    out = []
    names = _RECORD[target]
    for j, s in enumerate(specs):
        d = drives[s.drive]
        m = n_rec[j]
        sig = {nm: rec[j, :m, c].copy() for c, nm in enumerate(names)}
        if target == "battery_energy":
            e = energy[j, :m]
            out.append(Prediction(target=np.diff(e) / np.diff(d.t_s), signals=sig, energy_j=float(e[-1])))
        elif target == "motor_power":
            e = energy[j, :m]
            out.append(Prediction(target=np.diff(e) / np.diff(d.t_s), signals=sig, energy_j=None))
        elif target == "disc_temperature":
            temp = np.mean([sig[nm] for nm in DISC_TEMPERATURE if nm in d.log.names], axis=0)
            out.append(Prediction(target=temp[1:] - d.conditions["ambient_temperature_c"], signals=sig,
                                  energy_j=None))
        else:
            tw = sum(sig[f"meas_{nm}"] for nm in TORQUE_WHEEL if nm in d.log.names)
            out.append(Prediction(target=np.asarray(tw)[1:], signals=sig, energy_j=None))
    return out


def _electric_side(params: PlantParams, d: Drive, spec: EnvSpec) -> Prediction:
    """electric_energy: the battery power of the logged motor torque and speed through the one motor
    electrical model (Eq 4.1, 3.16), inverter (4.6.3) and the auxiliary load the plant adds (its preset base
    load plus the scenario's measured load), per scenario sample; window means of it, as the battery account
    would book them at the logged voltage."""
    from vehicle import driveline as D

    vals = dict(spec.values)
    plant_keys = {k: v for k, v in vals.items() if not k.startswith("input.")}
    p = params.replace(**plant_keys) if plant_keys else params
    sc = _scenario_for(d, {k: v for k, v in vals.items() if k.startswith("input.")})
    t_log = d.log.time_s - d.log.time_s[0]
    t = sc.time_s
    n = t.size
    torque = np.interp(t, t_log, d.log.signal("motor_torque_nm"))
    speed = np.interp(t, t_log, _logged_motor_speed(d.log, d.conditions["motor_speed_per_speed"],
                                                    vals.get("input.speed_gain", 1.0)))
    volt = np.interp(t, t_log, d.log.signal("battery_voltage_v"))
    el = np.zeros(n, dtype=D.MOTOR_ELECTRICAL_DTYPE)
    D.motor_electrical(D.motor_records(p.motor, n), torque, speed, volt, el)
    batt = np.zeros(n)
    pe = p.power_electronics
    D.inverter_battery_power(np.full(n, float(np.mean(pe.efficiency))),
                             np.full(n, float(np.mean(D.regen_efficiencies(pe.efficiency, pe.regen_efficiency, 1)))),
                             np.full(n, float(np.mean(pe.conduction_drop_v))),
                             el["electrical_power_w"], el["current_a"], batt)
    aux = sc.meta.get("aux_power_w")
    batt += float(np.mean(p.propulsion.auxiliary_power_w)) + (np.asarray(aux, dtype=float) if aux is not None else 0.0)
    e = np.interp(d.t_s, t, _cumulative(t, batt))
    sig = {"speed_mps": np.interp(d.t_s, t_log, d.log.signal("speed_mps")),
           "meas_battery_voltage_v": np.interp(d.t_s, t_log, d.log.signal("battery_voltage_v")),
           "motor_torque_nm": np.interp(d.t_s, t_log, d.log.signal("motor_torque_nm"))}
    return Prediction(target=np.diff(e) / np.diff(d.t_s), signals=sig, energy_j=float(e[-1]))


def _battery_side(params: PlantParams, drives: Sequence[Drive], specs: Sequence[EnvSpec],
                  dt: float) -> list[Prediction]:
    """battery_voltage: every spec an env of one batched battery (vehicle.driveline.Battery records with the
    spec's values), driven by its drive's logged terminal power (step means of the logged V * I) at the logged
    pack temperature (the drive's ambient where the log has none), from the logged first SOC."""
    from vehicle import driveline as D

    n = len(specs)
    period = float(drives[specs[0].drive].t_s[1] - drives[specs[0].drive].t_s[0])
    stride = int(round(period / dt))
    if abs(stride * dt - period) > 1e-9 * period:
        raise ValueError(f"record period {period} s is not a multiple of the battery step {dt} s")
    p = _env_params(params, drives, specs).battery
    n_w = np.array([len(drives[s.drive].t_s) - 1 for s in specs])
    steps = n_w * stride
    k_max = int(steps.max())
    power = np.zeros((n, k_max))
    temp = np.zeros((n, k_max))
    amb = np.array([drives[s.drive].conditions["ambient_temperature_c"] for s in specs])
    soc0 = np.zeros(n)
    traces: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
    for j, s in enumerate(specs):
        if s.drive not in traces:
            d = drives[s.drive]
            lg = d.log
            t_log = lg.time_s - lg.time_s[0]
            t_k = np.arange(steps[j] + 1) * dt
            e = np.interp(t_k, t_log, _cumulative(t_log, lg.battery_power_w()))
            tb = lg.signal("battery_temperature_c") if "battery_temperature_c" in lg.names else \
                np.full(t_log.shape, d.conditions["ambient_temperature_c"])
            soc = float(lg.signal("soc_percent")[0]) if "soc_percent" in lg.names else \
                float(np.mean(p.initial_soc_percent))
            traces[s.drive] = (np.diff(e) / dt, np.interp(0.5 * (t_k[1:] + t_k[:-1]), t_log, tb), soc)
        pw, tk, soc0[j] = traces[s.drive]
        power[j, :steps[j]] = pw
        temp[j, :steps[j]] = tk
    bat = D.Battery(p, n_envs=n, initial_soc_percent=soc0, dt_s=dt, initial_temperature_c=temp[:, 0])
    volt, cur, soc = np.zeros((n, k_max)), np.zeros((n, k_max)), np.zeros((n, k_max))
    D.battery_follow(bat.records, bat.state, bat.soc_table_percent, bat.cell_ocv_table_v, power, temp,
                     steps.astype(np.int64), dt, amb, volt, cur, soc)
    out = []
    for j in range(n):
        m = int(n_w[j])
        v = volt[j, :steps[j]].reshape(m, stride)
        i_a = cur[j, :steps[j]].reshape(m, stride)
        sig = {"meas_battery_voltage_v": np.concatenate([[v[0, 0]], v[:, -1]]),
               "meas_battery_current_a": np.concatenate([[i_a[0, 0]], i_a[:, -1]]),
               "soc_percent": np.concatenate([[soc0[j]], soc[j, stride - 1:steps[j]:stride]])}
        out.append(Prediction(target=v.mean(axis=1), signals=sig, energy_j=None))
    return out


def _initial(plant: Plant, cols: list[int], temp0_c: list[float] | None = None) -> np.ndarray:
    """Record row 0: the initial state (speed, sensors at their reset values, disc temperatures: temp0_c, the
    reset's initial temperatures, or, as the plant starts them without, each env's ambient); NaN-free."""
    row = np.zeros((plant.n, len(cols)))
    disc = {LOG_INDEX[n] for n in DISC_TEMPERATURE}
    for j, c in enumerate(cols):
        if c in disc:
            row[:, j] = temp0_c if temp0_c is not None else plant.kp["ambient"]
        elif c == LOG_INDEX["speed_mps"]:
            row[:, j] = plant.state["v"]
        elif c == LOG_INDEX.get("soc_percent"):
            row[:, j] = plant.battery["soc_percent"] if plant.is_bev else 0.0
    return row


def drive_total(d: Drive) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The drive's totals the per-drive error scores: weight rows W (k, windows) on the windows' target, their
    measured values ref = W @ measured (the totals of a prediction y are W @ y) and the norm the error is a
    percentage of. battery_energy: one row, the energy (window durations), in percent of itself. motor_power:
    two rows, the motor's signed work while driving and while regenerating (the windows of each from the
    measured power's sign, so noise on a small power does not add up as work; a regenerating window the plant
    drives through counts against the regenerated work), in percent of the measured gross work; the per-drive
    error is their sum, the error of the net shaft work, which is what the battery's energy takes (driving
    work less regenerated work, each through its efficiency): a car too heavy and too free-rolling
    over-regenerates and under-drives, errors that cancel in the gross work but add in the net. The fit has
    one row per direction (fit.Linear.rows), so it cannot trade one direction against the other either. The
    net is blind to the same work added in both directions (a plant that cycles more energy than the car): the
    fit's rows see it, the per-drive score does not, and the battery energy then loses only the losses of it.
    None for torque_wheel (scored by its RMS)."""
    if d.target in ENERGY_TARGETS:
        e = float(d.measured_energy_j)
        return np.diff(d.t_s)[None, :], np.array([e]), max(abs(e), 1e-9)
    if d.target == "motor_power":
        dt = np.where(d.counted, np.diff(d.t_s), 0.0)
        w = np.vstack([np.where(d.measured > 0, dt, 0.0), np.where(d.measured < 0, dt, 0.0)])
        ref = w @ d.measured
        return w, ref, max(float(np.abs(ref).sum()), 1e-9)
    return None


def drive_error_percent(d: Drive, pred_target: np.ndarray, pred_energy_j: float | None = None) -> float:
    """Per-drive error in percent: the battery energy error, or the motor's net work error in percent of its
    gross work (signed; drive_total), or the RMS error over the counted windows (torque_wheel: torque while
    braking, Drive.counted; disc_temperature: the rise above ambient, every window)."""
    if d.target in ENERGY_TARGETS and pred_energy_j is not None:
        return 100.0 * (pred_energy_j - d.measured_energy_j) / max(abs(d.measured_energy_j), 1e-9)
    tot = drive_total(d)
    if tot is not None:
        w, ref, norm = tot
        return 100.0 * float(np.sum(w @ pred_target - ref)) / norm
    m = d.counted
    return 100.0 * float(np.sqrt(np.mean((pred_target[m] - d.measured[m]) ** 2))
                         / max(np.sqrt(np.mean(d.measured[m] ** 2)), 1e-9))
