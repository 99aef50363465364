"""``stepper_driver``: the two platform steppers over serial, as a lifecycle node.

Same interfaces as :mod:`mannequin.nodes.actuator_driver` under ``/platforms``:
sub ``/platforms/commands`` (Float64MultiArray, [platform_left, platform_right] in m),
pub ``/platforms/joint_states``, action ``/platforms/move`` (MoveActuators),
srv ``/platforms/stop`` (Trigger), ``/diagnostics``. Positions are the boards' step
counts times the step length (open loop); on activate the boards home to their limit
switches first when ``home_on_activate`` is true and a board is not homed.
"""

from __future__ import annotations

from mannequin.hardware.drivers import DeviceError
from mannequin.hardware.protocol import Flag
from mannequin.nodes import log_setup_failure
from mannequin.nodes.actuator_driver import MotionDriverNode, declare, run


class StepperDriverNode(MotionDriverNode):
    board_type = "stepper"
    prefix = "/platforms"
    params_file = "stepper_driver.yaml"

    def __init__(self, node_name: str = "stepper_driver", **kwargs):
        super().__init__(node_name, **kwargs)

    def extra_parameters(self, d: dict) -> None:
        self.p["home_on_activate"] = declare(
            self, "home_on_activate", bool(d.get("home_on_activate", True)), "home unhomed platforms on activate"
        )
        self.p["home_timeout_s"] = declare(
            self, "home_timeout_s", float(d.get("home_timeout_s", 20.0)), "homing must finish within this time [s]"
        )

    def prepare_activation(self) -> bool:
        g = self.group
        if not self.get_parameter("home_on_activate").value:
            return True
        g.poll()
        if all(b.last is not None and b.last.has(Flag.HOMED).all() for b in g.boards):
            return True
        self.get_logger().info("homing platforms")
        try:
            ok = g.home(timeout_s=self.get_parameter("home_timeout_s").value)
        except DeviceError as exc:
            log_setup_failure(self, f"homing failed: {exc}")
            return False
        if not ok:
            log_setup_failure(self, "homing did not finish in time")
        return ok


def main(args=None) -> int:
    return run(StepperDriverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
