"""Monte-Carlo campaigns on Dask: every seed and grid cell of a campaign file as one run on a Dask worker (the
in-process cores, or the node graph through the launcher with one bag per run), one row per run in Parquet and
CSV, per-cell statistics printed as a table.

    msv-campaign config/campaigns/dp_seeds.yaml [--workers 2] [--out DIR] [--resume]
    msv-campaign config/campaigns/pf_forms.yaml --scheduler tcp://10.0.0.5:8786
    msv-campaign --one dp_lumped --seed 3 --duration 10 --set msv_sim.wind_speed=3   # one run, here
    msv-campaign --one dp_lumped --seed 3 --runner graph --out /tmp/one              # the same through the graph

Without ``--scheduler`` an embedded :class:`distributed.LocalCluster` of ``--workers`` processes with one
thread each is started (CasADi / OSQP objects are not thread-safe); with it, the campaign runs on that
scheduler's workers, which must offer the resource ``run`` (``dask worker ADDRESS --nthreads 1 --resources
run=1``): each run takes one ``run``, so a worker process never runs two at once. The file format, the results
schema and the statistics are described in docs/CAMPAIGNS.md and :mod:`msv_tools.campaign_core`;
``msv-report --campaign DIR`` draws the results (:mod:`msv_tools.campaign_report`).

Every finished run is appended to ``DIR/runs.jsonl`` as it arrives, so an interrupted campaign loses only the
runs in flight; ``--resume`` runs only those whose key (scenario, runner, overrides, seed, duration, project
version) has no ``ok`` row yet. A run that raises is a ``failed`` row with its error; a run whose worker dies
is given to another worker by the scheduler (``distributed.scheduler.allowed-failures`` times; the embedded
cluster's count is ``--allowed-failures``) and then recorded as failed with the reason. The campaign goes on.
While it runs, a progress bar (tqdm: runs done of all, ok / failed, ETA) on stderr when that is a terminal and
without ``--quiet``; one summary line at the end in any case.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from msv_ros.domains import CAMPAIGN_RANGE, parse_range
from msv_tools import campaign_core as core
from msv_tools.campaign_core import Campaign, CampaignError, RunSpec

RESOURCE = "run"  # each run takes one; a worker offers 1
JOURNAL = "runs.jsonl"
RESULTS = "results"  # .parquet / .csv
STATS = "stats.csv"
SUMMARY = "summary.md"
DEFAULT_ALLOWED_FAILURES = 1  # embedded cluster: a run whose worker died is given to one more worker


@dataclass
class CampaignResult:
    rows: list[dict[str, Any]]  # one per run of the campaign, in campaign order
    executed: int  # runs executed by this call (the others came from the journal)
    out: Path
    wall_time: float
    #: key -> what the task returned under campaign_core.PAYLOAD (runs executed by this call only)
    payloads: dict[str, Any] = field(default_factory=dict)


def _version() -> tuple[str, str]:
    """(package version, git revision) of the running project."""
    from msv_tools.bag import project_version

    v = project_version()
    return v.get("version", ""), v.get("git_revision", "")


def read_journal(out: Path) -> list[dict[str, Any]]:
    """The rows written so far (a line cut by an interrupt is skipped)."""
    path = out / JOURNAL
    rows: list[dict[str, Any]] = []
    if not path.exists():
        return rows
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _append(out: Path, row: dict[str, Any]) -> None:
    with (out / JOURNAL).open("a") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def write_tables(rows: Sequence[dict[str, Any]], out: Path, kpis: Sequence[str] | None = None) -> list[str]:
    """``results.parquet`` / ``results.csv`` (one row per run), ``stats.csv`` (per cell and KPI) and
    ``summary.md``; returns the summary's lines."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    columns = list(core.ROW_COLUMNS) + [k for k in (*core.DP_KPIS, *core.PF_KPIS, "closest_target")
                                        if any(k in r for r in rows)]
    columns = list(dict.fromkeys(columns))
    table = pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in rows])
    pq.write_table(table, out / f"{RESULTS}.parquet")
    pacsv.write_csv(table, out / f"{RESULTS}.csv")
    stats = core.cell_stats(rows)
    if stats:
        pacsv.write_csv(pa.Table.from_pylist(core.stats_rows(stats)), out / STATS)
    lines = core.summary_lines(rows, kpis)
    (out / SUMMARY).write_text("\n".join(lines) + "\n")
    return lines


def read_results(out: str | Path) -> list[dict[str, Any]]:
    """The rows of ``results.parquet`` (read with pyarrow)."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = pq.read_table(Path(out) / f"{RESULTS}.parquet").to_pylist()
    return rows


def _require_resource(client: Any) -> None:
    workers = client.scheduler_info().get("workers", {})
    if not workers:
        raise CampaignError("the scheduler has no workers (start some: dask worker ADDRESS --nthreads 1 "
                            f"--resources {RESOURCE}=1)")
    if not any(w.get("resources", {}).get(RESOURCE) for w in workers.values()):
        raise CampaignError(f"no worker of the scheduler offers the resource {RESOURCE!r}: start them with "
                            f"dask worker ADDRESS --nthreads 1 --resources {RESOURCE}=1 (one run per process)")


def _slots(client: Any) -> int:
    """How many runs the cluster's workers can hold at once (their ``run`` resources; at least 1)."""
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    return max(1, int(sum(w.get("resources", {}).get(RESOURCE, 0) for w in workers.values())))


def _failure_reason(exc: BaseException | None) -> str:
    from distributed.scheduler import KilledWorker

    if isinstance(exc, KilledWorker):
        return (f"worker died while running it, {exc.allowed_failures + 1} times (KilledWorker; last worker "
                f"{getattr(exc.last_worker, 'address', '?')})")
    return f"{type(exc).__name__}: {exc}" if exc is not None else "lost by the engine (no result, no error)"


def _progress_bar(total: int, enabled: bool, stream: IO[str]) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, file=stream, unit="run", dynamic_ncols=True, smoothing=0.1,
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]")


def run_campaign(campaign: Campaign, out: str | Path, client: Any, resume: bool = False, version: str | None = None,
                 git_revision: str | None = None, fn: Callable[..., dict[str, Any]] | None = None,
                 progress: bool = True, stream: IO[str] | None = None) -> CampaignResult:
    """Run the campaign's runs on the Dask ``client`` (runs with an ``ok`` row in ``out``'s journal are skipped
    when ``resume``), journal each row as it completes and write the tables. ``fn(spec, git_revision)`` is the
    task (default :func:`msv_tools.campaign_core.execute_run`); a row's :data:`~msv_tools.campaign_core.PAYLOAD`
    is taken out of it into :attr:`CampaignResult.payloads`. ``progress``: a tqdm bar (done / total, ok and
    failed, ETA) and a line per failed run on ``stream`` (default stderr), the bar only when ``stream`` is a
    terminal; one summary line on ``stream`` in any case."""
    from distributed import as_completed

    stream = stream or sys.stderr
    out = Path(out)
    pkg_version, rev = _version() if version is None or git_revision is None else ("", "")
    version = pkg_version if version is None else version
    git_revision = rev if git_revision is None else git_revision
    # bags and logs of graph runs go below the results directory, by the same absolute path on every worker
    specs = [dataclasses.replace(s, out=str(out.resolve())) for s in core.expand(campaign, version)]
    previous = read_journal(out) if out.exists() else []
    if previous and not resume:
        raise CampaignError(f"{out}: holds results of an earlier campaign ({len(previous)} rows); give --resume "
                            "to complete it, or another --out")
    out.mkdir(parents=True, exist_ok=True)
    done = {r["key"]: r for r in previous if r.get("status") == "ok"}
    todo = [s for s in specs if s.key not in done]
    if progress and resume:
        other = {r.get("git_revision") for r in done.values()} - {git_revision}
        note = f" (finished rows from git revision(s) {sorted(map(str, other))})" if other else ""
        print(f"msv-campaign: {len(specs) - len(todo)} of {len(specs)} runs already done{note}; running "
              f"{len(todo)}", file=stream)
    task = fn or core.execute_run
    t0 = time.perf_counter()
    new: dict[str, dict[str, Any]] = {}
    payloads: dict[str, Any] = {}
    pending = list(reversed(todo))  # submitted from the end of this list
    futures: dict[Any, RunSpec] = {}

    def submit() -> None:
        spec = pending.pop()
        fut = client.submit(task, spec, git_revision, key=f"msv-run-{spec.key}", pure=False,
                            retries=campaign.retries, resources={RESOURCE: 1})
        futures[fut] = spec
        ac.add(fut)

    # At most as many runs in flight as the workers offer `run`s: a task the scheduler has handed to a worker
    # counts as that worker's even while it waits for the resource, and when the worker dies every such task
    # is suspected (distributed.scheduler.allowed-failures); a window keeps innocent runs off a dying worker.
    ac = as_completed()
    for _ in range(min(len(pending), _slots(client))):
        submit()
    n_ok = n_failed = 0
    isatty = getattr(stream, "isatty", None)
    bar = _progress_bar(len(todo), progress and bool(isatty and isatty()), stream)
    try:
        for fut in ac:
            spec = futures.pop(fut)
            if fut.status == "finished":
                row = fut.result()
            else:
                row = core.failed_row(spec, _failure_reason(fut.exception()), git_revision)
            fut.release()
            if core.PAYLOAD in row:
                payloads[spec.key] = row.pop(core.PAYLOAD)
            new[spec.key] = row
            _append(out, row)
            n_ok += row["status"] == "ok"
            n_failed += row["status"] != "ok"
            while pending and len(futures) < _slots(client):
                submit()
            bar.set_postfix_str(f"{n_ok} ok, {n_failed} failed", refresh=False)
            bar.update(1)
            if progress and row["status"] != "ok":
                bar.write(f"msv-campaign: {spec.scenario} [{spec.cell}] seed {spec.seed} failed: {row['error']}",
                          file=stream)
    finally:
        bar.close()
        for fut in futures:
            fut.cancel()
    rows = [new.get(s.key) or done[s.key] for s in specs if s.key in new or s.key in done]
    write_tables(rows, out, campaign.kpis)
    wall = time.perf_counter() - t0
    rate = f"{len(new) / wall * 60:.1f} runs/min" if wall > 0 and new else "-"
    print(f"msv-campaign: {len(new)} runs in {wall:.1f} s ({rate}): {n_ok} ok, {n_failed} failed"
          + (f"; {len(specs) - len(todo)} done before" if len(specs) > len(todo) else ""), file=stream, flush=True)
    return CampaignResult(rows=rows, executed=len(new), out=out, wall_time=wall, payloads=payloads)


def local_cluster(workers: int, allowed_failures: int = DEFAULT_ALLOWED_FAILURES, profile: bool = False) -> Any:
    """An embedded cluster: ``workers`` processes (nanny-supervised), one thread and one ``run`` each, on
    127.0.0.1, no dashboard; the workers' statistical profiler (a stack sample of the running task every 10 ms)
    off unless ``profile``."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.scheduler.allowed-failures": int(allowed_failures),
                          "distributed.worker.profile.enabled": bool(profile)}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address="127.0.0.1:0",
                            worker_dashboard_address="127.0.0.1:0", resources={RESOURCE: 1})


def default_out(campaign: Campaign) -> Path:
    return Path("campaigns") / campaign.name


def _one(a: argparse.Namespace) -> int:
    spec = RunSpec(campaign="-", scenario=a.one, runner=a.runner, seed=a.seed, cell="-",
                   overrides=tuple(a.set), duration=a.duration, version="",
                   out=str(Path(a.out or ".").resolve()), domain_ids=a.domain_ids)
    row = core.execute_run(spec)
    for k, v in row.items():
        print(f"{k}: {v}")
    return 0 if row["status"] == "ok" else 1


def _raise_interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _stop_on_signals() -> None:
    """SIGINT and SIGTERM end the campaign as Ctrl-C does (the finished rows kept, exit code 130): also when it
    was started in the background, which leaves SIGINT ignored, and when a batch system or ``kill`` sends
    SIGTERM. Main thread only (Python's rule for signal handlers)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _raise_interrupt)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="msv-campaign", description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("campaign", nargs="?", help="campaign file (YAML), e.g. config/campaigns/dp_seeds.yaml")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="a running Dask scheduler (tcp://HOST:8786); default: an embedded LocalCluster")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="worker processes of the embedded cluster (default: the number of cores)")
    ap.add_argument("--allowed-failures", type=int, default=DEFAULT_ALLOWED_FAILURES,
                    help="embedded cluster: how many times a run whose worker died is given to another worker "
                         "before it is recorded as failed (default %(default)s)")
    ap.add_argument("--out", metavar="DIR", help="results directory (default: campaigns/<name>); with --one "
                    "--runner graph: where its bag and logs go (default: .)")
    ap.add_argument("--resume", action="store_true", help="complete the campaign in --out: run only the "
                    "runs without an ok row")
    ap.add_argument("--one", metavar="SCENARIO", help="run one scenario here, without Dask, and print its row")
    ap.add_argument("--seed", type=int, default=1, help="with --one: the seed")
    ap.add_argument("--duration", type=float, default=None, help="with --one: simulated seconds")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE", help="with --one")
    ap.add_argument("--runner", choices=core.RUNNERS, default="inprocess", help="with --one: the runner")
    ap.add_argument("--domain-ids", metavar="LO-HI", help="runner graph: the ROS_DOMAIN_IDs its runs lease, over "
                    "the campaign's domain_ids (default: those, else $MSV_CAMPAIGN_DOMAIN_IDS of each worker's "
                    f"host, else {CAMPAIGN_RANGE[0]}-{CAMPAIGN_RANGE[1]})")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no per-run lines, only the "
                    "summary")
    a = ap.parse_args(argv)
    if a.domain_ids is not None:
        try:
            a.domain_ids = parse_range(a.domain_ids)
        except ValueError as e:
            ap.error(str(e))
    if a.one:
        return _one(a)
    if not a.campaign:
        ap.error("a campaign file is needed (or --one SCENARIO)")
    if a.workers < 1:
        ap.error("--workers must be >= 1")
    try:
        campaign = core.load_campaign(a.campaign)
        if a.domain_ids is not None:
            campaign.domain_ids = a.domain_ids
        core.expand(campaign, "")  # every override checked before a cluster starts
    except (CampaignError, OSError) as e:
        for line in str(e).splitlines():
            print(f"msv-campaign: {line}", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else default_out(campaign)
    _stop_on_signals()
    from distributed import Client

    cluster = None
    try:
        if a.scheduler:
            client = Client(a.scheduler, timeout="20s")
        else:
            cluster = local_cluster(a.workers, a.allowed_failures)
            client = Client(cluster)
        with client:
            where = a.scheduler or f"embedded LocalCluster, {a.workers} worker process(es)"
            if not a.quiet:
                print(f"msv-campaign: {campaign.name} on {where}; results in {out}", file=sys.stderr)
            _require_resource(client)
            res = run_campaign(campaign, out, client, resume=a.resume, progress=not a.quiet)
    except CampaignError as e:
        for line in str(e).splitlines():
            print(f"msv-campaign: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        rows = list({r["key"]: r for r in read_journal(out)}.values()) if out.exists() else []  # last row per key
        if rows:
            write_tables(rows, out, campaign.kpis)
        print(f"msv-campaign: interrupted; {len(rows)} rows kept in {out / JOURNAL} (--resume completes it)",
              file=sys.stderr)
        return 130
    except OSError as e:  # scheduler unreachable
        print(f"msv-campaign: {a.scheduler or 'cluster'}: {e}", file=sys.stderr)
        return 2
    finally:
        if cluster is not None:
            cluster.close()
    print("\n".join(core.summary_lines(res.rows, campaign.kpis)))
    if not a.quiet:
        print(f"\ntables in {out} (figures and Markdown report: msv-report --campaign {out})", file=sys.stderr)
    return 0 if all(r["status"] == "ok" for r in res.rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
