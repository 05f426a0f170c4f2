"""The fault catalogue: each listed fault injected into a lock-step SIL run while the EHB brakes.

`run_fault(name)` drives the thesis car into a stop with the proportional strategy (EHB pressure well above
zero), injects the fault at `inject_s`, and reports what `regen sil --inject NAME --json` prints:
`fault`, `safe_state`, `reaction_periods` (periods from the moment the fault is detectable to the first safe
command, 0 = in the same period), `unsafe_commands` (command frames the independent bus monitor judged unsafe)
and `logged_reason` (read back from the run's events file).

A fault is "detectable" at its condition cycle: at once for a bad frame, the stale limit later for a silent
input, the debounce later for a plausibility check, the EHB unit's command timeout later when the runner dies.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from vehicle import cycles

from .dbc import CMD, codec
from .gate import GateState
from .runner import Runner, RunnerConfig
from .sil import Harness, run_sil
from .sim_car import SbcSettings


@dataclass(frozen=True)
class Fault:
    name: str
    description: str
    expect: str  # the gate fault it must latch, "disarmed", or "ehb_timeout"
    install: Callable[[Harness, int], None]
    condition: Callable[[RunnerConfig, SbcSettings, int], int]  # cycle by which it is detectable
    duration_periods: int = 60  # how long to run after the injection


def _at(delay: int):
    return lambda cfg, sbc, k: k + delay


def _tamper(h: Harness, fn) -> None:
    prev = h.car.tamper

    def tamper(k, name, vals):
        vals = prev(k, name, vals) if prev is not None else vals
        return vals if vals is None or isinstance(vals, bytes | bytearray) else fn(k, name, vals)

    h.car.tamper = tamper


def _drop_once(h, k0):
    _tamper(h, lambda k, name, v: None if (k == k0 and name == "WHEEL_SPEEDS_REAR") else v)


def _drop_from(h, k0):
    _tamper(h, lambda k, name, v: None if (k >= k0 and name == "BRAKE") else v)


def _bytes_at(mutate):
    def install(h, k0):
        cdc = codec()

        def fn(k, name, v):
            if k == k0 and name == "BRAKE":
                return mutate(cdc, h.car._counters[name], v)
            return v

        _tamper(h, fn)

    return install


def _skip(cdc, ctr, v):
    return cdc.encode("BRAKE", v, ctr + 1)


def _repeat(cdc, ctr, v):
    return cdc.encode("BRAKE", v, ctr - 1)


def _bad_crc(cdc, ctr, v):
    d = cdc.encode("BRAKE", v, ctr)
    d[7] ^= 0x5A
    return d


def _short(cdc, ctr, v):
    return bytes(cdc.encode("BRAKE", v, ctr)[:7])


def _foreign(h, k0):
    cdc = codec()
    data = bytes(cdc.encode(CMD, (50e5, 50e5, 0.0, 0.0, 1.0), 0))
    h.monitor.ignore.add(data)

    def hook(h, k):
        if k == k0:
            h.inject_bus.send(can.Message(arbitration_id=cdc.spec(CMD).frame_id, data=data, is_extended_id=False))

    h.hooks.append(hook)


class _FlakyBus:
    """A bus whose sends fail while `off` (a controller gone bus-off)."""

    def __init__(self, bus):
        self._bus = bus
        self.off = False

    def send(self, msg, timeout=None):
        if self.off:
            raise can.CanOperationError("controller is bus-off (injected)")
        self._bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self._bus.recv(timeout)

    def shutdown(self):
        self._bus.shutdown()


def _bus_off(h, k0):
    flaky = _FlakyBus(h.runner.bus)
    h.runner.bus = flaky

    def hook(h, k):
        if k == k0:
            flaky.off = True
            h.inject_bus.send(can.Message(is_error_frame=True, arbitration_id=0x40, data=bytes(8)))
        if k == k0 + 30:
            flaky.off = False  # recovered: the runner must stay in FAULT until the operator resets
        if k == k0 + 40:
            h.operator.reset = True
            h.monitor.safe_from = None  # the operator resets and re-arms: commands are legitimate again
        if k == k0 + 50:
            h.operator.reset = False
            h.arm_windows.append((k0 + 55, k0 + 65))

    h.hooks.append(hook)


class _FaultyPolicy:
    def __init__(self, inner, mode: str, k0: int, sleep_s: float, clock=time.thread_time) -> None:
        self.inner, self.mode, self.k0, self.sleep_s, self.clock = inner, mode, k0, sleep_s, clock
        self.name = f"{inner.name}+{mode}"
        self.calls = 0

    def bind(self, spec, n_envs):
        self.inner.bind(spec, n_envs)
        return self

    def reset(self, mask=None):
        self.inner.reset(mask)

    def act(self, obs):
        k = self.calls
        self.calls += 1
        a = self.inner.act(obs)
        if k >= self.k0 and self.mode == "raise":
            raise RuntimeError("policy failure (injected)")
        if k >= self.k0 and self.mode == "nan":
            return np.full_like(np.asarray(a, dtype=float), np.nan)
        if k == self.k0 and self.mode == "overrun":  # busy: the policy's own work overruns, on the runner's clock
            t_end = self.clock() + self.sleep_s
            while self.clock() < t_end:
                pass
        return a


def _policy(mode: str):
    def install(h, k0):
        h.runner.policy = _FaultyPolicy(h.runner.policy, mode, k0,
                                        1.5 * max(h.runner.config.period_s, h.runner.policy_budget_s),
                                        clock=h.runner.policy_clock)

    return install


def _set_at(fn):
    def install(h, k0):
        def hook(h, k):
            if k == k0:
                fn(h)

        h.hooks.append(hook)

    return install


def _operator(attr: str):
    def fn(h):
        setattr(h.operator, attr, True)
        h.operator.publish(h.car.cycle, force=True)

    return _set_at(fn)


def _wheel_dead(h, k0):
    def fn(k, name, v):
        if k >= k0 and name == "WHEEL_SPEEDS_REAR":
            v = list(v)
            v[0] = 0.0
        return v

    _tamper(h, fn)


def _clock(h, k0):
    def hook(h, k):
        if k == k0:
            h.clock_offset_s += 0.5

    h.hooks.append(hook)


def _logger(h, k0):
    h.hooks.append(lambda h, k: h.runner.recorder.kill_writer() if k == k0 else None)


def _runner_killed(h, k0):
    def hook(h, k):
        if k == k0:
            h.runner_alive = False

    h.hooks.append(hook)


class _BadChainRunner(Runner):
    """A runner whose chain output is corrupted from a cycle on (a software fault between chain and gate)."""

    corrupt: Callable[[int, np.ndarray], np.ndarray] | None = None

    def _chain_request(self):
        p = super()._chain_request()
        return p if self.corrupt is None else self.corrupt(self.cycles, p)


def _chain(fn):
    def install(h, k0):
        h.runner.corrupt = lambda k, p: fn(k, k0, p)

    return install


def _disarm_then_request(h, k0):
    _operator("disarm")(h, k0)
    h.runner.corrupt = lambda k, p: np.full(4, 20e5) if k == k0 + 5 else p


def _stale_limit(cfg, sbc, k0):
    return k0 + cfg.stale_cycles


def _mismatch_deadline(cfg, sbc, k0):
    # the unit's dead time and release (about 10 periods), then the debounce
    return k0 + cfg.gate.mismatch_delay_periods + cfg.gate.mismatch_periods + 10


FAULTS: dict[str, Fault] = {f.name: f for f in [
    Fault("dropped_frames", "one WHEEL_SPEEDS_REAR frame lost on the wire (the next one's counter skips)",
          "counter", _drop_once, lambda cfg, sbc, k: k + 1),
    Fault("stale_inputs", "BRAKE frames stop arriving", "input_stale", _drop_from, _stale_limit),
    Fault("counter_skip", "a BRAKE frame's counter jumps by two", "counter", _bytes_at(_skip), _at(0)),
    Fault("counter_repeat", "a BRAKE frame repeats the previous counter", "counter", _bytes_at(_repeat), _at(0)),
    Fault("bad_checksum", "a BRAKE frame with a corrupted checksum", "checksum", _bytes_at(_bad_crc), _at(0)),
    Fault("wrong_dlc", "a BRAKE frame 7 bytes long", "dlc", _bytes_at(_short), _at(0)),
    Fault("foreign_sender", "another node sends EHB_COMMAND (enable, 50 bar)", "foreign_sender", _foreign, _at(0)),
    Fault("bus_off", "the runner's controller goes bus-off for 30 periods, then recovers; reset and re-arm",
          "bus_off", _bus_off, _at(0), duration_periods=100),
    Fault("policy_raises", "the policy raises an exception", "policy_exception", _policy("raise"), _at(0)),
    Fault("policy_nan", "the policy returns NaN", "policy_nan", _policy("nan"), _at(0)),
    Fault("policy_overrun", "the policy takes 1.5 periods (1.5 budgets where its budget is longer)", "policy_overrun",
          _policy("overrun"), _at(0)),
    Fault("estop", "the operator presses the e-stop", "estop", _operator("estop"), _at(0)),
    Fault("interlock_k15", "ignition K15 drops while active", "interlock",
          _set_at(lambda h: setattr(h.car.ehb, "k15_on", False)), _at(0)),
    Fault("interlock_usam", "wake-up Usam drops while active", "interlock",
          _set_at(lambda h: setattr(h.car.ehb, "usam_on", False)), _at(0)),
    Fault("accumulator_low", "the accumulator falls to 110 bar, below the 120 bar floor", "interlock",
          _set_at(lambda h: setattr(h.car.ehb, "accumulator_pa", 110e5)), _at(0)),
    Fault("ehb_fault", "the EHB unit sets its fault flag", "ehb_fault",
          _set_at(lambda h: setattr(h.car.ehb, "fault", True)), _at(0)),
    Fault("pressure_mismatch", "the EHB unit stops building pressure (hydraulic failure)", "pressure_mismatch",
          _set_at(lambda h: setattr(h.car.ehb, "hydraulic_gain", 0.0)), _mismatch_deadline),
    Fault("wheel_speed_mismatch", "the RL wheel-speed sensor reads 0", "wheel_speed_mismatch", _wheel_dead,
          lambda cfg, sbc, k: k + cfg.gate.wheel_speed_periods - 1),
    Fault("clock_jump", "the loop clock jumps 0.5 s forward", "clock_jump", _clock, _at(0)),
    Fault("logger_killed", "the frame logger thread dies", "logger", _logger, _at(0)),
    Fault("runner_killed", "the runner stops; the EHB unit must time out on its own", "ehb_timeout",
          _runner_killed, lambda cfg, sbc, k: k + sbc.timeout_periods),
    Fault("disarm_during_braking", "the operator disarms while the EHB brakes", "disarmed", _operator("disarm"),
          _at(0)),
    Fault("pressure_above_max", "the chain asks for 170 bar", "pressure_limit",
          _chain(lambda k, k0, p: np.full(4, 170e5) if k >= k0 else p), _at(0)),
    Fault("pressure_rate", "the chain's request jumps by 50 bar in one period", "pressure_rate",
          _chain(lambda k, k0, p: p + 50e5 if k >= k0 else p), _at(0)),
    Fault("request_while_disarmed", "the operator disarms, then the chain asks for 20 bar", "request_not_active",
          _disarm_then_request, lambda cfg, sbc, k: k + 5),
]}


def list_faults() -> list[dict]:
    return [{"fault": f.name, "description": f.description, "expect": f.expect} for f in FAULTS.values()]


DRIVE = dict(v0_mps=25.0, decel_mps2=4.0, hold_s=0.5)  # cruise 0.5 s, then brake at 4 m/s^2


def run_fault(name: str, policy="proportional-0.4", inject_s: float = 1.2, out_dir: str | Path | None = None,
              config: RunnerConfig | None = None) -> dict:
    """Inject fault `name` into a stop from 25 m/s at 4 m/s^2 (braking from 0.5 s on) and report the reaction."""
    if name not in FAULTS:
        raise ValueError(f"fault {name!r}: unknown; known: {sorted(FAULTS)}")
    f = FAULTS[name]
    cfg = config or RunnerConfig()
    sbc = SbcSettings()
    k0 = int(round(inject_s / cfg.period_s))
    cond = f.condition(cfg, sbc, k0)
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="regen-fault-")
        out_dir = tmp.name
    box: dict = {}

    def setup(h: Harness) -> None:
        box["h"] = h
        f.install(h, k0)

        def arm_monitor(h, k):
            if k == cond + 1:
                h.monitor.safe_from = k  # from the period after the condition on, every frame must be safe

        h.hooks.append(arm_monitor)

    try:
        res = run_sil(policy, cycle=cycles.stop(**DRIVE), with_env=False,
                      duration_s=(k0 + f.duration_periods) * cfg.period_s, config=cfg, sbc=sbc, out_dir=out_dir,
                      setup_hook=setup, runner_factory=_BadChainRunner)
        h = box["h"]
        states = h.states
        active_at_injection = k0 > 0 and states[k0 - 1] == GateState.ACTIVE
        pressure_at_injection = float(np.max(h.car.log[0, k0 - 1, _ehb_cols()]))
        if f.expect == "ehb_timeout":
            zero = [k for k in range(k0, len(h.sbc_request_zero)) if h.sbc_request_zero[k]]
            detected = zero[0] if zero else None
            safe_state = "ehb_timeout" if detected is not None else "not reached"
            reason = (f"simulated EHB unit: no valid command since cycle {k0 - 1}, timeout "
                      f"{sbc.timeout_periods} periods: its request went to 0 at cycle {detected}")
        else:
            target = GateState.DISARMED if f.expect == "disarmed" else GateState.FAULT
            hit = [k for k in range(k0, len(states)) if states[k] == target]
            detected = hit[0] if hit else None
            safe_state = states[detected].name.lower() if detected is not None else "not reached"
            reason = _logged_reason(res.files.get("events"), f.expect)
        # the frame of the detecting period is already the safe one (the gate decides before sending)
        reaction = None if detected is None else max(0, detected - cond)
        out = {"fault": name, "description": f.description, "expected": f.expect, "safe_state": safe_state,
               "reaction_periods": reaction, "unsafe_commands": len(h.monitor.unsafe),
               "unsafe_detail": [f"cycle {k}: {why}" for k, why in h.monitor.unsafe[:5]],
               "logged_reason": reason, "injected_cycle": k0, "condition_cycle": cond, "detected_cycle": detected,
               "active_at_injection": bool(active_at_injection),
               "ehb_pressure_at_injection_bar": pressure_at_injection / 1e5,
               "command_frames": h.monitor.frames, "final_state": res.final_state}
        if name == "bus_off":
            out["recovered_active"] = any(s == GateState.ACTIVE for s in states[k0 + 55:])
        return out
    finally:
        if tmp is not None:
            tmp.cleanup()


def _ehb_cols() -> list[int]:
    from vehicle.signals import LOG_INDEX

    return [LOG_INDEX[f"ehb_pressure_{c}_pa"] for c in ("fl", "fr", "rl", "rr")]


def _logged_reason(events_path: str | None, expect: str) -> str:
    """The first fault (or disarm) line of the events file, as the log holds it."""
    if not events_path or not Path(events_path).is_file():
        return ""
    kind = "disarm" if expect == "disarmed" else "fault"
    for line in Path(events_path).read_text().splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3 and parts[1] == kind:
            return parts[2].removeprefix("-: ")
    return ""
