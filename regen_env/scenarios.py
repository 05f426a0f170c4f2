"""Episode scenarios: a pool of drives (cycle windows and manoeuvres, each with its road) and seeded
randomisation of the car and its starting state per episode."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vehicle import cycles
from vehicle.params import all_sections
from vehicle.scenario import Scenario

ROADS = ("dry", "wet", "snow", "ice", "cobble")


# What a measured drive may fix of its episodes (MeasuredLog.drive_conditions): preset key -> EpisodeDraw field.
CONDITIONS = {"chassis.air_density_kg_m3": "air_density_kg_m3", "sim.ambient_temperature_c": "ambient_temperature_c",
              "battery.initial_soc_percent": "initial_soc_percent"}


def _condition_range(key: str) -> tuple[float, float]:
    sec, name = key.split(".")
    return all_sections()[sec].__dataclass_fields__[name].metadata["range"]


@dataclass(frozen=True)
class Drive:
    """One pool entry: a scenario and the road surfaces an episode of it may be driven on (one drawn).

    conditions: what the drive was measured in, fixed for each of its episodes over the randomisation and the
    preset: keys of CONDITIONS (air density, ambient temperature, first SOC), e.g. a measured log's
    MeasuredLog.drive_conditions(); empty for a drive cycle.
    """

    scenario: Scenario
    roads: tuple[str, ...] = ("dry",)
    weight: float = 1.0
    conditions: dict[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        for k, v in self.conditions.items():
            if k not in CONDITIONS:
                raise ValueError(f"drive {self.scenario.name!r}: condition {k!r} = {v!r}; expected keys of "
                                 f"{list(CONDITIONS)}")
            lo, hi = _condition_range(k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"drive {self.scenario.name!r}: condition {k} = {v!r}; expected a number in "
                                 f"[{lo}, {hi}]")


@dataclass(frozen=True)
class Randomisation:
    """Per-episode ranges, drawn uniformly (None keeps the preset's value).

    Arguments:
        added_mass_kg: payload added to the preset mass.
        ambient_temperature_c: air temperature (brake cooling, initial temperatures).
        disc_temperature_above_ambient_c: initial brake temperatures above the ambient.
        initial_soc_percent: traction battery (emulated or real) state of charge at the start.
    """

    added_mass_kg: tuple[float, float] | None = (0.0, 300.0)
    ambient_temperature_c: tuple[float, float] | None = (-5.0, 35.0)
    disc_temperature_above_ambient_c: tuple[float, float] | None = (0.0, 150.0)
    initial_soc_percent: tuple[float, float] | None = (30.0, 90.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            r = getattr(self, f.name)
            if r is None:
                continue
            if (len(r) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in r)
                    or r[0] > r[1]):
                raise ValueError(f"randomisation {f.name} = {r!r}: expected (low, high) finite with low <= high")

    @classmethod
    def none(cls) -> Randomisation:
        """No randomisation: the preset's car at its ambient, battery at its preset SOC."""
        return cls(None, None, None, None)


@dataclass
class EpisodeDraw:
    """The settings drawn for a batch of episodes (one entry per env)."""

    rows: np.ndarray
    roads: list[str]
    added_mass_kg: np.ndarray | None = None
    ambient_temperature_c: np.ndarray | None = None
    disc_temperature_above_ambient_c: np.ndarray | None = None
    initial_soc_percent: np.ndarray | None = None
    air_density_kg_m3: np.ndarray | None = None  # NaN: the preset's


def window(scenario: Scenario, start_s: float, duration_s: float, name: str | None = None) -> Scenario:
    """A follow-mode cycle cut to [start_s, start_s + duration_s], its time starting again at 0."""
    if scenario.mode != "follow":
        raise ValueError(f"window: scenario {scenario.name!r} is in mode {scenario.mode!r}, expected 'follow'")
    dt = scenario.dt_s
    k0 = int(round(start_s / dt))
    k1 = min(k0 + int(round(duration_s / dt)) + 1, len(scenario.time_s))
    if not 0 <= k0 < k1 - 1:
        raise ValueError(f"window: start_s = {start_s!r} lies outside {scenario.name!r} "
                         f"({scenario.duration_s:.1f} s)")
    v = scenario.target_speed_mps[k0:k1]
    return Scenario(name=name or f"{scenario.name}[{k0 * dt:.0f}s+{(k1 - k0 - 1) * dt:.0f}s]",
                    time_s=scenario.time_s[: k1 - k0] - scenario.time_s[0], target_speed_mps=v.copy(),
                    grade=scenario.grade[k0:k1].copy(), mode="follow", initial_speed_mps=float(v[0]),
                    meta={"source": f"window of {scenario.name}", "start_s": k0 * dt})


def with_grade(scenario: Scenario, grade: float) -> Scenario:
    """The scenario on a constant grade (rise over run)."""
    return dataclasses.replace(scenario, name=f"{scenario.name}@{100 * grade:+.1f}%",
                               grade=np.full_like(scenario.grade, grade))


# Whole cycles held out of training (the held-out suite; the BMW i3 speed traces are held out too, as a folder).
HELD_OUT_CYCLES = ("hwfet", "us06", "nedc", "tsdc")
TRAINING_CYCLES = ("wltc3b", "wltc3a", "udds", "ftp75")


def training_pool(seed: int = 0, n_windows: int = 24, window_s: float = 100.0,
                  manoeuvres: bool = True, flat_copies: bool = False) -> list[Drive]:
    """The default training pool: seeded windows of the shipped training cycles (TRAINING_CYCLES; the
    HELD_OUT_CYCLES never appear) and of synthetic cycles on random grades and dry or wet roads, with
    `flat_copies` each window once more on a flat road (a policy trained on the graded windows alone learned
    to regenerate mainly downhill), plus (with `manoeuvres`) panic stops, stops on low friction, repeated
    stops and a long descent."""
    rng = np.random.default_rng([seed, 4242])
    names = TRAINING_CYCLES
    sources = [cycles.load_cycle(n) for n in names]
    sources += [cycles.synthetic_cycle(seed=int(s), duration_s=900.0) for s in rng.integers(0, 2**31, 4)]
    pool, flat = [], []
    for k in range(n_windows):
        src = sources[k % len(sources)]
        start = float(rng.uniform(0.0, max(src.duration_s - window_s, 0.0)))
        w = window(src, start, window_s)
        pool.append(Drive(with_grade(w, float(rng.uniform(-0.04, 0.04))), ("dry", "dry", "wet")))
        if flat_copies:
            flat.append(Drive(with_grade(w, 0.0), ("dry", "dry", "wet")))
    pool += flat
    if not manoeuvres:
        return pool
    for v0 in (20.0, 27.0, 33.0):
        pool.append(Drive(cycles.panic_stop(v0), ("dry", "wet")))
    for road, dec in (("wet", 3.0), ("snow", 1.5), ("ice", 0.8)):
        pool.append(Drive(cycles.stop(v0_mps=15.0, decel_mps2=dec, dt_s=0.1), (road,)))
    pool.append(Drive(cycles.repeated_stops(n_stops=3, dt_s=0.1), ("dry",)))
    pool.append(Drive(cycles.downhill(grade=-0.08, length_m=1500.0), ("dry",), weight=2.0))
    return pool


# the training pool's suites: name -> training_pool's arguments
POOL_SUITES = {"train": {}, "train-driving": {"manoeuvres": False}, "train-flat": {"flat_copies": True},
               "train-flat-driving": {"manoeuvres": False, "flat_copies": True}}
SUITES = ("wltc", "standard", "low-mu", "held-out", *POOL_SUITES)


def held_out_drives(drives: Sequence[Drive]) -> list[str]:
    """Names of the drives that are held out of training, however they were loaded: a HELD_OUT_CYCLES cycle by
    its name, a copy of one under another name (the shipped file's stem, or the same speed trace within
    0.01 m/s), or a measured log of the BMW i3 dataset (vehicle.logs.BMW_I3_SOURCE: its speed traces are held
    out as a folder)."""
    from vehicle.logs import BMW_I3_SOURCE

    stems = {cycles.SHIPPED[c].rsplit(".", 1)[0].lower(): c for c in HELD_OUT_CYCLES}
    traces = {c: cycles.load_cycle(c).target_speed_mps for c in HELD_OUT_CYCLES}
    held = set()
    for d in drives:
        sc = d.scenario
        base = sc.name.split("[")[0].lower()
        same = [c for c, v in traces.items() if len(v) == len(sc.target_speed_mps)
                and float(np.max(np.abs(v - sc.target_speed_mps))) <= 0.01]
        if (base in HELD_OUT_CYCLES or base in stems or same
                or str((sc.meta or {}).get("source", "")) == BMW_I3_SOURCE):
            held.add(sc.name)
    return sorted(held)


def refuse_held_out(drives: Sequence[Drive], what: str) -> None:
    """Raise where a drive is held out of training (held_out_drives): for model selection, which must never
    see them."""
    held = held_out_drives(drives)
    if held:
        shown = held if len(held) <= 6 else [*held[:6], f"... {len(held) - 6} more"]
        raise ValueError(f"{what}: holds the held-out drives {shown}; expected training drives "
                         f"({', '.join(POOL_SUITES)} or your own): selecting on the held-out cycles or the BMW i3 "
                         "drives would choose on the test set")


def evaluation_suite(name: str = "standard", seed: int = 0) -> list[Drive]:
    """Named fixed suites for `regen evaluate` (each drive once, on its first road).

    wltc: the WLTC class 3b on a dry road. standard: WLTC, UDDS, HWFET, a panic stop, stops on wet, snow
    and ice, repeated stops and a long descent. low-mu: stops on wet, snow, ice and a mu-split.
    held-out: the whole HELD_OUT_CYCLES (HWFET, US06, NEDC, the measured TSDC trip with its grade), dry, none
    of which the training pool draws from. train: the training pool (seeded). train-driving: its driving
    windows alone, without the manoeuvres (panic and low-friction stops, where the car alone is ~1 m/s^2 off
    its pedal map). train-flat, train-flat-driving: the same with each driving window also on a flat road.
    """
    if name == "held-out":
        return [Drive(cycles.load_cycle(n)) for n in HELD_OUT_CYCLES]
    if name == "wltc":
        return [Drive(cycles.load_cycle("wltc3b"))]
    # each stop within its road's grip (the ice curve peaks at mu 0.05, 0.49 m/s^2: a 0.8 m/s^2 stop there left
    # every strategy, the car alone included, off the trace and the suite ranking nothing)
    low_mu = [Drive(cycles.stop(v0_mps=15.0, decel_mps2=d, dt_s=0.1), (r,))
              for r, d in (("wet", 3.0), ("snow", 1.5), ("ice", 0.4))]
    if name == "low-mu":
        return low_mu + [Drive(cycles.stop(v0_mps=15.0, decel_mps2=1.5, dt_s=0.1), ("split:dry:ice",))]
    if name == "standard":
        return ([Drive(cycles.load_cycle(n)) for n in ("wltc3b", "udds", "hwfet")]
                + [Drive(cycles.panic_stop(30.0))] + low_mu
                # 1.5 m/s^2 up to 120 km/h, which the thesis car can hold (its default 2 m/s^2 it cannot)
                + [Drive(cycles.repeated_stops(n_stops=5, accel_mps2=1.5, dt_s=0.1)), Drive(cycles.downhill())])
    if name in POOL_SUITES:
        return training_pool(seed, **POOL_SUITES[name])
    raise ValueError(f"suite {name!r}: expected one of {SUITES}")


class EpisodeSampler:
    """Draws episodes from a pool with a randomisation, from a numpy Generator the env owns."""

    def __init__(self, pool: Sequence[Drive], randomisation: Randomisation | None = None) -> None:
        if not pool:
            raise ValueError("scenario pool is empty")
        self.pool = list(pool)
        self.randomisation = randomisation or Randomisation()
        w = np.array([d.weight for d in self.pool], dtype=float)
        if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"drive weights {w.tolist()}: expected finite, >= 0, not all 0")
        self.p = w / w.sum()
        self._condition_keys = {k for d in self.pool for k in d.conditions}

    @property
    def scenarios(self) -> list[Scenario]:
        return [d.scenario for d in self.pool]

    def draw(self, rng: np.random.Generator, n: int, rows: np.ndarray | None = None) -> EpisodeDraw:
        """n episodes; `rows` fixes the pool rows (then each drive's first road), else drawn by weight."""
        fixed = rows is not None
        r = np.asarray(rows, dtype=np.int64) if fixed else rng.choice(len(self.pool), size=n, p=self.p)
        roads = [self.pool[k].roads[0] if fixed else self.pool[k].roads[rng.integers(len(self.pool[k].roads))]
                 for k in r]
        rz = self.randomisation

        def u(rng_range):
            return None if rng_range is None else rng.uniform(rng_range[0], rng_range[1], size=n)

        draw = EpisodeDraw(rows=r, roads=roads, added_mass_kg=u(rz.added_mass_kg),
                           ambient_temperature_c=u(rz.ambient_temperature_c),
                           disc_temperature_above_ambient_c=u(rz.disc_temperature_above_ambient_c),
                           initial_soc_percent=u(rz.initial_soc_percent))
        # a drive's measured conditions win over the draw; NaN where neither fixes a value (the preset's). Set
        # whenever any drive of the pool has the key, so an env leaves one drive's conditions at its next reset
        for key, attr in CONDITIONS.items():
            if key in self._condition_keys:
                fixed_v = np.array([self.pool[k].conditions.get(key, np.nan) for k in r])
                drawn = getattr(draw, attr)
                base = np.full(len(r), np.nan) if drawn is None else drawn
                setattr(draw, attr, np.where(np.isfinite(fixed_v), fixed_v, base))
        return draw
