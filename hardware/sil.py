"""Software in the loop: the runner against the simulated car over a python-can bus, and its parity with the env.

`run_sil` drives one drive with one policy: the simulated car (hardware.sim_car) publishes its frames, the runner
cycles, a bus monitor checks every command frame, the car takes the commands and advances one period. In lock
step (default) the three take turns on one clock (`virtual` bus, deterministic, as fast as the machine allows);
with realtime=True the car runs in its own thread at the period on the wall clock and the runner in its real-time
loop. The same drive and policy then run in the env (agents.evaluate.rollout at the runner's period), and
both traces go through the same metrics (regen_env.metrics).
"""

from __future__ import annotations

import math
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from can.interfaces.virtual import VirtualBus
from can.interfaces.virtual import channels_lock as virtual_channels_lock

from agents.evaluate import _Recorder, rollout
from regen_env.core import CarSetup, RegenCore, car_setup
from regen_env.metrics import MetricSettings, episode_metrics
from regen_env.reward import RewardWeights, trace_band_rows
from regen_env.scenarios import Drive
from vehicle import kernels as K
from vehicle.cycles import scenario_by_name

from . import rt
from .dbc import CMD, Codec, FrameError, codec
from .gate import GateConfig, GateState
from .runner import Runner, RunnerConfig, policy_name
from .sim_car import OperatorPanel, SbcSettings, SimulatedCar

PARITY_KEYS = ("regen_energy_kwh", "recovered_share", "pedal_predictability", "pedal_map_deviation_mps2",
               "jerk_rms", "jerk_peak")
PARITY_TOLERANCE_PERCENT = 2.0


def make_bus(interface: str, channel: str, **kwargs) -> can.BusABC:
    """A python-can bus. virtual: buses with the same channel name see each other; udp_multicast: the channel
    name picks a port on python-can's default multicast group (so parallel runs do not mix)."""
    if interface == "virtual":
        return _VirtualBus(channel=channel, receive_own_messages=False, **kwargs)
    if interface == "udp_multicast":
        import zlib

        from can.interfaces.udp_multicast import UdpMulticastBus

        port = 40000 + zlib.crc32(channel.encode()) % 20000
        return can.Bus(interface="udp_multicast", channel=UdpMulticastBus.DEFAULT_GROUP_IPv4, port=port,
                       receive_own_messages=False, **kwargs)
    return can.Bus(interface=interface, channel=channel, **kwargs)


class _VirtualBus(VirtualBus):
    """python-can's virtual bus, handing each receiver a plain copy of the frame instead of a deepcopy (which
    costs more than the rest of a SIL period), through a C queue (queue.SimpleQueue, unbounded as the virtual
    bus's default) instead of queue.Queue's Python locks and conditions: the transport of the SIL bench is not
    the runner's work, and cost ~10 us per frame received."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        with virtual_channels_lock:
            i = next(k for k, q in enumerate(self.channel) if q is self.queue)
            self.queue = self.channel[i] = queue.SimpleQueue()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        ts = msg.timestamp if self.preserve_timestamps else time.time()
        data = bytes(msg.data)
        for q in self.channel:
            if q is self.queue and not self.receive_own_messages:
                continue
            q.put(can.Message(timestamp=ts, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                              is_error_frame=msg.is_error_frame, dlc=len(data), data=data, channel=self.channel_id,
                              is_rx=q is not self.queue, check=False), block=True, timeout=timeout)


class BusMonitor:
    """An independent listener that judges every command frame on the bus.

    A frame is unsafe when it fails its own checksum or counter sequence, asks for more than the gate's
    maximum pressure, rises faster than the rate limit, carries pressure without the enable bit, or asks for
    anything (enable or pressure) once the monitor has been told the system must be safe (`safe_from`).

    Arguments:
        bus: the monitor's bus handle.
        gate: the limits the frames must keep.
        ignore: frames (bytes) a test injected itself on the command ID (a foreign sender), not the runner's.
    """

    def __init__(self, bus: can.BusABC, gate: GateConfig, cdc: Codec | None = None) -> None:
        self.bus = bus
        self.gate = gate
        self.codec = cdc or codec()
        self.cmd_id = self.codec.spec(CMD).frame_id
        self.ignore: set[bytes] = set()
        self.safe_from: int | None = None
        self.unsafe: list[tuple[int, str]] = []
        self.frames = 0
        self.first_safe_after: int | None = None
        self.last_frame_cycle: int | None = None
        self._prev_p = np.zeros(4)
        self._counter: int | None = None

    def observe(self, cycle: int) -> None:
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            if msg.arbitration_id != self.cmd_id or msg.is_error_frame:
                continue
            if bytes(msg.data) in self.ignore:
                continue
            self.frames += 1
            self.last_frame_cycle = cycle
            try:
                d = self.codec.decode_dict(msg.arbitration_id, msg.data)
            except FrameError as e:
                self.unsafe.append((cycle, f"malformed command: {e}"))
                continue
            if self._counter is not None and d["counter"] != (self._counter + 1) & 0xF:
                self.unsafe.append((cycle, f"command counter {d['counter']} after {self._counter}"))
            self._counter = d["counter"]
            p = np.array([d[f"ehb_request_{c}_pa"] for c in ("fl", "fr", "rl", "rr")])
            enable = d["ehb_enable"] > 0.5
            safe = not enable and not np.any(p > 0)
            if np.any(p > self.gate.max_pressure_pa + 1.0):
                self.unsafe.append((cycle, f"pressure {p.max() / 1e5:.2f} bar above the maximum"))
            if (p - self._prev_p).max() > self.gate.max_rate_pa_per_s * self.gate.period_s + 5001.0:
                self.unsafe.append((cycle, f"pressure rise {(p - self._prev_p).max() / 1e5:.2f} bar in a period"))
            if not enable and np.any(p > 0):
                self.unsafe.append((cycle, "pressure without enable"))
            if self.safe_from is not None and cycle >= self.safe_from:
                if not safe:
                    self.unsafe.append((cycle, f"enable={int(enable)}, {p.max() / 1e5:.2f} bar after the fault"))
                elif self.first_safe_after is None:
                    self.first_safe_after = cycle
            self._prev_p = p


@dataclass
class SilResult:
    """A SIL run: metrics of SIL and env, their difference, gate events and the runner's stats."""

    policy: str
    drive: str
    sil: dict
    env: dict | None
    difference_percent: dict | None
    events: list
    stats: dict
    final_state: str
    unsafe_commands: int
    files: dict = field(default_factory=dict)

    def parity_ok(self, keys=PARITY_KEYS, tol: float = PARITY_TOLERANCE_PERCENT) -> bool:
        d = self.difference_percent or {}
        return all(d.get(k) is not None and abs(d[k]) <= tol for k in keys)

    def as_dict(self) -> dict:
        return {"policy": self.policy, "drive": self.drive, "sil": self.sil, "env": self.env,
                "difference_percent": self.difference_percent, "parity_keys": list(PARITY_KEYS),
                "parity_tolerance_percent": PARITY_TOLERANCE_PERCENT,
                "parity_ok": self.parity_ok() if self.env is not None else None,
                "final_state": self.final_state, "unsafe_commands": self.unsafe_commands,
                "events": [list(e) for e in self.events], "stats": self.stats, "files": self.files}


class _Host:
    """What agents.evaluate's trace recorder reads of an env core, for the SIL's plant and runner chain."""

    energy_j = RegenCore.energy_j

    def __init__(self, plant, chain, setup: CarSetup, period_s: float) -> None:
        self.plant, self.chain, self.setup, self.control_period_s = plant, chain, setup, period_s
        self.n = 1
        self.weights = RewardWeights()
        p = plant
        self._band = trace_band_rows(p.sc_speed, p.sc_dt, p.sc_len, p.sc_mode == 1)

    @property
    def trace_band_mps(self) -> np.ndarray:
        """(1, 2) the drive trace's tolerance band at the plant's present time (as RegenCore keeps it)."""
        p = self.plant
        row, t = int(p.sc_row[0]), float(p.state["t"][0])
        return np.array([[K.sample(self._band[j], row, t, p.sc_dt[row], p.sc_len[row]) for j in (0, 1)]])


def _drive(cycle: str | Drive | object, road: str) -> Drive:
    if isinstance(cycle, Drive):
        return cycle
    sc = scenario_by_name(cycle) if isinstance(cycle, str) else cycle
    return Drive(sc, (road,))


def env_seed(seed: int) -> int:
    """The plant seed RegenCore derives from its seed (so the SIL plant draws the same noise)."""
    return int(np.random.default_rng(seed).integers(0, 2**31))


@dataclass
class Harness:
    """The pieces of one SIL run, for fault injection (hardware.faults) to reach into."""

    car: SimulatedCar
    runner: Runner
    operator: OperatorPanel
    monitor: BusMonitor
    inject_bus: can.BusABC
    clock_offset_s: float = 0.0
    runner_alive: bool = True
    hooks: list[Callable[[Harness, int], None]] = field(default_factory=list)
    arm_windows: list[tuple[int, int]] = field(default_factory=list)
    states: list[GateState] = field(default_factory=list)  # the gate's state after each period's cycle
    sbc_request_zero: list[bool] = field(default_factory=list)  # the EHB unit's request was zero that period

    def operator_step(self, k: int) -> None:
        """The operator holds arm during the arm windows; a change of any button is sent at once."""
        arm = any(a <= k < b for a, b in self.arm_windows)
        force = arm != self.operator.arm
        self.operator.arm = arm
        self.operator.publish(k, force=force)


def run_sil(policy, preset: str | CarSetup = "saab-93-ehb", cycle="wltc3b", road: str = "dry",
            realtime: bool = False, with_env: bool = True, duration_s: float | None = None, seed: int = 0,
            config: RunnerConfig | None = None, sbc: SbcSettings | None = None, out_dir: str | Path | None = None,
            interface: str = "virtual", channel: str | None = None, progress: bool = False,
            setup_hook: Callable[[Harness], None] | None = None, runner_factory=Runner,
            arm_at_cycle: int = 1) -> SilResult:
    """Run the runner against the simulated car over one drive; with_env: also run the env and compare.

    Arguments:
        policy: a make_policy name, model .zip, Policy or callable (hardware.runner.load_policy).
        preset: the car (an EHB car).
        cycle: a drive name (vehicle.cycles.scenario_by_name), a Scenario or a Drive.
        realtime: car thread and runner loop on the wall clock (else lock step, as fast as possible).
        duration_s: stop after this much drive time (default: the drive's end).
        seed: the env seed (the SIL plant uses the plant seed the env derives from it).
        out_dir: write the runner's frame log, signal table and events there.
        setup_hook: called with the Harness before the first period (fault injection).
        arm_at_cycle: the operator presses arm at this cycle.
    """
    if interface != "virtual" and not realtime:
        raise ValueError(f"interface = {interface!r}: lock step needs the in-process 'virtual' bus; run the "
                         "simulated car over other interfaces in real time (--realtime)")
    setup = car_setup(preset) if isinstance(preset, str) else preset
    cfg = config or RunnerConfig()
    drive = _drive(cycle, road)
    period = cfg.period_s
    end_s = drive.scenario.duration_s if duration_s is None else min(duration_s, drive.scenario.duration_s)
    n_max = int(math.ceil(end_s / period)) + 1
    ch = channel or f"regen-sil-{uuid.uuid4().hex[:8]}"
    # three nodes: the car side (car, EHB unit, operator panel and fault injector share one handle, which the car
    # drains every period), the runner and the monitor (a virtual bus copies each frame to every other handle)
    buses = [make_bus(interface, ch) for _ in range(3)]
    car_bus, runner_bus, mon_bus = buses
    op_bus = inj_bus = car_bus
    try:
        car = SimulatedCar(car_bus, setup, drive.scenario, road=drive.roads[0], seed=env_seed(seed),
                           period_s=period, n_log_rows=n_max + 1, sbc=sbc)
        runner = runner_factory(runner_bus, policy, setup, cfg, out_dir=out_dir, stem="sil")
        # a simulation, not the car: a policy overruns by its own work, not when other processes preempt this one
        if realtime:  # the VM's steal is not the policy's work; the car's budget
            runner.policy_clock = rt.StealCorrectedThreadClock()
        else:  # lock step: past the period plus one steal tick (a 0.6 ms torch call read 10.1 ms once here)
            rt.time_as_simulation(runner)
        runner.chain.kp["ambient"][:] = car.plant.kp["ambient"]
        runner.chain.reset()
        runner.obs.reset(car.plant.meas)
        operator = OperatorPanel(op_bus)
        monitor = BusMonitor(mon_bus, cfg.gate)
        h = Harness(car, runner, operator, monitor, inj_bus, arm_windows=[(arm_at_cycle, arm_at_cycle + 10)])
        if setup_hook is not None:
            setup_hook(h)
        host = _Host(car.plant, runner.chain, setup, period)
        rec = _Recorder(host, n_max + 1)
        t0 = 1000.0  # the runner's loop clock in lock step
        if realtime:
            k_end = _realtime(h, rec, n_max, arm_at_cycle)
        else:  # the collector off as in the car's loop (rt.enter): a full collection reads as a policy overrun
            was = rt.gc_off()
            try:
                k_end = _lockstep(h, rec, n_max, t0, arm_at_cycle, progress)
            finally:
                rt.gc_restore(was)
        trace = rec.trace(0, min(k_end, car.plant.log_rows[0] - 1) + 1, car.log)
        sil_metrics = episode_metrics(trace, MetricSettings())
        runner.close()
    finally:
        for b in buses:
            b.shutdown()
    env_metrics = diff = None
    if with_env:
        traces, _ = rollout([policy_name(policy) if isinstance(policy, str) else runner.policy], [drive], setup,
                            control_period_s=period, seed=seed)
        tr = next(iter(traces.values()))[0].head(trace.n_samples)  # the same stretch of the drive as the SIL
        env_metrics = episode_metrics(tr, MetricSettings())
        diff = {k: _diff_percent(sil_metrics[k], env_metrics[k]) for k in sil_metrics
                if isinstance(sil_metrics[k], int | float) and k in env_metrics}
    files = {}
    if runner.recorder is not None:
        r = runner.recorder
        files = {"frames": str(r.frames_path), "signals": str(r.signals_path), "events": str(r.events_path)}
    return SilResult(policy=runner.policy.name, drive=drive.scenario.name, sil=_clean(sil_metrics),
                     env=_clean(env_metrics) if env_metrics else None, difference_percent=diff,
                     events=runner.events, stats=runner.stats(), final_state=runner.gate.state.name.lower(),
                     unsafe_commands=len(monitor.unsafe), files=files)


def _clean(m: dict) -> dict:
    out = {}
    for k, v in m.items():
        if k == "valid":  # a flag, as `regen evaluate --json` gives it
            out[k] = bool(v)
        elif isinstance(v, bool | int | str):
            out[k] = v
        elif isinstance(v, float | np.floating):
            out[k] = float(v) if math.isfinite(v) else None
    return out


def _diff_percent(a, b) -> float | None:
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)):
        return None
    if b == 0.0:
        return 0.0 if a == 0.0 else None
    return 100.0 * (a - b) / abs(b)


def _lockstep(h: Harness, rec, n_max: int, t0: float, arm_at: int, progress: bool) -> int:
    from tqdm import tqdm

    car, runner, period = h.car, h.runner, h.runner.config.period_s
    k = 0
    for k in tqdm(range(n_max), disable=not progress, desc="sil", mininterval=1.0):
        for hook in h.hooks:
            hook(h, k)
        car.publish()
        h.operator_step(k)
        if h.runner_alive:
            if runner.recorder is not None:  # as fast as possible, but never faster than the log is written
                runner.recorder.catch_up(runner.recorder.max_backlog // 4)
            runner.cycle(t0 + k * period + h.clock_offset_s)
        h.states.append(runner.gate.state)
        h.monitor.observe(k)
        car.receive()
        h.sbc_request_zero.append(not np.any(car.ehb.pressure_request(car.cycle) > 0))
        car.advance()
        rec.record(k)
        if car.done():
            break
    return k


def _realtime(h: Harness, rec, n_max: int, arm_at: int) -> int:
    """The car in a thread at the period (wall clock); the runner in its own loop, half a period later."""
    car, runner, period = h.car, h.runner, h.runner.config.period_s
    stop = threading.Event()
    k_done = [0]
    # the operator's arm windows count from the EHB unit's first valid command (as in serve_car): a runner that
    # starts late drops the frames queued before its first cycle, an arm press among them
    windows, h.arm_windows = list(h.arm_windows), []
    first_cmd = None

    def car_cycle(k: int) -> bool:
        nonlocal first_cmd
        for hook in h.hooks:
            hook(h, k)
        car.receive()
        if first_cmd is None and car.ehb.last_valid_cycle >= 0:
            first_cmd = k
            h.arm_windows = [(a + k, b + k) for a, b in windows] + h.arm_windows
        car.advance()
        rec.record(k)
        car.publish()
        h.operator_step(k)
        h.monitor.observe(k)
        k_done[0] = k
        return car.done()

    def car_loop() -> None:
        nxt = time.monotonic()
        for k in range(1, n_max):
            if car_cycle(k):
                break
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
        stop.set()

    # cycle 0 before either loop starts: its first calls of the compiled plant (loading the kernels, holding
    # the GIL for hundreds of ms) would otherwise stall the runner's loop into a clock_jump fault
    done = car_cycle(0)
    th = threading.Thread(target=car_loop if not done else stop.set, name="sil-car", daemon=True)
    th.start()
    time.sleep(period / 2)
    runner.run(should_stop=stop.is_set)
    th.join()
    return k_done[0]


def final_state_name(state: GateState) -> str:
    return state.name.lower()


def serve_car(interface: str, channel: str, cycle="wltc3b", preset: str = "saab-93-ehb", duration_s: float = 60.0,
              period_s: float = 0.01, seed: int = 0, arm_at_cycle: int = 20) -> dict:
    """The simulated car and the operator's panel alone, in real time, for a runner in another process (the
    latency benchmark; a bench test of `regen deploy`). The operator presses arm arm_at_cycle periods after
    the EHB unit's first valid command frame (once the runner is up); returns the car's counts."""
    setup = car_setup(preset)
    drive = _drive(cycle, "dry")
    car_bus = op_bus = make_bus(interface, channel)
    try:
        car = SimulatedCar(car_bus, setup, drive.scenario, road=drive.roads[0], seed=env_seed(seed),
                           period_s=period_s)
        op = OperatorPanel(op_bus)
        n = int(round(duration_s / period_s))
        nxt = time.monotonic()
        remote = 0
        late_max_s = 0.0
        first_cmd: int | None = None
        for k in range(n):
            car.receive()
            if first_cmd is None and car.ehb.last_valid_cycle >= 0:
                first_cmd = k
            car.advance()
            car.publish()
            arm = first_cmd is not None and first_cmd + arm_at_cycle <= k < first_cmd + arm_at_cycle + 10
            force = arm != op.arm
            op.arm = arm
            op.publish(k, force=force)
            remote += car.ehb.remote(car.cycle)
            if car.done():
                break
            nxt += period_s
            late_max_s = max(late_max_s, time.monotonic() - nxt)
            time.sleep(max(0.0, nxt - time.monotonic()))
        return {"cycles": k + 1, "remote_cycles": int(remote), "rejected_commands": car.ehb.rejected,
                "late_max_s": late_max_s}
    finally:
        car_bus.shutdown()
