"""Can a rule on the BEV save 10 % more than proportional-0.4 without a worse rear-axle figure? (docs/training.md)

Evaluates on one suite, in one batched rollout: no-regen, proportional-0.4, speed-gain-<c>, speed-gain-<c>
wrapped in a rear-slip limiter (agents.baselines.SlipRampOut at a threshold and ramp-out time) and the
slip-aware speed gain (below): energy saved, feel deviation and every safety figure of issue 11's rule, and
for each rule whether those figures are within proportional-0.4's (or the car alone's, whichever is larger).

The slip-aware speed gain: gain = min(c v, 0.4) + max(c v - 0.4, 0) * clip((s_hi - s) / (s_hi - s_lo), 0, 1),
s the rear braking slip: the speed gain above the thesis's 0.4 only where the rear axle has slip margin.

    .venv/bin/python tools/bev_rear_slip_probe.py [--suite train-flat-driving|held-out] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from agents.baselines import SlipRampOut, SpeedGainRegen  # noqa: E402
from agents.evaluate import evaluate  # noqa: E402
from agents.pareto import REAR_SHARE_FIGURES, SAFETY_FIGURES, worse_safety_figures  # noqa: E402
from agents.registry import make_policy  # noqa: E402


class SlipAwareSpeedGain(SpeedGainRegen):
    """SpeedGainRegen whose gain above `floor` tapers to `floor` as the rear braking slip rises from `s_lo`
    to `s_hi` (thesis 2.2: regen must give way where the rear wheels slip)."""

    def __init__(self, c: float, s_lo: float = 0.011, s_hi: float = 0.014, floor: float = 0.4) -> None:
        super().__init__(c)
        self.s_lo, self.s_hi, self.floor = s_lo, s_hi, floor
        self.name = f"slip-aware-speed-gain-{c:g}"

    def _signals(self, spec):
        return [*super()._signals(spec), "slip_rl", "slip_rr"]

    def _speed_factor(self, obs: np.ndarray) -> np.ndarray:
        g = super()._speed_factor(obs)
        s = np.nan_to_num(np.maximum(-np.minimum(self._column(obs, "slip_rl"), self._column(obs, "slip_rr")), 0.0),
                          nan=1.0)
        taper = np.clip((self.s_hi - s) / (self.s_hi - self.s_lo), 0.0, 1.0)
        return np.minimum(g, self.floor) + np.maximum(g - self.floor, 0.0) * taper


def limited(c: float, threshold: float, ramp_out_s: float) -> SlipRampOut:
    p = SlipRampOut(make_policy(f"speed-gain-{c:g}"), slip_threshold=threshold, ramp_out_s=ramp_out_s)
    p.name = f"speed-gain-{c:g}+slip-{threshold:g}-in-{ramp_out_s:g}s"
    return p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="train-flat-driving")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    pols = ["no-regen", "proportional-0.4", "speed-gain-0.05", "speed-gain-0.06",
            limited(0.06, 0.014, 0.1), limited(0.06, 0.013, 0.05), limited(0.06, 0.011, 0.1),
            *(SlipAwareSpeedGain(c) for c in (0.06, 0.07, 0.08, 0.1))]
    ev = evaluate(pols, a.suite, "bev-compact", 0.05)
    by = {r["policy"]: r for r in ev.summary}
    base, own = by["proportional-0.4"], by["no-regen"]
    rows = []
    for r in ev.summary:
        worse = worse_safety_figures(r, base, own)
        rows.append({"policy": r["policy"], "energy_saved_share": r["energy_saved_share"],
                     "feel_deviation_mps2": r["feel_deviation_mps2"], "valid": bool(r["valid"]),
                     "energy_vs_proportional-0.4": r["energy_saved_share"] / base["energy_saved_share"] - 1.0,
                     "worse_than_proportional-0.4": worse,
                     **{k: r[k] for k in (*SAFETY_FIGURES, *REAR_SHARE_FIGURES)}})
    if a.json:
        print(json.dumps(rows))
        return 0
    print(f"bev-compact on {a.suite}: saved % at feel (m/s^2), against proportional-0.4; safety figures worse")
    for r in rows:
        print(f"{r['policy']:36s} {r['energy_saved_share']:6.3f} at {r['feel_deviation_mps2']:.4f} "
              f"({100 * r['energy_vs_proportional-0.4']:+5.1f} %)  peak slip {r['peak_rear_slip']:.5f}  "
              f"worse: {', '.join(r['worse_than_proportional-0.4']) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
