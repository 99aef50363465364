"""rosbag2 (MCAP) trial recording without ROS: see :mod:`mannequin.recording.bag`."""

from mannequin.recording.bag import (  # noqa: F401 - the room's public API
    TrialBagWriter,
    bag_custom_data,
    bag_message_counts,
    read_bag,
    recover_bag,
    typestore_for,
)
