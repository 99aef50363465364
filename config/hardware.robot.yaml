# Robot PC profile, merged over hardware.yaml (`hardware:=robot` / `mannequin_launch --hardware
# robot` / the drivers' parameter hardware_profile: robot). Only what differs from the mock's
# layout is here. The by-id names are placeholders: replace each with its board's entry of
# `ls -l /dev/serial/by-id/` (stable across reboots and USB ports, unlike /dev/ttyACM*).
boards:
  actuators_a:
    device: /dev/serial/by-id/usb-REPLACE_WITH_ACTUATORS_A_SERIAL-if00
  actuators_b:
    device: /dev/serial/by-id/usb-REPLACE_WITH_ACTUATORS_B_SERIAL-if00
  steppers:
    device: /dev/serial/by-id/usb-REPLACE_WITH_STEPPERS_SERIAL-if00
  pneumatics:
    device: /dev/serial/by-id/usb-REPLACE_WITH_PNEUMATICS_SERIAL-if00
