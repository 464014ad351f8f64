"""Campaigns on Dask, small (DP runs of 1.5 s simulated): an embedded LocalCluster of two single-thread worker
processes gives the same rows as the runs executed serially here; --resume runs only the missing runs and
gives the same table; a run whose worker process dies is retried on another worker or recorded as failed;
a separate `dask scheduler` + two `dask worker` processes on 127.0.0.1 run the same campaign through
`msv-campaign --scheduler` with identical KPIs."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cloudpickle
import pytest

from msv_tools import campaign as camp
from msv_tools import campaign_core as core

pytest.importorskip("distributed")
from distributed import Client

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the crash task below runs on the workers

DOC = {"name": "t", "scenario": "dp_lumped", "runner": "inprocess", "seeds": [1, 2], "duration": 1.5,
       "grid": {"msv_sim.wind_speed": [2.0]}}
VOLATILE = {*core.TIMING_COLUMNS, "worker", "host"}  # when, how fast and where it ran


def same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Equal rows, every column but the run's timing and where it ran (nan equal to nan)."""
    keys = (set(a) | set(b)) - VOLATILE
    return all(a.get(k) == b.get(k) or (isinstance(a.get(k), float) and isinstance(b.get(k), float)
                                        and math.isnan(a[k]) and math.isnan(b[k])) for k in keys)


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    cluster = camp.local_cluster(2, allowed_failures=1)
    with Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture(scope="module")
def serial() -> dict[int, dict[str, Any]]:
    """The campaign's runs executed one after the other in this process."""
    specs = core.expand(core.load_campaign(DOC), "test")
    return {s.seed: core.execute_run(s) for s in specs}


def test_local_cluster_rows_equal_serial_runs_and_resume(client: Client, serial: dict[int, dict[str, Any]],
                                                         tmp_path: Path) -> None:
    c = core.load_campaign(DOC)
    info = client.scheduler_info()["workers"]
    assert len(info) == 2 and all(w["nthreads"] == 1 for w in info.values())
    pids = set(client.run(os.getpid).values())
    res = camp.run_campaign(c, tmp_path, client, version="test", git_revision="r", progress=False)
    assert res.executed == 2
    assert [r["status"] for r in res.rows] == ["ok", "ok"], [r["error"] for r in res.rows]
    for row in res.rows:
        assert same(row, {**serial[row["seed"]], "git_revision": "r"}), (row, serial[row["seed"]])
        assert row["worker"] in pids and row["worker"] != os.getpid()  # ran in a worker process
    table = camp.read_results(tmp_path)  # the Parquet file, read back with pyarrow
    assert [r["seed"] for r in table] == [1, 2] and all(same(a, b) for a, b in zip(table, res.rows, strict=True))
    assert (tmp_path / "results.csv").read_text().count("\n") == 3 and (tmp_path / "stats.csv").exists()
    # a second campaign into the same directory is refused without --resume
    with pytest.raises(core.CampaignError, match="--resume"):
        camp.run_campaign(c, tmp_path, client, version="test", git_revision="r", progress=False)
    # interrupted after the first run: only seed 2 is missing; --resume runs it alone
    journal = tmp_path / camp.JOURNAL
    lines = journal.read_text().splitlines()
    journal.write_text(next(ln for ln in lines if json.loads(ln)["seed"] == 1) + "\n")
    again = camp.run_campaign(c, tmp_path, client, resume=True, version="test", git_revision="r", progress=False)
    assert again.executed == 1
    assert all(same(a, b) for a, b in zip(camp.read_results(tmp_path), table, strict=True))
    # nothing missing: nothing runs
    assert camp.run_campaign(c, tmp_path, client, resume=True, version="test", git_revision="r",
                             progress=False).executed == 0


def crashing_run(spec: core.RunSpec, git_revision: str, marker_dir: str) -> dict[str, Any]:
    """A task whose worker process dies: seed 2 always, seed 3 on its first attempt only."""
    marker = Path(marker_dir) / f"attempt-{spec.seed}"
    if spec.seed == 2 or (spec.seed == 3 and not marker.exists()):
        marker.touch()
        os._exit(1)  # the process dies here as a segfaulting solver would: no exception, no result
    return core.execute_run(spec, git_revision)


def test_killed_worker_is_retried_or_recorded_and_the_campaign_goes_on(client: Client, tmp_path: Path) -> None:
    c = core.load_campaign({**DOC, "seeds": [1, 2, 3], "duration": 0.5})
    out = tmp_path / "out"
    marker_dir = tmp_path / "markers"
    marker_dir.mkdir()

    def task(spec: core.RunSpec, rev: str) -> dict[str, Any]:
        return crashing_run(spec, rev, str(marker_dir))

    res = camp.run_campaign(c, out, client, version="test", git_revision="r", fn=task, progress=False)
    by_seed = {r["seed"]: r for r in res.rows}
    assert len(res.rows) == 3
    assert by_seed[1]["status"] == "ok"
    assert by_seed[3]["status"] == "ok"  # its worker died once; the scheduler gave it to another worker
    assert by_seed[2]["status"] == "failed"
    assert "worker died while running it, 2 times" in by_seed[2]["error"]
    assert [json.loads(ln)["seed"] for ln in (out / camp.JOURNAL).read_text().splitlines()].count(2) == 1
    # the cluster is whole again (the nannies restarted the workers)
    deadline = time.monotonic() + 60
    while len(client.scheduler_info()["workers"]) < 2 and time.monotonic() < deadline:
        time.sleep(0.5)
    assert len(client.scheduler_info()["workers"]) == 2


def quick_run(spec: core.RunSpec, git_revision: str) -> dict[str, Any]:
    """A row without a simulation (the engine and its progress only): seed 2 fails."""
    row = core.base_row(spec)
    ok = spec.seed != 2
    row.update(git_revision=git_revision, family="dp", status="ok" if ok else "failed",
               error="" if ok else "ValueError: seed 2", wall_time=0.0, final_position_error=0.1 * spec.seed)
    time.sleep(0.2)
    return row


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_counts_failures_and_one_summary_line(client: Client, tmp_path: Path) -> None:
    """On a terminal: tqdm's bar with done / total, ok / failed and the time left, a line per failed run, the
    summary line; not on a terminal: no bar; progress off (--quiet): the summary line alone."""
    c = core.load_campaign({**DOC, "seeds": [1, 2, 3]})
    outputs = {}
    for name, stream, progress in (("tty", Terminal(), True), ("pipe", io.StringIO(), True),
                                   ("quiet", Terminal(), False)):
        camp.run_campaign(c, tmp_path / name, client, version="test", git_revision="r", fn=quick_run,
                          progress=progress, stream=stream)
        outputs[name] = stream.getvalue()
    tty = outputs["tty"].replace("\r", "\n")
    assert "3/3" in tty and "2 ok, 1 failed" in tty and "<00:00" in tty, tty  # the remaining time (ETA)
    summary = "msv-campaign: 3 runs in "
    failed = "msv-campaign: dp_lumped [msv_sim.wind_speed=2.0] seed 2 failed: ValueError: seed 2"
    for name in ("tty", "pipe"):
        assert outputs[name].count(failed) == 1 and summary in outputs[name] and ": 2 ok, 1 failed" in outputs[name]
    assert "3/3" not in outputs["pipe"] and outputs["pipe"].count("\n") == 2
    assert outputs["quiet"].startswith(summary) and outputs["quiet"].count("\n") == 1


def listening_addresses(pids: list[int]) -> set[str]:
    """The addresses the processes (and their children) listen on (TCP)."""
    import psutil

    procs = [psutil.Process(p) for p in pids]
    procs += [c for p in list(procs) for c in p.children(recursive=True)]
    return {c.laddr.ip for p in procs for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN}


def test_embedded_cluster_listens_on_loopback_only(client: Client) -> None:
    pids = [os.getpid(), *client.run(os.getpid).values()]
    assert listening_addresses(pids) == {"127.0.0.1"}


def test_separate_scheduler_and_workers_through_the_cli(serial: dict[int, dict[str, Any]], tmp_path: Path) -> None:
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1, the campaign through --scheduler."""
    bindir = Path(sys.executable).parent
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--dashboard-address", "127.0.0.1:0", "--scheduler-file",
                               str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen([str(bindir / "dask"), "worker", address, "--nthreads", "1",
                                           "--resources", "run=1", "--no-dashboard", "--dashboard-address",
                                           "127.0.0.1:0", "--host", "127.0.0.1"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=120)
        assert listening_addresses([p.pid for p in procs]) == {"127.0.0.1"}  # nothing beyond loopback
        cfile = tmp_path / "c.yaml"
        cfile.write_text(json.dumps(DOC))  # JSON is YAML
        out = tmp_path / "out"
        r = subprocess.run([sys.executable, "-m", "msv_tools.campaign", str(cfile), "--scheduler", address, "--out",
                            str(out)], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert "2 runs: 2 ok, 0 failed" in r.stdout and "| dp_lumped | msv_sim.wind_speed=2.0 |" in r.stdout
        rows = camp.read_results(out)
        for row in rows:
            ref = serial[row["seed"]]
            kpis = [k for k in core.DP_KPIS if k != "real_time_factor"]
            assert [row[k] for k in kpis] == pytest.approx([ref[k] for k in kpis], rel=0, abs=0, nan_ok=True)
            assert row["key"] != ref["key"] or row["version"] == "test"  # keyed on the installed version here
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_cli_refuses_a_bad_file_before_starting_a_cluster(tmp_path: Path) -> None:
    cfile = tmp_path / "bad.yaml"
    cfile.write_text("scenario: dp_lumped\nseeds: [1]\ngrid: {msv_sim.dt: [0]}\n")
    r = subprocess.run([sys.executable, "-m", "msv_tools.campaign", str(cfile), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.startswith("msv-campaign: dp_lumped [msv_sim.dt=0]: node msv_sim, parameter dt")
    assert not (tmp_path / "o").exists()


def test_cli_interrupted_then_resumed_completes_only_the_missing_run(serial: dict[int, dict[str, Any]],
                                                                     tmp_path: Path) -> None:
    """SIGINT (Ctrl-C) to msv-campaign after its first run, also when it was started with SIGINT ignored (a
    background job): exit code 130, the finished runs kept; --resume
    runs only the others, and the table equals the serial runs. Six runs of about a second each, so that the
    interrupt lands before the last one ends even when this process is slow to be scheduled."""
    import re
    import signal

    seeds = [1, 2, 3, 4, 5, 6]
    cfile = tmp_path / "c.yaml"
    cfile.write_text(json.dumps({**DOC, "seeds": seeds}))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "msv_tools.campaign", str(cfile), "--workers", "1", "--out", str(out)]
    # started as from a background job (SIGINT inherited as ignored): msv-campaign installs its own handlers
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    journal = out / camp.JOURNAL
    deadline = time.monotonic() + 300
    while not (journal.exists() and journal.read_text().count("\n") >= 1) and time.monotonic() < deadline:
        assert p.poll() is None, p.communicate()
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    m = re.search(r"interrupted; (\d+) rows kept", err)
    assert m is not None, err
    kept = int(m.group(1))
    assert 1 <= kept < len(seeds)
    assert len(camp.read_results(out)) == kept  # the tables hold what finished
    r = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert f"{kept} of {len(seeds)} runs already done" in r.stderr and f"running {len(seeds) - kept}" in r.stderr
    rows = camp.read_results(out)
    assert sorted(row["seed"] for row in rows) == seeds
    assert all(row["status"] == "ok" for row in rows)
    kpis = [k for k in core.DP_KPIS if k != "real_time_factor"]
    rows = [row for row in rows if row["seed"] in serial]
    assert len(rows) == len(serial)
    for row in rows:
        assert [row[k] for k in kpis] == pytest.approx([serial[row["seed"]][k] for k in kpis], rel=0, abs=0,
                                                       nan_ok=True)
