"""The baseline strategies (agents/baselines.py) on hand-built specs and synthetic observations (no simulation)."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from agents import (
    BASELINES,
    NEGATIVE_CONTROLS,
    BrakingOnly,
    CoastRegen,
    ConstantRegen,
    ControlSpec,
    LiftOffOnly,
    NoRegen,
    PanicRampOut,
    Policy,
    ProportionalRegen,
    RandomToggle,
    RearAdhesionCap,
    RearAdhesionLimit,
    RegenUnderThrottle,
    RetarderRegen,
    SlipRampOut,
    SpeedGainRegen,
    SpeedScheduledRegen,
    WithheldUnderThrottle,
    make_policy,
)

PEAK_NM = 1650.0
POWER_W = 60e3
RADIUS_M = 0.31
MASS_KG = 1880.0
DT = 0.01

BASE_NAMES = ("vehicle_speed_mps", "longitudinal_accel_mps2", "brake_pedal_travel_m", "brake_pedal_rate_mps",
              "throttle", "oem_pressure_front_pa", "oem_pressure_rear_pa", "oem_brake_torque_nm",
              "slip_fl", "slip_fr", "slip_rl", "slip_rr", "soc_percent")
DISC_NAMES = tuple(f"chain_disc_temperature_{c}_c" for c in ("fl", "fr", "rl", "rr"))


def names(n_motors: int) -> tuple[str, ...]:
    motors = tuple(f"motor{m}_{k}" for m in range(n_motors)
                   for k in ("winding_temperature_c", "regen_available_nm", "regen_torque_nm"))
    return BASE_NAMES + motors + DISC_NAMES + ("abs_active",)


def make_spec(n_motors: int = 1, order: tuple[str, ...] | None = None, peak=None) -> ControlSpec:
    return ControlSpec(observation_names=order or names(n_motors), n_motors=n_motors,
                       peak_wheel_torque_nm=tuple(peak or (PEAK_NM,) * n_motors),
                       peak_regen_power_w=(POWER_W,) * n_motors, wheel_radius_m=RADIUS_M,
                       vehicle_mass_kg=MASS_KG, pedal_travel_max_m=0.12, control_period_s=DT)


def envelope(speed_mps: float) -> float:
    """One motor's regen bound at the wheels: min(peak, P / omega)."""
    return min(PEAK_NM, POWER_W * RADIUS_M / speed_mps)


def make_obs(spec: ControlSpec, n: int = 1, avail=PEAK_NM, **signals) -> np.ndarray:
    """(n, n_obs) float32, 0 except the named signals (scalars or (n,) arrays); every motor's availability
    is `avail` unless a motor{m}_regen_available_nm is given."""
    obs = np.zeros((n, len(spec.observation_names)), dtype=np.float32)
    defaults = {"vehicle_speed_mps": 20.0, "soc_percent": 60.0}
    defaults.update({f"motor{m}_regen_available_nm": avail for m in range(spec.n_motors)})
    for k, v in {**defaults, **signals}.items():
        obs[:, spec.index(k)] = v
    return obs


def all_policies() -> list:
    return [factory() for factory in BASELINES.values()] + [
        RandomToggle(), SlipRampOut(CoastRegen()), PanicRampOut(SpeedScheduledRegen()), ConstantRegen(),
        RegenUnderThrottle(), WithheldUnderThrottle(ConstantRegen(0.7)), BrakingOnly(CoastRegen()),
        LiftOffOnly(CoastRegen()), PanicRampOut(SlipRampOut(ProportionalRegen())), RetarderRegen(),
        SpeedGainRegen(),
        make_policy("proportional-0.3+panic")]


def rear_spec(n_motors: int = 1, **kw) -> ControlSpec:
    """make_spec with a rear-driven chassis: h 0.5 m, L 2.5 m, half the load on the front axle at rest, the
    rear calipers half the front's gain."""
    return dataclasses.replace(make_spec(n_motors), **{
        "regen_axle": "rear", "cg_height_m": 0.5, "wheelbase_m": 2.5, "front_static_load_fraction": 0.5,
        "oem_brake_gain_m3": (5e-4, 2.5e-4), "gravity_mps2": 9.81, **kw})


# ------------------------------------------------------------------------------------------------ protocol


@pytest.mark.parametrize("policy", all_policies(), ids=lambda p: p.name)
def test_every_strategy_is_a_policy_and_returns_float64_in_range(policy):
    assert isinstance(policy, Policy)
    rng = np.random.default_rng(1)
    for n_motors in (1, 2):
        spec = make_spec(n_motors)
        assert policy.bind(spec, 8) is policy
        policy.reset()
        for _ in range(20):
            obs = make_obs(spec, 8, vehicle_speed_mps=rng.uniform(-1, 40, 8), throttle=rng.uniform(0, 0.05, 8),
                           brake_pedal_travel_m=rng.uniform(0, 0.12, 8),
                           brake_pedal_rate_mps=rng.uniform(-0.5, 0.5, 8),
                           oem_brake_torque_nm=rng.uniform(-100, 2e4, 8), slip_rl=rng.uniform(-0.3, 0, 8),
                           oem_pressure_front_pa=rng.uniform(0, 2e7, 8))
            a = policy.act(obs)
            assert a.shape == (8, n_motors) and a.dtype == np.float64
            assert np.all((a >= 0.0) & (a <= 1.0))


def test_act_or_reset_before_bind_raise_runtime_error():
    for p in (NoRegen(), CoastRegen(), SlipRampOut(ProportionalRegen())):
        with pytest.raises(RuntimeError, match="bind"):
            p.act(np.zeros((1, len(names(1))), dtype=np.float32))
        with pytest.raises(RuntimeError, match="bind"):
            p.reset()


@pytest.mark.parametrize("bad_shape", [(3, len(names(1))), (2, len(names(1)) + 1), (len(names(1)),), (2, 1, 5)])
def test_act_refuses_an_observation_of_the_wrong_shape(bad_shape):
    spec = make_spec(1)
    for p in (NoRegen(), ProportionalRegen(), PanicRampOut(SlipRampOut(CoastRegen()))):
        p.bind(spec, 2)
        with pytest.raises(ValueError, match="shape"):
            p.act(np.zeros(bad_shape, dtype=np.float32))


def test_bind_looks_columns_up_by_name_not_position():
    spec = make_spec(2)
    shuffled = make_spec(2, order=tuple(np.random.default_rng(3).permutation(list(names(2)))))
    rng = np.random.default_rng(4)
    signals = dict(vehicle_speed_mps=rng.uniform(0, 35, 16), oem_brake_torque_nm=rng.uniform(0, 3000, 16),
                   brake_pedal_travel_m=rng.uniform(0, 0.02, 16), throttle=rng.uniform(0, 0.03, 16),
                   motor0_regen_available_nm=rng.uniform(0, 1650, 16),
                   motor1_regen_available_nm=rng.uniform(0, 1650, 16))
    for make in (ProportionalRegen, CoastRegen, SpeedScheduledRegen, lambda: SlipRampOut(ProportionalRegen())):
        p, q = make().bind(spec, 16), make().bind(shuffled, 16)
        for _ in range(3):
            a, b = p.act(make_obs(spec, 16, **signals)), q.act(make_obs(shuffled, 16, **signals))
            np.testing.assert_array_equal(a, b)
        assert np.any(a > 0)


def test_bind_refuses_a_spec_without_a_needed_signal():
    order = tuple(n for n in names(1) if n != "oem_brake_torque_nm")
    with pytest.raises(KeyError, match="oem_brake_torque_nm"):
        ProportionalRegen().bind(make_spec(1, order=order), 1)
    with pytest.raises(ValueError, match="n_envs"):
        NoRegen().bind(make_spec(1), 0)


# ------------------------------------------------------------------------------------------ the strategies


def test_no_regen_is_zero():
    spec = make_spec(2)
    a = NoRegen().bind(spec, 3).act(make_obs(spec, 3, oem_brake_torque_nm=5000.0))
    np.testing.assert_array_equal(a, np.zeros((3, 2)))


@pytest.mark.parametrize("n_motors", [1, 2])
@pytest.mark.parametrize("k", [0.4, 0.2, 1.0])
def test_proportional_is_k_times_oem_torque_split_over_the_motors(n_motors, k):
    spec = make_spec(n_motors)
    t_oem = np.array([0.0, 250.0, 1234.5, 3000.0], dtype=np.float32)
    a = ProportionalRegen(k).bind(spec, 4).act(make_obs(spec, 4, oem_brake_torque_nm=t_oem))
    expected = np.minimum(k * t_oem.astype(np.float64) / n_motors / PEAK_NM, 1.0)
    for m in range(n_motors):
        np.testing.assert_allclose(a[:, m], expected, rtol=1e-12, atol=0)


def test_proportional_normalises_each_motor_by_its_own_peak_and_clips():
    spec = make_spec(2, peak=(1000.0, 2000.0))
    a = ProportionalRegen(0.4).bind(spec, 3).act(make_obs(spec, 3, oem_brake_torque_nm=[1000.0, 1e6, -50.0]))
    np.testing.assert_allclose(a[0], [0.2, 0.1], rtol=1e-12)
    np.testing.assert_array_equal(a[1], [1.0, 1.0])
    np.testing.assert_array_equal(a[2], [0.0, 0.0])


def test_speed_gain_is_c_times_speed_times_oem_torque():
    spec = make_spec(2)
    v = np.array([0.0, 5.0, 10.0, 30.0, np.nan])
    t_oem = np.array([500.0, 500.0, 500.0, 500.0, 500.0])
    p = make_policy("speed-gain-0.04")
    assert isinstance(p, SpeedGainRegen) and p.name == "speed-gain-0.04" and make_policy(p.name).name == p.name
    a = p.bind(spec, 5).act(make_obs(spec, 5, vehicle_speed_mps=v, oem_brake_torque_nm=t_oem))
    expected = 0.04 * np.nan_to_num(v) * 500.0 / 2 / PEAK_NM  # proportional-0.4 at 10 m/s; none at rest or NaN
    np.testing.assert_allclose(a, np.repeat(expected[:, None], 2, axis=1), rtol=1e-6)
    assert np.all(p.act(make_obs(spec, 5, vehicle_speed_mps=20.0, oem_brake_torque_nm=0.0)) == 0.0)
    with pytest.raises(ValueError, match="per speed of 'speed-gain-<c>'"):
        make_policy("speed-gain-0")


def coast_target(n_motors: int) -> float:
    """Coast deceleration 0.6 m/s^2 as each motor's action: m a r / n / peak."""
    return MASS_KG * 0.6 * RADIUS_M / n_motors / PEAK_NM


@pytest.mark.parametrize("n_motors", [1, 2])
def test_coast_regen_ramps_in_at_its_rate_and_reaches_the_coast_target(n_motors):
    spec = make_spec(n_motors)
    p = CoastRegen().bind(spec, 1)
    coasting = make_obs(spec, 1, vehicle_speed_mps=20.0)
    levels = [p.act(coasting)[0] for _ in range(60)]
    target = coast_target(n_motors)
    step = DT / 0.5 * target  # full in ramp_time_s = 0.5 s
    for j, a in enumerate(levels):
        assert a.shape == (n_motors,)
        np.testing.assert_allclose(a, min((j + 1) * step, target), rtol=1e-6)
    assert levels[48][0] < target  # not full before 0.5 s ...
    np.testing.assert_allclose(levels[49], target, rtol=1e-9)  # ... full at 0.5 s


def test_coast_level_is_a_make_policy_name_and_sets_the_coast_target():
    spec = make_spec(1)
    p = make_policy("coast-0.25")
    assert isinstance(p, CoastRegen) and p.decel_mps2 == 0.25 and p.name == "coast-0.25"
    assert make_policy("coast-0.6").name == "coast" == CoastRegen(0.6).name  # one name per strategy
    p.bind(spec, 1)
    for _ in range(60):
        a = p.act(make_obs(spec, 1, vehicle_speed_mps=20.0))[0, 0]
    np.testing.assert_allclose(a, coast_target(1) * 0.25 / 0.6, rtol=1e-9)  # m a r / peak at a = 0.25 m/s^2
    for bad in ("coast-0", "coast--0.2", "coast-x", "coast-nan"):
        with pytest.raises(ValueError, match="deceleration of 'coast-<decel>'"):
            make_policy(bad)


def test_retarder_decelerates_in_proportion_to_speed_with_the_coast_gating():
    spec = make_spec(2)
    p = make_policy("retarder-0.02")
    assert isinstance(p, RetarderRegen) and p.name == "retarder-0.02" and make_policy(p.name).name == p.name
    p.bind(spec, 3)
    v = np.array([5.0, 10.0, 20.0])
    for _ in range(60):
        a = p.act(make_obs(spec, 3, vehicle_speed_mps=v))
    # m (c v) r at the wheels, half per motor: 0.1, 0.2 and 0.4 m/s^2, i.e. the 0.6 m/s^2 coast target scaled
    np.testing.assert_allclose(a, np.repeat((coast_target(2) * 0.02 * v / 0.6)[:, None], 2, axis=1), rtol=1e-9)
    assert np.all(p.act(make_obs(spec, 3, vehicle_speed_mps=v, throttle=0.3)) < a)  # ramps out on the throttle
    slow = RetarderRegen(0.02).bind(spec, 1)
    for _ in range(60):
        assert slow.act(make_obs(spec, 1, vehicle_speed_mps=1.0))[0, 0] == 0.0  # faded out at a stop
    for bad in ("retarder-0", "retarder-x"):
        with pytest.raises(ValueError, match="per speed of 'retarder-<c>'"):
            make_policy(bad)
    with pytest.raises(TypeError, match="decel_per_speed_per_s"):
        RetarderRegen(decel_mps2=0.3)


def test_coast_regen_is_zero_on_the_throttle_and_ramps_out_when_it_is_pressed():
    spec = make_spec(1)
    p = CoastRegen().bind(spec, 1)
    for _ in range(100):
        assert p.act(make_obs(spec, 1, throttle=0.3))[0, 0] == 0.0
    for _ in range(50):
        p.act(make_obs(spec, 1))  # coast to full
    full = coast_target(1)
    out = [p.act(make_obs(spec, 1, throttle=0.3))[0, 0] for _ in range(50)]
    np.testing.assert_allclose(out[:10], full * (1 - DT / 0.5 * np.arange(1, 11)), rtol=1e-6)
    assert out[48] > 0.0 and out[49] == 0.0


def test_coast_regen_holds_its_level_while_the_driver_brakes():
    spec = make_spec(1)
    p = CoastRegen().bind(spec, 1)
    for _ in range(10):
        p.act(make_obs(spec, 1))  # 20 % of the ramp
    braking = make_obs(spec, 1, brake_pedal_travel_m=0.04, oem_brake_torque_nm=2000.0)
    held = [p.act(braking)[0, 0] for _ in range(30)]
    np.testing.assert_allclose(held, 0.2 * coast_target(1), rtol=1e-6)
    # a pedal inside the dead travel still counts as coasting
    assert p.act(make_obs(spec, 1, brake_pedal_travel_m=0.005))[0, 0] > held[-1]


def test_coast_regen_fades_at_low_speed_and_respects_availability():
    spec = make_spec(1)
    p = CoastRegen().bind(spec, 5)
    obs = make_obs(spec, 5, vehicle_speed_mps=[20.0, 3.0, 2.0, 1.0, 0.5])
    for _ in range(60):
        a = p.act(obs)[:, 0]
    full = coast_target(1)
    np.testing.assert_allclose(a, [full, full, full / 2, 0.0, 0.0], rtol=1e-9, atol=1e-15)
    capped = p.act(make_obs(spec, 5, avail=100.0))[:, 0]
    np.testing.assert_allclose(capped, 100.0 / PEAK_NM, rtol=1e-6)


def test_speed_scheduled_keeps_regen_per_oem_torque_constant_where_proportional_cannot():
    spec = make_spec(1)
    t_oem = MASS_KG * 3.0 * RADIUS_M  # the OEM torque of a 3 m/s^2 stop
    speeds = np.array([30.0, 10.0])
    avail = np.array([envelope(30.0), envelope(10.0)])  # what the motor can do at each speed
    obs = make_obs(spec, 2, vehicle_speed_mps=speeds, oem_brake_torque_nm=t_oem, motor0_regen_available_nm=avail)

    sched = SpeedScheduledRegen().bind(spec, 2)
    delivered = np.minimum(sched.act(obs)[:, 0] * PEAK_NM, avail)
    ratio = delivered / t_oem
    assert ratio[0] == pytest.approx(ratio[1], rel=1e-6)
    k_eff = envelope(33.0) / (MASS_KG * 3.0 * RADIUS_M)  # the motor's bound at the design speed
    assert sched.k_eff == pytest.approx(k_eff, rel=1e-12) and 0.2 < k_eff < 0.4
    assert ratio[0] == pytest.approx(k_eff, rel=1e-6)

    prop = ProportionalRegen(0.4).bind(spec, 2)
    requested = prop.act(obs)[:, 0] * PEAK_NM
    assert requested[0] > avail[0]  # at 30 m/s the motor cannot give 40 %
    prop_ratio = np.minimum(requested, avail) / t_oem
    assert prop_ratio[0] < 0.95 * prop_ratio[1]
    assert prop_ratio[1] == pytest.approx(0.4, rel=1e-6)


def test_speed_scheduled_two_motors_and_limits():
    spec = make_spec(2)
    sched = SpeedScheduledRegen().bind(spec, 1)
    # two motors hold twice the torque: k_eff = min(0.4, 2 * 563.6 / 1748.4) = 0.4
    assert sched.k_eff == pytest.approx(0.4)
    a = sched.act(make_obs(spec, 1, vehicle_speed_mps=20.0, oem_brake_torque_nm=1000.0))
    np.testing.assert_allclose(a[0], [0.4 * 1000.0 / 2 / PEAK_NM] * 2, rtol=1e-6)
    one = make_spec(1)
    s1 = SpeedScheduledRegen().bind(one, 4)
    a = s1.act(make_obs(one, 4, vehicle_speed_mps=[4.0, 2.5, 1.0, 20.0], oem_brake_torque_nm=1000.0,
                        motor0_regen_available_nm=[PEAK_NM, PEAK_NM, PEAK_NM, 50.0]))[:, 0]
    full = s1.k_eff * 1000.0 / PEAK_NM
    np.testing.assert_allclose(a, [full, full / 2, 0.0, 50.0 / PEAK_NM], rtol=1e-6, atol=1e-15)


def test_random_toggle_is_reproducible_and_switches_at_its_mean_rate():
    spec = make_spec(1)
    n, steps = 64, 10_000  # 100 s at 10 ms
    obs = make_obs(spec, n, oem_brake_torque_nm=1000.0)

    def run(seed):
        p = RandomToggle(k=0.4, mean_period_s=1.0, seed=seed).bind(spec, n)
        return np.array([p.act(obs)[:, 0] for _ in range(steps)])

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    on_value = 0.4 * 1000.0 / PEAK_NM
    assert np.all(np.isclose(a, 0.0) | np.isclose(a, on_value, rtol=1e-6))
    assert np.all(np.isclose(a[0], on_value, rtol=1e-6) | np.isclose(a[0], 0.0))
    switches = np.count_nonzero(np.diff(a > 0, axis=0), axis=0)  # per env
    assert switches.mean() == pytest.approx(100.0, rel=0.1)  # duration / mean period
    assert 0.4 < (a > 0).mean() < 0.6
    assert len(set(map(tuple, (a > 0).T[:, :500]))) == n  # each env has its own switching instants


# -------------------------------------------------------------------------------------------------- wrappers


def test_slip_wrapper_ramps_out_within_ramp_out_and_back_within_ramp_in():
    spec = make_spec(2)
    inner = ProportionalRegen(0.4)
    p = SlipRampOut(inner).bind(spec, 1)
    assert p.name == "proportional-0.4+slip" and p.inner is inner
    full = 0.4 * 2000.0 / 2 / PEAK_NM
    steady = make_obs(spec, 1, oem_brake_torque_nm=2000.0, brake_pedal_travel_m=0.05)
    np.testing.assert_allclose(p.act(steady)[0], [full, full], rtol=1e-6)
    slipping = make_obs(spec, 1, oem_brake_torque_nm=2000.0, brake_pedal_travel_m=0.05, slip_rl=-0.2)
    out = np.array([p.act(slipping)[0, 0] for _ in range(20)])
    assert 0.0 < out[0] < full and np.all(np.diff(out) <= 0)  # a ramp, not a step
    assert out[8] > 0.0 and np.all(out[9:] == 0.0)  # 0 within 0.1 s = 10 periods
    back = np.array([p.act(steady)[0, 0] for _ in range(120)])
    assert np.all(np.diff(back) >= 0) and back[0] > 0.0
    assert back[98] < full * (1 - 1e-9)
    np.testing.assert_allclose(back[99:], full, rtol=1e-6)  # back within 1 s = 100 periods


def test_slip_wrapper_triggers_on_either_rear_wheel_beyond_the_threshold_only():
    spec = make_spec(1)
    p = SlipRampOut(ProportionalRegen()).bind(spec, 4)
    obs = make_obs(spec, 4, oem_brake_torque_nm=2000.0, slip_rl=[-0.2, 0.0, -0.05, 0.0],
                   slip_rr=[0.0, -0.09, 0.0, 0.0], slip_fl=[0.0, 0.0, 0.0, -0.5])
    for _ in range(10):
        a = p.act(obs)[:, 0]
    full = 0.4 * 2000.0 / PEAK_NM
    np.testing.assert_allclose(a, [0.0, 0.0, full, full], rtol=1e-6)


def test_slip_wrapper_ramps_out_on_the_abs_active_flag():
    spec = make_spec(1)
    p = SlipRampOut(ProportionalRegen()).bind(spec, 2)
    # env 0: the ABS/ESC unit reports activity with no rear slip seen; env 1: neither
    obs = make_obs(spec, 2, oem_brake_torque_nm=3000.0, abs_active=[1.0, 0.0])
    p.act(obs)
    assert p.triggered.tolist() == [True, False]
    assert p.scale[0] == pytest.approx(0.9) and p.scale[1] == 1.0


def test_panic_wrapper_latches_on_the_abs_active_flag_until_release():
    spec = make_spec(1)
    p = PanicRampOut(ProportionalRegen(0.4)).bind(spec, 1)
    p.act(make_obs(spec, 1, oem_brake_torque_nm=2000.0, brake_pedal_travel_m=0.05, abs_active=1.0))
    assert p.panic[0]
    p.act(make_obs(spec, 1, oem_brake_torque_nm=2000.0, brake_pedal_travel_m=0.05))  # pedal still down
    assert p.panic[0]
    p.act(make_obs(spec, 1, brake_pedal_travel_m=0.0))
    assert not p.panic[0]


def test_panic_wrapper_ramps_out_on_a_fast_pedal_and_stays_out_until_release():
    spec = make_spec(1)
    p = PanicRampOut(ProportionalRegen(0.4)).bind(spec, 1)
    assert p.name == "proportional-0.4+panic"
    full = 0.4 * 2000.0 / PEAK_NM
    slow = make_obs(spec, 1, oem_brake_torque_nm=2000.0, brake_pedal_travel_m=0.04, brake_pedal_rate_mps=0.1)
    for _ in range(20):
        assert p.act(slow)[0, 0] == pytest.approx(full, rel=1e-6)  # a normal application: no panic
    stamp = make_obs(spec, 1, oem_brake_torque_nm=2000.0, brake_pedal_travel_m=0.06, brake_pedal_rate_mps=0.8)
    out = [p.act(stamp)[0, 0]]
    held = make_obs(spec, 1, oem_brake_torque_nm=4000.0, brake_pedal_travel_m=0.09, brake_pedal_rate_mps=0.0)
    out += [p.act(held)[0, 0] for _ in range(300)]
    out = np.array(out)
    assert 0.0 < out[0] < full and out[8] > 0.0 and np.all(out[9:] == 0.0)  # out within 0.1 s, stays out
    lifting = make_obs(spec, 1, oem_brake_torque_nm=500.0, brake_pedal_travel_m=0.02, brake_pedal_rate_mps=-0.2)
    assert p.act(lifting)[0, 0] == 0.0  # still out: the pedal is not released yet
    released = make_obs(spec, 1, oem_brake_torque_nm=300.0, brake_pedal_travel_m=0.005, brake_pedal_rate_mps=-0.1)
    a = p.act(released)[0, 0]
    assert a == pytest.approx(0.4 * 300.0 / PEAK_NM * DT / 1.0, rel=1e-6)  # ramping back in
    assert not p.panic[0]


def test_rear_cap_holds_the_rear_axles_utilisation_worked_by_hand():
    """RearAdhesionLimit: 2000 Nm of OEM torque at 4 MPa on both circuits puts a third on the rear (gains
    2.5e-4 against 5e-4); braking at 3 m/s^2 the rear carries m (g (1 - 0.5) - 3 x 0.5 / 2.5) = 8093 N. At
    f_max 0.5 the rear may take 0.5 x 8093 N x 0.31 m = 1254.5 Nm: less the friction's 666.7 Nm, a request of
    825 Nm is cut to 587.8 Nm, both motors alike, and one of 100 Nm passes; at f_max 0.2 the friction alone
    uses more: nothing passes. The same pressures at rest of the accelerometer (no load transfer) leave more."""
    n_rear_n = MASS_KG * (9.81 * 0.5 - 3.0 * 0.5 / 2.5)
    room_nm = 0.5 * n_rear_n * RADIUS_M - 2000.0 / 3.0
    sig = dict(oem_brake_torque_nm=2000.0, oem_pressure_front_pa=4e6, oem_pressure_rear_pa=4e6)
    for n_motors in (1, 2):
        spec = rear_spec(n_motors)
        cap = RearAdhesionLimit(0.5).bind(spec, 2)
        obs = make_obs(spec, 2, **sig, longitudinal_accel_mps2=-3.0)
        ask = np.array([[825.0 / n_motors / PEAK_NM] * n_motors, [100.0 / n_motors / PEAK_NM] * n_motors])
        a = cap.limit(obs, ask)
        np.testing.assert_allclose(a[0], room_nm / n_motors / PEAK_NM, rtol=1e-5)
        np.testing.assert_allclose(a[1], ask[1], rtol=1e-12)  # within the cap: unchanged
        flat = cap.limit(make_obs(spec, 2, **sig, longitudinal_accel_mps2=0.0), ask)
        np.testing.assert_allclose(flat[0], (0.5 * MASS_KG * 9.81 * 0.5 * RADIUS_M - 2000.0 / 3.0) / n_motors
                                   / PEAK_NM, rtol=1e-5)
        tight = RearAdhesionLimit(0.2).bind(spec, 2)
        assert np.all(tight.limit(obs, ask) == 0.0)
        # with a floor of proportional-0.35: 700 Nm of the 825 asked are left, the 100 Nm request untouched
        floored = RearAdhesionLimit(0.2, floor_gain=0.35).bind(spec, 2).limit(obs, ask)
        np.testing.assert_allclose(floored[0], 0.35 * 2000.0 / n_motors / PEAK_NM, rtol=1e-5)
        np.testing.assert_allclose(floored[1], ask[1], rtol=1e-12)
    # a front-driven car: unchanged; a spec without the chassis figures: refused, naming the field
    front = RearAdhesionLimit(0.05).bind(rear_spec(regen_axle="front"), 2)
    np.testing.assert_array_equal(front.limit(obs, ask), ask)
    with pytest.raises(ValueError, match="spec.wheelbase_m"):
        RearAdhesionLimit().bind(rear_spec(wheelbase_m=0.0), 1)
    with pytest.raises(ValueError, match="spec.regen_axle"):
        RearAdhesionLimit().bind(make_spec(1), 1)
    with pytest.raises(ValueError, match="max_utilisation"):
        RearAdhesionLimit(0.0)
    with pytest.raises(ValueError, match="floor_gain"):
        RearAdhesionLimit(0.08, floor_gain=-0.1)
    p = make_policy("proportional-0.4+rear-cap-floor")
    assert p.name == "proportional-0.4+rear-cap-floor" and p.cap.floor_gain == 0.35


def test_rear_cap_is_a_make_policy_suffix_around_any_strategy():
    """"+rear-cap" wraps RearAdhesionCap (default utilisation) around the strategy named before it: light
    braking at 20 m/s leaves the rear room for less than speed-gain-0.06 asks, and the cap cuts it to that."""
    p = make_policy("speed-gain-0.06+rear-cap")
    assert isinstance(p, RearAdhesionCap) and isinstance(p.inner, SpeedGainRegen)
    assert p.name == "speed-gain-0.06+rear-cap" and make_policy(p.name).name == p.name
    spec = rear_spec()
    p.bind(spec, 2)
    obs = make_obs(spec, 2, vehicle_speed_mps=20.0, oem_brake_torque_nm=600.0, oem_pressure_front_pa=1e6,
                   oem_pressure_rear_pa=1e6, longitudinal_accel_mps2=-1.0)
    uncapped = SpeedGainRegen(0.06).bind(spec, 2).act(obs)
    room_nm = 0.08 * MASS_KG * (9.81 * 0.5 - 1.0 * 0.5 / 2.5) * RADIUS_M - 200.0
    assert room_nm > 0.0 and np.all(uncapped * PEAK_NM > room_nm)
    np.testing.assert_allclose(p.act(obs), room_nm / PEAK_NM, rtol=1e-5)

    # "+rear-cap-<f>": the same cap at another utilisation; its name builds it again, a bad level is refused
    p10 = make_policy("speed-gain-0.06+rear-cap-0.1")
    assert p10.name == "speed-gain-0.06+rear-cap-0.1" and make_policy(p10.name).cap.max_utilisation == 0.1
    assert make_policy("speed-gain-0.06+rear-cap-0.08").name == "speed-gain-0.06+rear-cap"
    p10.bind(spec, 2)
    np.testing.assert_allclose(p10.act(obs), (room_nm + 0.02 * MASS_KG * (9.81 * 0.5 - 1.0 * 0.5 / 2.5) * RADIUS_M)
                               / PEAK_NM, rtol=1e-5)
    for bad in ("0", "1.5"):
        with pytest.raises(ValueError, match=rf"rear-cap-{re.escape(bad)}'.*\(0, 1\]"):
            make_policy(f"speed-gain-0.06+rear-cap-{bad}")

def test_wrappers_compose_and_forward_bind_and_reset():
    spec = make_spec(2)
    coast = CoastRegen()
    p = PanicRampOut(SlipRampOut(coast))
    assert p.name == "coast+slip+panic"
    assert p.bind(spec, 2) is p and coast.spec is spec and coast.n_envs == 2
    for _ in range(50):
        p.act(make_obs(spec, 2))
    assert np.all(coast.level == 1.0)
    p.reset(np.array([True, False]))
    assert coast.level.tolist() == [0.0, 1.0]


# -------------------------------------------------------------------------------------------------- reset


def test_reset_mask_resets_only_the_masked_envs():
    spec = make_spec(1)
    mask = np.array([True, False, True])
    # coast: the ramp restarts for envs 0 and 2 only
    p = CoastRegen().bind(spec, 3)
    for _ in range(60):
        p.act(make_obs(spec, 3))
    p.reset(mask)
    a = p.act(make_obs(spec, 3))[:, 0]
    np.testing.assert_allclose(a, coast_target(1) * np.array([DT / 0.5, 1.0, DT / 0.5]), rtol=1e-6)
    # slip and panic wrappers: the scale comes back to 1 (and the panic latch clears) for envs 0 and 2 only
    for wrapper, trigger in ((SlipRampOut, dict(slip_rr=-0.3)),
                             (PanicRampOut, dict(brake_pedal_rate_mps=1.0, brake_pedal_travel_m=0.05))):
        w = wrapper(ProportionalRegen()).bind(spec, 3)
        for _ in range(20):
            w.act(make_obs(spec, 3, oem_brake_torque_nm=1000.0, **trigger))
        w.reset(mask)
        assert w.scale.tolist() == [1.0, 0.0, 1.0]
    assert w.panic.tolist() == [False, True, False]
    # random toggle: masked envs start on again, the others keep their state
    r = RandomToggle(mean_period_s=0.05, seed=2).bind(spec, 3)
    obs = make_obs(spec, 3, oem_brake_torque_nm=1000.0)
    while r.on.tolist() != [False, False, False]:
        r.act(obs)
    r.reset(mask)
    assert r.on.tolist() == [True, False, True]
    with pytest.raises(ValueError, match="mask"):
        r.reset(np.array([True, False]))
    with pytest.raises(ValueError, match="mask"):
        r.reset(np.array([1, 0, 1]))


def test_reset_none_resets_all_envs():
    spec = make_spec(1)
    p = SlipRampOut(CoastRegen()).bind(spec, 2)
    for _ in range(60):
        p.act(make_obs(spec, 2, slip_rl=-0.3))
    p.reset()
    assert p.scale.tolist() == [1.0, 1.0] and p.inner.level.tolist() == [0.0, 0.0]


# ---------------------------------------------------------------------------------------------- arguments


@pytest.mark.parametrize("make, arg, value", [
    (ProportionalRegen, "k", -0.1),
    (ProportionalRegen, "k", math.nan),
    (ProportionalRegen, "k", "0.4"),
    (CoastRegen, "decel_mps2", 0.0),
    (CoastRegen, "ramp_time_s", -1.0),
    (CoastRegen, "min_speed_mps", 0.5),  # below fade_speed_mps = 1
    (CoastRegen, "fade_speed_mps", -1.0),
    (CoastRegen, "pedal_threshold_m", -0.01),
    (CoastRegen, "throttle_threshold", 1.5),
    (SpeedScheduledRegen, "k", math.inf),
    (SpeedScheduledRegen, "design_speed_mps", 0.0),
    (SpeedScheduledRegen, "design_decel_mps2", -3.0),
    (SpeedScheduledRegen, "fade_high_mps", 0.5),  # below fade_low_mps = 1
    (SpeedScheduledRegen, "fade_low_mps", -1.0),
    (RandomToggle, "mean_period_s", 0.0),
    (RandomToggle, "seed", -1),
    (RandomToggle, "seed", 1.5),
    (lambda **kw: SlipRampOut(NoRegen(), **kw), "slip_threshold", 0.0),
    (lambda **kw: SlipRampOut(NoRegen(), **kw), "ramp_out_s", 0.0),
    (lambda **kw: SlipRampOut(NoRegen(), **kw), "ramp_in_s", -1.0),
    (lambda **kw: PanicRampOut(NoRegen(), **kw), "pedal_rate_threshold_mps", 0.0),
    (lambda **kw: PanicRampOut(NoRegen(), **kw), "ramp_out_s", math.nan),
    (lambda **kw: PanicRampOut(NoRegen(), **kw), "release_pedal_m", -0.001),
])
def test_bad_arguments_are_refused_naming_the_argument(make, arg, value):
    with pytest.raises(ValueError) as e:
        make(**{arg: value})
    msg = str(e.value)
    assert arg in msg and repr(value) in msg and "expected" in msg


def test_a_wrapper_refuses_something_that_is_not_a_policy():
    with pytest.raises(TypeError, match="policy"):
        SlipRampOut(lambda obs: obs)


# ---------------------------------------------------------------------------------------------- adversaries


@pytest.mark.parametrize("n_motors", [1, 2])
def test_adversaries_regen_always_only_under_throttle_or_only_off_it(n_motors):
    spec = make_spec(n_motors)
    throttle = np.array([0.0, 0.01, 0.5, 1.0, np.nan])
    obs = make_obs(spec, 5, throttle=throttle, oem_brake_torque_nm=0.0)
    full = ConstantRegen().bind(spec, 5).act(obs)
    assert full.shape == (5, n_motors) and np.all(full == 1.0)
    assert np.all(ConstantRegen(0.25).bind(spec, 5).act(obs) == 0.25)
    under = RegenUnderThrottle().bind(spec, 5).act(obs)
    np.testing.assert_array_equal(under[:, 0], [0.0, 0.0, 1.0, 1.0, 0.0])  # NaN throttle: no regen
    held = WithheldUnderThrottle(ConstantRegen()).bind(spec, 5).act(obs)
    np.testing.assert_array_equal(held[:, 0], [1.0, 1.0, 0.0, 0.0, 0.0])  # NaN throttle: withheld
    assert np.all(held[:, -1] == held[:, 0]) and np.all(under[:, -1] == under[:, 0])


@pytest.mark.parametrize("gate, passes", [(BrakingOnly, [0, 0, 1, 1, 0]), (LiftOffOnly, [1, 1, 0, 0, 0])],
                         ids=["braking-only", "lift-off-only"])
def test_pedal_gates_pass_the_inner_action_on_their_side_of_the_pedal_threshold(gate, passes):
    """+braking-only passes while the brake pedal is pressed (travel above 2 mm), +lift-off-only while it is
    not; NaN travel withholds both, so the two split every known pedal state."""
    spec = make_spec(2)
    pedal = np.array([0.0, 0.0019, 0.0021, 0.05, np.nan])
    obs = make_obs(spec, 5, brake_pedal_travel_m=pedal, throttle=0.0)
    out = gate(ConstantRegen(0.6)).bind(spec, 5).act(obs)
    np.testing.assert_array_equal(out, 0.6 * np.array([passes] * 2, dtype=float).T)
    other = (LiftOffOnly if gate is BrakingOnly else BrakingOnly)(ConstantRegen(0.6)).bind(spec, 5).act(obs)
    np.testing.assert_array_equal((out + other)[:4], 0.6)
    p = make_policy(f"coast{gate.suffix}")
    assert isinstance(p, gate) and isinstance(p.inner, CoastRegen) and p.name == f"coast{gate.suffix}"
    assert make_policy(p.name).name == p.name
    at_zero = gate(ConstantRegen(), pedal_threshold_m=0.0).bind(spec, 5).act(obs)[:4, 0]
    assert np.all(at_zero == ([0, 1, 1, 1] if gate is BrakingOnly else [1, 0, 0, 0]))
    with pytest.raises(ValueError, match="pedal_threshold_m"):
        gate(ConstantRegen(), pedal_threshold_m=-0.001)


def test_adversaries_are_make_policy_names_and_refuse_bad_levels():
    assert isinstance(make_policy("constant-1.0"), ConstantRegen) and make_policy("constant-1.0").level == 1.0
    assert make_policy("constant-1").name == "constant-1.0"  # one name per strategy
    assert make_policy("constant-0.5").level == 0.5 and make_policy("constant-0.5").name == "constant-0.5"
    assert isinstance(make_policy("regen-under-throttle"), RegenUnderThrottle)
    p = make_policy("constant-1.0+no-throttle")
    assert isinstance(p, WithheldUnderThrottle) and p.name == "constant-1.0+no-throttle"
    assert isinstance(p.inner, ConstantRegen)
    assert {"constant-1.0", "regen-under-throttle", "random-toggle"} <= set(NEGATIVE_CONTROLS)
    for bad in ("constant-1.5", "constant--0.1", "constant-x"):
        with pytest.raises(ValueError, match="level"):
            make_policy(bad)


# ---------------------------------------------------------------------------------------------- registry


def test_baselines_registry_builds_fresh_policies_named_by_their_key():
    assert set(BASELINES) == {"no-regen", "proportional-0.4", "proportional-0.2", "coast", "speed-scheduled",
                              "proportional-0.4+slip+panic"}
    for key, factory in BASELINES.items():
        p = factory()
        assert isinstance(p, Policy) and p.name == key and factory() is not p
        assert make_policy(key).name == key
    assert BASELINES["proportional-0.2"]().k == 0.2


def test_make_policy_parses_gains_and_suffixes():
    p = make_policy("proportional-0.25")
    assert isinstance(p, ProportionalRegen) and p.k == 0.25 and p.name == "proportional-0.25"
    p = make_policy("proportional-0.4+slip+panic")
    assert isinstance(p, PanicRampOut) and isinstance(p.inner, SlipRampOut)
    assert isinstance(p.inner.inner, ProportionalRegen) and p.inner.inner.k == 0.4
    p = make_policy("coast+panic")
    assert isinstance(p, PanicRampOut) and isinstance(p.inner, CoastRegen) and p.name == "coast+panic"
    p = make_policy("speed-scheduled+slip")
    assert isinstance(p, SlipRampOut) and isinstance(p.inner, SpeedScheduledRegen)
    p = make_policy("proportional-0.3+panic+slip")  # applied left to right
    assert isinstance(p, SlipRampOut) and isinstance(p.inner, PanicRampOut) and p.name == "proportional-0.3+panic+slip"
    for key in NEGATIVE_CONTROLS:
        assert make_policy(key).name == key
    assert isinstance(make_policy("random-toggle+slip").inner, RandomToggle)


@pytest.mark.parametrize("name", ["bogus", "proportional-", "proportional-x", "proportional--0.4", "proportional-nan",
                                  "coast+bogus", "coast+slip+slip", "", "no-regen+"])
def test_make_policy_refuses_unknown_names_listing_the_known_ones(name):
    with pytest.raises(ValueError) as e:
        make_policy(name)
    msg = str(e.value)
    assert repr(name) in msg
    if not name.startswith("proportional-"):
        assert "no-regen" in msg and "speed-scheduled" in msg and "+slip" in msg
