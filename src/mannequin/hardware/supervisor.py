"""Driver-side supervision shared by the nodes and the tests (no ROS).

* :class:`MotionGroup`: several motion boards seen as one joint list; validates a whole
  command before sending any of it, stops every board when one reports ERROR, runs the
  command watchdog (no command / goal for ``command_timeout_s`` while moving -> STOP).
* :class:`MoveTracker`: one move goal: REACHED when ``max |target - measured| <= tol``,
  TIMEOUT after ``timeout_s`` (motion stopped), FAULT when a board of the group is at ERROR.
* :class:`JammingSystem`: pump/regulator start-up, bar setpoints, settle times
  (time from the setpoint change to the first sample with ``|p - p_set| <= tol``) and leak
  detection (a settled bar drifting out of band for ``leak_warn_s``).
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .drivers import (
    ERROR,
    OK,
    WARN,
    DeviceDisconnected,
    DeviceError,
    Health,
    LimitError,
    MotionBoard,
    PneumaticBoard,
    worst,
)

REACHED, TIMEOUT, FAULT, CANCELED, REJECTED = 0, 1, 2, 3, 4
OUTCOME_NAMES = {REACHED: "reached", TIMEOUT: "timeout", FAULT: "fault", CANCELED: "canceled", REJECTED: "rejected"}


class MotionGroup:
    """Motion boards as one ordered joint list (board order, then channel order)."""

    def __init__(self, boards: list[MotionBoard], command_timeout_s: float = 0.0, clock=time.monotonic):
        if not boards:
            raise ValueError("MotionGroup needs at least one board")
        self.boards = list(boards)
        self.clock = clock
        self.command_timeout_s = float(command_timeout_s)
        self.joint_names = [n for b in self.boards for n in b.channel_names]
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError("MotionGroup: duplicate joint names across boards")
        self._where = {n: (bi, ci) for bi, b in enumerate(self.boards) for ci, n in enumerate(b.channel_names)}
        self.moving = False
        self.last_command = -np.inf
        self.watchdog_trips = 0
        self.fault_stops = 0
        self.last_stop_reason = ""
        self.lock = threading.RLock()
        # boards sit on separate ports: reading them concurrently halves a 2-board cycle
        self._pool = ThreadPoolExecutor(len(self.boards), thread_name_prefix="board") if len(self.boards) > 1 else None

    # ---------------------------------------------------------- connection
    def open(self) -> None:
        """Open every board (configure); raises DeviceDisconnected naming every failure."""
        errors = []
        for b in self.boards:
            try:
                b.open()
            except DeviceError as exc:
                errors.append(f"{b.name}: {exc}")
        if errors:
            raise DeviceDisconnected("; ".join(errors))

    def close(self) -> None:
        for b in self.boards:
            b.close()

    def shutdown(self) -> None:
        """Close the ports and end the reader threads."""
        self.close()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # ------------------------------------------------------------- state
    def poll(self) -> Health:
        """Reconnect (with backoff) and read every board; stop all on ERROR or watchdog."""
        with self.lock:
            if self._pool is not None:
                list(self._pool.map(self._read_board, self.boards))  # one port each: overlap the waits
            else:
                for b in self.boards:
                    self._read_board(b)
            h = worst(b.health() for b in self.boards)
            now = self.clock()
            if self.moving and h.level >= ERROR:
                self.stop(reason=f"fault: {h.message}")
                self.fault_stops += 1
            elif (
                self.moving
                and self.command_timeout_s > 0
                and now - self.last_command > self.command_timeout_s
                and not self.reached_all()
            ):
                self.stop(reason=f"command watchdog: no command for {self.command_timeout_s:g} s")
                self.watchdog_trips += 1
            return h

    @staticmethod
    def _read_board(b: MotionBoard) -> None:
        if not b.ensure_open():
            return
        try:
            b.read_state()
        except DeviceError:
            pass  # recorded in the link's health

    def reached_all(self, tol_m: float | None = None) -> bool:
        err = self.errors()
        tol = tol_m if tol_m is not None else min(b.tolerance_m for b in self.boards)
        return bool(np.all(np.isfinite(err)) and np.all(err <= tol))

    def positions(self) -> np.ndarray:
        """Latest measured positions [m] in joint order; NaN for boards never read."""
        return np.concatenate([b.last.position_m if b.last is not None else np.full(b.n, np.nan) for b in self.boards])

    def loads(self) -> np.ndarray:
        return np.concatenate([b.last.load_n if b.last is not None else np.full(b.n, np.nan) for b in self.boards])

    def commanded(self) -> np.ndarray:
        return np.concatenate([b.commanded for b in self.boards])

    def errors(self, names=None) -> np.ndarray:
        """|commanded - measured| [m] per joint (NaN where unknown)."""
        err = np.abs(self.commanded() - self.positions())
        return err if names is None else err[self.indices(names)]

    def stamp(self) -> float:
        st = [b.last.stamp for b in self.boards if b.last is not None]
        return max(st) if st else float("nan")

    def indices(self, names) -> np.ndarray:
        bad = [n for n in names if n not in self._where]
        if bad:
            raise ValueError(f"unknown joint name(s) {bad}; known: {self.joint_names}")
        return np.array([self.joint_names.index(n) for n in names], dtype=np.int64)

    def board_healths(self) -> list[tuple[str, Health]]:
        return [(b.name, b.health()) for b in self.boards]

    # ---------------------------------------------------------- commands
    def check(self, positions_m, names=None) -> tuple[list, np.ndarray]:
        """Validate a command for all boards; returns (names, positions) or raises LimitError."""
        names = list(self.joint_names) if names is None or len(names) == 0 else list(names)
        pos = np.asarray(positions_m, dtype=float).reshape(-1)
        if pos.size != len(names):
            raise LimitError(f"{pos.size} positions for {len(names)} joints")
        if len(set(names)) != len(names):
            raise LimitError("duplicate joint names in command")
        try:
            self.indices(names)
        except ValueError as exc:
            raise LimitError(str(exc)) from exc
        for bi, b in enumerate(self.boards):
            sel = [k for k, n in enumerate(names) if self._where[n][0] == bi]
            if sel:
                b.check_targets(pos[sel], names=[names[k] for k in sel])
        return names, pos

    def set_targets(self, positions_m, names=None, force_limit_n=None) -> None:
        """Validate the whole command, then send it board by board."""
        with self.lock:
            names, pos = self.check(positions_m, names)
            for bi, b in enumerate(self.boards):
                sel = [k for k, n in enumerate(names) if self._where[n][0] == bi]
                if sel:
                    b.set_targets(pos[sel], force_limit_n, names=[names[k] for k in sel])
            self.moving = True
            self.last_command = self.clock()

    def touch(self) -> None:
        """Keep the command watchdog fed (an action goal in progress)."""
        self.last_command = self.clock()

    def stop(self, reason: str = "stop requested") -> bool:
        """STOP every board (best effort on a failing one); True if all acknowledged."""
        with self.lock:
            ok = True
            for b in self.boards:
                if b.link.connected:
                    ok &= b.stop(wait=b.health().level < ERROR)
                else:
                    ok = False
            self.moving = False
            self.last_stop_reason = reason
            return ok

    def home(self, timeout_s: float = 20.0, sleep=time.sleep, period_s: float = 0.02) -> bool:
        """HOME every board and wait until each reports HOMED and not MOVING."""
        from .protocol import Flag

        for b in self.boards:
            b.home()
        t0 = self.clock()
        while self.clock() - t0 < timeout_s:
            self.poll()
            ready = all(
                b.last is not None and b.last.has(Flag.HOMED).all() and not b.last.has(Flag.MOVING).any()
                for b in self.boards
            )
            if ready:
                return True
            sleep(period_s)
        return False


class MoveTracker:
    """Progress of one move goal on a MotionGroup (see module docstring)."""

    def __init__(self, group: MotionGroup, names, positions_m, tolerance_m: float, timeout_s: float):
        if tolerance_m <= 0 or not np.isfinite(tolerance_m):
            raise LimitError(f"tolerance_m must be > 0, got {tolerance_m}")
        if timeout_s <= 0 or not np.isfinite(timeout_s):
            raise LimitError(f"timeout_s must be > 0, got {timeout_s}")
        self.group = group
        self.names, self.targets = group.check(positions_m, names)
        self.idx = group.indices(self.names)
        self.tol, self.timeout = float(tolerance_m), float(timeout_s)
        self.t0 = group.clock()
        self.outcome: int | None = None
        self.message = ""

    def start(self) -> None:
        self.group.set_targets(self.targets, self.names)
        self.t0 = self.group.clock()

    def measured(self) -> np.ndarray:
        return self.group.positions()[self.idx]

    def max_error(self) -> float:
        err = np.abs(self.targets - self.measured())
        return float(np.max(err)) if np.all(np.isfinite(err)) else float("inf")

    def elapsed(self) -> float:
        return self.group.clock() - self.t0

    def step(self) -> int | None:
        """Check the goal against the latest state (poll the group first); outcome or None."""
        self.group.touch()
        err = self.max_error()
        h = worst(b.health() for b in self.group.boards)
        if err <= self.tol:
            self.outcome, self.message = REACHED, f"reached: max error {err * 1e3:.3f} mm"
        elif h.level >= ERROR or (not self.group.moving and self.group.last_stop_reason.startswith("fault")):
            self.group.stop(reason=f"fault: {h.message}")
            self.outcome, self.message = FAULT, f"fault: {h.message or self.group.last_stop_reason}"
        elif self.elapsed() > self.timeout:
            self.group.stop(reason="goal timeout")
            self.outcome, self.message = TIMEOUT, f"timeout after {self.timeout:g} s: max error {err * 1e3:.3f} mm"
        return self.outcome

    def cancel(self) -> None:
        self.group.stop(reason="goal canceled")
        self.outcome, self.message = CANCELED, "canceled: motion stopped"


def run_move(
    group: MotionGroup,
    names,
    positions_m,
    tolerance_m: float,
    timeout_s: float,
    period_s: float = 0.01,
    sleep=time.sleep,
) -> MoveTracker:
    """Blocking move without ROS (tests, bench): poll, step until an outcome."""
    tr = MoveTracker(group, names, positions_m, tolerance_m, timeout_s)
    tr.start()
    while tr.outcome is None:
        sleep(period_s)
        group.poll()
        tr.step()
    return tr


class JammingSystem:
    """Pneumatic board supervision: supply start-up, setpoints, settle times, leak warnings."""

    def __init__(
        self,
        board: PneumaticBoard,
        pump_pa: float = 600000.0,
        regulator_pa: float = -80000.0,
        tolerance_pa: float = 2000.0,
        jam_threshold_pa: float = -20000.0,
        leak_warn_s: float = 0.5,
        settle_timeout_s: float = 5.0,
        clock=time.monotonic,
    ):
        if tolerance_pa <= 0:
            raise ValueError("tolerance_pa must be > 0")
        self.board = board
        self.pump_pa, self.regulator_pa = float(pump_pa), float(regulator_pa)
        board.check_pressures([self.regulator_pa] * board.n)  # regulator within bar limits
        self.tol, self.jam_threshold = float(tolerance_pa), float(jam_threshold_pa)
        self.leak_warn_s, self.settle_timeout_s = float(leak_warn_s), float(settle_timeout_s)
        self.clock = clock
        n = board.n
        self.bar_names = list(board.channel_names)
        self.setpoint = np.zeros(n)
        self.t_change = np.full(n, clock())
        self.settle_time = np.full(n, np.nan)
        self.out_since = np.full(n, np.nan)  # first time a settled bar left the band
        self.leaking = np.zeros(n, bool)
        self.unreached = np.zeros(n, bool)
        self.active = False
        self.lock = threading.RLock()

    def open(self) -> None:
        self.board.open()

    def close(self) -> None:
        self.board.close()

    def start(self) -> None:
        """Pump and regulator on (activate); bars keep their setpoints (0 = vented)."""
        self.board.set_supply(self.pump_pa, self.regulator_pa)
        self.active = True

    def vent_all(self) -> bool:
        """STOP on the board: pump off, every bar vented (setpoints 0)."""
        with self.lock:
            self.active = False
            self._changed(np.arange(self.board.n), np.zeros(self.board.n))
            return self.board.stop(wait=self.board.health().level < ERROR)

    def _changed(self, idx, p) -> None:
        changed = idx[self.setpoint[idx] != p] if idx.size else idx
        self.setpoint[idx] = p
        now = self.clock()
        self.t_change[changed] = now
        self.settle_time[changed] = np.nan
        self.out_since[changed] = np.nan
        self.leaking[changed] = False
        self.unreached[changed] = False

    def set(self, pressure_pa, names=None) -> np.ndarray:
        """Setpoints [Pa] (validated before sending); returns bar indices set."""
        with self.lock:
            names = None if names is None or len(names) == 0 else list(names)
            idx, p = self.board.check_pressures(pressure_pa, names)
            if np.any(p < 0):
                # always (re)start the supply: the firmware watchdog or a replug may have
                # switched the pump off since activate
                self.start()
            self.board.set_pressures(p, names)
            self._changed(idx, p)
            return idx

    def poll(self) -> Health:
        with self.lock:
            if self.board.ensure_open():
                try:
                    r = self.board.read_pressures()
                    self._update(r.pressure_pa, r.stamp)
                except DeviceError:
                    pass
            h = self.health()
            if h.level >= ERROR and self.active and self.board.link.connected:
                self.board.stop(wait=False)  # board misbehaves: vent + pump off, best effort
                self.active = False
                self._changed(np.arange(self.board.n), np.zeros(self.board.n))
            return h

    def _update(self, p: np.ndarray, now: float) -> None:
        inband = np.abs(p - self.setpoint) <= self.tol
        first = inband & np.isnan(self.settle_time)
        self.settle_time[first] = now - self.t_change[first]
        settled_before = np.isfinite(self.settle_time)
        left = settled_before & ~inband
        self.out_since = np.where(left & np.isnan(self.out_since), now, self.out_since)
        self.out_since = np.where(inband, np.nan, self.out_since)
        self.leaking = left & (now - np.nan_to_num(self.out_since, nan=now) > self.leak_warn_s)
        self.unreached = ~settled_before & (now - self.t_change > self.settle_timeout_s)
        self.inband = inband

    def settled(self) -> np.ndarray:
        r = self.board.last
        if r is None:
            return np.zeros(self.board.n, bool)
        return np.abs(r.pressure_pa - self.setpoint) <= self.tol

    def jammed(self) -> np.ndarray:
        return self.settled() & (self.setpoint <= self.jam_threshold)

    def settle_times(self) -> np.ndarray:
        """Settle time [s] of the last setpoint change per bar; NaN while not settled."""
        return np.where(self.settled(), self.settle_time, np.nan)

    def wait(self, idx, timeout_s: float, period_s: float = 0.02, sleep=time.sleep) -> np.ndarray:
        """Poll until the bars ``idx`` settle or ``timeout_s`` passes; settle times (NaN = not)."""
        t0 = self.clock()
        while True:
            self.poll()
            st = self.settle_time[idx]
            if np.all(np.isfinite(st)) or self.clock() - t0 > timeout_s:
                return st.copy()
            if self.health().level >= ERROR:
                return st.copy()
            sleep(period_s)

    def health(self) -> Health:
        h = self.board.health()
        if h.level >= ERROR:
            return h
        notes = []
        if self.leaking.any():
            notes.append(
                f"leak suspected on {[self.bar_names[i] for i in np.flatnonzero(self.leaking)]}: "
                f"pressure left its band for > {self.leak_warn_s:g} s"
            )
        if self.unreached.any():
            notes.append(
                f"{[self.bar_names[i] for i in np.flatnonzero(self.unreached)]} not at setpoint "
                f"after {self.settle_timeout_s:g} s (leak or supply)"
            )
        if notes:
            return Health(max(h.level, WARN), "; ".join(notes + ([h.message] if h.level > OK else [])), h.values)
        return h
