"""The calibration pipeline: replay, diagnose, explain, fit and select, report (vehicle.identify)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from vehicle.logs import MeasuredLog
from vehicle.params import PlantParams

from . import diagnose as dg
from . import fit as F
from .library import Effect, by_name
from .replay import TORQUE_WHEEL, Drive, default_target, prepare_drives

MAX_EFFECTS = 3
REFINE_TOP = 4  # candidates re-linearised at their fit (one Gauss-Newton step)
SCREEN_P = 0.2  # candidates with a screening p-value below this are tried in forward selection
COLLINEAR = 0.9  # |correlation| of prediction changes above which two candidates are not separable
_TARGET_SIGNALS = {"battery_energy": ("battery_current_a", "battery_voltage_v", "soc_percent", "displayed_soc_percent",
                                      "min_soc_percent", "max_soc_percent"),
                   "torque_wheel": TORQUE_WHEEL}


@dataclass
class Finding:
    effect: str
    signals: list[str]
    parameters: list[dict]
    held_out_error_before: float
    held_out_error_after: float
    gain_percent: float
    p_value: float
    evidence: str

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class CalibrationResult:
    """What `calibrate` found; `as_json()` gives the `regen calibrate --json` object."""

    target: str
    metric: str
    drives: list[str]
    held_out_drives: list[str]
    baseline_errors: dict[str, float]
    findings: list[Finding]
    unexplained: list[dict]
    not_separable: list[list[str]]
    final_effects: list[str]
    final_errors: dict[str, float]
    final_model: F.Model | None
    diagnosis_before: dict
    diagnosis_after: dict
    candidates: list[dict]
    split: str
    extended_preset: str | None = None
    report: str | None = None
    extra: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        med = lambda d: float(np.median(np.abs(list(d.values())))) if d else math.nan  # noqa: E731
        return {
            "target": self.target, "split": self.split,
            "baseline": {"metric": self.metric, "per_drive": self.baseline_errors,
                         "median_held_out_error": med(self.baseline_errors)},
            "findings": [f.as_dict() for f in self.findings],
            "unexplained": self.unexplained, "not_separable": self.not_separable,
            "final": {"effects": self.final_effects, "held_out_error": self.final_errors,
                      "median_held_out_error": med(self.final_errors)},
            "candidates": self.candidates, "extended_preset": self.extended_preset, "report": self.report,
        }


def _median_abs(e: np.ndarray) -> float:
    return float(np.median(np.abs(e)))


def _params_out(cv: F.CVResult, n_drives: int, start: int = 0) -> list[dict]:
    cis = cv.ci(n_drives)
    out, j = [], 0
    for e in cv.model.effects:
        for p in e.params:
            if j >= start:
                out.append({"effect": e.name, "name": p.name, "value": float(cv.x_all[j]), "nominal": p.nominal,
                            "ci": [cis[j][0], cis[j][1]], "bounds": [p.lo, p.hi]})
            j += 1
    return out


def _evidence(lin: F.Linear, drives: Sequence[Drive], base_res: list[np.ndarray], corr: list[dict]) -> str:
    """One sentence: how the effect's signature matches the nominal residual, and the top residual feature."""
    sig = np.concatenate([lin.jac[i][:, -1] for i in range(len(drives))])
    r = np.concatenate(base_res)
    c = float(np.corrcoef(sig, r)[0, 1]) if np.std(sig) > 0 and np.std(r) > 0 else 0.0
    top = next(iter(corr), None)
    extra = (f"; the residual's strongest correlation is with {top['signal']} (r = {top['peak_correlation']:+.2f}, "
             f"surrogate p = {top['p_value']:.3f})") if top else ""
    return (f"the nominal residual follows this effect's predicted change (r = {c:+.2f} over {len(drives)} drives)"
            f"{extra}")


def calibrate(params: PlantParams, logs: Sequence[MeasuredLog], target: str | None = None,
              candidates: str | Sequence[str] = "all", folds: int | None = None,
              train: Sequence[str] | None = None, heating: str = "can", progress: bool = False,
              max_effects: int = MAX_EFFECTS, seed: int = 0) -> CalibrationResult:
    """Run the pipeline on measured logs with a nominal preset.

    Arguments:
        params: the nominal preset.
        logs: measured drives.
        target: "battery_energy" or "torque_wheel" (default by car).
        candidates: "all" or library names.
        folds: k for k-fold by drive (None: leave one drive out up to 12 drives, else 8 folds).
        train: names of the training drives: selection by cross-validation on them only, the final model
            fitted on all of them and scored on the other (held-out) drives. None: every drive, cross-validated.
        seed: the analysis's own random seed (bootstrap, surrogates).
    """
    target = target or default_target(params)
    all_drives = prepare_drives(params, logs, target, heating=heating)
    if train is not None:
        names = [d.name for d in all_drives]
        unknown = sorted(set(train) - set(names))
        if unknown:
            raise ValueError(f"train: drive(s) {unknown} not among the logs {names}")
        sel = [d for d in all_drives if d.name in set(train)]
        test = [d for d in all_drives if d.name not in set(train)]
        if len(sel) < 3 or not test:
            raise ValueError(f"train: {len(sel)} training and {len(test)} held-out drives; expected >= 3 and >= 1")
    else:
        sel, test = all_drives, []
    if len(sel) < 3:
        raise ValueError(f"calibrate: {len(sel)} drive(s); cross-validation by drive needs at least 3")
    k = folds if folds is not None else (None if len(sel) <= 12 else 8)
    fl = F.folds_of(len(sel), k)
    lib: list[Effect] = by_name(params, target, candidates if candidates == "all" else list(candidates))
    empty = F.Model([], [])
    alpha_n = len(lib)

    # ---- screening: every candidate linearised at its nominal value, one batched run
    lins = F.linearise(params, sel, [empty.extend(e) for e in lib], progress=progress)
    base_y = [lins[0].y0[i] for i in range(len(sel))]  # nominal prediction (every model's reference)
    base_err = F.drive_errors(sel, base_y)
    base_res = [y - d.measured for y, d in zip(base_y, sel, strict=True)]
    excl = _TARGET_SIGNALS[target]
    diag_before = dg.diagnose(base_res, sel, seed=seed)
    corr_before = [c for c in diag_before["correlations"] if c["signal"] not in excl]
    cvs = [F.cross_validate(lin, sel, fl) for lin in lins]
    # refine the promising ones: re-linearise at the all-drive fit (one Gauss-Newton step)
    order = sorted(range(len(lib)), key=lambda j: cvs[j].score)
    refine = [j for j in order[:REFINE_TOP] if cvs[j].score < float(np.mean(np.abs(base_err)))]
    if refine:
        relin = F.linearise(params, sel, [cvs[j].model for j in refine], progress=progress)
        for j, lin in zip(refine, relin, strict=True):
            lins[j] = lin
            cvs[j] = F.cross_validate(lin, sel, fl)
    pvals = [F.paired_bootstrap_p(base_err, cv.errors, seed=seed) for cv in cvs]
    cand_rows = [{"effect": e.name, "held_out_error": _median_abs(cv.errors), "mean_held_out_error": cv.score,
                  "p_value": p, "parameters": _params_out(cv, len(sel))}
                 for e, cv, p in zip(lib, cvs, pvals, strict=True)]

    def significant(before: np.ndarray, cv: F.CVResult, p: float, n_tests: int) -> bool:
        b = float(np.mean(np.abs(before)))
        return p < F.ALPHA / max(n_tests, 1) and cv.score <= (1.0 - F.MIN_RELATIVE_GAIN) * b

    findings: list[Finding] = []
    not_sep: list[list[str]] = []
    sig_idx = [j for j in range(len(lib)) if significant(base_err, cvs[j], pvals[j], alpha_n)]
    current_cv: F.CVResult | None = None
    current_err = base_err
    if sig_idx:
        best = min(sig_idx, key=lambda j: cvs[j].score)
        thr = cvs[best].score + cvs[best].se
        within = [j for j in sig_idx if cvs[j].score <= thr]
        pick = min(within, key=lambda j: (len(lib[j].params), cvs[j].score))  # one-standard-error rule
        for j in within:
            if j != pick and F.collinearity(lins[pick], lins[j], sel) > COLLINEAR:
                not_sep.append([lib[pick].name, lib[j].name])
        current_cv = cvs[pick]
        findings.append(Finding(lib[pick].name, list(lib[pick].signals), _params_out(cvs[pick], len(sel)),
                                _median_abs(base_err), _median_abs(cvs[pick].errors),
                                _gain(base_err, cvs[pick].errors), pvals[pick],
                                _evidence(lins[pick], sel, base_res, corr_before)))
        current_err = cvs[pick].errors
        used = {pick}
        pool = [j for j in range(len(lib)) if pvals[j] < SCREEN_P and j not in used
                and lib[j].name not in {n for pair in not_sep for n in pair}]
        # ---- forward selection
        while len(findings) < max_effects and pool:
            models = [current_cv.model.extend(lib[j]) for j in pool]
            flins = F.linearise(params, sel, models, progress=progress)
            fcvs = [F.cross_validate(lin, sel, fl) for lin in flins]
            fp = [F.paired_bootstrap_p(current_err, cv.errors, seed=seed) for cv in fcvs]
            ok = [i for i in range(len(pool)) if significant(current_err, fcvs[i], fp[i], len(pool))]
            if not ok:
                break
            i = min(ok, key=lambda i: fcvs[i].score)
            j = pool[i]
            n_prev = len(current_cv.x_all)
            findings.append(Finding(lib[j].name, list(lib[j].signals), _params_out(fcvs[i], len(sel), start=n_prev),
                                    _median_abs(current_err), _median_abs(fcvs[i].errors),
                                    _gain(current_err, fcvs[i].errors), fp[i],
                                    _evidence(flins[i], sel, [predicted - d.measured for predicted, d in zip(
                                        [F.predicted(flins[i], flins[i].x0, q) for q in range(len(sel))], sel,
                                        strict=True)], corr_before)))
            current_cv, current_err = fcvs[i], fcvs[i].errors
            pool = [q for q in pool if q != j]

    # ---- final model: a plain plant run of every held-out drive at its fold's parameters
    final_model = current_cv.model if current_cv is not None else empty
    if current_cv is not None:
        sel_err = F.verify(params, sel, current_cv, fl, progress=progress)
        for f in findings[-1:]:
            f.held_out_error_after = _median_abs(sel_err)
            f.gain_percent = (100.0 * (f.held_out_error_before - f.held_out_error_after)
                              / max(f.held_out_error_before, 1e-12))
    else:
        sel_err = base_err
    res_after, y_after = _residuals(params, sel, final_model, current_cv, fl, progress)
    if res_after is None:
        res_after, y_after = base_res, base_y
    diag_after = dg.diagnose(res_after, sel, seed=seed + 1)
    unexplained = [c for c in diag_after["correlations"] if c["signal"] not in excl
                   and c["p_value"] < F.ALPHA / max(len(diag_after["correlations"]), 1) * 5
                   and abs(c["peak_correlation"]) > 0.1]
    baseline = dict(zip([d.name for d in sel], base_err.tolist(), strict=True))
    final = dict(zip([d.name for d in sel], sel_err.tolist(), strict=True))
    how = "leave-one-drive-out" if k is None or k >= len(sel) else f"{k}-fold"
    split = f"cross-validated by drive over {len(sel)} drives ({how})"
    if test:
        tb = F.run_envs(params, test, [F.EnvSpec.of(i) for i in range(len(test))], progress=progress)
        baseline = {d.name: F.drive_errors([d], [p.target])[0] for d, p in zip(test, tb, strict=True)}
        final = dict(baseline)
        if current_cv is not None:
            specs = [F._spec(final_model, d, i, params) for i, d in enumerate(test)]
            tp = F.run_envs(params, test, specs, progress=progress)
            final = {d.name: F.drive_errors([d], [_sensors(final_model, d, p)])[0]
                     for d, p in zip(test, tp, strict=True)}
        split = (f"selection cross-validated on {len(sel)} training drives, final model fitted on them and scored "
                 f"on {len(test)} held-out drives")
    return CalibrationResult(
        target=target, metric=_metric(target), drives=[d.name for d in sel], held_out_drives=[d.name for d in test],
        baseline_errors=baseline, findings=findings,
        unexplained=[{"signal": c["signal"], "peak_correlation": c["peak_correlation"], "lag_windows": c["lag_windows"],
                      "p_value": c["p_value"], "residual": target} for c in unexplained],
        not_separable=not_sep, final_effects=[f.effect for f in findings], final_errors=final,
        final_model=final_model, diagnosis_before=diag_before, diagnosis_after=diag_after, candidates=cand_rows,
        split=split, extra={"sel_drives": sel, "test_drives": test, "base_y": base_y, "final_y": y_after,
                            "base_err": base_err, "sel_err": sel_err})


def _sensors(model: F.Model, d: Drive, pr) -> np.ndarray:
    from .library import apply_sensors

    return apply_sensors(model.effects, model.thetas, d, pr, pr.target)


def _residuals(params, sel, model, cv, fl, progress):
    """Residuals of the final model on the selection drives (at the all-drive fit), for the after-diagnosis."""
    if cv is None:
        return None, None
    specs = [F._spec(model, d, i, params) for i, d in enumerate(sel)]
    preds = F.run_envs(params, sel, specs, progress=progress)
    ys = [_sensors(model, d, p) for d, p in zip(sel, preds, strict=True)]
    return [y - d.measured for y, d in zip(ys, sel, strict=True)], ys


def _gain(before: np.ndarray, after: np.ndarray) -> float:
    b, a = _median_abs(before), _median_abs(after)
    return 100.0 * (b - a) / max(b, 1e-12)


def _metric(target: str) -> str:
    return ("per-drive battery energy error, percent of the measured energy (predicted - measured)"
            if target == "battery_energy" else
            "per-drive RMS torque-wheel torque error while braking, percent of the RMS measured torque")
