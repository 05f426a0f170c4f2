"""Fit and select: bounded least squares, cross-validation by drive, the one-standard-error rule, paired
bootstrap over drives, forward selection, not-separable flags and confidence intervals.

The plant is the expensive part, so a model's predictions are linearised around a reference parameter
vector: one batched plant run holds, for every drive, the reference env and one env per perturbed plant or
input parameter of every candidate (finite differences; sensor transforms are differentiated on the
prediction, no run). `scipy.optimize.lsq_linear` (bounded least squares, trust-region reflective) fits each
candidate and fold on that model at no plant cost; a second run re-linearises the promising candidates at
their fitted values (one Gauss-Newton step), and the selected model's held-out errors are finally checked
by a plain (not linearised) plant run of every held-out drive at its fold's parameters.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from vehicle.params import PlantParams

from .library import Effect, apply_sensors, env_values
from .replay import ENERGY_TARGETS, INPUT_NOMINAL, Drive, EnvSpec, drive_total, run_envs

FD_FRACTION = 0.05  # finite-difference step: this share of a parameter's bound range
BOOTSTRAP_SAMPLES = 4000
ALPHA = 0.05
MIN_RELATIVE_GAIN = 0.10  # a finding must cut the mean held-out error by at least this share
MIN_GAIN_POINTS = 0.25  # ... and by at least this many percentage points (battery energy; see docs/calibration.md)
# per target where its error's floor differs: the terminal voltage's RMS error on effect-free drives is ~0.01 %
# (0.04 V of 380 V; tests/test_identify_battery.py), 0.05 points is 0.19 V, twice the i3 logs' 0.1 V resolution
MIN_GAIN_POINTS_BY_TARGET = {"battery_voltage": 0.05}
GN_ITERATIONS = 5  # nonlinear (secant) iterations of a candidate at most, while its fit moves by more than
STEP_TOL = 0.01  # this share of its bound range


@dataclass
class Model:
    """Effects with their parameter vectors (one array per effect)."""

    effects: list[Effect]
    thetas: list[np.ndarray]

    @property
    def names(self) -> list[str]:
        return [e.name for e in self.effects]

    def flat(self) -> np.ndarray:
        return np.concatenate(self.thetas) if self.thetas else np.zeros(0)

    def with_flat(self, x: np.ndarray) -> Model:
        out, i = [], 0
        for e in self.effects:
            out.append(np.asarray(x[i:i + len(e.params)], dtype=float))
            i += len(e.params)
        return Model(list(self.effects), out)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.effects:
            return np.zeros(0), np.zeros(0)
        lo = np.concatenate([e.bounds[0] for e in self.effects])
        hi = np.concatenate([e.bounds[1] for e in self.effects])
        return lo, hi

    def extend(self, e: Effect) -> Model:
        return Model(self.effects + [e], self.thetas + [e.theta0])


@dataclass
class Linear:
    """A model linearised over all drives: y_d(x) ~ y0_d + J_d (x - x0)."""

    model: Model
    x0: np.ndarray
    y0: list[np.ndarray]
    jac: list[np.ndarray]
    _rows: dict = field(default_factory=dict, repr=False, compare=False)  # drive -> its weighted fit rows

    def rows(self, drives: Sequence[Drive], i: int) -> tuple[np.ndarray, np.ndarray]:
        """Drive i's rows of the weighted linear least squares (Jacobian rows and residual at x0), kept: every
        fold's fit of this model stacks the same rows."""
        if i not in self._rows:
            d = drives[i]
            m = d.counted
            w = 1.0 / (_scale(d) * math.sqrt(max(int(m.sum()), 1)))
            y = self.y0[i]
            jr, rr = [self.jac[i][m] * w], [(y[m] - d.measured[m]) * w]
            tot = drive_total(d)
            if tot is not None:
                w_tot, ref, norm = tot
                jr.append((w_tot @ self.jac[i]) / norm)
                rr.append((w_tot @ y - ref) / norm)
            self._rows[i] = (np.vstack(jr), np.concatenate(rr))
        return self._rows[i]


def _spec(model: Model, d: Drive, di: int, params: PlantParams) -> EnvSpec:
    """The env of a model on a drive; keys at their preset (or no-transform) value are left out, so every
    model at its nominal point is one env, and so is a model extended by an effect at its nominal value."""
    vals = env_values(model.effects, model.thetas, d, params)
    keep = {k: v for k, v in vals.items()
            if v != (INPUT_NOMINAL[k] if k in INPUT_NOMINAL else _nominal(params, k))}
    if d.heating_w is None or not np.any(d.heating_w):
        keep.pop("input.heating_gain", None)  # no logged heating: the gain changes nothing (one env less)
    if d.grade_relief is None:
        keep.pop("input.grade_relief", None)  # no accelerometer: no relief to weigh
    return EnvSpec.of(di, keep)


def _nominal(params: PlantParams, key: str) -> float:
    sec, name = key.split(".", 1)
    return float(np.mean(getattr(getattr(params, sec), name)))


def _fd_steps(model: Model) -> np.ndarray:
    lo, hi = model.bounds()
    return FD_FRACTION * (hi - lo)


def linearise(params: PlantParams, drives: Sequence[Drive], models: Sequence[Model], progress: bool = False,
              physics_dt_s: float | None = None) -> list[Linear]:
    """Linearise every model over every drive with one batched plant run (identical envs run once)."""
    specs: dict[EnvSpec, int] = {}
    plan = []  # per model, per drive: (ref spec, [(param index, spec or None, step)])
    for m in models:
        x0 = m.flat()
        h = _fd_steps(m)
        lo, hi = m.bounds()
        kinds = [e.kind for e in m.effects for _ in e.params]
        probes = [p.probe if p.probe is not None and x == p.nominal else None
                  for p, x in zip([p for e in m.effects for p in e.params], x0, strict=True)]
        per_drive = []
        for di, d in enumerate(drives):
            ref = _spec(m, d, di, params)
            specs.setdefault(ref, len(specs))
            cols = []
            for j in range(len(x0)):
                step = h[j] if x0[j] + h[j] <= hi[j] else -h[j]
                if probes[j] is not None:  # a limit at its nominal value: the secant to its probe point
                    step = probes[j] - x0[j]
                if kinds[j] == "sensor":
                    cols.append((j, None, step))
                    continue
                x = x0.copy()
                x[j] += step
                s = _spec(m.with_flat(x), d, di, params)
                specs.setdefault(s, len(specs))
                cols.append((j, s, step))
            per_drive.append((ref, cols))
        plan.append(per_drive)
    order = sorted(specs, key=specs.get)
    preds = run_envs(params, drives, order, progress=progress, physics_dt_s=physics_dt_s)
    by_spec = dict(zip(order, preds, strict=True))
    out = []
    for m, per_drive in zip(models, plan, strict=True):
        x0 = m.flat()
        y0s, jacs = [], []
        for di, (ref, cols) in enumerate(per_drive):
            d = drives[di]
            pr = by_spec[ref]
            y0 = apply_sensors(m.effects, m.thetas, d, pr, pr.target)
            jac = np.zeros((y0.shape[0], len(x0)))
            for j, s, step in cols:
                x = x0.copy()
                x[j] += step
                mx = m.with_flat(x)
                pj = pr if s is None else by_spec[s]
                jac[:, j] = (apply_sensors(mx.effects, mx.thetas, d, pj, pj.target) - y0) / step
            y0s.append(y0)
            jacs.append(jac)
        out.append(Linear(m, x0, y0s, jacs))
    return out


def secant_update(params: PlantParams, drives: Sequence[Drive], lins: Sequence[Linear], xs: Sequence[np.ndarray],
                  progress: bool = False) -> list[tuple[Linear, Linear]]:
    """One plant run at x of every linearised model (one env per drive, all models batched) and Broyden's
    secant update of its Jacobian from that point: J' = J + (dy - J dx) dx^T / (dx^T dx), so the linear model
    passes through both plant points. Returns per model (anchored at x, anchored at the old point)."""
    specs: dict[EnvSpec, int] = {}
    plan = []
    for lin, x in zip(lins, xs, strict=True):
        mx = lin.model.with_flat(x)
        per = []
        for di, d in enumerate(drives):
            sp = _spec(mx, d, di, params)
            specs.setdefault(sp, len(specs))
            per.append(sp)
        plan.append((mx, per))
    order = sorted(specs, key=specs.get)
    by_spec = dict(zip(order, run_envs(params, drives, order, progress=progress), strict=True))
    out = []
    for lin, x, (mx, per) in zip(lins, xs, plan, strict=True):
        dx = np.asarray(x, dtype=float) - lin.x0
        y1s, jacs = [], []
        for di, sp in enumerate(per):
            pr = by_spec[sp]
            y1 = apply_sensors(mx.effects, mx.thetas, drives[di], pr, pr.target)
            jac = lin.jac[di]
            jacs.append(jac + np.outer(y1 - lin.y0[di] - jac @ dx, dx) / float(dx @ dx))
            y1s.append(y1)
        out.append((Linear(mx, np.asarray(x, dtype=float).copy(), y1s, jacs),
                    Linear(lin.model, lin.x0, lin.y0, jacs)))
    return out


def stack(current: Linear, screening: Linear) -> Linear:
    """A linear model of the current model extended by one effect, without a plant run: the current model's
    linearisation with the effect's columns from its screening linearisation (at the nominal model) appended."""
    e = screening.model.effects[-1]
    model = Model(current.model.effects + [e], current.model.thetas + [screening.x0.copy()])
    return Linear(model, np.concatenate([current.x0, screening.x0]), current.y0,
                  [np.hstack([a, b]) for a, b in zip(current.jac, screening.jac, strict=True)])


def _scale(d: Drive) -> float:
    m = d.counted
    if d.target in ENERGY_TARGETS:
        return max(float(np.mean(np.abs(d.measured))), 1.0)
    return max(float(np.sqrt(np.mean(d.measured[m] ** 2))), 1e-6)


def residuals(lin: Linear, x: np.ndarray, drives: Sequence[Drive], idx: Sequence[int]) -> np.ndarray:
    """Stacked fit residuals of drives idx (Linear.rows): window errors / (scale sqrt(W)), and the relative
    error of each of the drive's totals (replay.drive_total: energy, or the motor's work in each direction, in
    percent of its gross work; each drive weighs about equally)."""
    rows = [lin.rows(drives, i) for i in idx]
    return np.concatenate([r + j @ (x - lin.x0) for j, r in rows])


def predicted(lin: Linear, x: np.ndarray, i: int) -> np.ndarray:
    return lin.y0[i] + lin.jac[i] @ (x - lin.x0)


def fit_linear(lin: Linear, drives: Sequence[Drive], idx: Sequence[int]) -> np.ndarray:
    """Bounded least squares (scipy.optimize.lsq_linear, trust-region reflective) of the linearised model on
    drives idx."""
    lo, hi = lin.model.bounds()
    if lo.size == 0:
        return np.zeros(0)
    rows = [lin.rows(drives, i) for i in idx]
    jmat = np.vstack([j for j, _ in rows])
    r0 = np.concatenate([r for _, r in rows])
    # the linearised residual is r0 + J (x - x0): bounded linear least squares (scipy, trust-region reflective)
    res = lsq_linear(jmat, jmat @ lin.x0 - r0, bounds=(lo, hi), method="trf")
    return res.x


def folds_of(n: int, k: int | None) -> list[np.ndarray]:
    """Held-out drive indices per fold: leave-one-drive-out (k None or >= n) or k folds, drive i in fold i % k."""
    if k is None or k >= n:
        return [np.array([i]) for i in range(n)]
    if k < 2:
        raise ValueError(f"folds = {k}: expected at least 2")
    return [np.arange(n)[np.arange(n) % k == f] for f in range(k)]


def drive_errors(drives: Sequence[Drive], ys: Sequence[np.ndarray]) -> np.ndarray:
    """Per-drive error in percent from the predicted target per window (see replay.drive_error_percent)."""
    from .replay import drive_error_percent

    return np.array([drive_error_percent(d, y) for d, y in zip(drives, ys, strict=True)])


@dataclass
class CVResult:
    """Cross-validated result of one model: per-drive held-out errors (percent) and per-fold parameters."""

    model: Model
    errors: np.ndarray
    fold_x: list[np.ndarray]
    x_all: np.ndarray

    @property
    def score(self) -> float:
        return float(np.mean(np.abs(self.errors)))

    @property
    def se(self) -> float:
        e = np.abs(self.errors)
        return float(np.std(e, ddof=1) / math.sqrt(len(e))) if len(e) > 1 else math.inf

    def ci(self, n_drives: int) -> list[tuple[float, float]]:
        """95 % intervals: jackknife over the folds around the all-drive estimate, clipped to the bounds."""
        xs = np.array(self.fold_x)
        k = xs.shape[0]
        se = (np.sqrt((k - 1) / k * np.sum((xs - xs.mean(axis=0)) ** 2, axis=0)) if k > 1
              else np.full(xs.shape[1], np.inf))
        lo, hi = self.model.bounds()
        return [(float(max(a - 1.96 * s, lo_)), float(min(a + 1.96 * s, hi_)))
                for a, s, lo_, hi_ in zip(self.x_all, se, lo, hi, strict=True)]


def cross_validate(lin: Linear, drives: Sequence[Drive], folds: list[np.ndarray]) -> CVResult:
    """Fit on the other folds, predict each held-out fold (linearised); also the fit on all drives."""
    n = len(drives)
    errs = np.zeros(n)
    fold_x = []
    for held in folds:
        train = np.setdiff1d(np.arange(n), held)
        x = fit_linear(lin, drives, train)
        fold_x.append(x)
        for i in held:
            errs[i] = drive_errors([drives[i]], [predicted(lin, x, i)])[0]
    x_all = fit_linear(lin, drives, np.arange(n))
    return CVResult(lin.model.with_flat(x_all), errs, fold_x, x_all)


def paired_bootstrap_p(before: np.ndarray, after: np.ndarray, seed: int = 0, n: int = BOOTSTRAP_SAMPLES) -> float:
    """One-sided p-value that the mean |error| does not fall, by a paired bootstrap over drives."""
    gain = np.abs(before) - np.abs(after)
    if np.allclose(gain, 0.0):
        return 1.0
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(gain), size=(n, len(gain)))
    means = gain[idx].mean(axis=1)
    return float((1 + np.sum(means <= 0.0)) / (n + 1))


def signature(lin: Linear, x: np.ndarray, drives: Sequence[Drive], base_y: Sequence[np.ndarray]) -> np.ndarray:
    """A fitted model's prediction change from the nominal prediction on every drive, in the fit's residual
    metric (the rows `residuals` stacks): what the data sees of the effect at its fitted size."""
    parts = []
    for i, d in enumerate(drives):
        c = predicted(lin, x, i) - base_y[i]
        m = d.counted
        parts.append(c[m] / (_scale(d) * math.sqrt(max(int(m.sum()), 1))))
        tot = drive_total(d)
        if tot is not None:
            parts.append((tot[0] @ c) / tot[2])
    return np.concatenate(parts)


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """|cos| of the angle between two signatures: 1 when the data sees the same change."""
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    return float(abs(a @ b) / (na * nb)) if na > 0 and nb > 0 else 0.0


def cost(lin: Linear, x: np.ndarray, drives: Sequence[Drive]) -> float:
    """Sum of squared fit residuals over all drives (at x0 it is the plant's own, not a linearised, value)."""
    return float(np.sum(residuals(lin, x, drives, range(len(drives))) ** 2))


def moved(lin: Linear, x: np.ndarray) -> bool:
    """Whether x left the linearisation point by more than STEP_TOL of a bound range in any parameter."""
    lo, hi = lin.model.bounds()
    return bool(np.any(np.abs(x - lin.x0) > STEP_TOL * (hi - lo)))


def verify(params: PlantParams, drives: Sequence[Drive], cv: CVResult, folds: list[np.ndarray],
           progress: bool = False) -> np.ndarray:
    """Held-out errors of a model from a plain plant run: each drive at the parameters fitted without it."""
    model = cv.model
    specs, where = [], []
    for f, held in enumerate(folds):
        mf = model.with_flat(cv.fold_x[f])
        for i in held:
            specs.append(_spec(mf, drives[i], int(i), params))
            where.append((int(i), mf))
    preds = run_envs(params, drives, specs, progress=progress)
    errs = np.zeros(len(drives))
    for (i, mf), pr in zip(where, preds, strict=True):
        y = apply_sensors(mf.effects, mf.thetas, drives[i], pr, pr.target)
        errs[i] = drive_errors([drives[i]], [y])[0]
    return errs
