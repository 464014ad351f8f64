#!/usr/bin/env python3
"""A/B of the DP node graph against an earlier revision, in interleaved pairs of runs on the same machine.

This host's speed drifts by up to 2x within minutes (docs/BENCHMARKS.md, DP node graph: the in-process loop
alone ran 7.1x and 12.7x real time on the same day), so the absolute real-time factor of one run says little
about a change. This script runs the lockstep ``dp_lumped`` graph (``--no-record``, the given layout) of
revision ``--rev`` and of the working tree alternately, pair after pair, so both see the same load, and
reports each run's real-time factor of the stepping phase and the graph's CPU time per step (as
``scripts/bench_dp.py`` measures them), their medians, and the ratios new / old. With ``--mode realtime`` the
runs are real time instead (default layout ``composed+poll``, 10 s) and the figures are the closed-loop
latency median and p99 of the sim's own measurement (section ``dp_ab_latency``).

The old revision runs from a temporary ``git worktree`` put first on ``PYTHONPATH`` of the node processes
(the launcher is this tree's: ``--rev`` must accept its command lines, true of every revision that has
``msv_ros.container``). Writes the section ``dp_ab`` of docs/BENCHMARKS.md.

    scripts/bench_dp_ab.py [--rev 951ef9d] [--pairs 3] [--duration 35] [--layout composed] [--no-write]
    scripts/bench_dp_ab.py --mode realtime [--rev ...] [--pairs 3] [--duration 10] [--layout composed+poll]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_dp

from msv_tools.benchmarks import emit_section, machine_line

ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True).stdout.strip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", default="951ef9d", help="the earlier revision (default: before the serialized path)")
    ap.add_argument("--pairs", type=int, default=3, help="interleaved (old, new) pairs")
    ap.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time of each run [s] (default 35 in lockstep, 10 in real time)")
    ap.add_argument("--layout", choices=["composed", "composed+poll", "lean"], default=None,
                    help="default composed in lockstep, composed+poll in real time")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "78")))
    ap.add_argument("--no-write", action="store_true", help="print only, do not touch docs/BENCHMARKS.md")
    a = ap.parse_args(argv)
    rt = a.mode == "realtime"
    if a.duration is None:
        a.duration = 10.0 if rt else 35.0
    if a.layout is None:
        a.layout = "composed+poll" if rt else "composed"

    os.environ[bench_dp.MARKER] = str(os.getpid())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("AMENT_PREFIX_PATH", str(Path(sys.prefix)))
    old_rev = _git("rev-parse", "--short", a.rev)
    new_rev = _git("rev-parse", "--short", "HEAD") + (" + changes" if _git("status", "--porcelain", "src") else "")
    load0 = os.getloadavg()[0]
    runs: dict[str, list[tuple[float, float]]] = {"old": [], "new": []}
    saved = os.environ.get("PYTHONPATH")
    with tempfile.TemporaryDirectory(prefix="bench_dp_ab_") as tmp:
        tree = Path(tmp) / "tree"
        _git("worktree", "add", "--detach", str(tree), old_rev)
        try:
            for i in range(a.pairs):
                for side in ("old", "new"):
                    if side == "old":
                        os.environ["PYTHONPATH"] = str(tree / "src") + (os.pathsep + saved if saved else "")
                    elif saved is None:
                        os.environ.pop("PYTHONPATH", None)
                    else:
                        os.environ["PYTHONPATH"] = saved
                    f = bench_dp.run_graph(a.layout, a.mode, False, a.duration, a.domain_id, Path(tmp))
                    if rt:
                        med = f.lat_median_ms if f.lat_median_ms is not None else float("nan")
                        p99 = f.lat_p99_ms if f.lat_p99_ms is not None else float("nan")
                        runs[side].append((med, p99))
                        print(f"pair {i + 1} {side}: exit {f.returncode}, latency median {med:.3f} ms, p99 "
                              f"{p99:.3f} ms", flush=True)
                    else:
                        cpu = float(sum(f.cpu_ms.values())) if f.cpu_ms else float("nan")
                        runs[side].append((f.rtf, cpu))
                        print(f"pair {i + 1} {side}: exit {f.returncode}, RTF {f.rtf:.2f}, graph CPU {cpu:.3f} "
                              "ms/step", flush=True)
                    if f.returncode != 0:
                        raise SystemExit(f"{side} run failed (exit {f.returncode})")
        finally:
            if saved is None:
                os.environ.pop("PYTHONPATH", None)
            else:
                os.environ["PYTHONPATH"] = saved
            _git("worktree", "remove", "--force", str(tree))
    old, new = np.array(runs["old"]), np.array(runs["new"])
    names = ("latency median ms", "latency p99 ms") if rt else ("RTF", "CPU ms/step")
    rows = [f"| pair | {names[0]} old | {names[0]} new | {names[1]} old | {names[1]} new |",
            "|---:|---:|---:|---:|---:|"]
    f0, f1 = ".3f" if rt else ".2f", ".3f"
    for i in range(a.pairs):
        rows.append(f"| {i + 1} | {old[i, 0]:{f0}} | {new[i, 0]:{f0}} | {old[i, 1]:{f1}} | {new[i, 1]:{f1}} |")
    m_old, m_new = np.median(old, axis=0), np.median(new, axis=0)
    rows.append(f"| median | {m_old[0]:{f0}} | {m_new[0]:{f0}} | {m_old[1]:{f1}} | {m_new[1]:{f1}} |")
    label = ("latency median", "latency p99") if rt else ("RTF", "CPU per step")
    summary = (f"new / old: {label[0]} x{m_new[0] / m_old[0]:.2f} (median of pairs: "
               f"x{np.median(new[:, 0] / old[:, 0]):.2f}), {label[1]} x{m_new[1] / m_old[1]:.2f} (median of pairs: "
               f"x{np.median(new[:, 1] / old[:, 1]):.2f})")
    what = ("Real-time `dp_lumped`, `--no-record`" if rt else "Lockstep `dp_lumped`, `--no-record`")
    figures = ("latency = the sim's closed-loop latency (publishing step k -> receiving the command stamped "
               "t_k), median and p99 of the run (as in the DP node graph section)" if rt else
               "RTF = real-time factor of the stepping phase, CPU = the graph's CPU time per step (as in the DP "
               "node graph section)")
    text = "\n".join([
        "## DP graph, A/B against an earlier revision" + (", real-time latency" if rt else "")
        + " (`scripts/bench_dp_ab.py`)",
        "",
        f"`python scripts/bench_dp_ab.py{' --mode realtime' if rt else ''} --rev {a.rev} --pairs {a.pairs} "
        f"--duration {a.duration:g} --layout {a.layout}` · {machine_line()} (at the end) · load average (1 min) "
        f"{load0:.1f} at start, {os.getloadavg()[0]:.1f} at end",
        "",
        f"{what}, layout `{a.layout}`, {a.duration:g} s simulated per run; old = "
        f"`{old_rev}`, new = `{new_rev}`; runs alternate old, new, old, new, ... so that each pair sees the same "
        f"machine load (this host's speed drifts by up to 2x within minutes). {figures}.",
        "",
        *rows,
        "",
        summary,
    ])
    section = "dp_ab_latency" if rt else "dp_ab"
    emit_section(section, text, write=not a.no_write)
    if not a.no_write:
        print(f"wrote section {section} of docs/BENCHMARKS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
