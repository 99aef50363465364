# jamming_controller: pump, vacuum regulator and bar valves (the board of type pneumatic in
# hardware.yaml). These values are also the node's defaults under `ros2 run` without a parameter
# file. `ros2 param set` checks a change; it takes effect at the next configure, activate or request
# (diagnostics_rate_hz and autostart_retry_s are read-only).
jamming_controller:
  ros__parameters:
    state_rate_hz: 20.0           # /jamming/state publishing rate [Hz]
    diagnostics_rate_hz: 2.0      # /diagnostics publishing rate [Hz]
    pump_pa: 600000.0             # pump outlet setpoint while active [Pa] (assumption; below the 0.8 MPa limit)
    regulator_pa: -80000.0        # vacuum line setpoint [Pa], in [-80 kPa, 0]
    tolerance_pa: 2000.0          # a bar is settled when |p - setpoint| <= this [Pa]
    jam_threshold_pa: -20000.0    # settled bars with a setpoint below this count as jammed [Pa]
    default_timeout_s: 5.0        # settle wait when a request gives 0 [s]; also the leak/unreached warning time
    leak_warn_s: 0.5              # a settled bar out of band this long -> leak warning [s]
    autostart_retry_s: 1.0        # period of autostart's configure retries while the board does not answer [s]
