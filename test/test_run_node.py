"""run_node: a callback exception is logged and survived; only building the node stops it."""

import time

import pytest
from conftest import REPO, wait_for_service
from std_srvs.srv import Trigger

SCRIPT = str(REPO / "test" / "support" / "raising_node.py")


def test_a_raising_callback_is_logged_and_the_node_keeps_serving(launcher, graph):
    proc = launcher.start(SCRIPT)
    helper = graph.node("raising_client")
    ok = wait_for_service(helper, Trigger, "/raising/ok")
    boom = wait_for_service(helper, Trigger, "/raising/boom")
    launcher.wait_until(lambda: "a callback raised RuntimeError: timer bug" in proc.log(), 20.0, "timer bug logged")
    r = graph.wait_for(boom.call_async(Trigger.Request()))
    assert not r.success and r.message == "internal error: ZeroDivisionError: service bug"
    time.sleep(0.3)
    r = graph.wait_for(ok.call_async(Trigger.Request()))
    assert r.success and int(r.message.split()[1]) > 2  # the timer kept running after raising
    proc.check_alive()
    assert "Traceback" in proc.log()  # the bug is logged with its traceback


def test_a_configuration_error_at_start_up_exits_1(launcher, tmp_path):
    script = tmp_path / "bad_node.py"
    script.write_text(
        "import sys\nfrom mannequin.nodes import run_node\n"
        "def BadNode():\n    raise ValueError('parameter x must be > 0')\n"
        "sys.exit(run_node(BadNode, sys.argv))\n"
    )
    proc = launcher.start(str(script))
    assert proc.proc.wait(timeout=30) == 1
    assert "[BadNode] error: parameter x must be > 0" in proc.log()


def test_an_unknown_executor_is_refused_before_ros_starts():
    from mannequin.nodes import run_node

    with pytest.raises(ValueError, match="executor must be multi_threaded \\| events"):
        run_node(lambda: None, args=[], executor="single")


def test_throttled_sends_the_first_call_then_at_most_once_a_period():
    from mannequin.nodes import throttled

    clock = [100.0]
    sent = []
    send = throttled(sent.append, period_s=0.2, clock=lambda: clock[0])
    for t, n in ((100.0, 1), (100.1, 2), (100.19, 3), (100.2, 4), (100.25, 5), (100.5, 6)):
        clock[0] = t
        send(n)
    assert sent == [1, 4, 6]
