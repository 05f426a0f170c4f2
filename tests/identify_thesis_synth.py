""""Measured" brake-rig drives of the thesis car for the friction-temperature case (thesis 6.3-6.4): the
plant with the thesis's pad friction curves (OEM falling with temperature, 6.3.2; EHB parabolic, 6.3.1) runs
the 6.3.3.3 test-track lap (fig. 59) from cold while the thesis software (the emulation chain, with constant
friction) asks the EHB for the lap's braking, or (the OEM case) the driver brakes with the OEM brakes alone;
the logs carry what the car's sensors gave: torque wheels, EHB
requests and pressures, OEM pressures, wheel-speed-derived vehicle speed, with sensor noise and quantisation.

Decelerations, lap counts, ambient temperatures and the noise come from a seed the code under test
(vehicle.identify) never sees.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vehicle.logs import MeasuredLog
from vehicle.params import PlantParams, load_preset
from vehicle.plant import Plant
from vehicle.signals import CORNERS, LOG_INDEX
from vehicle.validation import lap_cycle

TORQUE_NOISE_NM = 8.0  # torque-wheel noise (1 sigma) and 1 Nm quantisation
PRESSURE_NOISE_PA = 0.2e5
DISC_NOISE_K = 1.0  # IR pyrometer (thesis 6.3.3.1) noise, 1 sigma, and the DBC's 0.5 K steps
DISC_SENSORS = ("fl", "rl")  # one disc per axle
TORQUE_WHEELS = ("rl", "rr")  # undriven corners: no engine torque at the hub (see docs/calibration.md)
BRAKE_SHARE = np.array([0.3, 0.3, 0.15, 0.15])  # of the lap's braking torque per corner; the driver adds the rest


def constant_friction(p: PlantParams) -> PlantParams:
    """The nominal preset with constant EHB pad friction (the EHB case): the parabola replaced by its mean over
    20-500 degC; the OEM table stays as it is."""
    temps = np.linspace(20.0, 500.0, 97)
    d = temps - float(np.mean(p.ehb.pad_mu_peak_temperature_c))
    mu_ehb = float(np.mean(np.maximum(float(np.mean(p.ehb.pad_mu_peak))
                                      - float(np.mean(p.ehb.pad_mu_curvature_per_k2)) * d * d,
                                      float(np.mean(p.ehb.pad_mu_floor)))))
    return p.replace(**{"ehb.pad_mu_peak": mu_ehb, "ehb.pad_mu_curvature_per_k2": 0.0})


OEM_WHEELS = ("fl", "fr")  # the OEM case: the front corners, where the OEM brakes do most of the work
OEM_FIT_RANGE_C = (20.0, 300.0)  # the pad-disc temperatures the OEM laps reach


def constant_oem_friction(p: PlantParams) -> PlantParams:
    """The preset with the front OEM pads' mu(T) table (thesis 6.3.2, falling with temperature) flat at its mean
    over OEM_FIT_RANGE_C: the constant friction of the thesis's software (6.4.3, 'the average of friction
    curves'). The rear OEM pads are constant in the preset already."""
    t, mu = np.asarray(p.oem_brake.front_pad_mu_vs_temperature, dtype=float).T
    mean = float(np.mean(np.interp(np.linspace(*OEM_FIT_RANGE_C, 57), t, mu)))
    return p.replace(**{"oem_brake.front_pad_mu_vs_temperature": [[-40.0, mean], [1000.0, mean]]})


def oem_fade(p: PlantParams) -> float:
    """The front OEM curve's least-squares fade q of mu ~ a (1 - q (T - 20)^2) over OEM_FIT_RANGE_C."""
    t, mu = np.asarray(p.oem_brake.front_pad_mu_vs_temperature, dtype=float).T
    temps = np.linspace(*OEM_FIT_RANGE_C, 57)
    x = (temps - 20.0) ** 2
    (b, a), *_ = np.linalg.lstsq(np.stack([x, np.ones_like(x)], 1), np.interp(temps, t, mu), rcond=None)
    return float(-b / a)


def make_lap_drives(seed: int, n_drives: int = 6, laps: tuple[int, int] = (2, 3), system: str = "ehb",
                    truth: PlantParams | None = None, torque_sensor: Callable | None = None,
                    disc_sensor: Callable | None = None, disc_temperatures: bool = False
                    ) -> tuple[list[MeasuredLog], dict]:
    """n_drives logs of the thesis lap on the plant with the thesis friction; the truth {"effect", "value"}.

    system "ehb": the thesis software asks the EHB for 90 % of the braking (the EHB case of 6.4.3), rear torque
    wheels; "oem": the driver's OEM brakes alone (the OEM case), front torque wheels. truth: the plant's preset
    (default saab-93-ehb); torque_sensor: (t_s, true torque) -> what the torque wheel reads, before its noise;
    disc_temperatures: also log the DISC_SENSORS' disc temperatures (disc_sensor: (true degC, ambient degC) ->
    what the sensor reads, before its noise)."""
    if system not in ("ehb", "oem"):
        raise ValueError(f"system = {system!r}: expected 'ehb' or 'oem'")
    rng = np.random.default_rng([seed, 6433])
    truth_p = truth if truth is not None else load_preset("saab-93-ehb")
    wheels = OEM_WHEELS if system == "oem" else TORQUE_WHEELS
    decel = rng.uniform(2.5, 3.5, n_drives)
    n_laps = rng.integers(laps[0], laps[1] + 1, n_drives)
    amb = rng.uniform(5.0, 30.0, n_drives)
    scen = [lap_cycle(int(k), decel_mps2=float(a)) for k, a in zip(n_laps, decel, strict=True)]
    dur = max(s.duration_s for s in scen)
    n = n_drives
    plant = Plant(truth_p.replace(**{"sim.ambient_temperature_c": tuple(float(a) for a in amb)}), n_envs=n,
                  seeds=[seed * 100 + k for k in range(n)])
    plant.reset(scen, initial_temperature_c=list(amb))
    nominal = constant_friction(truth_p)
    mu_belief = float(np.mean(nominal.ehb.pad_mu_peak))
    gain = plant.kp["ehb_gain"]  # Eq 3.1 without mu, per env and corner
    m_r = float(np.mean(truth_p.chassis.mass_kg)) * float(np.mean(truth_p.wheel.front_rolling_radius_m))
    accs = [np.gradient(s.target_speed_mps, s.dt_s) for s in scen]
    cols = {"speed_mps": LOG_INDEX["meas_vehicle_speed_mps"],
            "oem_pressure_front_pa": LOG_INDEX["meas_oem_pressure_front_pa"],
            "brake_pedal_travel_m": LOG_INDEX["meas_brake_pedal_travel_m"], "throttle": LOG_INDEX["meas_throttle"],
            **{f"torque_wheel_{c}_nm": LOG_INDEX[f"meas_torque_wheel_{c}_nm"] for c in wheels},
            **{f"ehb_pressure_{c}_pa": LOG_INDEX[f"meas_ehb_pressure_{c}_pa"] for c in ("fl", "rl")},
            **({f"disc_temperature_{c}_c": LOG_INDEX[f"disc_temperature_{c}_c"] for c in DISC_SENSORS}
               if disc_temperatures else {})}
    period_s, steps = 0.01, int(round(0.01 / plant.dt_s))
    n_per = int(round(dur / period_s))
    rec = np.zeros((n, n_per, len(cols) + 4))
    preq = np.zeros((n, 4))
    for k in range(n_per):
        t = plant.state["t"]
        for i in range(n):
            # the thesis software with constant friction: the lap's braking torque through the EHB by Eq 3.1
            a = -float(np.interp(t[i] + 0.15, scen[i].time_s, accs[i]))
            preq[i] = a * m_r * BRAKE_SHARE / (gain[i] * mu_belief) if a > 0.3 and system == "ehb" else 0.0
        lg = plant.new_log(1)
        plant.advance(steps, ehb_request_pa=preq, log=lg, log_stride=steps)
        rec[:, k, : len(cols)] = lg[:, 0, list(cols.values())]
        rec[:, k, len(cols):] = preq
    # a request is logged when it is sent, at the start of the period it holds for (the other signals at its end)
    rec[:, :-1, len(cols):] = rec[:, 1:, len(cols):].copy()
    logs = []
    t_all = (np.arange(n_per) + 1) * period_s
    for i in range(n):
        keep = t_all <= scen[i].duration_s + 1e-9
        t = t_all[keep]
        sig = {}
        for j, name in enumerate(cols):
            y = rec[i, keep, j]
            if name.startswith("torque_wheel"):
                y = y if torque_sensor is None else torque_sensor(t, y)
                y = np.round(y + rng.normal(0.0, TORQUE_NOISE_NM, y.shape))
            elif name.endswith("_pa"):
                y = np.maximum(y + rng.normal(0.0, PRESSURE_NOISE_PA, y.shape), 0.0)
            elif name.startswith("disc_temperature"):
                y = y if disc_sensor is None else disc_sensor(y, amb[i])
                y = np.round(2.0 * (y + rng.normal(0.0, DISC_NOISE_K, y.shape))) / 2.0
            sig[name] = y
        for c, name in enumerate(CORNERS):
            sig[f"ehb_request_{name}_pa"] = rec[i, keep, len(cols) + c]
        sig["ambient_temperature_c"] = np.full(t.size, amb[i])
        logs.append(MeasuredLog(name=f"lap{i}", time_s=t, signals=sig, meta={"format": "table"}))
    if system == "oem":
        return logs, {"effect": "oem_pad_friction_vs_temperature", "value": oem_fade(truth_p)}
    return logs, {"effect": "ehb_pad_friction_vs_temperature",
                  "value": float(np.mean(truth_p.ehb.pad_mu_curvature_per_k2))}


# ------------------------------------------------------------------------------------------ hidden rig effects
# The brake library's effects hidden in the EHB campaign (make_lap_drives system "ehb": the thesis software asks
# the EHB for 90 % of the lap's braking, rear torque wheels): what each injects and its range. The sizes are
# ones a rig would see and large enough to stand above the torque wheels' noise (the floor, ~2.3 %). Not here:
# the OEM pads' fade (the OEM campaign's own test: with 10 % OEM braking it cannot show) and the convection scale
# (x2.5 moves the torque error by 0.3 points: it shows in disc temperatures, which this target does not score).
RIG_DRIVES, RIG_LAPS = 4, (2, 2)  # four 2-lap drives: the seven hidden effects and a control in ~1.5 min
RIG_EFFECTS = ("ehb_dead_time", "ehb_apply_lag", "ehb_release_lag", "ehb_pad_friction_level",
               "ehb_pad_friction_vs_temperature", "ehb_pad_friction_vs_pressure", "ehb_pad_friction_vs_sliding_speed",
               "pad_friction_contact_temperature", "torque_wheel_sensor", "torque_wheel_delay")


def rig_effect_of_seed(seed: int) -> str:
    """Seeds 0..len(RIG_EFFECTS)-1 draw every RIG_EFFECTS entry once, in an order from the generator's own master
    seed."""
    order = np.random.default_rng(20261216).permutation(len(RIG_EFFECTS))
    return RIG_EFFECTS[int(order[seed % len(RIG_EFFECTS)])]


def make_rig_drives(seed: int, effect: str | None) -> tuple[list[MeasuredLog], dict]:
    """RIG_DRIVES EHB-campaign drives of RIG_LAPS laps with `effect` hidden (None: none); the truth {"effect",
    "values"}: the injected value of each of the effect's parameters, by parameter name."""
    rng = np.random.default_rng([seed, 9031])
    p = load_preset("saab-93-ehb")
    sign = 1.0 if rng.random() < 0.5 else -1.0
    values: dict[str, float] = {}
    truth, sensor = p, None
    if effect == "ehb_dead_time":
        values["ehb.dead_time_s"] = float(rng.uniform(0.10, 0.20))
    elif effect == "ehb_apply_lag":
        values["ehb.apply_time_constant_s"] = float(rng.uniform(0.13, 0.18))
    elif effect == "ehb_release_lag":
        values["ehb.release_time_constant_s"] = float(rng.uniform(0.08, 0.15))
    elif effect == "ehb_pad_friction_level":
        values["ehb.pad_mu_peak"] = float(np.mean(p.ehb.pad_mu_peak)) * (1.0 + sign * rng.uniform(0.10, 0.15))
    elif effect == "ehb_pad_friction_vs_temperature":
        values["ehb.pad_mu_curvature_per_k2"] = float(rng.uniform(2.0e-6, 2.6e-6))
        values["ehb.pad_mu_peak"] = float(np.mean(p.ehb.pad_mu_peak))
    elif effect == "ehb_pad_friction_vs_pressure":  # per MPa, over the campaign's 1.5-4.4 MPa
        values["ehb.pad_mu_per_pa"] = sign * float(rng.uniform(0.10, 0.13)) * 1e-6
    elif effect == "ehb_pad_friction_vs_sliding_speed":  # per m/s of sliding speed
        values["ehb.pad_mu_per_sliding_mps"] = sign * float(rng.uniform(0.018, 0.028))
    elif effect == "pad_friction_contact_temperature":  # preset 0.5; towards the disc (w < 0.5) the campaign's
        # torque moves too little (4.5-5 % at w = 0, against a 2.3 % floor) for a 60 % cut: the pad side only
        values["oem_brake.friction_pad_temperature_weight"] = float(rng.uniform(0.85, 1.0))
    elif effect == "torque_wheel_sensor":  # each wheel's offset: the target, their sum, sees it twice
        gain, offset = 1.0 + sign * rng.uniform(0.06, 0.10), float(rng.uniform(15.0, 30.0)) * -sign
        values = {"torque_gain": gain, "torque_offset_nm": len(TORQUE_WHEELS) * offset}
        sensor = lambda t, y: gain * y + offset  # noqa: E731
    elif effect == "torque_wheel_delay":
        delay = float(rng.uniform(0.10, 0.30))
        values = {"torque_delay_s": delay}
        sensor = lambda t, y: np.interp(t - delay, t, y)  # noqa: E731
    elif effect is not None:
        raise ValueError(f"effect = {effect!r}: expected one of {RIG_EFFECTS} or None")
    plant_keys = {k: v for k, v in values.items() if "." in k}
    if plant_keys:
        truth = p.replace(**plant_keys)
    logs, _ = make_lap_drives(seed, n_drives=RIG_DRIVES, laps=RIG_LAPS, truth=truth, torque_sensor=sensor)
    return logs, {"effect": effect, "values": values}


# The OEM pads' friction vs pressure and sliding speed, hidden in the OEM campaign (the driver's OEM brakes alone,
# front torque wheels): their fade with temperature is test_calibrate_names_the_oem_friction_fade's.
OEM_EFFECTS = ("oem_pad_friction_vs_pressure", "oem_pad_friction_vs_sliding_speed")


def make_oem_drives(seed: int, effect: str | None) -> tuple[list[MeasuredLog], dict]:
    """RIG_DRIVES OEM-campaign drives of RIG_LAPS laps with `effect` (OEM_EFFECTS or None) hidden; the truth."""
    rng = np.random.default_rng([seed, 6432])
    p = load_preset("saab-93-ehb")
    sign = 1.0 if rng.random() < 0.5 else -1.0
    values: dict[str, float] = {}
    if effect == "oem_pad_friction_vs_pressure":  # per MPa, over the front wheels' 1-5 MPa
        values["oem_brake.pad_mu_per_pa"] = sign * float(rng.uniform(0.10, 0.13)) * 1e-6
    elif effect == "oem_pad_friction_vs_sliding_speed":
        values["oem_brake.pad_mu_per_sliding_mps"] = sign * float(rng.uniform(0.018, 0.028))
    elif effect is not None:
        raise ValueError(f"effect = {effect!r}: expected one of {OEM_EFFECTS} or None")
    logs, _ = make_lap_drives(seed, n_drives=RIG_DRIVES, laps=RIG_LAPS, system="oem",
                              truth=p.replace(**values) if values else p)
    return logs, {"effect": effect, "values": values}


# ------------------------------------------------------------------------------------------ disc temperatures
# The heat model's effects, hidden in the EHB campaign with disc temperatures logged (the disc_temperature
# target): what each injects and its range (the thesis tuned its HIL rig's heat model: 6.3.3.1, figs. 57-58).
DISC_EFFECTS = ("convection_scale", "disc_heat_capacity", "disc_temperature_sensor")


def disc_effect_of_seed(seed: int) -> str:
    """Seeds 0..2 draw every DISC_EFFECTS entry once, in an order from the generator's own master seed."""
    order = np.random.default_rng(20261217).permutation(len(DISC_EFFECTS))
    return DISC_EFFECTS[int(order[seed % len(DISC_EFFECTS)])]


def make_disc_drives(seed: int, effect: str | None) -> tuple[list[MeasuredLog], dict]:
    """RIG_DRIVES EHB-campaign drives of RIG_LAPS laps with disc temperatures and `effect` (DISC_EFFECTS or
    None) hidden; the truth {"effect", "values"} by parameter name."""
    rng = np.random.default_rng([seed, 6331])
    p = load_preset("saab-93-ehb")
    up = rng.random() < 0.5
    values: dict[str, float] = {}
    truth, sensor = p, None
    if effect == "convection_scale":
        values["convection_scale"] = float(rng.uniform(1.5, 2.0) if up else rng.uniform(0.5, 0.65))
        keys = [f"{ax}_disc.{f}_convection_{c}" for ax in ("front", "rear") for f in ("face", "vent")
                for c in ("x_w_per_m2_k", "y_w_s05_per_m25_k")]
        truth = p.replace(**{k: values["convection_scale"] * float(np.mean(getattr(getattr(p, k.split(".")[0]),
                                                                                   k.split(".")[1]))) for k in keys})
    elif effect == "disc_heat_capacity":
        values["heat_capacity_scale"] = float(rng.uniform(1.2, 1.35) if up else rng.uniform(0.75, 0.85))
        truth = p.replace(**{f"{ax}_disc.mass_kg": values["heat_capacity_scale"]
                             * float(np.mean(getattr(p, f"{ax}_disc").mass_kg)) for ax in ("front", "rear")})
    elif effect == "disc_temperature_sensor":
        gain = float(rng.uniform(1.08, 1.15) if up else rng.uniform(0.85, 0.92))
        offset = float(rng.uniform(4.0, 8.0)) * (1.0 if rng.random() < 0.5 else -1.0)
        values = {"temperature_gain": gain, "temperature_offset_k": offset}
        sensor = lambda y, amb: amb + gain * (y - amb) + offset  # noqa: E731
    elif effect is not None:
        raise ValueError(f"effect = {effect!r}: expected one of {DISC_EFFECTS} or None")
    logs, _ = make_lap_drives(seed, n_drives=RIG_DRIVES, laps=RIG_LAPS, truth=truth, disc_sensor=sensor,
                              disc_temperatures=True)
    return logs, {"effect": effect, "values": values}
