"""Replay measured drives through the plant and compare predicted with measured signals."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .logs import MeasuredLog
from .params import PlantParams
from .sim import SimResult, simulate


@dataclass
class ReplayResult:
    """Measured against predicted figures of one drive."""

    log: str
    distance_km: float
    duration_s: float
    speed_rms_error_mps: float
    measured_battery_energy_kwh: float | None
    predicted_battery_energy_kwh: float | None
    battery_energy_error_percent: float | None
    measured_soc_change_percent: float | None
    predicted_soc_change_percent: float | None
    measured_aux_energy_kwh: float | None
    air_density_kg_m3: float

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _is_electric(p: PlantParams) -> bool:
    prop = getattr(p, "propulsion", None)
    return prop is not None and getattr(prop, "kind", "engine") == "motor"


def _compare(log: MeasuredLog, res: SimResult, env: int, electric: bool, rho: float) -> ReplayResult:
    v_meas = log.signal("speed_mps")
    t_sim = res.signal("time_s")[env]
    v_pred = np.interp(log.time_s - log.time_s[0], t_sim, res.signal("speed_mps")[env])
    rms = float(np.sqrt(np.mean((v_pred - v_meas) ** 2)))
    has_batt = "battery_voltage_v" in log.names and "battery_current_a" in log.names
    e_meas = float(log.battery_energy_kwh()) if has_batt else None
    e_pred = soc_pred = None
    if electric:
        acc = res.plant.energy_accounts_j()
        e_pred = float(acc["battery_terminal"][env] / 3.6e6)
        soc_pred = float(res.plant.battery["soc_percent"][env] - res.plant.initial_soc_percent[env])
    err = None
    if e_meas is not None and e_pred is not None and abs(e_meas) > 1e-9:
        err = 100.0 * (e_pred - e_meas) / abs(e_meas)
    soc_meas = None
    if "soc_percent" in log.names:
        soc = log.signal("soc_percent")
        soc_meas = float(soc[-1] - soc[0])
    aux = None
    try:
        aux = float(log.aux_energy_kwh())
    except (KeyError, ValueError):
        aux = None
    return ReplayResult(log=log.name, distance_km=float(log.distance_m() / 1000.0),
                        duration_s=float(log.time_s[-1] - log.time_s[0]), speed_rms_error_mps=rms,
                        measured_battery_energy_kwh=e_meas, predicted_battery_energy_kwh=e_pred,
                        battery_energy_error_percent=err, measured_soc_change_percent=soc_meas,
                        predicted_soc_change_percent=soc_pred, measured_aux_energy_kwh=aux,
                        air_density_kg_m3=rho)


def replay(params: PlantParams, logs: MeasuredLog | Sequence[MeasuredLog], dt_s: float = 0.1,
           progress: bool = False, heating: str = "can", air_from_log: bool = True,
           ambient_from_log: bool = True) -> list[ReplayResult]:
    """Drive the plant along each log's measured speed (grade from elevation, measured auxiliary load) and
    compare. Each log runs to its own end; the first measured SOC and the mean ambient temperature start it,
    and its conditions fix what they measure (the air density from elevation and ambient temperature:
    MeasuredLog.preset_values; air_from_log False: the preset's density for every log)."""
    from tqdm import tqdm

    logs = [logs] if isinstance(logs, MeasuredLog) else list(logs)
    if not logs:
        raise ValueError("replay: no logs given")
    electric = _is_electric(params)
    out = []
    for lg in tqdm(logs, desc="replay", disable=not progress):
        sc = lg.to_scenario(dt_s, heating=heating)
        fixed = lg.preset_values(air=air_from_log, ambient=ambient_from_log)
        p = params.replace(**fixed) if fixed else params
        res = simulate(p, sc, log_period_s=0.1, duration_s=sc.duration_s, **lg.start_state(electric))
        out.append(_compare(lg, res, 0, electric, float(np.mean(p.chassis.air_density_kg_m3))))
    return out


def median_abs_error_percent(results: Sequence[ReplayResult]) -> float:
    errs = [abs(r.battery_energy_error_percent) for r in results if r.battery_energy_error_percent is not None]
    return float(np.median(errs)) if errs else math.nan
