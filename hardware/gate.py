"""The safety gate between the emulation chain and the EHB unit, modelled on openpilot's panda safety.

A state machine: DISARMED -> ARMED -> ACTIVE, and FAULT from anywhere, latched until the operator resets it
(then DISARMED). Arming needs the operator's arm edge and every interlock: EHB ready, Usam and K15 on,
accumulator above its floor, no EHB fault flag, fresh and valid inputs. ARMED sends the enable bit with zero
pressure; the unit's acknowledgement (ehb_remote_active) makes it ACTIVE, and only ACTIVE passes pressures.

A request that breaks a limit is BLOCKED, never clamped (as panda's tx hook refuses a frame rather than
editing it): the frame carries zero pressure and no enable, additive regen is off, and the gate latches a
FAULT naming the limit. Every fault reaches the safe state in the very period it is seen. The gate only ever
commands the EHB's own calipers: the OEM brakes have no signal on this bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

ABSOLUTE_MAX_PRESSURE_PA = 160e5  # the EHB accumulator's charge pressure: no configuration may exceed it


class GateState(IntEnum):
    DISARMED = 0
    ARMED = 1
    ACTIVE = 2
    FAULT = 3


# fault name -> (code on the heartbeat, what it means)
FAULTS: dict[str, tuple[int, str]] = {
    "input_stale": (1, "a required input frame did not arrive within its stale limit"),
    "counter": (2, "an input frame's rolling counter skipped or repeated"),
    "checksum": (3, "an input frame's checksum is wrong"),
    "dlc": (4, "an input frame has the wrong length"),
    "foreign_sender": (5, "a frame on the command ID that this runner did not send"),
    "bus_off": (6, "the CAN controller went bus-off or a send failed"),
    "policy_exception": (7, "the policy raised"),
    "policy_nan": (8, "the policy returned NaN or inf"),
    "policy_overrun": (9, "the policy took longer than its budget of the period"),
    "estop": (10, "the operator's e-stop"),
    "interlock": (11, "an interlock dropped while armed or active (EHB ready, Usam, K15, accumulator floor)"),
    "ehb_fault": (12, "the EHB unit reports a fault"),
    "pressure_mismatch": (13, "measured EHB pressure departs from the request beyond its bound"),
    "wheel_speed_mismatch": (14, "the undriven wheel speeds disagree with the vehicle speed"),
    "clock_jump": (15, "the loop clock jumped (backwards, or forwards by several periods)"),
    "logger": (16, "the frame logger stopped"),
    "pressure_limit": (17, "a pressure request above the configured maximum"),
    "pressure_rate": (18, "a pressure request rising faster than the rate limit"),
    "request_not_active": (19, "a non-zero pressure request while the gate is not active"),
    "request_invalid": (20, "a pressure request that is NaN, inf or negative"),
    "operator_stale": (21, "the operator panel's frames stopped while armed or active"),
}
FAULT_NAMES = {code: name for name, (code, _) in FAULTS.items()}


@dataclass(frozen=True)
class GateConfig:
    """Limits and debounces of the safety gate (SI units).

    Arguments:
        max_pressure_pa: highest EHB pressure the gate passes (never above 160 bar).
        max_rate_pa_per_s: fastest pressure rise the gate passes between two commands (releases are free).
        accumulator_floor_pa: the accumulator must hold at least this to arm and stay active.
        mismatch_bound_pa, mismatch_fraction: |measured - request| may exceed max(bound, fraction * request)...
        mismatch_periods: ...for at most this many consecutive periods.
        mismatch_delay_periods: the request is compared with the measurement this many periods later (the
            unit's dead time and lag).
        wheel_speed_bound_mps, wheel_speed_periods: |vehicle speed - mean undriven wheel speed| bound and its
            debounce.
        period_s: the runner's period.
    """

    max_pressure_pa: float = 100e5
    max_rate_pa_per_s: float = 2.0e8
    accumulator_floor_pa: float = 120e5
    mismatch_bound_pa: float = 10e5
    mismatch_fraction: float = 0.3
    mismatch_periods: int = 20
    mismatch_delay_periods: int = 8
    wheel_speed_bound_mps: float = 1.0
    wheel_speed_periods: int = 3
    period_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("max_pressure_pa", "max_rate_pa_per_s", "accumulator_floor_pa", "mismatch_bound_pa",
                     "wheel_speed_bound_mps", "period_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"GateConfig.{name} = {v!r}: expected a finite number > 0")
        if self.max_pressure_pa > ABSOLUTE_MAX_PRESSURE_PA:
            raise ValueError(f"GateConfig.max_pressure_pa = {self.max_pressure_pa!r}: expected at most "
                             f"{ABSOLUTE_MAX_PRESSURE_PA:g} Pa (160 bar, the accumulator pressure)")
        if not 0 <= self.mismatch_fraction < 1:
            raise ValueError(f"GateConfig.mismatch_fraction = {self.mismatch_fraction!r}: expected [0, 1)")
        for name in ("mismatch_periods", "mismatch_delay_periods", "wheel_speed_periods"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"GateConfig.{name} = {v!r}: expected an integer >= 1")


@dataclass
class GateInputs:
    """What the gate sees in one period (decoded by the runner).

    faults: (name, reason) of the conditions the runner found this period (input checks, policy, logger, bus).
    inputs_fresh: every required input frame is fresh and valid.
    operator_fresh: the operator panel's frames are fresh.
    """

    faults: list[tuple[str, str]] = field(default_factory=list)
    inputs_fresh: bool = False
    operator_fresh: bool = False
    arm: bool = False
    disarm: bool = False
    estop: bool = False
    reset: bool = False
    ehb_ready: bool = False
    ehb_fault: bool = False
    ehb_remote: bool = False
    usam_on: bool = False
    k15_on: bool = False
    accumulator_pa: float = 0.0
    measured_pa: np.ndarray = field(default_factory=lambda: np.zeros(4))
    vehicle_speed_mps: float = 0.0
    undriven_wheel_speed_mps: float = 0.0


@dataclass
class GateOutput:
    pressure_pa: np.ndarray
    enable: bool
    state: GateState
    fault: str  # "" unless a fault was latched this period
    reason: str


class SafetyGate:
    """The gate's state machine (one car).

    Arguments:
        config: GateConfig.
    """

    def __init__(self, config: GateConfig | None = None) -> None:
        self.config = config or GateConfig()
        self.state = GateState.DISARMED
        self.fault_name = ""
        self.fault_reason = ""
        self.events: list[tuple[str, str, str]] = []  # (event, name, reason), for the log
        self._prev_sent = (0.0,) * 4
        # the pressures sent in the last mismatch_delay_periods + 1 periods: a ring, _oldest its oldest entry
        self._history = [(0.0,) * 4] * (self.config.mismatch_delay_periods + 1)
        self._oldest = 0
        self._mismatch_count = 0
        self._wheel_count = 0
        self._last = {"arm": False, "reset": False}

    def force_fault(self, name: str, reason: str) -> None:
        """Latch a fault found outside `step` (a failed send) unless one is latched already."""
        self._latch(name, reason)

    # ------------------------------------------------------------------ helpers
    def _latch(self, name: str, reason: str) -> None:
        if self.state != GateState.FAULT:
            self.state = GateState.FAULT
            self.fault_name, self.fault_reason = name, reason
            self.events.append(("fault", name, reason))

    def interlocks(self, inp: GateInputs) -> str:
        """"" when every interlock holds, else the first that does not."""
        if not inp.usam_on:
            return "Usam (wake-up) off"
        if not inp.k15_on:
            return "K15 (ignition) off"
        if not inp.accumulator_pa >= self.config.accumulator_floor_pa:
            return (f"accumulator {inp.accumulator_pa / 1e5:.1f} bar below the floor "
                    f"{self.config.accumulator_floor_pa / 1e5:.1f} bar")
        if not inp.ehb_ready:
            return "EHB not ready"
        return ""

    def _plausibility(self, inp: GateInputs) -> None:
        cfg = self.config
        expected = self._history[self._oldest]
        measured = np.asarray(inp.measured_pa, dtype=np.float64).tolist()
        b0, frac = cfg.mismatch_bound_pa, cfg.mismatch_fraction
        # (one loop of floats: this runs every period; a NaN measurement compares False, a mismatch)
        if all(abs(m - e) <= (b0 if b0 >= frac * e else frac * e) for m, e in zip(measured, expected, strict=True)):
            self._mismatch_count = 0
        else:
            self._mismatch_count += 1
        if self._mismatch_count >= cfg.mismatch_periods:
            err = [abs(m - e) for m, e in zip(measured, expected, strict=True)]
            bound = [max(b0, frac * e) for e in expected]
            k = max(range(4), key=lambda j: err[j] - bound[j] if math.isfinite(err[j]) else math.inf)
            self._latch("pressure_mismatch", f"EHB corner {('fl', 'fr', 'rl', 'rr')[k]}: measured "
                        f"{float(inp.measured_pa[k]) / 1e5:.2f} bar, requested {expected[k] / 1e5:.2f} bar for "
                        f"{self._mismatch_count} periods (bound {bound[k] / 1e5:.2f} bar)")
        dv = abs(inp.vehicle_speed_mps - inp.undriven_wheel_speed_mps)
        if dv > cfg.wheel_speed_bound_mps or not math.isfinite(dv):
            self._wheel_count += 1
        else:
            self._wheel_count = 0
        if self._wheel_count >= cfg.wheel_speed_periods:
            self._latch("wheel_speed_mismatch", f"vehicle speed {inp.vehicle_speed_mps:.2f} m/s, undriven wheels "
                        f"{inp.undriven_wheel_speed_mps:.2f} m/s for {self._wheel_count} periods "
                        f"(bound {cfg.wheel_speed_bound_mps:g} m/s)")

    def _limits(self, req: list[float]) -> tuple[str, str]:
        cfg = self.config
        if not all(map(math.isfinite, req)) or min(req) < 0.0:
            return "request_invalid", f"pressure request {req} Pa"
        if max(req) > cfg.max_pressure_pa:
            return "pressure_limit", (f"pressure request {max(req) / 1e5:.2f} bar above the maximum "
                                      f"{cfg.max_pressure_pa / 1e5:.2f} bar")
        rise = max(r - p for r, p in zip(req, self._prev_sent, strict=True))  # releases are not limited
        if rise > cfg.max_rate_pa_per_s * cfg.period_s:
            return "pressure_rate", (f"pressure request rises by {rise / 1e5:.2f} bar in one period, limit "
                                     f"{cfg.max_rate_pa_per_s * cfg.period_s / 1e5:.2f} bar")
        return "", ""

    # ------------------------------------------------------------------ one period
    def step(self, inp: GateInputs, request_pa) -> GateOutput:
        """Advance one period: the runner's detected faults, the operator, the interlocks and plausibility,
        then the request's limits; returns the command to send (zero pressure, no enable unless ACTIVE)."""
        req = np.asarray(request_pa, dtype=np.float64).reshape(4)
        r = req.tolist()
        requested = any(x != 0.0 for x in r)  # NaN counts as a request
        before = self.state
        for name, reason in inp.faults:
            self._latch(name, reason)
        if inp.estop:
            self._latch("estop", "operator e-stop")
        if inp.ehb_fault:
            self._latch("ehb_fault", "EHB unit fault flag set")
        self._plausibility(inp)
        if self.state in (GateState.ARMED, GateState.ACTIVE):
            lost = self.interlocks(inp)
            if lost:
                self._latch("interlock", lost)
            elif not inp.operator_fresh:
                self._latch("operator_stale", "operator panel frames stale")
            elif not inp.inputs_fresh:
                self._latch("input_stale", "required inputs not fresh")
        arm_edge = inp.arm and not self._last["arm"]
        reset_edge = inp.reset and not self._last["reset"]
        self._last.update(arm=inp.arm, reset=inp.reset)
        if self.state == GateState.FAULT:
            if reset_edge and not inp.estop:
                self.state = GateState.DISARMED
                self.events.append(("reset", self.fault_name, "operator reset"))
                self.fault_name = self.fault_reason = ""
                self._mismatch_count = self._wheel_count = 0
        elif inp.disarm and self.state != GateState.DISARMED:
            self.state = GateState.DISARMED
            self.events.append(("disarm", "", "operator disarm"))
        elif self.state == GateState.DISARMED and arm_edge:
            why = self.interlocks(inp) or ("inputs not fresh" if not inp.inputs_fresh else "") or \
                ("operator panel stale" if not inp.operator_fresh else "")
            if why:
                self.events.append(("arm_refused", "", why))
            else:
                self.state = GateState.ARMED
                self.events.append(("armed", "", "operator arm with all interlocks"))
        elif self.state == GateState.ARMED and inp.ehb_remote:
            self.state = GateState.ACTIVE
            self.events.append(("active", "", "EHB follows the requests"))
        # the request: passed only while ACTIVE, and only within every limit
        out = None
        enable = False
        if self.state == GateState.ACTIVE and before == GateState.ACTIVE:
            name, reason = self._limits(r)
            if name:
                self._latch(name, reason)
            else:
                out, enable = req.copy(), True
        elif self.state in (GateState.ARMED, GateState.ACTIVE):
            enable = True  # arming: the unit takes remote mode at zero pressure
            if requested:
                self._latch("request_not_active", f"pressure request {req.max() / 1e5:.2f} bar before active")
                enable = False
        elif requested and self.state != GateState.FAULT and before != GateState.ACTIVE:
            # (the period of a disarm still carries the active period's request: blocked, not a fault)
            self._latch("request_not_active", f"pressure request {req.max() / 1e5:.2f} bar while disarmed")
        if out is None:
            out, sent = np.zeros(4), (0.0, 0.0, 0.0, 0.0)
        else:
            sent = tuple(r)  # (the request passed unchanged)
        self._prev_sent = sent
        self._history[self._oldest] = sent  # the oldest entry gives way to this period's
        self._oldest = (self._oldest + 1) % len(self._history)
        latched = self.fault_name if self.state == GateState.FAULT and before != GateState.FAULT else ""
        return GateOutput(out, enable, self.state, latched, self.fault_reason)

    @property
    def fault_code(self) -> int:
        return FAULTS[self.fault_name][0] if self.fault_name else 0
