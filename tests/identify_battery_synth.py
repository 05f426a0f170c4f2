"""A generator of "measured" battery logs for the battery_voltage calibration tests: the bev-compact plant's
battery terminal power over whole drive cycles, drawn by a pack with an effect the nominal preset lacks, at pack
temperatures from 0 to 40 degC, with the i3 logs' sensor noise and quantisation (0.1 V, 0.1 A, 1 degC).

The effect, its size, the temperatures, the first SOCs and the noise come from a seed the code under test
(vehicle.identify) never sees. Effects are injected by the generator's own means (preset fields of the pack
that draws the power, a disturbance on the logged voltage), not through the library under test. `TRUTH`
names each effect by the library name the pipeline should report; its value is the effect's first parameter.
"""

from __future__ import annotations

import functools

import numpy as np

from vehicle import driveline as D
from vehicle.cycles import load_cycle
from vehicle.logs import MeasuredLog
from vehicle.params import load_preset
from vehicle.sim import simulate

CYCLES = ("udds", "hwfet", "us06", "wltc3b", "nedc", "wltc3a", "ftp75", "us06")
DT_S = 0.1
# library name -> {preset key: (low, high)}: the first key's value is the truth the test checks
TRUTH = {
    "battery_resistance": {"battery.internal_resistance_ohm": (0.13, 0.16)},
    "battery_resistance_vs_temperature": {"battery.resistance_activation_energy_j_per_mol": (20000.0, 35000.0)},
    "battery_ocv_curve": {"battery.ocv_offset_cell_v": (0.05, 0.10),
                          "battery.ocv_slope_cell_v_per_percent": (-0.002, 0.002)},
    "battery_polarisation": {"battery.polarisation_resistance_ohm": (0.04, 0.07)},
    "battery_capacity": {"battery.capacity_ah": (50.0, 54.0)},
}
ENTROPIC_V_PER_K = 1.0e-3  # out of library: cell OCV vs temperature (NMC cells: ~0.1-1 mV/K, Viswanathan et al.
# 2010, J. Power Sources 195): on the logged voltage, 96 cells x 1 mV/K x (T - 25 degC)


def effect_of_seed(seed: int) -> str:
    """Seeds 0..len(TRUTH)-1 draw every effect once, in an order fixed by the generator's own master seed."""
    names = sorted(TRUTH)
    return names[int(np.random.default_rng(20261225).permutation(len(names))[seed % len(names)])]


@functools.lru_cache(maxsize=1)
def _power_traces() -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """(speed, battery terminal power) at DT_S of the nominal plant over each cycle (one batched run)."""
    bev = load_preset("bev-compact").replace(**{"sim.physics_dt_s": 0.005})
    scen = [load_cycle(c, dt_s=DT_S) for c in CYCLES]
    res = simulate(bev, scen, n_envs=len(scen), log_period_s=DT_S, seeds=list(range(len(scen))))
    out = []
    for k, sc in enumerate(scen):
        n = int(round(sc.duration_s / DT_S))
        out.append((res.signal("speed_mps")[k][:n].copy(), res.signal("battery_power_w")[k][:n].copy()))
    return tuple(out)


def make_battery_drives(seed: int, effect: str | None, n_drives: int = 8) -> tuple[list[MeasuredLog], dict]:
    """n_drives measured logs and the truth {"effect", "value", "values"}; effect None: no effect, "entropic":
    a cell OCV that rises by ENTROPIC_V_PER_K per K of pack temperature above 25 degC (the entropic
    coefficient of the cell reaction, which the library has no effect for)."""
    rng = np.random.default_rng([seed, 4242])
    base = load_preset("bev-compact")
    truth: dict = {"effect": effect, "value": None, "values": {}}
    sets = {}
    for key, (lo, hi) in TRUTH.get(effect, {}).items():
        sets[key] = float(rng.uniform(lo, hi))
        truth["values"][key] = sets[key]
    if sets:
        truth["value"] = next(iter(sets.values()))
    pack = (base.replace(**sets) if sets else base).battery
    traces = [_power_traces()[k % len(CYCLES)] for k in rng.permutation(n_drives)]
    temp_base = np.linspace(0.0, 40.0, n_drives)[rng.permutation(n_drives)] + rng.uniform(-2.0, 2.0, n_drives)
    soc0 = rng.uniform(45.0, 95.0, n_drives)
    steps = np.array([p.size for _, p in traces], dtype=np.int64)
    k_max = int(steps.max())
    power, temp = np.zeros((n_drives, k_max)), np.zeros((n_drives, k_max))
    for j, (_, p) in enumerate(traces):
        power[j, :p.size] = p
        # the pack warms by 0-3 K over the drive (its own heat and the cooling are not what this tests)
        temp[j, :p.size] = temp_base[j] + np.linspace(0.0, rng.uniform(0.0, 3.0), p.size)
    bat = D.Battery(pack, n_envs=n_drives, initial_soc_percent=soc0, dt_s=DT_S, initial_temperature_c=temp[:, 0])
    volt, cur, soc = (np.zeros((n_drives, k_max)) for _ in range(3))
    D.battery_follow(bat.records, bat.state, bat.soc_table_percent, bat.cell_ocv_table_v, power, temp, steps, DT_S,
                     temp[:, 0], volt, cur, soc)
    logs = []
    for j, (speed, _) in enumerate(traces):
        n = int(steps[j])
        t = np.arange(n) * DT_S
        v = volt[j, :n] + rng.normal(0.0, 0.2, n)
        if effect == "entropic":
            v = v + 96 * ENTROPIC_V_PER_K * (temp[j, :n] - 25.0)
            truth["value"] = ENTROPIC_V_PER_K
        sig = {"speed_mps": np.round(speed[:n] * 360.0) / 360.0,
               "battery_voltage_v": np.round(v / 0.1) * 0.1,
               "battery_current_a": np.round((cur[j, :n] + rng.normal(0.0, 0.3, n)) / 0.1) * 0.1,
               "battery_temperature_c": np.round(temp[j, :n]),
               "ambient_temperature_c": np.full(n, float(np.round(temp_base[j] - 3.0))),
               "soc_percent": np.round(soc[j, :n], 1)}
        logs.append(MeasuredLog(name=f"pack{j}", time_s=t, signals=sig, meta={"format": "table"}))
    return logs, truth


def _table() -> None:
    """Print what the pipeline finds per seed (docs/calibration.md): `python tests/identify_battery_synth.py`."""
    import time

    from identify_synth import print_hidden_table

    from vehicle.identify import calibrate_many

    bev = load_preset("bev-compact")
    t0 = time.perf_counter()
    made = [make_battery_drives(s, effect_of_seed(s)) for s in range(len(TRUTH))]
    res = calibrate_many(bev, [m[0] for m in made], target="battery_voltage")
    print_hidden_table(made, res, digits=3)
    t1 = time.perf_counter()
    sets = [make_battery_drives(s, None)[0] for s in range(20)] + [make_battery_drives(7, "entropic")[0]]
    for s, r in enumerate(calibrate_many(bev, sets, target="battery_voltage")):
        j = r.as_json()
        best = min(j["candidates"], key=lambda c: c["p_value"])
        print(f"{'entropic' if s == 20 else f'effect-free {s}'}: findings {[f['effect'] for f in j['findings']]}, "
              f"median error {j['baseline']['median_held_out_error']:.4f} %, smallest screening p "
              f"{best['p_value']:.4f} ({best['effect']}), unexplained {[u['signal'] for u in j['unexplained']]}")
    print(f"wall: hidden {t1 - t0:.0f} s, effect-free + entropic {time.perf_counter() - t1:.0f} s")


if __name__ == "__main__":
    _table()
