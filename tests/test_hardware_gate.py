"""The safety gate as a state machine (no bus, no plant): arming, blocking, latching, and a hypothesis fuzz."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.gate import FAULTS, GateConfig, GateInputs, GateState, SafetyGate

CFG = GateConfig()


def ok_inputs(**kw) -> GateInputs:
    base = dict(inputs_fresh=True, operator_fresh=True, ehb_ready=True, usam_on=True, k15_on=True,
                accumulator_pa=160e5, ehb_remote=False, measured_pa=np.zeros(4), vehicle_speed_mps=10.0,
                undriven_wheel_speed_mps=10.0)
    base.update(kw)
    return GateInputs(**base)


def active_gate(cfg: GateConfig = CFG) -> SafetyGate:
    g = SafetyGate(cfg)
    g.step(ok_inputs(arm=True), np.zeros(4))
    assert g.state == GateState.ARMED
    g.step(ok_inputs(ehb_remote=True), np.zeros(4))
    assert g.state == GateState.ACTIVE
    return g


def test_arming_sequence_and_pass_through():
    g = SafetyGate()
    out = g.step(ok_inputs(), np.zeros(4))
    assert out.state == GateState.DISARMED and not out.enable
    out = g.step(ok_inputs(arm=True), np.zeros(4))
    assert out.state == GateState.ARMED and out.enable and not np.any(out.pressure_pa)
    out = g.step(ok_inputs(ehb_remote=True), np.zeros(4))
    assert out.state == GateState.ACTIVE
    req = np.array([10e5, 10e5, 0.0, 0.0])
    out = g.step(ok_inputs(ehb_remote=True, measured_pa=req), req)
    assert out.enable and np.array_equal(out.pressure_pa, req)


@pytest.mark.parametrize("missing, why", [
    (dict(ehb_ready=False), "EHB not ready"), (dict(usam_on=False), "Usam"), (dict(k15_on=False), "K15"),
    (dict(accumulator_pa=119e5), "accumulator"), (dict(accumulator_pa=float("nan")), "accumulator"),
    (dict(inputs_fresh=False), "inputs not fresh"),
    (dict(operator_fresh=False), "operator panel stale")])
def test_arming_needs_every_interlock(missing, why):
    g = SafetyGate()
    g.step(ok_inputs(arm=True, **missing), np.zeros(4))
    assert g.state == GateState.DISARMED
    assert g.events[-1][0] == "arm_refused" and why in g.events[-1][2]


def test_armed_waits_for_the_units_acknowledgement():
    g = SafetyGate()
    g.step(ok_inputs(arm=True), np.zeros(4))
    for _ in range(5):
        out = g.step(ok_inputs(ehb_remote=False), np.zeros(4))
        assert out.state == GateState.ARMED and out.enable and not np.any(out.pressure_pa)
    assert g.step(ok_inputs(ehb_remote=True), np.zeros(4)).state == GateState.ACTIVE


def test_arm_is_an_edge_not_a_level():
    g = SafetyGate()
    g.step(ok_inputs(arm=True, ehb_ready=False), np.zeros(4))
    g.step(ok_inputs(arm=True), np.zeros(4))  # still held: no new edge
    assert g.state == GateState.DISARMED
    g.step(ok_inputs(arm=False), np.zeros(4))
    g.step(ok_inputs(arm=True), np.zeros(4))
    assert g.state == GateState.ARMED


@pytest.mark.parametrize("req, fault", [
    (np.array([100.5e5, 0, 0, 0]), "pressure_limit"), (np.array([np.nan, 0, 0, 0]), "request_invalid"),
    (np.array([-1e5, 0, 0, 0]), "request_invalid"), (np.array([0, 25e5, 0, 0]), "pressure_rate")])
def test_limit_breaking_requests_are_blocked_not_clamped(req, fault):
    g = active_gate()
    out = g.step(ok_inputs(ehb_remote=True), req)
    assert out.state == GateState.FAULT and out.fault == fault
    assert not out.enable and np.array_equal(out.pressure_pa, np.zeros(4))  # zero, not the limit
    out = g.step(ok_inputs(ehb_remote=True), np.full(4, 1e5))  # latched
    assert out.state == GateState.FAULT and not out.enable and not np.any(out.pressure_pa)


def test_rate_limit_measures_from_the_last_sent_pressure():
    g = active_gate()
    step = CFG.max_rate_pa_per_s * CFG.period_s
    p = 0.0
    for _ in range(4):  # a ramp at just under the limit passes
        p += 0.95 * step
        out = g.step(ok_inputs(ehb_remote=True, measured_pa=np.full(4, p)), np.full(4, p))
        assert out.enable and out.pressure_pa[0] == pytest.approx(p)
    out = g.step(ok_inputs(ehb_remote=True, measured_pa=np.full(4, p)), np.zeros(4))  # a release is never limited
    assert out.enable and out.state == GateState.ACTIVE
    out = g.step(ok_inputs(ehb_remote=True), np.full(4, 1.05 * step))
    assert out.fault == "pressure_rate"


def test_max_pressure_never_above_the_accumulator():
    with pytest.raises(ValueError, match="max_pressure_pa"):
        GateConfig(max_pressure_pa=161e5)
    GateConfig(max_pressure_pa=160e5)


def test_request_while_disarmed_is_blocked_and_latched():
    g = SafetyGate()
    out = g.step(ok_inputs(), np.full(4, 5e5))
    assert out.fault == "request_not_active" and not out.enable and not np.any(out.pressure_pa)


def test_request_while_armed_is_blocked():
    g = SafetyGate()
    g.step(ok_inputs(arm=True), np.zeros(4))
    out = g.step(ok_inputs(), np.full(4, 5e5))
    assert out.fault == "request_not_active" and not out.enable


@pytest.mark.parametrize("bad, fault", [
    (dict(k15_on=False), "interlock"), (dict(usam_on=False), "interlock"), (dict(ehb_ready=False), "interlock"),
    (dict(accumulator_pa=110e5), "interlock"), (dict(estop=True), "estop"), (dict(ehb_fault=True), "ehb_fault"),
    (dict(operator_fresh=False), "operator_stale"), (dict(inputs_fresh=False), "input_stale"),
    (dict(faults=[("checksum", "BRAKE: checksum")]), "checksum")])
def test_every_fault_reaches_the_safe_state_in_the_same_period(bad, fault):
    g = active_gate()
    out = g.step(ok_inputs(ehb_remote=True, **bad), np.full(4, 5e5))
    assert out.state == GateState.FAULT and out.fault == fault
    assert not out.enable and not np.any(out.pressure_pa)
    assert g.events[-1][:2] == ("fault", fault) and g.events[-1][2]


def test_fault_latches_until_reset_and_reset_needs_rearming():
    g = active_gate()
    g.step(ok_inputs(ehb_remote=True, estop=True), np.zeros(4))
    for _ in range(3):
        out = g.step(ok_inputs(ehb_remote=True, arm=True), np.zeros(4))  # arm does not clear a fault
        assert out.state == GateState.FAULT
    out = g.step(ok_inputs(reset=True, estop=True), np.zeros(4))  # not while the e-stop is held
    assert out.state == GateState.FAULT
    g.step(ok_inputs(), np.zeros(4))
    out = g.step(ok_inputs(reset=True), np.zeros(4))
    assert out.state == GateState.DISARMED and g.fault_name == ""
    g.step(ok_inputs(arm=True), np.zeros(4))
    assert g.state == GateState.ARMED


def test_first_fault_reason_is_kept():
    g = active_gate()
    g.step(ok_inputs(ehb_remote=True, faults=[("counter", "BRAKE: counter 3 after 1")]), np.zeros(4))
    g.step(ok_inputs(ehb_remote=True, estop=True), np.zeros(4))
    assert g.fault_name == "counter" and "counter 3 after 1" in g.fault_reason
    assert g.fault_code == FAULTS["counter"][0]


def test_disarm_during_braking_zeroes_the_command():
    g = active_gate()
    g.step(ok_inputs(ehb_remote=True, measured_pa=np.full(4, 8e5)), np.full(4, 8e5))
    out = g.step(ok_inputs(ehb_remote=True, disarm=True), np.full(4, 8e5))
    assert out.state == GateState.DISARMED and not out.enable and not np.any(out.pressure_pa)
    assert g.events[-1][0] == "disarm"


def test_pressure_mismatch_is_debounced_then_latched():
    cfg = GateConfig(mismatch_periods=5, mismatch_delay_periods=2)
    g = active_gate(cfg)
    req = np.full(4, 30e5)
    ramp = [np.full(4, x) for x in (5e5, 10e5, 15e5, 20e5, 25e5, 30e5)]
    for r in ramp:  # the measurement follows the request two periods late: no fault
        g.step(ok_inputs(ehb_remote=True, measured_pa=np.maximum(r - 10e5, 0.0)), r)
    for _ in range(10):
        g.step(ok_inputs(ehb_remote=True, measured_pa=req), req)
    assert g.state == GateState.ACTIVE
    for k in range(cfg.mismatch_periods):  # the unit stops building pressure
        out = g.step(ok_inputs(ehb_remote=True, measured_pa=np.zeros(4)), req)
        assert (out.state == GateState.FAULT) == (k == cfg.mismatch_periods - 1)
    assert out.fault == "pressure_mismatch" and not out.enable


def test_wheel_speed_mismatch_after_its_debounce():
    g = active_gate()
    for k in range(CFG.wheel_speed_periods):
        out = g.step(ok_inputs(ehb_remote=True, vehicle_speed_mps=20.0, undriven_wheel_speed_mps=10.0),
                     np.zeros(4))
        assert (out.state == GateState.FAULT) == (k == CFG.wheel_speed_periods - 1)
    assert out.fault == "wheel_speed_mismatch"


def test_wheel_speed_glitches_shorter_than_the_debounce_pass():
    g = active_gate()
    for _ in range(10):
        for _ in range(CFG.wheel_speed_periods - 1):
            g.step(ok_inputs(ehb_remote=True, vehicle_speed_mps=20.0, undriven_wheel_speed_mps=10.0), np.zeros(4))
        g.step(ok_inputs(ehb_remote=True, vehicle_speed_mps=20.0, undriven_wheel_speed_mps=20.0), np.zeros(4))
    assert g.state == GateState.ACTIVE


def test_pressure_mismatch_glitches_shorter_than_the_debounce_pass():
    g = active_gate()
    req = np.full(4, 10e5)
    for _ in range(CFG.mismatch_delay_periods + 1):
        g.step(ok_inputs(ehb_remote=True, measured_pa=req), req)
    for _ in range(5):
        for _ in range(CFG.mismatch_periods - 1):
            g.step(ok_inputs(ehb_remote=True, measured_pa=np.full(4, 40e5)), req)
        g.step(ok_inputs(ehb_remote=True, measured_pa=req), req)
    assert g.state == GateState.ACTIVE


# ---------------------------------------------------------------- fuzz: random inputs, random orders

_bool = st.booleans()
_inputs = st.fixed_dictionaries({
    "inputs_fresh": _bool, "operator_fresh": _bool, "arm": _bool, "disarm": _bool, "estop": _bool,
    "reset": _bool, "ehb_ready": _bool, "ehb_fault": _bool, "ehb_remote": _bool, "usam_on": _bool,
    "k15_on": _bool,
    "accumulator_pa": st.one_of(st.floats(-1e9, 1e9), st.just(float("nan")), st.sampled_from([119e5, 120e5, 160e5])),
    "vehicle_speed_mps": st.floats(-100, 100), "undriven_wheel_speed_mps": st.floats(-100, 100),
})
_req = st.lists(st.one_of(st.floats(-1e8, 1e8), st.just(0.0), st.just(float("nan")), st.just(float("inf"))),
                min_size=4, max_size=4)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.booleans(), st.lists(st.tuples(_inputs, _req, st.lists(st.floats(0, 3e7), min_size=4, max_size=4)),
                               min_size=1, max_size=30))
def test_fuzz_the_gate_never_sends_an_unsafe_command(start_active, seq):
    g = active_gate() if start_active else SafetyGate()
    prev = np.zeros(4)
    latched = False
    for inp, req, meas in seq:
        interlocks = (inp["ehb_ready"] and inp["usam_on"] and inp["k15_on"]
                      and inp["accumulator_pa"] >= CFG.accumulator_floor_pa and not inp["ehb_fault"])
        before = g.state
        out = g.step(GateInputs(measured_pa=np.array(meas), **inp), np.array(req))
        p = out.pressure_pa
        assert p.shape == (4,) and np.all(np.isfinite(p)) and np.all(p >= 0) and np.all(p <= CFG.max_pressure_pa)
        assert (p - prev).max() <= CFG.max_rate_pa_per_s * CFG.period_s + 1e-6  # rises only; releases are free
        if np.any(p > 0):  # pressure only while active, with the enable bit, every interlock and no e-stop
            assert out.enable and out.state == GateState.ACTIVE and before == GateState.ACTIVE
            assert interlocks and not inp["estop"] and inp["inputs_fresh"] and inp["operator_fresh"]
            assert np.array_equal(p, np.array(req))  # passed unchanged or not at all
        if out.enable:
            assert out.state in (GateState.ARMED, GateState.ACTIVE)
        if latched and not inp["reset"]:
            assert out.state == GateState.FAULT  # a fault stays until the operator resets it
        latched = out.state == GateState.FAULT
        prev = p
