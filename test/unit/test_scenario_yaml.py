"""Scenario and campaign YAML read numbers as rcl's params-file parser does: ``3e-5`` is a float."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from msv_tools import scenario as scenarios


@pytest.mark.parametrize("text, value", [("3e-5", 3e-5), ("1E6", 1e6), ("-2.5e-3", -2.5e-3), ("+4e2", 400.0),
                                         (".5e1", 5.0), ("1.0", 1.0), ("7", 7), ("1e3x", "1e3x"), ("e5", "e5"),
                                         ("[3e-5, 2]", [3e-5, 2])])
def test_exponents_without_a_decimal_point_are_numbers(text: str, value: object) -> None:
    got = scenarios.load_yaml(text)
    assert got == value and type(got) is type(value)


def test_plain_yaml_would_have_read_a_string() -> None:
    assert yaml.safe_load("3e-5") == "3e-5"  # YAML 1.1: what the loader corrects


def test_set_values_and_scenario_files_take_them(tmp_path: Path) -> None:
    ov = scenarios.parse_set(["msv_estimator.q_nu_std=[2.5e-5,2.5e-5,6e-5]"])
    assert ov == {"msv_estimator": {"q_nu_std": [2.5e-5, 2.5e-5, 6e-5]}}
    assert scenarios.load_scenario("dp_wind", ov).resolved["msv_estimator"]["q_nu_std"] == [2.5e-5, 2.5e-5, 6e-5]
    text = scenarios.find_scenario("dp_wind").read_text()
    assert "      seed: 2\n" in text
    f = tmp_path / "dp_wind_q.yaml"
    f.write_text(text.replace("      seed: 2\n", "      seed: 2\n      q_d_std: [1e-4, 1e-4, 1e-5]\n", 1))
    assert scenarios.load_scenario(f).resolved["msv_estimator"]["q_d_std"] == [1e-4, 1e-4, 1e-5]
