"""pyserial clients of the controller boards (no ROS): request/response, limits, health.

``SerialLink`` carries requests over one port: sequence numbers, a reply timeout, retries
with the same ``seq`` (the firmware de-duplicates), and after a disconnect a reconnect
with exponential backoff ``b_k = min(b_0 2^k, b_max)``. Board clients on top:

* :class:`ActuatorBoard` / :class:`StepperBoard` (``MotionBoard``): targets in metres,
  validated against the stroke / platform range and thrust limits *before* encoding;
  ``read_state()`` -> :class:`MotionReading` in SI units, stuck-channel detection.
* :class:`PneumaticBoard`: bar setpoints validated in [-80 kPa, 0], pump <= 0.8 MPa.

Every client reports :class:`Health` (diagnostic level OK/WARN/ERROR/STALE + message +
key values) for ``/diagnostics``. Levels: ERROR = disconnected, ``fault_after_misses``
consecutive requests without a reply after their retries, a rejected request, a stalled or
stuck channel; WARN = retries / CRC errors / slow replies
within the health window; OK otherwise.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import serial

from . import protocol as P
from .reply_timeout import ReplyTimeout

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def percentile_of_sorted(values: list, q: float) -> float:
    """The q-th percentile of ascending ``values`` with linear interpolation between the
    closest ranks (numpy's default method)."""
    pos = (len(values) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(values) - 1)
    return float(values[lo] + (values[hi] - values[lo]) * (pos - lo))


class DeviceError(RuntimeError):
    """A request that did not get a valid reply."""


class DeviceDisconnected(DeviceError):
    """The port is not open (unplugged); a reconnect is pending."""


class DeviceTimeout(DeviceError):
    """No valid reply after all retries."""


class DeviceRejected(DeviceError):
    """The board answered with an error reply."""

    def __init__(self, cmd: int, code: int):
        super().__init__(f"board rejected {_cmd_name(cmd)}: {P.error_name(code)}")
        self.cmd, self.code = cmd, code


class LimitError(ValueError):
    """A command beyond a hardware limit; nothing was sent."""


def _cmd_name(cmd: int) -> str:
    try:
        return P.Cmd(cmd).name
    except ValueError:
        return f"0x{cmd:02x}"


@dataclass
class Health:
    """Diagnostic summary: ``level`` in {OK, WARN, ERROR, STALE}, a message, key/values."""

    level: int
    message: str
    values: dict = field(default_factory=dict)

    @property
    def level_name(self) -> str:
        return LEVEL_NAMES[self.level]


def worst(healths) -> Health:
    """The most severe of several Health records (first one on ties), messages joined."""
    healths = list(healths)
    if not healths:
        return Health(STALE, "no boards")
    lvl = max(h.level for h in healths)
    msgs = [h.message for h in healths if h.level == lvl]
    return Health(lvl, "; ".join(dict.fromkeys(msgs)))


class SerialLink:
    """Request/response over one serial port with retries and reconnect backoff.

    Each attempt waits ``reply_timeout.seconds`` for its reply: ``timeout_s`` until replies
    have been timed, then the smoothed latency plus four deviations, doubled after an attempt
    that expired until the next reply (``reply_timeout``, RFC 6298), at least ``timeout_s``
    and at most ``timeout_max_s`` (None: ``timeout_s``, a fixed timeout).

    Thread-safe: one request at a time (a lock). ``clock`` is injectable for tests.
    """

    def __init__(
        self,
        device: str,
        baud: int = 115200,
        timeout_s: float = 0.05,
        retries: int = 2,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 2.0,
        slow_reply_warn_s: float = 0.02,
        health_window_s: float = 2.0,
        fault_after_misses: int = 1,
        timeout_max_s: float | None = None,
        clock=time.monotonic,
    ):
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        ceiling = timeout_s if timeout_max_s is None else timeout_max_s
        if not ceiling >= timeout_s:
            raise ValueError(f"timeout_max_s must be >= timeout_s ({timeout_s}), got {timeout_max_s}")
        self.reply_timeout = ReplyTimeout(float(timeout_s), float(ceiling))
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if not 0 < backoff_initial_s <= backoff_max_s:
            raise ValueError("need 0 < backoff_initial_s <= backoff_max_s")
        if int(fault_after_misses) < 1:
            raise ValueError(f"fault_after_misses must be >= 1, got {fault_after_misses}")
        self.fault_after_misses = int(fault_after_misses)
        self.misses_in_row = 0  # consecutive requests without a valid reply (after their retries)
        self.device, self.baud = device, int(baud)
        self.timeout_s, self.retries = float(timeout_s), int(retries)
        self.backoff_initial_s, self.backoff_max_s = float(backoff_initial_s), float(backoff_max_s)
        self.slow_reply_warn_s, self.health_window_s = float(slow_reply_warn_s), float(health_window_s)
        self.clock = clock
        self.port: serial.Serial | None = None
        self.parser = P.StreamParser()
        self.seq = 0
        self.lock = threading.RLock()
        self.backoff_s = self.backoff_initial_s
        self.next_attempt = 0.0
        self.last_error = ""
        self.last_ok = None
        self.failures_in_row = 0
        self.reconnects = 0
        # (time, kind) kind in retry/crc/slow/timeout/rejected, and reply latencies [s]: appended
        # by the requesting thread, read by health() from others (diagnostics, goal checks), so
        # both go through _stats_lock (never the request lock: health must not wait for a reply)
        self._stats_lock = threading.Lock()
        self.events: deque = deque(maxlen=512)
        self.latency = deque(maxlen=256)
        self.requests = 0
        self.last_failed = False  # the latest request got no valid reply
        self.on_connect = None  # callable(link) run after every (re)open; may raise DeviceError

    # ------------------------------------------------------------ connection
    @property
    def connected(self) -> bool:
        return self.port is not None

    def open(self) -> None:
        """Open the port now (ignores backoff); raises DeviceDisconnected on failure."""
        with self.lock:
            self._close_port()
            try:
                # generous write timeout: pyserial raises it after a completed write when the
                # thread was merely descheduled; a vanished device fails the write at once anyway
                self.port = serial.Serial(
                    self.device,
                    self.baud,
                    timeout=self.timeout_s,
                    write_timeout=max(1.0, 10 * self.timeout_s),
                    exclusive=True,
                )
                self.port.reset_input_buffer()
            except (serial.SerialException, OSError, ValueError) as exc:
                self._disconnected(f"cannot open {self.device}: {exc}")
                raise DeviceDisconnected(self.last_error) from exc
            self.parser.reset()
            if self.on_connect is not None:
                try:
                    self.on_connect(self)
                except DeviceError as exc:
                    self._disconnected(f"handshake with {self.device} failed: {exc}")
                    raise DeviceDisconnected(self.last_error) from exc
            self.backoff_s = self.backoff_initial_s
            self.failures_in_row = 0
            self.last_error = ""

    def ensure_open(self) -> bool:
        """Reconnect if closed and the backoff has elapsed; True when the port is open."""
        if self.port is not None:
            return True
        if self.clock() < self.next_attempt:
            return False
        try:
            self.open()
            self.reconnects += 1
            return True
        except DeviceDisconnected:
            return False

    def close(self) -> None:
        with self.lock:
            self._close_port()
            self.next_attempt = 0.0

    def _close_port(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except Exception:  # closing a vanished device may fail; it is closed either way
                pass
        self.port = None

    def _disconnected(self, reason: str) -> None:
        self._close_port()
        self.last_error = reason
        self.failures_in_row += 1
        self.next_attempt = self.clock() + self.backoff_s
        self.backoff_s = min(2.0 * self.backoff_s, self.backoff_max_s)

    # --------------------------------------------------------------- request
    def request(self, cmd: int, payload: bytes = b"", retries: int | None = None) -> P.Frame:
        """Send one request and return its reply; retries on timeout with the same seq.

        Raises DeviceDisconnected (port closed / lost), DeviceTimeout, DeviceRejected.
        """
        with self.lock:
            if self.port is None:
                raise DeviceDisconnected(self.last_error or f"{self.device} not open")
            self.seq = (self.seq + 1) & 0xFF
            wire = P.encode_frame(P.Frame(self.seq, int(cmd), payload))
            attempts = 1 + (self.retries if retries is None else retries)
            t_start = self.clock()
            self.requests += 1
            for attempt in range(attempts):
                if attempt:
                    self._event("retry")
                try:
                    self.port.write(wire)
                    reply = self._await(self.seq)
                except serial.SerialTimeoutException:
                    reply = None  # the same seq is retried; the firmware de-duplicates
                except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                    # TypeError/AttributeError: pyserial internals after the fd vanished
                    self._disconnected(f"lost {self.device}: {exc}")
                    raise DeviceDisconnected(self.last_error) from exc
                if reply is None:
                    self.reply_timeout.expired()
                    continue
                lat = self.clock() - t_start
                if attempt == 0:  # Karn's rule: a reply after a retry answers an unknown attempt
                    self.reply_timeout.sample(lat)
                with self._stats_lock:
                    self.latency.append(lat)
                if lat > self.slow_reply_warn_s:
                    self._event("slow")
                self.last_ok = self.clock()
                self.last_failed = False
                self.misses_in_row = 0
                if reply.is_error:
                    req, code = P.decode_error(reply.payload)
                    self._event("rejected")
                    raise DeviceRejected(req, code)
                if reply.cmd != (int(cmd) | P.REPLY_BIT):
                    raise DeviceError(f"reply code 0x{reply.cmd:02x} does not answer {_cmd_name(cmd)}")
                return reply
            self._event("timeout")
            self.misses_in_row += 1
            self.last_failed = self.misses_in_row >= self.fault_after_misses
            self.last_error = f"no reply to {_cmd_name(cmd)} from {self.device} after {attempts} attempts"
            raise DeviceTimeout(self.last_error)

    def send_nowait(self, cmd: int, payload: bytes = b"") -> None:
        """Best-effort single send without waiting (used for STOP when a board misbehaves)."""
        with self.lock:
            if self.port is None:
                return
            self.seq = (self.seq + 1) & 0xFF
            try:
                self.port.write(P.encode_frame(P.Frame(self.seq, int(cmd), payload)))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                self._disconnected(f"lost {self.device}: {exc}")

    def _await(self, seq: int) -> P.Frame | None:
        deadline = self.clock() + self.reply_timeout.seconds
        crc_before = self.parser.error_count
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                return None
            self.port.timeout = remaining
            n = self.port.in_waiting
            data = self.port.read(n if n > 0 else 1)
            frames = self.parser.feed(data)
            if self.parser.error_count > crc_before:
                self._event("crc")
                crc_before = self.parser.error_count
            for fr in frames:
                if fr.seq == seq and fr.is_reply:
                    return fr
                # stale reply of a timed-out earlier request: ignore

    # ---------------------------------------------------------------- health
    def _event(self, kind: str) -> None:
        with self._stats_lock:
            self.events.append((self.clock(), kind))

    def recent(self, kind: str) -> int:
        return self._recent_counts().get(kind, 0)

    def _recent_counts(self) -> dict[str, int]:
        """Events per kind within the health window (one pass over the event log)."""
        t0 = self.clock() - self.health_window_s
        with self._stats_lock:
            events = list(self.events)
        counts: dict[str, int] = {}
        for t, k in events:
            if t >= t0:
                counts[k] = counts.get(k, 0) + 1
        return counts

    def health(self) -> Health:
        # called several times per control tick (poll, diagnostics), so kept to plain Python
        # over the small logs: numpy's percentile cost ~0.2 ms a call
        counts = self._recent_counts()
        values = {
            "device": self.device,
            "requests": self.requests,
            "reconnects": self.reconnects,
            "misses_in_row": self.misses_in_row,
            "retries_recent": counts.get("retry", 0),
            "crc_errors_recent": counts.get("crc", 0),
            "slow_recent": counts.get("slow", 0),
            "timeouts_recent": counts.get("timeout", 0),
            "reply_timeout_ms": round(self.reply_timeout.seconds * 1e3, 3),
        }
        with self._stats_lock:
            lat = sorted(self.latency)
        if lat:
            values["latency_p50_ms"] = round(percentile_of_sorted(lat, 50) * 1e3, 3)
            values["latency_p99_ms"] = round(percentile_of_sorted(lat, 99) * 1e3, 3)
        if self.port is None:
            wait = max(0.0, self.next_attempt - self.clock())
            return Health(ERROR, f"disconnected ({self.last_error or 'not opened'}); retry in {wait:.2f} s", values)
        if self.last_failed:
            return Health(ERROR, self.last_error, values)
        problems = [
            f"{values[k]} {k.replace('_recent', '').replace('_', ' ')}"
            for k in ("retries_recent", "crc_errors_recent", "slow_recent", "timeouts_recent")
            if values[k]
        ]
        if problems:
            return Health(WARN, f"degraded link: {', '.join(problems)} in the last {self.health_window_s:g} s", values)
        return Health(OK, "ok", values)


def link_from_config(board_cfg: dict, serial_cfg: dict, clock=time.monotonic) -> SerialLink:
    """SerialLink from a ``boards.<name>`` entry and the ``serial`` section of hardware.yaml."""
    keys = (
        "timeout_s",
        "retries",
        "backoff_initial_s",
        "backoff_max_s",
        "slow_reply_warn_s",
        "health_window_s",
        "fault_after_misses",
        "timeout_max_s",
    )
    return SerialLink(
        board_cfg["device"],
        board_cfg.get("baud", 115200),
        **{k: serial_cfg[k] for k in keys if k in serial_cfg},
        clock=clock,
    )


class BoardClient:
    """Common part of the board clients: handshake (version, layout), watchdog, stop."""

    board_type: P.BoardType

    def __init__(self, name: str, link: SerialLink, channel_names, watchdog_s: float = 1.0):
        self.name = name
        self.link = link
        self.channel_names = list(channel_names)
        self.n = len(self.channel_names)
        self.watchdog_s = float(watchdog_s)
        self.version: P.Version | None = None
        self.rejected = ""  # last rejected request; cleared by the next accepted command
        self.motion_fault = ""  # stall / stuck, from the latest state reading
        link.on_connect = self._handshake

    @property
    def fault(self) -> str:
        return self.rejected or self.motion_fault

    def _handshake(self, link: SerialLink) -> None:
        v = P.decode_version(link.request(P.Cmd.GET_VERSION).payload)
        if v.board_type != int(self.board_type):
            raise DeviceError(f"{link.device} is a board of type {v.board_type}, expected {int(self.board_type)}")
        if v.n_channels != self.n:
            raise DeviceError(f"{link.device} has {v.n_channels} channels, config expects {self.n}")
        if v.protocol != P.PROTOCOL_VERSION:
            raise DeviceError(f"{link.device} speaks protocol {v.protocol}, expected {P.PROTOCOL_VERSION}")
        link.request(P.Cmd.SET_WATCHDOG, P.encode_u32(round(self.watchdog_s * 1000)))
        # after any (re)connect the host has lost track of what the board was doing (a replug
        # can come before the firmware watchdog fires): the board holds until commanded again
        link.request(P.Cmd.STOP)
        self.version = v

    def open(self) -> P.Version:
        """Open and check the device (configure): raises DeviceDisconnected with the reason."""
        self.link.open()
        return self.version

    def close(self) -> None:
        self.link.close()

    def ensure_open(self) -> bool:
        return self.link.ensure_open()

    def stop(self, wait: bool = True) -> bool:
        """STOP the board; ``wait=False`` sends once without awaiting the reply."""
        if not wait:
            self.link.send_nowait(P.Cmd.STOP)
            return True
        try:
            self.link.request(P.Cmd.STOP)
            return True
        except DeviceError:
            self.link.send_nowait(P.Cmd.STOP)
            return False

    def _index(self, names) -> np.ndarray:
        if names is None:
            return np.arange(self.n)
        lookup = {n: i for i, n in enumerate(self.channel_names)}
        bad = [n for n in names if n not in lookup]
        if bad:
            raise ValueError(f"{self.name}: unknown channel name(s) {bad}")
        return np.array([lookup[n] for n in names], dtype=np.int64)

    def health(self) -> Health:
        h = self.link.health()
        if self.version is not None:
            h.values["firmware"] = f"{self.version.major}.{self.version.minor}.{self.version.patch}"
        h.values["board"] = self.name
        if h.level < ERROR and self.fault:
            return Health(ERROR, self.fault, h.values)
        return h


@dataclass(frozen=True)
class MotionReading:
    """One READ_STATE in SI units: positions/targets [m], loads [N], flag bits, host stamp [s]."""

    stamp: float
    uptime_s: float
    position_m: np.ndarray
    target_m: np.ndarray
    load_n: np.ndarray
    flags: np.ndarray

    def has(self, flag: P.Flag) -> np.ndarray:
        return (self.flags & int(flag)) != 0


class MotionBoard(BoardClient):
    """Actuator or stepper board client: validated targets, state, stall/stuck detection."""

    def __init__(
        self,
        name: str,
        link: SerialLink,
        channel_names,
        *,
        min_m: float,
        max_m: float,
        force_max_n: float,
        watchdog_s: float = 1.0,
        stuck_timeout_s: float = 0.5,
        stuck_min_speed_m_s: float = 0.0005,
        tolerance_m: float = 0.0003,
    ):
        super().__init__(name, link, channel_names, watchdog_s)
        if not min_m < max_m:
            raise ValueError(f"{name}: need min_m < max_m, got {min_m}, {max_m}")
        if force_max_n <= 0:
            raise ValueError(f"{name}: force_max_n must be > 0")
        self.min_m, self.max_m, self.force_max_n = float(min_m), float(max_m), float(force_max_n)
        self.stuck_timeout_s = float(stuck_timeout_s)
        self.stuck_min_speed = float(stuck_min_speed_m_s)
        self.tolerance_m = float(tolerance_m)
        self.last: MotionReading | None = None
        self.commanded = np.full(self.n, np.nan)  # last target we sent [m]
        self._progress_ref: np.ndarray | None = None  # position where progress was last seen [m]
        self._progress_t = np.zeros(self.n)
        self.stuck = np.zeros(self.n, bool)
        self._sync_commanded = False
        self.fault_hold_s = float(link.health_window_s)  # keep a cleared fault visible this long
        self._fault_seen = -np.inf

    def check_targets(self, positions_m, force_limit_n=None, names=None):
        """Validate a command; returns (channel idx, targets [m], force limits [N]) or raises LimitError."""
        idx = self._index(names)
        pos = np.asarray(positions_m, dtype=float).reshape(-1)
        if pos.size != idx.size:
            raise LimitError(f"{self.name}: {pos.size} positions for {idx.size} channels")
        if not np.all(np.isfinite(pos)):
            raise LimitError(f"{self.name}: non-finite target position(s)")
        bad = (pos < self.min_m - 1e-12) | (pos > self.max_m + 1e-12)
        if bad.any():
            which = [self.channel_names[i] for i in idx[bad]]
            raise LimitError(
                f"{self.name}: target(s) outside [{self.min_m}, {self.max_m}] m for {which}: {pos[bad].tolist()}"
            )
        fl = (
            np.full(idx.size, self.force_max_n)
            if force_limit_n is None
            else np.broadcast_to(np.asarray(force_limit_n, dtype=float), idx.shape).copy()
        )
        if not np.all(np.isfinite(fl)) or fl.min() < 0 or fl.max() > self.force_max_n:
            raise LimitError(f"{self.name}: force limit must be in [0, {self.force_max_n}] N")
        return idx, pos, fl

    def set_targets(self, positions_m, force_limit_n=None, names=None) -> None:
        """Command targets [m] (all channels in order, or ``names``); limits checked first."""
        idx, pos, fl = self.check_targets(positions_m, force_limit_n, names)
        # integer rounding must not cross a limit: clip in integer units too
        um = np.clip(np.rint(pos * 1e6), round(self.min_m * 1e6), round(self.max_m * 1e6))
        mn = np.clip(np.floor(fl * 1e3), 0, round(self.force_max_n * 1e3))
        try:
            self.link.request(P.Cmd.SET_TARGETS, P.encode_targets(idx, um, mn))
        except DeviceRejected as exc:
            self.rejected = f"{self.name}: {exc}"
            raise
        self.rejected = ""
        self.motion_fault, self._fault_seen = "", -np.inf  # a new accepted command acknowledges
        self.commanded[idx] = um * 1e-6
        self.stuck[idx] = False
        self._progress_t[idx] = self.link.clock()
        if self.last is not None and self._progress_ref is not None:
            self._progress_ref[idx] = self.last.position_m[idx]

    def home(self, names=None) -> None:
        idx = self._index(names)
        self.link.request(P.Cmd.HOME, P.encode_u32(P.mask_from_channels(idx) if names is not None else 0))
        self.stuck[idx] = False
        self.commanded[idx] = self.min_m

    def stop(self, wait: bool = True) -> bool:
        ok = super().stop(wait)
        self._sync_commanded = True  # the board now holds where it stopped: adopt its targets
        return ok

    def read_state(self) -> MotionReading:
        """READ_STATE in SI units; updates stall/stuck detection (see ``health``)."""
        st = P.decode_state(self.link.request(P.Cmd.READ_STATE).payload)
        if st.position_um.size != self.n:
            raise DeviceError(f"{self.name}: state has {st.position_um.size} channels, expected {self.n}")
        now = self.link.clock()
        r = MotionReading(
            now, st.uptime_ms / 1000.0, st.position_um * 1e-6, st.target_um * 1e-6, st.load_mn * 1e-3, st.flags
        )
        if self._sync_commanded:
            self.commanded = r.target_m.copy()
            self._sync_commanded = False
        self._update_progress(r)
        self.last = r
        stalled = r.has(P.Flag.STALL)
        if stalled.any():
            names = [self.channel_names[i] for i in np.flatnonzero(stalled)]
            self.motion_fault = f"{self.name}: stall on {names} (load {np.round(r.load_n[stalled], 1).tolist()} N)"
        elif self.stuck.any():
            names = [self.channel_names[i] for i in np.flatnonzero(self.stuck)]
            self.motion_fault = f"{self.name}: stuck channel(s) {names}: no motion toward target"
        elif self.motion_fault and now - self._fault_seen > self.fault_hold_s:
            self.motion_fault = ""  # condition gone for fault_hold_s: recovered
        if stalled.any() or self.stuck.any():
            self._fault_seen = now
        return r

    def _update_progress(self, r: MotionReading) -> None:
        """Stuck = far from the commanded target and no progress for ``stuck_timeout_s``.

        Progress means the position moved by more than ``stuck_min_speed * stuck_timeout``
        since the reference sample; noise (tens of um) stays below that threshold.
        """
        if self.stuck_timeout_s <= 0:
            return
        if self._progress_ref is None:
            self._progress_ref = r.position_m.copy()
            self._progress_t[:] = r.stamp
            return
        moved = np.abs(r.position_m - self._progress_ref) > self.stuck_min_speed * self.stuck_timeout_s
        # the board's own target (not the host's intent): after a STOP it is the hold position
        far = np.abs(r.target_m - r.position_m) > max(self.tolerance_m, 4 * self.stuck_min_speed * self.stuck_timeout_s)
        far &= ~r.has(P.Flag.STALL)
        reset = moved | ~far
        self._progress_ref = np.where(reset, r.position_m, self._progress_ref)
        self._progress_t = np.where(reset, r.stamp, self._progress_t)
        self.stuck = far & (r.stamp - self._progress_t > self.stuck_timeout_s)

    def clear_fault(self) -> None:
        self.rejected = self.motion_fault = ""
        self.stuck[:] = False


class ActuatorBoard(MotionBoard):
    board_type = P.BoardType.ACTUATOR


class StepperBoard(MotionBoard):
    board_type = P.BoardType.STEPPER


@dataclass(frozen=True)
class PressureReading:
    """READ_PRESSURES in SI units [Pa]; ``stamp`` host time [s]."""

    stamp: float
    uptime_s: float
    supply_pa: float
    vacuum_line_pa: float
    pressure_pa: np.ndarray
    setpoint_pa: np.ndarray
    valve: np.ndarray
    flags: np.ndarray


class PneumaticBoard(BoardClient):
    """Pump / regulator / bar valves; bar pressures limited to [p_min, p_max], pump to pump_max."""

    board_type = P.BoardType.PNEUMATIC

    def __init__(
        self,
        name: str,
        link: SerialLink,
        bar_names,
        *,
        p_min_pa: float = -80000.0,
        p_max_pa: float = 0.0,
        pump_max_pa: float = 800000.0,
        watchdog_s: float = 1.0,
    ):
        super().__init__(name, link, bar_names, watchdog_s)
        if not p_min_pa < p_max_pa:
            raise ValueError("need p_min_pa < p_max_pa")
        self.p_min, self.p_max, self.pump_max = float(p_min_pa), float(p_max_pa), float(pump_max_pa)
        self.last: PressureReading | None = None

    def check_pressures(self, pressure_pa, names=None):
        idx = self._index(names)
        p = np.asarray(pressure_pa, dtype=float).reshape(-1)
        if p.size == 1 and idx.size != 1:
            p = np.full(idx.size, p[0])
        if p.size != idx.size:
            raise LimitError(f"{self.name}: {p.size} pressures for {idx.size} bars")
        if not np.all(np.isfinite(p)):
            raise LimitError(f"{self.name}: non-finite pressure setpoint(s)")
        bad = (p < self.p_min) | (p > self.p_max)
        if bad.any():
            raise LimitError(
                f"{self.name}: setpoint(s) outside [{self.p_min}, {self.p_max}] Pa for "
                f"{[self.channel_names[i] for i in idx[bad]]}: {p[bad].tolist()}"
            )
        return idx, p

    def set_pressures(self, pressure_pa, names=None) -> np.ndarray:
        """Closed-loop setpoints [Pa] per bar (one value = all named bars); returns indices."""
        idx, p = self.check_pressures(pressure_pa, names)
        sp = np.clip(np.rint(p), self.p_min, self.p_max)
        self.link.request(P.Cmd.SET_PRESSURE, P.encode_channel_values(idx, sp, wide=True))
        return idx

    def set_valves(self, states, names=None) -> None:
        idx = self._index(names)
        st = np.asarray(states, dtype=np.int64).reshape(-1)
        if st.size == 1 and idx.size != 1:
            st = np.full(idx.size, st[0])
        if st.size != idx.size or (st.size and (st.min() < 0 or st.max() > int(P.Valve.VENT))):
            raise LimitError(f"{self.name}: valve states must be 0 HOLD, 1 VACUUM, 2 VENT, one per bar")
        self.link.request(P.Cmd.SET_VALVES, P.encode_channel_values(idx, st, wide=False))

    def set_supply(self, pump_pa: float, regulator_pa: float) -> None:
        if not (np.isfinite(pump_pa) and 0.0 <= pump_pa <= self.pump_max):
            raise LimitError(f"{self.name}: pump setpoint {pump_pa} Pa outside [0, {self.pump_max}]")
        if not (np.isfinite(regulator_pa) and self.p_min <= regulator_pa <= self.p_max):
            raise LimitError(f"{self.name}: regulator setpoint {regulator_pa} Pa outside [{self.p_min}, {self.p_max}]")
        self.link.request(P.Cmd.SET_SUPPLY, P.encode_supply(int(np.floor(pump_pa)), int(np.ceil(regulator_pa))))

    def read_pressures(self) -> PressureReading:
        st = P.decode_pressures(self.link.request(P.Cmd.READ_PRESSURES).payload)
        if st.pressure_pa.size != self.n:
            raise DeviceError(f"{self.name}: {st.pressure_pa.size} bars reported, expected {self.n}")
        r = PressureReading(
            self.link.clock(),
            st.uptime_ms / 1000.0,
            float(st.supply_pa),
            float(st.vacuum_line_pa),
            st.pressure_pa.astype(float),
            st.setpoint_pa.astype(float),
            st.valve,
            st.flags,
        )
        self.last = r
        return r


def boards_from_config(
    cfg: dict, board_type: str, driver_section: dict | None = None, clock=time.monotonic
) -> list[BoardClient]:
    """Board clients for every board of ``board_type`` in a loaded hardware config."""
    from .config import boards_of_type

    lim, ser = cfg["limits"], cfg.get("serial", {})
    drv = driver_section or {}
    wd = float(ser.get("firmware_watchdog_s", 1.0))
    out: list[BoardClient] = []
    for name, b in boards_of_type(cfg, board_type).items():
        link = link_from_config(b, ser, clock)
        common = dict(
            watchdog_s=wd,
            stuck_timeout_s=float(drv.get("stuck_timeout_s", 0.5)),
            stuck_min_speed_m_s=float(drv.get("stuck_min_speed_m_s", 0.0005)),
            tolerance_m=float(drv.get("default_tolerance_m", 0.0003)),
        )
        if board_type == "actuator":
            out.append(
                ActuatorBoard(
                    name,
                    link,
                    b["joints"],
                    min_m=lim["stroke_min_m"],
                    max_m=lim["stroke_max_m"],
                    force_max_n=lim["thrust_max_n"],
                    **common,
                )
            )
        elif board_type == "stepper":
            out.append(
                StepperBoard(
                    name,
                    link,
                    b["joints"],
                    min_m=lim["platform_min_m"],
                    max_m=lim["platform_max_m"],
                    force_max_n=lim["platform_force_max_n"],
                    **common,
                )
            )
        else:
            out.append(
                PneumaticBoard(
                    name,
                    link,
                    b["bars"],
                    p_min_pa=lim["bar_pressure_min_pa"],
                    p_max_pa=lim["bar_pressure_max_pa"],
                    pump_max_pa=lim["pump_max_pa"],
                    watchdog_s=wd,
                )
            )
    return out
