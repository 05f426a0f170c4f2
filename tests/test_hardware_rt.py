"""Real-time hygiene: each step is applied where the OS allows, explained where it does not, and undone."""

from __future__ import annotations

import gc
import os
import threading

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
