# trial_recorder: rosbag2 (MCAP) recording of trials, written with the rosbags library.
# topics[i] is recorded with message type types[i] and subscription reliability
# reliability[i] (ROS parameters have no maps, hence parallel lists). A reliable subscription
# does not match a best-effort publisher (the recorder logs a warning naming the topic if one
# appears): set best_effort for topics whose publishers use sensor-data QoS. The recorder subscribes at start-up, so a trial started a moment after a
# publisher appears loses nothing to discovery; messages are written only between
# /recorder/start and /recorder/stop.
trial_recorder:
  ros__parameters:
    bag_root: ~/mannequin_trials    # bags go to <bag_root>/<bag_prefix>_<UTC time>/ (~ expanded)
    bag_prefix: trial
    flush_period_s: 1.0             # checkpoint period: a SIGKILL loses at most this much [s]
    compression: none               # none | zstd (MCAP chunk compression)
    fsync: true                     # fsync every checkpoint (survives power loss, not only a kill)
    qos_depth: 100                  # subscription queue depth per topic
    metadata_topic: /trial/metadata # std_msgs/String JSON from shape_commander; copied into custom_data
    topics:
      - /actuators/commands
      - /actuators/joint_states
      - /platforms/commands
      - /platforms/joint_states
      - /jamming/state
      - /deformation/skin
      - /scanner/cloud
      - /scan/error_cloud
      - /trial/result
      - /trial/round
      - /trial/metadata
      - /diagnostics
    types:
      - std_msgs/msg/Float64MultiArray
      - sensor_msgs/msg/JointState
      - std_msgs/msg/Float64MultiArray
      - sensor_msgs/msg/JointState
      - mannequin_interfaces/msg/JammingState
      - visualization_msgs/msg/Marker
      - sensor_msgs/msg/PointCloud2
      - sensor_msgs/msg/PointCloud2
      - std_msgs/msg/String
      - std_msgs/msg/String
      - std_msgs/msg/String
      - diagnostic_msgs/msg/DiagnosticArray
    reliability:
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
      - reliable
