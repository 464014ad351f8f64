"""A launched run's bag: rosbag2's layout by default, and the run's resolved parameters (``--set`` included)
and scenario text recorded at its start, readable back as params files."""

from __future__ import annotations

import pytest
import yaml

from msv_tools.bag import read_bag
from msv_tools.launch import StopReason, launch_scenario

pytestmark = pytest.mark.integration


def test_launched_bag_is_a_rosbag2_directory_with_the_run_parameters(tmp_path, ros_domain):
    from rosbags.highlevel import AnyReader

    res = launch_scenario("_smoke", {"sim": {"speed": 4, "speed_north": 0.5}}, duration=1.0, domain_id=ros_domain,
                          bag_dir=tmp_path, log_dir=tmp_path / "logs", timeout=90)
    assert res.returncode == 0 and res.reason is StopReason.FINAL_TIME, res
    bag_dir = res.bag_path
    assert bag_dir.is_dir() and bag_dir.parent == tmp_path and bag_dir.name.startswith("_smoke-")
    assert sorted(p.name for p in bag_dir.iterdir()) == sorted(["metadata.yaml", f"{bag_dir.name}_0.mcap"])
    bag = read_bag(bag_dir)
    sim = bag.node_parameters("sim")
    assert sim is not None and sim["speed"] == 4 and sim["speed_north"] == 0.5  # the --set values
    assert sim["dt"] == 0.01  # from the scenario file
    listener = bag.node_parameters("listener")
    assert listener is not None and "count_file" in listener
    # each record is a params file of its node
    rec = bag.metadata["msv_params:/msv/sim"]
    assert yaml.safe_load(rec["yaml"])["/msv/sim"]["ros__parameters"]["speed"] == 4
    assert bag.scenario_text is not None and "name: _smoke" in bag.scenario_text
    assert bag.version.get("version")
    with AnyReader([bag_dir]) as r:
        assert {c.topic for c in r.connections} >= {"/clock", "/msv/sim/ground_truth"}
