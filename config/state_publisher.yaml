# state_publisher: the robot's TF from the drivers' joint states (what robot_state_publisher does
# where ROS is installed). The URDF is generated from robot.yaml and hardware.yaml in this directory
# (`mannequin urdf` writes the same text to config/mannequin.urdf).
state_publisher:
  ros__parameters:
    robot_description: ""                 # URDF text; empty = generated from robot.yaml and hardware.yaml
    joint_state_topics: [/actuators/joint_states, /platforms/joint_states]
    publish_frequency: 20.0               # most /tf messages a second per joint-state topic [Hz]
