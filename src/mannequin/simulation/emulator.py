"""Firmware emulation of the three controller boards, served on pseudo-terminals.

Each board firmware (``ActuatorFirmware``, ``StepperFirmware``, ``PneumaticFirmware``) is a
pure state machine: ``handle(frame, now) -> reply frame | None`` implements the protocol of
:mod:`mannequin.hardware.protocol`, ``step(now)`` advances its physics to time ``now`` [s].
``PtyDevice`` runs one firmware in a thread behind ``os.openpty()``, exposes the slave path
(and a stable symlink to it) and injects faults: unplug/replug, garbled bytes, dropped and
slow replies; the firmwares add stuck actuators, external loads and leaking bars.
Every received frame is recorded, and any frame carrying a value beyond a limit is listed
in ``violations`` (the tests assert the drivers never send one).

Physics (all parameters from ``config/hardware.yaml`` ``emulator:``):

* actuator: trapezoidal motion, ``|v| <= speed``, ``|dv/dt| <= accel``; load
  ``F = k x + F_ext`` opposes extension; when ``F`` exceeds the channel's force limit
  (<= 30 N) while extending, the rod stalls (flag STALL, target := position).
  Potentiometer reading ``q(x + n)``, ``n ~ N(0, sigma^2)``, ``q`` = rounding to the ADC
  step ``stroke / (2^bits - 1)``.
* stepper: step ``s = lead * step_angle / 360 / microsteps``; axial capacity
  ``F_max = 2 pi T_hold eta / lead``; while ``F_ext + friction > F_max`` every issued step
  is missed (counter advances, carriage does not); after ``stall_detect_steps`` missed
  steps the driver chip's stall detection flags STALL and stops. HOME drives to the
  switch at true position 0 and zeroes the counter.
* pneumatic: pump outlet ``dp_s/dt = (p_pump - p_s)/tau_pump``; vacuum line
  ``p_v = max(p_reg, -k_ej p_s)`` (the regulator cannot pull harder than the ejector);
  bar ``dp/dt = (p_src - p)/tau`` with ``p_src, tau`` = ``(p_v, tau_bar)`` (valve VACUUM),
  ``(0, tau_vent)`` (VENT), ``(0, tau_leak)`` (HOLD, leak). Exact exponential update.
  With ``p_v = -80 kPa`` and ``tau_bar = 0.55 s`` the bar is within 2 kPa of -80 kPa after
  ``tau ln 40 = 2.0 s`` (paper: about 2 s).
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..hardware import protocol as P
from ..hardware.config import boards_of_type, load_config

_SUBSTEP_S = 0.002


@dataclass
class Violation:
    time_s: float
    cmd: int
    reason: str


class BoardFirmware:
    """Protocol handling common to all boards; subclasses implement commands and physics."""

    board_type: P.BoardType = P.BoardType.ACTUATOR
    commands: tuple = ()

    def __init__(self, n_channels: int, version=(1, 0, 0), seed: int = 0, now: float | None = None):
        self.n = int(n_channels)
        self.version = tuple(int(v) for v in version)
        self.rng = np.random.default_rng(seed)
        self.t0 = time.monotonic() if now is None else now
        self.t = self.t0
        self.received: list[tuple[float, P.Frame]] = []
        self.violations: list[Violation] = []
        self.watchdog_s = 0.0
        self.last_rx = self.t0
        self.watchdog_trips = 0
        self._last_key = None
        self._last_reply: P.Frame | None = None
        self.lock = threading.RLock()

    # ---------------------------------------------------------------- protocol
    def uptime_ms(self) -> int:
        return int((self.t - self.t0) * 1000.0)

    def _violation(self, cmd: int, reason: str) -> P.Frame:
        self.violations.append(Violation(self.t, cmd, reason))
        raise _Reject(P.ErrorCode.OUT_OF_RANGE)

    def handle(self, frame: P.Frame, now: float) -> P.Frame | None:
        """Execute one request; returns the reply (or the cached one for a retried seq)."""
        with self.lock:
            self.step(now)
            self.received.append((now, frame))
            self.last_rx = now
            key = (frame.seq, frame.cmd, frame.payload)
            if key == self._last_key and self._last_reply is not None:
                return self._last_reply
            try:
                if frame.cmd == P.Cmd.GET_VERSION:
                    body = P.encode_version(P.Version(*self.version, int(self.board_type), self.n, P.PROTOCOL_VERSION))
                elif frame.cmd == P.Cmd.SET_WATCHDOG:
                    self.watchdog_s = P.decode_u32(frame.payload) / 1000.0
                    body = b""
                elif frame.cmd == P.Cmd.STOP:
                    self.stop()
                    body = b""
                elif frame.cmd in self.commands:
                    body = self.command(frame.cmd, frame.payload)
                elif frame.cmd in set(int(c) for c in P.Cmd):
                    raise _Reject(P.ErrorCode.UNSUPPORTED)
                else:
                    raise _Reject(P.ErrorCode.UNKNOWN_COMMAND)
                reply = P.Frame(frame.seq, frame.cmd | P.REPLY_BIT, body)
            except _Reject as r:
                reply = P.Frame(frame.seq, P.ERROR_REPLY, P.encode_error(frame.cmd, r.code))
            except P.ProtocolError:
                reply = P.Frame(frame.seq, P.ERROR_REPLY, P.encode_error(frame.cmd, P.ErrorCode.BAD_LENGTH))
            self._last_key, self._last_reply = key, reply
            return reply

    def tick(self, now: float) -> None:
        """Advance physics and run the firmware watchdog."""
        with self.lock:
            self.step(now)
            if self.watchdog_s > 0 and now - self.last_rx > self.watchdog_s:
                self.stop()
                self.watchdog_trips += 1
                self.last_rx = now  # one STOP per silence period

    def step(self, now: float) -> None:
        dt = now - self.t
        if dt <= 0:
            return
        if self.at_rest():
            self.t = now  # nothing evolves: skip the substeps (keeps an idle emulator cheap)
            return
        nsub = int(np.ceil(dt / _SUBSTEP_S))
        h = dt / nsub
        for _ in range(nsub):
            self.physics(h)
        self.t = now

    def _channels(self, ch: np.ndarray) -> np.ndarray:
        if ch.size and (ch.min() < 0 or ch.max() >= self.n):
            raise _Reject(P.ErrorCode.BAD_CHANNEL)
        return ch

    # subclass API
    def at_rest(self) -> bool:
        """True when physics would not change the state (no motion, nothing relaxing)."""
        return False

    def command(self, cmd: int, payload: bytes) -> bytes:  # pragma: no cover - abstract
        raise _Reject(P.ErrorCode.UNSUPPORTED)

    def physics(self, dt: float) -> None:  # pragma: no cover - abstract
        pass

    def stop(self) -> None:  # pragma: no cover - abstract
        pass


class _Reject(Exception):
    def __init__(self, code):
        super().__init__(code)
        self.code = int(code)


def _trapezoid(x, v, target, vmax, amax, dt):
    """One explicit step of a time-optimal trapezoidal profile toward ``target`` (arrays).

    Desired speed ``sign(e) min(vmax, sqrt(2 amax |e|))`` (stops exactly at the target under
    the deceleration limit), speed change clipped to ``amax dt``; landing within a step snaps.
    """
    e = target - x
    v_des = np.sign(e) * np.minimum(vmax, np.sqrt(2.0 * amax * np.abs(e)))
    v = v + np.clip(v_des - v, -amax * dt, amax * dt)
    x_new = x + v * dt
    arrived = (np.sign(target - x_new) != np.sign(e)) | (np.abs(e) < 1e-9)
    x_new = np.where(arrived, target, x_new)
    v = np.where(arrived, 0.0, v)
    return x_new, v


class ActuatorFirmware(BoardFirmware):
    """Linear-actuator board: N rods with potentiometer feedback (see module docstring)."""

    board_type = P.BoardType.ACTUATOR
    commands = (P.Cmd.SET_TARGETS, P.Cmd.READ_STATE, P.Cmd.HOME)

    def __init__(self, n_channels: int, params: dict, limits: dict, **kw):
        super().__init__(n_channels, **kw)
        self.stroke_m = float(limits["stroke_max_m"])
        self.stroke_min_m = float(limits["stroke_min_m"])
        self.thrust_max_n = float(limits["thrust_max_n"])
        self.speed = float(params["speed_m_s"])
        self.accel = float(params["accel_m_s2"])
        self.noise_m = float(params["pot_noise_m"])
        self.lsb_m = self.stroke_m / (2 ** int(params["adc_bits"]) - 1)
        self.k_load = float(params["load_stiffness_n_m"])
        self.load_noise_n = float(params["load_noise_n"])
        self.x = np.full(self.n, float(params.get("initial_position_m", 0.0)))
        self.v = np.zeros(self.n)
        self.target = self.x.copy()
        self.force_limit = np.full(self.n, self.thrust_max_n)
        self.stalled = np.zeros(self.n, bool)
        # fault injection / ground truth
        self.stuck = np.zeros(self.n, bool)
        self.ext_load_n = np.zeros(self.n)

    def load_n(self) -> np.ndarray:
        return self.k_load * self.x + self.ext_load_n

    def at_rest(self) -> bool:
        return not self.v.any() and bool(np.all(self.target == self.x))

    def physics(self, dt: float) -> None:
        x, v = _trapezoid(self.x, self.v, self.target, self.speed, self.accel, dt)
        free = ~self.stuck
        self.x = np.clip(np.where(free, x, self.x), self.stroke_min_m, self.stroke_m)
        self.v = np.where(free, v, 0.0)
        stall = (self.v > 0) & (self.load_n() > self.force_limit)
        if stall.any():
            self.stalled |= stall
            self.v[stall] = 0.0
            self.target[stall] = self.x[stall]

    def stop(self) -> None:
        # decelerate-and-hold collapses to hold at this time scale (a few mm/s, 0.1 s)
        self.target = self.x.copy()
        self.v[:] = 0.0

    def read_position_m(self) -> np.ndarray:
        raw = self.x + self.rng.normal(0.0, self.noise_m, self.n)
        return np.clip(np.round(raw / self.lsb_m) * self.lsb_m, self.stroke_min_m, self.stroke_m)

    def flags(self) -> np.ndarray:
        f = np.where(self.x <= self.stroke_min_m + 1e-6, int(P.Flag.AT_MIN), 0)
        f |= np.where(self.x >= self.stroke_m - 1e-6, int(P.Flag.AT_MAX), 0)
        f |= np.where(self.stalled, int(P.Flag.STALL), 0)
        f |= np.where(np.abs(self.target - self.x) > 1e-9, int(P.Flag.MOVING), 0)
        return f | int(P.Flag.HOMED)

    def command(self, cmd: int, payload: bytes) -> bytes:
        if cmd == P.Cmd.SET_TARGETS:
            ch, tg, fl = P.decode_targets(payload)
            ch = self._channels(ch)
            lo, hi = round(self.stroke_min_m * 1e6), round(self.stroke_m * 1e6)
            if tg.size and (tg.min() < lo or tg.max() > hi):
                self._violation(cmd, f"stroke target outside [{lo}, {hi}] um: {tg.min()}..{tg.max()}")
            if fl.size and (fl.min() < 0 or fl.max() > round(self.thrust_max_n * 1e3)):
                self._violation(cmd, f"force limit outside [0, {self.thrust_max_n}] N: {fl.max()} mN")
            self.target[ch] = tg * 1e-6
            self.force_limit[ch] = fl * 1e-3
            self.stalled[ch] = False
            return b""
        if cmd == P.Cmd.READ_STATE:
            load = self.load_n() + self.rng.normal(0.0, self.load_noise_n, self.n)
            return P.encode_state(
                self.uptime_ms(), self.read_position_m() * 1e6, self.target * 1e6, load * 1e3, self.flags()
            )
        if cmd == P.Cmd.HOME:
            ch = P.channels_from_mask(P.decode_u32(payload), self.n)
            self.target[ch] = self.stroke_min_m
            self.stalled[ch] = False
            return b""
        raise _Reject(P.ErrorCode.UNSUPPORTED)


class StepperFirmware(BoardFirmware):
    """Stepper board: platform carriages on lead screws, open-loop step counting."""

    board_type = P.BoardType.STEPPER
    commands = (P.Cmd.SET_TARGETS, P.Cmd.READ_STATE, P.Cmd.HOME)

    def __init__(self, n_channels: int, params: dict, limits: dict, **kw):
        super().__init__(n_channels, **kw)
        self.min_m = float(limits["platform_min_m"])
        self.max_m = float(limits["platform_max_m"])
        self.force_max_n = float(limits["platform_force_max_n"])
        self.lead_m = float(params["lead_m"])
        self.step_m = self.lead_m * float(params["step_angle_deg"]) / 360.0 / int(params.get("microsteps", 1))
        self.capacity_n = (
            2 * np.pi * float(params["holding_torque_nm"]) * float(params["screw_efficiency"]) / self.lead_m
        )
        self.friction_n = float(params["friction_n"])
        self.speed = float(params["speed_m_s"])
        self.accel = float(params["accel_m_s2"])
        self.homing_speed = float(params.get("homing_speed_m_s", self.speed))
        self.stall_detect_steps = int(params.get("stall_detect_steps", 4))
        self.true_x = np.full(self.n, float(params.get("initial_position_m", 0.0)))
        self.cmd_x = self.true_x.copy()  # continuous commanded position (profile)
        self.counter = np.zeros(self.n, np.int64)  # steps issued since home
        self.v = np.zeros(self.n)
        self.target = self.cmd_x.copy()
        self.force_limit = np.full(self.n, self.force_max_n)
        self.homed = np.zeros(self.n, bool)
        self.homing = np.zeros(self.n, bool)
        self.stalled = np.zeros(self.n, bool)
        self.missed_run = np.zeros(self.n, np.int64)
        self.missed_steps = np.zeros(self.n, np.int64)  # ground truth, for tests
        self.ext_load_n = np.zeros(self.n)
        self.stuck = np.zeros(self.n, bool)

    def physics(self, dt: float) -> None:
        # homing: drive toward the switch at the true position 0
        if self.homing.any():
            h = self.homing
            self.true_x[h] = np.maximum(self.true_x[h] - self.homing_speed * dt, 0.0)
            done = h & (self.true_x <= 0.0)
            self.homing &= ~done
            self.homed |= done
            self.counter[done] = 0
            self.cmd_x[done] = 0.0
            self.target[done] = 0.0
            self.v[done] = 0.0
        mov = ~self.homing
        x, v = _trapezoid(self.cmd_x, self.v, self.target, self.speed, self.accel, dt)
        self.cmd_x = np.where(mov, x, self.cmd_x)
        self.v = np.where(mov, v, 0.0)
        new_counter = np.rint(self.cmd_x / self.step_m).astype(np.int64)
        steps = new_counter - self.counter
        if np.any(steps != 0):
            load = self.ext_load_n + self.friction_n
            overloaded = (load > np.minimum(self.capacity_n, self.force_limit)) | self.stuck
            moved = np.where(overloaded, 0, steps)
            self.true_x = self.true_x + moved * self.step_m
            missed = np.where(overloaded, np.abs(steps), 0)
            self.missed_steps += missed
            self.missed_run = np.where(overloaded, self.missed_run + missed, 0)
            self.counter = new_counter
            detect = self.missed_run >= self.stall_detect_steps
            if detect.any():
                self.stalled |= detect
                self.target[detect] = self.cmd_x[detect]
                self.v[detect] = 0.0
                self.missed_run[detect] = 0

    def at_rest(self) -> bool:
        return not self.v.any() and not self.homing.any() and bool(np.all(self.target == self.cmd_x))

    def stop(self) -> None:
        self.target = self.cmd_x.copy()
        self.v[:] = 0.0
        self.homing[:] = False

    def command(self, cmd: int, payload: bytes) -> bytes:
        if cmd == P.Cmd.SET_TARGETS:
            ch, tg, fl = P.decode_targets(payload)
            ch = self._channels(ch)
            lo, hi = round(self.min_m * 1e6), round(self.max_m * 1e6)
            if tg.size and (tg.min() < lo or tg.max() > hi):
                self._violation(cmd, f"platform target outside [{lo}, {hi}] um: {tg.min()}..{tg.max()}")
            if fl.size and (fl.min() < 0 or fl.max() > round(self.force_max_n * 1e3)):
                self._violation(cmd, f"platform force limit above {self.force_max_n} N")
            if not self.homed[ch].all():
                raise _Reject(P.ErrorCode.NOT_HOMED)
            self.target[ch] = np.round(tg * 1e-6 / self.step_m) * self.step_m
            self.force_limit[ch] = fl * 1e-3
            self.stalled[ch] = False
            return b""
        if cmd == P.Cmd.READ_STATE:
            pos = self.counter * self.step_m
            load = self.ext_load_n + self.friction_n * (np.abs(self.v) > 0)
            f = np.where(self.true_x <= 1e-9, int(P.Flag.AT_MIN), 0)
            f |= np.where(pos >= self.max_m - 1e-9, int(P.Flag.AT_MAX), 0)
            f |= np.where(self.stalled, int(P.Flag.STALL), 0)
            f |= np.where((np.abs(self.target - self.cmd_x) > 1e-12) | self.homing, int(P.Flag.MOVING), 0)
            f |= np.where(self.homed, int(P.Flag.HOMED), 0)
            return P.encode_state(self.uptime_ms(), pos * 1e6, self.target * 1e6, load * 1e3, f)
        if cmd == P.Cmd.HOME:
            ch = P.channels_from_mask(P.decode_u32(payload), self.n)
            self.homing[ch] = True
            self.homed[ch] = False
            self.stalled[ch] = False
            return b""
        raise _Reject(P.ErrorCode.UNSUPPORTED)


class PneumaticFirmware(BoardFirmware):
    """Pump, vacuum regulator and one valve per jamming bar (see module docstring)."""

    board_type = P.BoardType.PNEUMATIC
    commands = (P.Cmd.SET_VALVES, P.Cmd.SET_PRESSURE, P.Cmd.SET_SUPPLY, P.Cmd.READ_PRESSURES)

    def __init__(self, n_channels: int, params: dict, limits: dict, **kw):
        super().__init__(n_channels, **kw)
        self.p_min = float(limits["bar_pressure_min_pa"])
        self.p_max = float(limits["bar_pressure_max_pa"])
        self.pump_max = float(limits["pump_max_pa"])
        self.tau_pump = float(params["pump_tau_s"])
        self.k_ej = float(params["vacuum_per_supply"])
        self.tau_bar = float(params["bar_tau_s"])
        self.tau_vent = float(params["vent_tau_s"])
        self.band = float(params["band_pa"])
        self.noise = float(params["sensor_noise_pa"])
        self.lsb = float(params["sensor_lsb_pa"])
        self.leak_tau = np.full(self.n, float(params["leak_tau_s"]))
        self.p = np.zeros(self.n)
        self.setpoint = np.zeros(self.n)
        self.valve = np.full(self.n, int(P.Valve.VENT))
        self.auto = np.zeros(self.n, bool)
        self.pump_sp = 0.0
        self.reg_sp = 0.0
        self.p_supply = 0.0

    @property
    def p_line(self) -> float:
        return max(self.reg_sp, -self.k_ej * self.p_supply)

    def at_rest(self) -> bool:
        # vented/held bars at atmosphere and the pump at its setpoint: nothing changes
        return (
            self.p_supply == self.pump_sp
            and bool(np.all(self.valve != P.Valve.VACUUM))
            and bool(np.all(np.abs(self.p) < 0.01))
            and not np.any(self.auto & (np.abs(self.p - self.setpoint) > self.band))
        )

    def physics(self, dt: float) -> None:
        self.p_supply = min(self.pump_sp + (self.p_supply - self.pump_sp) * np.exp(-dt / self.tau_pump), self.pump_max)
        if abs(self.p_supply - self.pump_sp) < 0.5:
            self.p_supply = self.pump_sp  # converged below the sensor resolution
        # closed loop with hysteresis for bars in AUTO
        a = self.auto
        hi = a & (self.p > self.setpoint + self.band)
        lo = a & (self.p < self.setpoint - self.band)
        vent_only = a & (self.setpoint >= -self.band)
        back_in = a & (
            ((self.valve == P.Valve.VACUUM) & (self.p <= self.setpoint))
            | ((self.valve == P.Valve.VENT) & (self.p >= self.setpoint))
        )
        self.valve = np.where(back_in, int(P.Valve.HOLD), self.valve)
        self.valve = np.where(hi, int(P.Valve.VACUUM), self.valve)
        self.valve = np.where(lo | vent_only, int(P.Valve.VENT), self.valve)
        # dp/dt = (p_src - p)/tau_valve - p/tau_leak: relaxation at the summed rate toward
        # the rate-weighted source (exact for piecewise-constant valve states)
        rate_v = np.select(
            [self.valve == P.Valve.VACUUM, self.valve == P.Valve.VENT], [1.0 / self.tau_bar, 1.0 / self.tau_vent], 0.0
        )
        rate = rate_v + 1.0 / self.leak_tau
        src = np.where(self.valve == P.Valve.VACUUM, self.p_line, 0.0)
        target = src * rate_v / rate
        self.p = target + (self.p - target) * np.exp(-dt * rate)

    def stop(self) -> None:
        self.pump_sp = 0.0
        self.auto[:] = False
        self.valve[:] = int(P.Valve.VENT)
        self.setpoint[:] = 0.0

    def read_pressure(self) -> np.ndarray:
        raw = self.p + self.rng.normal(0.0, self.noise, self.n)
        return np.round(raw / self.lsb) * self.lsb

    def command(self, cmd: int, payload: bytes) -> bytes:
        if cmd == P.Cmd.SET_PRESSURE:
            ch, sp = P.decode_channel_values(payload, wide=True)
            ch = self._channels(ch)
            if sp.size and (sp.min() < self.p_min or sp.max() > self.p_max):
                self._violation(cmd, f"bar setpoint outside [{self.p_min}, {self.p_max}] Pa: {sp.min()}..{sp.max()}")
            self.setpoint[ch] = sp
            self.auto[ch] = True
            return b""
        if cmd == P.Cmd.SET_VALVES:
            ch, st = P.decode_channel_values(payload, wide=False)
            ch = self._channels(ch)
            if st.size and st.max() > int(P.Valve.VENT):
                raise _Reject(P.ErrorCode.OUT_OF_RANGE)
            self.valve[ch] = st
            self.auto[ch] = False
            return b""
        if cmd == P.Cmd.SET_SUPPLY:
            pump, reg = P.decode_supply(payload)
            if not 0 <= pump <= self.pump_max:
                self._violation(cmd, f"pump setpoint {pump} Pa outside [0, {self.pump_max}]")
            if not self.p_min <= reg <= self.p_max:
                self._violation(cmd, f"regulator setpoint {reg} Pa outside [{self.p_min}, {self.p_max}]")
            self.pump_sp, self.reg_sp = float(pump), float(reg)
            return b""
        if cmd == P.Cmd.READ_PRESSURES:
            meas = self.read_pressure()
            flags = np.where(self.auto, int(P.PFlag.AUTO), 0)
            flags |= np.where(np.abs(self.p - self.setpoint) <= self.band, int(P.PFlag.IN_BAND), 0)
            return P.encode_pressures(
                self.uptime_ms(), round(self.p_supply), round(self.p_line), meas, self.setpoint, self.valve, flags
            )
        raise _Reject(P.ErrorCode.UNSUPPORTED)


# ----------------------------------------------------------------------- pty device
class PtyDevice:
    """Serve a firmware on a pseudo-terminal from a background thread.

    ``path`` is the current slave device (``/dev/pts/N``); ``link_path`` (optional) is a
    symlink kept pointing at it, which is what drivers open. Faults (thread-safe setters):
    ``unplug()`` / ``replug()`` (the pty and the link vanish / come back as a new pty),
    ``garble_prob`` (a reply gets a corrupted byte and leading junk), ``drop_prob`` (no reply),
    ``delay_s`` (extra reply latency), ``silent`` (stop answering, device stays present).
    """

    def __init__(
        self,
        firmware: BoardFirmware,
        link_path: str | None = None,
        reply_delay_s: float = 0.0005,
        tick_s: float = 0.02,
        seed: int = 1,
        baud: float | None = None,
    ):
        self.fw = firmware
        self.baud = float(baud) if baud else None
        self.link_path = link_path
        self.reply_delay_s = float(reply_delay_s)
        self.tick_s = float(tick_s)
        self.rng = np.random.default_rng(seed)
        self.garble_prob = 0.0
        self.drop_prob = 0.0
        self.delay_s = 0.0
        self.silent = False
        self.replies_dropped = 0
        self.replies_garbled = 0
        self._parser = P.StreamParser()
        self._pending: list[tuple[float, bytes]] = []
        self._master: int | None = None
        self._slave: int | None = None
        self.path: str | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle
    def start(self) -> PtyDevice:
        self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"pty-{self.link_path or 'dev'}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_fds()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    @property
    def device(self) -> str:
        """What a driver should open: the link if configured, else the slave path."""
        return self.link_path or self.path

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def _open(self) -> None:
        with self._lock:
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            self.path = os.ttyname(slave)
            self._parser.reset()
            self._pending.clear()
            if self.link_path:
                link = Path(self.link_path)
                link.parent.mkdir(parents=True, exist_ok=True)
                if link.is_symlink():
                    held = os.readlink(link)
                    if held != self.path and os.path.exists(held):
                        # a live terminal of someone else (another graph's emulator): not ours to replace
                        os.close(master)
                        os.close(slave)
                        self._master = self._slave = None
                        raise ValueError(
                            f"{link} already points at {held}, a terminal this emulator did not "
                            "open (another mock graph?); give this one a device directory of its "
                            "own (parameter device_dir, mannequin_launch --device-dir)"
                        )
                tmp = link.with_name(link.name + ".tmp")
                if tmp.is_symlink() or tmp.exists():
                    tmp.unlink()
                os.symlink(self.path, tmp)
                os.replace(tmp, link)

    def _close_fds(self) -> None:
        with self._lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None
            # only our own link: another graph's emulator may have replaced it with its pty
            if (
                self.link_path
                and os.path.islink(self.link_path)
                and self.path
                and os.readlink(self.link_path) == self.path
            ):
                os.unlink(self.link_path)

    # -- faults
    def unplug(self) -> None:
        """Cable pulled: the pty closes (reads on the host side fail) and the link vanishes."""
        self._close_fds()

    def replug(self) -> None:
        """Cable back: a fresh pty (new /dev/pts/N) and the link points at it."""
        if not self.plugged:
            self._open()

    def clear_faults(self) -> None:
        self.garble_prob = self.drop_prob = self.delay_s = 0.0
        self.silent = False

    # -- thread
    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            master = self._master
            if master is None:
                self.fw.tick(now)
                time.sleep(self.tick_s)
                continue
            timeout = self.tick_s
            if self._pending:
                timeout = max(0.0, min(timeout, self._pending[0][0] - now))
            try:
                r, _, _ = select.select([master], [], [], timeout)
            except (OSError, ValueError):
                continue
            now = time.monotonic()
            if r:
                try:
                    data = os.read(master, 4096)
                except (BlockingIOError, InterruptedError):
                    data = b""
                except OSError:  # no host attached right now (EIO): nothing to read
                    data = b""
                    time.sleep(self.tick_s)
                for frame in self._parser.feed(data):
                    if frame.is_reply:
                        continue
                    reply = self.fw.handle(frame, now)
                    if reply is not None:
                        self._schedule(reply, now)
            self.fw.tick(now)
            self._flush(time.monotonic())

    def _schedule(self, reply: P.Frame, now: float) -> None:
        if self.silent or (self.drop_prob > 0 and self.rng.random() < self.drop_prob):
            self.replies_dropped += 1
            return
        wire = bytearray(P.encode_frame(reply))
        if self.garble_prob > 0 and self.rng.random() < self.garble_prob:
            i = int(self.rng.integers(0, len(wire) - 1))
            wire[i] = (wire[i] ^ int(self.rng.integers(1, 256))) or 0x55
            wire = bytearray(self.rng.integers(1, 256, int(self.rng.integers(0, 8)), dtype=np.uint8)) + wire
            self.replies_garbled += 1
        wire_s = len(wire) * 10.0 / self.baud if self.baud else 0.0  # 8N1: 10 bit times per byte
        self._pending.append((now + self.reply_delay_s + self.delay_s + wire_s, bytes(wire)))
        self._pending.sort(key=lambda p: p[0])

    def _flush(self, now: float) -> None:
        while self._pending and self._pending[0][0] <= now:
            _, wire = self._pending.pop(0)
            with self._lock:
                if self._master is None:
                    self._pending.clear()
                    return
                try:
                    os.write(self._master, wire)
                except OSError:
                    pass


# ----------------------------------------------------------------- whole robot
def make_firmware(board_cfg: dict, cfg: dict, seed: int = 0) -> BoardFirmware:
    """Firmware instance for one board entry of the hardware config."""
    emu, limits = cfg["emulator"], cfg["limits"]
    version = tuple(emu.get("firmware_version", (1, 0, 0)))
    kind = board_cfg["type"]
    if kind == "actuator":
        return ActuatorFirmware(len(board_cfg["joints"]), emu["actuator"], limits, version=version, seed=seed)
    if kind == "stepper":
        return StepperFirmware(len(board_cfg["joints"]), emu["stepper"], limits, version=version, seed=seed)
    if kind == "pneumatic":
        return PneumaticFirmware(len(board_cfg["bars"]), emu["pneumatic"], limits, version=version, seed=seed)
    raise ValueError(f"unknown board type {kind!r}")


class EmulatedRobot:
    """All boards of a hardware config, each on its own pty, links at the configured devices.

    ``devices[name]`` is the :class:`PtyDevice`, ``devices[name].fw`` its firmware.
    ``link_dir`` (optional) relocates every link into one directory (tests use tmp dirs).
    """

    def __init__(self, cfg: dict | None = None, link_dir: str | None = None, seed: int = 0):
        self.cfg = cfg if cfg is not None else load_config()
        self.devices: dict[str, PtyDevice] = {}
        delay = float(self.cfg["emulator"].get("reply_delay_s", 0.0005))
        emulate_baud = bool(self.cfg["emulator"].get("emulate_baud", False))
        for i, (name, b) in enumerate(self.cfg["boards"].items()):
            link = os.path.join(link_dir, name) if link_dir else b["device"]
            self.devices[name] = PtyDevice(
                make_firmware(b, self.cfg, seed + i),
                link,
                reply_delay_s=delay,
                seed=seed + 100 + i,
                baud=b.get("baud") if emulate_baud else None,
            )

    def start(self) -> EmulatedRobot:
        for d in self.devices.values():
            d.start()
        return self

    def close(self) -> None:
        for d in self.devices.values():
            d.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def board_config(self) -> dict:
        """The hardware config with each board's ``device`` set to where this robot serves it."""
        out = {
            **self.cfg,
            "boards": {n: {**b, "device": self.devices[n].device} for n, b in self.cfg["boards"].items()},
        }
        return out

    def violations(self) -> list[tuple[str, Violation]]:
        return [(n, v) for n, d in self.devices.items() for v in d.fw.violations]

    def of_type(self, board_type: str) -> dict[str, PtyDevice]:
        return {n: self.devices[n] for n in boards_of_type(self.cfg, board_type)}


MotionFirmwareTypes = (ActuatorFirmware, StepperFirmware)
