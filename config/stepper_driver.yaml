# stepper_driver: the two platform steppers (the board of type stepper in hardware.yaml). These
# values are also the node's defaults under `ros2 run` without a parameter file. `ros2 param set`
# checks a change; it takes effect at the next configure, activate or goal (diagnostics_rate_hz
# and autostart_retry_s are read-only).
stepper_driver:
  ros__parameters:
    state_rate_hz: 100.0          # JointState publishing and control loop rate [Hz] (>= 50 required)
    diagnostics_rate_hz: 2.0      # /diagnostics publishing rate [Hz]
    command_timeout_s: 10.0       # watchdog: no command/goal for this long while moving -> stop [s] (0 = off)
    default_tolerance_m: 0.0002   # goal tolerance when a goal gives 0 [m] (at least one step counts)
    default_timeout_s: 20.0       # goal timeout when a goal gives 0 [s]
    stuck_timeout_s: 0.5          # no progress toward a target for this long -> channel fault [s]
    stuck_min_speed_m_s: 0.0005   # slower than this counts as no progress [m/s]
    home_on_activate: true        # home unhomed platforms to their limit switches on activate
    home_timeout_s: 20.0          # homing must finish within this time [s]
    autostart_retry_s: 1.0        # period of autostart's configure retries while the board does not answer [s]
