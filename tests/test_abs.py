"""The OEM ABS modulator (thesis 2.2): stops shorter than locked wheels, keeps wheels turning on every surface,
leaves the EHB alone, reports itself on the ABS-active signal, and the ramp-out wrappers act on that signal."""

from __future__ import annotations

import numpy as np
import pytest

from agents.evaluate import rollout
from regen_env.scenarios import Drive
from vehicle import cycles
from vehicle.params import ParameterError, load_preset
from vehicle.sim import simulate
from vehicle.validation import _locked_time_s

V0 = 100.0 / 3.6


@pytest.fixture(scope="module")
def car():
    return load_preset("saab-93-ehb")


@pytest.fixture(scope="module")
def panic():
    return cycles.panic_stop(V0, pedal_travel_m=0.11, pedal_rate_mps=1.0, hold_s=0.5, dt_s=0.001)


def _stopping_distance_m(res, env: int = 0) -> float:
    t, x, v = (res.signal(n)[env] for n in ("time_s", "distance_m", "speed_mps"))
    t0 = t[np.argmax(res.signal("oem_pressure_front_pa")[env] > 1e5)]
    t1 = t[np.argmax(v < 0.05)]
    return float(np.interp(t1, t, x) - np.interp(t0, t, x))


def test_abs_is_on_in_the_thesis_car_and_switchable(car):
    assert car.abs is not None and car.abs.enabled == "yes"
    off = car.replace(**{"abs.enabled": "no"})
    assert off.abs.enabled == "no"
    with pytest.raises(ParameterError, match="abs.hold_slip"):
        car.replace(**{"abs.hold_slip": 0.2})  # above the dump slip
    with pytest.raises(ParameterError, match="abs.enabled"):
        car.replace(**{"abs.enabled": "maybe"})


def test_abs_stops_shorter_than_locked_wheels_and_keeps_them_turning(car, panic):
    on = simulate(car, panic, log_period_s=0.002)
    off = simulate(car.replace(**{"abs.enabled": "no"}), panic, log_period_s=0.002)
    d_on, d_off = _stopping_distance_m(on), _stopping_distance_m(off)
    # without ABS every wheel locks and the car slides on the locked-wheel friction
    assert _locked_time_s(off) > 1.0
    assert _locked_time_s(on) < 0.15
    assert d_on < 0.9 * d_off
    # a stop at close to the dry road's peak friction: d = v0^2 / (2 a) with a within 0.8-1.0 of mu_peak g
    a_mean = V0**2 / (2.0 * d_on)
    assert 0.8 * 1.17 * 9.81 < a_mean < 1.17 * 9.81
    # the ABS reports itself: on the CAN flag and per corner
    assert on.signal("meas_abs_active")[0].max() == 1.0
    assert off.signal("meas_abs_active")[0].max() == 0.0
    # the modulator only ever lowers the wheel pressure below its circuit's
    for k, c in enumerate(("fl", "fr", "rl", "rr")):
        circuit = on.signal("oem_pressure_front_pa" if k < 2 else "oem_pressure_rear_pa")[0]
        wheel = on.signal(f"oem_wheel_pressure_{c}_pa")[0]
        assert np.all(wheel <= circuit + 1e-6)
        assert wheel.min() < 0.8 * circuit.max()


@pytest.mark.parametrize("road", ["wet", "snow", "ice", "split:dry:ice"])
def test_no_wheel_stays_locked_with_abs(car, road):
    sc = cycles.panic_stop(20.0, pedal_travel_m=0.11, pedal_rate_mps=1.0, hold_s=0.5, dt_s=0.001)
    res = simulate(car, sc, road=road, log_period_s=0.002, duration_s=12.0)
    assert _locked_time_s(res) < 0.15
    assert res.signal("meas_abs_active")[0].max() == 1.0


def test_abs_keeps_the_wheels_turning_through_a_long_slide_on_ice(car):
    """A stop that asks more than ice gives (0.8 m/s^2 against mu 0.05): every wheel slides together for ~30 s,
    so the fastest wheel no longer tells the car's speed. The reference speed, falling no faster than the
    accelerometer's deceleration plus its margin, must not drift below the ABS cut-off while the car still
    moves (with a 0.5 m/s^2 margin it did, at 7.5 m/s, and all four wheels locked for 8 s)."""
    res = simulate(car, cycles.stop(15.0, 0.8, dt_s=0.1), road="ice", log_period_s=0.01, duration_s=40.0)
    assert res.signal("speed_mps")[0][-1] < 0.5  # it does stop, on ice's own friction
    assert _locked_time_s(res) < 0.15
    assert res.signal("meas_abs_active")[0].max() == 1.0


def test_abs_reference_ignores_a_driven_wheel_spinning_under_drive_torque():
    """The BEV pulls away on a mu-split (its ice-side rear wheel spins under the motor's torque), then stops:
    the reference speed must stay with the car (a spinning wheel as the 'fastest wheel' lifted it 2 m/s above
    and the ABS then held the dry-side pressures low through the whole stop), and the stop must brake."""
    from vehicle.plant import Plant

    bev = load_preset("bev-compact")
    plant = Plant(bev, n_envs=1)
    plant.reset(cycles.stop(v0_mps=15.0, decel_mps2=1.5, dt_s=0.1), road="split:dry:ice")
    worst, v_start = 0.0, float(plant.state["v"][0])
    for _ in range(12):
        plant.advance(int(round(1.0 / plant.dt_s)))
        st = plant.state[0]
        worst = max(worst, abs(float(st["abs_v_ref"]) - float(st["v"])))
    assert worst < 0.3, worst
    assert v_start - float(plant.state["v"][0]) > 10.0  # 12 s later it has shed most of its 15 m/s


def test_one_pedal_regen_on_ice_does_not_lock_the_rear_wheels():
    """Lift-off regen alone (1.5 m/s^2 on the rear, no pedal) on ice: the ESC lifts it while a driven wheel
    slips beyond the ABS hold slip (MSR, with or without the pedal), so the rear wheels keep turning."""
    def rear_slip_at_speed(p):  # rear braking slip while the car moves above 3 m/s, every 10 ms
        res = simulate(p, cycles.stop(15.0, 0.4, dt_s=0.1), road="ice", log_period_s=0.01, duration_s=40.0)
        s = -np.minimum(res.signal("slip_rl")[0], res.signal("slip_rr")[0])
        return s[res.signal("speed_mps")[0] > 3.0]

    bev = load_preset("bev-compact")
    assert rear_slip_at_speed(bev).max() < bev.abs.dump_slip
    off = rear_slip_at_speed(bev.replace(**{"abs.engine_drag_control": "no"}))
    assert np.count_nonzero(off > 0.5) * 0.01 > 10.0  # without it the regen drags them along at ~98 % slip


def test_gentle_braking_leaves_the_abs_idle(car):
    res = simulate(car, cycles.stop(20.0, 2.0), log_period_s=0.01)
    assert res.signal("meas_abs_active")[0].max() == 0.0
    for c in ("fl", "rl"):
        circuit = res.signal("oem_pressure_front_pa" if c == "fl" else "oem_pressure_rear_pa")[0]
        np.testing.assert_allclose(res.signal(f"oem_wheel_pressure_{c}_pa")[0], circuit, rtol=0, atol=1e-6)


def test_the_ehb_stays_outside_the_abs(car):
    """On ice with the pedal down the ABS dumps the OEM pressure, but the EHB keeps its request and locks the
    wheel it brakes: exactly why regen must ramp out when the ABS acts."""
    t = cycles.uniform_time_s(6.0, 0.001)
    pedal = np.clip((t - 0.5) * 1.0, 0.0, 0.11)
    ehb = np.zeros((t.size, 4))
    ehb[t >= 0.5, 2:] = 40e5
    from vehicle.scenario import Scenario

    sc = Scenario(name="ice_panic_with_ehb", time_s=t, target_speed_mps=np.full_like(t, 20.0),
                  grade=np.zeros_like(t), mode="replay", pedal_travel_m=pedal, throttle=np.zeros_like(t),
                  ehb_pressure_pa=ehb, initial_speed_mps=20.0)
    res = simulate(car, sc, road="ice", log_period_s=0.002)
    tt = res.signal("time_s")[0]
    late = tt > 1.0
    # the EHB keeps its request, up to its own regulation ripple (thesis 6.4.2: below 0.75 bar)
    np.testing.assert_allclose(res.signal("ehb_pressure_rl_pa")[0][late], 40e5, rtol=0, atol=0.76e5)
    assert res.signal("abs_active_rl")[0][late].max() == 1.0
    v = res.signal("speed_mps")[0]
    w_rl = res.signal("wheel_speed_rl_rad_s")[0] * 0.3168
    assert np.mean(w_rl[late & (v > 3.0)] < 0.01 * v[late & (v > 3.0)]) > 0.9  # the EHB holds it locked


def test_ramp_out_wrappers_matter_on_ice():
    """Thesis 2.2 / 2.3: with additive regen on the EHB (outside the ABS) a panic stop on ice locks the rear
    wheels; the slip wrapper (rear slip or the ABS flag) and the panic wrapper (pedal rate or the ABS flag)
    take the regen away and the wheels turn again. Rear-axle regen (layout rwd1): the default emulated layout
    of the front-driven thesis car regenerates on the front axle, which the rear slips do not see."""
    from regen_env.core import car_setup
    from vehicle.chain import ChainParams

    sc = cycles.panic_stop(20.0, pedal_travel_m=0.11, pedal_rate_mps=1.0, hold_s=0.5)
    names = ["proportional-0.4", "proportional-0.4+slip", "proportional-0.4+panic"]
    setup = car_setup("saab-93-ehb", chain=ChainParams(layout="rwd1"))
    traces, _ = rollout(names, suite=[Drive(sc, roads=("ice",))], car=setup, control_period_s=0.02)
    locked = {}
    for n in names:
        tr = traces[n][0]
        moving = tr.speed_mps > 3.0
        locked[n] = float(np.mean(np.minimum(tr.slip_rl, tr.slip_rr)[moving] < -0.5))
    assert locked["proportional-0.4"] > 0.5
    assert locked["proportional-0.4+slip"] < 0.1
    assert locked["proportional-0.4+panic"] < 0.1
