"""Crash-surviving logs of a run: every frame (python-can's candump .log), the decoded signals (the project's
signal table, read by `regen replay`), and the gate's events with their reasons.

Frames and signal rows go through a queue to a writer thread that flushes to the OS every `flush_period_s`
(20 ms): a kill -9 of the process loses at most what was queued since the last flush (the page cache keeps
the rest). Events (faults, arming) are rare; the loop writes them itself, line-buffered, so they survive even
when the writer thread has died ("logger" fault).
"""

from __future__ import annotations

import csv
import queue
import threading
import time
from pathlib import Path

import can

_STOP = object()


class Recorder:
    """Writes <stem>.log (frames), <stem>_signals.csv (one row per period) and <stem>_events.txt.

    Arguments:
        out_dir: folder for the three files (created).
        stem: file name stem.
        columns: the signal table's column names (rows are written in this order).
        flush_period_s: the writer thread flushes at least this often.
        max_backlog: more queued items than this reads as a stalled logger.
        channel: the CAN channel the frames were taken on, as the candump log names it (can0, vcan0, ...).
    """

    def __init__(self, out_dir: str | Path, stem: str, columns: list[str], flush_period_s: float = 0.02,
                 max_backlog: int = 20000, channel: str = "can0") -> None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        self.frames_path = out / f"{stem}.log"
        self.signals_path = out / f"{stem}_signals.csv"
        self.events_path = out / f"{stem}_events.txt"
        self.columns = list(columns)
        self.flush_period_s = float(flush_period_s)
        self.max_backlog = int(max_backlog)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._frames = can.CanutilsLogWriter(self.frames_path, channel=str(channel))
        self._table_fh = open(self.signals_path, "w", newline="", buffering=1 << 20)  # noqa: SIM115
        self._table = csv.writer(self._table_fh)
        self._table.writerow(self.columns)
        self._events = open(self.events_path, "w", buffering=1)  # noqa: SIM115 - line-buffered
        self.error: str = ""
        self._thread = threading.Thread(target=self._run, name="regen-recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ called by the loop
    def frame(self, msg: can.Message) -> None:
        self._q.put(msg)

    def row(self, values) -> None:
        self._q.put(tuple(values))

    def event(self, t_s: float, kind: str, name: str, reason: str) -> None:
        """Write one event line now (not through the thread)."""
        try:
            self._events.write(f"{t_s:.6f} {kind} {name or '-'}: {reason}\n")
        except (OSError, ValueError) as e:
            self.error = self.error or f"events file: {e}"

    def healthy(self) -> str:
        """"" while the writer thread runs and keeps up, else what is wrong."""
        if self.error:
            return self.error
        if not self._thread.is_alive():
            return "frame logger thread is not running"
        if self._q.qsize() > self.max_backlog:
            return f"frame logger is {self._q.qsize()} items behind"
        return ""

    def catch_up(self, backlog: int) -> None:
        """Block until at most `backlog` items wait for the writer (or it has died). For hosts that run faster
        than the wall clock (the lock-step SIL): on the car the writer has a whole period per cycle."""
        while self._q.qsize() > backlog and self._thread.is_alive() and not self.error:
            time.sleep(self.flush_period_s / 4)

    # ------------------------------------------------------------------ the writer thread
    def _run(self) -> None:
        # wake every flush period and drain: the loop's put never has to hand the interpreter to this thread
        try:
            while True:
                time.sleep(self.flush_period_s)
                stop = False
                while True:
                    try:
                        item = self._q.get_nowait()
                    except queue.Empty:
                        break
                    if item is _STOP:
                        stop = True
                        break
                    if isinstance(item, can.Message):
                        self._frames.on_message_received(item)
                    else:
                        self._table.writerow(["" if isinstance(v, float) and v != v else v for v in item])  # NaN: empty
                self._flush()
                if stop:
                    return
        except Exception as e:  # the thread dies; the loop sees it through healthy() and goes safe
            self.error = f"frame logger failed: {e!r}"

    def _flush(self) -> None:
        self._frames.file.flush()
        self._table_fh.flush()

    def close(self) -> None:
        """Drain the queue, flush and close the files."""
        if self._thread.is_alive():
            self._q.put(_STOP)
            self._thread.join(timeout=10.0)
        for f in (self._frames, self._table_fh, self._events):
            try:
                f.stop() if isinstance(f, can.CanutilsLogWriter) else f.close()
            except (OSError, ValueError, AttributeError):  # a writer that died half-way
                pass

    def kill_writer(self, timeout_s: float = 2.0) -> None:
        """Make the writer thread die as a crashed logger would (fault injection): its next write fails."""

        class _Broken:
            def on_message_received(self, msg):
                raise OSError("log device gone (injected)")

            file = None

        self._frames = _Broken()
        self._q.put(can.Message(arbitration_id=0, data=b""))
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            raise RuntimeError("kill_writer: the writer thread did not die")
