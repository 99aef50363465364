"""Every custom interface: serialisation round trip, and a real round trip across two OS
processes for every service and action type."""

import math
from pathlib import Path

import pytest
from conftest import wait_for_service
from rclpy.serialization import deserialize_message, serialize_message

from mannequin.nodes.action_client import ActionClient
from mannequin_interfaces.action import ImitateBody, MoveActuators
from mannequin_interfaces.msg import JammingState, RegionError
from mannequin_interfaces.srv import (
    CaptureScan,
    EvaluateScan,
    PlanImitation,
    PredictDeformation,
    SetJamming,
)

ECHO = str(Path(__file__).parent / "support" / "echo_server.py")
IFACE_DIR = Path(__file__).resolve().parents[1] / "src" / "mannequin_interfaces"


def test_every_declared_interface_is_generated():
    """The rosidl build produced a Python type for every .msg/.srv/.action file."""
    import importlib

    files = (
        sorted(IFACE_DIR.glob("msg/*.msg"))
        + sorted(IFACE_DIR.glob("srv/*.srv"))
        + sorted(IFACE_DIR.glob("action/*.action"))
    )
    assert len(files) >= 9
    for f in files:
        mod = importlib.import_module(f"mannequin_interfaces.{f.parent.name}")
        assert hasattr(mod, f.stem), f"{f.name} has no generated type"


def test_every_field_is_documented_with_a_comment():
    for f in list(IFACE_DIR.glob("*/*.msg")) + list(IFACE_DIR.glob("*/*.srv")) + list(IFACE_DIR.glob("*/*.action")):
        for line in f.read_text().splitlines():
            s = line.strip()
            if not s or s.startswith("#") or s == "---" or "=" in s.split("#")[0]:
                continue
            if s.startswith(("bool success", "string message", "std_msgs/Header header")):
                continue
            assert "#" in s, f"{f.name}: field without a comment: {s!r}"


def test_every_response_has_success_and_message():
    for srv in (SetJamming, CaptureScan, PredictDeformation, EvaluateScan, PlanImitation):
        fields = srv.Response.get_fields_and_field_types()
        assert fields.get("success") == "boolean" and fields.get("message") == "string", srv
    for act in (MoveActuators, ImitateBody):
        fields = act.Result.get_fields_and_field_types()
        assert fields.get("success") == "boolean" and fields.get("message") == "string", act


@pytest.mark.parametrize(
    "msg",
    [
        JammingState(
            bar_names=["patch_01_a", "patch_01_b"],
            pressure_pa=[-80000.0, -1.5],
            setpoint_pa=[-80000.0, 0.0],
            jammed=[True, False],
            settled=[True, False],
            settle_time_s=[1.9, math.nan],
            supply_pressure_pa=8e5,
        ),
        RegionError(region="neck", point_count=1234, mean_m=1e-3, rms_m=2e-3, p95_m=3e-3, max_m=4e-3),
        PredictDeformation.Request(
            joint_positions=[0.01] * 29, bar_names=["a"], bar_pressure_pa=[-4e4], tolerance_m=5e-4, fidelity="coupled"
        ),
        EvaluateScan.Response(success=True, regions=[RegionError(region="back", max_m=0.5)]),
        MoveActuators.Feedback(joint_names=["patch_01"], positions=[0.005], max_error_m=1e-4),
        ImitateBody.Result(success=False, message="refused", failed_stage="plan"),
    ],
)
def test_serialisation_round_trip(msg):
    back = deserialize_message(serialize_message(msg), type(msg))
    for field in msg.get_fields_and_field_types():
        a, b = getattr(msg, field), getattr(back, field)
        if isinstance(a, float) and math.isnan(a):
            assert math.isnan(b)
        elif field == "settle_time_s":
            assert [x for x in a if not math.isnan(x)] == [x for x in b if not math.isnan(x)]
        else:
            assert list(a) == list(b) if hasattr(a, "__len__") and not isinstance(a, str) else a == b, field


def test_round_trip_across_processes(launcher, graph):
    server = launcher.start(ECHO)
    launcher.wait_until(lambda: "echo server ready" in server.log(), what="echo server")
    node = graph.node("echo_client")

    def call(srv, name, req):
        client = wait_for_service(node, srv, name)
        return graph.wait_for(client.call_async(req))

    r = call(SetJamming, "echo/set_jamming", SetJamming.Request(bar_names=["a", "b"], pressure_pa=[-80000.0, -40000.0]))
    assert r.success and list(r.bar_names) == ["a", "b"] and list(r.settle_time_s) == [2.0, 1.0]
    r = call(
        CaptureScan, "echo/capture_scan", CaptureScan.Request(spacing_m=5e-4, noise_m=1e-4, save_path="/tmp/x.ply")
    )
    assert r.success and r.path == "/tmp/x.ply" and r.cloud.width == 5 and r.scanner_pose.translation.x == 1e-4
    r = call(
        PredictDeformation,
        "echo/predict",
        PredictDeformation.Request(joint_positions=[0.0] * 28 + [0.012], bar_names=["x"], bar_pressure_pa=[-8e4]),
    )
    assert r.success and r.fidelity_used == "laplacian" and r.max_displacement_m == 0.012
    assert list(r.stage_names) == ["x"] and list(r.stage_times_s) == [-8e4]
    req = EvaluateScan.Request(scan_path="s.ply", target_path="t.ply")
    req.scan.data = bytes(range(7))
    r = call(EvaluateScan, "echo/evaluate", req)
    assert r.message == "s.ply|t.ply" and r.regions[0].region == "neck" and r.regions[0].point_count == 7
    r = call(
        PlanImitation,
        "echo/plan",
        PlanImitation.Request(measurement_names=["shoulder_width"], measurement_values=[0.4], method="per_patch"),
    )
    assert list(r.joint_names) == ["shoulder_width"] and list(r.joint_positions) == [0.8] and r.message == "per_patch"

    for action, name, goal, check in (
        (
            MoveActuators,
            "echo/move",
            MoveActuators.Goal(joint_names=["patch_01"], positions=[0.009]),
            lambda res, fbs: (
                res.outcome == MoveActuators.Result.REACHED
                and list(res.final_positions) == [0.009]
                and [round(f.positions[0], 6) for f in fbs] == [0.003, 0.006, 0.009]
            ),
        ),
        (
            ImitateBody,
            "echo/imitate",
            ImitateBody.Goal(target_path="body.ply", tolerance_m=1e-3),
            lambda res, fbs: (
                res.message == "body.ply"
                and abs(res.achieved_hausdorff_m - math.pi * 1e-3) < 1e-12
                and [f.stage for f in fbs] == ["plan", "predict"]
            ),
        ),
    ):
        client = ActionClient(node, action, name)
        assert client.wait_for_server(timeout_sec=20)
        feedback = []
        gh = graph.wait_for(
            client.send_goal_async(goal, feedback_callback=lambda m, fb=feedback: fb.append(m.feedback))
        )
        assert gh.accepted
        result = graph.wait_for(gh.get_result_async()).result
        assert result.success and check(result, feedback), (name, result, feedback)
