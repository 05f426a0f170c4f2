"""Metrics over rollouts rank known strategies right; `regen evaluate` and `regen demo` deliver their outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agents.baselines import ProportionalRegen, SlipRampOut
from agents.evaluate import evaluate, rollout
from agents.registry import make_policy
from regen_env.core import DEFAULT_CONTROL_PERIOD_S, car_setup
from regen_env.metrics import episode_metrics, suite_metrics
from regen_env.scenarios import Drive, window
from vehicle import cycles
from vehicle import kernels as K
from vehicle.chain import ChainParams
from vehicle.params import load_preset
from vehicle.signals import LOG_NAMES

POLICIES = ("no-regen", "proportional-0.4", "proportional-0.2", "speed-scheduled", "random-toggle")


@pytest.fixture(scope="module")
def ranked():
    drives = [Drive(cycles.synthetic_cycle(seed=5, duration_s=240.0)),
              Drive(cycles.stop(v0_mps=25.0, decel_mps2=3.0, dt_s=0.1))]
    traces, returns = rollout(POLICIES, drives, control_period_s=0.02)
    return {k: suite_metrics(v) for k, v in traces.items()}, traces, returns


def test_no_regen_recovers_nothing(ranked):
    m = ranked[0]["no-regen"]
    assert m["regen_energy_kwh"] == 0.0 and m["recovered_share"] == 0.0
    assert m["available_braking_energy_kwh"] > 0.1  # there was braking to recover from


def test_more_additive_regen_recovers_more(ranked):
    m = ranked[0]
    assert m["proportional-0.4"]["regen_energy_kwh"] > 1.3 * m["proportional-0.2"]["regen_energy_kwh"] > 0
    assert m["proportional-0.4"]["recovered_share"] > m["proportional-0.2"]["recovered_share"] > 5.0
    # the emulated battery ends fuller, so the drive's consumption falls
    assert m["proportional-0.4"]["consumption_kwh_per_100km"] < m["no-regen"]["consumption_kwh_per_100km"]


def test_random_switching_feels_worse_than_the_speed_scheduled_strategy(ranked):
    m = ranked[0]
    rnd, sched = m["random-toggle"], m["speed-scheduled"]
    assert rnd["pedal_predictability"] > 1.2 * sched["pedal_predictability"]
    assert rnd["jerk_rms"] > 2.0 * sched["jerk_rms"]
    assert rnd["jerk_peak"] > sched["jerk_peak"]


def test_trace_energy_matches_the_chain_bookkeeping(ranked):
    traces = ranked[1]["proportional-0.4"]
    t = traces[1]  # the stop: battery charged only by braking
    assert t.battery_charged_j[-1] > 1e4
    assert t.braking_energy_j[-1] >= t.battery_charged_j[-1]  # recover at most what the brakes took
    # kinetic energy of the stop bounds what the brakes took (start at 25 m/s, end at rest)
    assert t.braking_energy_j[-1] < 0.5 * 2200.0 * 25.0**2


def test_slip_wrapper_lowers_peak_rear_slip_on_ice():
    """Rear-axle regen (layout rwd1) on ice locks the rear wheels; ramping it out on slip keeps them turning. The
    slip trigger alone: the thesis car without its ABS (with it, the ABS flag also ramps regen out while the ABS
    acts: tests/test_abs.py)."""
    setup = car_setup(load_preset("saab-93-ehb").replace(**{"abs.enabled": "no"}), chain=ChainParams(layout="rwd1"))
    drive = [Drive(cycles.constant_pedal_stop(v0_mps=12.0, pedal_travel_m=0.013, dt_s=0.01, min_decel_mps2=0.2),
                   ("ice",))]
    pols = [ProportionalRegen(0.0), ProportionalRegen(1.0), SlipRampOut(ProportionalRegen(1.0))]
    traces, _ = rollout(pols, drive, car=setup, control_period_s=0.01)
    base, plain, wrapped = (suite_metrics(traces[p.name]) for p in pols)
    assert base["peak_rear_slip"] < 0.05  # the OEM brakes alone do not lock the rear on this stop
    assert plain["peak_rear_slip"] > 0.95  # the added rear regen does
    assert wrapped["peak_rear_slip"] < plain["peak_rear_slip"] - 0.05
    assert wrapped["time_above_slip_threshold_s"] < plain["time_above_slip_threshold_s"]
    assert wrapped["rear_slip_excess_s"] < 0.5 * plain["rear_slip_excess_s"]  # and far less deep (7.2 against 19.6)
    assert wrapped["regen_energy_kwh"] > plain["regen_energy_kwh"]  # a turning wheel regenerates, a locked one not


def test_a_rollout_too_large_for_one_batch_runs_in_chunks_with_the_same_results(monkeypatch):
    """A plant log over the budget (a Pareto sweep over the 32 BMW i3 drives asked for 52 GiB) is run in
    chunks, by policies and then by drives; every drive meets the same sensor noise, so the figures equal the
    one-batch run's."""
    import agents.evaluate as E

    drives = [Drive(window(cycles.load_cycle(c), 100.0, dur)) for c, dur in (("wltc3b", 60.0), ("udds", 30.0),
                                                                          ("hwfet", 45.0))]
    pols = ["no-regen", "proportional-0.4", "speed-scheduled"]
    one, r_one = E.rollout(pols, drives)
    steps = 60.0 / DEFAULT_CONTROL_PERIOD_S + 3
    for budget in (2.5 * 3 * steps * len(LOG_NAMES) * 8, 1.5 * steps * len(LOG_NAMES) * 8):  # 2 policies; 1 drive
        monkeypatch.setattr(E, "ROLLOUT_LOG_BUDGET_BYTES", budget)
        assert len(list(E._chunks([make_policy(p) for p in pols], drives, DEFAULT_CONTROL_PERIOD_S))) > 1
        many, r_many = E.rollout(pols, drives)
        for p in pols:
            np.testing.assert_array_equal(r_many[p], r_one[p])
            for a, b in zip(many[p], one[p], strict=True):
                assert episode_metrics(a) == episode_metrics(b)


def test_the_standard_suite_is_drivable_by_the_car_alone():
    """Every drive of the default suite is within the car's reach: no-regen stays on the trace (an ice stop
    beyond ice's grip and a 2 m/s^2 climb to 120 km/h made every strategy invalid, and the suite ranked
    nothing)."""
    ev = evaluate(["no-regen"], "standard", control_period_s=0.05)
    assert all(r["valid"] for r in ev.per_drive), [(r["drive"], r["trace_violation_s"]) for r in ev.per_drive]
    assert ev.summary[0]["peak_rear_slip"] < 0.5  # no wheel locked at speed anywhere in it


def test_evaluate_pools_drives_and_writes_its_outputs(tmp_path):
    ev = evaluate(["no-regen", "proportional-0.4"], "low-mu", control_period_s=0.05)
    assert [r["policy"] for r in ev.summary] == ["no-regen", "proportional-0.4"]
    assert len(ev.per_drive) == 2 * len(ev.suite) == 8
    # pooled energy is the sum over drives
    per = [r["regen_energy_kwh"] for r in ev.per_drive if r["policy"] == "proportional-0.4"]
    assert ev.summary[1]["regen_energy_kwh"] == pytest.approx(sum(per), rel=1e-9)
    paths = ev.write(tmp_path)
    data = json.loads(paths["json"].read_text())
    assert data["summary"][1]["policy"] == "proportional-0.4"
    assert paths["plot"].stat().st_size > 10_000
    assert paths["summary_csv"].read_text().startswith("policy,")
    assert "proportional-0.4" in ev.table()


def test_regen_evaluate_json_prints_one_object_per_policy(tmp_path, capsys):
    from regen.cli import main

    rc = main(["evaluate", "--suite", "low-mu", "--policies", "no-regen,proportional-0.4", "--control-period",
               "0.05", "--json", "--out", str(tmp_path)])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["policy"] for r in rows] == ["no-regen", "proportional-0.4"]
    for key in ("regen_energy_kwh", "recovered_share", "consumption_kwh_per_100km", "pedal_predictability",
                "jerk_rms", "peak_rear_slip", "braking_reference_kwh", "trace_violation_s", "episode_return"):
        assert all(key in r for r in rows)
        assert all(r[key] is None or math.isfinite(r[key]) for r in rows)
    assert all(isinstance(r["valid"], bool) for r in rows)
    assert rows[0]["braking_reference_kwh"] == rows[1]["braking_reference_kwh"] > 0.0  # the drives', fixed
    assert rows[1]["regen_energy_kwh"] > rows[0]["regen_energy_kwh"] == 0.0
    assert (tmp_path / "energy_vs_pedal_feel.png").exists()


def test_saved_energy_is_measured_against_no_regen_run_beside_the_policies():
    """The reference strategy runs with the policies when it is not one of them (and is no row then); a
    policy's saving is the same either way, and over its distance closes on the reference's consumption."""
    drive = [Drive(cycles.synthetic_cycle(seed=5, duration_s=240.0))]
    alone = evaluate(["proportional-0.4"], drive, control_period_s=0.05)
    both = evaluate(["no-regen", "proportional-0.4"], drive, control_period_s=0.05)
    assert [r["policy"] for r in alone.summary] == ["proportional-0.4"]
    assert [r["policy"] for r in alone.per_drive] == ["proportional-0.4"]
    a, ref = alone.summary[0], both.summary[0]
    assert ref["energy_saved_share"] == 0.0
    assert a["energy_saved_share"] == both.summary[1]["energy_saved_share"] > 1.0
    assert a["energy_saved_kwh_per_100km"] == pytest.approx(
        ref["consumption_kwh_per_100km"] - a["consumption_kwh_per_100km"], rel=1e-12)
    saved_kwh = ref["consumption_kwh_per_100km"] * a["distance_km"] / 100.0 - a["energy_kwh"]
    net = 100.0 * saved_kwh / a["braking_reference_kwh"]
    regen = a["recovered_share"] - ref["recovered_share"]
    assert a["energy_saved_share"] == pytest.approx(min(net, regen), rel=1e-9)
    assert abs(net - regen) < 0.1 * regen  # a strategy that follows the trace: the two savings agree


def test_regen_evaluate_refuses_unknown_policies(capsys):
    from regen.cli import main

    assert main(["evaluate", "--policies", "no-such-thing", "--suite", "low-mu", "--json"]) == 2
    assert "no-such-thing" in capsys.readouterr().err


def test_bev_rollout_regen_goes_through_its_motor():
    drive = [Drive(cycles.stop(v0_mps=25.0, decel_mps2=4.0, dt_s=0.1))]  # hard enough for the friction brakes
    traces, _ = rollout(["no-regen", "proportional-0.4"], drive, car="bev-compact", control_period_s=0.05)
    base, more = (suite_metrics(traces[k]) for k in ("no-regen", "proportional-0.4"))
    assert base["regen_energy_kwh"] > 0  # the BEV's own lift-off and pedal regen
    assert more["regen_energy_kwh"] > 1.1 * base["regen_energy_kwh"]
    assert np.all(np.asarray(traces["proportional-0.4"][0].brake_force_rear_n) >= 0)
    assert K.E_WHEEL_REGEN > 0


def test_a_policy_scores_the_same_whichever_policies_share_its_rollout():
    """Every policy meets the same sensor noise on a drive: before, env i drew noise stream i, so a policy's
    figures moved with its place in the batch (coast on held-out: 36.1 % recovered alone, 37.0 % second)."""
    drive = [Drive(cycles.synthetic_cycle(seed=5, duration_s=240.0))]
    alone, _ = rollout(["coast"], drive, control_period_s=0.02)
    second, _ = rollout(["no-regen", "coast"], drive, control_period_s=0.02)
    a, b = alone["coast"][0], second["coast"][0]
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    np.testing.assert_array_equal(a.regen_wheel_torque_nm, b.regen_wheel_torque_nm)
    assert suite_metrics([a]) == suite_metrics([b])
    from regen_env.core import RegenCore

    with pytest.raises(ValueError, match=r"noise_index: expected 2 integers >= 0 \(one per env\), got \[0\]"):
        RegenCore(car_setup("saab-93-ehb"), 2, noise_index=[0])


def test_the_table_marks_context_columns_apart_from_the_ranked_ones():
    """braking_reference_kwh is the drives' own braking demand, the same for every strategy: no arrow."""
    ev = evaluate(["no-regen", "proportional-0.4"], [Drive(window(cycles.load_cycle("udds"), 200.0, 40.0))])
    cols = ("energy_saved_share", "feel_deviation_mps2", "braking_reference_kwh")
    head, _, better = ev.table(cols).splitlines()[:3]
    marks = dict(zip(head.split()[1:], better.split(), strict=True))  # the policy column has no mark
    assert marks == {"energy_saved_share": "(↑)", "feel_deviation_mps2": "(↓)", "braking_reference_kwh": "(context)"}
