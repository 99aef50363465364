# Hardware layout, serial devices and firmware-emulator parameters.
# The paper gives the parts (27 linear actuators 0-20 mm / 30 N with sliding potentiometers,
# 2 steppers 1.8 deg/step 0.45 N m through screw-threaded flanges, pump 0.8 MPa, vacuum
# regulator, valves, jamming at -80 kPa within ~2 s). EVERYTHING ELSE HERE IS A NAMED
# ASSUMPTION of this project: board split, device paths, baud rates, speeds, lead pitch,
# noise, time constants. Change it here, not in code. The drivers' own settings (rates, tolerances,
# timeouts) are their parameter files: actuator_driver.yaml, stepper_driver.yaml, jamming_controller.yaml.
# Device paths: "{user}" is replaced by the login name (mock_hardware symlinks its ptys there).

limits:                       # enforced by the drivers BEFORE anything is sent (and checked by the emulator)
  stroke_min_m: 0.0           # paper: stroke 0-20 mm
  stroke_max_m: 0.020
  thrust_max_n: 30.0          # paper: max thrust 30 N
  bar_pressure_min_pa: -80000.0   # paper: jamming at -80 kPa
  bar_pressure_max_pa: 0.0
  pump_max_pa: 800000.0       # paper: pump up to 0.8 MPa
  platform_min_m: 0.0         # platform travel: robot.yaml's steppers (travel_min_m/travel_max_m) when that
  platform_max_m: 0.069       #   file lists them, these values only where it does not (same 0..69 mm)
  platform_force_max_n: 400.0 # assumption: axial force limit sent to the stepper board

boards:
  # Baud: a 16-channel READ_STATE reply is ~225 bytes = 2.3 ms at 1 Mbaud (19.5 ms at
  # 115200, too slow for >= 50 Hz state with commands interleaved): assume 1 Mbaud.
  # Assumption: 27 potentiometers need 27 ADC inputs; an Arduino-Mega class board has 16,
  # so the actuators are split over two boards.
  actuators_a:
    type: actuator
    device: /tmp/mannequin_{user}/actuators_a
    baud: 1000000
    joints: [patch_01, patch_02, patch_03, patch_04, patch_05, patch_06, patch_07, patch_08,
             patch_09, patch_10, patch_11, patch_12, patch_13, patch_14, patch_15, patch_16]
  actuators_b:
    type: actuator
    device: /tmp/mannequin_{user}/actuators_b
    baud: 1000000
    joints: [patch_17, patch_18, patch_19, patch_20, patch_21, patch_22, patch_23, patch_24,
             patch_25, patch_26, patch_27]
  steppers:
    type: stepper
    device: /tmp/mannequin_{user}/steppers
    baud: 1000000
    joints: [platform_left, platform_right]
  pneumatics:
    type: pneumatic
    device: /tmp/mannequin_{user}/pneumatics
    baud: 1000000
    # bars: taken from config/robot.yaml when it lists jamming bars, else two per patch:
    bars_per_patch: [a, b]    # -> patch_01_a, patch_01_b, ..., patch_27_b (54 bars)

scanner:                      # the 3D scanner: the frame_id of its clouds (/scanner/cloud) and that frame's pose
  frame_id: scanner           #   in mannequin_base (REP 105: the URDF's fixed joint mannequin_base -> scanner,
  pose_xyz_m: [0.0, 0.0, 0.0] #   on /tf_static). A hand-held scanner has no fixed pose: /scan/evaluate registers
  pose_rpy_rad: [0.0, 0.0, 0.0]  # its clouds to the target. The mock's clouds (random_pose false) lie on the skin.

serial:                       # host-side request/response policy (assumptions)
  timeout_s: 0.05             # reply timeout per attempt before replies are timed, and its floor
  timeout_max_s: 0.5          # ceiling of the timeout from measured latency (smoothed + 4 deviations, RFC 6298)
  retries: 2                  # extra attempts per request (same seq)
  backoff_initial_s: 0.1      # reconnect backoff after unplug, doubled per failure
  backoff_max_s: 2.0
  firmware_watchdog_s: 1.0    # board stops by itself after this long without a request
  slow_reply_warn_s: 0.02     # replies slower than this -> WARN
  health_window_s: 2.0        # retries/CRC errors within this window -> WARN
  fault_after_misses: 3       # ERROR only after this many consecutive requests without a reply (fewer: WARN)

emulator:
  firmware_version: [1, 0, 0]
  actuator:
    speed_m_s: 0.010          # assumption: 10 mm/s rod speed
    accel_m_s2: 0.1
    pot_noise_m: 0.00002      # potentiometer noise (1 sigma) 20 um
    adc_bits: 10              # 10-bit ADC over the 20 mm stroke -> 19.5 um steps
    load_stiffness_n_m: 500.0 # skin/patch reaction: 10 N at full stroke
    load_noise_n: 0.2
    initial_position_m: 0.0
  stepper:
    step_angle_deg: 1.8       # paper
    microsteps: 1
    lead_m: 0.002             # assumption: 2 mm per revolution lead screw -> 10 um per step
    holding_torque_nm: 0.45   # paper
    screw_efficiency: 0.3     # assumption: trapezoidal lead screw
    speed_m_s: 0.020
    accel_m_s2: 0.2
    friction_n: 20.0
    initial_position_m: 0.0   # true carriage position at power-up (board not homed)
    homing_speed_m_s: 0.020
  pneumatic:
    pump_tau_s: 0.3           # pump outlet first-order time constant
    vacuum_per_supply: 0.15   # regulator (ejector) vacuum capability: -0.15 Pa per Pa supply
    bar_tau_s: 0.55           # bar evacuation time constant: -80 kPa within ~2 s (paper)
    vent_tau_s: 0.2
    leak_tau_s: 600.0         # healthy bar leak time constant
    band_pa: 1000.0           # firmware closed-loop band around the setpoint
    sensor_noise_pa: 100.0
    sensor_lsb_pa: 50.0
  reply_delay_s: 0.0005       # firmware turnaround
  emulate_baud: true          # add len(bytes) * 10 / baud transmission time to every reply
