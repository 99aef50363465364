"""rosbag2 (MCAP) trial bags written with the pure-Python ``rosbags`` library, without ROS.

A bag is a directory ``<bag>/`` holding ``<bag>.mcap`` and ``metadata.yaml``, the layout that
``ros2 bag info`` / ``ros2 bag play`` read. Messages arrive already CDR-serialised (what an
rclpy ``raw=True`` subscription delivers, or ``rclpy.serialization.serialize_message``), so
the writer never needs ROS: it only needs each topic's type name, and the type's message
definition and RIHS01 hash, which come from rosbags' Jazzy type store plus the installed
``share/<pkg>/msg/*.msg`` files for custom types (``mannequin_interfaces``).

Crash safety (the bag survives SIGKILL of the recorder, readable up to its last flush)
-------------------------------------------------------------------------------------
An MCAP file is only readable by rosbags once it ends in a summary and a footer, which a
plain writer writes on close. :meth:`TrialBagWriter.flush` therefore *checkpoints* the file::

    file = [magic, header][data: chunk 1 ... chunk k][tail_k: metadata record, summary, footer]

On each flush, the pending chunk (messages since the last flush) and a new tail (summary
indexing chunks 1..k+1, statistics, footer) are serialised in memory and written with
**one** ``pwrite`` at the offset where ``tail_k`` began. The new bytes are always longer
than the old tail (a chunk plus a summary with one more chunk index), so the file goes from
one complete MCAP file straight to the next one: there is no moment at which a killed
process leaves a file without a footer, except if the kernel is interrupted inside that one
write. After the MCAP file, ``metadata.yaml`` is replaced atomically (write a temporary
file, ``os.replace``). Optional ``fsync`` makes the checkpoint survive power loss too.

Data written after the last flush is lost (at most one flush period, 1 s by default). For the
remaining corner case (a kill inside the single write, or a bag from another writer with no
footer), :func:`recover_bag` reads the file record by record with ``mcap``'s stream reader,
keeps every complete chunk and writes a new, complete bag (what ``mcap recover`` /
``ros2 bag reindex`` do for rosbag2).

Command line (machines without ``ros2 bag``): ``python -m mannequin.recording info BAG``
and ``python -m mannequin.recording recover BAG [--out OUT]``.
"""

from __future__ import annotations

import io
import json
import os
import sys
from collections.abc import Iterable, Mapping
from datetime import UTC
from pathlib import Path
from typing import Any

import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Nodetype
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

__all__ = [
    "TrialBagWriter",
    "typestore_for",
    "read_bag",
    "bag_custom_data",
    "bag_message_counts",
    "bag_summary",
    "recover_bag",
    "metadata_json",
    "software_version",
]

ROSBAG2_VERSION = 9  # metadata version written by Jazzy's rosbag2
MCAP_MAGIC = b"\x89MCAP0\r\n"


def _share_dirs() -> list[Path]:
    """``share/`` directories to search for interface definitions (ament prefixes, then venv)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _find_msg_file(msgtype: str) -> Path | None:
    pkg, kind, name = msgtype.split("/")
    for share in _share_dirs():
        candidate = share / pkg / kind / f"{name}.msg"
        if candidate.is_file():
            return candidate
    return None


def _normalise_type(msgtype: str) -> str:
    """``pkg/Name`` or ``pkg/msg/Name`` -> ``pkg/msg/Name``; anything else is an error."""
    parts = msgtype.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != "msg":
        raise ValueError(f"message type {msgtype!r} is not of the form 'pkg/msg/Name'")
    return "/".join(parts)


def typestore_for(msgtypes: Iterable[str]):
    """A rosbags type store knowing ``msgtypes``: ROS 2 Jazzy's standard types plus any custom
    type (and its custom dependencies) read from an installed ``share/<pkg>/msg/<Name>.msg``.

    Raises ValueError naming the type if it is neither standard nor installed.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    pending = [_normalise_type(t) for t in msgtypes]
    found: dict[str, Any] = {}
    while pending:
        msgtype = pending.pop()
        if msgtype in store.fielddefs or msgtype in found:
            continue
        path = _find_msg_file(msgtype)
        if path is None:
            raise ValueError(
                f"message type {msgtype!r} is not a ROS 2 Jazzy standard type and no "
                f"{msgtype.split('/')[-1]}.msg is installed under share/{msgtype.split('/')[0]}/msg"
            )
        types = get_types_from_msg(path.read_text(encoding="utf-8"), msgtype)
        found.update(types)
        # A custom type may use other custom types (fields, arrays, sequences of them).
        for _, fields in types.values():
            for _, (kind, detail) in fields:
                inner = detail[0] if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) else (kind, detail)
                if inner[0] == Nodetype.NAME:
                    pending.append(inner[1])
    store.register(found)
    return store


class _TailBuffer(io.BytesIO):
    """In-memory stand-in for the MCAP file from byte ``base`` on: ``tell()`` reports file
    offsets, so rosbags' MCAP writer computes the right chunk and summary offsets, and
    ``close()`` does nothing, so the writer's end-of-file code can run at every flush."""

    def __init__(self, base: int) -> None:
        super().__init__()
        self.base = base

    def tell(self) -> int:  # type: ignore[override]
        return self.base + super().tell()

    def close(self) -> None:  # noqa: D401 - keep the buffer readable
        pass


class TrialBagWriter:
    """Write one trial into a rosbag2 bag (MCAP storage) that stays readable after a crash.

    ``topics`` maps topic name -> message type (``pkg/msg/Name``). Usage::

        with TrialBagWriter(path, {"/trial/result": "std_msgs/msg/String"}) as bag:
            bag.write("/trial/result", t_ns, cdr_bytes)
            bag.flush()                     # checkpoint: readable up to here if killed now

    ``compression="zstd"`` compresses each MCAP chunk (rosbag2's storage compression for MCAP).
    """

    def __init__(
        self,
        path: str | Path,
        topics: Mapping[str, str],
        *,
        compression: str = "none",
        fsync: bool = True,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        if not topics:
            raise ValueError("a trial bag needs at least one topic")
        for topic in topics:
            if not isinstance(topic, str) or not topic.startswith("/"):
                raise ValueError(f"topic {topic!r} must be an absolute name starting with '/'")
        if compression not in ("none", "zstd"):
            raise ValueError(f"compression must be 'none' or 'zstd', got {compression!r}")
        if self.path.exists():
            raise ValueError(f"bag path {self.path} exists already; a bag is never overwritten")
        self.topics = {t: _normalise_type(ty) for t, ty in topics.items()}
        self.compression = compression
        self.fsync = fsync
        self._store = typestore_for(self.topics.values())
        self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():
            self.set_custom_data(key, value)
        self._connections: dict[str, Any] = {}
        self._file = None
        self._data_end = 0  # file offset where the current tail (summary, footer) starts
        self._spilled = b""  # chunks rosbags closed by itself (1 MiB), not yet on disk
        self.counts: dict[str, int] = {t: 0 for t in self.topics}
        self.flush_count = 0

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> TrialBagWriter:
        """Create the bag directory and register every topic; writes a first checkpoint so
        even an empty bag is a valid one."""
        parent = self.path.parent
        if not parent.exists():
            parent.mkdir(parents=True, exist_ok=True)
        if not os.access(parent, os.W_OK):
            raise PermissionError(f"bag directory {parent} is not writable")
        self._writer.open()
        for topic, msgtype in self.topics.items():
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._store)
        storage = self._writer.storage
        self._file = storage.bio
        self._file.flush()
        self._data_end = self._file.tell()
        self.flush()
        return self

    def __enter__(self) -> TrialBagWriter:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._file is not None

    @property
    def mcap_path(self) -> Path:
        return self.path / f"{self.path.name}.mcap"

    def set_custom_data(self, key: str, value: str) -> None:
        """Store ``key: value`` (strings) in the bag's ``metadata.yaml`` ``custom_data``
        (written at the next flush), where ``ros2 bag info``-style tools show it."""
        if not isinstance(key, str) or not isinstance(value, str):
            raise ValueError(f"custom data must be str -> str, got {key!r}: {type(value).__name__}")
        self._writer.set_custom_data(key, value)

    # -- writing -----------------------------------------------------------------------------
    def write(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Append one CDR-serialised message received at ``t_ns`` (ns since the epoch)."""
        if self._file is None:
            raise ValueError(f"bag {self.path} is not open")
        conn = self._connections.get(topic)
        if conn is None:
            raise ValueError(f"topic {topic!r} is not one of this bag's topics {sorted(self.topics)}")
        if not isinstance(t_ns, int) or t_ns < 0:
            raise ValueError(f"timestamp must be a non-negative integer of ns, got {t_ns!r}")
        storage = self._writer.storage
        # Keep every chunk in memory until a flush so the file on disk only ever holds
        # complete checkpoints (rosbags would otherwise write a chunk at 1 MiB by itself).
        real, storage.bio = storage.bio, _TailBuffer(self._data_end + len(self._spilled))
        try:
            self._writer.write(conn, t_ns, bytes(data))
            spilled = storage.bio.getvalue()
        finally:
            storage.bio = real
        if spilled:  # a chunk overflowed 1 MiB: its bytes go out with the next flush
            self._spilled += spilled
        self.counts[topic] += 1

    def write_message(self, topic: str, t_ns: int, msg) -> None:
        """Serialise an rclpy message with ``rclpy.serialization`` and write it (needs rclpy)."""
        from rclpy.serialization import serialize_message

        self.write(topic, t_ns, serialize_message(msg))

    def flush(self) -> int:
        """Checkpoint: make the bag on disk complete up to every message written so far.

        Returns the MCAP file size in bytes after the checkpoint.
        """
        if self._file is None:
            raise ValueError(f"bag {self.path} is not open")
        storage = self._writer.storage
        spilled, self._spilled = self._spilled, b""
        buf = _TailBuffer(self._data_end + len(spilled))
        real, storage.bio = storage.bio, buf
        try:
            if storage.chunk.bio.tell():
                if not storage.chunk.msgs:  # schemas and channels only (the first flush)
                    storage.chunk.message_start_time = storage.chunk.message_end_time = 0
                storage.close_chunk()
            new_data_end = buf.tell()
            info = self._bag_information()
            storage.close(ROSBAG2_VERSION, _yaml(info).strip())  # tail -> buf (close() is a no-op)
        finally:
            storage.bio = real
        staged_meta = self.path / ".metadata.checkpoint.yaml"
        staged_meta.write_text(_yaml({"rosbag2_bagfile_information": info}), encoding="utf-8")
        blob = spilled + buf.getvalue()
        fd = self._file.fileno()
        os.pwrite(fd, blob, self._data_end)
        end = self._data_end + len(blob)
        os.ftruncate(fd, end)
        if self.fsync:
            os.fsync(fd)
        os.replace(staged_meta, self.path / "metadata.yaml")
        self._data_end = new_data_end
        self.flush_count += 1
        return end

    def _bag_information(self) -> dict[str, Any]:
        """``rosbag2_bagfile_information`` of the bag so far (what rosbags' Writer.close
        writes, built here because its YAML dumper costs ~30 ms per checkpoint)."""
        w = self._writer
        count = sum(w.counts.values())
        start = w.min_timestamp if count else 0
        duration = max(0, w.max_timestamp - w.min_timestamp) if count else 0
        name = self.mcap_path.name
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": c.topic,
                        "type": c.msgtype,
                        "serialization_format": c.ext.serialization_format,
                        "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                        "type_description_hash": c.digest,
                    },
                    "message_count": w.counts[c.id],
                }
                for c in w.connections
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(w.custom_data) or None,
            "ros_distro": "rosbags",
        }

    def close(self) -> None:
        """Final checkpoint and close the file. Closing twice is harmless."""
        if self._file is None:
            return
        self.flush()
        self._file.close()
        self._file = None
        self._writer.storage = None


# -- reading ----------------------------------------------------------------------------------
def _reader(path: str | Path) -> AnyReader:
    path = Path(path)
    if not (path / "metadata.yaml").is_file():
        raise ValueError(f"{path} is not a rosbag2 bag (no metadata.yaml); try recover_bag()")
    return AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY))


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """Every message of the bag: ``{topic: [(t_ns, msg), ...]}`` in time order, deserialised
    by rosbags' AnyReader from the definitions stored in the bag (an independent reader: no
    rclpy). Topics without messages map to an empty list."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with _reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in set(topics)]
        for c in conns:
            out.setdefault(c.topic, [])
        for conn, t_ns, raw in reader.messages(connections=conns):
            out[conn.topic].append((t_ns, _deserialize(reader, raw, conn.msgtype)))
    return out


def _deserialize(reader: AnyReader, raw: bytes, msgtype: str):
    """Deserialise CDR, tolerating trailing bytes after the last field.

    Why: Fast-CDR 2 (Jazzy's rmw_fastrtps, also rclpy's ``serialize_message``) sizes the
    buffer as if every *empty* sequence of 8-byte elements were 8-aligned, but does not
    align when writing it, so e.g. a JammingState with empty arrays carries up to 8 trailing
    bytes. rosbags accepts at most 3 bytes of end padding and refuses such messages; every
    field has been read by then, so decoding without the length check is exact.
    """
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags wraps the error in AnyReaderError
        if "size mismatch" not in str(exc):
            raise
    store = reader.typestore
    msgdef = store.get_msgdef(msgtype)
    little = raw[1] == 1  # CDR encapsulation: 0x0001 = CDR little endian
    func = msgdef.deserialize_cdr_le if little else msgdef.deserialize_cdr_be
    message, _ = func(raw[4:], 0, msgdef.cls, store)
    return message


def bag_custom_data(path: str | Path) -> dict[str, str]:
    """The bag's ``custom_data`` (trial metadata) from ``metadata.yaml``."""
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        raise ValueError(f"{path} is not a rosbag2 bag (no metadata.yaml)")
    info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
    return {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}


def bag_message_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic as indexed in the bag (no deserialisation)."""
    with _reader(path) as reader:
        return {name: info.msgcount for name, info in reader.topics.items()}


# -- recovery ---------------------------------------------------------------------------------
def _complete_records(raw: bytes):
    """MCAP records of ``raw`` in file order, read by ``mcap``'s StreamReader, up to the first
    one it cannot read (the cut of a truncated file: the reader raises there) and before the
    data end / footer (what follows is the summary of an earlier checkpoint). Chunks are
    opened here: a damaged one (unknown compression, undecodable data, CRC mismatch when
    the writer stored one) is skipped and the records after it are still read."""
    from mcap.records import Chunk, DataEnd, Footer
    from mcap.stream_reader import StreamReader, breakup_chunk

    records = StreamReader(io.BytesIO(raw), emit_chunks=True, record_size_limit=len(raw)).records
    while True:
        try:
            record = next(records)
        except Exception:  # noqa: BLE001 - StopIteration, or a cut / damaged record: the end
            return
        if isinstance(record, (DataEnd, Footer)):
            return
        if not isinstance(record, Chunk):
            yield record
            continue
        if record.compression not in ("", "zstd"):
            continue
        try:
            inner = breakup_chunk(record, validate_crc=True)
        except Exception:  # noqa: BLE001 - damaged chunk: skip it, keep the ones after it
            continue
        yield from inner


def recover_bag(path: str | Path, out: str | Path | None = None) -> Path:
    """Rebuild a complete bag from a damaged one (MCAP file without footer, or missing
    ``metadata.yaml``): scan the MCAP file from its start, keep every complete chunk (and
    unchunked message), and write them into a new bag ``out`` (default ``<path>_recovered``).
    The custom data of the last good ``metadata.yaml`` is carried over, and the recorder's
    entry of a bag whose recorder was killed gets its stop time (the last message's stamp).
    Returns ``out``.
    """
    path = Path(path)
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise ValueError(f"{path} must hold exactly one .mcap file to recover, found {len(files)}")
    raw = files[0].read_bytes()
    if raw[:8] != MCAP_MAGIC:
        raise ValueError(f"{files[0]} is not an MCAP file (bad magic)")
    from mcap.records import Channel, Message, Schema

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages: list[tuple[int, str, bytes]] = []
    for record in _complete_records(raw):
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
        elif isinstance(record, Message) and record.channel_id in channels:
            messages.append((record.log_time, channels[record.channel_id][0], bytes(record.data)))
    custom: dict[str, str] = {}
    try:
        custom = bag_custom_data(path)
    except Exception:  # noqa: BLE001 - metadata.yaml missing or damaged: nothing to carry over
        pass
    out = Path(out) if out is not None else path.with_name(path.name + "_recovered")
    topics = {topic: msgtype for topic, msgtype in channels.values()}
    if not topics:
        raise ValueError(f"{files[0]} holds no complete channel record: nothing to recover")
    custom["recovered_from"] = str(path)
    custom.update(_completed_recorder_metadata(custom.get("recorder"), [m[0] for m in messages]))
    with TrialBagWriter(out, topics, custom_data=custom) as bag:
        for t_ns, topic, data in sorted(messages, key=lambda m: m[0]):
            bag.write(topic, t_ns, data)
    return out


def _completed_recorder_metadata(recorder_json: str | None, stamps: list[int]) -> dict[str, str]:
    """The trial_recorder's ``recorder`` custom data of a bag whose recorder never stopped
    (killed): ``stop_time_ns`` / ``stop_time_utc`` become the last recorded message's stamp
    (the start time when there is none) and ``stop_reason`` says so. A complete entry, or
    none, is left as it is (empty dict: nothing to change)."""
    if not recorder_json:
        return {}
    try:
        rec = json.loads(recorder_json)
    except ValueError:
        return {}
    if not isinstance(rec, dict) or rec.get("stop_time_ns") is not None:
        return {}
    from datetime import datetime

    start = rec.get("start_time_ns")
    stop = max(stamps) if stamps else start
    if stop is None:
        return {}
    rec["stop_time_ns"] = int(stop)
    rec["stop_time_utc"] = datetime.fromtimestamp(int(stop) / 1e9, UTC).isoformat()
    rec["stop_reason"] = (
        "recovered: the recorder did not stop the bag (killed?); stop time = the last recorded message"
        if stamps
        else "recovered: no message recorded; stop time = start"
    )
    return {"recorder": metadata_json(**rec)}


def _yaml(data: Any) -> str:
    """Block-style YAML with libyaml's C emitter when available (fast enough per flush)."""
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    return yaml.dump(data, Dumper=dumper, default_flow_style=False, sort_keys=False, allow_unicode=True)


def metadata_json(**fields: Any) -> str:
    """Trial metadata as compact, key-sorted JSON (the form stored in ``custom_data``)."""
    return json.dumps(fields, sort_keys=True, separators=(",", ":"), default=str)


def software_version() -> dict[str, str]:
    """What produced a bag: the package version and, in a git checkout, ``git describe``."""
    import importlib.metadata
    import subprocess

    info = {"package": "mannequin"}
    try:
        info["version"] = importlib.metadata.version("mannequin")
    except importlib.metadata.PackageNotFoundError:
        info["version"] = "unknown"
    try:
        described = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
        info["git"] = described.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        info["git"] = "unknown"  # installed package: no repository around it
    return info


def bag_summary(path: str | Path) -> dict[str, Any]:
    """What ``ros2 bag info`` shows: per topic type and count, time span, custom data."""
    with _reader(path) as reader:
        topics = {name: {"type": info.msgtype, "count": info.msgcount} for name, info in reader.topics.items()}
        count = reader.message_count
        span = (reader.start_time, reader.end_time) if count else (0, 0)
    return {
        "path": str(path),
        "message_count": count,
        "start_ns": span[0],
        "duration_s": (span[1] - span[0]) / 1e9,
        "topics": topics,
        "custom_data": bag_custom_data(path),
    }


def main(argv: list[str] | None = None) -> int:
    """``python -m mannequin.recording info|recover BAG``: inspect or repair a trial bag
    on a machine without ``ros2 bag``. Exit code 1 with a message for an unreadable bag."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m mannequin.recording", description="Inspect or recover a trial bag (rosbag2, MCAP)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="topics, counts, time span and trial metadata")
    info.add_argument("bag", type=Path)
    info.add_argument("--json", action="store_true", help="machine-readable output")
    rec = sub.add_parser("recover", help="rebuild a complete bag from a damaged one")
    rec.add_argument("bag", type=Path)
    rec.add_argument("--out", type=Path, help="output bag (default: <bag>_recovered)")
    args = parser.parse_args(argv)
    try:
        if args.command == "recover":
            out = recover_bag(args.bag, args.out)
            print(f"recovered {bag_summary(out)['message_count']} messages into {out}")
            return 0
        summary = bag_summary(args.bag)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - rosbags' reader errors: say what to do
        print(f"error: {args.bag} is not readable ({exc}); try the 'recover' command", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(
        f"bag:       {summary['path']}\nmessages:  {summary['message_count']}\nduration:  {summary['duration_s']:.3f} s"
    )
    width = max((len(t) for t in summary["topics"]), default=0)
    for topic, t in summary["topics"].items():
        print(f"  {topic:<{width}}  {t['count']:>7}  {t['type']}")
    for key, value in summary["custom_data"].items():
        print(f"custom_data[{key}]: {value}")
    return 0
