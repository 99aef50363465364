# actuator_driver: the 27 linear actuators (the boards of type actuator in hardware.yaml, where
# their devices, the limits and the serial policy are). These values are also the node's defaults
# under `ros2 run` without a parameter file. `ros2 param set` checks a change; it takes effect at
# the next configure, activate or goal (diagnostics_rate_hz and autostart_retry_s are read-only).
actuator_driver:
  ros__parameters:
    state_rate_hz: 100.0          # JointState publishing and control loop rate [Hz] (>= 50 required)
    diagnostics_rate_hz: 2.0      # /diagnostics publishing rate [Hz]
    command_timeout_s: 5.0        # watchdog: no command/goal for this long while moving -> stop [s] (0 = off)
    default_tolerance_m: 0.0003   # goal tolerance when a goal gives 0 [m]
    default_timeout_s: 10.0       # goal timeout when a goal gives 0 [s]
    stuck_timeout_s: 0.5          # no progress toward a target for this long -> channel fault [s]
    stuck_min_speed_m_s: 0.0005   # slower than this counts as no progress [m/s]
    autostart_retry_s: 1.0        # period of autostart's configure retries while the boards do not answer [s]
