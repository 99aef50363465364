"""trial_recorder: records a trial's topics into a rosbag2 (MCAP) bag.

Services (std_srvs/Trigger, the bag settings come from parameters):
- ``/recorder/start``: open a new bag ``<bag_root>/<bag_prefix>_<UTC time>``; ``message`` is its path.
- ``/recorder/stop``: close the bag; ``message`` is its path.
Both answer ``success=false`` with the reason (already recording, not recording, directory
not writable) and the node keeps serving.

Every configured topic is subscribed at start-up with ``raw=True`` (CDR bytes, no
deserialisation), so starting a trial never waits for discovery; messages are written only
while recording, stamped with their receive time like ``ros2 bag record``. The bag is
checkpointed every ``flush_period_s`` (see :mod:`mannequin.recording.bag`), so a SIGKILL of
this process leaves a bag readable up to the last checkpoint.

Trial metadata in the bag's ``custom_data``: ``recorder`` (JSON: start/stop times, software
version, host, topics) and ``trial`` (the last JSON seen on ``metadata_topic``, published by
shape_commander: target, plan, ...). The metadata topic is recorded as a topic too.
"""

from __future__ import annotations

import importlib
import os
import socket
import sys
import threading
from datetime import UTC, datetime
from pathlib import Path

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String
from std_srvs.srv import Trigger

from mannequin.config import node_parameters
from mannequin.guards import answer_errors
from mannequin.nodes import declare_parameter, run_node
from mannequin.recording.bag import TrialBagWriter, metadata_json, software_version, typestore_for

NODE_NAME = "trial_recorder"
CONFIG_FILE = "trial_recorder.yaml"

_DESCRIPTIONS = {
    "bag_root": "directory under which each trial's bag directory is created (~ expanded)",
    "bag_prefix": "bag directory name prefix; the UTC start time is appended",
    "flush_period_s": "checkpoint period [s]: a killed recorder loses at most this much data",
    "compression": "MCAP chunk compression: none | zstd",
    "fsync": "fsync the bag at every checkpoint (also survives power loss)",
    "qos_depth": "subscription queue depth per recorded topic",
    "metadata_topic": "std_msgs/String JSON topic whose last message is stored as custom_data 'trial'",
    "topics": "recorded topics (absolute names), parallel to 'types'",
    "types": "message type of each recorded topic (pkg/msg/Name), parallel to 'topics'",
    "reliability": "subscription reliability of each topic: reliable | best_effort, parallel to 'topics'",
}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
#: ranges [from, to] of the numeric parameters (their descriptors)
_RANGES = {"flush_period_s": (0.01, 60.0), "qos_depth": (1, 10000)}
_READ_ONLY = {"topics", "types", "reliability", "qos_depth", "metadata_topic"}  # fixed by the subscriptions


def message_class(type_name: str):
    """The rclpy message class of ``pkg/msg/Name`` (ValueError naming it if not importable)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise ValueError(f"message type {type_name!r} is not of the form 'pkg/msg/Name'")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {type_name!r} is not installed: {exc}") from exc


class TrialRecorder(Node):
    """rclpy node around :class:`TrialBagWriter`; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        defaults = node_parameters(CONFIG_FILE, NODE_NAME)
        for name, description in _DESCRIPTIONS.items():
            if name not in defaults:
                raise ValueError(f"config/{CONFIG_FILE} has no parameter {name!r}")
            declare_parameter(self, name, defaults[name], description, name in _READ_ONLY, _RANGES.get(name))

        topics = list(self.get_parameter("topics").value)
        types = list(self.get_parameter("types").value)
        reliability = list(self.get_parameter("reliability").value)
        if not len(topics) == len(types) == len(reliability):
            raise ValueError(
                f"parameters 'topics' ({len(topics)}), 'types' ({len(types)}) and "
                f"'reliability' ({len(reliability)}) must have the same length"
            )
        bad = sorted(set(reliability) - set(_RELIABILITY))
        if bad:
            raise ValueError(f"parameter 'reliability' must hold reliable | best_effort, got {bad}")
        if len(set(topics)) != len(topics):
            raise ValueError(f"parameter 'topics' names a topic twice: {topics}")
        self.topic_types = dict(zip(topics, types))
        typestore_for(types)  # fail at start-up, not at the first trial, on an unknown type
        self._check_settings()

        self._lock = threading.Lock()
        self._bag: TrialBagWriter | None = None
        self._started_ns = 0
        self._trial_json: str | None = None
        self.last_bag_path: str = ""
        self._metadata_topic = self.get_parameter("metadata_topic").value
        self.incompatible_qos: dict[str, int] = {}  # topic -> incompatible-publisher events
        depth = self.get_parameter("qos_depth").value
        for (topic, type_name), rel in zip(self.topic_types.items(), reliability):
            qos = QoSProfile(depth=depth, reliability=_RELIABILITY[rel])
            # A publisher whose QoS cannot match would be silently missing from every bag.
            events = SubscriptionEventCallbacks(
                incompatible_qos=lambda info, t=topic, r=rel: self._on_incompatible_qos(t, r, info)
            )
            self.create_subscription(
                message_class(type_name),
                topic,
                lambda data, t=topic: self._on_message(t, data),
                qos,
                raw=True,
                event_callbacks=events,
            )
        self.create_service(
            Trigger, "/recorder/start", answer_errors(self._start, self.get_logger(), "/recorder/start")
        )
        self.create_service(Trigger, "/recorder/stop", answer_errors(self._stop, self.get_logger(), "/recorder/stop"))
        # A checkpoint holds the bag's lock, so messages wait in their subscriptions' DDS queues
        # (qos_depth each) while it writes.
        self._flush_timer = self.create_timer(self.get_parameter("flush_period_s").value, self._flush)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"ready: {len(self.topic_types)} topics, bags under {self._bag_root()}")

    def _on_incompatible_qos(self, topic: str, reliability: str, info) -> None:
        self.incompatible_qos[topic] = self.incompatible_qos.get(topic, 0) + 1
        self.get_logger().warning(
            f"{topic}: a publisher's QoS is incompatible with this {reliability} subscription "
            f"(policy id {info.last_policy_kind}); its messages are NOT recorded"
        )

    # -- parameters -------------------------------------------------------------------------
    def _check_settings(self) -> None:
        compression = self.get_parameter("compression").value
        if compression not in ("none", "zstd"):
            raise ValueError(f"parameter 'compression' must be 'none' or 'zstd', got {compression!r}")
        prefix = self.get_parameter("bag_prefix").value
        if not prefix or "/" in prefix:
            raise ValueError(f"parameter 'bag_prefix' must be a non-empty file name, got {prefix!r}")

    def _on_set_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for p in params:
            if p.name == "compression" and p.value not in ("none", "zstd"):
                return SetParametersResult(successful=False, reason="compression must be none | zstd")
            if p.name == "bag_prefix" and (not p.value or "/" in p.value):
                return SetParametersResult(successful=False, reason="bag_prefix must be a file name")
            if p.name == "flush_period_s":
                self._flush_timer.timer_period_ns = int(p.value * 1e9)
        return SetParametersResult(successful=True)

    def _bag_root(self) -> Path:
        return Path(os.path.expanduser(self.get_parameter("bag_root").value))

    # -- recording --------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self._bag is not None

    def _on_message(self, topic: str, data: bytes) -> None:
        t_ns = self.get_clock().now().nanoseconds
        with self._lock:
            if self._bag is None:
                return
            self._bag.write(topic, t_ns, data)
            if topic == self._metadata_topic:
                try:
                    self._trial_json = deserialize_message(data, String).data
                    self._bag.set_custom_data("trial", self._trial_json)
                except Exception as exc:  # noqa: BLE001 - a bad metadata message must not stop recording
                    self.get_logger().warning(f"unreadable {topic} message: {exc}")

    def _flush(self) -> None:
        with self._lock:
            if self._bag is None:
                return
            try:
                self._bag.flush()
            except OSError as exc:  # disk full, directory removed: keep serving, say so
                self.get_logger().error(f"checkpoint of {self._bag.path} failed: {exc}")

    def _recorder_metadata(self, stop_ns: int | None) -> str:
        return metadata_json(
            start_time_ns=self._started_ns,
            start_time_utc=datetime.fromtimestamp(self._started_ns / 1e9, UTC).isoformat(),
            stop_time_ns=stop_ns,
            software=self._software,
            host=socket.gethostname(),
            topics=self.topic_types,
            flush_period_s=self.get_parameter("flush_period_s").value,
        )

    def start_recording(self) -> tuple[bool, str]:
        """Open a new bag; returns (success, bag path or the reason of the failure)."""
        with self._lock:
            if self._bag is not None:
                return False, f"already recording into {self._bag.path}; call /recorder/stop first"
            now_ns = self.get_clock().now().nanoseconds
            stamp = datetime.fromtimestamp(now_ns / 1e9, UTC).strftime("%Y%m%dT%H%M%S_%fZ")
            root = self._bag_root()
            path = root / f"{self.get_parameter('bag_prefix').value}_{stamp}"
            try:
                root.mkdir(parents=True, exist_ok=True)
                if not os.access(root, os.W_OK | os.X_OK):
                    raise PermissionError(f"bag directory {root} is not writable")
                self._started_ns = now_ns
                if not hasattr(self, "_software"):
                    self._software = software_version()
                bag = TrialBagWriter(
                    path,
                    self.topic_types,
                    compression=self.get_parameter("compression").value,
                    fsync=self.get_parameter("fsync").value,
                    custom_data={"recorder": self._recorder_metadata(None)},
                )
                bag.open()
            except (OSError, ValueError) as exc:
                return False, f"cannot start recording in {root}: {exc}"
            self._bag = bag
            self._trial_json = None
            self.last_bag_path = str(path)
        self.get_logger().info(f"recording into {path}")
        return True, str(path)

    def stop_recording(self) -> tuple[bool, str]:
        """Close the bag; returns (success, bag path or the reason of the failure)."""
        with self._lock:
            bag = self._bag
            if bag is None:
                return False, "not recording; call /recorder/start first"
            self._bag = None
            try:
                bag.set_custom_data("recorder", self._recorder_metadata(self.get_clock().now().nanoseconds))
                bag.close()
            except OSError as exc:
                return False, f"closing {bag.path} failed: {exc} (readable up to its last checkpoint)"
        counts = ", ".join(f"{t}: {n}" for t, n in bag.counts.items() if n)
        self.get_logger().info(f"stopped {bag.path} ({counts or 'no messages'})")
        return True, str(bag.path)

    def _start(self, request, response):
        response.success, response.message = self.start_recording()
        return response

    def _stop(self, request, response):
        response.success, response.message = self.stop_recording()
        return response

    def destroy_node(self) -> None:
        if self._bag is not None:  # a clean shutdown (Ctrl-C, SIGTERM) closes the bag
            self.stop_recording()
        super().destroy_node()


def main(argv=None) -> int:
    # every callback is short (a raw message appended, a checkpoint, a bag opened or closed)
    return run_node(TrialRecorder, argv, executor="events")


if __name__ == "__main__":
    sys.exit(main())
