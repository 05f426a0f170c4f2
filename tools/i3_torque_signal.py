"""Is the i3 logs' motor torque the shaft torque? A check on the logs alone (docs/bmw_i3_replay.md).

In steady 2 s windows (power within 30 % of its mean), the battery power less the logged heating and A/C
against the logged torque times the motor speed (the logged speed through the preset's gear and driven
rolling radius), per direction and speed band: the median ratio, and the slope and intercept of a least
squares line (numpy.linalg.lstsq). With the shaft torque, regenerating windows must give a ratio below 1
(motor and inverter losses, ~0.85-0.92) and motoring windows above 1; a regen ratio at or above 1 means the
signal does not hold the losses between the shaft and the terminals. Prints a table and, last, one JSON
line; writes a plot with --plot.

    .venv/bin/python tools/i3_torque_signal.py [--log ../shared/data/bmw_i3_summer] [--plot docs/i3_torque_signal.png]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vehicle.identify.replay import motor_speed_per_speed  # noqa: E402
from vehicle.logs import read_logs  # noqa: E402
from vehicle.params import load_preset  # noqa: E402

BANDS_KMH = ((0, 30), (30, 60), (60, 90), (90, 200))
WINDOW_S = 2.0
MIN_POWER_W = 3000.0


def windows(logs, per_speed: float) -> np.ndarray:
    """(N, 4): shaft power T w (W), battery power less logged heating and A/C (W), speed (m/s), steady flag."""
    out = []
    for lg in logs:
        t = lg.time_s - lg.time_s[0]
        pm = lg.signal("motor_torque_nm") * lg.signal("speed_mps") * per_speed
        pb = lg.battery_power_w() - sum(lg.signal(n) for n in ("heating_power_w", "aircon_power_w") if n in lg.names)
        idx = np.searchsorted(t, np.arange(0.0, t[-1], WINDOW_S))
        for a, b in zip(idx[:-1], idx[1:], strict=True):
            if b - a >= 5:
                m = float(pm[a:b].mean())
                out.append((m, float(pb[a:b].mean()), float(lg.signal("speed_mps")[a:b].mean()),
                            float(pm[a:b].std() < 0.3 * abs(m))))
    return np.array(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", default=str(ROOT.parent / "shared/data/bmw_i3_summer"))
    ap.add_argument("--preset", default="bev-compact")
    ap.add_argument("--plot", default=None)
    a = ap.parse_args()
    logs = read_logs(a.log, "bmw-i3")
    w = windows(logs, motor_speed_per_speed(load_preset(a.preset)))
    pm, pb, v, steady = w.T
    rows = []
    for direction, sign in (("regenerating", -1.0), ("motoring", 1.0)):
        for lo, hi in BANDS_KMH:
            m = (steady > 0) & (sign * pm > MIN_POWER_W) & (v * 3.6 >= lo) & (v * 3.6 < hi)
            if m.sum() < 8:
                continue
            (k, c), *_ = np.linalg.lstsq(np.stack([pm[m], np.ones(m.sum())], 1), pb[m], rcond=None)
            rows.append({"direction": direction, "band_kmh": f"{lo}-{hi}", "windows": int(m.sum()),
                         "median_ratio": round(float(np.median(pb[m] / pm[m])), 3), "slope": round(float(k), 3),
                         "intercept_w": round(float(c))})
    print(f"{len(logs)} logs, {len(w)} windows of {WINDOW_S:g} s, {int(steady.sum())} steady")
    print("direction     band km/h  windows  median (P_batt - heat - A/C) / (T w)  slope  intercept W")
    for r in rows:
        print(f"{r['direction']:13s} {r['band_kmh']:>9s}  {r['windows']:7d}  {r['median_ratio']:36.3f}  "
              f"{r['slope']:5.3f}  {r['intercept_w']:11d}")
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.5, 3.8))
        for direction, mk in (("regenerating", "o-"), ("motoring", "s-")):
            rr = [r for r in rows if r["direction"] == direction]
            ax.plot([r["band_kmh"] for r in rr], [r["median_ratio"] for r in rr], mk, label=direction)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("speed band (km/h)")
        ax.set_ylabel("(P_batt - heating - A/C) / (T w)")
        ax.set_title("BMW i3 summer logs: battery power per logged shaft power")
        ax.legend()
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
        print(f"plot: {a.plot}")
    print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
