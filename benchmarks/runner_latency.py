"""The hardware runner's loop timing at 100 Hz against the simulated car over CAN (SIL).

The simulated car (plant + SBC EHB unit + operator panel, hardware.sil.serve_car) runs in a second process
on the wall clock (SCHED_FIFO below the runner's priority, on the other core) and talks to the runner over
python-can's udp_multicast interface (or, --interface virtual, in a thread of this process, sharing its
interpreter lock). The runner runs its real-time loop
(hardware.runner.Runner.run) with SCHED_FIFO, mlockall, the garbage collector off and a pinned core where the
OS allows (warnings say where not), arms, and drives the EHB with the proportional strategy over WLTC.

Reported (last line JSON):
    runner_cycle_p50_us, runner_cycle_p99_us: one cycle's work (drain and check frames, decode, observation,
        chain, gate, encode, send, log) EXCLUDING the policy's own call;
    command_jitter_p99_us: |interval between two command frames - 10 ms|, 99th percentile;
    deadline_misses: cycles whose work ended after their deadline, per --cycles cycles;
    cpu_steal_ms: per CPU, the time the hypervisor took the (virtual) CPU away during the run (/proc/stat):
        on a virtual machine this, not the loop, decides the misses; gate_fault_at_cycle, car_late_max_ms:
        where the gate faulted, and the simulated car's worst lateness against its own 10 ms;
    deadline_misses_without_steal: the misses with no steal on the runner's CPU within +-100 ms of the missed
        cycle's start (a sampler process on CPU 0 reads /proc/stat every 5 ms; the kernel books steal at its
        ticks, so the window is wider than a period): misses the host's steal does not explain.
Targets (idle machine): p99 cycle <= 1000 us, zero misses.

    .venv/bin/python benchmarks/runner_latency.py               # 10 000 cycles (100 s)
    .venv/bin/python benchmarks/runner_latency.py --cycles 500  # smoke test
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import platform
import sys
import threading
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.append(str(REPO))

TARGETS = {"runner_cycle_p99_us": 1000.0, "deadline_misses": 0}


def _car(interface: str, channel: str, duration_s: float, q, realtime: bool = False) -> None:
    from hardware import rt
    from hardware.sil import serve_car

    if realtime:  # the simulated car keeps its own 10 ms on the other core (one below the runner's priority)
        st = rt.enter(rt.RealtimeSettings(priority=40, cpu=0, lock_memory=False, gc_off=False))
        for w in st.warnings:
            print(f"simulated car real-time: {w}", file=sys.stderr)
    q.put(serve_car(interface, channel, "wltc3b", duration_s=duration_s))


def _steal_ms() -> dict[str, float]:
    """Per CPU, the time the hypervisor ran something else on this (virtual) CPU so far (/proc/stat "steal";
    {} where there is none): no setting inside the machine can keep a loop's deadline through it."""
    try:
        rows = [ln.split() for ln in Path("/proc/stat").read_text().splitlines() if ln[:3] == "cpu" and ln[3] != " "]
        return {r[0]: int(r[8]) * 1000.0 / os.sysconf("SC_CLK_TCK") for r in rows}
    except (OSError, IndexError, ValueError):
        return {}


def _steal_sampler(stop, q, period_s: float = 0.005) -> None:
    """(monotonic time s, {cpu: steal ms}) every period_s on CPU 0 until stop is set, then put on q."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, {0})
    rows = []
    while not stop.is_set():
        rows.append((time.monotonic(), _steal_ms()))
        time.sleep(period_s)
    q.put(rows)


def misses_without_steal(miss_times, samples, cpu: int | None, window_s: float = 0.1) -> int | None:
    """How many misses had no steal on the runner's CPU within +-window_s (None without samples or a CPU)."""
    if cpu is None or len(samples) < 2 or f"cpu{cpu}" not in samples[0][1]:
        return None
    import numpy as np

    t = np.array([r[0] for r in samples])
    st = np.array([r[1].get(f"cpu{cpu}", 0.0) for r in samples])
    n = 0
    for tm in miss_times:
        lo = max(int(np.searchsorted(t, tm - window_s)) - 1, 0)
        hi = min(int(np.searchsorted(t, tm + window_s)), t.size - 1)
        n += int(st[hi] - st[lo] <= 0.0)
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=10_000)
    ap.add_argument("--interface", default="udp_multicast", choices=("udp_multicast", "virtual"))
    ap.add_argument("--policy", default="proportional-0.4")
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--cpu", type=int, default=None)
    a = ap.parse_args()

    from hardware import rt
    from hardware.runner import Runner
    from hardware.sil import make_bus

    period = 0.01
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    duration = a.cycles * period
    warm_s = 1.0
    q = mp.get_context("spawn").Queue() if a.interface == "udp_multicast" else None
    if a.interface == "udp_multicast":
        car = mp.get_context("spawn").Process(target=_car, args=(a.interface, channel, duration + warm_s + 10.0, q,
                                                                 not a.no_realtime))
    else:
        import queue

        q = queue.Queue()
        car = threading.Thread(target=_car, args=(a.interface, channel, duration + warm_s + 2.0, q), daemon=True)
    from hardware.replay import ReplayBus

    warm = Runner(ReplayBus(), a.policy)  # compile and warm the kernels before the clock starts
    for k in range(5):
        warm.cycle(k * period)
    warm.bus.shutdown()
    bus = make_bus(a.interface, channel)
    runner = Runner(bus, a.policy)
    sctx = mp.get_context("spawn")
    s_stop, s_q = sctx.Event(), sctx.Queue()
    sampler = sctx.Process(target=_steal_sampler, args=(s_stop, s_q), daemon=True)
    sampler.start()  # samples from before the loop's first cycle to after its last
    car.start()
    time.sleep(warm_s + (8.0 if a.interface == "udp_multicast" else 0.0))  # the car process imports and compiles
    settings = None if a.no_realtime else rt.RealtimeSettings(cpu=a.cpu)
    print(f"runner: {a.cycles} cycles at 100 Hz over {a.interface} ...", file=sys.stderr, flush=True)
    steal0 = _steal_ms()
    t_start = time.monotonic()
    stats = runner.run(duration_s=duration, realtime=settings)
    steal = {c: round(v - steal0.get(c, 0.0)) for c, v in _steal_ms().items()}
    s_stop.set()
    samples = s_q.get(timeout=60)
    sampler.join(timeout=10)
    car_stats = q.get(timeout=duration + 120)
    car.join(timeout=30)
    bus.shutdown()
    misses_per_10k = stats["deadline_misses"] * 10_000 / max(1, stats["cycles"])
    result = {
        "runner_cycle_p50_us": round(stats["runner_cycle_p50_us"], 1),
        "runner_cycle_p99_us": round(stats["runner_cycle_p99_us"], 1),
        "command_jitter_p99_us": round(stats["command_jitter_p99_us"], 1),
        "deadline_misses": stats["deadline_misses"],
        "deadline_misses_per_10k": round(misses_per_10k, 2),
        "deadline_misses_without_steal": misses_without_steal(runner.miss_times, samples, stats["realtime_cpu"]),
        "cycles": stats["cycles"], "lagging": stats["lagging"], "final_gate_state": runner.gate.state.name.lower(),
        "gate_fault": runner.gate.fault_name, "gate_fault_reason": runner.gate.fault_reason,
        "gate_fault_at_cycle": next((round((t - t_start) / period) for t, kind, _, _ in runner.events
                                     if kind == "fault"), None),
        "ehb_remote_cycles": car_stats["remote_cycles"],
        "cpu_steal_ms": steal, "car_late_max_ms": round(car_stats["late_max_s"] * 1e3, 1),
        "backlog_discarded": stats["backlog_discarded"],
        "interface": a.interface, "policy": a.policy,
        "realtime_applied": stats["realtime_applied"], "realtime_warnings": stats["realtime_warnings"],
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"load {os.getloadavg()[0]:.1f}",
        "targets_met": stats["runner_cycle_p99_us"] <= TARGETS["runner_cycle_p99_us"]
        and stats["deadline_misses"] == 0,
    }
    print(f"cycle p50 {result['runner_cycle_p50_us']} us, p99 {result['runner_cycle_p99_us']} us; command jitter "
          f"p99 {result['command_jitter_p99_us']} us; deadline misses {result['deadline_misses']} / "
          f"{result['cycles']}; gate {result['final_gate_state']}; EHB remote for {result['ehb_remote_cycles']} "
          f"cycles")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
