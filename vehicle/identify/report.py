"""Report stage: Markdown report with plots, the extended preset TOML, and the plain-text summary."""

from __future__ import annotations

import json
import math
import re
from importlib import resources
from pathlib import Path

import numpy as np

from vehicle.params import PlantParams

from .pipeline import CalibrationResult


def _preset_text(preset: str) -> str:
    p = Path(preset)
    if p.suffix == ".toml" and p.exists():
        return p.read_text(encoding="utf-8")
    return resources.files("vehicle.presets").joinpath(f"{preset}.toml").read_text(encoding="utf-8")


def _fmt(v) -> str:
    return repr(float(v)) if isinstance(v, (float, int, np.floating)) else json.dumps(v)


def _set_toml_value(text: str, key: str, value) -> str:
    """Replace (or add) `name = value` in section [sec] of a preset's TOML text, line by line."""
    sec, name = key.split(".", 1)
    lines = text.split("\n")
    cur, head, last = None, None, None
    for i, ln in enumerate(lines):
        m = re.match(r"^\[([A-Za-z0-9_]+)\]\s*$", ln)
        if m:
            cur = m.group(1)
            if cur == sec:
                head = last = i
            continue
        if cur == sec:
            if re.match(rf"^{re.escape(name)}\s*=", ln):
                lines[i] = f"{name} = {_fmt(value)}"
                return "\n".join(lines)
            if ln.strip():
                last = i
    if head is None:
        raise ValueError(f"extended preset: the preset has no [{sec}] section for {key}")
    lines.insert(last + 1, f"{name} = {_fmt(value)}")
    return "\n".join(lines)


def extended_preset_text(res: CalibrationResult, params: PlantParams, preset: str) -> str:
    """The preset's TOML with the selected plant parameters replaced (and a note on the other findings)."""
    text = _preset_text(preset)
    model = res.final_model
    notes = []
    if model is not None:
        for e, th in zip(model.effects, model.thetas, strict=True):
            vals = e.preset_keys(th, params) if e.preset_keys is not None else None
            if vals is None:
                vals_txt = ", ".join(f"{p.name} = {float(x):.6g}" for p, x in zip(e.params, th, strict=True))
                notes.append(f"# {e.name} ({e.kind}): {vals_txt} -- not a preset parameter; apply it where the "
                             "replay applies it (vehicle.identify.library)")
                continue
            for key, v in vals.items():
                text = _set_toml_value(text, key, v)
                notes.append(f"# {key} = {float(v):.6g} (calibrated: {e.name})")
    name_line = re.compile(r'^name\s*=\s*"([^"]*)"', re.M)
    text = name_line.sub(lambda m: f'name = "{m.group(1).removesuffix("-calibrated")}-calibrated"', text, count=1)
    head = ["# Extended by `regen calibrate` (vehicle.identify): "
            + (", ".join(res.final_effects) or "no significant finding"),
            f"# {res.split}"] + notes
    return "\n".join(head) + "\n" + text


def _plots(res: CalibrationResult, out: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = {}
    sel = res.extra["sel_drives"]
    base_y, fin_y = res.extra["base_y"], res.extra["final_y"]
    unit = {"torque_wheel": "Nm", "disc_temperature": "K", "battery_voltage": "V"}.get(res.target, "W")
    # residual over time, worst drive
    k = int(np.argmax([np.mean(np.abs(y - d.measured)) for y, d in zip(base_y, sel, strict=True)]))
    d = sel[k]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = d.t_s[1:]
    ax[0].plot(t, base_y[k] - d.measured, lw=0.6, label="nominal")
    if fin_y is not None and res.findings:
        ax[0].plot(t, fin_y[k] - d.measured, lw=0.6, label="extended: " + ", ".join(res.final_effects))
    ax[0].set_ylabel(f"residual ({unit})")
    ax[0].legend(fontsize=8)
    ax[0].set_title(f"{d.name}: predicted - measured {res.target}")
    sp = d.signals.get("speed_mps")
    if sp is not None:
        ax[1].plot(t, sp * 3.6, lw=0.6, color="k")
        ax[1].set_ylabel("speed (km/h)")
    ax[1].set_xlabel("time (s)")
    fig.tight_layout()
    paths["residual_over_time"] = str(out / "residual_over_time.png")
    fig.savefig(paths["residual_over_time"], dpi=110)
    plt.close(fig)
    # residual against the signal it correlates with most
    corr = [c for c in res.diagnosis_before["correlations"]]
    if corr:
        sig = corr[0]["signal"]
        fig, ax = plt.subplots(figsize=(6, 4))
        x = np.concatenate([dd.signals[sig] for dd in sel])
        r = np.concatenate([y - dd.measured for y, dd in zip(base_y, sel, strict=True)])
        ax.plot(x, r, ".", ms=1.5, alpha=0.4, label="nominal")
        if fin_y is not None and res.findings:
            r2 = np.concatenate([y - dd.measured for y, dd in zip(fin_y, sel, strict=True)])
            ax.plot(x, r2, ".", ms=1.5, alpha=0.4, label="extended")
        ax.set_xlabel(sig)
        ax.set_ylabel(f"residual ({unit})")
        ax.legend(fontsize=8, markerscale=5)
        fig.tight_layout()
        paths["residual_vs_signal"] = str(out / "residual_vs_signal.png")
        fig.savefig(paths["residual_vs_signal"], dpi=110)
        plt.close(fig)
    # before / after per drive
    names = list(res.final_errors)
    fig, ax = plt.subplots(figsize=(max(6, 0.3 * len(names) + 2), 4))
    xx = np.arange(len(names))
    ax.bar(xx - 0.2, [res.baseline_errors[n] for n in names], 0.4, label="nominal")
    ax.bar(xx + 0.2, [res.final_errors[n] for n in names], 0.4, label="extended (held out)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(xx, names, rotation=90, fontsize=7)
    ax.set_ylabel("error (%)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths["before_after"] = str(out / "before_after.png")
    fig.savefig(paths["before_after"], dpi=110)
    plt.close(fig)
    return paths


def markdown(res: CalibrationResult, plots: dict[str, str]) -> str:
    j = res.as_json()
    lines = [f"# Calibration report: {res.target}", "", f"Metric: {res.metric}. {res.split}.", ""]
    lines += [f"Baseline median held-out error: **{j['baseline']['median_held_out_error']:.2f} %**; "
              f"final ({', '.join(res.final_effects) or 'nominal'}): "
              f"**{j['final']['median_held_out_error']:.2f} %**.", ""]
    for w in res.warnings():
        lines += [f"**Warning:** {w}.", ""]
    lines += ["## Findings", ""]
    if not res.findings:
        lines += ["No candidate extension gives a significant held-out gain.", ""]
    for f in res.findings:
        ps = "; ".join(f"{p['name']} = {p['value']:.4g} (95 % CI {p['ci'][0]:.4g} .. {p['ci'][1]:.4g})"
                       for p in f.parameters)
        lines += [f"- **{f.effect}**: {ps}; error {f.held_out_error_before:.2f} % -> "
                  f"{f.held_out_error_after:.2f} %, cross-validated on the training drives (gain "
                  f"{f.gain_percent:.0f} %, p = {f.p_value:.4f}). "
                  f"Evidence: {f.evidence}."]
    if res.not_separable:
        lines += ["", "Not separable on this data: " + "; ".join(" / ".join(p) for p in res.not_separable)]
    lines += ["", "## What the simulation gets wrong (nominal model)", ""]
    w = res.diagnosis_before["whiteness"]
    lines += [f"Residual bias {w['bias']:.4g} (t = {w['bias_t']:.2f} on {w['effective_samples']:.0f} effective of "
              f"{w['n_samples']} samples), RMS {w['rms']:.4g}; Ljung-Box Q = {w['ljung_box_q']:.1f} on "
              f"{w['ljung_box_df']} df (p = {w['ljung_box_p_value']:.3g}).", "",
              "| signal | peak correlation | lag (windows) | surrogate 95 % band | p |", "|---|---:|---:|---:|---:|"]
    for c in res.diagnosis_before["correlations"][:12]:
        lines.append(f"| {c['signal']} | {c['peak_correlation']:+.3f} | {c['lag_windows']} | {c['band_95']:.3f} | "
                     f"{c['p_value']:.3f} |")
    lines += ["", "| speed band km/h | share of time | mean residual | share of squared error |",
              "|---|---:|---:|---:|"]
    for b in res.diagnosis_before["where"]["speed_kmh"]:
        lines.append(f"| {b['band']} | {b['share_of_time']:.2f} | {b['mean_residual']:.4g} | "
                     f"{b['share_of_squared_error']:.2f} |")
    lines += ["", "## Candidates (screening, cross-validated)", "", "| effect | median held-out error % | p |",
              "|---|---:|---:|"]
    for c in sorted(res.candidates, key=lambda c: c["mean_held_out_error"]):
        lines.append(f"| {c['effect']} | {c['held_out_error']:.2f} | {c['p_value']:.4f} |")
    lines += ["", "## Unexplained", ""]
    lines += [f"- residual correlates with {u['signal']} (r = {u['peak_correlation']:+.2f}, p = {u['p_value']:.3f})"
              for u in res.unexplained] or ["No residual correlation left above the surrogate bands."]
    lines += ["", "## Per drive (percent)", "", "| drive | nominal | extended |", "|---|---:|---:|"]
    for n in res.final_errors:
        lines.append(f"| {n} | {res.baseline_errors[n]:+.2f} | {res.final_errors[n]:+.2f} |")
    lines += [""] + [f"![{k}]({Path(v).name})" for k, v in plots.items()]
    return "\n".join(lines) + "\n"


def write_outputs(res: CalibrationResult, params: PlantParams, preset: str, out: Path) -> None:
    """Write report.md, the plots, result.json and the extended preset into out/; paths land in res."""
    out.mkdir(parents=True, exist_ok=True)
    toml_path = out / f"{params.name}-calibrated.toml"
    toml_path.write_text(extended_preset_text(res, params, preset), encoding="utf-8")
    res.extended_preset = str(toml_path)
    plots = _plots(res, out)
    rep = out / "report.md"
    rep.write_text(markdown(res, plots), encoding="utf-8")
    res.report = str(rep)
    (out / "result.json").write_text(json.dumps(res.as_json(), default=lambda o: None), encoding="utf-8")


def write_stage_outputs(results: list[CalibrationResult], params: PlantParams, preset: str, out: Path) -> None:
    """write_outputs of staged results (pipeline.calibrate_stages): stage k into out/stage<k>-<target>/, its
    extended preset built on the one before (the last one holds every stage's parameters), and out/report.md
    with the stages side by side."""
    if len(results) == 1:
        write_outputs(results[0], params, preset, out)
        return
    out.mkdir(parents=True, exist_ok=True)
    prev = preset
    for k, r in enumerate(results, 1):
        write_outputs(r, r.extra.get("stage_params", params), prev, out / f"stage{k}-{r.target}")
        prev = r.extended_preset or prev
    from .pipeline import stages_json

    j = stages_json(results)
    lines = [f"# Calibration report: {' then '.join(j['targets'])}", "", f"{j['split']}.", "",
             f"Nominal preset, {j['target']}: median held-out error "
             f"**{j['baseline']['median_held_out_error']:.2f} %**; "
             f"all stages' effects ({', '.join(j['final']['effects']) or 'none'}): "
             f"**{j['final']['median_held_out_error']:.2f} %**.", "",
             "| stage | target | baseline % | final % | findings | report |", "|---|---|---:|---:|---|---|"]
    for k, (r, rj) in enumerate(zip(results, j["stages"], strict=True), 1):
        rel = Path(r.report).relative_to(out) if r.report else ""
        lines.append(f"| {k} | {r.target} | {rj['baseline']['median_held_out_error']:.2f} | "
                     f"{rj['final']['median_held_out_error']:.2f} | {', '.join(r.final_effects) or '-'} | "
                     f"[{rel}]({rel}) |")
    if j.get("battery_energy"):
        b = j["battery_energy"]
        lines += ["", f"Whole car (speed-driven replay, battery energy, the extended preset's plant parameters): "
                  f"median held-out error **{b['median_nominal']:.2f} %** (nominal) "
                  f"-> **{b['median_extended']:.2f} %**."]
    lines += [x for w in j["warnings"] for x in ("", f"**Warning:** {w}.")]
    lines += ["", f"Extended preset (every stage): `{prev}`", ""]
    (out / "report.md").write_text("\n".join(lines), encoding="utf-8")
    (out / "result.json").write_text(json.dumps(j, default=lambda o: None), encoding="utf-8")


def stages_summary(results: list[CalibrationResult]) -> str:
    """text_summary of every stage, then the staged result against the nominal preset."""
    if len(results) == 1:
        return text_summary(results[0])
    from .pipeline import stages_json

    j = stages_json(results)
    parts = [f"stage {k} ({r.target}):\n" + text_summary(r) for k, r in enumerate(results, 1)]
    parts.append(f"all stages ({', '.join(j['final']['effects']) or 'no finding'}): {j['target']} median held-out "
                 f"error {j['baseline']['median_held_out_error']:.2f} % (nominal preset) -> "
                 f"{j['final']['median_held_out_error']:.2f} %")
    if j.get("battery_energy"):
        b = j["battery_energy"]
        parts.append(f"whole car, speed-driven battery energy: median held-out error {b['median_nominal']:.2f} % "
                     f"(nominal preset) -> {b['median_extended']:.2f} % (extended preset)")
    parts += [f"warning: {w}" for w in j["warnings"] if not w.startswith("stage ")]
    return "\n\n".join(parts)


def text_summary(res: CalibrationResult) -> str:
    j = res.as_json()
    lines = [f"regen calibrate: {res.target} over {len(res.baseline_errors)} held-out drive(s); {res.split}",
             f"baseline median held-out error: {j['baseline']['median_held_out_error']:.2f} %"]
    if not res.findings:
        lines.append("no significant finding: no candidate extension cuts the held-out error significantly")
    for i, f in enumerate(res.findings, 1):
        ps = ", ".join(f"{p['name']} = {p['value']:.4g} [{p['ci'][0]:.4g}, {p['ci'][1]:.4g}]" for p in f.parameters)
        lines.append(f"{i}. {f.effect}: {ps}; {f.held_out_error_before:.2f} % -> {f.held_out_error_after:.2f} % "
                     f"cross-validated on the training drives (p = {f.p_value:.4f})")
    for p in res.not_separable:
        lines.append(f"not separable on this data: {p[0]} / {p[1]}")
    for u in res.unexplained:
        lines.append(f"unexplained: residual correlates with {u['signal']} (r = {u['peak_correlation']:+.2f})")
    med = j["final"]["median_held_out_error"]
    lines.append(f"final median held-out error: {med:.2f} %" if not math.isnan(med) else "final: -")
    lines += [f"warning: {w}" for w in res.warnings()]
    lines.append(f"report: {res.report}\nextended preset: {res.extended_preset}")
    return "\n".join(lines)
