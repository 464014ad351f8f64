"""Runner ``graph``: a 2-run campaign of dp_lumped (3 s simulated) on an embedded cluster of two workers runs the
node graph through the launcher, one bag per run under the results directory, each run on a ROS_DOMAIN_ID leased
for it (msv_ros.domains): the two runs overlap in time and hold different ids. The rows have the in-process
rows' columns; their KPIs come from the bag (the final pose read back with rosbags, an independent reader) and
equal the in-process run's of the same seed (the lockstep graph and the in-process loop are one protocol)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from msv_tools import campaign as camp
from msv_tools import campaign_core as core

pytestmark = pytest.mark.integration
pytest.importorskip("distributed")
from distributed import Client  # noqa: E402

# inside pytest the runs lease from the tests' ids (80..99, the same lock files as test/conftest.py), so they
# never meet another test's graph; campaigns default to msv_ros.domains.CAMPAIGN_RANGE
DOC = {"name": "g", "scenario": "dp_lumped", "runner": "graph", "seeds": [1, 2], "duration": 3.0,
       "domain_ids": "80-99"}


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    cluster = camp.local_cluster(2, allowed_failures=0)
    with Client(cluster) as c:
        yield c
    cluster.close()


def last_ground_truth(bag: Path) -> tuple[float, float]:
    """(x, y) of the last ``sim/ground_truth`` Odometry (ENU: x east, y north), read with rosbags."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/msv/sim/ground_truth"]
        last: tuple[float, Any] | None = None
        for conn, _, raw in r.messages(connections=conns):
            m = r.deserialize(raw, conn.msgtype)
            stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
            if last is None or stamp >= last[0]:
                last = (stamp, m)
    assert last is not None, f"{bag}: no ground truth"
    p = last[1].pose.pose.position
    return float(p.x), float(p.y)


def test_graph_campaign_rows_from_bags_on_distinct_domains(client: Client, tmp_path: Path) -> None:
    c = core.load_campaign(DOC)
    res = camp.run_campaign(c, tmp_path, client, version="test", git_revision="r", progress=False)
    rows = res.rows
    assert [r["status"] for r in rows] == ["ok", "ok"], [r["error"] for r in rows]
    # concurrent runs (their wall-time spans overlap) on different domain ids of the configured range
    (a, b) = rows
    assert a["started"] < b["started"] + b["wall_time"] and b["started"] < a["started"] + a["wall_time"]
    assert a["domain_id"] != b["domain_id"] and {a["domain_id"], b["domain_id"]} <= set(range(80, 100))
    assert a["worker"] != b["worker"]
    inproc = {s.seed: core.execute_run(s) for s in core.expand(core.load_campaign({**DOC, "runner": "inprocess"}),
                                                               "test")}
    for row in rows:
        bag = Path(row["bag"])
        assert bag.parent == tmp_path.resolve() / core.BAGS and bag.name.startswith(f"dp_lumped-seed{row['seed']}-")
        assert (bag / "metadata.yaml").exists()
        east, north = last_ground_truth(bag)
        assert (row["final_x"], row["final_y"]) == (pytest.approx(north, abs=1e-12), pytest.approx(east, abs=1e-12))
        assert row["sim_time"] == pytest.approx(3.0, abs=0.011)
        ref = inproc[row["seed"]]
        assert set(row) == set(ref)  # one schema for both runners
        for k in ("final_x", "final_y", "final_psi", "final_position_error"):
            assert row[k] == pytest.approx(ref[k], abs=1e-6), k
        assert ref["domain_id"] == -1 and ref["bag"] == ""
        assert math.isnan(row["nees_ext_mean"])  # the bag's Odometry has no disturbance covariance
    table = camp.read_results(tmp_path)  # Parquet with the graph columns
    assert [(r["domain_id"], r["bag"]) for r in table] == [(r["domain_id"], r["bag"]) for r in rows]
