# The node graph of the robot PC: what launch_scripts/mannequin.launch.py (ros2 launch) and
# mannequin_launch (the project's own launcher, where ros2 launch is absent) both read and start.
#
# Per node:
#   executable   console script / `ros2 run mannequin <executable>`
#   params       parameter files in config/ (share/mannequin/config when installed), in order;
#                a listed file that does not exist yet is skipped with a warning (the node then
#                uses its built-in defaults)
#   parameters   single overrides (applied after the files)
#   mock_only    started only with --mock / mock:=true
#   ready        readiness: `services` all advertised, and/or `lifecycle: active` (the node's
#                /<name>/get_state reports active; lifecycle nodes get autostart: true)
#   respawn      restart the node when it exits (default false), at most `respawn_max` times
#                (default 3) after `respawn_delay_s` (default 1.0); a node that is not restarted
#                is reported and the rest of the graph keeps running. Drivers stop their boards on
#                (re)connect and move only on a new command.
ready_timeout_s: 60.0    # the whole graph must be ready within this time
nodes:
  - name: mock_hardware
    executable: mock_hardware
    params: [mock_hardware.yaml]
    mock_only: true
    ready: {services: [/mock_hardware/clear_faults]}
  - name: actuator_driver
    executable: actuator_driver
    params: [actuator_driver.yaml]
    parameters: {autostart: true}
    ready: {lifecycle: active}
    respawn: true
  - name: stepper_driver
    executable: stepper_driver
    params: [stepper_driver.yaml]
    parameters: {autostart: true}
    ready: {lifecycle: active}
    respawn: true
  - name: state_publisher
    executable: state_publisher
    params: [state_publisher.yaml]
    ready: {services: [/state_publisher/get_parameters]}
    respawn: true
  - name: jamming_controller
    executable: jamming_controller
    params: [jamming_controller.yaml]
    parameters: {autostart: true}
    ready: {lifecycle: active}
    respawn: true
  - name: deformation_predictor
    executable: deformation_predictor
    params: [deformation_predictor.yaml]
    ready: {services: [/deformation/predict]}
    respawn: true
  - name: scan_evaluator
    executable: scan_evaluator
    params: [scan_evaluator.yaml]
    ready: {services: [/scan/evaluate]}
    respawn: true
  - name: shape_commander
    executable: shape_commander
    params: [shape_commander.yaml]
    ready: {services: [/plan, /estop]}
    respawn: true
  - name: trial_recorder
    executable: trial_recorder
    params: [trial_recorder.yaml]
    ready: {services: [/recorder/start, /recorder/stop]}
    respawn: true
