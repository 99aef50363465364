"""Request guards shared by the nodes (no ROS): output paths, admission, duplicate names,
and a wrapper that turns any exception of a service callback into an answer.

* :func:`output_path` / :func:`write_output`: a file a request names is a path *relative to
  the node's results directory*; absolute paths, ``~``, ``..``, directory names, unknown
  extensions and paths that leave the directory through a symlink are refused with a
  ``ValueError`` that says why. The file is written to a temporary name beside the final
  one and renamed over it, so a symlink planted at the final name is replaced, never
  followed: nothing is written outside the directory.
* :class:`AdmissionGate`: at most ``workers`` requests run at once, at most ``queue_depth``
  wait (first come, first served, each at most ``queue_timeout_s``); any further request
  is refused at once with :class:`Busy` ("busy: ..."). A node's service callbacks run on a
  reentrant callback group with at least ``workers + queue_depth + 1`` executor threads
  (:attr:`AdmissionGate.threads_needed`), so a refusal never waits behind queued work.
* :func:`require_unique`: duplicate names in a request are an error, not "last one wins".
* :func:`answer_errors`: wraps a service callback so that an exception it raises is logged
  and answered with ``success = false`` and the reason, and the node keeps serving.
"""

from __future__ import annotations

import functools
import os
import secrets
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath

#: default root of the results directories, ``$MANNEQUIN_RESULTS_DIR`` overrides it
DEFAULT_RESULTS_ROOT = "~/mannequin_results"


def default_results_dir(node_name: str) -> str:
    """``$MANNEQUIN_RESULTS_DIR/<node_name>`` or ``~/mannequin_results/<node_name>``."""
    root = os.environ.get("MANNEQUIN_RESULTS_DIR") or DEFAULT_RESULTS_ROOT
    return str(Path(root) / node_name)


# --------------------------------------------------------------------------- output paths
def output_path(root: str | os.PathLike, name: str, suffixes: Iterable[str], what: str = "output file") -> Path:
    """The absolute path of the output file ``name`` (relative to ``root``), its directories
    created inside ``root``; ``ValueError`` naming the rule ``name`` breaks.

    Rules: a non-empty relative file name (no leading ``/`` or ``~``, no ``..`` part, not
    ending in ``/`` or ``.``, no NUL byte), an extension out of ``suffixes`` (case-insensitive),
    not an existing directory, and every existing part of the path resolving (symlinks
    followed) inside ``root``.
    """
    allowed = tuple(s.lower() for s in suffixes)
    text = str(name)
    if not text.strip():
        raise ValueError(f"{what}: empty file name")
    if "\x00" in text:
        raise ValueError(f"{what} {text!r}: contains a NUL byte")
    if text != text.strip():
        raise ValueError(f"{what} {text!r}: leading or trailing white space")
    if os.path.isabs(text) or text.startswith("~"):
        raise ValueError(
            f"{what} {text!r}: absolute paths are refused; give a name relative to the node's results directory {root}"
        )
    if text.endswith(("/", os.sep)) or text.endswith("/.") or text == ".":
        raise ValueError(f"{what} {text!r}: a directory name, not a file name")
    parts = PurePosixPath(text.replace(os.sep, "/")).parts
    if ".." in parts:
        raise ValueError(f"{what} {text!r}: '..' is refused (the file must stay inside {root})")
    suffix = PurePosixPath(parts[-1]).suffix.lower()
    if suffix not in allowed:
        raise ValueError(
            f"{what} {text!r}: unsupported extension {suffix or '(none)'!r}; use one of {', '.join(allowed)}"
        )
    base = Path(os.path.expanduser(os.fspath(root)))
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{what} {text!r}: results directory {root} cannot be created ({exc})") from None
    real_root = Path(os.path.realpath(base))
    target = real_root.joinpath(*parts)
    # every existing ancestor (and the file itself, if a symlink) must resolve inside the root
    probe = real_root
    for part in parts:
        probe = probe / part
        if os.path.lexists(probe):
            real = Path(os.path.realpath(probe))
            if real != real_root and real_root not in real.parents:
                raise ValueError(f"{what} {text!r}: leads out of {root} through a symlink ({probe} -> {real})")
    if target.is_dir():
        raise ValueError(f"{what} {text!r}: is a directory")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{what} {text!r}: its directory cannot be created ({exc.strerror or exc})") from None
    real_parent = Path(os.path.realpath(target.parent))
    if real_parent != real_root and real_root not in real_parent.parents:  # a link swapped in meanwhile
        raise ValueError(f"{what} {text!r}: leads out of {root} through a symlink")
    return target


def write_output(path: Path, writer: Callable[[str], object]) -> str:
    """Run ``writer(tmp)`` on a temporary file beside ``path`` (same extension), then rename
    it to ``path``: a symlink at ``path`` is replaced, never written through. Returns ``path``."""
    tmp = path.parent / f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}"
    try:
        writer(str(tmp))
        if not tmp.is_file():
            raise ValueError(f"{path}: the writer produced no file")
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return str(path)


# --------------------------------------------------------------------------- admission
class Busy(RuntimeError):
    """Refused at once: every worker busy and the queue full (or the wait timed out)."""


class AdmissionGate:
    """Bounded concurrency of one service: ``workers`` run, ``queue_depth`` wait (FIFO)."""

    def __init__(
        self, name: str, workers: int = 1, queue_depth: int = 8, queue_timeout_s: float = 300.0, clock=time.monotonic
    ) -> None:
        if int(workers) < 1:
            raise ValueError(f"{name}: workers must be >= 1, got {workers}")
        if int(queue_depth) < 0:
            raise ValueError(f"{name}: queue_depth must be >= 0, got {queue_depth}")
        if not queue_timeout_s > 0:
            raise ValueError(f"{name}: queue_timeout_s must be > 0, got {queue_timeout_s}")
        self.name = name
        self.workers, self.queue_depth = int(workers), int(queue_depth)
        self.queue_timeout_s = float(queue_timeout_s)
        self.clock = clock
        self._cond = threading.Condition()
        self._running = 0
        self._queue: deque = deque()
        self.admitted = 0
        self.refused = 0

    @property
    def threads_needed(self) -> int:
        """Executor threads for this service: every worker, every queued request, one refusal."""
        return self.workers + self.queue_depth + 1

    @property
    def running(self) -> int:
        return self._running

    @property
    def waiting(self) -> int:
        return len(self._queue)

    @contextmanager
    def slot(self) -> Iterator[float]:
        """Hold a worker slot for the ``with`` body; yields the seconds spent queued.
        Raises :class:`Busy` at once when the queue is full, or after ``queue_timeout_s``."""
        t0 = self.clock()
        with self._cond:
            if self._running >= self.workers and len(self._queue) >= self.queue_depth:
                self.refused += 1
                raise Busy(
                    f"busy: {self.name} is running {self._running} request(s) and "
                    f"{len(self._queue)} wait (queue depth {self.queue_depth}); try again later"
                )
            ticket = object()
            self._queue.append(ticket)
            deadline = t0 + self.queue_timeout_s
            while not (self._queue[0] is ticket and self._running < self.workers):
                remaining = deadline - self.clock()
                if remaining <= 0:
                    self._queue.remove(ticket)
                    self.refused += 1
                    self._cond.notify_all()
                    raise Busy(
                        f"busy: {self.name} waited {self.queue_timeout_s:g} s in the queue "
                        "without a free worker; try again later"
                    )
                self._cond.wait(min(remaining, 1.0))
            self._queue.popleft()
            self._running += 1
            self.admitted += 1
            self._cond.notify_all()
        try:
            yield self.clock() - t0
        finally:
            with self._cond:
                self._running -= 1
                self._cond.notify_all()


# --------------------------------------------------------------------------- inputs
def require_unique(names: Iterable[str], what: str) -> list[str]:
    """``names`` as a list; ``ValueError`` listing the names given more than once."""
    names = list(names)
    seen, dup = set(), []
    for n in names:
        if n in seen and n not in dup:
            dup.append(n)
        seen.add(n)
    if dup:
        raise ValueError(f"{what}: {dup[:5]}{' ...' if len(dup) > 5 else ''} given more than once")
    return names


# --------------------------------------------------------------------------- callbacks
def answer_errors(callback: Callable, logger=None, what: str = "request") -> Callable:
    """A service callback that answers instead of raising: :class:`Busy` gives
    ``success = false`` with its message; any other exception is logged with its traceback
    and answered ``success = false``, ``internal error: <type>: <message>``."""

    @functools.wraps(callback)
    def wrapper(request, response):
        try:
            return callback(request, response)
        except Busy as exc:
            response.success, response.message = False, str(exc)
            return response
        except Exception as exc:  # noqa: BLE001 - a callback's bug must not go unanswered
            if logger is not None:
                logger.error(f"{what} failed: {type(exc).__name__}: {exc}\n{traceback.format_exc()}")
            response.success = False
            response.message = f"internal error: {type(exc).__name__}: {exc}"
            return response

    return wrapper
