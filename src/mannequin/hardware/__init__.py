"""Robot hardware without ROS: the serial protocol (:mod:`.protocol`), the hardware config
(:mod:`.config`), pyserial board clients (:mod:`.drivers`), driver-side supervision of
motion and jamming (:mod:`.supervisor`) and the firmware emulator on ptys (:mod:`.emulator`).
"""
