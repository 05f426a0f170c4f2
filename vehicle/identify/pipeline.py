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
from .library import Effect, by_name, library_names
from .replay import DISC_TEMPERATURE, TORQUE_WHEEL, Drive, default_target, prepare_drives

MAX_EFFECTS = 3
REFINE_TOP = 3  # candidates refined further after the first nonlinear (secant) iteration
FEW_DRIVES = 6  # fewer training drives than this: findings are flagged tentative (the bootstrap over drives floors)
COLLINEAR = 0.9  # |correlation| of prediction changes above which two candidates are not separable
AT_BOUND = 1e-3  # a finding's parameter within this share of its range from a bound is reported as at it
_TARGET_SIGNALS = {"battery_energy": ("battery_current_a", "battery_voltage_v", "soc_percent", "displayed_soc_percent",
                                      "min_soc_percent", "max_soc_percent"),
                   "torque_wheel": TORQUE_WHEEL, "motor_power": ("motor_torque_nm",),
                   "disc_temperature": DISC_TEMPERATURE, "battery_voltage": ("battery_voltage_v",)}
_TARGET_SIGNALS["electric_energy"] = _TARGET_SIGNALS["battery_energy"] + ("motor_torque_nm",)  # an input there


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

    def warnings(self) -> list[str]:
        """Plain cautions about this result: a final model worse on the held-out drives than the nominal one
        (reported, never used to change the selection), too few training drives for the test over drives, or
        a finding's parameter at a bound of its range (the data push it further: a stand-in, not an estimate)."""
        out = []
        for f in self.findings:
            for p in f.parameters:
                lo, hi = p["bounds"]
                at = lo if p["value"] <= lo + AT_BOUND * (hi - lo) else hi if p["value"] >= hi - AT_BOUND * (hi - lo) \
                    else None
                if at is not None:
                    out.append(f"finding {f.effect}: {p['name']} = {p['value']:.4g} sits at its bound {at:g}: the "
                               "data push it beyond the library's range, so read it as a stand-in for something "
                               "the library lacks, not as an estimate")
        if len(self.drives) < FEW_DRIVES:
            out.append(f"only {len(self.drives)} training drives: the paired bootstrap over so few drives is "
                       "optimistic (its p reaches its floor whenever every drive improves); treat any finding as "
                       f"tentative and give at least {FEW_DRIVES}")
        b, f = _median_of(self.baseline_errors), _median_of(self.final_errors)
        if self.held_out_drives and self.findings and f > b + 0.01:
            out.append(f"the extended model is worse than the nominal one on the {len(self.held_out_drives)} held-out "
                       f"drives ({b:.2f} % -> {f:.2f} %): what the {len(self.drives)} training drives found does not "
                       "carry over; do not use the extended preset")
        return out

    def as_json(self) -> dict:
        return {
            "target": self.target, "split": self.split,
            "baseline": {"metric": self.metric, "per_drive": self.baseline_errors,
                         "median_held_out_error": _median_of(self.baseline_errors)},
            "findings": [f.as_dict() for f in self.findings],
            "unexplained": self.unexplained, "not_separable": self.not_separable,
            "final": {"effects": self.final_effects, "held_out_error": self.final_errors,
                      "median_held_out_error": _median_of(self.final_errors)},
            "candidates": self.candidates, "extended_preset": self.extended_preset, "report": self.report,
            "warnings": self.warnings(),
        }


def _median_abs(e: np.ndarray) -> float:
    return float(np.median(np.abs(e)))


def _median_of(errors: dict[str, float]) -> float:
    """Median |error| of per-drive errors (NaN for none)."""
    return _median_abs(np.array(list(errors.values()))) if errors else math.nan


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
              train: Sequence[str] | None = None, heating: str = "can", air_from_log: bool = True,
              ambient_from_log: bool = True, progress: bool = False,
              max_effects: int = MAX_EFFECTS, seed: int = 0) -> CalibrationResult:
    """Run the pipeline on measured logs with a nominal preset.

    Arguments:
        params: the nominal preset.
        logs: measured drives.
        target: one of vehicle.identify.replay.TARGETS (default by car: battery_energy or torque_wheel).
        candidates: "all" or library names.
        folds: k for k-fold by drive (None: leave one drive out up to 12 drives, else 8 folds).
        train: names of the training drives: selection by cross-validation on them only, the final model
            fitted on all of them and scored on the other (held-out) drives. None: every drive, cross-validated.
        air_from_log: each drive in the air its log's elevation and ambient temperature give (False: the
            preset's chassis.air_density_kg_m3 for every drive).
        ambient_from_log: each drive's plant in the mean ambient temperature its log measured
            (sim.ambient_temperature_c; False: the preset's). The start temperatures follow the log either way.
        seed: the analysis's own random seed (bootstrap, surrogates).
    """
    return calibrate_many(params, [logs], target=target, candidates=candidates, folds=folds, train=train,
                          heating=heating, air_from_log=air_from_log, ambient_from_log=ambient_from_log,
                          progress=progress, max_effects=max_effects, seed=seed)[0]


def calibrate_many(params: PlantParams, log_sets: Sequence[Sequence[MeasuredLog]], target: str | None = None,
                   candidates: str | Sequence[str] = "all", folds: int | None = None,
                   train: Sequence[str] | None = None, heating: str = "can", air_from_log: bool = True,
                   ambient_from_log: bool = True, progress: bool = False,
                   max_effects: int = MAX_EFFECTS, seed: int = 0) -> list[CalibrationResult]:
    """`calibrate` of several independent sets of logs (each set selected, fitted and scored on its own; the
    arguments as there, `train` naming drives of every set), with the screening runs of all sets batched into
    one plant run (the screening is most of a calibration's plant time when nothing is found)."""
    target = target or default_target(params)
    lib: list[Effect] = by_name(params, target, candidates if candidates == "all" else list(candidates))
    splits = [_split(prepare_drives(params, logs, target, heating=heating, air_from_log=air_from_log,
                                    ambient_from_log=ambient_from_log), train)
              for logs in log_sets]
    drives = [d for sel, _ in splits for d in sel]
    # ---- screening: every candidate linearised at its nominal value, one batched run for all sets
    empty = F.Model([], [])
    lins = F.linearise(params, drives, [empty.extend(e) for e in lib], progress=progress)
    out, a = [], 0
    for sel, test in splits:
        n = len(sel)
        part = [F.Linear(lin.model, lin.x0, lin.y0[a:a + n], lin.jac[a:a + n]) for lin in lins]
        a += n
        out.append(_select(params, sel, test, part, lib, target, folds, progress, max_effects, seed))
    return out


def stage_params(params: PlantParams, res: CalibrationResult) -> PlantParams:
    """The preset with a result's selected plant parameters set: the next stage's nominal model. Input and
    sensor effects are not preset parameters and do not carry over (the next target's library has its own)."""
    keys: dict[str, float] = {}
    m = res.final_model
    for e, th in zip(m.effects if m else [], m.thetas if m else [], strict=True):
        if e.preset_keys is not None:
            keys.update(e.preset_keys(th, params))
    return params.replace(**keys) if keys else params


def calibrate_stages(params: PlantParams, logs: Sequence[MeasuredLog], targets: Sequence[str],
                     candidates: str | Sequence[str] = "all", folds: int | None = None,
                     train: Sequence[str] | None = None, heating: str = "can", air_from_log: bool = True,
                     ambient_from_log: bool = True, progress: bool = False,
                     max_effects: int = MAX_EFFECTS, seed: int = 0) -> list[CalibrationResult]:
    """`calibrate` target by target, each stage starting from the model the stages before it extended.

    A drive's battery energy mixes the mechanical side (road load, mass, drivetrain) with the electric side
    (inverter, auxiliaries), and errors of the two can cancel in it; the motor's shaft power (from the
    logged torque) sees the mechanical side alone. ("motor_power", "battery_energy") therefore fits the road
    load on the shaft power first, then
    the electric side on the energy with that road load in place. An effect a stage judged is not a
    candidate later: not found, the signal that sees it alone has rejected it (on the energy it would stand
    in for a confounded one, e.g. the drivetrain's efficiency for the inverter's); found, a plant effect is
    set in the next stage's preset. A found input effect (not a preset parameter) stays a candidate. The last
    result's `extra["nominal_errors"]` holds the nominal preset's per-drive errors on the last target
    (held-out drives, or every drive when none is held out), and for a battery-electric car
    `extra["battery_energy"]` the speed-driven battery energy errors of the nominal and the extended preset
    (its plant parameters) on those drives, so the stages' gain is measured against the preset itself.

    Arguments: as `calibrate`; targets: TARGETS in the order to fit; candidates: "all" or names, each used
    at the stages whose library has it.
    """
    if not targets:
        raise ValueError("targets: expected at least one target")
    named = None if candidates == "all" else list(candidates)
    if named is not None:
        known = {n for t in targets for n in library_names(params, t)}
        unknown = sorted(set(named) - known)
        if unknown:
            raise ValueError(f"candidates {unknown} are in no library of targets {list(targets)}; known: "
                             f"{sorted(known)}")
    results: list[CalibrationResult] = []
    p, excluded = params, set()
    for t in targets:
        names = [n for n in library_names(p, t) if n not in excluded and (named is None or n in named)]
        if not names:
            raise ValueError(f"target {t!r}: no candidate left (judged at earlier stages: {sorted(excluded)})")
        res = calibrate(p, logs, target=t, candidates=names, folds=folds, train=train, heating=heating,
                        air_from_log=air_from_log, ambient_from_log=ambient_from_log,
                        progress=progress, max_effects=max_effects, seed=seed)
        res.extra["stage_params"] = p
        results.append(res)
        carried = {e.name for e in res.final_model.effects if e.preset_keys is not None}
        excluded |= (set(names) - set(res.final_effects)) | carried
        p = stage_params(p, res)
    if len(targets) > 1:
        last = results[-1]
        scored = set(last.baseline_errors)
        last.extra["nominal_errors"] = _scores(params, logs, last.target, heating, scored, progress, air_from_log,
                                                ambient_from_log)
        if params.propulsion_kind == "motor":  # the whole car, speed-driven: what a user's replay will see
            nominal = last.extra["nominal_errors"] if last.target == "battery_energy" else \
                _scores(params, logs, "battery_energy", heating, scored, progress, air_from_log, ambient_from_log)
            extended = _scores(p, logs, "battery_energy", heating, scored, progress, air_from_log, ambient_from_log)
            last.extra["battery_energy"] = {"nominal": nominal, "extended": extended}
    return results


def _scores(params: PlantParams, logs: Sequence[MeasuredLog], target: str, heating: str, names: set[str],
            progress: bool, air_from_log: bool = True,
            ambient_from_log: bool = True) -> dict[str, float]:
    """Per-drive errors of a preset on a target (no fit), over the drives named."""
    drives = [d for d in prepare_drives(params, logs, target, heating=heating, air_from_log=air_from_log,
                                        ambient_from_log=ambient_from_log)
              if d.name in names]
    preds = F.run_envs(params, drives, [F.EnvSpec.of(i) for i in range(len(drives))], progress=progress)
    return {d.name: float(F.drive_errors([d], [pr.target])[0]) for d, pr in zip(drives, preds, strict=True)}


def stages_json(results: Sequence[CalibrationResult]) -> dict:
    """The `regen calibrate --json` object of staged results: every stage's own object under `stages`; the
    top level as for one stage, with `baseline` the nominal preset's error on the last target, `findings`
    every stage's (each with its `target`), `final` the last stage's (all stages' effects in place)."""
    if len(results) == 1:
        return results[0].as_json()
    last = results[-1].as_json()
    nominal = results[-1].extra["nominal_errors"]
    findings = [dict(f, target=r.target) for r in results for f in r.as_json()["findings"]]
    effects = [f["effect"] for f in findings]
    whole = _whole_car(results[-1])
    cautions = [f"stage {k} ({r.target}): {w}" for k, r in enumerate(results, 1) for w in r.warnings()]
    if whole is not None and effects and whole["median_extended"] > whole["median_nominal"] + 0.01:
        cautions.append(f"the extended preset predicts the whole car's battery energy worse than the nominal one "
                        f"({whole['median_nominal']:.2f} % -> {whole['median_extended']:.2f} % held out)")
    return {"target": results[-1].target, "targets": [r.target for r in results], "split": last["split"],
            "baseline": {"metric": results[-1].metric, "per_drive": nominal,
                         "median_held_out_error": _median_abs(np.array(list(nominal.values())))},
            "findings": findings, "unexplained": last["unexplained"],
            "not_separable": [p for r in results for p in r.not_separable],
            "final": dict(last["final"], effects=effects),
            "stages": [r.as_json() for r in results], "extended_preset": last["extended_preset"],
            "report": last["report"], "battery_energy": whole, "warnings": cautions}


def _whole_car(last: CalibrationResult) -> dict | None:
    """The nominal and the extended preset's battery energy errors, speed-driven (a BEV's staged result)."""
    be = last.extra.get("battery_energy")
    if be is None:
        return None
    return {"metric": _metric("battery_energy") + "; the extended preset's plant parameters only",
            "per_drive_nominal": be["nominal"], "per_drive_extended": be["extended"],
            "median_nominal": _median_of(be["nominal"]), "median_extended": _median_of(be["extended"])}


def _split(all_drives: list[Drive], train: Sequence[str] | None) -> tuple[list[Drive], list[Drive]]:
    """(selection drives, held-out drives) of one set."""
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
    return sel, test


def _select(params: PlantParams, sel: list[Drive], test: list[Drive], lins: list[F.Linear], lib: list[Effect],
            target: str, folds: int | None, progress: bool, max_effects: int, seed: int) -> CalibrationResult:
    """Everything after the screening run, for one set: diagnosis, fits, selection, verification."""
    k = folds if folds is not None else (None if len(sel) <= 12 else 8)
    fl = F.folds_of(len(sel), k)
    empty = F.Model([], [])
    alpha_n = len(lib)
    base_y = [lins[0].y0[i] for i in range(len(sel))]  # nominal prediction (every model's reference)
    base_err = F.drive_errors(sel, base_y)
    base_res = [y - d.measured for y, d in zip(base_y, sel, strict=True)]
    excl = _TARGET_SIGNALS[target]
    diag_before = dg.diagnose(base_res, sel, seed=seed)
    corr_before = [c for c in diag_before["correlations"] if c["signal"] not in excl]
    screen = list(lins)  # the screening linearisations (at the nominal model), kept for forward selection
    cvs = [F.cross_validate(lin, sel, fl) for lin in lins]
    # refit the promising ones nonlinearly (secant quasi-Newton on the plant, batched)
    refine = [j for j in range(len(lib)) if cvs[j].score < float(np.mean(np.abs(base_err)))]
    _gauss_newton(params, sel, lins, cvs, refine, fl, progress)
    pvals = [F.paired_bootstrap_p(base_err, cv.errors, seed=seed) for cv in cvs]
    cand_rows = [{"effect": e.name, "held_out_error": _median_abs(cv.errors), "mean_held_out_error": cv.score,
                  "p_value": p, "parameters": _params_out(cv, len(sel))}
                 for e, cv, p in zip(lib, cvs, pvals, strict=True)]

    def significant(before: np.ndarray, cv: F.CVResult, p: float, n_tests: int) -> bool:
        b = float(np.mean(np.abs(before)))
        return (p < F.ALPHA / max(n_tests, 1) and cv.score <= (1.0 - F.MIN_RELATIVE_GAIN) * b
                and b - cv.score >= F.MIN_GAIN_POINTS_BY_TARGET.get(target, F.MIN_GAIN_POINTS))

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
        # not separable: another significant candidate whose fitted change the data sees alike (signatures on
        # the training drives) and against which the pick would not itself be a finding
        sig_pick = F.signature(lins[pick], cvs[pick].x_all, sel, base_y)
        for j in sig_idx:
            if j == pick:
                continue
            cos = F.cosine(sig_pick, F.signature(lins[j], cvs[j].x_all, sel, base_y))
            p_apart = F.paired_bootstrap_p(cvs[j].errors, cvs[pick].errors, seed=seed)
            if cos > COLLINEAR and not significant(cvs[j].errors, cvs[pick], p_apart, 1):
                not_sep.append([lib[pick].name, lib[j].name])
        current_cv = cvs[pick]
        findings.append(Finding(lib[pick].name, list(lib[pick].signals), _params_out(cvs[pick], len(sel)),
                                _median_abs(base_err), _median_abs(cvs[pick].errors),
                                _gain(base_err, cvs[pick].errors), pvals[pick],
                                _evidence(lins[pick], sel, base_res, corr_before)))
        current_err = cvs[pick].errors
        used, current_lin, last_step = {pick}, lins[pick], [0]
    elif len(lib) >= 2 and max_effects >= 2:
        # ---- no single finding: two effects whose errors cancel in the data show only together
        pair = _pair_start(params, sel, screen, lib, base_err, fl, progress, seed, significant)
        if pair is not None:
            (a, b), current_cv, current_lin, p_pair = pair
            params_out = _params_out(current_cv, len(sel))
            for j, other in ((a, b), (b, a)):
                findings.append(Finding(
                    lib[j].name, list(lib[j].signals), [q for q in params_out if q["effect"] == lib[j].name],
                    _median_abs(base_err), _median_abs(current_cv.errors), _gain(base_err, current_cv.errors),
                    p_pair, f"found as a pair with {lib[other].name}: neither alone is a finding (screening p "
                            f"{pvals[j]:.3f} and {pvals[other]:.3f}), together p = {p_pair:.4f}; "
                            + _evidence(current_lin, sel, base_res, corr_before)))
            current_err, used, last_step = current_cv.errors, {a, b}, [0, 1]
    if current_cv is not None:
        pool = [j for j in range(len(lib)) if j not in used
                and lib[j].name not in {n for pair in not_sep for n in pair}]
        # ---- forward selection: a score step on the current model's linearisation stacked with each remaining
        # candidate's screening columns (no plant run), then the two best confirmed on the plant
        while len(findings) < max_effects and pool:
            acvs = [F.cross_validate(F.stack(current_lin, screen[j]), sel, fl) for j in pool]
            ap = [F.paired_bootstrap_p(current_err, cv.errors, seed=seed) for cv in acvs]
            cand = sorted([i for i in range(len(pool)) if significant(current_err, acvs[i], ap[i], len(pool))],
                          key=lambda i: acvs[i].score)[:2]
            if not cand:
                break
            flins = F.linearise(params, sel, [acvs[i].model for i in cand], progress=progress)
            fcvs = [F.cross_validate(lin, sel, fl) for lin in flins]
            _gauss_newton(params, sel, flins, fcvs, range(len(cand)), fl, progress)
            fp = [F.paired_bootstrap_p(current_err, cv.errors, seed=seed) for cv in fcvs]
            ok = [c for c in range(len(cand)) if significant(current_err, fcvs[c], fp[c], len(pool))]
            if not ok:
                break
            c = min(ok, key=lambda c: fcvs[c].score)
            j = pool[cand[c]]
            n_prev = len(current_cv.x_all)
            findings.append(Finding(lib[j].name, list(lib[j].signals), _params_out(fcvs[c], len(sel), start=n_prev),
                                    _median_abs(current_err), _median_abs(fcvs[c].errors),
                                    _gain(current_err, fcvs[c].errors), fp[c],
                                    _evidence(flins[c], sel, [F.predicted(current_lin, current_cv.x_all, q)
                                                              - d.measured for q, d in enumerate(sel)], corr_before)))
            current_cv, current_err, current_lin = fcvs[c], fcvs[c].errors, flins[c]
            last_step = [len(findings) - 1]
            pool = [q for q in pool if q != j]

    # ---- final model: a plain plant run of every held-out drive at its fold's parameters
    final_model = current_cv.model if current_cv is not None else empty
    if current_cv is not None:
        sel_err = F.verify(params, sel, current_cv, fl, progress=progress)
        for f in (findings[i] for i in last_step):  # the step that made the final model (a pair: both)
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


def _pair_start(params: PlantParams, sel: list[Drive], screen: list[F.Linear], lib: list[Effect],
                base_err: np.ndarray, fl: list[np.ndarray], progress: bool, seed: int, significant):
    """Every pair of candidates scored on their stacked screening linearisations (no plant run); the two best
    that are findings (Bonferroni over the pairs) confirmed by a joint linearisation and the nonlinear refit.
    Returns ((a, b), cv, linear model, p) of the better confirmed pair, or None."""
    pairs = [(a, b) for a in range(len(lib)) for b in range(a + 1, len(lib))]
    n = len(pairs)
    pcv = [F.cross_validate(F.stack(screen[a], screen[b]), sel, fl) for a, b in pairs]
    pp = [F.paired_bootstrap_p(base_err, cv.errors, seed=seed) for cv in pcv]
    cand = sorted([i for i in range(n) if significant(base_err, pcv[i], pp[i], n)], key=lambda i: pcv[i].score)[:2]
    if not cand:
        return None
    flins = F.linearise(params, sel, [pcv[i].model for i in cand], progress=progress)
    fcvs = [F.cross_validate(lin, sel, fl) for lin in flins]
    _gauss_newton(params, sel, flins, fcvs, range(len(cand)), fl, progress)
    fp = [F.paired_bootstrap_p(base_err, cv.errors, seed=seed) for cv in fcvs]
    ok = [c for c in range(len(cand)) if significant(base_err, fcvs[c], fp[c], n)]
    if not ok:
        return None
    c = min(ok, key=lambda c: fcvs[c].score)
    return pairs[cand[c]], fcvs[c], flins[c], fp[c]


def _gauss_newton(params: PlantParams, drives: Sequence[Drive], lins: list[F.Linear], cvs: list[F.CVResult],
                  idx: Sequence[int], folds: list[np.ndarray], progress: bool, keep: int = REFINE_TOP) -> None:
    """Nonlinear bounded least squares for candidates idx, in place (a secant quasi-Newton method): each
    candidate whose all-drive fit left its linearisation point by more than a finite-difference step is run
    by the plant there (one batched run per iteration, one env per drive and candidate) and its linear model
    updated through both points (fit.secant_update); it moves to the new point when the plant's own cost falls
    there, else stays and keeps the updated slope, and is cross-validated again. After the first iteration
    only the `keep` best (held-out error) go on. Sensor-only candidates take the same steps (their plant
    envs are the nominal ones): a gain and offset are exact at once, a delay is not linear in its value (a
    0.24 s torque-wheel delay, linearised at zero, fitted 0.14 s)."""
    active = [j for j in idx if F.moved(lins[j], cvs[j].x_all)]
    cost = {j: F.cost(lins[j], lins[j].x0, drives) for j in active}
    for it in range(F.GN_ITERATIONS):
        if not active:
            break
        new = F.secant_update(params, drives, [lins[j] for j in active], [cvs[j].x_all for j in active],
                              progress=progress)
        for j, (at_new, at_old) in zip(active, new, strict=True):
            c = F.cost(at_new, at_new.x0, drives)
            if c < cost[j]:
                lins[j], cost[j] = at_new, c
            else:
                lins[j] = at_old
            cvs[j] = F.cross_validate(lins[j], drives, folds)
        active = [j for j in active if F.moved(lins[j], cvs[j].x_all)]
        if it == 0:
            active = sorted(active, key=lambda j: cvs[j].score)[:keep]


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
    metrics = {"battery_energy": "per-drive battery energy error, percent of the measured energy (predicted - "
                                 "measured)",
               "motor_power": "per-drive error of the motor's net shaft work (driving less regenerating, phases "
                               "by the measured power's sign), percent of the measured gross work",
               "electric_energy": "per-drive battery energy error with the motor at the logged torque and speed "
                                  "(the electric side alone), percent of the measured energy",
               "torque_wheel": "per-drive RMS torque-wheel torque error while braking, percent of the RMS measured "
                               "torque",
               "disc_temperature": "per-drive RMS error of the disc temperatures' rise above ambient, percent of the "
                                   "RMS measured rise",
               "battery_voltage": "per-drive RMS error of the battery terminal voltage (the battery alone, driven by "
                                  "the logged power at the logged pack temperature), percent of the RMS measured "
                                  "voltage"}
    return metrics[target]
