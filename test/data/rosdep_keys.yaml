# The dependency keys package.xml may use, as read from ros/rosdistro at the commit below:
# rosdep keys (rosdep/python.yaml) with their rule on Ubuntu 24.04 noble, and ROS packages
# released in Jazzy (jazzy/distribution.yaml). test_package_manifest.py checks package.xml
# and the imports of src/ and launch_scripts/ against this file. To add a key, look it up in
# rosdistro (or `rosdep resolve <key>` on the robot PC) and add it here with its source.
rosdistro_commit: 8468e88ccd523427f9131e39d2af0938f1c298b2
rosdep:        # key: its rule on noble (apt package, or pip:<name>)
  python3-numpy: python3-numpy
  python3-scipy: python3-scipy
  python3-yaml: python3-yaml
  python3-serial: python3-serial
  python3-matplotlib: python3-matplotlib
  python3-numba: python3-numba
  python3-pytest: python3-pytest
  python3-pytest-xdist: python3-pytest-xdist
  python3-hypothesis: python3-hypothesis
  python3-trimesh-pip: pip:trimesh
  python3-open3d-pip: pip:open3d
  python3-rosbags-pip: pip:rosbags
  python-cobs-pip: pip:cobs
ros_packages:  # released in jazzy/distribution.yaml
  [rclpy, rcl_interfaces, ament_index_python, std_msgs, std_srvs, sensor_msgs, geometry_msgs, shape_msgs,
   visualization_msgs, tf2_msgs, diagnostic_msgs, lifecycle_msgs, action_msgs, launch, launch_ros, urdfdom_py]
workspace: [mannequin_interfaces]   # built from source beside mannequin (src/mannequin_interfaces)
# import name -> the key that installs it
imports:
  numpy: python3-numpy
  scipy: python3-scipy
  yaml: python3-yaml
  serial: python3-serial
  matplotlib: python3-matplotlib
  numba: python3-numba
  trimesh: python3-trimesh-pip
  open3d: python3-open3d-pip
  rosbags: python3-rosbags-pip
  cobs: python-cobs-pip
  rclpy: rclpy
  rcl_interfaces: rcl_interfaces
  ament_index_python: ament_index_python
  std_msgs: std_msgs
  std_srvs: std_srvs
  sensor_msgs: sensor_msgs
  geometry_msgs: geometry_msgs
  shape_msgs: shape_msgs
  visualization_msgs: visualization_msgs
  tf2_msgs: tf2_msgs
  diagnostic_msgs: diagnostic_msgs
  lifecycle_msgs: lifecycle_msgs
  action_msgs: action_msgs
  launch: launch
  launch_ros: launch_ros
  mannequin_interfaces: mannequin_interfaces
# imports rosdistro has no key for (absent from rosdep/*.yaml at the commit above): installed
# by pip from requirements.txt, the distribution name given here
pip_only:
  distributed: distributed
  mcap: mcap
