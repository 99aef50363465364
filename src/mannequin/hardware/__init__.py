"""Robot hardware without ROS, host side: the serial protocol (:mod:`.protocol`), the hardware
config (:mod:`.config`), pyserial board clients (:mod:`.drivers`) with their reply timeout
(:mod:`.reply_timeout`), and driver-side supervision of motion and jamming (:mod:`.supervisor`).
The boards' simulated side is :mod:`mannequin.simulation`.
"""
