"""The fast rows of the fault campaign (scripts/fault_campaign.py): the DP loop's cores with each fault injected,
and the command-line refusals of the launcher and the bag tools. Each row checks its own expectation (node
alive, diagnostic named, estimate recovered within the stated time, exit code); a failing row fails here with
what it observed. The graph rows (SIGKILL, SIGINT, domain collision, sockets, the 1e9 command through the
node graph) run with the campaign itself."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "scripts" / "fault_campaign.py"
_spec = importlib.util.spec_from_file_location("fault_campaign", _PATH)
assert _spec is not None and _spec.loader is not None
campaign = importlib.util.module_from_spec(_spec)
sys.modules["fault_campaign"] = campaign
_spec.loader.exec_module(campaign)

FAST = [name for name, spec in campaign.ROWS.items() if spec.fast]


def test_every_fault_class_has_a_row():
    names = set(campaign.ROWS)
    for required in ("actuators_1e9", "nan_inf", "backwards_stamps", "future_stamps", "outlier_10sigma",
                     "outlier_burst", "dropout_2s", "frozen_sensor", "stamp_jitter", "demand_1e6",
                     "malformed_messages", "pose_frame_covariance", "unknown_parameter", "bad_parameter_values",
                     "bad_bag_files", "sigint_launcher", "domain_collision", "sockets_loopback",
                     "graph_actuators_1e9", "sigkill_recorder"):
        assert required in names, required
    assert {f"sigkill_{n}" for n in ("msv_sim", "msv_estimator", "msv_controller", "msv_allocation",
                                     "msv_guidance")} <= names


@pytest.mark.parametrize("name", FAST)
def test_fast_row(name):
    r = campaign.run_row(name)
    assert r.passed, f"{name}: {r.observed}"
