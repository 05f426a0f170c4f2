"""The test car's bus description (hardware/regen_car.dbc, read by cantools) and its frame codec.

Every frame is 8 bytes, 11-bit ID, little-endian signals; byte 6's high nibble is a 4-bit rolling counter and
byte 7 a CRC-8 (SAE J1850) over the ID and bytes 0..6 (the openpilot/panda pattern of counter plus checksum per
frame). Signal names are the project's signal names (vehicle/signals.py) wherever the schema has the quantity;
`BUS_ONLY_SIGNALS` lists the rest (EHB unit state, operator and runner frames).

cantools reads the DBC. Packing, checking and unpacking, which the runner does for ~11 frames every 10 ms, run
compiled (numba) on tables of the layouts cantools read (start bit, length, sign, scale and offset of each
signal), the receive side in one call per period's frames: the interpreted path on cantools' bitstruct formats
took ~17 us per frame inside the loop, most of a 1 ms cycle budget. Tests hold the compiled codec equal to
cantools' own `decode_message` and `encode_message`. This module adds the range saturation of a sensor, the
counter and the checksum. `FrameError` names what is wrong with a frame (unknown ID, DLC, checksum), so the
safety gate can log it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from importlib import resources

import cantools
import numba as nb
import numpy as np

NEVER_RECEIVED_AGE = 1 << 30  # a FrameTable row's age before its first valid frame (it only grows)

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


MAX_STD_ID = 0x7FF
# status of a checked frame (compiled decoder); the names are FrameError kinds and the gate's fault names
OK, IGNORED, UNKNOWN_ID, DLC, CHECKSUM, COUNTER = range(6)
STATUS_KIND = {UNKNOWN_ID: "unknown_id", DLC: "dlc", CHECKSUM: "checksum", COUNTER: "counter"}


def _crc8_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint8)
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[b] = c
    return table


_CRC8 = _crc8_table()


@nb.njit(cache=True)
def _crc8_run(table: np.ndarray, c: int, data: np.ndarray, n: int) -> int:
    for i in range(n):
        c = table[c ^ data[i]]
    return c


@nb.njit(cache=True)
def _frame_crc(table: np.ndarray, frame_id: int, data: np.ndarray, n: int) -> int:
    c = table[0xFF ^ (frame_id & 0xFF)]  # the ID's two bytes, little-endian, then the data
    c = table[c ^ ((frame_id >> 8) & 0xFF)]
    return _crc8_run(table, c, data, n) ^ 0xFF


def _as_u8(data) -> np.ndarray:
    return np.frombuffer(bytes(data), dtype=np.uint8)


def crc8_sae_j1850(data) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (catalogue check value 0x4B)."""
    return int(_crc8_run(_CRC8, 0xFF, _as_u8(data), len(data))) ^ 0xFF


def checksum(frame_id: int, data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 over the ID (2 bytes, little-endian) and data[0:7] (the compiled decoder's CRC)."""
    head = _as_u8(data[:CHECKSUM_BYTE])
    return int(_frame_crc(_CRC8, int(frame_id), head, head.size))


@nb.njit(cache=True)
def encode_frame(values, m, frame_id, counter, n_signals, start_bit, length_bits, scale, offset, raw_min, raw_max,
                 crc_table, out):
    """Pack message row m's payload `values` (physical units; saturated into each signal's raw range, a
    non-finite value sent as 0) with the counter, then the checksum, into out (8 bytes), compiled."""
    u = np.uint64((counter & 0xF) << (8 * 6 + COUNTER_SHIFT))
    for i in range(n_signals[m]):
        v = values[i]
        r = np.rint((v - offset[m, i]) / scale[m, i]) if np.isfinite(v) else np.rint(-offset[m, i] / scale[m, i])
        lo, hi = raw_min[m, i], raw_max[m, i]
        raw = lo if r < lo else hi if r > hi else np.int64(r)
        nb_ = length_bits[m, i]
        u |= (np.uint64(raw & ((1 << nb_) - 1))) << np.uint64(start_bit[m, i])
    for i in range(8):
        out[i] = (u >> np.uint64(8 * i)) & np.uint64(0xFF)
    out[CHECKSUM_BYTE] = _frame_crc(crc_table, frame_id, out, CHECKSUM_BYTE)


@nb.njit(cache=True)
def check_decode(ids, extended, lengths, data, n, index_of_id, n_signals, start_bit, length_bits, signed,
                 scale, offset, crc_table, age, limit, counter, values, updated, dest, dest_col, status, info):
    """Check and decode frames 0..n-1 in arrival order (panda's rx checks), compiled.

    Per frame k: status[k] (OK, IGNORED: not one of the table's messages, UNKNOWN_ID, DLC, CHECKSUM, COUNTER) and
    info[k] (DLC: the length; CHECKSUM: got, want; COUNTER: previous, this counter). A valid frame's payload goes
    into values[m, :n_signals[m]] and dest[dest_col[m, i]] (where >= 0), age[m] = 0, updated[m] = True; a bad
    one's payload lands nowhere. The counter must follow the last one seen by one (mod 16) while the message is
    fresh (age <= limit); limit < 0 disables the counter check (a one-shot decode). Returns the number of bad
    frames (IGNORED ones not counted)."""
    scratch = np.empty(values.shape[1])
    n_bad = 0
    for k in range(n):
        fid = ids[k]
        m = index_of_id[fid] if 0 <= fid <= MAX_STD_ID else -1
        if m < 0:
            status[k] = IGNORED
            continue
        n_bad += 1  # until it passes every check
        if extended[k]:
            status[k] = UNKNOWN_ID
            continue
        if lengths[k] != 8:
            status[k] = DLC
            info[k, 0] = lengths[k]
            continue
        d = data[k]
        want = _frame_crc(crc_table, fid, d, CHECKSUM_BYTE)
        if d[CHECKSUM_BYTE] != want:
            status[k] = CHECKSUM
            info[k, 0] = d[CHECKSUM_BYTE]
            info[k, 1] = want
            continue
        u = np.uint64(0)
        for i in range(8):
            u |= np.uint64(d[i]) << np.uint64(8 * i)
        for i in range(n_signals[m]):
            nb_ = length_bits[m, i]
            raw = np.int64((u >> np.uint64(start_bit[m, i])) & np.uint64((1 << nb_) - 1))
            if signed[m, i] and raw >= (1 << (nb_ - 1)):
                raw -= 1 << nb_
            scratch[i] = raw * scale[m, i] + offset[m, i]
        ctr = d[6] >> COUNTER_SHIFT
        prev = counter[m]
        counter[m] = ctr
        if limit[m] >= 0 and prev >= 0 and age[m] <= limit[m] and ctr != ((prev + 1) & 0xF):
            status[k] = COUNTER
            info[k, 0] = prev
            info[k, 1] = ctr
            continue
        for i in range(n_signals[m]):
            values[m, i] = scratch[i]
            c = dest_col[m, i]
            if c >= 0:
                dest[c] = scratch[i]
        age[m] = 0
        updated[m] = True
        status[k] = OK
        n_bad -= 1
    return n_bad


def _unknown_id(frame_id: int) -> str:
    return f"frame ID 0x{frame_id:X} is not in the DBC"


class FrameError(ValueError):
    """A frame the runner must not use; `kind` is one of "unknown_id", "dlc", "checksum"."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class FrameSpec:
    """One message of the DBC with the scaling and ranges of its payload signals."""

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


class Codec:
    """Encode and decode the DBC's frames (compiled, on the layouts cantools read).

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
            where = {s.name: (s.start, s.length) for s in m.signals}
            if where.get("counter") != (8 * 6 + COUNTER_SHIFT, 4) or where.get("checksum") != (8 * CHECKSUM_BYTE, 8):
                raise ValueError(f"{m.name}: counter at {where.get('counter')} and checksum at "
                                 f"{where.get('checksum')} (start bit, length); expected (52, 4) and (56, 8)")
            lo = np.array([-(1 << (s.length - 1)) if s.is_signed else 0 for s in payload], dtype=np.int64)
            hi = np.array([(1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1 for s in payload],
                          dtype=np.int64)
            scale = np.array([float(s.scale) for s in payload])
            offset = np.array([float(s.offset) for s in payload])
            spec = FrameSpec(m.name, m.frame_id, m.length, (m.cycle_time or 0) / 1000.0, names, scale, offset, lo,
                             hi, lo * scale + offset, hi * scale + offset)
            self.by_name[m.name] = spec
            self.by_id[m.frame_id] = spec
        self._layouts: dict[tuple[str, ...], FrameLayout] = {}
        self._all = self.layout()
        self._row = {n: i for i, n in enumerate(self._all.names)}
        self._local = threading.local()  # each thread's one-shot decode table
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
        L = self._all
        out = np.empty(8, dtype=np.uint8)
        encode_frame(np.asarray(values, dtype=np.float64), self._row[name], sp.frame_id, int(counter) & 0xF,
                     L.n_signals, L.start_bit, L.length_bits, L.scale, L.offset, L.raw_min, L.raw_max, _CRC8, out)
        return bytearray(out)

    def layout(self, names=None) -> FrameLayout:
        """The compiled codec's tables for messages `names` (default all), built once per set."""
        names = tuple(self.by_name) if names is None else tuple(names)
        if names not in self._layouts:
            self._layouts[names] = FrameLayout.of(self, names)
        return self._layouts[names]

    def table(self, names=None, limits=None) -> FrameTable:
        """A compiled check-and-decode table for messages `names` (default all), with its receive state."""
        return FrameTable(self.layout(names), limits)

    def check(self, frame_id: int, data: bytes | bytearray, is_extended: bool = False) -> FrameSpec:
        """The frame's spec after the ID, DLC and checksum checks; FrameError naming the problem otherwise."""
        return self.decode(frame_id, data, is_extended)[0]

    def decode(self, frame_id: int, data: bytes | bytearray, is_extended: bool = False
               ) -> tuple[FrameSpec, np.ndarray, int]:
        """(spec, payload values in spec.signals order, counter) of a checked frame (FrameError if bad)."""
        if is_extended or frame_id not in self.by_id:
            raise FrameError("unknown_id", _unknown_id(frame_id))
        t = getattr(self._local, "table", None)
        if t is None:
            t = self._local.table = FrameTable(self._all)
        bad = t.check(((frame_id, data, False),))
        if bad:
            raise FrameError(*bad[0])
        sp = self.by_id[frame_id]
        m = self._row[sp.name]
        return sp, t.values[m, :len(sp.signals)].copy(), int(t.counter[m])

    def decode_into(self, frame_id: int, data: bytes | bytearray, out: np.ndarray, is_extended: bool = False
                    ) -> tuple[FrameSpec, int]:
        """(spec, counter) of a checked frame, its payload values written into `out` (length of spec.signals,
        as given by the caller for that ID); FrameError, with `out` untouched, if the frame is bad."""
        sp, vals, ctr = self.decode(frame_id, data, is_extended)
        out[:] = vals
        return sp, ctr

    def decode_dict(self, frame_id: int, data: bytes | bytearray) -> dict[str, float]:
        """Payload values by name (FrameError if bad)."""
        sp, vals, counter = self.decode(frame_id, data)
        return {**dict(zip(sp.signals, vals.tolist(), strict=True)), "counter": counter}


@dataclass(frozen=True)
class FrameLayout:
    """The compiled decoder's tables for a set of messages (row m: message names[m]), read from cantools'
    signals: start bit (little-endian, LSB), length, sign, scale and offset of each payload signal."""

    names: tuple[str, ...]
    frame_ids: np.ndarray
    index_of_id: np.ndarray  # (MAX_STD_ID + 1,) row of each standard ID, -1 where not in the set
    n_signals: np.ndarray
    start_bit: np.ndarray
    length_bits: np.ndarray
    signed: np.ndarray
    scale: np.ndarray
    offset: np.ndarray
    raw_min: np.ndarray
    raw_max: np.ndarray

    @classmethod
    def of(cls, cdc: Codec, names) -> FrameLayout:
        names = tuple(names)
        width = max(len(cdc.spec(n).signals) for n in names)
        shape = (len(names), width)
        start, length = np.zeros(shape, np.int64), np.ones(shape, np.int64)
        signed, scale, offset = np.zeros(shape, np.bool_), np.zeros(shape), np.zeros(shape)
        raw_min, raw_max = np.zeros(shape, np.int64), np.zeros(shape, np.int64)
        index = np.full(MAX_STD_ID + 1, -1, np.int64)
        for m, n in enumerate(names):
            sp = cdc.spec(n)
            if index[sp.frame_id] >= 0:
                raise ValueError(f"message {n!r}: ID 0x{sp.frame_id:X} appears twice in {names}")
            index[sp.frame_id] = m
            by_name = {s.name: s for s in cdc.db.get_message_by_name(n).signals}
            for i, sig in enumerate(sp.signals):
                s = by_name[sig]
                if not 0 < s.length < 64:
                    raise ValueError(f"{n}.{sig}: length {s.length} bits, expected 1..63")
                start[m, i], length[m, i], signed[m, i] = s.start, s.length, s.is_signed
            k = len(sp.signals)
            scale[m, :k], offset[m, :k], raw_min[m, :k], raw_max[m, :k] = sp.scale, sp.offset, sp.raw_min, sp.raw_max
        return cls(names, np.array([cdc.spec(n).frame_id for n in names], np.int64), index,
                   np.array([len(cdc.spec(n).signals) for n in names], np.int64), start, length, signed, scale, offset,
                   raw_min, raw_max)


class FrameTable:
    """Receive state of a set of messages, checked and decoded in batches by one compiled call.

    Per message (row m of `layout.names`): the latest valid payload `values[m]` (`row(name)`), its age in
    periods (`age`, advanced by `begin_cycle`), its last counter (-1: none yet) and whether a valid frame
    arrived since `begin_cycle` (`updated`). `limits`: per message, the age up to which the counter must follow
    on (None: no counter check). `scatter(dest, columns)`: also write each valid payload's signals into
    dest[columns[name][i]] (>= 0), e.g. the runner's measured-signal row.
    """

    def __init__(self, layout: FrameLayout, limits=None, capacity: int = 32) -> None:
        self.layout = layout
        n, width = layout.scale.shape
        self.values = np.zeros((n, width))
        self.age = np.full(n, NEVER_RECEIVED_AGE, np.int64)
        self.limit = np.full(n, -1, np.int64) if limits is None else np.asarray(limits, np.int64).copy()
        self.counter = np.full(n, -1, np.int64)
        self.updated = np.zeros(n, np.bool_)
        self.dest = np.zeros(1)
        self.dest_col = np.full((n, width), -1, np.int64)
        self.capacity = capacity
        self._ids = np.zeros(capacity, np.int64)
        self._ext = np.zeros(capacity, np.bool_)
        self._len = np.zeros(capacity, np.int64)
        self._blob = bytearray(8 * capacity)
        self._data = np.frombuffer(self._blob, dtype=np.uint8).reshape(capacity, 8)  # a view of _blob
        self._status = np.zeros(capacity, np.int64)
        self._info = np.zeros((capacity, 2), np.int64)

    def row(self, name: str) -> np.ndarray:
        """The latest valid payload of message `name` (a view, in FrameSpec.signals order)."""
        m = self.layout.names.index(name)
        return self.values[m, :self.layout.n_signals[m]]

    def scatter(self, dest: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        self.dest = dest
        for name, cols in columns.items():
            m = self.layout.names.index(name)
            self.dest_col[m, :len(cols)] = cols

    def begin_cycle(self) -> None:
        self.age += 1
        self.updated[:] = False

    def check(self, frames) -> list[tuple[str, str]]:
        """Take frames (frame_id, data, is_extended) in order; returns (kind, reason) of each bad one."""
        bad: list[tuple[str, str]] = []
        k = 0
        ids, ext, lens, blob = self._ids, self._ext, self._len, self._blob
        for fid, data, is_ext in frames:
            ids[k] = fid
            ext[k] = is_ext
            lens[k] = n = len(data)
            if n == 8:
                blob[8 * k:8 * k + 8] = data
            k += 1
            if k == self.capacity:
                self._run(k, bad)
                k = 0
        if k:
            self._run(k, bad)
        return bad

    def _run(self, n: int, bad: list) -> None:
        L = self.layout
        n_bad = check_decode(self._ids, self._ext, self._len, self._data, n, L.index_of_id, L.n_signals,
                             L.start_bit, L.length_bits, L.signed, L.scale, L.offset, _CRC8, self.age, self.limit,
                             self.counter, self.values, self.updated, self.dest, self.dest_col, self._status,
                             self._info)
        if n_bad:
            for k in range(n):
                st = self._status[k]
                if st > IGNORED:
                    bad.append((STATUS_KIND[st], self._reason(k, st)))

    def _reason(self, k: int, st: int) -> str:
        fid = int(self._ids[k])
        a, b = (int(x) for x in self._info[k])
        if st == UNKNOWN_ID:
            return _unknown_id(fid)
        name = self.layout.names[self.layout.index_of_id[fid]]
        if st == DLC:
            return f"{name}: DLC {a}, expected 8"
        if st == CHECKSUM:
            return f"{name}: checksum 0x{a:02X}, expected 0x{b:02X}"
        return f"{name}: counter {b} after {a} ({'repeated' if a == b else 'skipped'})"


_CODEC: Codec | None = None


def codec() -> Codec:
    """The shipped DBC's codec (built once)."""
    global _CODEC
    if _CODEC is None:
        _CODEC = Codec()
    return _CODEC
