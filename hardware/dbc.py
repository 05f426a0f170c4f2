"""The test car's bus description (hardware/regen_car.dbc, read by cantools) and its frame codec.

Every frame is 8 bytes, 11-bit ID, little-endian signals; byte 6's high nibble is a 4-bit rolling counter and
byte 7 a CRC-8 (SAE J1850) over the ID and bytes 0..6 (the openpilot/panda pattern of counter plus checksum per
frame). Signal names are the project's signal names (vehicle/signals.py) wherever the schema has the quantity;
`BUS_ONLY_SIGNALS` lists the rest (EHB unit state, operator and runner frames).

Packing and unpacking use the bit layouts cantools compiles from the DBC (bitstruct); this module adds only the
scaling, the range saturation of a sensor, the counter and the checksum. `FrameError` names what is wrong
with a frame (unknown ID, DLC, checksum), so the safety gate can log it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources

import cantools
import numpy as np

DBC_PATH = resources.files("hardware").joinpath("regen_car.dbc")

CMD = "EHB_COMMAND"
OPERATOR = "OPERATOR"
HEARTBEAT = "RUNNER_HEARTBEAT"
EHB_FRONT, EHB_REAR = "EHB_STATUS_FRONT", "EHB_STATUS_REAR"
# frames the runner needs fresh to arm and stay active (car signals of the observation and the chain, EHB state)
REQUIRED_INPUTS = ("WHEEL_SPEEDS_FRONT", "WHEEL_SPEEDS_REAR", "BRAKE", "POWERTRAIN", EHB_FRONT, EHB_REAR)
CAR_FRAMES = ("WHEEL_SPEEDS_FRONT", "WHEEL_SPEEDS_REAR", "BRAKE", "POWERTRAIN", "TORQUE_WHEELS_FRONT",
              "TORQUE_WHEELS_REAR", "DISC_TEMPERATURES", "EV_MOTOR", "EV_BATTERY")
EHB_FRAMES = (EHB_FRONT, EHB_REAR)
BUS_ONLY_SIGNALS = frozenset({
    "counter", "checksum", "ehb_enable", "ehb_accumulator_pressure_pa", "ehb_ready", "ehb_fault",
    "ehb_remote_active", "ehb_usam_on", "ehb_k15_on", "operator_arm", "operator_disarm", "operator_estop",
    "operator_reset", "runner_gate_state", "runner_lagging", "runner_fault_code", "runner_deadline_misses",
    "runner_cycle_time_us"})
COUNTER_SHIFT = 4  # counter: high nibble of byte 6
CHECKSUM_BYTE = 7


def _crc8_table() -> list[int]:
    table = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return table


_CRC8 = _crc8_table()


def crc8_sae_j1850(data) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (catalogue check value 0x4B)."""
    c = 0xFF
    for b in data:
        c = _CRC8[c ^ b]
    return c ^ 0xFF


def checksum(frame_id: int, data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 over the ID (2 bytes, little-endian) and data[0:7]."""
    return crc8_sae_j1850((frame_id & 0xFF, (frame_id >> 8) & 0xFF, *data[:CHECKSUM_BYTE]))


class FrameError(ValueError):
    """A frame the runner must not use; `kind` is one of "unknown_id", "dlc", "checksum"."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class FrameSpec:
    """One message of the DBC with its compiled layout and the scaling of its payload signals."""

    name: str
    frame_id: int
    length: int
    cycle_time_s: float
    signals: tuple[str, ...]  # payload signals (no counter, no checksum)
    scale: np.ndarray
    offset: np.ndarray
    raw_min: np.ndarray
    raw_max: np.ndarray
    phys_min: np.ndarray
    phys_max: np.ndarray
    fmt: object  # cantools' compiled little-endian bitstruct format
    layout: tuple  # (name, offset, scale, raw min, raw max) per payload signal


class Codec:
    """Encode and decode the DBC's frames (fast path on cantools' compiled layouts).

    Arguments:
        path: a DBC file (default the shipped hardware/regen_car.dbc).
    """

    def __init__(self, path=None) -> None:
        self.db = cantools.database.load_file(str(path or DBC_PATH))
        self.by_name: dict[str, FrameSpec] = {}
        self.by_id: dict[int, FrameSpec] = {}
        for m in self.db.messages:
            payload = [s for s in m.signals if s.name not in ("counter", "checksum")]
            names = tuple(s.name for s in payload)
            if any(s.byte_order != "little_endian" for s in m.signals) or m.length != 8:
                raise ValueError(f"{m.name}: the codec expects 8-byte frames of little-endian signals")
            lo = np.array([-(1 << (s.length - 1)) if s.is_signed else 0 for s in payload], dtype=np.int64)
            hi = np.array([(1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1 for s in payload],
                          dtype=np.int64)
            scale = np.array([float(s.scale) for s in payload])
            offset = np.array([float(s.offset) for s in payload])
            spec = FrameSpec(m.name, m.frame_id, m.length, (m.cycle_time or 0) / 1000.0, names, scale, offset, lo,
                             hi, lo * scale + offset, hi * scale + offset, m._codecs["formats"].little_endian,
                             tuple((n, float(o), float(c), int(a), int(b))
                                   for n, o, c, a, b in zip(names, offset, scale, lo, hi, strict=True)))
            self.by_name[m.name] = spec
            self.by_id[m.frame_id] = spec
        for need in (CMD, OPERATOR, HEARTBEAT, *REQUIRED_INPUTS):
            if need not in self.by_name:
                raise ValueError(f"DBC {path or DBC_PATH}: message {need!r} is missing")

    def spec(self, name: str) -> FrameSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not in the DBC; it has {sorted(self.by_name)}") from None

    def encode(self, name: str, values, counter: int) -> bytearray:
        """8 data bytes of message `name` from its payload values (a sequence in FrameSpec.signals order, or a
        mapping), saturated into the signals' ranges (as a sensor saturates), with counter and checksum."""
        sp = self.by_name[name]
        if isinstance(values, dict):
            values = [values[s] for s in sp.signals]
        if len(values) != len(sp.signals):
            raise ValueError(f"{name}: {len(values)} values, expected {len(sp.signals)} ({list(sp.signals)})")
        fields = {"counter": int(counter) & 0xF, "checksum": 0}
        for (s, off, sc, lo, hi), v in zip(sp.layout, values, strict=True):
            v = float(v)
            r = round((v - off) / sc) if math.isfinite(v) else round(-off / sc)  # a failed sensor reads 0
            fields[s] = lo if r < lo else hi if r > hi else r
        data = bytearray(sp.fmt.pack(fields)[::-1])
        data[CHECKSUM_BYTE] = checksum(sp.frame_id, data)
        return data

    def check(self, frame_id: int, data: bytes | bytearray, is_extended: bool = False) -> FrameSpec:
        """The frame's spec after the ID, DLC and checksum checks; FrameError naming the problem otherwise."""
        sp = None if is_extended else self.by_id.get(frame_id)
        if sp is None:
            raise FrameError("unknown_id", f"frame ID 0x{frame_id:X} is not in the DBC")
        if len(data) != sp.length:
            raise FrameError("dlc", f"{sp.name}: DLC {len(data)}, expected {sp.length}")
        got, want = data[CHECKSUM_BYTE], checksum(frame_id, data)
        if got != want:
            raise FrameError("checksum", f"{sp.name}: checksum 0x{got:02X}, expected 0x{want:02X}")
        return sp

    def decode(self, frame_id: int, data: bytes | bytearray, is_extended: bool = False
               ) -> tuple[FrameSpec, np.ndarray, int]:
        """(spec, payload values in spec.signals order, counter) of a checked frame (FrameError if bad)."""
        sp = self.check(frame_id, data, is_extended)
        vals = np.empty(len(sp.signals))
        return sp, vals, self._unpack(sp, data, vals)

    def decode_into(self, frame_id: int, data: bytes | bytearray, out: np.ndarray, is_extended: bool = False
                    ) -> tuple[FrameSpec, int]:
        """(spec, counter) of a checked frame, its payload values written into `out` (length of spec.signals,
        as given by the caller for that ID); FrameError, with `out` untouched, if the frame is bad."""
        sp = self.check(frame_id, data, is_extended)
        return sp, self._unpack(sp, data, out)

    @staticmethod
    def _unpack(sp: FrameSpec, data: bytes | bytearray, out: np.ndarray) -> int:
        raw = sp.fmt.unpack(bytes(data)[::-1])
        for i, (s, off, sc, _, _) in enumerate(sp.layout):
            out[i] = raw[s] * sc + off
        return data[6] >> COUNTER_SHIFT

    def decode_dict(self, frame_id: int, data: bytes | bytearray) -> dict[str, float]:
        """Payload values by name (FrameError if bad)."""
        sp, vals, counter = self.decode(frame_id, data)
        return {**dict(zip(sp.signals, vals.tolist(), strict=True)), "counter": counter}


_CODEC: Codec | None = None


def codec() -> Codec:
    """The shipped DBC's codec (built once)."""
    global _CODEC
    if _CODEC is None:
        _CODEC = Codec()
    return _CODEC
