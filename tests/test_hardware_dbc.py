"""The bus description: the DBC maps onto the signal schema, the fast codec agrees with cantools, the checksum
and counter catch corruption, and the runner's decoder survives random frames (hypothesis)."""

from __future__ import annotations

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.dbc import BUS_ONLY_SIGNALS, CAR_FRAMES, CMD, DBC_PATH, REQUIRED_INPUTS, FrameError, checksum, codec
from vehicle.chain import INPUT_SIGNALS
from vehicle.signals import LOG_NAMES, MEASURED_NAMES

CDC = codec()


def test_every_signal_maps_one_to_one_onto_the_schema():
    db = cantools.database.load_file(str(DBC_PATH))
    names = [s.name for m in db.messages for s in m.signals if s.name not in ("counter", "checksum")]
    assert len(names) == len(set(names))  # one frame per quantity
    unmapped = [n for n in names if n not in MEASURED_NAMES and n not in LOG_NAMES and n not in BUS_ONLY_SIGNALS]
    assert unmapped == []
    assert set(MEASURED_NAMES) <= set(names)  # every measured signal of the schema is on the bus
    assert set(INPUT_SIGNALS) <= set(names)  # what the chain reads
    for m in db.messages:
        assert m.length == 8 and m.cycle_time in (10, 50, 100), m.name
        assert {"counter", "checksum"} <= {s.name for s in m.signals}


def _unit(u: str) -> str:
    u = u.lower()
    return {"rad_s": "rad/s", "c": "degc", "1": ""}.get(u, u)


def test_units_agree_with_the_schema():
    from vehicle.signals import LOG_SIGNALS, MEASURED_SIGNALS

    unit = {s.name: s.unit for s in (*LOG_SIGNALS, *MEASURED_SIGNALS)}
    checked = 0
    for m in cantools.database.load_file(str(DBC_PATH)).messages:
        for s in m.signals:
            if s.name in unit:
                assert _unit(s.unit or "") == _unit(unit[s.name]), (s.name, s.unit, unit[s.name])
                checked += 1
    assert checked >= 30


def test_command_frame_has_corner_requests_enable_counter_checksum():
    sp = CDC.spec(CMD)
    assert sp.signals == ("ehb_request_fl_pa", "ehb_request_fr_pa", "ehb_request_rl_pa", "ehb_request_rr_pa",
                          "ehb_enable")
    assert sp.phys_max[0] >= 160e5  # the full accumulator pressure is representable (so a monitor sees excess)
    assert sp.cycle_time_s == 0.01


@given(st.sampled_from(sorted(CDC.by_name)), st.integers(0, 15), st.data())
@settings(max_examples=150, deadline=None)
def test_fast_codec_agrees_with_cantools(name, counter, data):
    sp = CDC.spec(name)
    vals = [data.draw(st.floats(float(lo), float(hi))) for lo, hi in zip(sp.phys_min, sp.phys_max, strict=True)]
    raw = CDC.encode(name, vals, counter)
    msg = CDC.db.get_message_by_name(name)
    ref = msg.decode(bytes(raw), decode_choices=False)
    _, got, ctr = CDC.decode(sp.frame_id, raw)
    assert ctr == counter == ref["counter"] and ref["checksum"] == checksum(sp.frame_id, raw)
    for s, v, g in zip(sp.signals, vals, got, strict=True):
        scale = float(msg.get_signal_by_name(s).scale)
        assert g == pytest.approx(ref[s], abs=1e-9 * max(1.0, abs(g)))
        assert abs(g - v) <= 0.5 * scale * (1 + 1e-9)  # quantised to the signal's resolution
    # cantools' own encoder gives the same bytes
    fields = {**ref, "checksum": ref["checksum"]}
    assert bytes(msg.encode(fields, strict=False)) == bytes(raw)


@given(st.sampled_from(sorted(CDC.by_name)), st.binary(min_size=7, max_size=7))
@settings(max_examples=200, deadline=None)
def test_compiled_decoder_reads_any_payload_as_cantools_does(name, head):
    """Random raw bytes (every bit pattern, not only what our encoder writes) with a valid checksum: the
    compiled decoder gives cantools' values and counter."""
    sp = CDC.spec(name)
    raw = bytearray(head) + bytes(1)
    raw[7] = checksum(sp.frame_id, raw)
    ref = CDC.db.get_message_by_name(name).decode(bytes(raw), decode_choices=False, scaling=True)
    _, got, ctr = CDC.decode(sp.frame_id, raw)
    assert ctr == ref["counter"]
    for s, g in zip(sp.signals, got, strict=True):
        assert g == pytest.approx(float(ref[s]), rel=1e-12, abs=1e-12)


def test_sensor_values_outside_the_range_saturate():
    sp = CDC.spec("WHEEL_SPEEDS_FRONT")
    raw = CDC.encode("WHEEL_SPEEDS_FRONT", [1e6, -1e6, np.nan], 0)
    _, v, _ = CDC.decode(sp.frame_id, raw)
    assert v[0] == pytest.approx(sp.phys_max[0]) and v[1] == pytest.approx(sp.phys_min[1]) and v[2] == 0.0


def test_crc8_is_sae_j1850_by_its_catalogue_check_value():
    """CRC-8/SAE-J1850 against the CRC catalogue's check value (b"123456789" -> 0x4B) and the empty input
    (init 0xFF xor-out 0xFF -> 0x00): an independent reference, not the code's own table."""
    from hardware.dbc import crc8_sae_j1850

    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"") == 0x00
    # the frame checksum is that CRC over the ID's two bytes (little-endian) and the first seven data bytes
    data = bytes(range(1, 9))
    assert checksum(0x123, data) == crc8_sae_j1850(bytes([0x23, 0x01, 1, 2, 3, 4, 5, 6, 7]))


def test_checksum_catches_every_single_bit_flip():
    sp = CDC.spec("BRAKE")
    good = CDC.encode("BRAKE", [0.05, 30e5, 20e5, 1.0], 7)
    for bit in range(64):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(FrameError) as e:
            CDC.check(sp.frame_id, bad)
        assert e.value.kind == "checksum"
    # the ID is covered: the same bytes under another ID fail
    with pytest.raises(FrameError):
        CDC.check(CDC.spec("POWERTRAIN").frame_id, good)


def test_frame_errors_name_the_problem():
    with pytest.raises(FrameError, match="0x7FF") as e:
        CDC.check(0x7FF, bytes(8))
    assert e.value.kind == "unknown_id"
    with pytest.raises(FrameError, match="DLC 7") as e:
        CDC.check(CDC.spec("BRAKE").frame_id, bytes(7))
    assert e.value.kind == "dlc"
    assert set(REQUIRED_INPUTS) <= set(CAR_FRAMES) | {"EHB_STATUS_FRONT", "EHB_STATUS_REAR"}


@given(st.lists(st.tuples(st.sampled_from(sorted(CDC.by_id) + [0x7FF, 0x1]), st.binary(min_size=0, max_size=8),
                          st.booleans()), min_size=1, max_size=60))
@settings(max_examples=150, deadline=None)
def test_fuzz_input_monitor_random_frames_never_crash_and_never_pass_garbage(frames):
    from hardware.runner import InputMonitor

    mon = InputMonitor(CDC, (*CAR_FRAMES, "EHB_STATUS_FRONT", "EHB_STATUS_REAR", "OPERATOR"), 0.01, 3)
    for fid, data, valid_crc in frames:
        if valid_crc and len(data) == 8 and fid in CDC.by_id:
            data = bytearray(data)
            data[7] = checksum(fid, data)
        mon.begin_cycle()
        before = {n: v.copy() for n, v in mon.values.items()}
        bad = mon.accept(can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False))
        if bad is not None:
            assert bad[0] in ("dlc", "checksum", "counter", "unknown_id") and bad[1]
            assert all(np.array_equal(before[n], mon.values[n]) for n in before)  # garbage never lands
        for v in mon.values.values():
            assert np.all(np.isfinite(v))


@given(st.lists(st.tuples(st.sampled_from(sorted(CDC.by_id) + [0x7FF]), st.integers(0, 15), st.booleans(),
                          st.sampled_from((8, 8, 8, 7))), min_size=1, max_size=80))
@settings(max_examples=100, deadline=None)
def test_a_period_of_frames_checked_in_one_call_matches_frame_by_frame(frames):
    """The runner checks a period's frames in one compiled call (in chunks beyond the table's capacity): the
    same faults in the same order and the same payloads as taking them one at a time."""
    from hardware.runner import InputMonitor

    names = (*CAR_FRAMES, "EHB_STATUS_FRONT", "EHB_STATUS_REAR", "OPERATOR")
    batch, single = (InputMonitor(CDC, names, 0.01, 3) for _ in range(2))
    msgs = []
    for k, (fid, ctr, good_crc, dlc) in enumerate(frames):
        sp = CDC.by_id.get(fid)
        data = CDC.encode(sp.name, sp.phys_min + (k % 7) / 7 * (sp.phys_max - sp.phys_min), ctr) if sp else \
            bytearray(8)
        if not good_crc:
            data[7] ^= 0x5A
        msgs.append((fid, bytes(data[:dlc]), False))
    batch.begin_cycle()
    single.begin_cycle()
    got = batch.accept_all(msgs)
    want = [bad for m in msgs if (bad := single.accept(can.Message(arbitration_id=m[0], data=m[1],
                                                                          is_extended_id=False)))]
    assert got == want
    assert batch.updated == single.updated
    for n in names:
        assert np.array_equal(batch.values[n], single.values[n]) and batch.age(n) == single.age(n)


def test_a_frame_out_of_sequence_is_faulted_and_its_payload_never_used():
    """panda's rx check: a skipped or repeated counter faults, and the last valid payload stays in use."""
    from hardware.runner import InputMonitor

    mon = InputMonitor(CDC, ("BRAKE",), 0.01, 3)
    fid = CDC.spec("BRAKE").frame_id
    frame = lambda vals, ctr: can.Message(arbitration_id=fid, data=bytes(CDC.encode("BRAKE", vals, ctr)),  # noqa: E731
                                          is_extended_id=False)
    mon.begin_cycle()
    assert mon.accept(frame([0.05, 30e5, 20e5, 1.0], 3)) is None
    kept = mon.values["BRAKE"].copy()
    assert kept[1] == pytest.approx(30e5, rel=1e-3)
    # a skip to 5, then 5 again: the monitor follows the last counter it saw (as panda's rx checks do)
    for ctr, kind in ((5, "skipped"), (5, "repeated")):
        mon.begin_cycle()
        bad = mon.accept(frame([0.08, 90e5, 60e5, 1.0], ctr))
        assert bad is not None and bad[0] == "counter" and kind in bad[1], bad
        assert np.array_equal(mon.values["BRAKE"], kept) and not mon.updated
    mon.begin_cycle()
    assert mon.accept(frame([0.08, 90e5, 60e5, 1.0], 6)) is None
    assert mon.values["BRAKE"][1] == pytest.approx(90e5, rel=1e-3) and mon.updated == {"BRAKE"}
