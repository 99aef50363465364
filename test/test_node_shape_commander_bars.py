"""shape_commander passes the per-bar search's parameters (planner.bar_search*) to the planner,
and its config file's defaults are the planner's."""

import dataclasses

from rclpy.parameter import Parameter

from mannequin.config import node_parameters
from mannequin.nodes.shape_commander import ShapeCommander
from mannequin.planning import LsqOptions

BAR_FIELDS = [f.name for f in dataclasses.fields(LsqOptions) if f.name.startswith("bar_search")]


def test_config_declares_every_bar_search_option_with_the_planners_default():
    cfg = node_parameters("shape_commander.yaml", "shape_commander")
    assert len(BAR_FIELDS) == 8
    for name in BAR_FIELDS:
        assert cfg[f"planner.{name}"] == getattr(LsqOptions, name), name
    assert LsqOptions.bar_search == "greedy"  # the per-bar search is the default


def test_bar_search_parameters_reach_the_planner_options(graph):
    set_to = {
        "bar_search": "uniform",
        "bar_search_patches": 5,
        "bar_search_budget": 7,
        "bar_search_min_gain_m": 1e-3,
        "bar_search_pressure_pa": -50000.0,
        "bar_search_resolve": 0,
        "bar_search_rank": "mean",
        "bar_search_mirror": False,
    }
    node = ShapeCommander(
        context=graph.context,
        parameter_overrides=[
            Parameter("model.scene", value="shoulder_like"),
            Parameter("model.resolution_m", value=0.02),
            *[Parameter(f"planner.{k}", value=v) for k, v in set_to.items()],
        ],
    )
    graph.add(node)
    o = node._options()
    assert {k: getattr(o, k) for k in set_to} == set_to
    node.model(timeout_s=60)  # let the model thread finish before the graph goes


def test_a_start_up_value_outside_its_descriptor_range_stops_the_node_naming_it(rclpy_context):
    import pytest

    with pytest.raises(ValueError, match=r"settle_s refused \(allowed \[0, 3600\]\).*value: 7200.0"):
        ShapeCommander(context=rclpy_context, parameter_overrides=[Parameter("settle_s", value=7200.0)])
    with pytest.raises(ValueError, match=r"server_wait_s must be > 0, got 0.0"):  # in range, but not > 0
        ShapeCommander(context=rclpy_context, parameter_overrides=[Parameter("server_wait_s", value=0.0)])
    # a level the model cannot be built at is refused at start, not reported by every request
    with pytest.raises(ValueError, match=r"planner.shell_fidelity must be one of fem_pass \| coupled \| reference"):
        ShapeCommander(
            context=rclpy_context, parameter_overrides=[Parameter("planner.shell_fidelity", value="laplacian")]
        )
    with pytest.raises(ValueError, match=r"planner.refine_fidelity must be one of laplacian \| fem_pass"):
        ShapeCommander(context=rclpy_context, parameter_overrides=[Parameter("planner.refine_fidelity", value="fem")])


def test_a_malformed_config_file_stops_the_node_naming_it(rclpy_context, tmp_path, monkeypatch):
    """A shape_commander.yaml that is not YAML refuses the start naming the file (run_node prints
    it and exits 1); the built-in defaults are not taken in silence. Without the file the
    node starts on its defaults."""
    import shutil

    import pytest

    from mannequin.config import config_dir

    shutil.copytree(config_dir(), tmp_path, dirs_exist_ok=True)
    monkeypatch.setenv("MANNEQUIN_CONFIG_DIR", str(tmp_path))
    (tmp_path / "shape_commander.yaml").write_text("shape_commander:\n  ros__parameters: [settle_s: 1\n")
    with pytest.raises(ValueError, match=r"shape_commander.yaml is not valid YAML"):
        ShapeCommander(context=rclpy_context)
    (tmp_path / "shape_commander.yaml").unlink()
    overrides = [Parameter("model.scene", value="shoulder_like"), Parameter("model.resolution_m", value=0.02)]
    node = ShapeCommander(context=rclpy_context, parameter_overrides=overrides)
    try:
        assert node.p["settle_s"] > 0
        node.model(timeout_s=60)  # let the model thread finish before the node goes
    finally:
        node.destroy_node()
