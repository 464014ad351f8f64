"""msv_tools.scenario: finding, shared values, overrides, and every node's parameters checked before a run."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from msv_tools import scenario as scenarios
from msv_tools.launch import main as launch_main
from msv_tools.scenario import Mode, ScenarioError, load_scenario, parse_set

SRC = Path(__file__).resolve().parents[2] / "src"
SHIPPED = sorted(f.stem for f in (Path(__file__).resolve().parents[2] / "config" / "scenarios").glob("*.yaml"))


def test_the_thesis_scenarios_are_shipped() -> None:
    assert {"_smoke", "dp_lumped", "dp_wind", "pf_kiel", "pf_kiel_short"} <= set(SHIPPED)


def _errors(name: str, *sets: str) -> list[str]:
    with pytest.raises(ScenarioError) as e:
        load_scenario(name, parse_set(list(sets)))
    return str(e.value).splitlines()


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_resolves_in_both_modes(name: str) -> None:
    for mode in Mode:
        sc = load_scenario(name, mode=mode)
        assert not sc.unchecked  # every node's parameters are known and checked
        sim = sc.resolved[sc.sim_node]
        assert sim["final_time"] == sc.final_time  # written once, in `scenario: final_time`
        for node, values in sc.resolved.items():
            assert "use_sim_time" in values, node


def test_shared_values_reach_every_node_that_takes_them() -> None:
    sc = load_scenario("dp_lumped")
    u0 = sc.document["shared"]["u0"]
    for node in ("msv_sim", "msv_estimator", "msv_allocation"):
        assert sc.resolved[node]["u0"] == u0
    assert sc.resolved["msv_estimator"]["dt_y"] == sc.resolved["msv_sim"]["pose_period"] == 0.05
    assert sc.config("msv_estimator").dt_y == 0.05
    # --set shared.NAME sets it everywhere
    sc = load_scenario("dp_lumped", parse_set(["shared.pose_period=0.1"]))
    assert sc.resolved["msv_sim"]["pose_period"] == sc.resolved["msv_estimator"]["dt_y"] == 0.1


def test_one_side_of_a_shared_value_changed_alone_is_refused_with_the_names() -> None:
    lines = _errors("dp_lumped", "msv_sim.pose_period=0.1")
    assert len(lines) == 1
    assert "pose_period" in lines[0] and "msv_sim.pose_period = 0.1" in lines[0]
    assert "msv_estimator.dt_y = 0.05" in lines[0]
    lines = _errors("pf_kiel", "msv_estimator.u0=[0.1]")
    assert len(lines) == 1 and "msv_sim.u0 = [0.0]" in lines[0] and "msv_estimator.u0 = [0.1]" in lines[0]


def test_a_file_that_writes_a_shared_value_twice_differently_is_refused(tmp_path: Path) -> None:
    doc = yaml.safe_load(scenarios.find_scenario("dp_lumped").read_text())
    doc["parameters"]["msv_estimator"]["ros__parameters"]["u0"] = [0.0] * 5
    path = tmp_path / "twice.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError, match=r"node msv_estimator, parameter u0: .* differs from shared.u0"):
        load_scenario(path)
    doc["parameters"]["msv_estimator"]["ros__parameters"].pop("u0")
    doc["parameters"]["msv_sim"]["ros__parameters"]["final_time"] = 30.0
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError, match="parameter final_time: 30.0 differs from the scenario's final_time 35.0"):
        load_scenario(path)
    assert load_scenario(path, duration=5.0).resolved["msv_sim"]["final_time"] == 5.0  # --duration sets both


def test_unknown_parameter_names_are_refused_with_the_nearest_known(tmp_path: Path) -> None:
    (line,) = _errors("dp_lumped", "msv_controller.nonexistent=1")
    assert line.startswith("node msv_controller, parameter nonexistent: unknown parameter (nearest known: ")
    (line,) = _errors("dp_lumped", "msv_sim.wind_sped=3")
    assert "nearest known: wind_speed" in line
    (line,) = _errors("pf_kiel", "msv_mpc.mpc.NN=3")
    assert "node msv_mpc, parameter mpc.NN" in line and "mpc.N" in line
    (line,) = _errors("dp_lumped", "msv_sym.dt=0.1")
    assert "no such node" in line and "msv_sim" in line
    # a typo in the scenario file itself
    doc = yaml.safe_load(scenarios.find_scenario("dp_lumped").read_text())
    doc["parameters"]["msv_guidance"]["ros__parameters"]["setpoint"] = [0.0, 0.0, 0.0, 0.0]
    path = tmp_path / "typo.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ScenarioError, match=r"node msv_guidance, parameter setpoint: .*nearest known: setpoints"):
        load_scenario(path)


def test_type_range_and_validation_errors_one_line_each_naming_node_and_parameter() -> None:
    lines = _errors("dp_lumped", "msv_sim.wind_speed=abc", "msv_estimator.window=-1", "msv_sim.dt=0",
                    "msv_controller.sync_give_up=1.5")
    text = "\n".join(lines)
    assert "node msv_sim, parameter wind_speed: expected a number, got 'abc'" in text
    assert "node msv_estimator, parameter window: window must be > 0 s, got -1.0" in text
    assert "node msv_controller, parameter sync_give_up: expected an integer, got 1.5" in text
    # msv_sim's wind_speed failed to convert: its validation (dt) is not reached, so msv_sim has one line
    assert len(lines) == 3, lines
    (line,) = _errors("dp_lumped", "msv_estimator.model=KALMAN")
    assert line == "node msv_estimator, parameter model: 'KALMAN' is not one of ['LUMPED', 'COMBINED', 'MARINER']"
    (line,) = _errors("dp_lumped", "msv_sim.dt=0")
    assert line.startswith("node msv_sim, parameter dt: ") and "positive" in line


def test_scenario_found_on_the_search_path_and_by_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    shutil.copy(scenarios.find_scenario("_smoke"), mine / "my_smoke.yaml")
    with pytest.raises(ScenarioError, match="no scenario 'my_smoke'"):
        scenarios.find_scenario("my_smoke")
    monkeypatch.setenv(scenarios.SCENARIO_PATH_ENV, str(mine))
    assert scenarios.find_scenario("my_smoke") == mine / "my_smoke.yaml"
    assert "my_smoke" in scenarios.available()
    assert load_scenario(mine / "my_smoke.yaml").path == mine / "my_smoke.yaml"


def test_scenarios_found_in_an_installed_package(tmp_path: Path) -> None:
    """A non-editable install: the package copied (symlinks resolved, as a wheel build does) away from the source
    tree, run from a directory without config/: the packaged scenarios are found."""
    site = tmp_path / "site"
    shutil.copytree(SRC / "msv_tools", site / "msv_tools", symlinks=False)
    assert (site / "msv_tools" / "data" / "dp_lumped.yaml").is_file()
    code = ("import msv_tools.scenario as s; p = s.find_scenario('dp_lumped'); print(p); "
            "print(s.load_scenario('dp_lumped').resolved['msv_sim']['u0'])")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(SRC)])}
    env.pop(scenarios.SCENARIO_PATH_ENV, None)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    found, u0 = out.stdout.splitlines()[-2:]
    assert Path(found) == site / "msv_tools" / "data" / "dp_lumped.yaml"
    assert yaml.safe_load(u0)[0] == 15.0


def test_launcher_refuses_bad_configuration_before_anything_starts(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    logs = tmp_path / "logs"
    rc = launch_main(["dp_lumped", "--log-dir", str(logs), "--set", "msv_controller.nonexistent=1",
                      "--set", "msv_sim.dt=0", "--set", "msv_estimator.window=-1"])
    err = capsys.readouterr().err.splitlines()
    assert rc == 2
    assert len(err) == 3 and all(line.startswith("msv-launch: node ") for line in err), err
    assert not logs.exists()  # nothing started: no log directory, no recorder, no node


def test_parse_set() -> None:
    assert parse_set(["msv_mpc.mpc.N=13", "a.b=[1, 2]", "s.x=abc"]) == {
        "msv_mpc": {"mpc.N": 13}, "a": {"b": [1, 2]}, "s": {"x": "abc"}}
    with pytest.raises(ScenarioError, match="expected NODE.PARAM=VALUE"):
        parse_set(["novalue"])


def test_params_files_are_read_by_rcl(tmp_path: Path, ros_domain: int) -> None:
    """The given and the resolved params files of every shipped scenario parse with rcl's own parser (it refuses
    YAML aliases, which a value shared by several nodes would otherwise become)."""
    import rclpy
    from rclpy.context import Context

    for name in SHIPPED:
        sc = load_scenario(name)
        for resolved in (False, True):
            path = sc.write_params_file(tmp_path / f"{name}-{resolved}.yaml", resolved=resolved)
            assert "&id" not in path.read_text()
            ctx = Context()
            rclpy.init(args=["x", "--ros-args", "--params-file", str(path)], context=ctx, domain_id=ros_domain)
            rclpy.shutdown(context=ctx)


def test_renamed_synchronizer_parameters_are_refused_with_the_new_name() -> None:
    """The names the nodes used before the one synchronizer (msv_ros.sync) are refused, naming sync_timeout."""
    (line,) = _errors("dp_lumped", "msv_allocation.pair_timeout=0.5")
    assert line == "node msv_allocation, parameter pair_timeout: renamed, use sync_timeout"
    (line,) = _errors("dp_lumped", "msv_estimator.sync_measurements=false")
    assert line == "node msv_estimator, parameter sync_measurements: renamed, use sync_timeout (0: a tick never waits)"
    (line,) = _errors("pf_kiel_short", "msv_mpc.odometry_timeout=2.0")
    assert line == "node msv_mpc, parameter odometry_timeout: renamed, use sync_timeout"
    # a name the node never had gets the nearest known names as before
    (line,) = _errors("dp_lumped", "msv_controller.sync_timout=0.5")
    assert "unknown parameter (nearest known: sync_timeout" in line
