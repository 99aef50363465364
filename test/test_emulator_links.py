"""Device links of the emulated boards: one graph's links are not another's to replace or
delete; mannequin_launch --mock gives each graph a device directory of its own."""

import os

import pytest

from mannequin.hardware.config import load_config
from mannequin.launching import load_graph, select_nodes, with_device_dir
from mannequin.simulation.emulator import EmulatedRobot


def test_a_second_emulator_does_not_take_over_live_links(tmp_path):
    cfg = load_config()
    with EmulatedRobot(cfg, link_dir=str(tmp_path)) as first:
        link = tmp_path / "actuators_a"
        held = os.readlink(link)
        assert held == first.devices["actuators_a"].path
        with pytest.raises(ValueError, match="did not open"):
            EmulatedRobot(cfg, link_dir=str(tmp_path)).start()
        assert os.readlink(link) == held  # untouched by the refused one
    assert not link.exists() and not link.is_symlink()  # the owner removed its own links


def test_a_stale_link_is_replaced_and_a_foreign_link_survives_close(tmp_path):
    cfg = load_config()
    link = tmp_path / "actuators_a"
    link.symlink_to(tmp_path / "gone")  # left by a killed graph
    r = EmulatedRobot(cfg, link_dir=str(tmp_path)).start()
    dev = r.devices["actuators_a"]
    assert os.readlink(link) == dev.path
    os.unlink(link)
    link.symlink_to("/dev/null")  # someone else's link now
    r.close()
    assert os.readlink(link) == "/dev/null"  # not ours: not deleted


def test_launcher_mock_nodes_share_a_device_dir_the_others_do_not_get(tmp_path):
    specs, _ = load_graph()
    out = {s.name: s for s in with_device_dir(select_nodes(specs, mock=True), str(tmp_path))}
    for name in ("mock_hardware", "actuator_driver", "stepper_driver", "jamming_controller"):
        assert out[name].parameters["device_dir"] == str(tmp_path), name
    for name in ("deformation_predictor", "scan_evaluator", "shape_commander", "trial_recorder"):
        assert "device_dir" not in out[name].parameters, name
