"""The simulated car behind CAN (SIL): the plant (vehicle.plant.Plant) with a simulated SBC EHB unit, speaking
the runner's DBC, and the operator's panel.

The EHB unit is the thesis car's Mercedes SBC (chapters 4-5, 6.4): it follows the runner's pressure requests
only while its wake-up (Usam) and ignition (K15) lines are on, the enable bit is set and valid command frames
keep arriving; otherwise, and `timeout_periods` after the last valid frame, it acts on its own pedal sensor,
which in this car reads no pedal (the OEM brakes stay the driver's): its request goes to zero. The plant's
own EHB model (dead time, apply/release dynamics, thesis 6.4) turns that request into caliper pressure.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np

from regen_env.core import CarSetup
from vehicle.plant import Plant
from vehicle.scenario import Scenario
from vehicle.signals import CORNERS, LOG_INDEX, MEASURED_INDEX

from .dbc import CAR_FRAMES, CMD, EHB_FRONT, EHB_REAR, OPERATOR, Codec, FrameError, codec


@dataclass
class SbcSettings:
    """The simulated SBC unit.

    Arguments:
        timeout_periods: command frames older than this many periods are ignored (the unit's own timeout).
        accumulator_pa: accumulator pressure (160 bar charged).
        ready_min_accumulator_pa: below this the unit reports not ready.
        own_pedal_pa: what the unit's own pedal sensor asks for when not remote (0: not connected).
    """

    timeout_periods: int = 5
    accumulator_pa: float = 160e5
    ready_min_accumulator_pa: float = 100e5
    own_pedal_pa: float = 0.0


class SimulatedEhb:
    """The SBC unit's logic: remote mode, command validation, its own timeout, its status."""

    def __init__(self, settings: SbcSettings | None = None, cdc: Codec | None = None) -> None:
        self.s = settings or SbcSettings()
        self.codec = cdc or codec()
        self.usam_on = True
        self.k15_on = True
        self.fault = False
        self.accumulator_pa = self.s.accumulator_pa
        self.hydraulic_gain = 1.0  # < 1: the unit builds less pressure than asked (a failing pump or leak)
        self.request_pa = np.zeros(4)
        self.enable = False
        self.last_valid_cycle = -(1 << 30)
        self._counter: int | None = None
        self.rejected = 0
        self._cmd_id = self.codec.spec(CMD).frame_id

    def accept(self, msg: can.Message, cycle: int) -> None:
        if msg.arbitration_id != self._cmd_id or msg.is_error_frame:
            return
        try:
            sp, vals, ctr = self.codec.decode(msg.arbitration_id, msg.data)
        except FrameError:
            self.rejected += 1
            return
        fresh = cycle - self.last_valid_cycle <= self.s.timeout_periods
        if self._counter is not None and fresh and ctr != (self._counter + 1) & 0xF:
            self.rejected += 1
            self._counter = ctr
            return
        self._counter = ctr
        self.request_pa = np.asarray(vals[:4], dtype=np.float64)
        self.enable = vals[4] > 0.5
        self.last_valid_cycle = cycle

    def remote(self, cycle: int) -> bool:
        return (self.usam_on and self.k15_on and not self.fault and self.enable
                and cycle - self.last_valid_cycle <= self.s.timeout_periods)

    def ready(self) -> bool:
        return self.usam_on and self.k15_on and not self.fault and \
            self.accumulator_pa >= self.s.ready_min_accumulator_pa

    def pressure_request(self, cycle: int) -> np.ndarray:
        """(4,) Pa the unit's valves aim for this period."""
        if self.remote(cycle):
            return np.clip(self.request_pa, 0.0, self.accumulator_pa) * self.hydraulic_gain
        if not (self.usam_on and self.k15_on):
            return np.zeros(4)  # asleep
        return np.full(4, self.s.own_pedal_pa) * self.hydraulic_gain


class OperatorPanel:
    """The operator's arm / disarm / e-stop / reset buttons, sent every 50 ms (levels; the gate acts on edges)."""

    def __init__(self, bus: can.BusABC, cdc: Codec | None = None) -> None:
        self.bus = bus
        self.codec = cdc or codec()
        self.arm = self.disarm = self.estop = self.reset = False
        self.silent = False
        self._counter = 0
        self._every = max(1, round(self.codec.spec(OPERATOR).cycle_time_s / 0.01))

    def publish(self, cycle: int, force: bool = False) -> None:
        if self.silent or not (force or cycle % self._every == 0):
            return
        data = self.codec.encode(OPERATOR, (float(self.arm), float(self.disarm), float(self.estop),
                                            float(self.reset)), self._counter)
        self._counter = (self._counter + 1) & 0xF
        self.bus.send(can.Message(arbitration_id=self.codec.spec(OPERATOR).frame_id, data=data,
                                  is_extended_id=False))


class SimulatedCar:
    """The thesis car (plant) with its SBC EHB unit, on a CAN bus.

    Arguments:
        bus: the car's bus handle.
        setup: car and driveline (the plant uses setup.car).
        scenario, road: the drive.
        seed: the plant's seed.
        period_s: the bus period (10 ms frames).
        n_log_rows: rows of plant log to keep (one per period; 0: none).
        sbc: SbcSettings.
    """

    def __init__(self, bus: can.BusABC, setup: CarSetup, scenario: Scenario, road: str = "dry", seed: int = 0,
                 period_s: float = 0.01, n_log_rows: int = 0, sbc: SbcSettings | None = None) -> None:
        self.bus = bus
        self.codec = codec()
        self.plant = Plant(setup.car, 1, seed=seed)
        self.plant.reset(scenario, road=road)
        self.steps = int(round(period_s / self.plant.dt_s))
        if self.steps < 1 or abs(self.steps * self.plant.dt_s - period_s) > 1e-9:
            raise ValueError(f"period_s = {period_s!r}: expected a whole number of physics steps "
                             f"({self.plant.dt_s} s)")
        self.period_s = period_s
        self.ehb = SimulatedEhb(sbc, self.codec)
        self.log = self.plant.new_log(n_log_rows) if n_log_rows else None
        self._scratch_log = np.full((1, 1, self.log.shape[2] if self.log is not None else len(LOG_INDEX)), np.nan)
        self.log_full = False
        self._counters = {}
        self._every = {}
        self._cols = {}
        frames = [n for n in CAR_FRAMES if setup.is_bev or not n.startswith("EV_")]  # no BMS, no inverter
        for name in (*frames, EHB_FRONT, EHB_REAR):
            sp = self.codec.spec(name)
            self._counters[name] = 0
            self._every[name] = max(1, round(sp.cycle_time_s / period_s))
            self._cols[name] = sp.signals
        self.tamper = None  # fault injection: fn(cycle, name, values) -> values, None (drop) or bytes
        self.cycle = 0
        self.disc_c = np.full(4, float(self.plant.kp["ambient"][0]))

    def values(self, name: str) -> list[float]:
        """The payload values of frame `name` from the car's sensors and the EHB unit now."""
        m = self.plant.meas[0]
        out = []
        for s in self._cols[name]:
            if s in MEASURED_INDEX:
                out.append(float(m[MEASURED_INDEX[s]]))
            elif s.startswith("disc_temperature_"):
                out.append(float(self.disc_c[CORNERS.index(s.split("_")[2])]))
            elif s == "ehb_accumulator_pressure_pa":
                out.append(self.ehb.accumulator_pa)
            elif s == "ehb_ready":
                out.append(float(self.ehb.ready()))
            elif s == "ehb_fault":
                out.append(float(self.ehb.fault))
            elif s == "ehb_remote_active":
                out.append(float(self.ehb.remote(self.cycle)))
            elif s == "ehb_usam_on":
                out.append(float(self.ehb.usam_on))
            elif s == "ehb_k15_on":
                out.append(float(self.ehb.k15_on))
            else:
                raise KeyError(f"simulated car: no source for signal {s!r} of {name}")
        return out

    def publish(self) -> None:
        """Send this period's frames (each at its own cycle time)."""
        k = self.cycle
        for name in self._cols:
            if k % self._every[name]:
                continue
            vals = self.values(name)
            sp = self.codec.spec(name)
            data: bytes | bytearray | None
            if self.tamper is not None:
                got = self.tamper(k, name, vals)
                if got is None:
                    self._counters[name] = (self._counters[name] + 1) & 0xF  # the frame was lost on the wire
                    continue
                data = got if isinstance(got, bytes | bytearray) else self.codec.encode(name, got,
                                                                                        self._counters[name])
            else:
                data = self.codec.encode(name, vals, self._counters[name])
            self._counters[name] = (self._counters[name] + 1) & 0xF
            self.bus.send(can.Message(arbitration_id=sp.frame_id, data=data, is_extended_id=False))

    def receive(self) -> None:
        """Take the command frames that arrived."""
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            self.ehb.accept(msg, self.cycle)

    def advance(self) -> None:
        """One period of the plant with the EHB unit's present request."""
        req = self.ehb.pressure_request(self.cycle)[None, :]
        if self.log is not None and self.plant.log_rows[0] >= self.log.shape[1]:
            self.log_full = True
        if self.log is None or self.log_full:
            self.plant._log_count[0] = 0
            self.plant.advance(self.steps, ehb_request_pa=req, log=self._scratch_log, log_stride=self.steps)
            row = self._scratch_log[0, 0]
        else:
            self.plant.advance(self.steps, ehb_request_pa=req, log=self.log, log_stride=self.steps)
            row = self.log[0, self.plant.log_rows[0] - 1]
        self.disc_c = row[[LOG_INDEX[f"disc_temperature_{c}_c"] for c in CORNERS]]
        self.cycle += 1

    @property
    def time_s(self) -> float:
        return float(self.plant.state["t"][0])

    def done(self) -> bool:
        """At the end of the drive (the env's episode end: regen_env.core)."""
        p = self.plant
        row = p.sc_row[0]
        return bool(p.state["t"][0] >= (p.sc_len[row] - 1) * p.sc_dt[row] - 1e-9)
