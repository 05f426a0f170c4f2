"""The thesis's friction-temperature finding (6.3-6.4.3) as a calibration case: docs/calibration.md.

Makes the brake-rig logs of tests/identify_thesis_synth.py (the plant with the thesis friction curves, the
6.3.3.3 lap from cold), runs `calibrate` with the preset whose EHB pad friction is constant, writes the report
(report.md, plots, result.json, extended preset) to --out and the mu(T) plot to docs/thesis_friction_case.png.

    .venv/bin/python tools/thesis_friction_case.py [--seed 7] [--out out/thesis_friction]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from identify_thesis_synth import constant_friction, make_lap_drives  # noqa: E402

from vehicle.identify import calibrate  # noqa: E402
from vehicle.identify.report import text_summary, write_outputs  # noqa: E402
from vehicle.params import load_preset  # noqa: E402


def _mu(peak: float, t_peak: float, curv: float, temps: np.ndarray, floor: float) -> np.ndarray:
    return np.maximum(peak - curv * (temps - t_peak) ** 2, floor)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="out/thesis_friction")
    ap.add_argument("--plot", default=str(ROOT / "docs" / "thesis_friction_case.png"))
    a = ap.parse_args(argv)
    truth = load_preset("saab-93-ehb")
    nominal = constant_friction(truth)
    logs, _ = make_lap_drives(a.seed)
    res = calibrate(nominal, logs, progress=True)
    write_outputs(res, nominal, "saab-93-ehb", Path(a.out))
    print(text_summary(res))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e, n = truth.ehb, nominal.ehb
    f = float(np.mean(e.pad_mu_floor))
    temps = np.linspace(0.0, 450.0, 181)
    fit = {p["name"]: p for fd in res.as_json()["findings"] for p in fd["parameters"]}
    curv, peak = fit.get("ehb.pad_mu_curvature_per_k2"), fit.get("ehb.pad_mu_peak")
    t_peak = float(np.mean(n.pad_mu_peak_temperature_c))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(temps, _mu(float(np.mean(e.pad_mu_peak)), float(np.mean(e.pad_mu_peak_temperature_c)),
                          float(np.mean(e.pad_mu_curvature_per_k2)), temps, f), "k", lw=3, alpha=0.4,
               label="plant (thesis 6.3.1)")
    ax[0].plot(temps, np.full_like(temps, float(np.mean(n.pad_mu_peak))), "C0--", label="nominal: constant")
    if curv is not None and peak is not None:
        ax[0].plot(temps, _mu(peak["value"], t_peak, curv["value"], temps, f), "C1", label="calibrated (fitted)")
        lo = _mu(peak["ci"][0], t_peak, curv["ci"][1], temps, f)
        hi = _mu(peak["ci"][1], t_peak, curv["ci"][0], temps, f)
        ax[0].fill_between(temps, lo, hi, color="C1", alpha=0.25, label="95 % intervals")
    ax[0].set_xlabel("pad-disc contact temperature (degC)")
    ax[0].set_ylabel("EHB pad friction coefficient")
    ax[0].legend(fontsize=8)
    ax[0].set_title("EHB pad friction vs temperature")
    names = list(res.final_errors)
    xx = np.arange(len(names))
    ax[1].bar(xx - 0.2, [res.baseline_errors[k] for k in names], 0.4, label="constant mu")
    ax[1].bar(xx + 0.2, [res.final_errors[k] for k in names], 0.4, label="mu(T), held out")
    ax[1].axhspan(8.0, 15.0, color="C0", alpha=0.1, label="thesis: constant 8-15 %")
    ax[1].axhline(8.0, color="C1", lw=0.8, ls="--", label="thesis: mu(T) below 8 %")
    ax[1].set_xticks(xx, names)
    ax[1].set_ylabel("RMS torque-wheel error while braking (%)")
    ax[1].legend(fontsize=8)
    ax[1].set_title("per-drive error, leave-one-drive-out")
    fig.tight_layout()
    fig.savefig(a.plot, dpi=110)
    print(f"plot: {a.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
