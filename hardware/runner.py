"""The hardware runner: the env's policy and emulation chain in the car, at a fixed rate over CAN.

Every period (100 Hz): drain the bus and check each frame (ID, DLC, checksum, counter, sender), decode the car's
signals into the measured-signal array (vehicle.signals.MEASURED_SIGNALS order), build the observation with the
env's ObservationBuilder, call the Policy, run the EmulationChain on the measured signals to turn the regen
request into EHB pressures, pass them through the SafetyGate and send the command frame (and a heartbeat).
A policy trained in the env therefore runs here without a line changed.

`Runner.cycle(now)` is one period (the lock-step SIL and the log replay call it directly); `Runner.run()` is
the real-time loop on the monotonic clock, with deadline misses counted and a "lagging" flag (openpilot's
Ratekeeper pattern).
"""

from __future__ import annotations

import collections
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path

import can
import numpy as np

from regen_env.core import CarSetup, RegenCore, car_setup
from regen_env.observation import ObservationBuilder
from regen_env.policy import ControlSpec, Policy
from vehicle import kernels as K
from vehicle.chain import MAX_MOTORS, EmulationChain
from vehicle.params import per_env
from vehicle.signals import CORNERS, MEASURED_INDEX, MEASURED_NAMES

from . import rt
from .dbc import (
    CAR_FRAMES,
    CMD,
    EHB_FRAMES,
    EHB_FRONT,
    EHB_REAR,
    HEARTBEAT,
    NEVER_RECEIVED_AGE,
    OPERATOR,
    REQUIRED_INPUTS,
    Codec,
    codec,
)
from .gate import GateConfig, GateInputs, GateOutput, GateState, SafetyGate
from .record import Recorder

CAN_ERR_BUSOFF = 0x40  # socketcan error class bit (linux/can/error.h) in an error frame's ID


@dataclass(frozen=True)
class RunnerConfig:
    """The runner's timing and checks.

    Arguments:
        period_s: loop period (100 Hz).
        stale_cycles: an input is stale after this many of its own cycle times without a valid frame.
        policy_budget_fraction: the policy may take at most this share of the period.
        max_clock_gap_periods: a gap between two cycle starts beyond this many periods is a clock jump.
        heartbeat_every: send the heartbeat every this many periods.
        engage_ramp_s: after the gate turns ACTIVE, the policy's regen request is scaled from 0 to full over
            this time, as openpilot ramps its torque in on engagement: a policy that wants regen at once
            (engaged while coasting at speed) otherwise steps the EHB request past the gate's rise limit and
            faults. None: gate.max_pressure_pa / gate.max_rate_pa_per_s (0.05 s), the shortest ramp over
            which a step to the gate's maximum pressure stays within its rise limit; 0: no ramp.
        gate: the safety gate's limits.
    """

    period_s: float = 0.01
    stale_cycles: int = 3
    policy_budget_fraction: float = 0.5
    max_clock_gap_periods: float = 3.0
    heartbeat_every: int = 10
    engage_ramp_s: float | None = None
    gate: GateConfig = field(default_factory=GateConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and 1e-3 <= self.period_s <= 0.1):
            raise ValueError(f"RunnerConfig.period_s = {self.period_s!r}: expected seconds in [0.001, 0.1]")
        if abs(self.gate.period_s - self.period_s) > 1e-12:
            raise ValueError(f"RunnerConfig.gate.period_s = {self.gate.period_s!r} differs from period_s = "
                             f"{self.period_s!r}")
        if not isinstance(self.stale_cycles, int) or self.stale_cycles < 1:
            raise ValueError(f"RunnerConfig.stale_cycles = {self.stale_cycles!r}: expected an integer >= 1")
        if self.engage_ramp_s is None:
            object.__setattr__(self, "engage_ramp_s", self.gate.max_pressure_pa / self.gate.max_rate_pa_per_s)
        if not (isinstance(self.engage_ramp_s, int | float) and math.isfinite(self.engage_ramp_s)
                and 0.0 <= self.engage_ramp_s <= 10.0):
            raise ValueError(f"RunnerConfig.engage_ramp_s = {self.engage_ramp_s!r}: expected seconds in [0, 10]")
        if not 0 < self.policy_budget_fraction <= 1:
            raise ValueError(f"RunnerConfig.policy_budget_fraction = {self.policy_budget_fraction!r}: "
                             "expected (0, 1]")


class InputMonitor:
    """Per input message: the latest valid payload, its age in periods and its counter (panda's rx checks).

    A period's frames are checked and decoded together by the codec's compiled table (hardware.dbc.FrameTable);
    `values[name]` is a view of the latest valid payload, `updated` the messages that arrived valid since
    `begin_cycle`."""

    def __init__(self, cdc: Codec, names, period_s: float, stale_cycles: int) -> None:
        self.codec = cdc
        self.names = tuple(names)
        self.limit = {n: stale_cycles * max(1, round(cdc.spec(n).cycle_time_s / period_s)) for n in self.names}
        self.table = cdc.table(self.names, [self.limit[n] for n in self.names])
        self.values = {n: self.table.row(n) for n in self.names}
        self._row = {n: i for i, n in enumerate(self.names)}

    def begin_cycle(self) -> None:
        self.table.begin_cycle()

    def accept_all(self, frames) -> list[tuple[str, str]]:
        """Take frames (frame_id, data, is_extended) in arrival order: (fault name, reason) of each bad one."""
        return self.table.check(frames)

    def accept(self, msg: can.Message) -> tuple[str, str] | None:
        """Take a frame: None if valid (or not an input), else (fault name, reason)."""
        bad = self.table.check(((msg.arbitration_id, msg.data, msg.is_extended_id),))
        return bad[0] if bad else None

    @property
    def updated(self) -> set[str]:
        return {self.names[i] for i in np.flatnonzero(self.table.updated)}

    def age(self, name: str) -> int:
        return int(self.table.age[self._row[name]])

    def fresh(self, name: str) -> bool:
        return self.table.age[self._row[name]] <= self.limit[name]

    def stale(self, names) -> list[str]:
        age = self.table.age
        return [n for n in names if age[self._row[n]] > self.limit[n]]


def control_spec(setup: CarSetup, obs: ObservationBuilder, n_motors: int, period_s: float) -> ControlSpec:
    """The ControlSpec the env gives its policies for the same car (RegenCore's own construction, reused)."""
    from types import SimpleNamespace

    return RegenCore._control_spec(SimpleNamespace(setup=setup, obs=obs, n_motors=n_motors,
                                                   control_period_s=period_s))


def policy_name(policy: str) -> str:
    """The make_policy name of a strategy name or a saved model's path (a .zip becomes "sb3:PATH")."""
    if policy.endswith(".zip") and not policy.startswith(("sb3:", "zoo:")):
        if not Path(policy).is_file():
            raise ValueError(f"policy = {policy!r}: no such model file")
        return f"sb3:{policy}"
    return policy


def load_policy(policy: str | Policy | Callable) -> Policy:
    """A Policy from a make_policy name ("proportional-0.4", "sb3:PATH" where agents supports it), a saved
    stable-baselines3 model (a .zip path, through make_policy("sb3:PATH")), a Policy object, or a callable
    obs (1, n_obs) -> action (1, n_motors)."""
    from agents.registry import make_policy

    if isinstance(policy, str):
        name = policy_name(policy)
        try:
            return make_policy(name)
        except ValueError as e:
            if name.startswith("sb3:"):
                raise ValueError(f"policy = {policy!r}: this version of agents cannot load saved models "
                                 f"({e}); pass a Policy object instead") from None
            raise
    if isinstance(policy, Policy):
        return policy
    if callable(policy):
        return _CallablePolicy(policy)
    raise ValueError(f"policy = {policy!r}: expected a strategy name, a model .zip, a Policy or a callable")


class _CallablePolicy:
    def __init__(self, fn: Callable) -> None:
        self.fn = fn
        self.name = getattr(fn, "__name__", "callable")

    def bind(self, spec: ControlSpec, n_envs: int):
        return self

    def reset(self, mask=None) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.fn(obs)


# runner-side columns of the signal table beyond the measured signals
TABLE_EXTRA = ("speed_mps", "pedal_travel_m", "throttle", "oem_pressure_front_pa", "oem_pressure_rear_pa",
               *(f"ehb_request_{c}_pa" for c in CORNERS), *(f"ehb_pressure_{c}_pa" for c in CORNERS),
               *(f"wheel_speed_{c}_rad_s" for c in CORNERS), *(f"disc_temperature_{c}_c" for c in CORNERS),
               "engine_torque_nm", "engine_speed_rad_s", "regen_request_nm", "soc_percent", "ehb_enable",
               "gate_state", "fault_code", "policy_action", "runner_cycle_time_us")


def one_torch_thread() -> None:
    """The loop is one core's work (pinned, in the car): a policy's torch gets one intra-op thread. With
    torch's default (one per core) a call can wait on, and spin for, a worker that another process holds on
    the other core, and a pinned loop would run both threads on its one core."""
    torch = sys.modules.get("torch")  # only where a policy brought it in
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


class Runner:
    """The car's real-time computer: policy, emulation chain and safety gate on a CAN bus.

    Description:
        One `cycle(now)` per period decodes the latest frames, builds the observation (regen_env.observation),
        calls the policy, runs the chain (vehicle.chain.EmulationChain.step_measured) and sends the gated
        command. Without an ACTIVE gate the chain gets no regen request, so its energy books match what the
        car did. A dry run gives the chain the policy's request as if the gate were ACTIVE and logs the
        pressures it would command (ehb_request_*), while the gate sees no request and nothing is sent.

    Arguments:
        bus: a python-can bus (socketcan in the car; virtual or udp_multicast for the simulated car).
        policy: a make_policy name, a saved model .zip, a Policy or a callable (see load_policy).
        setup: car, driveline and chain (regen_env.core.car_setup; an EHB car).
        config: RunnerConfig.
        recorder: a Recorder for frames, signals and events (None: no files).
        dry_run: listen and compute without sending anything.
        out_dir, stem: with no recorder, write the logs to out_dir/<stem>.log, _signals.csv, _events.txt.
        channel: the CAN channel the frame log names (the bus's channel, can0 in the car).
    """

    def __init__(self, bus: can.BusABC, policy, setup: str | CarSetup = "saab-93-ehb",
                 config: RunnerConfig | None = None, recorder: Recorder | None = None, dry_run: bool = False,
                 out_dir: str | Path | None = None, stem: str = "run", channel: str = "can0") -> None:
        self.setup = car_setup(setup) if isinstance(setup, str) else setup
        if self.setup.is_bev or not self.setup.car.has_ehb:
            raise ValueError(f"car {self.setup.car.name!r}: the runner commands EHB pressures; this car "
                             "regenerates through its own motor")
        self.config = cfg = config or RunnerConfig()
        chain_params = self.setup.chain
        if abs(chain_params.period_s - cfg.period_s) > 1e-12:
            import dataclasses

            chain_params = dataclasses.replace(chain_params, period_s=cfg.period_s)
        self.bus = bus
        self.dry_run = bool(dry_run)
        self.codec = codec()
        car = self.setup.car
        self.chain = EmulationChain(car, self.setup.driveline, chain_params, 1)
        self.obs = ObservationBuilder(car, self.chain, cfg.period_s, self.setup.measured_driveline)
        self.spec = control_spec(self.setup, self.obs, self.chain.n_motors, cfg.period_s)
        self._peak_nm = tuple(float(x) for x in np.asarray(self.spec.peak_wheel_torque_nm).flat)
        self.policy = load_policy(policy)
        self.policy.bind(self.spec, 1)
        one_torch_thread()
        self._warm_up_policy()
        self.gate = SafetyGate(cfg.gate)
        self.inputs = InputMonitor(self.codec, (*CAR_FRAMES, *EHB_FRAMES, OPERATOR), cfg.period_s, cfg.stale_cycles)
        self._warm_up_codec()
        self.meas = np.zeros((1, K.N_MEAS))
        # each valid frame's measured signals land in the chain's measured row as the frame is decoded
        dest = {n: np.array([MEASURED_INDEX.get(s, -1) for s in self.codec.spec(n).signals])
                for n in (*CAR_FRAMES, *EHB_FRAMES)}
        self.inputs.table.scatter(self.meas[0], dest)
        # the signal table leaves empty what no frame has carried yet (not the zeros the row starts with); the
        # EV frames stay 0: the runner's car (an engine car with the EHB) has no traction motor
        self._meas_of_frame = [(self.inputs._row[n], d[d >= 0]) for n, d in dest.items()
                               if n not in ("EV_MOTOR", "EV_BATTERY")]
        self._disc_row = self.inputs._row["DISC_TEMPERATURES"] if "DISC_TEMPERATURES" in dest else None
        def pick(frame: str, *signals: str) -> itemgetter:  # the gate's signals out of a frame's payload
            return itemgetter(*(self.codec.spec(frame).signals.index(s) for s in signals))

        self._pick_op = pick(OPERATOR, "operator_arm", "operator_disarm", "operator_estop", "operator_reset")
        self._pick_rear = pick(EHB_REAR, "ehb_ready", "ehb_fault", "ehb_remote_active", "ehb_usam_on", "ehb_k15_on",
                               "ehb_pressure_rl_pa", "ehb_pressure_rr_pa")
        self._pick_front = pick(EHB_FRONT, "ehb_accumulator_pressure_pa", "ehb_pressure_fl_pa", "ehb_pressure_fr_pa")
        self._speed_col = MEASURED_INDEX["vehicle_speed_mps"]
        w0 = MEASURED_INDEX["wheel_speed_fl_rad_s"]
        prop = car.effective_propulsion
        rear_undriven = prop.driven_axle == "front"
        self._undriven = (w0 + 2, w0 + 3) if rear_undriven else (w0, w0 + 1)  # their measured columns
        radius = (car.wheel.rear_rolling_radius_m if rear_undriven else car.wheel.front_rolling_radius_m)
        self._undriven_radius_m = float(np.max(per_env(radius, 1)))
        self._tx_ids = {self.codec.spec(CMD).frame_id, self.codec.spec(HEARTBEAT).frame_id}
        self._cmd_counter = 0
        self._cmd_values = np.zeros(len(self.codec.spec(CMD).signals))  # the command frame's payload, reused
        self._no_request = np.zeros(4)  # what a dry run's gate sees
        self._active_periods = 0  # periods the policy's request has been passed since the gate turned ACTIVE
        self._sent_recent: collections.deque = collections.deque(maxlen=8)
        self._hb_counter = 0
        self.cycles = 0
        self.deadline_misses = 0
        self.miss_times: collections.deque = collections.deque(maxlen=10_000)  # loop-clock start of each missed cycle
        self.lagging = False
        self.last_cycle_us = 0.0
        self.cycle_us: collections.deque = collections.deque(maxlen=100_000)  # runner work per cycle, no policy
        self.send_times: collections.deque = collections.deque(maxlen=100_000)
        self._dt_window: collections.deque = collections.deque(maxlen=100)
        self._last_now: float | None = None
        self.backlog_discarded = 0  # frames queued before run() started, dropped unread
        self.events: list[tuple[float, str, str, str]] = []
        self.last_output: GateOutput | None = None
        self.last_action = np.zeros((1, self.chain.n_motors))
        self._regen_wheel_nm = np.zeros((1, MAX_MOTORS))  # the chain kernel's regen input, all motor slots
        self.regen_nm = self._regen_wheel_nm[:, :self.chain.n_motors]  # this period's regen request (a view)
        if recorder is None and out_dir is not None:
            recorder = Recorder(out_dir, stem, ["env", "time_s", *TABLE_EXTRA,
                                                *(f"meas_{n}" for n in MEASURED_NAMES)], channel=channel)
        self.recorder = recorder
        # the policy's time: wall time in the car; the lock-step SIL sets thread CPU time (time.thread_time), so
        # that other processes preempting this one on a shared machine do not read as an overrun
        self.policy_clock: Callable[[], float] = time.perf_counter
        self.policy_budget_s = cfg.policy_budget_fraction * cfg.period_s  # the lock-step SIL widens it to a period
        self._warm_up_chain()

    def _warm_up_chain(self) -> None:
        """Load the observation builder's and the chain's compiled kernels here (numba's cache: ~45 ms), not in
        the first period, which read that as a clock jump and faulted the gate; then start both afresh."""
        self.obs.build(self.meas)
        self.chain.advance_measured(self.meas, self._regen_wheel_nm)
        self.chain.reset()
        self.obs.reset(self.meas)

    def _warm_up_policy(self, calls: int = 3) -> None:
        """Make the policy's first calls here, not in the first period: a torch model's first call takes
        5-7 ms of lazy set-up, which the first period read as a policy overrun (and faulted the gate from its
        first cycle). A policy that raises is left to the loop, which turns that into a fault; reset after."""
        obs = np.zeros((1, len(self.obs.names)), dtype=self.obs.out.dtype)
        for _ in range(calls):
            try:
                self.policy.act(obs)
            except Exception:  # noqa: BLE001 - reported by the loop as policy_exception
                break
        self.policy.reset()

    def _warm_up_codec(self) -> None:
        """Compile (or load from numba's cache) the codec's kernels here, not in the loop's first periods, on a
        throwaway table of the same types as the live one."""
        name = self.inputs.names[0]
        data = self.codec.encode(name, np.zeros(len(self.codec.spec(name).signals)), 0)
        self.codec.table(self.inputs.names, list(self.inputs.limit.values())).check(
            ((self.codec.spec(name).frame_id, data, False),))

    # ------------------------------------------------------------------ one period
    def _drain(self, now: float, faults: list) -> None:
        """Read every queued frame; the inputs are checked and decoded in one compiled call at the end (and
        before any other fault, so that faults keep the frames' order)."""
        frames: list = []
        while True:
            try:
                msg = self.bus.recv(0.0)
            except can.CanError as e:
                faults.extend(self.inputs.accept_all(frames))
                faults.append(("bus_off", f"receive failed: {e}"))
                return
            if msg is None:
                faults.extend(self.inputs.accept_all(frames))
                return
            if (msg.arbitration_id in self._tx_ids and not msg.is_extended_id
                    and (msg.arbitration_id, bytes(msg.data)) in self._sent_recent):
                continue  # our own frame looped back (udp_multicast, socketcan loopback): logged when sent
            if self.recorder is not None:
                msg.timestamp = now
                msg.is_rx = True
                self.recorder.frame(msg)
            if msg.is_error_frame:
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    faults.extend(self.inputs.accept_all(frames))
                    frames.clear()
                    faults.append(("bus_off", "error frame: controller bus-off"))
                continue
            if msg.arbitration_id in self._tx_ids and not msg.is_extended_id:
                faults.extend(self.inputs.accept_all(frames))
                frames.clear()
                faults.append(("foreign_sender", f"frame 0x{msg.arbitration_id:X} "
                               f"({self.codec.by_id[msg.arbitration_id].name}) from another sender"))
                continue
            frames.append((msg.arbitration_id, msg.data, msg.is_extended_id))

    def _chain_request(self) -> np.ndarray:
        """The emulation chain's EHB pressure requests (4,) Pa for this period's regen request (the chain input
        _regen_wheel_nm, which cycle() keeps finite and >= 0, so the chain's own argument checks are skipped)."""
        return self.chain.advance_measured(self.meas, self._regen_wheel_nm)[0].copy()

    def _gate_inputs(self, faults: list, inputs_fresh: bool) -> GateInputs:
        inp = self.inputs
        m = self.meas[0]  # (the frames decoded this period have already written their measured signals here)
        vals = inp.values
        acc, p_fl, p_fr = self._pick_front(vals[EHB_FRONT].tolist())
        ready, fault, remote, usam, k15, p_rl, p_rr = self._pick_rear(vals[EHB_REAR].tolist())
        op_fresh = inp.fresh(OPERATOR)
        arm, disarm, estop, reset = (op_fresh and b > 0.5 for b in self._pick_op(vals[OPERATOR].tolist()))
        undriven = 0.5 * (m[self._undriven[0]] + m[self._undriven[1]]) * self._undriven_radius_m
        return GateInputs(
            faults=faults, inputs_fresh=inputs_fresh, operator_fresh=op_fresh, arm=arm, disarm=disarm, estop=estop,
            reset=reset, ehb_ready=ready > 0.5, ehb_fault=fault > 0.5, ehb_remote=remote > 0.5, usam_on=usam > 0.5,
            k15_on=k15 > 0.5, accumulator_pa=float(acc), measured_pa=np.array([p_fl, p_fr, p_rl, p_rr]),
            vehicle_speed_mps=float(m[self._speed_col]), undriven_wheel_speed_mps=float(undriven))

    def cycle(self, now: float) -> GateOutput:
        """One period at loop time `now` (s, monotonic): read, decide, gate, send, log."""
        t0 = time.perf_counter()
        cfg = self.config
        faults: list[tuple[str, str]] = []
        if self._last_now is not None:
            gap = now - self._last_now
            if not (0.0 < gap <= cfg.max_clock_gap_periods * cfg.period_s):
                faults.append(("clock_jump", f"loop clock moved {gap * 1e3:.1f} ms in one period "
                               f"(period {cfg.period_s * 1e3:g} ms)"))
            self._dt_window.append(gap)
        self._last_now = now
        self.inputs.begin_cycle()
        self._drain(now, faults)
        stale = self.inputs.stale(REQUIRED_INPUTS)
        if stale and self.gate.state in (GateState.ARMED, GateState.ACTIVE):
            n = stale[0]
            faults.append(("input_stale", f"{n}: no valid frame for {self.inputs.age(n)} periods "
                           f"(limit {self.inputs.limit[n]})"))
        if self.recorder is not None:
            problem = self.recorder.healthy()
            if problem:
                faults.append(("logger", problem))
        inp = self._gate_inputs(faults, not stale)
        obs = self.obs.build(self.meas)
        t_pol = time.perf_counter()
        c_pol = self.policy_clock()
        try:
            action = np.asarray(self.policy.act(obs), dtype=np.float64).reshape(1, self.chain.n_motors)
        except Exception as e:  # any policy failure is a fault, never a crash of the loop
            faults.append(("policy_exception", f"policy {self.policy.name!r} raised {e!r}"))
            action = np.zeros((1, self.chain.n_motors))
        took = self.policy_clock() - c_pol
        dt_policy = time.perf_counter() - t_pol  # (after the policy clock's own read: not the cycle's work)
        if not all(map(math.isfinite, action.flat)):
            faults.append(("policy_nan", f"policy {self.policy.name!r} returned {action.tolist()}"))
            action = np.zeros_like(action)
        if took > self.policy_budget_s:
            faults.append(("policy_overrun", f"policy took {took * 1e3:.2f} ms, budget "
                           f"{self.policy_budget_s * 1e3:.2f} ms"))
        self.last_action = action
        # (a dry run computes as if active, but only from fresh inputs, as an active gate would insist)
        allowed = (self.gate.state == GateState.ACTIVE or (self.dry_run and not stale)) and not faults
        regen = self._regen_wheel_nm[0]  # the chain kernel's regen input (all motor slots; unused ones stay 0)
        if allowed:  # (clipped in floats: a ufunc costs ~2 us on a 1-element array; the action is finite here)
            self._active_periods += 1
            ramp = cfg.engage_ramp_s
            engaged = 1.0 if ramp <= 0.0 else min(1.0, self._active_periods * cfg.period_s / ramp)
            for i, (a, peak) in enumerate(zip(action.flat, self._peak_nm, strict=True)):
                regen[i] = (0.0 if a <= 0.0 else peak if a >= 1.0 else a * peak) * engaged
        else:
            self._active_periods = 0
            regen[:self.chain.n_motors] = 0.0
        request = self._chain_request()
        out = self.gate.step(inp, self._no_request if self.dry_run else request)
        self._send_command(now, out)
        self.cycles += 1
        if self.cycles % cfg.heartbeat_every == 0:
            self._send_heartbeat(now)
        for kind, name, reason in self.gate.events:
            self.events.append((now, kind, name, reason))
            if self.recorder is not None:
                self.recorder.event(now, kind, name, reason)
        self.gate.events.clear()
        self.last_output = out
        work = time.perf_counter() - t0 - dt_policy
        self.last_cycle_us = work * 1e6
        self.cycle_us.append(self.last_cycle_us)
        if self.recorder is not None:
            self._record_row(now, out, request)
        return out

    def _send(self, name: str, values, counter: int, now: float) -> bool:
        data = self.codec.encode(name, values, counter)
        msg = can.Message(arbitration_id=self.codec.spec(name).frame_id, data=data, is_extended_id=False,
                          timestamp=now, is_rx=False)
        if self.dry_run:
            return True
        self._sent_recent.append((msg.arbitration_id, bytes(data)))
        try:
            self.bus.send(msg, timeout=0.0)
        except can.CanError as e:
            self.gate.force_fault("bus_off", f"send of {name} failed: {e}")
            return False
        if self.recorder is not None:
            self.recorder.frame(msg)
        return True

    def _send_command(self, now: float, out: GateOutput) -> None:
        v = self._cmd_values
        if out.enable:
            v[:4] = out.pressure_pa
            v[4] = 1.0
        else:
            v[:] = 0.0
        if self._send(CMD, v, self._cmd_counter, now):
            self._cmd_counter = (self._cmd_counter + 1) & 0xF
            self.send_times.append(time.perf_counter())

    def _send_heartbeat(self, now: float) -> None:
        if self._send(HEARTBEAT, (int(self.gate.state), float(self.lagging), self.gate.fault_code,
                                  min(self.deadline_misses, 65535), min(self.last_cycle_us, 65535.0)),
                      self._hb_counter, now):
            self._hb_counter = (self._hb_counter + 1) & 0xF

    def _record_row(self, now: float, out: GateOutput, request: np.ndarray) -> None:
        m = self.meas[0]
        disc = self.inputs.values["DISC_TEMPERATURES"]
        age = self.inputs.table.age
        if np.any(age >= NEVER_RECEIVED_AGE):
            m = m.copy()
            for row, cols in self._meas_of_frame:
                if age[row] >= NEVER_RECEIVED_AGE:
                    m[cols] = np.nan
            if self._disc_row is not None and age[self._disc_row] >= NEVER_RECEIVED_AGE:
                disc = np.full(len(disc), np.nan)
        g = lambda n: m[MEASURED_INDEX[n]]  # noqa: E731
        row = (0, now, g("vehicle_speed_mps"), g("brake_pedal_travel_m"), g("throttle"), g("oem_pressure_front_pa"),
               g("oem_pressure_rear_pa"), *(request if self.dry_run else self._cmd_values[:4]),
               *(g(f"ehb_pressure_{c}_pa") for c in CORNERS), *(g(f"wheel_speed_{c}_rad_s") for c in CORNERS),
               *disc, g("engine_torque_nm"), g("engine_speed_rad_s"), float(self.regen_nm.sum()),
               float(self.chain.battery_state["soc_percent"][0]), int(out.enable), int(out.state),
               self.gate.fault_code, float(self.last_action.sum()), round(self.last_cycle_us, 1), *m)
        self.recorder.row(row)

    # ------------------------------------------------------------------ the real-time loop
    def discard_backlog(self, max_frames: int = 100_000) -> int:
        """Drop the frames queued on the bus before the loop starts (as panda clears its receive buffers on
        connect); returns how many. They are old, and a receive buffer that overflowed while nobody read it
        holds its oldest frames and then a gap, which the counter check rightly calls a skip."""
        n = 0
        while n < max_frames:
            try:
                if self.bus.recv(0.0) is None:
                    break
            except can.CanError:
                break  # the loop's first drain reports it
            n += 1
        return n

    def run(self, duration_s: float | None = None, should_stop: Callable[[], bool] | None = None,
            realtime: rt.RealtimeSettings | None = None, clock: Callable[[], float] = time.monotonic) -> dict:
        """Cycle at the period on the monotonic clock until duration_s or should_stop(); returns stats."""
        cfg = self.config
        state = rt.enter(realtime) if realtime is not None else None
        for w in (state.warnings if state else []):
            import warnings

            warnings.warn(f"regen runner real-time: {w}", RuntimeWarning, stacklevel=2)
        self.backlog_discarded = self.discard_backlog()
        start = clock()
        deadline = start
        try:
            while True:
                now = clock()
                if duration_s is not None and now - start >= duration_s:
                    break
                if should_stop is not None and should_stop():
                    break
                self.cycle(now)
                deadline += cfg.period_s
                remaining = deadline - clock()
                if remaining < 0.0:
                    self.deadline_misses += 1
                    self.miss_times.append(now)
                    if remaining < -cfg.period_s:  # far behind: restart the schedule instead of bursting
                        deadline = clock()
                else:
                    time.sleep(remaining)
                if len(self._dt_window) == self._dt_window.maxlen:
                    self.lagging = sum(self._dt_window) / len(self._dt_window) > 1.1 * cfg.period_s
        finally:
            if state is not None:
                rt.exit(state)
        return self.stats(state)

    def stats(self, state: rt.RealtimeState | None = None) -> dict:
        """Cycle work (excluding the policy) p50/p99, command period jitter p99, deadline misses."""
        cyc = np.asarray(self.cycle_us) if self.cycle_us else np.zeros(1)
        st = np.asarray(self.send_times)
        jit = np.abs(np.diff(st) - self.config.period_s) * 1e6 if st.size > 2 else np.zeros(1)
        return {"cycles": self.cycles, "runner_cycle_p50_us": float(np.percentile(cyc, 50)),
                "runner_cycle_p99_us": float(np.percentile(cyc, 99)),
                "command_jitter_p99_us": float(np.percentile(jit, 99)), "deadline_misses": self.deadline_misses,
                "lagging": self.lagging, "backlog_discarded": self.backlog_discarded,
                "realtime_applied": state.applied if state else [], "realtime_cpu": state.cpu if state else None,
                "realtime_warnings": state.warnings if state else []}

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
