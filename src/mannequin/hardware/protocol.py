"""Wire protocol between the robot PC (host) and its controller boards.

This docstring is the specification a firmware writer implements. Everything in it
is a project assumption (the paper gives no protocol); version ``PROTOCOL_VERSION``.

Physical layer
--------------
One serial port (USB CDC or UART) per board, 8N1, baud rate per board in
``config/hardware.yaml`` (default 115200). The host is the only master: every frame
the host sends is a *request*; the board answers each valid request with exactly one
*reply* (or none, when the request is not valid: see "Errors"). Boards never send
unsolicited frames.

Framing (COBS, 0x00-delimited)
------------------------------
On the wire a frame is ``COBS(body) + b"\\x00"``. COBS (Consistent Overhead Byte
Stuffing, Cheshire & Baker 1999) removes every 0x00 from ``body``, so 0x00 only ever
marks the end of a frame; a receiver that lost sync drops bytes up to the next 0x00 and
is back in step on the following frame. ``body`` (before stuffing) is, little-endian::

    offset size  field
    0      1     seq        sequence number 0..255, chosen by the host
    1      1     cmd        command code (request) / reply code (see below)
    2      2     length     payload length n in bytes, u16, n <= MAX_PAYLOAD (1024)
    4      n     payload    command specific, see "Commands"
    4+n    2     crc        CRC-16/CCITT-FALSE over bytes 0 .. 4+n-1, u16
                            (poly 0x1021, init 0xFFFF, no reflection, xorout 0;
                            check value crc(b"123456789") = 0x29B1)

A receiver discards a frame whose COBS decoding fails, whose body is shorter than 6
bytes, whose ``length`` disagrees with the body size, or whose CRC does not match.
Encoded frames longer than ``MAX_ENCODED`` bytes are discarded unread.

Sequence numbers and retries
----------------------------
The host increments ``seq`` (mod 256) for every new request and reuses the same
``seq`` when it retries a request after a timeout. The board echoes ``seq`` in the
reply. The board remembers its last reply; when a request arrives with the same
``seq`` and ``cmd`` as the previous one it re-sends that reply without executing the
command again (so a retried HOME or SET_TARGETS is not executed twice). The host
ignores replies whose ``seq`` is not the one it waits for (late replies to earlier,
timed-out requests).

Replies
-------
Success: ``cmd | 0x80`` with the command's reply payload. Error: ``cmd = 0xFF`` with
payload ``[request_cmd u8, error_code u8]`` (codes in ``ErrorCode``). A board sends no
reply to a frame it discarded for framing/CRC reasons (the host times out and retries).

Units on the wire
-----------------
Positions: int32 micrometres (um). Forces: int32 millinewtons (mN). Pressures: int32
pascals gauge (Pa; negative = vacuum). Times: uint32 milliseconds. Channels: u8 index
into the board's channel list (layout in ``config/hardware.yaml``).

Commands (request payload -> reply payload)
-------------------------------------------
0x01 GET_VERSION  ``-`` -> ``major u8, minor u8, patch u8, board_type u8,
                  n_channels u8, protocol u8``. board_type: 1 actuator, 2 stepper,
                  3 pneumatic. Used by the host as "ping" and to check the layout.
0x02 SET_TARGETS  ``count u8, count x (channel u8, target_um i32, force_limit_mN i32)``
                  -> ``-``. Motion boards only. Starts motion toward each target with
                  the board's speed/acceleration limits; the channel stalls (flag
                  STALL, motion stops) when its load exceeds ``force_limit_mN``.
                  Out-of-range target or limit -> error OUT_OF_RANGE, nothing moves.
0x03 READ_STATE   ``-`` -> ``uptime_ms u32, count u8, count x (position_um i32,
                  target_um i32, load_mN i32, flags u8)``. Motion boards only.
                  Flags: bit0 AT_MIN, bit1 AT_MAX (limit switches / stroke ends),
                  bit2 STALL, bit3 MOVING, bit4 HOMED, bit5 FAULT (channel fault).
0x04 HOME         ``channel_mask u32`` (bit i = channel i; 0 = all) -> ``-``.
                  Steppers drive to the AT_MIN switch and zero the step counter;
                  actuators (absolute potentiometers) drive to 0. Clears STALL.
0x05 STOP         ``-`` -> ``-``. Motion boards: decelerate and hold (target :=
                  position). Pneumatic board: pump off, every bar vented to 0 Pa.
0x06 SET_VALVES   ``count u8, count x (channel u8, state u8)`` -> ``-``. Pneumatic.
                  state 0 HOLD (closed), 1 VACUUM (open to the regulator line), 2 VENT
                  (open to atmosphere). Puts those bars in manual mode.
0x07 SET_PRESSURE ``count u8, count x (channel u8, setpoint_pa i32)`` -> ``-``.
                  Pneumatic. Bars go to closed-loop mode: the firmware switches the
                  bar's valve between VACUUM / VENT / HOLD to keep the pressure within
                  its band of the setpoint. setpoint in [-80000, 0] Pa.
0x08 SET_SUPPLY   ``pump_pa i32, regulator_pa i32`` -> ``-``. Pneumatic. Pump outlet
                  setpoint in [0, 800000] Pa; regulator (vacuum line) setpoint in
                  [-80000, 0] Pa.
0x09 READ_PRESSURES ``-`` -> ``uptime_ms u32, supply_pa i32, vacuum_line_pa i32,
                  count u8, count x (pressure_pa i32, setpoint_pa i32, valve u8,
                  flags u8)``. Pneumatic. flags bit0 AUTO (closed loop), bit1 IN_BAND.
0x0A SET_WATCHDOG ``timeout_ms u32`` (0 = off) -> ``-``. If no valid request arrives
                  for ``timeout_ms`` the board executes STOP by itself (PC crash, cable).

Errors (``ErrorCode``)
----------------------
1 UNKNOWN_COMMAND, 2 BAD_LENGTH (payload size wrong for the command), 3 BAD_CHANNEL,
4 OUT_OF_RANGE (a value beyond a limit; the whole request is refused), 5 NOT_HOMED
(SET_TARGETS on a stepper before HOME), 6 UNSUPPORTED (command not for this board
type), 7 FAULT (board-level hardware fault).

Worked examples (hex, as on the wire)
-------------------------------------
GET_VERSION, seq 1: body ``01 01 00 00`` + crc ``44 c5`` (0xC544 little-endian) ->
COBS ``03 01 01 01 03 44 c5`` + delimiter ``00``.
SET_TARGETS, seq 7, channel 2 to 12.5 mm with a 30 N limit: payload
``01 | 02 d4 30 00 00 30 75 00 00`` ->
wire ``04 07 02 0a 05 01 02 d4 30 01 03 30 75 01 03 de 98 00``.
(test_hardware_protocol.py checks these bytes.)

This module is pure: encode/decode functions and a streaming parser, no I/O.
"""

from __future__ import annotations

import binascii
import enum
import struct
from dataclasses import dataclass, field

import numpy as np
from cobs import cobs as _cobs

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 1024
_HEADER = struct.Struct("<BBH")
MIN_BODY = _HEADER.size + 2
# COBS adds at most one byte per 254 plus one; +1 for the delimiter.
MAX_ENCODED = MIN_BODY + MAX_PAYLOAD + (MIN_BODY + MAX_PAYLOAD) // 254 + 2
REPLY_BIT = 0x80
ERROR_REPLY = 0xFF


class Cmd(enum.IntEnum):
    """Request command codes."""

    GET_VERSION = 0x01
    SET_TARGETS = 0x02
    READ_STATE = 0x03
    HOME = 0x04
    STOP = 0x05
    SET_VALVES = 0x06
    SET_PRESSURE = 0x07
    SET_SUPPLY = 0x08
    READ_PRESSURES = 0x09
    SET_WATCHDOG = 0x0A


class ErrorCode(enum.IntEnum):
    """Error codes carried by an ``ERROR_REPLY`` frame."""

    UNKNOWN_COMMAND = 1
    BAD_LENGTH = 2
    BAD_CHANNEL = 3
    OUT_OF_RANGE = 4
    NOT_HOMED = 5
    UNSUPPORTED = 6
    FAULT = 7


class BoardType(enum.IntEnum):
    ACTUATOR = 1
    STEPPER = 2
    PNEUMATIC = 3


class Flag(enum.IntFlag):
    """Per-channel flags of READ_STATE."""

    AT_MIN = 1
    AT_MAX = 2
    STALL = 4
    MOVING = 8
    HOMED = 16
    FAULT = 32


class Valve(enum.IntEnum):
    HOLD = 0
    VACUUM = 1
    VENT = 2


class PFlag(enum.IntFlag):
    """Per-bar flags of READ_PRESSURES."""

    AUTO = 1
    IN_BAND = 2


class ProtocolError(ValueError):
    """A frame or payload that does not follow the specification; ``reason`` is a short key
    (``cobs``, ``short``, ``length``, ``crc``, ``payload``) for counting errors by kind."""

    def __init__(self, message: str, reason: str = "payload"):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    """One decoded frame: ``seq`` 0..255, ``cmd`` 0..255, ``payload`` bytes."""

    seq: int
    cmd: int
    payload: bytes = b""

    @property
    def is_reply(self) -> bool:
        return self.cmd >= REPLY_BIT

    @property
    def is_error(self) -> bool:
        return self.cmd == ERROR_REPLY


# --------------------------------------------------------------------------- CRC
def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF); crc(b"123456789") = 0x29B1."""
    return binascii.crc_hqx(data, crc)


# -------------------------------------------------------------------------- COBS
def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data``: the result contains no 0x00 byte and is <= len+len/254+1 long.

    A final run of non-zero bytes whose length is a multiple of 254 is closed by a 0x01
    code byte (an empty block, as in Cheshire & Baker's reference encoder);
    ``cobs.cobs.encode`` ends such data without it. Both forms decode to the same bytes; the 0x01 keeps one canonical
    encoding on the wire.
    """
    out = _cobs.encode(data)
    tail = len(data) - (data.rfind(b"\x00") + 1)
    if tail and tail % 254 == 0:
        out += b"\x01"
    return out


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises ProtocolError on a malformed block."""
    try:
        return _cobs.decode(data)
    except _cobs.DecodeError as exc:
        raise ProtocolError(f"COBS: {exc}", "cobs") from None


# ------------------------------------------------------------------------ frames
def encode_frame(frame: Frame) -> bytes:
    """Wire bytes of ``frame``: COBS(seq, cmd, len, payload, crc) + 0x00."""
    if not 0 <= frame.seq <= 255:
        raise ValueError(f"seq must be in 0..255, got {frame.seq}")
    if not 0 <= frame.cmd <= 255:
        raise ValueError(f"cmd must be in 0..255, got {frame.cmd}")
    if len(frame.payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(frame.payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    body = _HEADER.pack(frame.seq, frame.cmd, len(frame.payload)) + bytes(frame.payload)
    body += struct.pack("<H", crc16_ccitt(body))
    return cobs_encode(body) + b"\x00"


def decode_body(encoded: bytes) -> Frame:
    """Decode one COBS chunk (without the 0x00 delimiter) into a Frame; ProtocolError if invalid."""
    body = cobs_decode(encoded)
    if len(body) < MIN_BODY:
        raise ProtocolError(f"frame body of {len(body)} bytes is shorter than {MIN_BODY}", "short")
    seq, cmd, length = _HEADER.unpack_from(body)
    if length != len(body) - MIN_BODY:
        raise ProtocolError(f"length field {length} != payload size {len(body) - MIN_BODY}", "length")
    (crc,) = struct.unpack_from("<H", body, len(body) - 2)
    if crc != crc16_ccitt(body[:-2]):
        raise ProtocolError("CRC mismatch", "crc")
    return Frame(seq, cmd, bytes(body[_HEADER.size : -2]))


@dataclass
class StreamParser:
    """Incremental receiver: ``feed(bytes) -> list[Frame]``; resynchronises on 0x00.

    Invalid chunks are counted in ``errors`` (by reason) and dropped; a chunk that grows
    beyond ``MAX_ENCODED`` bytes without a delimiter is dropped up to the next 0x00.
    """

    buffer: bytearray = field(default_factory=bytearray)
    errors: dict = field(default_factory=dict)
    frames_ok: int = 0
    _overflow: bool = False

    def _error(self, reason: str) -> None:
        self.errors[reason] = self.errors.get(reason, 0) + 1

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())

    def feed(self, data: bytes) -> list[Frame]:
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                if not self._overflow:
                    self.buffer += data[start:]
                    if len(self.buffer) > MAX_ENCODED:
                        self._error("overflow")
                        self.buffer.clear()
                        self._overflow = True
                return frames
            chunk = bytes(self.buffer) + data[start:end]
            overflow = self._overflow or len(chunk) > MAX_ENCODED
            self.buffer.clear()
            start = end + 1
            if overflow:
                if not self._overflow:
                    self._error("overflow")
                self._overflow = False
                continue
            if not chunk:
                continue  # empty chunk: idle delimiter, allowed as a sync byte
            try:
                frames.append(decode_body(chunk))
                self.frames_ok += 1
            except ProtocolError as exc:
                self._error(exc.reason)

    def reset(self) -> None:
        self.buffer.clear()
        self._overflow = False


# -------------------------------------------------------------- payload codecs
_TARGET = struct.Struct("<Bii")
_STATE_HEAD = struct.Struct("<IB")
_STATE_ITEM = struct.Struct("<iiiB")
_PRESS_HEAD = struct.Struct("<IiiB")
_PRESS_ITEM = struct.Struct("<iiBB")
_VERSION = struct.Struct("<BBBBBB")
_CH_U8 = struct.Struct("<BB")
_CH_I32 = struct.Struct("<Bi")


def _check_count(n: int) -> None:
    if not 0 <= n <= 255:
        raise ValueError(f"at most 255 channels per frame, got {n}")


def _as_int_array(values, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if arr.size and not np.all(np.isfinite(arr.astype(float))):
        raise ValueError(f"{name} contains non-finite values")
    return np.rint(arr).astype(np.int64)


def _check_i32(arr: np.ndarray, name: str) -> None:
    if arr.size and (arr.min() < -(2**31) or arr.max() >= 2**31):
        raise ValueError(f"{name} does not fit in int32")


def _need(payload: bytes, size: int, what: str) -> None:
    if len(payload) != size:
        raise ProtocolError(f"{what}: payload of {len(payload)} bytes, expected {size}")


def encode_targets(channels, target_um, force_limit_mn) -> bytes:
    """SET_TARGETS payload from channel indices, targets [um] and force limits [mN]."""
    ch = _as_int_array(channels, "channels")
    tg = _as_int_array(target_um, "target_um")
    fl = _as_int_array(force_limit_mn, "force_limit_mn")
    if not (ch.shape == tg.shape == fl.shape):
        raise ValueError(f"channels, target_um, force_limit_mn lengths differ: {ch.size}, {tg.size}, {fl.size}")
    _check_count(ch.size)
    if ch.size and (ch.min() < 0 or ch.max() > 255):
        raise ValueError("channel index out of 0..255")
    _check_i32(tg, "target_um")
    _check_i32(fl, "force_limit_mn")
    return bytes([ch.size]) + b"".join(_TARGET.pack(int(c), int(t), int(f)) for c, t, f in zip(ch, tg, fl))


def decode_targets(payload: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_targets`: (channels, target_um, force_limit_mn) int arrays."""
    if not payload:
        raise ProtocolError("SET_TARGETS: empty payload")
    n = payload[0]
    _need(payload, 1 + n * _TARGET.size, "SET_TARGETS")
    rows = np.array(list(_TARGET.iter_unpack(payload[1:])), dtype=np.int64).reshape(n, 3)
    return rows[:, 0], rows[:, 1], rows[:, 2]


@dataclass(frozen=True)
class MotionState:
    """Decoded READ_STATE reply: arrays per channel (um, um, mN, flag bits)."""

    uptime_ms: int
    position_um: np.ndarray
    target_um: np.ndarray
    load_mn: np.ndarray
    flags: np.ndarray


def encode_state(uptime_ms: int, position_um, target_um, load_mn, flags) -> bytes:
    pos = _as_int_array(position_um, "position_um")
    tg = _as_int_array(target_um, "target_um")
    ld = _as_int_array(load_mn, "load_mn")
    fl = _as_int_array(flags, "flags")
    _check_count(pos.size)
    for a, nm in ((pos, "position_um"), (tg, "target_um"), (ld, "load_mn")):
        _check_i32(a, nm)
    head = _STATE_HEAD.pack(int(uptime_ms) & 0xFFFFFFFF, pos.size)
    return head + b"".join(
        _STATE_ITEM.pack(int(p), int(t), int(lo), int(f) & 0xFF) for p, t, lo, f in zip(pos, tg, ld, fl)
    )


def decode_state(payload: bytes) -> MotionState:
    if len(payload) < _STATE_HEAD.size:
        raise ProtocolError("READ_STATE reply: payload too short")
    up, n = _STATE_HEAD.unpack_from(payload)
    _need(payload, _STATE_HEAD.size + n * _STATE_ITEM.size, "READ_STATE reply")
    rows = np.array(list(_STATE_ITEM.iter_unpack(payload[_STATE_HEAD.size :])), dtype=np.int64).reshape(n, 4)
    return MotionState(up, rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3])


@dataclass(frozen=True)
class PressureState:
    """Decoded READ_PRESSURES reply (Pa gauge, valve states, flag bits)."""

    uptime_ms: int
    supply_pa: int
    vacuum_line_pa: int
    pressure_pa: np.ndarray
    setpoint_pa: np.ndarray
    valve: np.ndarray
    flags: np.ndarray


def encode_pressures(
    uptime_ms: int, supply_pa: int, vacuum_line_pa: int, pressure_pa, setpoint_pa, valve, flags
) -> bytes:
    p = _as_int_array(pressure_pa, "pressure_pa")
    s = _as_int_array(setpoint_pa, "setpoint_pa")
    v = _as_int_array(valve, "valve")
    f = _as_int_array(flags, "flags")
    _check_count(p.size)
    head = _PRESS_HEAD.pack(int(uptime_ms) & 0xFFFFFFFF, int(supply_pa), int(vacuum_line_pa), p.size)
    return head + b"".join(
        _PRESS_ITEM.pack(int(a), int(b), int(c) & 0xFF, int(d) & 0xFF) for a, b, c, d in zip(p, s, v, f)
    )


def decode_pressures(payload: bytes) -> PressureState:
    if len(payload) < _PRESS_HEAD.size:
        raise ProtocolError("READ_PRESSURES reply: payload too short")
    up, sup, vac, n = _PRESS_HEAD.unpack_from(payload)
    _need(payload, _PRESS_HEAD.size + n * _PRESS_ITEM.size, "READ_PRESSURES reply")
    rows = np.array(list(_PRESS_ITEM.iter_unpack(payload[_PRESS_HEAD.size :])), dtype=np.int64).reshape(n, 4)
    return PressureState(up, sup, vac, rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3])


def encode_channel_values(channels, values, *, wide: bool) -> bytes:
    """SET_VALVES (``wide=False``: u8 states) or SET_PRESSURE (``wide=True``: i32 Pa) payload."""
    ch = _as_int_array(channels, "channels")
    va = _as_int_array(values, "values")
    if ch.shape != va.shape:
        raise ValueError(f"channels and values lengths differ: {ch.size} vs {va.size}")
    _check_count(ch.size)
    if ch.size and (ch.min() < 0 or ch.max() > 255):
        raise ValueError("channel index out of 0..255")
    if wide:
        _check_i32(va, "values")
        item = _CH_I32
    else:
        if va.size and (va.min() < 0 or va.max() > 255):
            raise ValueError("valve states must be in 0..255")
        item = _CH_U8
    return bytes([ch.size]) + b"".join(item.pack(int(c), int(v)) for c, v in zip(ch, va))


def decode_channel_values(payload: bytes, *, wide: bool) -> tuple[np.ndarray, np.ndarray]:
    item = _CH_I32 if wide else _CH_U8
    if not payload:
        raise ProtocolError("channel list: empty payload")
    n = payload[0]
    _need(payload, 1 + n * item.size, "channel list")
    rows = np.array(list(item.iter_unpack(payload[1:])), dtype=np.int64).reshape(n, 2)
    return rows[:, 0], rows[:, 1]


def encode_supply(pump_pa: int, regulator_pa: int) -> bytes:
    return struct.pack("<ii", int(pump_pa), int(regulator_pa))


def decode_supply(payload: bytes) -> tuple[int, int]:
    _need(payload, 8, "SET_SUPPLY")
    return struct.unpack("<ii", payload)


def encode_u32(value: int) -> bytes:
    """HOME channel mask / SET_WATCHDOG timeout payload."""
    if not 0 <= int(value) < 2**32:
        raise ValueError(f"u32 value out of range: {value}")
    return struct.pack("<I", int(value))


def decode_u32(payload: bytes) -> int:
    _need(payload, 4, "u32 payload")
    return struct.unpack("<I", payload)[0]


@dataclass(frozen=True)
class Version:
    major: int
    minor: int
    patch: int
    board_type: int
    n_channels: int
    protocol: int


def encode_version(v: Version) -> bytes:
    return _VERSION.pack(v.major, v.minor, v.patch, v.board_type, v.n_channels, v.protocol)


def decode_version(payload: bytes) -> Version:
    _need(payload, _VERSION.size, "GET_VERSION reply")
    return Version(*_VERSION.unpack(payload))


def encode_error(request_cmd: int, code: int) -> bytes:
    return bytes([request_cmd & 0xFF, int(code) & 0xFF])


def decode_error(payload: bytes) -> tuple[int, int]:
    _need(payload, 2, "ERROR reply")
    return payload[0], payload[1]


def error_name(code: int) -> str:
    try:
        return ErrorCode(code).name
    except ValueError:
        return f"ERROR_{code}"


def mask_from_channels(channels) -> int:
    """HOME channel mask: bit i set for each channel i (0..31)."""
    ch = _as_int_array(channels, "channels")
    if ch.size and (ch.min() < 0 or ch.max() > 31):
        raise ValueError("HOME mask supports channels 0..31")
    return int(np.bitwise_or.reduce(np.left_shift(1, ch))) if ch.size else 0


def channels_from_mask(mask: int, n_channels: int) -> np.ndarray:
    """Channels selected by a HOME mask (0 = all ``n_channels``)."""
    if mask == 0:
        return np.arange(n_channels)
    idx = np.arange(min(n_channels, 32))
    return idx[(mask >> idx) & 1 == 1]
