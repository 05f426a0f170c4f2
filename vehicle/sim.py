"""Run a scenario through the plant and keep its signals as a measured-log table."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .params import PlantParams
from .plant import Plant
from .scenario import Scenario
from .signals import LOG_INDEX, LOG_NAMES, LOG_SIGNALS


@dataclass
class SimResult:
    """Signals of N envs over time: `log` has shape (N, T, S) in the column order of `names`."""

    log: np.ndarray
    names: list[str]
    plant: Plant
    scenarios: list[Scenario]

    def signal(self, name: str) -> np.ndarray:
        """One signal, shape (N, T)."""
        if name not in LOG_INDEX:
            raise KeyError(f"unknown signal {name!r}; known: {LOG_NAMES}")
        return self.log[:, :, LOG_INDEX[name]]

    @property
    def n_envs(self) -> int:
        return self.log.shape[0]

    def energy_balance(self) -> dict[str, np.ndarray]:
        """Energy accounts (J) per env and the balance residual (J) of mechanical energy against work."""
        e = self.plant.energy_accounts_j()
        d_mech = self.plant.mechanical_energy_j() - self.plant.energy0_j
        e["mechanical_change"] = d_mech
        e["residual"] = d_mech - (e["drive"] - e["brake_oem"] - e["brake_ehb"] - e["tyre"] - e["drag"]
                                  - e["rolling"])
        # battery-electric drive (0 for an engine car): battery chemical energy down to the wheels
        e["electrical_residual"] = (e["battery_terminal"] + e["battery_unserved"]
                                    - (e["motor_electrical"] + e["inverter_loss"] + e["aux"]))
        e["powertrain_residual"] = (e["battery_chemical"] - e["battery_loss"] + e["battery_unserved"]
                                    - (e["inverter_loss"] + e["aux"] + e["copper_loss"] + e["drivetrain_loss"]
                                       + e["drive"])) if self.plant.is_bev else np.zeros_like(e["drive"])
        return e

    def summary(self) -> list[dict[str, float]]:
        """Per-env headline figures."""
        out = []
        e = self.energy_balance()
        for i in range(self.n_envs):
            v = self.signal("speed_mps")[i]
            tgt = self.signal("target_speed_mps")[i]
            disc = self.log[i, :, LOG_INDEX["disc_temperature_fl_c"]:LOG_INDEX["disc_temperature_fl_c"] + 4]
            out.append({
                "env": i, "duration_s": float(self.signal("time_s")[i, -1]),
                "distance_km": float(self.signal("distance_m")[i, -1] / 1000.0),
                "speed_rms_error_kmh": float(np.sqrt(np.mean((v - tgt) ** 2)) * 3.6),
                "peak_decel_mps2": float(-np.min(self.signal("accel_mps2")[i])),
                "drive_work_kwh": float(e["drive"][i] / 3.6e6),
                "brake_heat_oem_kwh": float(e["brake_oem"][i] / 3.6e6),
                "brake_heat_ehb_kwh": float(e["brake_ehb"][i] / 3.6e6),
                "drag_kwh": float(e["drag"][i] / 3.6e6), "rolling_kwh": float(e["rolling"][i] / 3.6e6),
                "tyre_loss_kwh": float(e["tyre"][i] / 3.6e6),
                "energy_residual_j": float(e["residual"][i]),
                "peak_disc_temperature_c": float(np.max(disc)),
            })
            if self.plant.is_bev:
                d_km = out[-1]["distance_km"]
                out[-1].update({
                    "battery_terminal_kwh": float(e["battery_terminal"][i] / 3.6e6),
                    "battery_kwh_per_100km": (float(e["battery_terminal"][i] / 3.6e6 / (d_km / 100.0))
                                              if d_km > 0 else math.nan),
                    "soc_change_percent": float(self.plant.battery["soc_percent"][i]
                                                - self.plant.initial_soc_percent[i]),
                })
        return out

    def columns(self, env: int | None = None) -> dict[str, np.ndarray]:
        """Flat columns (with an `env` column); env=None stacks all envs."""
        envs = range(self.n_envs) if env is None else [env]
        cols: dict[str, np.ndarray] = {"env": np.concatenate([np.full(self.log.shape[1], i) for i in envs])}
        for j, n in enumerate(self.names):
            cols[n] = np.concatenate([self.log[i, :, j] for i in envs])
        return cols

    def write_csv(self, path: str | Path, env: int | None = None) -> Path:
        path = Path(path)
        cols = self.columns(env)
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(list(cols))
            w.writerows(zip(*(c.tolist() for c in cols.values()), strict=True))
        return path

    def write_parquet(self, path: str | Path, env: int | None = None) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = Path(path)
        cols = self.columns(env)
        units = {s.name: s.unit for s in LOG_SIGNALS}
        fields = [pa.field(k, pa.int64() if k == "env" else pa.float64(),
                           metadata={"unit": units.get(k, "")}) for k in cols]
        table = pa.Table.from_arrays([pa.array(v) for v in cols.values()], schema=pa.schema(fields))
        pq.write_table(table, path)
        return path


def simulate(params: PlantParams, scenario: Scenario | Sequence[Scenario], n_envs: int | None = None,
             road: str | Sequence = "dry", log_period_s: float = 0.05, seed: int = 0,
             seeds: Sequence[int] | None = None, duration_s: float | None = None, progress: bool = False,
             initial_temperature_c: float | Sequence[float] | None = None,
             initial_soc_percent: float | Sequence[float] | None = None,
             initial_battery_temperature_c: float | Sequence[float] | None = None) -> SimResult:
    """Run the plant over the scenario(s) to their end (or duration_s) and return the logged signals.

    initial_soc_percent, initial_battery_temperature_c: battery-electric cars only (defaults: the preset's
    battery.initial_soc_percent; the initial temperature). Plant.reset has the rest.
    """
    plant = Plant(params, n_envs=n_envs, seed=seed, seeds=seeds)
    plant.reset(scenario, road=road, initial_temperature_c=initial_temperature_c,
                initial_soc_percent=initial_soc_percent, initial_battery_temperature_c=initial_battery_temperature_c)
    dt = plant.dt_s
    if not (math.isfinite(log_period_s) and log_period_s >= dt):
        raise ValueError(f"log_period_s = {log_period_s!r}: expected at least the physics step {dt} s")
    stride = max(1, int(round(log_period_s / dt)))
    total_s = duration_s if duration_s is not None else max(s.duration_s for s in plant.scenarios)
    n_steps = int(round(total_s / dt))
    log = plant.new_log(n_steps // stride)
    chunk = max(stride, int(round(5.0 / dt)) // stride * stride)  # about 5 s of simulated time per call
    with tqdm(total=n_steps, unit="step", unit_scale=True, disable=not progress, desc=params.name) as bar:
        done = 0
        while done < n_steps:
            k = min(chunk, n_steps - done)
            plant.advance(k, log=log, log_stride=stride)
            done += k
            bar.update(k)
    return SimResult(log=log[:, : int(plant.log_rows.min())], names=list(LOG_NAMES), plant=plant,
                     scenarios=list(plant.scenarios))
