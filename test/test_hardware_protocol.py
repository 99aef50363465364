"""Wire protocol: CRC check value, COBS, frame round trips, payload codecs, parser resync."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mannequin.hardware import protocol as P

frames = st.builds(P.Frame, st.integers(0, 255), st.integers(0, 255), st.binary(max_size=300))


def test_crc_check_value():
    # the catalogued check value of CRC-16/CCITT-FALSE
    assert P.crc16_ccitt(b"123456789") == 0x29B1


def test_worked_examples_in_the_spec():
    # the bytes printed in the protocol docstring, for firmware writers to test against
    assert P.encode_frame(P.Frame(1, P.Cmd.GET_VERSION)) == bytes.fromhex("03 01 01 01 03 44 c5 00")
    wire = P.encode_frame(P.Frame(7, P.Cmd.SET_TARGETS, P.encode_targets([2], [12500], [30000])))
    assert wire == bytes.fromhex("04 07 02 0a 05 01 02 d4 30 01 03 30 75 01 03 de 98 00")
    assert P.crc16_ccitt(bytes([1, 1, 0, 0])) == 0xC544


def test_crc_detects_every_single_bit_flip():
    body = bytes(range(40))
    ref = P.crc16_ccitt(body)
    for i in range(len(body)):
        for bit in range(8):
            flipped = bytearray(body)
            flipped[i] ^= 1 << bit
            assert P.crc16_ccitt(bytes(flipped)) != ref


@given(st.binary(max_size=1200))
def test_cobs_round_trip_and_no_zeros(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + len(data) // 254 + 1
    assert P.cobs_decode(enc) == data


def test_cobs_known_vectors():
    # Cheshire & Baker / Wikipedia examples; a final run of 254 non-zero bytes ends in a 0x01 block
    run = bytes(range(1, 255))
    vectors = [
        (b"", "01"),
        (b"\x00", "01 01"),
        (b"\x00\x00", "01 01 01"),
        (b"\x11\x22\x00\x33", "03 11 22 02 33"),
        (b"\x11\x00\x00\x00", "02 11 01 01 01"),
        (run, "ff" + run.hex() + "01"),
        (b"\x00" + run, "01 ff" + run.hex() + "01"),
        (run + b"\x00", "ff" + run.hex() + "01 01"),
        (bytes(range(1, 256)), "ff" + run.hex() + "02 ff"),
    ]
    for data, wire in vectors:
        assert P.cobs_encode(data) == bytes.fromhex(wire), data
        assert P.cobs_decode(bytes.fromhex(wire)) == data


@pytest.mark.parametrize("bad", ["00", "03 11", "02 00", "03 11 00 22"])
def test_cobs_decode_rejects_malformed_blocks(bad):
    with pytest.raises(P.ProtocolError) as info:
        P.cobs_decode(bytes.fromhex(bad))
    assert info.value.reason == "cobs"


@given(frames)
def test_frame_round_trip(frame):
    wire = P.encode_frame(frame)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    assert P.StreamParser().feed(wire) == [frame]


@given(st.lists(frames, max_size=8), st.integers(1, 17))
def test_parser_handles_any_chunking(fs, chunk):
    wire = b"".join(P.encode_frame(f) for f in fs)
    parser = P.StreamParser()
    out = []
    for i in range(0, len(wire), chunk):
        out += parser.feed(wire[i : i + chunk])
    assert out == fs


@settings(max_examples=300)
@given(st.binary(max_size=3000), frames)
def test_random_bytes_never_crash_and_parser_resyncs(garbage, frame):
    parser = P.StreamParser()
    parser.feed(garbage)  # must not raise, whatever it is
    # one delimiter ends any partial garbage frame; the next good frame decodes exactly
    got = parser.feed(b"\x00" + P.encode_frame(frame))
    assert got[-1] == frame


def test_corrupted_frame_dropped_then_next_frame_decoded():
    a, b = P.Frame(1, 2, b"hello"), P.Frame(2, 3, b"world")
    wa = bytearray(P.encode_frame(a))
    wa[3] ^= 0x10
    parser = P.StreamParser()
    assert parser.feed(bytes(wa) + P.encode_frame(b)) == [b]
    assert parser.error_count == 1 and set(parser.errors) <= {"crc", "cobs", "length", "short"}


def test_overlong_garbage_is_bounded_and_recovers():
    parser = P.StreamParser()
    parser.feed(b"\x01" * (3 * P.MAX_ENCODED))
    assert len(parser.buffer) <= P.MAX_ENCODED
    assert parser.errors.get("overflow") == 1
    f = P.Frame(9, 9, b"x")
    assert parser.feed(b"\x00" + P.encode_frame(f)) == [f]


def test_encode_frame_rejects_bad_fields():
    with pytest.raises(ValueError, match="seq"):
        P.encode_frame(P.Frame(256, 1))
    with pytest.raises(ValueError, match="cmd"):
        P.encode_frame(P.Frame(0, -1))
    with pytest.raises(ValueError, match="MAX_PAYLOAD"):
        P.encode_frame(P.Frame(0, 1, bytes(P.MAX_PAYLOAD + 1)))


def test_length_field_mismatch_is_rejected():
    body = bytes([1, 2, 5, 0]) + b"abc"  # claims 5 payload bytes, carries 3
    import struct

    body += struct.pack("<H", P.crc16_ccitt(body))
    with pytest.raises(P.ProtocolError, match="length") as info:
        P.decode_body(P.cobs_encode(body))
    assert info.value.reason == "length"


@given(
    st.lists(
        st.tuples(st.integers(0, 255), st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1)), max_size=40
    )
)
def test_targets_round_trip(rows):
    ch, tg, fl = (np.array(c, dtype=np.int64) for c in zip(*rows)) if rows else (np.zeros(0, int),) * 3
    dch, dtg, dfl = P.decode_targets(P.encode_targets(ch, tg, fl))
    np.testing.assert_array_equal(dch, ch)
    np.testing.assert_array_equal(dtg, tg)
    np.testing.assert_array_equal(dfl, fl)


def test_state_and_pressure_round_trip():
    rng = np.random.default_rng(0)
    pos, tg, ld = (rng.integers(-(10**6), 10**6, 16) for _ in range(3))
    fl = rng.integers(0, 64, 16)
    s = P.decode_state(P.encode_state(123456, pos, tg, ld, fl))
    assert s.uptime_ms == 123456
    for a, b in ((s.position_um, pos), (s.target_um, tg), (s.load_mn, ld), (s.flags, fl)):
        np.testing.assert_array_equal(a, b)
    p, sp = rng.integers(-80000, 1, 54), rng.integers(-80000, 1, 54)
    v, f = rng.integers(0, 3, 54), rng.integers(0, 4, 54)
    ps = P.decode_pressures(P.encode_pressures(7, 600000, -80000, p, sp, v, f))
    assert (ps.uptime_ms, ps.supply_pa, ps.vacuum_line_pa) == (7, 600000, -80000)
    np.testing.assert_array_equal(ps.pressure_pa, p)
    np.testing.assert_array_equal(ps.valve, v)


def test_small_payload_codecs_round_trip():
    v = P.Version(1, 2, 3, int(P.BoardType.STEPPER), 2, P.PROTOCOL_VERSION)
    assert P.decode_version(P.encode_version(v)) == v
    assert P.decode_supply(P.encode_supply(800000, -80000)) == (800000, -80000)
    assert P.decode_u32(P.encode_u32(2**32 - 1)) == 2**32 - 1
    assert P.decode_error(P.encode_error(P.Cmd.HOME, P.ErrorCode.NOT_HOMED)) == (4, 5)
    ch, val = P.decode_channel_values(P.encode_channel_values([0, 53], [-80000, 0], wide=True), wide=True)
    assert ch.tolist() == [0, 53] and val.tolist() == [-80000, 0]
    mask = P.mask_from_channels([0, 3, 5])
    assert mask == 0b101001
    assert P.channels_from_mask(mask, 16).tolist() == [0, 3, 5]
    assert P.channels_from_mask(0, 4).tolist() == [0, 1, 2, 3]


def test_payload_codecs_reject_bad_input():
    with pytest.raises(ValueError, match="lengths differ"):
        P.encode_targets([0, 1], [0], [0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        P.encode_targets([0], [np.nan], [0])
    with pytest.raises(ValueError, match="int32"):
        P.encode_targets([0], [2**31], [0])
    with pytest.raises(ValueError, match="255 channels"):
        P.encode_targets(np.zeros(256), np.zeros(256), np.zeros(256))
    with pytest.raises(P.ProtocolError, match="SET_TARGETS"):
        P.decode_targets(bytes([2]) + bytes(9))
    with pytest.raises(P.ProtocolError, match="READ_STATE"):
        P.decode_state(bytes(5) + bytes(3))
    with pytest.raises(ValueError, match="u32"):
        P.encode_u32(-1)
