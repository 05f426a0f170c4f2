"""Real-time hygiene for the runner's loop: SCHED_FIFO, mlockall, a pinned core, the garbage collector off.

Each step is tried separately; where the OS refuses one, `enter` returns a warning that says what is missing
and what it costs (the loop then runs, but may miss deadlines). `exit` undoes what it can.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class RealtimeSettings:
    """What to ask of the OS. cpu: the core to pin to (None: the last one this process may use)."""

    priority: int = 50
    cpu: int | None = None
    lock_memory: bool = True
    gc_off: bool = True
    switch_interval_s: float = 2e-4  # GIL hand-over: the loop thread gets the interpreter back quickly


@dataclass
class RealtimeState:
    applied: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    cpu: int | None = None  # the core the loop was pinned to, None where pinning failed
    _old_policy: tuple | None = None
    _old_affinity: set[int] | None = None
    _old_switch: float | None = None
    _gc_was_enabled: bool | None = None  # None: the collector was left alone


def gc_off() -> bool:
    """Collect once, freeze the survivors and disable the collector (a full collection of a heap holding torch
    and SB3 takes tens of ms: it must not fall inside a control period); returns whether it was enabled."""
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    return was


def gc_restore(was_enabled: bool) -> None:
    """Undo `gc_off`."""
    gc.unfreeze()
    if was_enabled:
        gc.enable()


def enter(settings: RealtimeSettings | None = None) -> RealtimeState:
    """Apply the settings to the calling thread; never raises for a refusal (see RealtimeState.warnings)."""
    s = settings or RealtimeSettings()
    st = RealtimeState()
    try:
        st._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(s.priority))
        st.applied.append(f"SCHED_FIFO priority {s.priority}")
    except (AttributeError, OSError) as e:
        st._old_policy = None
        st.warnings.append(f"SCHED_FIFO unavailable ({e}): the loop runs at normal priority and other processes "
                           "can delay it (run as root or grant CAP_SYS_NICE)")
    try:
        st._old_affinity = os.sched_getaffinity(0)
        cpu = max(st._old_affinity) if s.cpu is None else int(s.cpu)
        os.sched_setaffinity(0, {cpu})
        st.cpu = cpu
        st.applied.append(f"pinned to CPU {cpu}")
    except (AttributeError, OSError, ValueError) as e:
        st._old_affinity = None
        st.warnings.append(f"CPU pinning unavailable ({e}): the scheduler may migrate the loop between cores")
    if s.lock_memory:
        libc_name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(libc_name, use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))
            st.applied.append("mlockall(MCL_CURRENT | MCL_FUTURE)")
        except (OSError, AttributeError) as e:
            st.warnings.append(f"mlockall unavailable ({e}): page faults can stall the loop (raise RLIMIT_MEMLOCK "
                               "or run as root)")
    if s.gc_off:
        st._gc_was_enabled = gc_off()
        st.applied.append("garbage collector off in the loop")
    st._old_switch = sys.getswitchinterval()
    sys.setswitchinterval(s.switch_interval_s)
    return st


def exit(st: RealtimeState) -> None:
    """Undo `enter` (scheduler, affinity, garbage collector, switch interval; memory stays locked)."""
    if st._old_policy is not None:
        try:
            os.sched_setscheduler(0, st._old_policy[0], st._old_policy[1])
        except OSError:
            pass
    if st._old_affinity is not None:
        try:
            os.sched_setaffinity(0, st._old_affinity)
        except OSError:
            pass
    if st._gc_was_enabled is not None:
        gc_restore(st._gc_was_enabled)
    if st._old_switch is not None:
        sys.setswitchinterval(st._old_switch)


def time_as_simulation(runner) -> None:
    """Time a runner's policy as a simulation does (lock-step SIL, log replay), not as the car does: on this
    thread's CPU time less the steal the host took (StealCorrectedThreadClock), against the period plus one
    tick of the steal counter (a steal shorter than a tick may go uncredited and read as the policy's work),
    or the configured budget where that is longer."""
    clock = StealCorrectedThreadClock()
    runner.policy_clock = clock
    runner.policy_budget_s = max(runner.policy_budget_s, runner.config.period_s + clock.tick_s)


class StealCorrectedThreadClock:
    """This thread's CPU time (s) less the time the hypervisor stole from the machine's CPUs.

    Description:
        A guest kernel counts the time its virtual CPU is taken away by the host ("steal", /proc/stat) as the
        running thread's CPU time, so on a VM `time.thread_time` reads a 100 ms steal as 100 ms of the
        policy's own work. The lock-step SIL judges a policy by its own work (it is a simulation, not the
        car), so it reads this clock. Steal is counted over all CPUs (the thread may move between them) in
        clock ticks (USER_HZ), with one tick more whenever the counter moved: the clock may run slow, never
        fast, so a steal is never read as an overrun. A policy that overruns by its own work still does
        (measured on this same clock, as the injected `policy_overrun` fault does). Where /proc/stat cannot
        be read, it is `time.thread_time`.
    """

    def __init__(self) -> None:
        import time

        self._thread_time = time.thread_time
        self.tick_s = 1.0 / os.sysconf("SC_CLK_TCK")  # the steal counter's granularity: below it, uncredited
        self._last_steal = self._steal_ticks()
        self._credit_s = 0.0

    @staticmethod
    def _steal_ticks() -> int | None:
        try:
            with open("/proc/stat", "rb") as f:
                cpu_line = f.readline().split()  # the aggregate "cpu" line: steal is the 8th value
            return int(cpu_line[8])
        except (OSError, IndexError, ValueError):
            return None

    def __call__(self) -> float:
        s = self._steal_ticks()
        if s is not None and self._last_steal is not None and s > self._last_steal:
            self._credit_s += (s - self._last_steal + 1) * self.tick_s
        self._last_steal = s
        return self._thread_time() - self._credit_s
