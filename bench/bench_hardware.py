"""Hardware link benchmark over real ptys to the firmware emulator.

Measures, with the emulator adding the wire time of every reply at the configured baud
(``emulator.emulate_baud``), for 1 Mbaud (the configured value) and 115200 baud:

* request round trip p50 / p99 per command (GET_VERSION, READ_STATE of a 16-channel
  actuator board, READ_PRESSURES of the 54-bar board);
* command-to-feedback latency: from sending SET_TARGETS until a READ_STATE (polled as
  the driver does) reports the new target, and until it shows the rod moving (physics:
  2 ADC steps at 0.1 m/s^2 take ~28 ms, so this one includes the actuator's inertia);
* achieved state rate: ``MotionGroup.poll()`` of both actuator boards back to back, and
  the JointState rate published by the ``actuator_driver`` node at ``state_rate_hz`` = 100.

Writes results/bench/hardware_latency.csv, hardware_rate.csv, hardware_latency.png.
"""

from __future__ import annotations

import csv
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from mannequin.config import node_parameters
from mannequin.hardware import protocol as P
from mannequin.hardware.config import default_config_path, load_config
from mannequin.hardware.drivers import boards_from_config
from mannequin.hardware.supervisor import MotionGroup
from mannequin.plotting import pyplot, save
from mannequin.simulation.emulator import EmulatedRobot

OUT = Path("results/bench")


def _round_trips(board, cmd, n):
    lat = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        board.link.request(cmd)
        lat[i] = time.perf_counter() - t
    return lat


def _command_to_feedback(board, n, rng):
    """SET_TARGETS -> first READ_STATE reporting the target, and showing motion [s]."""
    ack, seen, moved = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        start = board.read_state().position_m
        tgt = np.clip(start + rng.choice([-1, 1]) * 0.004, 0.0, 0.02)
        tgt = np.where(np.abs(tgt - start) < 0.003, 0.02 - start, tgt)
        t0 = time.perf_counter()
        board.set_targets(tgt)
        ack[i] = time.perf_counter() - t0
        got_target = got_motion = None
        while got_motion is None and time.perf_counter() - t0 < 1.0:
            r = board.read_state()
            now = time.perf_counter() - t0
            if got_target is None and np.allclose(r.target_m, np.round(tgt * 1e6) * 1e-6, atol=1e-9):
                got_target = now
            if np.max(np.abs(r.position_m - start)) >= 2 * (0.02 / 1023):
                got_motion = now
        seen[i], moved[i] = got_target, got_motion if got_motion is not None else np.nan
        board.stop()
    return ack, seen, moved


def _node_rate(cfg_path: Path, devdir: str, seconds: float = 3.0) -> tuple[float, float]:
    """JointState messages per second from an in-process actuator_driver, and period p99 [s]."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from mannequin.nodes.actuator_driver import MotionDriverNode

    # a private graph: no other process on this machine shares the topic
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx)
    stamps = []
    try:
        node = MotionDriverNode(
            context=ctx,
            parameter_overrides=[
                Parameter("config_file", value=str(cfg_path)),
                Parameter("device_dir", value=devdir),
                Parameter("autostart", value=True),
                Parameter("state_rate_hz", value=100.0),
            ],
        )
        sub_node = rclpy.create_node("bench_js_sub", context=ctx)
        sub_node.create_subscription(
            JointState, "/actuators/joint_states", lambda m: stamps.append(time.perf_counter()), 100
        )
        # as in deployment: the driver on its own multi-threaded executor, the subscriber apart
        ex = MultiThreadedExecutor(num_threads=4, context=ctx)
        ex.add_node(node)
        ex_sub = SingleThreadedExecutor(context=ctx)
        ex_sub.add_node(sub_node)
        threads = [threading.Thread(target=e.spin, daemon=True) for e in (ex, ex_sub)]
        for t in threads:
            t.start()
        time.sleep(seconds + 1.0)
        ex_sub.shutdown()
        ex.shutdown()
        for n in (node, sub_node):
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    s = np.asarray(stamps)
    s = s[s >= s[-1] - seconds] if s.size else s
    if s.size < 2:
        return 0.0, float("nan")
    return (s.size - 1) / (s[-1] - s[0]), float(np.percentile(np.diff(s), 99))


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    lat_rows, rate_rows, curves = [], [], {}
    import yaml

    for baud in (1000000, 115200):
        over = {"emulator": {"emulate_baud": True}, "boards": {}}
        base = load_config()
        for name in base["boards"]:
            over["boards"][name] = {"baud": baud}
        cfg = load_config(overrides=over)
        with tempfile.TemporaryDirectory() as tmp, EmulatedRobot(cfg, link_dir=tmp) as robot:
            c = robot.board_config()
            acts = boards_from_config(c, "actuator", node_parameters("actuator_driver.yaml", "actuator_driver"))
            pneu = boards_from_config(c, "pneumatic")[0]
            for b in acts + [pneu]:
                b.open()
            a = acts[0]
            for label, board, cmd in (
                ("GET_VERSION", a, P.Cmd.GET_VERSION),
                ("READ_STATE_16ch", a, P.Cmd.READ_STATE),
                ("READ_PRESSURES_54bars", pneu, P.Cmd.READ_PRESSURES),
            ):
                lat = _round_trips(board, cmd, 400)
                lat_rows.append((label, baud, *np.percentile(lat, [50, 99]) * 1e3, lat.size))
                curves[(label, baud)] = lat
            ack, seen, moved = _command_to_feedback(a, 60, rng)
            for label, v in (("SET_TARGETS_ack", ack), ("command_to_state_target", seen)):
                v = v[np.isfinite(v)]
                lat_rows.append((label, baud, *np.percentile(v, [50, 99]) * 1e3, v.size))
                curves[(label, baud)] = v
            group = MotionGroup(acts)
            t0, n = time.perf_counter(), 0
            while time.perf_counter() - t0 < 2.0:
                group.poll()
                n += 1
            rate_rows.append(("MotionGroup.poll_2_boards", baud, n / (time.perf_counter() - t0)))
            group.shutdown()
            for b in acts + [pneu]:
                b.close()
            cfg_path = Path(tmp) / "hardware.yaml"
            raw = yaml.safe_load(default_config_path().read_text())
            for name in raw["boards"]:
                raw["boards"][name]["baud"] = baud
            cfg_path.write_text(yaml.safe_dump(raw))
            hz, p99 = _node_rate(cfg_path, tmp)
            rate_rows.append(("actuator_driver_joint_states_at_100Hz", baud, hz))
            rate_rows.append(("actuator_driver_period_p99_ms", baud, p99 * 1e3))
    with open(OUT / "hardware_latency.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "baud", "p50_ms", "p99_ms", "n"])
        w.writerows([(m, b, f"{p50:.3f}", f"{p99:.3f}", n) for m, b, p50, p99, n in lat_rows])
    with open(OUT / "hardware_rate.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "baud", "value"])
        w.writerows([(m, b, f"{v:.2f}") for m, b, v in rate_rows])
    import matplotlib.ticker

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, baud in zip(axes, (1000000, 115200)):
        for (label, b), v in curves.items():
            if b == baud and v.size:
                ax.plot(np.sort(v) * 1e3, np.linspace(0, 1, v.size), label=label)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("latency [ms]")
        ax.set_title(f"pty + emulated wire at {baud} baud")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("cumulative fraction")
    axes[0].legend(fontsize=7)
    save(fig, OUT / "hardware_latency.png")
    print("metric                                   baud     p50 ms   p99 ms")
    for m, b, p50, p99, _n in lat_rows:
        print(f"{m:40s} {b:7d} {p50:8.3f} {p99:8.3f}")
    for m, b, v in rate_rows:
        print(f"{m:40s} {b:7d} {v:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
