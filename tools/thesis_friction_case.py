"""The thesis's friction-temperature finding (6.3-6.4.3) as a calibration case: docs/calibration.md.

Makes the brake-rig logs of tests/identify_thesis_synth.py (the plant with the thesis friction curves, the
6.3.3.3 lap from cold), runs `calibrate` with the preset whose EHB pad friction (--system ehb: EHB braking,
2-3 laps) or front OEM pad friction (--system oem: OEM braking alone, 4-6 laps) is constant, writes the report
(report.md, plots, result.json, extended preset) to --out and the mu(T) plot to docs/thesis_friction_case.png
(docs/thesis_friction_case_oem.png).

    .venv/bin/python tools/thesis_friction_case.py [--seed 7] [--system ehb|oem] [--out out/thesis_friction]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from identify_thesis_synth import constant_friction, constant_oem_friction, make_lap_drives  # noqa: E402

from vehicle.identify import calibrate  # noqa: E402
from vehicle.identify.report import text_summary, write_outputs  # noqa: E402
from vehicle.params import load_preset  # noqa: E402


def _mu(peak: float, t_peak: float, curv: float, temps: np.ndarray, floor: float) -> np.ndarray:
    return np.maximum(peak - curv * (temps - t_peak) ** 2, floor)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--system", choices=("ehb", "oem"), default="ehb")
    ap.add_argument("--out", default=None, help="default out/thesis_friction (out/thesis_friction_oem)")
    ap.add_argument("--plot", default=None,
                    help="default docs/thesis_friction_case.png (docs/thesis_friction_case_oem.png)")
    a = ap.parse_args(argv)
    sfx = "_oem" if a.system == "oem" else ""
    out = Path(a.out or f"out/thesis_friction{sfx}")
    plot = a.plot or str(ROOT / "docs" / f"thesis_friction_case{sfx}.png")
    truth = load_preset("saab-93-ehb")
    nominal = constant_oem_friction(truth) if a.system == "oem" else constant_friction(truth)
    logs, _ = make_lap_drives(a.seed, laps=(4, 6) if a.system == "oem" else (2, 3), system=a.system)
    res = calibrate(nominal, logs, progress=True)
    write_outputs(res, nominal, "saab-93-ehb", out)
    print(text_summary(res))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    fit = {p["name"]: p for fd in res.as_json()["findings"] for p in fd["parameters"]}
    if a.system == "oem":
        _plot_oem(ax[0], truth, nominal, fit)
    else:
        _plot_ehb(ax[0], truth, nominal, fit)
    names = list(res.final_errors)
    xx = np.arange(len(names))
    ax[1].bar(xx - 0.2, [res.baseline_errors[k] for k in names], 0.4, label="constant mu")
    ax[1].bar(xx + 0.2, [res.final_errors[k] for k in names], 0.4, label="mu(T), held out")
    lo, hi, below = (15.0, 25.0, 10.0) if a.system == "oem" else (8.0, 15.0, 8.0)
    ax[1].axhspan(lo, hi, color="C0", alpha=0.1, label=f"thesis: constant {lo:g}-{hi:g} %")
    ax[1].axhline(below, color="C1", lw=0.8, ls="--", label=f"thesis: mu(T) below {below:g} %")
    ax[1].set_xticks(xx, names)
    ax[1].set_ylabel("RMS torque-wheel error while braking (%)")
    ax[1].legend(fontsize=8)
    ax[1].set_title("per-drive error, leave-one-drive-out")
    fig.tight_layout()
    fig.savefig(plot, dpi=110)
    print(f"plot: {plot}")
    return 0


def _plot_oem(ax, truth, nominal, fit) -> None:
    t_tab, mu_tab = np.asarray(truth.oem_brake.front_pad_mu_vs_temperature, dtype=float).T
    mu0 = float(np.asarray(nominal.oem_brake.front_pad_mu_vs_temperature, dtype=float)[0, 1])
    temps = np.linspace(0.0, 450.0, 181)
    ax.plot(temps, np.interp(temps, t_tab, mu_tab), "k", lw=3, alpha=0.4, label="plant (thesis 6.3.2)")
    ax.plot(temps, np.full_like(temps, mu0), "C0--", label="nominal: constant")
    fade, scale = fit.get("oem_brake.pad_mu_fade_per_k2"), fit.get("oem_brake.pad_mu_scale_ratio")
    if fade is not None and scale is not None:
        d2 = np.maximum(temps - 20.0, 0.0) ** 2
        curve = lambda s, q: mu0 * s * np.maximum(1.0 - q * d2, 0.1)  # noqa: E731
        ax.plot(temps, curve(scale["value"], fade["value"]), "C1", label="calibrated (fitted)")
        ax.fill_between(temps, curve(scale["ci"][0], fade["ci"][1]), curve(scale["ci"][1], fade["ci"][0]),
                        color="C1", alpha=0.25, label="95 % intervals")
    ax.set_xlabel("pad-disc contact temperature (degC)")
    ax.set_ylabel("front OEM pad friction coefficient")
    ax.legend(fontsize=8)
    ax.set_title("OEM pad friction vs temperature")


def _plot_ehb(ax, truth, nominal, fit) -> None:
    e, n = truth.ehb, nominal.ehb
    f = float(np.mean(e.pad_mu_floor))
    temps = np.linspace(0.0, 450.0, 181)
    curv, peak = fit.get("ehb.pad_mu_curvature_per_k2"), fit.get("ehb.pad_mu_peak")
    t_peak = float(np.mean(n.pad_mu_peak_temperature_c))
    ax.plot(temps, _mu(float(np.mean(e.pad_mu_peak)), float(np.mean(e.pad_mu_peak_temperature_c)),
                       float(np.mean(e.pad_mu_curvature_per_k2)), temps, f), "k", lw=3, alpha=0.4,
            label="plant (thesis 6.3.1)")
    ax.plot(temps, np.full_like(temps, float(np.mean(n.pad_mu_peak))), "C0--", label="nominal: constant")
    if curv is not None and peak is not None:
        ax.plot(temps, _mu(peak["value"], t_peak, curv["value"], temps, f), "C1", label="calibrated (fitted)")
        lo = _mu(peak["ci"][0], t_peak, curv["ci"][1], temps, f)
        hi = _mu(peak["ci"][1], t_peak, curv["ci"][0], temps, f)
        ax.fill_between(temps, lo, hi, color="C1", alpha=0.25, label="95 % intervals")
    ax.set_xlabel("pad-disc contact temperature (degC)")
    ax.set_ylabel("EHB pad friction coefficient")
    ax.legend(fontsize=8)
    ax.set_title("EHB pad friction vs temperature")


if __name__ == "__main__":
    raise SystemExit(main())
