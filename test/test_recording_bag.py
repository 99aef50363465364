"""TrialBagWriter: rosbag2/MCAP bags written with rosbags, read back with rosbags' AnyReader
(an independent reader), checkpoints that survive a crash, recovery of truncated files."""

import shutil

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReaderError
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import Float64MultiArray, String

from mannequin.recording.bag import (
    TrialBagWriter,
    bag_custom_data,
    bag_message_counts,
    read_bag,
    recover_bag,
    typestore_for,
)
from mannequin_interfaces.msg import JammingState

TOPICS = {
    "/actuators/commands": "std_msgs/msg/Float64MultiArray",
    "/actuators/joint_states": "sensor_msgs/msg/JointState",
    "/jamming/state": "mannequin_interfaces/msg/JammingState",
    "/trial/result": "std_msgs/msg/String",
    "/scanner/cloud": "sensor_msgs/msg/PointCloud2",
}
T0 = 1_700_000_000_000_000_000  # ns since the epoch


def _joint_state(i):
    names = [f"patch_{k:02d}" for k in range(1, 28)]
    return JointState(
        name=names, position=[0.020 * k / 27 + 1e-4 * i for k in range(27)], velocity=[0.0] * 27, effort=[]
    )


def _cloud(n_points, seed):
    xyz = np.random.default_rng(seed).uniform(-0.2, 0.2, (n_points, 3)).astype(np.float32)
    fields = [PointField(name=c, offset=4 * k, datatype=PointField.FLOAT32, count=1) for k, c in enumerate("xyz")]
    return PointCloud2(
        height=1,
        width=n_points,
        fields=fields,
        point_step=12,
        row_step=12 * n_points,
        is_dense=True,
        data=xyz.tobytes(),
    ), xyz


def test_round_trip_every_trial_type_with_content(tmp_path):
    """What goes in comes out: counts per topic, times, and field values, decoded by
    rosbags from the definitions stored in the bag (incl. the custom JammingState)."""
    path = tmp_path / "bag"
    cloud, xyz = _cloud(500, 0)
    with TrialBagWriter(path, TOPICS, custom_data={"trial": '{"target": "body_07"}'}) as bag:
        for i in range(10):
            bag.write_message("/actuators/commands", T0 + 10 * i, Float64MultiArray(data=[0.001 * i] * 27))
            bag.write_message("/actuators/joint_states", T0 + 10 * i + 5, _joint_state(i))
        bag.write_message(
            "/jamming/state",
            T0 + 200,
            JammingState(
                bar_names=["patch_01_a", "patch_01_b"],
                pressure_pa=[-80000.0, -12.5],
                setpoint_pa=[-80000.0, 0.0],
                jammed=[True, False],
                settled=[True, True],
                settle_time_s=[1.8, float("nan")],
                supply_pressure_pa=8e5,
            ),
        )
        bag.write_message("/jamming/state", T0 + 201, JammingState())  # empty arrays
        bag.write_message("/scanner/cloud", T0 + 300, cloud)
    data = read_bag(path)
    assert {t: len(v) for t, v in data.items()} == {
        "/actuators/commands": 10,
        "/actuators/joint_states": 10,
        "/jamming/state": 2,
        "/trial/result": 0,
        "/scanner/cloud": 1,
    }
    assert [t for t, _ in data["/actuators/commands"]] == [T0 + 10 * i for i in range(10)]
    np.testing.assert_array_equal(data["/actuators/commands"][7][1].data, [0.007] * 27)
    js = data["/actuators/joint_states"][3][1]
    assert js.name[26] == "patch_27"
    assert js.position[26] == 0.020 * 26 / 27 + 1e-4 * 3  # float64 stored bit-exactly
    jam = data["/jamming/state"][0][1]
    assert list(jam.bar_names) == ["patch_01_a", "patch_01_b"]
    np.testing.assert_array_equal(jam.pressure_pa, [-80000.0, -12.5])
    assert list(jam.jammed) == [True, False] and np.isnan(jam.settle_time_s[1])
    assert jam.supply_pressure_pa == 8e5
    assert len(data["/jamming/state"][1][1].bar_names) == 0
    got = np.frombuffer(data["/scanner/cloud"][0][1].data, np.float32).reshape(-1, 3)
    np.testing.assert_array_equal(got, xyz)
    assert bag_custom_data(path) == {"trial": '{"target": "body_07"}'}
    assert bag_message_counts(path)["/actuators/joint_states"] == 10


def test_rclpy_free_serialisation_reads_back(tmp_path):
    """CDR produced by rosbags itself (no rclpy) is stored byte for byte."""
    store = typestore_for(["std_msgs/msg/String"])
    msg = store.types["std_msgs/msg/String"](data="résultat ✓")
    raw = bytes(store.serialize_cdr(msg, "std_msgs/msg/String"))
    with TrialBagWriter(tmp_path / "b", {"/trial/result": "std_msgs/String"}) as bag:
        bag.write("/trial/result", T0, raw)
    ((t, back),) = read_bag(tmp_path / "b")["/trial/result"]
    assert t == T0 and back.data == "résultat ✓"


def test_checkpoint_is_a_complete_bag_at_every_flush(tmp_path):
    """A copy of the bag directory taken right after flush k (what a SIGKILL leaves) holds
    exactly the messages written before flush k; later unflushed messages are absent."""
    path = tmp_path / "live"
    bag = TrialBagWriter(path, TOPICS).open()
    written = 0
    for k in range(4):
        for _i in range(7):
            bag.write_message("/trial/result", T0 + written, String(data=f"m{written}"))
            written += 1
        bag.flush()
        snap = tmp_path / f"snap{k}"
        shutil.copytree(path, snap)
        msgs = read_bag(snap)["/trial/result"]
        assert [m.data for _, m in msgs] == [f"m{j}" for j in range(written)]
        assert bag_message_counts(snap)["/trial/result"] == written
    bag.write_message("/trial/result", T0 + 99, String(data="unflushed"))
    shutil.copytree(path, tmp_path / "killed")
    assert len(read_bag(tmp_path / "killed")["/trial/result"]) == written
    bag.close()
    assert len(read_bag(path)["/trial/result"]) == written + 1


def test_an_empty_bag_is_valid_from_open(tmp_path):
    bag = TrialBagWriter(tmp_path / "e", TOPICS).open()
    assert read_bag(tmp_path / "e") == {t: [] for t in TOPICS}
    bag.close()
    bag.close()  # idempotent


def test_chunks_larger_than_one_mebibyte_between_flushes(tmp_path):
    """rosbags closes a chunk by itself past 1 MiB; those bytes must still reach the file
    only at the checkpoint, at the right offsets."""
    path = tmp_path / "big"
    clouds = [_cloud(40_000, s) for s in range(6)]  # 480 kB each -> several 1 MiB chunks
    with TrialBagWriter(path, TOPICS) as bag:
        for i, (c, _) in enumerate(clouds[:3]):
            bag.write_message("/scanner/cloud", T0 + i, c)
        bag.flush()
        for i, (c, _) in enumerate(clouds[3:], start=3):
            bag.write_message("/scanner/cloud", T0 + i, c)
    back = read_bag(path)["/scanner/cloud"]
    assert len(back) == 6
    for (_, m), (_, xyz) in zip(back, clouds):
        np.testing.assert_array_equal(np.frombuffer(m.data, np.float32).reshape(-1, 3), xyz)


def test_zstd_chunks_round_trip_and_shrink_a_compressible_stream(tmp_path):
    sizes = {}
    for comp in ("none", "zstd"):
        with TrialBagWriter(tmp_path / comp, TOPICS, compression=comp) as bag:
            for i in range(200):
                bag.write_message("/actuators/joint_states", T0 + i, _joint_state(i % 3))
        sizes[comp] = bag.mcap_path.stat().st_size
        assert len(read_bag(tmp_path / comp)["/actuators/joint_states"]) == 200
    assert sizes["zstd"] < 0.5 * sizes["none"]  # 3 distinct messages repeated: very redundant


def test_recover_a_file_cut_anywhere(tmp_path):
    """A kill inside the one checkpoint write (or any writer without footer) leaves a cut
    file: rosbags cannot read it, recover_bag keeps every chunk complete before the cut."""
    path = tmp_path / "cut"
    ends = []  # (file offset where flush k's data ended, messages up to then)
    bag = TrialBagWriter(path, TOPICS, custom_data={"trial": "{}"}).open()
    n = 0
    for _k in range(3):
        for _ in range(5):
            bag.write_message("/trial/result", T0 + n, String(data=str(n)))
            n += 1
        bag.flush()
        ends.append((bag._data_end, n))
    bag.close()
    full = bag.mcap_path.read_bytes()
    # A chunk's message-index records follow it, so a cut inside them keeps the chunk.
    for cut, expected in [
        (ends[0][0], 5),
        (ends[0][0] - 1, 5),
        (ends[0][0] + 20, 5),
        (ends[1][0], 10),
        (ends[2][0] + 40, 15),
        (40, 0),
    ]:
        case = tmp_path / f"case_{cut}"
        shutil.copytree(path, case)
        (case / "cut.mcap").write_bytes(full[:cut])
        with pytest.raises(AnyReaderError):  # the independent reader refuses the cut file
            read_bag(case)
        if expected == 0:  # not even the first chunk (schemas, channels) is complete
            with pytest.raises(ValueError, match="nothing to recover"):
                recover_bag(case)
            continue
        out = recover_bag(case)
        msgs = read_bag(out)["/trial/result"]
        assert [m.data for _, m in msgs] == [str(j) for j in range(expected)]
        assert bag_custom_data(out)["trial"] == "{}"


def test_bad_input_is_refused_with_a_clear_message(tmp_path):
    with pytest.raises(ValueError, match="at least one topic"):
        TrialBagWriter(tmp_path / "a", {})
    with pytest.raises(ValueError, match="absolute name"):
        TrialBagWriter(tmp_path / "a", {"trial/result": "std_msgs/msg/String"})
    with pytest.raises(ValueError, match="not a ROS 2 Jazzy standard type"):
        TrialBagWriter(tmp_path / "a", {"/x": "no_such_pkg/msg/Nope"})
    with pytest.raises(ValueError, match="pkg/msg/Name"):
        TrialBagWriter(tmp_path / "a", {"/x": "String"})
    with pytest.raises(ValueError, match="compression"):
        TrialBagWriter(tmp_path / "a", TOPICS, compression="lz4")
    bag = TrialBagWriter(tmp_path / "a", TOPICS)
    with pytest.raises(ValueError, match="not open"):
        bag.write("/trial/result", T0, b"")
    bag.open()
    with pytest.raises(ValueError, match="not one of this bag's topics"):
        bag.write("/other", T0, b"")
    with pytest.raises(ValueError, match="non-negative"):
        bag.write("/trial/result", -1, b"")
    with pytest.raises(ValueError, match="str -> str"):
        bag.set_custom_data("k", 3)
    bag.close()
    with pytest.raises(ValueError, match="exists already"):
        TrialBagWriter(tmp_path / "a", TOPICS)
    with pytest.raises(ValueError, match="not a rosbag2 bag"):
        read_bag(tmp_path)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(ValueError, match="bad magic"):
        recover_bag(tmp_path / "junk")


def test_a_checkpoint_reads_with_the_reference_mcap_library(tmp_path):
    """A second, independent MCAP implementation (the format's reference Python library,
    CRCs validated) agrees with the checkpointed file mid-recording: summary statistics,
    chunk index, and every message's bytes and log time."""
    mcap_reader = pytest.importorskip("mcap.reader")
    path = tmp_path / "ref"
    bag = TrialBagWriter(path, TOPICS, compression="zstd").open()
    sent = []
    for k in range(3):
        for i in range(4):
            raw = serialize_message(_joint_state(10 * k + i))
            bag.write("/actuators/joint_states", T0 + 10 * k + i, raw)
            sent.append((T0 + 10 * k + i, raw))
        bag.flush()
    with open(bag.mcap_path, "rb") as fh:  # the live file, as a killed recorder leaves it
        reader = mcap_reader.make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 12 and len(summary.chunk_indexes) == 4
        assert {c.topic for c in summary.channels.values()} == set(TOPICS)
        got = [(m.log_time, m.data) for _, _, m in reader.iter_messages(topics=["/actuators/joint_states"])]
        assert reader.get_header().profile == "ros2"
    assert got == sent
    bag.close()


def test_command_line_info_and_recover(tmp_path):
    """``python -m mannequin.recording``: info prints the counts, recover repairs a cut bag,
    an unreadable bag exits 1 pointing at recover."""
    import json
    import subprocess
    import sys

    path = tmp_path / "cli"
    with TrialBagWriter(path, TOPICS, custom_data={"trial": '{"body": 3}'}) as bag:
        for i in range(6):
            bag.write_message("/trial/result", T0 + i, String(data=str(i)))
        bag.flush()
        cut_at = bag._data_end

    def run(*a):
        return subprocess.run(
            [sys.executable, "-m", "mannequin.recording", *map(str, a)], capture_output=True, text=True, timeout=60
        )

    res = run("info", path, "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["topics"]["/trial/result"] == {"type": "std_msgs/msg/String", "count": 6}
    assert info["message_count"] == 6 and info["custom_data"]["trial"] == '{"body": 3}'
    assert info["duration_s"] == pytest.approx(6e-9)  # last - first + 1 ns, as rosbag2 counts
    mcap = path / "cli.mcap"
    mcap.write_bytes(mcap.read_bytes()[:cut_at])
    res = run("info", path)
    assert res.returncode == 1 and "recover" in res.stderr
    res = run("recover", path, "--out", tmp_path / "fixed")
    assert res.returncode == 0 and "recovered 6 messages" in res.stdout
    assert "/trial/result" in run("info", tmp_path / "fixed").stdout
