"""Real-time hygiene: each step is applied where the OS allows, explained where it does not, and undone."""

from __future__ import annotations

import gc
import os
import threading

import pytest

from hardware import rt


def _in_thread(fn):
    out = {}
    th = threading.Thread(target=lambda: out.update(fn()))
    th.start()
    th.join()
    return out


def test_enter_applies_or_warns_and_exit_restores():
    def body():
        policy0, affinity0 = os.sched_getscheduler(0), os.sched_getaffinity(0)
        st = rt.enter(rt.RealtimeSettings(priority=10, lock_memory=False))
        during = (os.sched_getscheduler(0), os.sched_getaffinity(0), gc.isenabled())
        rt.exit(st)
        return {"st": st, "during": during, "after": (os.sched_getscheduler(0), os.sched_getaffinity(0)),
                "before": (policy0, affinity0), "gc_after": gc.isenabled()}

    r = _in_thread(body)
    st = r["st"]
    fifo = any(a.startswith("SCHED_FIFO") for a in st.applied)
    assert fifo or any("SCHED_FIFO unavailable" in w for w in st.warnings)  # one or the other, never silent
    assert (r["during"][0] == os.SCHED_FIFO) == fifo
    pinned = any(a.startswith("pinned") for a in st.applied)
    assert pinned == (len(r["during"][1]) == 1) or any("pinning" in w for w in st.warnings)
    assert r["during"][2] is False and r["gc_after"] is True  # collector off in the loop, back on after
    assert r["after"] == r["before"]


def test_refusals_are_warnings_not_errors(monkeypatch):
    def refuse(*a, **k):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    st = rt.enter(rt.RealtimeSettings(lock_memory=False, gc_off=False))
    rt.exit(st)
    assert st.applied == [] and len(st.warnings) == 2
    assert "normal priority" in st.warnings[0] and "migrate" in st.warnings[1]


def test_steal_corrected_clock_never_reads_a_steal_as_work(monkeypatch):
    """A 90 ms steal during a call is not the policy's work; busy work with no steal still counts in full."""
    import time

    from hardware import rt

    steal = [1000]
    thread = [5.0]
    monkeypatch.setattr(rt.StealCorrectedThreadClock, "_steal_ticks", staticmethod(lambda: steal[0]))
    clock = rt.StealCorrectedThreadClock()
    clock._thread_time = lambda: thread[0]
    tick = clock.tick_s
    t0 = clock()
    thread[0] += 0.0901  # the host takes the vCPU for 90.1 ms (9 ticks of 10 ms counted) during a 0.1 ms call
    steal[0] += round(0.09 / tick)
    assert clock() - t0 <= 0.0001 + 1e-12
    t1 = clock()
    thread[0] += 0.015  # 15 ms of the policy's own work, no steal
    assert clock() - t1 == pytest.approx(0.015)
    real = rt.StealCorrectedThreadClock()  # on this machine: never ahead of the thread's own CPU time
    a, b = real(), time.thread_time()
    sum(range(200_000))
    assert real() - a <= time.thread_time() - b + 1e-4


def test_a_cycle_that_overruns_its_period_is_one_miss_stamped_with_its_start(monkeypatch):
    """On a scripted loop clock (no real time): 2 ms of work a cycle, one cycle of 13 ms at t = 100.05 s. That
    cycle misses its deadline (100.06 s) and is the only miss; the loop then keeps its schedule."""
    import time

    from hardware.replay import ReplayBus
    from hardware.runner import Runner

    class Clock:
        t = 100.0

        def __call__(self) -> float:
            return self.t

    clock = Clock()
    runner = Runner(ReplayBus(), "proportional-0.4")
    work_s = [0.002] * 5 + [0.013] + [0.002] * 20
    real_cycle = runner.cycle

    def cycle(now):
        real_cycle(now)
        clock.t += work_s[runner.cycles - 1]

    monkeypatch.setattr(runner, "cycle", cycle)
    monkeypatch.setattr(time, "sleep", lambda s: setattr(clock, "t", clock.t + s))
    stats = runner.run(should_stop=lambda: runner.cycles >= 12, clock=clock)
    assert stats["deadline_misses"] == 1
    assert list(runner.miss_times) == [pytest.approx(100.05)]
    assert clock.t == pytest.approx(100.12)  # back on the 10 ms grid after the overrun
    assert stats["realtime_cpu"] is None  # no real-time settings asked for
