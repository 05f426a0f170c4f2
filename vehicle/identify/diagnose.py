"""Diagnose stage: what the simulation gets wrong, in numbers.

For a predicted signal's residual e = predicted - measured per record window of every drive:

- bias: the mean, with a t statistic on the effective sample size n_eff = n (1 - r1) / (1 + r1) (r1: lag-1
  autocorrelation), since residuals of a dynamic model are not independent;
- whiteness: Ljung-Box (statsmodels `acorr_ljungbox`) per drive, combined over drives (Q and degrees of
  freedom add), with the effective sample size reported alongside;
- cross-correlation with every measured signal of the logs (inputs and states) over lags -L..L, averaged
  over drives as MATLAB's `resid` shows it; its significance by circular-shift surrogates: each drive's
  signal is rotated by a random offset (which keeps its autocorrelation and breaks the alignment), and the
  statistic max over lags |mean cross-correlation| is compared with its surrogate distribution;
- where the error lives: mean residual and share of the squared residual per speed band, driving vs braking
  and temperature band.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats
from statsmodels.stats.diagnostic import acorr_ljungbox

from .replay import ELECTRIC_TARGETS, Drive

MAX_LAG = 5
SURROGATES = 999
SPEED_BANDS_KMH = (0.0, 1.0, 30.0, 60.0, 90.0, 250.0)


def _z(x: np.ndarray) -> np.ndarray:
    s = np.std(x)
    return (x - np.mean(x)) / s if s > 1e-12 else np.zeros_like(x)


def _xcorr(e: np.ndarray, u: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised cross-correlation r(k) = mean(e[t] u[t - k]) for k = -L..L (z-scored inputs)."""
    n = len(e)
    out = np.zeros(2 * max_lag + 1)
    for j, k in enumerate(range(-max_lag, max_lag + 1)):
        if k >= 0:
            out[j] = np.dot(e[k:], u[:n - k]) / n
        else:
            out[j] = np.dot(e[:n + k], u[-k:]) / n
    return out


@dataclass
class SignalCorrelation:
    signal: str
    peak: float
    lag: int
    band: float
    p_value: float

    def as_dict(self) -> dict:
        return {"signal": self.signal, "peak_correlation": self.peak, "lag_windows": self.lag,
                "band_95": self.band, "p_value": self.p_value}


def cross_correlations(res: Sequence[np.ndarray], drives: Sequence[Drive], max_lag: int = MAX_LAG,
                       surrogates: int = SURROGATES, seed: int = 0,
                       exclude: Sequence[str] = ()) -> list[SignalCorrelation]:
    """Residual cross-correlation with every measured signal present in all drives, with surrogate p-values.

    The correlation is circular (the drive's signal wraps around), so a circular shift by s moves lag k to
    k + s: one FFT per drive and signal gives the observed and every surrogate statistic.
    """
    names = sorted(set.intersection(*(set(d.signals) for d in drives)) - set(exclude))
    rng = np.random.default_rng(seed)
    ez = [_z(e) for e in res]
    n_d = np.array([len(e) for e in res])
    w = n_d / n_d.sum()
    lags = np.arange(-max_lag, max_lag + 1)
    shifts = [rng.integers(min(max_lag + 1, n - 1), max(n - max_lag - 1, max_lag + 2), size=surrogates) for n in n_d]
    fe = [np.fft.rfft(e) for e in ez]
    out = []
    for nm in names:
        uz = [_z(d.signals[nm]) for d in drives]
        if all(np.all(u == 0) for u in uz):
            continue
        obs = np.zeros(len(lags))
        sur = np.zeros((surrogates, len(lags)))
        for wi, f, u, n, sh in zip(w, fe, uz, n_d, shifts, strict=True):
            c = np.fft.irfft(f * np.conj(np.fft.rfft(u)), n) / n  # c[k] = mean(e[t] u[t - k]) circularly
            obs += wi * c[lags % n]
            sur += wi * c[(lags[None, :] + sh[:, None]) % n]
        stat = float(np.max(np.abs(obs)))
        smax = np.max(np.abs(sur), axis=1)
        p = float((1 + np.sum(smax >= stat)) / (surrogates + 1))
        j = int(np.argmax(np.abs(obs)))
        out.append(SignalCorrelation(nm, float(obs[j]), int(lags[j]), float(np.quantile(smax, 0.95)), p))
    return sorted(out, key=lambda c: (c.p_value, -abs(c.peak)))


def whiteness(res: Sequence[np.ndarray], lags: int = 10) -> dict:
    """Ljung-Box over drives (Q and df summed), bias with its effective-sample-size t test."""
    q, df, n_eff, n = 0.0, 0, 0.0, 0
    for e in res:
        if len(e) < 3 * lags:
            continue
        lb = acorr_ljungbox(e - np.mean(e), lags=[lags])
        q += float(lb["lb_stat"].iloc[0])
        df += lags
    allr = np.concatenate(list(res))
    for e in res:
        r1 = float(np.corrcoef(e[:-1], e[1:])[0, 1]) if len(e) > 2 and np.std(e) > 0 else 0.0
        r1 = min(max(r1, -0.99), 0.99)
        n_eff += len(e) * (1 - r1) / (1 + r1)
        n += len(e)
    mean = float(np.mean(allr))
    sd = float(np.std(allr, ddof=1)) if allr.size > 1 else 0.0
    t = mean / (sd / math.sqrt(max(n_eff, 1.0))) if sd > 0 else 0.0
    return {"bias": mean, "rms": float(np.sqrt(np.mean(allr ** 2))), "n_samples": n, "effective_samples": n_eff,
            "bias_t": t, "bias_p_value": float(2 * stats.t.sf(abs(t), max(n_eff - 1, 1))),
            "ljung_box_q": q, "ljung_box_df": df,
            "ljung_box_p_value": float(stats.chi2.sf(q, df)) if df else math.nan}


def where(res: Sequence[np.ndarray], drives: Sequence[Drive]) -> dict:
    """Mean residual and share of squared residual by speed band, phase and temperature band."""
    e = np.concatenate(list(res))
    v = np.concatenate([d.signals.get("speed_mps", np.zeros_like(r)) for d, r in zip(drives, res, strict=True)]) * 3.6
    tot = float(np.sum(e ** 2)) or 1.0
    out: dict = {"speed_kmh": [], "phase": [], "temperature": []}
    for lo, hi in zip(SPEED_BANDS_KMH, SPEED_BANDS_KMH[1:], strict=False):
        m = (v >= lo) & (v < hi)
        if m.any():
            out["speed_kmh"].append({"band": f"{lo:g}-{hi:g}", "share_of_time": float(m.mean()),
                                     "mean_residual": float(e[m].mean()),
                                     "share_of_squared_error": float(np.sum(e[m] ** 2) / tot)})
    meas = np.concatenate([d.measured for d in drives])
    electric = drives[0].target in ELECTRIC_TARGETS
    labels = ("driving", "regenerating") if electric else ("braking", "released")
    if drives[0].target == "battery_voltage":  # the measured target is a voltage: phases by the current's sign
        meas = np.concatenate([d.signals["battery_current_a"] for d in drives])
    masks = (meas > 0, meas <= 0) if electric else (
        np.concatenate([d.counted for d in drives]), ~np.concatenate([d.counted for d in drives]))
    for lab, m in zip(labels, masks, strict=True):
        if m.any():
            out["phase"].append({"phase": lab, "share_of_time": float(m.mean()), "mean_residual": float(e[m].mean()),
                                 "share_of_squared_error": float(np.sum(e[m] ** 2) / tot)})
    tname = next((n for n in ("ambient_temperature_c", "disc_temperature_fl_c", "battery_temperature_c")
                  if all(n in d.signals for d in drives)), None)
    if tname:
        temp = np.concatenate([d.signals[tname] for d in drives])
        edges = np.quantile(temp, [0, 1 / 3, 2 / 3, 1])
        for a, b in zip(edges, edges[1:], strict=False):
            m = (temp >= a) & (temp <= b)
            if m.any():
                out["temperature"].append({"signal": tname, "band": f"{a:.1f}-{b:.1f}",
                                           "mean_residual": float(e[m].mean()),
                                           "share_of_squared_error": float(np.sum(e[m] ** 2) / tot)})
    return out


def diagnose(res: Sequence[np.ndarray], drives: Sequence[Drive], seed: int = 0, exclude: Sequence[str] = ()) -> dict:
    """Everything above for one residual (per drive arrays)."""
    return {"whiteness": whiteness(res), "correlations": [c.as_dict() for c in cross_correlations(
        res, drives, seed=seed, exclude=exclude)], "where": where(res, drives)}
