"""Replay a runner's frame log through a fresh runner: the same frames in, the same commands out (determinism).

The log (python-can candump .log, as hardware.record writes it) stamps every frame with the loop time of the
period that read or sent it, so the periods are recovered exactly: each period's received frames are handed to
the runner in their logged order, the runner cycles at the logged time, and its command frame is compared with
the logged one byte for byte.
"""

from __future__ import annotations

import collections
from pathlib import Path

import can

from .dbc import CMD, codec
from .rt import time_as_simulation
from .runner import Runner, RunnerConfig


class ReplayBus(can.BusABC):
    """A bus that delivers queued frames and collects what is sent."""

    def __init__(self) -> None:
        self.rx: collections.deque = collections.deque()
        self.sent: list[can.Message] = []
        super().__init__(channel="replay")

    def _recv_internal(self, timeout):
        return (self.rx.popleft() if self.rx else None), False

    def send(self, msg: can.Message, timeout=None) -> None:
        self.sent.append(msg)


def read_periods(path: str | Path) -> list[tuple[float, list[can.Message], list[can.Message]]]:
    """[(loop time, received frames, sent frames)] per period of a runner's frame log."""
    groups: dict[float, tuple[list, list]] = {}
    for msg in can.CanutilsLogReader(str(path)):
        rx, tx = groups.setdefault(round(msg.timestamp, 6), ([], []))
        (rx if msg.is_rx else tx).append(msg)
    return [(t, rx, tx) for t, (rx, tx) in sorted(groups.items())]


def replay_log(path: str | Path, policy, setup="saab-93-ehb", config: RunnerConfig | None = None) -> dict:
    """Run the log's received frames through a fresh runner; count command frames equal to the logged ones."""
    cmd_id = codec().spec(CMD).frame_id
    bus = ReplayBus()
    runner = Runner(bus, policy, setup, config)
    time_as_simulation(runner)  # as the lock-step SIL: preemption and steal do not read as an overrun
    periods = read_periods(path)
    compared = identical = 0
    first_difference = None
    for t, rx, tx in periods:
        for m in rx:
            bus.rx.append(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=m.is_extended_id,
                                      is_error_frame=m.is_error_frame, timestamp=t))
        n_sent = len(bus.sent)
        runner.cycle(t)
        mine = [bytes(m.data) for m in bus.sent[n_sent:] if m.arbitration_id == cmd_id]
        logged = [bytes(m.data) for m in tx if m.arbitration_id == cmd_id]
        if logged:
            compared += 1
            if mine == logged:
                identical += 1
            elif first_difference is None:
                first_difference = {"time_s": t, "logged": [d.hex() for d in logged],
                                    "replayed": [d.hex() for d in mine]}
    return {"periods": len(periods), "commands_compared": compared, "identical": identical,
            "first_difference": first_difference, "final_state": runner.gate.state.name.lower()}
