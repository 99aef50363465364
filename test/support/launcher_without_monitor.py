"""mannequin_launch whose ProcessMonitor cannot start (as when rclpy cannot create the
launcher's own node): test_launching checks that it says so and still supervises."""

import sys

from mannequin import launching


class _NoMonitor:
    def __init__(self, *args, **kwargs):
        raise RuntimeError("rcl node creation failed (test)")


launching.ProcessMonitor = _NoMonitor  # type: ignore[misc,assignment]

if __name__ == "__main__":
    sys.exit(launching.main(sys.argv[1:]))
