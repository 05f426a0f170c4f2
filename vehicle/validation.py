"""`regen validate`: the plant against the thesis's measured figures (chapters 4.3, 4.10, 6.2-6.4, 7) and a
published stopping distance.

Every row says whether its figure was `fitted` (a parameter was set from it: the row shows that the fit holds
once the whole plant runs the thesis's procedure) or `predicted` (no parameter was set from it), where the
figure comes from (`source`), and why its tolerance is what it is (`reason`). Rows that do not apply to a car
(no EHB, no ABS, ...) are listed as not applicable. docs/plant.md lists the rows and explains the ones that fail.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from . import cycles
from .params import PlantParams, load_preset
from .plant import Plant
from .scenario import Scenario
from .signals import CORNERS, LOG_INDEX
from .sim import simulate

KINDS = ("fitted", "predicted")
CRITERIA = ("abs", "max", "min", "n/a")


@dataclass
class Check:
    """One validation row.

    criterion: "abs": |ours - thesis| <= tolerance; "max": ours <= thesis + tolerance; "min": ours >= thesis -
    tolerance; "n/a": the row does not apply to this car (`reason` says why) and neither passes nor fails.
    """

    check: str
    thesis: float
    ours: float
    unit: str
    tolerance: float
    criterion: str
    source: str
    kind: str
    reason: str

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"Check {self.check!r}: kind = {self.kind!r}, expected one of {KINDS}")
        if self.criterion not in CRITERIA:
            raise ValueError(f"Check {self.check!r}: criterion = {self.criterion!r}, expected one of {CRITERIA}")

    @property
    def applicable(self) -> bool:
        return self.criterion != "n/a"

    @property
    def passed(self) -> bool | None:
        """True / False, or None where the row does not apply."""
        if not self.applicable:
            return None
        if not math.isfinite(self.ours):
            return False
        if self.criterion == "max":
            return self.ours <= self.thesis + self.tolerance
        if self.criterion == "min":
            return self.ours >= self.thesis - self.tolerance
        return abs(self.ours - self.thesis) <= self.tolerance * (1.0 + 1e-9)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["ours"] = float(self.ours) if math.isfinite(self.ours) else None
        d["pass"] = self.passed
        return d


@dataclass(frozen=True)
class Row:
    """A row's fixed part (everything but our figure), so a car it does not apply to can list it as n/a."""

    check: str
    thesis: float
    unit: str
    tolerance: float
    criterion: str
    source: str
    kind: str
    reason: str

    def __call__(self, ours: float) -> Check:
        return Check(self.check, self.thesis, float(ours), self.unit, self.tolerance, self.criterion, self.source,
                     self.kind, self.reason)

    def not_applicable(self, why: str) -> Check:
        return Check(self.check, self.thesis, math.nan, self.unit, self.tolerance, "n/a", self.source, self.kind,
                     why)


def _na(rows: list[Row], why: str) -> list[Check]:
    return [r.not_applicable(why) for r in rows]


def _first(t: np.ndarray, mask: np.ndarray) -> float:
    """First time where mask holds (nan if never)."""
    k = np.flatnonzero(mask)
    return float(t[k[0]]) if k.size else math.nan


def _step_times(t: np.ndarray, p: np.ndarray, t_on: float, t_off: float, p_step: float) -> tuple[float, ...]:
    """Reaction (first 2 % of the step), 10-90 % rise, and switch-off to below 1 % of the step (nan where a
    level is never reached)."""
    on = t >= t_on
    reaction = _first(t, on & (p >= 0.02 * p_step)) - t_on
    rise = _first(t, on & (p >= 0.9 * p_step)) - _first(t, on & (p >= 0.1 * p_step))
    release = _first(t, (t >= t_off) & (p <= 0.01 * p_step)) - t_off
    return reaction, rise, release


# ----------------------------------------------------------------------------------------------- EHB (6.4.1)
_S641 = "thesis 6.4.1, fig. 61"
_R_READ = "the thesis gives the figure to 0.01 s"
_S641_CORNERS = "thesis 6.4.1 (steps at FL, RR and all four corners were run; one response is reported)"
_S641_AMPLITUDES = "thesis 6.4.1 (10, 30 and 60 bar steps were run; one response is reported)"
EHB_STEP_ROWS = [
    Row("EHB reaction time, 60 bar step at four corners", 0.05, "s", 0.01, "abs", _S641, "fitted", _R_READ),
    Row("EHB rise time 10-90 %, 60 bar step at four corners", 0.06, "s", 0.01, "abs", _S641, "fitted", _R_READ),
    Row("EHB total response (reaction + rise), 60 bar, four corners", 0.11, "s", 0.01, "abs", _S641, "fitted",
        _R_READ),
    Row("EHB release time (switch-off to zero), 60 bar, four corners", 0.18, "s", 0.02, "abs", _S641, "fitted",
        "the thesis says 'close to double the rise time, at 0.18 s'"),
    *(Row(f"EHB total response, 60 bar step at {where}", 0.11, "s", 0.02, "abs", _S641_CORNERS, "predicted",
          "read from a 60 bar four-corner figure: +-0.02 s allows for the unreported differences")
      for where in ("FL only (nearest the unit)", "RR only (farthest from the unit)")),
    *(Row(f"EHB total response, {bar} bar step at four corners", 0.11, "s", 0.02, "abs", _S641_AMPLITUDES,
          "predicted", "read from the 60 bar figure: +-0.02 s allows for the unreported amplitude dependence")
      for bar in (10, 30)),
    Row("vehicle deceleration rise 10-90 % minus EHB pressure rise, 60 bar at four corners", 0.0, "s", 0.01,
        "abs", "thesis 6.4.1, fig. 62: 'very close in magnitude to the pressure response'", "predicted",
        "the thesis reads both responses off one figure to about 0.01 s"),
    Row("torque wheel delay behind the wheel torque (EHB step, FL)", 0.244, "s", 0.005, "abs",
        "thesis 6.2.2: 244 ms wireless transmission delay", "fitted",
        "the delay is a preset value; the row checks that the sensor pipeline delivers it to 5 ms"),
]


def _total_response(p: PlantParams, p_step: float, corners: tuple[int, ...]) -> float:
    sc = cycles.ehb_step(p_step, corners=corners, t_on_s=0.5, t_off_s=1.5, duration_s=2.0)
    res = simulate(p, sc, log_period_s=0.001)
    t = res.signal("time_s")[0]
    times = np.array([_step_times(t, res.signal(f"ehb_pressure_{CORNERS[c]}_pa")[0], 0.5, 1.5, p_step)
                      for c in corners])
    return float(np.mean(times[:, 0] + times[:, 1]))


def ehb_step_checks(p: PlantParams) -> list[Check]:
    if not p.has_ehb:
        return _na(EHB_STEP_ROWS, "this car has no EHB")
    p_step = 60e5
    sc = cycles.ehb_step(p_step, corners=(0, 1, 2, 3), t_on_s=0.5, t_off_s=1.5, duration_s=2.5)
    res = simulate(p, sc, log_period_s=0.001)
    t = res.signal("time_s")[0]
    times = np.array([_step_times(t, res.signal(f"ehb_pressure_{c}_pa")[0], 0.5, 1.5, p_step) for c in CORNERS])
    reaction, rise, release = times.mean(axis=0)
    # vehicle deceleration (fig. 62): the accelerometer against its level at switch-on and its plateau
    acc = -res.signal("accel_mps2")[0]
    base = float(np.mean(acc[(t > 0.4) & (t < 0.5)]))
    plateau = float(np.mean(acc[(t > 1.2) & (t < 1.5)]))
    a_rise = _first(t, (t >= 0.5) & (acc - base >= 0.9 * (plateau - base))) \
        - _first(t, (t >= 0.5) & (acc - base >= 0.1 * (plateau - base)))
    # torque wheel (measured) against the true hub torque, FL: when each crosses half its plateau
    tw_true = res.signal("tyre_force_fl_n")[0] * float(np.mean(p.wheel.front_rolling_radius_m))
    tw_meas = res.signal("meas_torque_wheel_fl_nm")[0]
    half_true = 0.5 * float(np.mean(tw_true[(t > 1.2) & (t < 1.5)]))
    half_meas = 0.5 * float(np.mean(tw_meas[(t > 1.5) & (t < 1.74)]))
    delay = _first(t, (t >= 0.5) & (tw_meas <= half_meas)) - _first(t, (t >= 0.5) & (tw_true <= half_true))
    if half_true > 0:  # braking torque at the hub is negative tyre force; guard a sign convention change
        delay = _first(t, (t >= 0.5) & (tw_meas >= half_meas)) - _first(t, (t >= 0.5) & (tw_true >= half_true))
    ours = [reaction, rise, reaction + rise, release,
            _total_response(p, p_step, (0,)), _total_response(p, p_step, (3,)),
            _total_response(p, 10e5, (0, 1, 2, 3)), _total_response(p, 30e5, (0, 1, 2, 3)),
            a_rise - rise, delay]
    return [r(o) for r, o in zip(EHB_STEP_ROWS, ours, strict=True)]


# ----------------------------------------------------------------------------------------------- EHB (6.4.2)
_S642 = "thesis 6.4.2, figs. 63-64, high pressure"
EHB_RAMP_ROWS = [
    Row("EHB regulation ripple on a 5 bar/s ramp, one corner (FR)", 0.75, "bar", 0.1, "abs", _S642, "fitted",
        "the thesis gives +-0.75 bar, about 0.1 bar as read off fig. 63"),
    Row("EHB regulation ripple on a 5 bar/s ramp, four corners", 0.25, "bar", 0.1, "abs", _S642, "fitted",
        "the thesis gives +-0.25 bar, about 0.1 bar as read off fig. 64"),
    Row("EHB ripple below 15 bar over ripple above 40 bar, one corner", 1.0, "-", 0.0, "max",
        "thesis 6.4.2: 'the precision is best for low levels of pressure'", "fitted",
        "a ratio below 1 is what the thesis states; it gives no number"),
]


def _ripple_bar(res, corners: tuple[int, ...], p_min_pa: float, p_max_pa: float = math.inf,
                window_s: float = 0.5) -> float:
    """Half the peak-to-peak deviation of the achieved pressure from its centred moving average, bar."""
    t = res.signal("time_s")[0]
    w = max(3, int(round(window_s / (t[1] - t[0]))) | 1)
    amps = []
    for c in corners:
        p = res.signal(f"ehb_pressure_{CORNERS[c]}_pa")[0]
        trend = np.convolve(p, np.ones(w) / w, mode="same")
        core = np.zeros_like(p, dtype=bool)
        core[w:-w] = True
        r = (p - trend)[core & (trend >= p_min_pa) & (trend <= p_max_pa)]
        amps.append(0.5 * (r.max() - r.min()))
    return float(np.mean(amps)) / 1e5


def ehb_ramp_checks(p: PlantParams) -> list[Check]:
    if not p.has_ehb:
        return _na(EHB_RAMP_ROWS, "this car has no EHB")
    out = []
    low = high = math.nan
    for row, corners in zip(EHB_RAMP_ROWS[:2], ((1,), (0, 1, 2, 3)), strict=True):
        sc = cycles.ehb_ramp(5e5, corners=corners, v0_mps=25.0, t_start_s=0.5, duration_s=20.0)
        res = simulate(p, sc, log_period_s=0.002)
        out.append(row(_ripple_bar(res, corners, 40e5)))
        if corners == (1,):
            low, high = _ripple_bar(res, corners, 5e5, 15e5), out[-1].ours
    out.append(EHB_RAMP_ROWS[2](low / high if high > 0 else math.inf))
    return out


# ----------------------------------------------------------------------------------------------- Table 2
_ST2 = "thesis 6.2.2.1, Table 2"
TORQUE_WHEEL_ROWS = [
    *(Row(f"torque wheel on the hill, long. acc. {a:.2f} m/s^2: calculated torque", calc, "Nm", 0.01 * calc, "abs",
          f"{_ST2}, calculated m a r / 2", "fitted",
          "chassis.mass_kg is the mass these calculated torques imply (the thesis weighed the car): 1 %")
      for a, calc in ((1.90, 565.8), (1.88, 559.8), (1.95, 580.7))),
    *(Row(f"torque wheel on the hill, long. acc. {a:.2f} m/s^2: measured torque", meas, "Nm", 0.06 * meas, "abs",
          f"{_ST2}, measured by the torque wheels", "predicted",
          "the thesis's measured torques lie 2-5 % below its calculated ones (spring deflection tilts the "
          "accelerometer); the plant has no pitch: 6 %")
      for a, meas in ((1.90, 536.0), (1.88, 547.0), (1.95, 561.0))),
]


def torque_wheel_checks(p: PlantParams) -> list[Check]:
    if not p.has_ehb:
        return _na(TORQUE_WHEEL_ROWS, "the calibration holds the car with the EHB, which this car lacks")
    g = float(np.mean(p.chassis.gravity_mps2))
    tws = []
    for acc in (1.90, 1.88, 1.95):
        grade = math.tan(math.asin(acc / g))
        res = simulate(p, cycles.hill_hold(grade, front_pressure_pa=100e5, duration_s=3.0), log_period_s=0.01)
        m = res.plant.measured()
        tws.append(float(0.5 * (m["torque_wheel_fl_nm"][0] + m["torque_wheel_fr_nm"][0])))
    return [r(tw) for r, tw in zip(TORQUE_WHEEL_ROWS, tws + tws, strict=True)]


# ----------------------------------------------------------------------------------------------- friction (6.3)
_S631 = "thesis 6.3.1, figs. 53-55"
_S632 = "thesis 6.3.2, fig. 56"
FRICTION_ROWS = [
    Row("EHB pad mu (6.3.1 procedure, 100-250 degC runs) below the maker's value", 0.1, "-", 0.03, "abs", _S631,
        "fitted", "'around 0.1 lower than specified': the thesis's 'around' read as +-0.03"),
    Row("EHB pad mu vs disc temperature: R^2 of a parabola through the runs", 1.0, "-", 0.02, "min", _S631,
        "fitted", "the thesis calls the curve parabolic; 0.98 leaves room for the runs' own heating"),
    Row("EHB pad mu vs disc temperature: R^2 of a straight line through the runs", 0.8, "-", 0.0, "max", _S631,
        "fitted", "a parabola that a straight line fits well would not be what the thesis shows"),
    Row("EHB pad mu at 20 bar minus at 50 bar, same disc temperature", 0.0, "-", 0.01, "abs",
        "thesis 6.3.1: 'no correlation was found' with pressure", "fitted",
        "0.01 is the scatter of the thesis's averaged runs (fig. 53)"),
    Row("OEM front pad mu at low temperature (6.3.2 procedure from 50 degC)", 0.42, "-", 0.01, "abs", _S632,
        "fitted", "'0.41-0.43 for low to medium temperatures'"),
    Row("OEM front pad mu at medium temperature (6.3.2 procedure from 200 degC)", 0.42, "-", 0.01, "abs", _S632,
        "fitted", "'0.41-0.43 for low to medium temperatures'"),
    Row("OEM front pad mu: largest rise between successive runs 50-450 degC", 0.0, "-", 0.0, "max", _S632,
        "fitted", "'the friction coefficient drops continuously as the temperature increases'"),
]
PROCEDURE_TEMPS_C = (50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 350.0, 400.0, 450.0)


def _constant_pressure_runs(p: PlantParams, system: str, pressure_pa: float, temps_c) -> tuple[np.ndarray, ...]:
    """Thesis 6.3.1 procedure (fig. 52): from 25 m/s brake FL with a constant pressure for 2 s, starting from
    each disc temperature; mu from the torque wheel by Eq 3.1 (its 244 ms delay taken out, as the thesis did),
    averaged over the brake with the disc temperature. Returns (mean disc temperature degC, mu) per run."""
    n = len(temps_c)
    dt = 0.01
    t = cycles.uniform_time_s(3.0, dt)
    z = np.zeros_like(t)
    on = (t >= 0.5) & (t < 2.5)
    if system == "ehb":
        ehb = np.zeros((t.size, 4))
        ehb[on, 0] = pressure_pa
        sc = Scenario(name="mu_procedure_ehb", time_s=t, target_speed_mps=np.full_like(t, 25.0), grade=z,
                      mode="replay", pedal_travel_m=z.copy(), throttle=z.copy(), ehb_pressure_pa=ehb,
                      initial_speed_mps=25.0, neutral=True)
    else:
        x = np.asarray(p.oem_brake.pedal_map_front_pa)
        pedal = float(np.interp(pressure_pa, x[:, 1], x[:, 0]))
        sc = Scenario(name="mu_procedure_oem", time_s=t, target_speed_mps=np.full_like(t, 25.0), grade=z,
                      mode="replay", pedal_travel_m=np.where(on, pedal, 0.0), throttle=z.copy(),
                      initial_speed_mps=25.0, neutral=True)
    res = simulate(p, [sc] * n, n_envs=n, log_period_s=dt, initial_temperature_c=list(temps_c))
    tt = res.signal("time_s")[0]
    delay = float(np.mean(p.sensors.torque_wheel_delay_s))
    k = int(round(delay / dt))
    tw = -res.signal("meas_torque_wheel_fl_nm")[:, k:]  # torque wheel at t + delay: the hub torque at t
    tt = tt[: tw.shape[1]]
    press = res.signal("ehb_pressure_fl_pa" if system == "ehb" else "oem_wheel_pressure_fl_pa")[:, : tw.shape[1]]
    temp = res.signal("disc_surface_temperature_fl_c")[:, : tw.shape[1]]
    gain = res.plant.kp["ehb_gain" if system == "ehb" else "oem_gain"][:, 0]
    win = (tt >= 1.0) & (tt < 2.4)  # the pressure has settled
    mu = np.mean(tw[:, win] / (gain[:, None] * press[:, win]), axis=1)
    return np.mean(temp[:, win], axis=1), mu


def friction_checks(p: PlantParams) -> list[Check]:
    rows_ehb, rows_oem = FRICTION_ROWS[:4], FRICTION_ROWS[4:]
    out = []
    if p.has_ehb:
        temps = PROCEDURE_TEMPS_C
        t20, mu20 = _constant_pressure_runs(p, "ehb", 20e5, temps)
        t50, mu50 = _constant_pressure_runs(p, "ehb", 50e5, temps)
        maker = float(np.mean(p.ehb.pad_mu_manufacturer))
        mid = (t20 >= 100.0) & (t20 <= 250.0)
        quad, lin = np.polyfit(t20, mu20, 2), np.polyfit(t20, mu20, 1)
        ss = float(np.sum((mu20 - mu20.mean()) ** 2))
        r2q = 1.0 - float(np.sum((np.polyval(quad, t20) - mu20) ** 2)) / ss
        r2l = 1.0 - float(np.sum((np.polyval(lin, t20) - mu20) ** 2)) / ss
        tc = 0.5 * (float(np.median(t20)) + float(np.median(t50)))
        diff = float(np.polyval(quad, tc) - np.polyval(np.polyfit(t50, mu50, 2), tc))
        out += [rows_ehb[0](maker - float(np.mean(mu20[mid]))), rows_ehb[1](r2q), rows_ehb[2](r2l),
                rows_ehb[3](diff)]
    else:
        out += _na(rows_ehb, "this car has no EHB")
    if not p.has_ehb:  # the thesis test car is the one with the EHB
        return out + _na(rows_oem, "the thesis measured the test car's OEM pads (TMD T4139); this car's are its own")
    temps, mu = _constant_pressure_runs(p, "oem", 30e5, PROCEDURE_TEMPS_C)
    out += [rows_oem[0](mu[0]), rows_oem[1](mu[PROCEDURE_TEMPS_C.index(200.0)]),
            rows_oem[2](float(np.max(np.diff(mu))))]
    return out


# ----------------------------------------------------------------------------------------------- disc (4.3)
DISC_ROWS = [
    Row("lumped vs pie model: mean disc temperature difference over 5 stops at 4 m/s^2", 2.0, "degC", 0.0, "max",
        "thesis 4.3.1.2", "predicted", "the thesis's own bound"),
    Row("pie model: spread of the four elements over 5 stops at 2 m/s^2 (FL)", 1.0, "degC", 0.0, "max",
        "thesis 4.3.1.2: 'within 1 degree of each other'", "predicted",
        "the thesis's own bound; it holds below about 2.5 m/s^2, see the next row"),
    Row("pie model: element spread at 4 m/s^2 over 2 pi T / (m c) (heat of one sector passage)", 1.0, "-", 0.25,
        "abs", "thesis 4.3.1.2 applied to a harder stop (analytic: the sector under the pad gains T dtheta)",
        "predicted", "the spread follows from the heat one quarter turn deposits; 25 % for conduction and "
        "the thermal period's smoothing"),
    Row("radial model: outer minus inner ring surface temperature", 5.0, "K", 0.0, "min",
        "thesis 4.3.1.3: 'a great temperature gradient', outer radii hotter", "predicted",
        "the thesis gives no number: 5 K is the smallest gradient worth the name"),
    Row("radial minus lumped model: peak contact temperature", 10.0, "K", 0.0, "min",
        "thesis 4.3.1.3: 'great differences in temperature when compared to the lumped mass and the pie'",
        "predicted", "the thesis gives no number: 10 K is the smallest difference worth the name"),
]


def disc_model_checks(p: PlantParams) -> list[Check]:
    runs = {}
    for model in ("lumped", "pie", "radial"):
        q = p.replace(**{"front_disc.model": model, "rear_disc.model": model})
        runs[model] = simulate(q, cycles.repeated_stops(n_stops=5, v_high_mps=27.8, v_low_mps=2.0, decel_mps2=4.0),
                               log_period_s=0.05)
    cols = [LOG_INDEX[f"disc_temperature_{c}_c"] for c in CORNERS]
    lumped, pie = runs["lumped"].log[0][:, cols], runs["pie"].log[0][:, cols]
    n = min(len(lumped), len(pie))
    diff = float(np.max(np.abs(lumped[:n] - pie[:n])))
    surf = LOG_INDEX["disc_surface_temperature_fl_c"]
    radial_minus_lumped = float(np.max(runs["radial"].log[0][:, surf]) - np.max(runs["lumped"].log[0][:, surf]))
    pie_p = p.replace(**{"front_disc.model": "pie", "rear_disc.model": "pie"})
    spread = {}
    torque = {}
    for decel in (2.0, 4.0):
        pl = Plant(pie_p)
        sc = cycles.repeated_stops(n_stops=5, v_high_mps=27.8, v_low_mps=2.0, decel_mps2=decel)
        pl.reset(sc)
        worst = 0.0
        tq = []
        for _ in range(0, int(round(sc.duration_s / pl.dt_s)), 10):
            pl.advance(10)
            temp = pl.state["temp"][0, 0, :4]
            worst = max(worst, float(temp.max() - temp.min()))
            if pl.state["t_oem"][0, 0] + pl.state["t_ehb"][0, 0] > 100.0:
                tq.append(float(pl.state["t_oem"][0, 0] + pl.state["t_ehb"][0, 0]))
        spread[decel] = worst
        torque[decel] = float(np.percentile(tq, 95)) if tq else 0.0
    disc_mass = float(np.mean(p.front_disc.mass_kg))
    c_disc = float(np.interp(100.0, *np.asarray(p.front_disc.specific_heat_j_per_kg_k).T))
    law = 2.0 * math.pi * torque[4.0] / (disc_mass * c_disc)
    rad = Plant(p.replace(**{"front_disc.model": "radial", "rear_disc.model": "radial"}))
    sc = cycles.repeated_stops(n_stops=5, v_high_mps=27.8, v_low_mps=2.0, decel_mps2=4.0)
    rad.reset(sc)
    worst = 0.0
    for _ in range(0, int(round(sc.duration_s / rad.dt_s)), 1000):
        rad.advance(1000)
        temp = rad.state["temp"][0, 0]
        worst = max(worst, float(temp[9] - temp[0]))  # surface layer of ring 4 minus ring 1
    return [DISC_ROWS[0](diff), DISC_ROWS[1](spread[2.0]), DISC_ROWS[2](spread[4.0] / law if law > 0 else math.nan),
            DISC_ROWS[3](worst), DISC_ROWS[4](radial_minus_lumped)]


# ----------------------------------------------------------------------------------------------- ABS, locking
_SDIST = ("published tests of the Saab 9-3 II sedan (2003-2011) stop from 100 km/h in about 38-42 m on dry "
          "asphalt (the figure the issue gives; road-test magazines, not the thesis)")
ABS_ROWS = [
    Row("ABS panic stop from 100 km/h on dry: stopping distance from brake application", 40.0, "m", 2.5, "abs",
        _SDIST, "predicted", "the published range 38-42 m, plus 0.5 m for the unknown pedal application rate"),
    *(Row(f"ABS panic stop from 100 km/h on {road}: longest time a wheel stays locked above 3 m/s", 0.0, "s",
          0.15, "max", "thesis 2.2 (the car has ABS); no wheel of an ABS car stays locked", "predicted",
          "a wheel may stall for part of one control cycle (< 0.15 s) before the dump releases it")
      for road in ("wet", "snow", "ice", "split:dry:ice")),
    Row("EHB at 160 bar on all four corners locks a wheel on dry asphalt (1 = yes)", 1.0, "-", 0.0, "min",
        "thesis 6.3.1: 'the braking power of the EHB system is enough to lock the wheels on dry tarmac'",
        "predicted", "a yes/no figure"),
]


def _locked_time_s(res, v_min: float = 3.0) -> float:
    """Longest stretch (s) any wheel turns slower than 1 % of the vehicle speed while the car moves above v_min."""
    t = res.signal("time_s")[0]
    v = res.signal("speed_mps")[0]
    dt = float(t[1] - t[0])
    worst = 0.0
    for c in CORNERS:
        w = res.signal(f"wheel_speed_{c}_rad_s")[0] * float(np.mean(res.plant.kp["radius"][0]))
        locked = (w < 0.01 * v) & (v > v_min)
        run = best = 0
        for x in locked:
            run = run + 1 if x else 0
            best = max(best, run)
        worst = max(worst, best * dt)
    return worst


ABS_STOP_CAR = "saab-93-ehb"  # the car (preset name prefix) whose road tests give the ABS stopping distance


def abs_checks(p: PlantParams) -> list[Check]:
    out = []
    if p.abs is None or p.abs.enabled != "yes":
        out += _na(ABS_ROWS[:5], "this car's ABS is off or absent")
    else:
        v0 = 100.0 / 3.6
        sc = cycles.panic_stop(v0, pedal_travel_m=0.11, pedal_rate_mps=1.0, hold_s=0.5, dt_s=0.001)
        res = simulate(p, sc, log_period_s=0.001)
        t = res.signal("time_s")[0]
        x = res.signal("distance_m")[0]
        v = res.signal("speed_mps")[0]
        t_brake = _first(t, res.signal("oem_pressure_front_pa")[0] > 1e5)
        x0 = float(np.interp(t_brake, t, x))
        stop = _first(t, v < 0.05)
        if p.name.startswith(ABS_STOP_CAR):
            out.append(ABS_ROWS[0](float(np.interp(stop, t, x)) - x0 if math.isfinite(stop) else math.nan))
        else:
            out += _na(ABS_ROWS[:1], f"the published stopping distances are the Saab 9-3's ({ABS_STOP_CAR})")
        for row, road in zip(ABS_ROWS[1:5], ("wet", "snow", "ice", "split:dry:ice"), strict=True):
            res = simulate(p, sc, road=road, log_period_s=0.002, duration_s=min(sc.duration_s, 25.0))
            out.append(row(_locked_time_s(res)))
    if p.has_ehb:
        q = p.replace(**{"abs.enabled": "no"}) if p.abs is not None else p
        res = simulate(q, cycles.ehb_step(160e5, corners=(0, 1, 2, 3), t_on_s=0.5, t_off_s=3.5, duration_s=4.0),
                       log_period_s=0.002)
        out.append(ABS_ROWS[5](1.0 if _locked_time_s(res, v_min=1.0) > 0.2 else 0.0))
    else:
        out += _na(ABS_ROWS[5:], "this car has no EHB")
    return out


# ----------------------------------------------------------------------------------------------- 6.4.3
_S643 = ("thesis 6.4.3, figs. 65-72, over the 6.3.3.3 lap (fig. 59) repeated until disc and pad pass 200 degC, "
         "OEM braking only and EHB braking")
_R643 = ("the estimator is the thesis software with the friction it measured by the 6.3.1/6.3.2 procedure on the "
         "plant; the plant's friction follows the pad-disc contact temperature, which the estimator lacks")
TORQUE_ERROR_ROWS = [
    Row("torque estimate error, OEM brakes, constant mu (median |error| while braking)", 20.0, "%", 5.0, "abs",
        _S643, "predicted", "the thesis reports 15-25 % over a braking instance; " + _R643),
    Row("torque estimate error, EHB brakes, constant mu (median |error| while braking)", 11.5, "%", 3.5, "abs",
        _S643, "predicted", "the thesis reports 8-15 % over a braking instance; " + _R643),
    Row("torque estimate error, OEM brakes, mu(T) and heat model (95th percentile)", 10.0, "%", 0.0, "max",
        _S643, "predicted", "'constantly below 10 %'; " + _R643),
    Row("torque estimate error, EHB brakes, mu(T) and heat model (95th percentile)", 8.0, "%", 0.0, "max",
        _S643, "predicted", "'constantly below 8 %'; " + _R643),
]
HOT_C = 200.0  # thesis 6.3.3.3: 'repeated until both pad and disc temps were exceeding 200 degC'


def lap_cycle(n_laps: int = 8, decel_mps2: float = 3.0, dt_s: float = 0.1) -> Scenario:
    """Thesis 6.3.3.3 test-track lap (fig. 59): brake 120 -> 70 km/h, accelerate to 100, brake to 70, brake
    70 -> 40, accelerate to 120; repeated n_laps times (the thesis ran it until the brakes passed 200 degC).
    meta["lap_s"]: one lap's duration (the first lap starts at 5 s)."""
    kmh = 1.0 / 3.6
    legs = [(120, 70, -decel_mps2), (70, 100, 2.0), (100, 70, -decel_mps2), (70, 70, 0.0), (70, 40, -decel_mps2),
            (40, 120, 2.0), (120, 120, 0.0)]
    knots = [(0.0, 120 * kmh), (5.0, 120 * kmh)]
    tk = 5.0
    for _ in range(int(n_laps)):
        for v_a, v_b, a in legs:
            tk += abs(v_b - v_a) * kmh / abs(a) if a else 5.0
            knots.append((tk, v_b * kmh))
    kt = np.array([k[0] for k in knots])
    t = cycles.uniform_time_s(float(kt[-1]), dt_s)
    v = np.interp(t, kt, [k[1] for k in knots])
    return Scenario(name="thesis_lap", time_s=t, target_speed_mps=v, grade=np.zeros_like(t), mode="follow",
                    initial_speed_mps=120 * kmh,
                    meta={"source": "thesis 6.3.3.3, fig. 59", "lap_s": (float(kt[-1]) - 5.0) / int(n_laps)})


def measured_friction(p: PlantParams) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The friction curves the thesis's procedure (6.3.1 / 6.3.2, fig. 52: constant 30 bar from 25 m/s, mu from
    the torque wheel by Eq 3.1, averaged over the brake against the disc temperature) measures on this plant:
    {"ehb": (disc temperatures degC, mu), "oem": (...)} for the front pads."""
    return {s: _constant_pressure_runs(p, s, 30e5, PROCEDURE_TEMPS_C) for s in ("ehb", "oem")}


def estimator_belief(p: PlantParams, constant: bool, curves: dict | None = None) -> PlantParams:
    """The thesis software's friction parameters, set from the curves its procedure measured (measured_friction):
    the EHB parabola fitted through the runs and the OEM front table through them (mu(T)), or, with constant,
    each curve's average over its runs ('the average of friction curves', 6.4.3). Rear OEM pads stay constant
    as the thesis assumes (6.3.2). Everything else is the plant's preset (the calibrated heat model)."""
    curves = curves or measured_friction(p)
    te, me = curves["ehb"]
    to, mo = curves["oem"]
    if constant:
        ov = {"ehb.pad_mu_peak": float(np.mean(me)), "ehb.pad_mu_curvature_per_k2": 0.0,
              "oem_brake.front_pad_mu_vs_temperature": [[-40.0, float(np.mean(mo))], [1000.0, float(np.mean(mo))]]}
    else:
        q = np.polyfit(te, me, 2)
        t_peak = float(np.clip(-q[1] / (2.0 * q[0]), 0.0, 800.0)) if q[0] < 0 else float(te[np.argmax(me)])
        ov = {"ehb.pad_mu_peak": float(np.polyval(q, t_peak)), "ehb.pad_mu_peak_temperature_c": t_peak,
              "ehb.pad_mu_curvature_per_k2": float(max(-q[0], 0.0)),
              "oem_brake.front_pad_mu_vs_temperature": [[-40.0, float(mo[0])], *([float(a), float(b)] for a, b in
                                                                                 zip(to, mo, strict=True)),
                                                        [1000.0, float(mo[-1])]]}
    return p.replace(**ov) if p.has_ehb else p


def torque_estimate_errors(p: PlantParams, belief: PlantParams, system: str, max_laps: int = 12) -> np.ndarray:
    """Thesis 6.4.3 on the front-left corner: the chain (the estimator, with `belief`) against the plant (the
    truth) over the lap cycle from cold, lap after lap until the plant's disc surface and pad pass HOT_C.

    system "oem": the driver brakes with the OEM brakes alone; error = (Eq 3.1 torque from the measured OEM
    pressure with the chain's mu - true OEM torque) / true. "ehb": the chain asks the EHB for the lap's braking
    torque (front axle, as much as the emulated motor's regen limit allows; the driver's OEM brakes give the
    rest); error = (asked torque 0.15 s earlier, the unit's dead time and rise - true EHB torque) / true, on
    samples where the ask is steady. Samples where that brake gives more than 150 Nm. Returns |errors| in %."""
    from . import driveline as D
    from .chain import EmulationChain

    if system not in ("oem", "ehb"):
        raise ValueError(f"system = {system!r}: expected 'oem' or 'ehb'")
    sc = lap_cycle(max_laps)
    plant = Plant(p)
    plant.reset(sc)
    ch = EmulationChain(belief, D.load_driveline_preset("default"))
    steps = int(round(ch.dt_s / plant.dt_s))
    acc = np.gradient(sc.target_speed_mps, sc.dt_s)
    wheel_nm_per_mps2 = float(np.mean(p.chassis.mass_kg)) * float(np.mean(p.wheel.front_rolling_radius_m))
    lag = max(1, int(round(0.15 / ch.dt_s)))
    per_lap = int(round(sc.meta["lap_s"] / ch.dt_s))
    first = int(round(5.0 / ch.dt_s))
    surf, pad = LOG_INDEX["disc_surface_temperature_fl_c"], LOG_INDEX["oem_pad_temperature_fl_c"]
    req = np.zeros((1, ch.n_motors))
    asked: list[float] = []
    err: list[float] = []
    for k in range(int(round(sc.duration_s / ch.dt_s))):
        if system == "ehb":
            decel = -float(np.interp(plant.state["t"][0] + 0.15, sc.time_s, acc))
            req[:] = decel * wheel_nm_per_mps2 / ch.n_motors if decel > 0.3 else 0.0
        end_of_lap = k >= first and (k + 1 - first) % per_lap == 0
        lg = plant.new_log(1) if end_of_lap else None
        preq = ch.step_measured(plant.meas, req)
        plant.advance(steps, ehb_request_pa=preq, log=lg, log_stride=steps if end_of_lap else 0)
        if system == "oem":
            true, est = float(plant.state["t_oem"][0, 0]), float(ch.state["t_oem"][0, 0])
            if true > 150.0:
                err.append((est - true) / true)
        else:
            asked.append(float(ch.state["t_ehb"][0, 0]))
            true = float(plant.state["t_ehb"][0, 0])
            if len(asked) > lag:
                ask = asked[-1 - lag]
                if true > 150.0 and abs(asked[-1] - ask) < 0.02 * max(ask, 1.0):
                    err.append((ask - true) / true)
        if end_of_lap and lg[0, 0, surf] > HOT_C and lg[0, 0, pad] > HOT_C:
            break
    return 100.0 * np.abs(np.asarray(err))


def torque_error_checks(p: PlantParams) -> list[Check]:
    if not p.has_ehb:
        return _na(TORQUE_ERROR_ROWS, "the estimate drives the EHB, which this car lacks")
    curves = measured_friction(p)
    const, mu_t = estimator_belief(p, True, curves), estimator_belief(p, False, curves)
    q = lambda a, pc: float(np.percentile(a, pc)) if a.size else math.nan  # noqa: E731
    return [TORQUE_ERROR_ROWS[0](q(torque_estimate_errors(p, const, "oem"), 50)),
            TORQUE_ERROR_ROWS[1](q(torque_estimate_errors(p, const, "ehb"), 50)),
            TORQUE_ERROR_ROWS[2](q(torque_estimate_errors(p, mu_t, "oem"), 95)),
            TORQUE_ERROR_ROWS[3](q(torque_estimate_errors(p, mu_t, "ehb"), 95))]


# ----------------------------------------------------------------------------------------------- ch. 7, 4.10
_S7 = "thesis ch. 7, figs. 76-77 (k = 0.4, test circuit; here 600 s of WLTC)"
DRIVELINE_ROWS = [
    Row("ch. 7, k = 0.4: share of samples at the propulsion limit over share at the regen limit", 1.0, "-", 0.0,
        "min", _S7, "predicted", "'the motor is reaching its limit during propulsion more frequently than "
        "during regeneration': a ratio above 1"),
    Row("ch. 7, k = 0.4: net SOC change over the drive", -1.0, "%", 1.0, "abs", _S7, "predicted",
        "'negative, although quite small': between -2 and 0 %"),
    Row("economy: thesis formula C against battery energy per distance", 0.0, "kWh/100km", 0.0, "abs",
        "thesis 4.10 (formula C) over the same drive", "predicted",
        "C counts charge at V_b,max; the battery delivers it at its working voltage (15 %)"),
    Row("economy: thesis formula R against usable energy / energy drawn per distance", 0.0, "km", 0.0, "abs",
        "thesis 4.10 (formula R) over the same drive", "predicted",
        "R scales the SOC used (charge); energy also varies with the voltage (15 %)"),
]


def driveline_checks(p: PlantParams) -> list[Check]:
    """The emulated driveline (thesis 4.5-4.10, ch. 7) with the default driveline preset on this car."""
    from . import driveline as D
    from .chain import EmulationChain, proportional_regen

    dl = D.load_driveline_preset("default")
    plant = Plant(p)
    plant.reset(cycles.load_cycle("wltc3b"))
    ch = EmulationChain(p, dl)
    policy = proportional_regen(0.4)
    steps = int(round(ch.dt_s / plant.dt_s))
    at_drive = at_regen = 0
    for _ in range(int(round(600.0 / ch.dt_s))):
        req = ch.step_measured(plant.meas, policy(plant.meas, ch))
        plant.advance(steps, ehb_request_pa=req)
        lim = ch._limits[0, 0]
        tq = float(ch.state["motor_torque"][0, 0])
        at_drive += tq > 0.0 and tq >= 0.98 * float(lim["max_drive_torque_nm"])
        at_regen += tq < 0.0 and -tq >= 0.98 * float(lim["max_regen_torque_nm"])
    acc = ch.energy_accounts_j()
    bs = ch.battery_state
    soc0, soc1 = float(ch.initial_soc_percent[0]), float(bs["soc_percent"][0])
    rng, cons = (float(x[0]) for x in ch.economy())
    dist = float(acc["distance_m"][0])
    e_term = float(acc["battery_terminal"][0])
    cons_int = e_term / 3.6e6 / (dist / 1e5)
    b = dl.battery
    cells = float(np.mean(b.cells_in_series))
    ocv = np.asarray(b.ocv_vs_soc_cell_v)
    socs = np.linspace(float(np.mean(b.soc_min_percent)), float(np.mean(b.soc_max_percent)), 201)
    cell_v = D.pack_ocv_v(D.battery_records(b, 1)[0], socs, ocv[:, 0], ocv[:, 1]) / cells
    usable_j = float(np.mean(b.capacity_ah)) * 3600.0 * cells * float(np.trapezoid(cell_v, socs / 100.0))
    range_int = usable_j / (e_term / dist) / 1000.0 if e_term > 0 else math.inf
    r_c = DRIVELINE_ROWS[2]
    r_r = DRIVELINE_ROWS[3]
    return [
        DRIVELINE_ROWS[0](at_drive / max(at_regen, 1) if at_drive else 0.0),
        DRIVELINE_ROWS[1](soc1 - soc0),
        Check(r_c.check, cons_int, cons, r_c.unit, 0.15 * abs(cons_int), "abs", r_c.source, r_c.kind, r_c.reason),
        Check(r_r.check, range_int, rng / 1000.0, r_r.unit, 0.15 * abs(range_int), "abs", r_r.source, r_r.kind,
              r_r.reason),
    ]


ALL_CHECKS: list[Callable[[PlantParams], list[Check]]] = [
    ehb_step_checks, ehb_ramp_checks, torque_wheel_checks, friction_checks, disc_model_checks, abs_checks,
    torque_error_checks, driveline_checks]


def run_validation(preset: str = "saab-93-ehb", progress: bool = False) -> list[Check]:
    from tqdm import tqdm

    p = load_preset(preset)
    out: list[Check] = []
    for fn in tqdm(ALL_CHECKS, desc="validate", disable=not progress):
        out += fn(p)
    return out


def format_table(checks: list[Check]) -> str:
    rows = [("check", "kind", "thesis", "ours", "unit", "tolerance", "pass", "why this tolerance / source")]
    for c in checks:
        tol = {"abs": f"+/-{c.tolerance:.3g}", "max": f"<= {c.thesis + c.tolerance:g}",
               "min": f">= {c.thesis - c.tolerance:g}", "n/a": "-"}[c.criterion]
        status = "n/a" if c.passed is None else ("PASS" if c.passed else "FAIL")
        ours = f"{c.ours:.4g}" if math.isfinite(c.ours) else "-"
        rows.append((c.check, c.kind, f"{c.thesis:.4g}", ours, c.unit, tol, status, f"{c.reason} [{c.source}]"))
    w = [max(len(r[k]) for r in rows) for k in range(7)]
    lines = [" | ".join(r[k].ljust(w[k]) for k in range(7)) + " | " + r[7] for r in rows]
    lines.insert(1, "-+-".join("-" * x for x in w) + "-+-" + "-" * 20)
    return "\n".join(lines)
