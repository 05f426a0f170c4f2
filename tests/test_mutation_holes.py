"""Holes the mutation harness found in regen_env (tools/mutants.py, mutants/regen_env.toml): evaluate's episode
returns per policy and the step-in gain, each checked against a reference built without the code under test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.evaluate import rollout
from agents.registry import make_policy
from regen_env.core import RegenCore, car_setup
from regen_env.metrics import TRACE_ARRAYS, MetricSettings, Trace, episode_metrics
from regen_env.scenarios import Drive, Randomisation
from vehicle import cycles

POLICIES = ("proportional-0.4", "no-regen")
PERIOD_S = 0.01  # 4 envs x 10 physics steps per call: the serial control loop (plant.PARALLEL_MIN_ENV_STEPS)


@pytest.fixture(scope="module")
def drives() -> list[Drive]:
    # two drives of different length, so that one env's episode ends while the other's runs on
    return [Drive(cycles.stop(v0_mps=12.0, decel_mps2=3.0, hold_s=1.0, dt_s=0.1)),
            Drive(cycles.constant_pedal_stop(v0_mps=20.0, pedal_travel_m=0.05, hold_s=1.0))]


def stepped_returns(drives: list[Drive]) -> dict[str, np.ndarray]:
    """The reference: the same envs (policy-major, one per policy and drive, seed 0) stepped by hand, each env
    summing its step rewards up to the end of its own episode."""
    setup = car_setup("saab-93-ehb")
    n_d = len(drives)
    core = RegenCore(setup, len(POLICIES) * n_d, PERIOD_S, pool=drives, randomisation=Randomisation.none(),
                     max_episode_steps=0, seed=0)
    core.reset_envs(rows=list(range(n_d)) * len(POLICIES))
    pols = [make_policy(p) for p in POLICIES]
    for p in pols:
        p.bind(core.spec, n_d)
        p.reset()
    total = np.zeros(core.n)
    done = np.zeros(core.n, dtype=bool)
    n_steps = int(math.ceil(max(d.scenario.duration_s for d in drives) / PERIOD_S)) + 1
    for _ in range(n_steps):
        core.step(np.concatenate([p.act(core.obs.out[j * n_d:(j + 1) * n_d]) for j, p in enumerate(pols)]))
        total += np.where(done, 0.0, core.reward)
        done |= core.terminated | core.truncated
        if done.all():
            break
    assert done.all()
    return {p: total[j * n_d:(j + 1) * n_d] for j, p in enumerate(POLICIES)}


@pytest.fixture(scope="module")
def rolled(drives):
    return rollout(POLICIES, drives, control_period_s=PERIOD_S, seed=0)


def test_evaluate_returns_are_each_policys_summed_step_rewards(drives, rolled):
    _, returns = rolled
    assert set(returns) == set(POLICIES)
    ref = stepped_returns(drives)
    # the policies differ enough that a swap or a return counted past the episode end shows
    assert abs(ref[POLICIES[0]].sum() - ref[POLICIES[1]].sum()) > 1e-3 * np.abs(ref[POLICIES[1]]).sum()
    for p in POLICIES:
        np.testing.assert_allclose(returns[p], ref[p], rtol=1e-9, atol=1e-12)


def ramp_trace(dt: float, pedal_rate_mps: float, gain_mps2_per_m: float, decel0_mps2: float, n: int) -> Trace:
    """Pedal ramping at pedal_rate_mps from 0; deceleration decel0 + gain * pedal; 15 m/s throughout."""
    t = np.arange(n) * dt
    pedal = np.minimum(pedal_rate_mps * t, 0.1)
    arrays = {k: np.zeros(n) for k in TRACE_ARRAYS}
    arrays.update(speed_mps=np.full(n, 15.0), soc_percent=np.full(n, 50.0), pedal_travel_m=pedal,
                  accel_mps2=-(decel0_mps2 + gain_mps2_per_m * pedal))
    meta = dict(front_static_load_fraction=0.6, cg_height_m=0.55, wheelbase_m=2.7, gravity_mps2=9.81,
                soc_max_percent=60.0, soc_min_percent=40.0, battery_max_voltage_v=400.0, battery_capacity_ah=8.0)
    return Trace.from_arrays(dt, arrays, meta)


@pytest.mark.parametrize("dt", [0.01, 0.02])
def test_step_in_gain_on_a_ramped_pedal(dt):
    """Thesis 7: gain = (decel(t_a + W) - decel(t_a)) / pedal(t_a + W), t_a where the pedal rises through the
    braking threshold. On pedal = rate t and decel = d0 + k pedal that is k (p(t_a + W) - p(t_a)) / p(t_a + W),
    worked here on the sample grid."""
    s = MetricSettings()
    rate, k, d0 = 0.04, 80.0, 0.3
    tr = ramp_trace(dt, rate, k, d0, n=int(round(3.0 / dt)))
    # first sample at or above the threshold, and the sample one window later
    i_a = int(math.ceil(s.braking_pedal_min_m / (rate * dt) - 1e-9))
    w = int(math.floor(s.step_in_window_s / dt + 1e-9))
    p_a, p_e = rate * dt * i_a, rate * dt * (i_a + w)
    expected = k * (p_e - p_a) / p_e
    m = episode_metrics(tr, s)
    assert m["n_brake_applications"] == 1.0
    assert m["step_in_gain_mps2_per_m"] == pytest.approx(expected, rel=1e-9)
    # it is not the gain of the map itself (k) on a ramp, and the start-of-window pedal would give far more
    assert expected < 0.7 * k and k * (p_e - p_a) / p_a > 2.0 * expected


def test_braking_energy_of_a_stop_is_bracketed_by_the_kinetic_energy(drives, rolled):
    """The constant-pedal stop from 20 m/s: the brakes take at most the kinetic energy of the 1880 kg car and its
    wheels (0.5 m v^2 + 0.5 sum J w^2) less what drag and rolling resistance took over the stopping distance
    (at least c_r m g d), and at least 80 % of it: the car stops in gear, so engine braking and tyre slip take
    the rest (measured 14 %), for either policy."""
    car = car_setup("saab-93-ehb").car
    m, w = car.chassis, car.wheel
    v0 = drives[1].scenario.initial_speed_mps
    ke = 0.5 * m.mass_kg * v0**2 + v0**2 * (w.front_inertia_kg_m2 / w.front_rolling_radius_m**2
                                            + w.rear_inertia_kg_m2 / w.rear_rolling_radius_m**2)
    for p in POLICIES:
        t = rolled[0][p][1]
        assert t.speed_mps[-1] < 0.1
        dist = t.distance_m[-1] - t.distance_m[0]
        rolling = m.rolling_resistance_coefficient * m.mass_kg * m.gravity_mps2 * dist
        assert 0.8 * ke <= t.braking_energy_j[-1] <= ke - rolling, p


def _reward_once(core: RegenCore, **state) -> np.ndarray:
    """The compiled reward of env 0 after setting plant state fields by hand (a scripted period)."""
    from regen_env.reward import reward_env

    p = core.plant
    st = p.state
    for k, v in state.items():
        st[k][0] = v
    p_, bev, w, period, sc_grade, px, py, prev_e, prev_a, band, terms, out_band, reward = core._loop_args[5]
    reward_env(0, st, p_, core.chain.state, bev, w, period, p.sc_row, sc_grade, p.sc_dt, p.sc_len, px, py, prev_e,
               prev_a, band, 1, terms, out_band, reward)
    return terms[0].copy()


@pytest.mark.parametrize("car", ["saab-93-ehb", "bev-compact"])
def test_each_reward_term_alone_on_a_scripted_period(car):
    """Each term w x^2 dt by hand: rear braking slip 0.25 (threshold 0.10) costs slip_per_s x 0.15 x period;
    the same slip on the front wheels costs nothing; a jump of 2 m/s^2 within the jerk window, brake pedal
    released under throttle, costs jerk_per_mps3_sq_s x (2 / window)^2 x period and no deceleration-error
    term; off both pedals (coasting) the deceleration error counts: 1 m/s^2 more deceleration at a steady
    acceleration raises sqrt(term / (w period)) by exactly 1 m/s^2; all-rear braking at
    2 m/s^2 costs the rear axle's adhesion utilisation beyond the front's (UN R13-H), the ideal split nothing."""
    from regen_env.reward import JERK_WINDOW_S, RewardWeights

    core = RegenCore(car_setup(car), 1, control_period_s=0.05)
    core.reset_envs()
    w = RewardWeights()
    period = core.control_period_s
    window = max(core._prev_a.shape[1] * period, period)
    assert window == pytest.approx(max(JERK_WINDOW_S, period))
    core._prev_a[:] = 0.0
    rear = _reward_once(core, slip=np.array([0.0, 0.0, -0.25, -0.05]), a=0.0, pedal=0.0, throttle=0.3)
    assert rear[2] == pytest.approx(w.slip_per_s * 0.15 * period, rel=1e-12)
    assert rear[1] == 0.0
    front = _reward_once(core, slip=np.array([-0.25, -0.25, 0.0, 0.0]), a=0.0, pedal=0.0)
    assert front[2] == 0.0
    core._prev_a[:] = 0.0
    jerk = _reward_once(core, slip=np.zeros(4), a=-2.0, pedal=0.0, throttle=0.3)
    assert jerk[1] == pytest.approx(w.jerk_per_mps3_sq_s * (2.0 / window) ** 2 * period, rel=1e-12)
    assert jerk[2] == 0.0
    errors = []
    for a in (-4.0, -5.0):  # coasting at 10 m/s, no jerk: the term is w (-a - lift-off reference)^2 period
        core._prev_a[:] = a
        coast = _reward_once(core, slip=np.zeros(4), a=a, pedal=0.0, throttle=0.0, v=10.0)
        errors.append(math.sqrt(coast[1] / (w.decel_error_per_mps2_sq_s * period)))
    assert errors[0] > 1.0 and errors[1] - errors[0] == pytest.approx(1.0, rel=1e-9)
    # UN R13-H: all-rear braking at 2 m/s^2 costs rear_adhesion_per_s x f_rear x period, f_rear = z / psi_rear;
    # the ideal split costs nothing, and so does all-rear at 1 m/s^2 (z = 0.10, below the rule's 0.15)
    ch = core.setup.car.chassis
    f0, hl, g = (float(np.mean(x)) for x in (ch.front_static_load_fraction, ch.cg_height_m / ch.wheelbase_m,
                                             ch.gravity_mps2))
    z = 2.0 / g
    psi_f = f0 + hl * z
    torque = lambda front, rear: np.array([front, front, rear, rear])  # noqa: E731
    rear_only = _reward_once(core, a=-2.0, t_oem=torque(0.0, 300.0), t_ehb=np.zeros(4), td=np.zeros(4))
    assert rear_only[2] == pytest.approx(w.rear_adhesion_per_s * z / (1.0 - psi_f) * period, rel=1e-9)
    r = np.asarray(core.plant.kp["radius"][0])  # the ideal split of the force: rear share 1 - psi_f
    front_t, rear_t = psi_f * 300.0 * r[0], (1.0 - psi_f) * 300.0 * r[2]
    ideal = _reward_once(core, a=-2.0, t_oem=torque(front_t, rear_t))
    assert ideal[2] == pytest.approx(0.0, abs=1e-9)
    low = _reward_once(core, a=-1.0, t_oem=torque(0.0, 300.0))
    assert low[2] == 0.0


def test_every_curated_mutant_still_applies_to_the_tree():
    """A change to a mutated line (a preset table, a kernel expression) must carry its mutant along: a mutant
    whose `old` text no longer occurs exactly once is refused by the harness, and CI's fast subset with it."""
    import importlib.util
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("mutants_tool", root / "tools" / "mutants.py")
    tool = importlib.util.module_from_spec(spec)
    sys.modules["mutants_tool"] = tool  # its dataclasses look their module up there
    spec.loader.exec_module(tool)
    mutants = tool.load_mutants(root)  # raises MutantError naming the stale mutant
    assert len(mutants) >= 40 and len({m.id for m in mutants}) == len(mutants)
    assert any(m.fast for m in mutants)
