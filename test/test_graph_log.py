"""The whole mock graph started and stopped with nothing wrong: its log has no ERROR line.

A retry that is expected (the drivers configuring before the emulator's boards answer) is
a WARN; a node that publishes while it shuts down is not an error either. A real failure
still logs ERROR (the node tests check those paths)."""

import re
import time

from test_imitate_integration import NODES, start_mock_graph


def test_the_graph_starts_and_stops_without_an_error_line(tmp_path):
    g, _, _ = start_mock_graph(tmp_path, NODES)
    try:
        # every node up and logging (the launcher's readiness looks at services on the ROS graph,
        # which another graph in the same domain can answer for a node still importing)
        deadline = time.monotonic() + 120.0
        while not all(f"[{n}] [INFO]" in g.log() for n in NODES):
            assert time.monotonic() < deadline and g.alive(), g.log()[-3000:]
            time.sleep(0.5)
        time.sleep(3.0)  # the state and diagnostics timers run; nothing is wrong
        assert g.alive(), g.log()[-3000:]
    finally:
        rc = g.stop()
    log = g.log()
    lines = log.splitlines()
    bad = [
        i
        for i, line in enumerate(lines)
        if re.search(r"\[ERROR\]|Traceback|context is invalid|Failed to publish|never retrieved", line)
    ]
    assert not bad, "\n\n".join("\n".join(lines[max(0, i - 2) : i + 12]) for i in bad[:6])
    assert "graph ready" in log and rc == 0, log[-3000:]
