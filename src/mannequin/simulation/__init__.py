"""The robot in simulation, without ROS: the firmware of the three boards on pseudo-terminals
(:mod:`.emulator`), the skin of a perturbed robot (:mod:`.robot`) and the hand-held 3D scanner
(:mod:`.scanner`). ``mock_hardware`` serves them; the drivers cannot tell the emulated boards
from real ones.
"""
