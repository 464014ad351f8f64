#!/usr/bin/env python3
"""Benchmark of the DP node graph: real-time factor of the lockstep graph for ``dp_lumped``
against the same loop in one process without ROS (ratio = middleware cost), and the closed-loop latency in
real-time mode; each in three layouts: one process per node spinning rclpy's SingleThreadedExecutor
(``executor``, ``MSV_SPIN=executor``), one process per node spinning ``msv_ros.spin.spin_lean`` (``lean``,
the launcher's default), and all nodes composed in one ``msv-container`` process (``composed``,
``msv-launch --compose``); in real time also ``composed+poll``: composed, the container busy-polling instead of
sleeping between messages (``msv-launch --compose --busy-poll``).

Real-time factor of the *stepping phase* only (node start-up and the wait for the first command excluded):
``(t_last - t_first) / (wall_last - wall_first)`` over the ``/clock`` ticks with t >= dt (a tick with t > 0
exists only after the graph answered the first step). With recording, from the bag (stamp vs ``log_time``);
without, from a ``/clock`` listener in this process (the same formula on its receive times). The sim's own
``real_time_factor`` (msv_sim diagnostics, from its first received command) is shown as a cross-check.

Latency (real-time mode): the sim's own measurement, wall time from publishing step k to receiving the
``allocation/actuators`` stamped t_k (``latency_median_ms`` / ``latency_p99_ms`` of ``/msv/msv_sim/diagnostics``,
last publication of the run), and, from the bag, ``log_time`` of the command minus ``log_time`` of the
``/clock`` with the same stamp (both receive times at the recorder).

Writes the section ``dp_graph`` of docs/BENCHMARKS.md and prints the same table. The allocation QP and the
estimator predict/update have their own scripts (``bench_allocation.py``, ``bench_estimator.py``); their
current headline figures are quoted from their sections.

    scripts/bench_dp.py [--duration 35] [--rt-duration 10] [--domain-id 77] [--layout all] [--repeats 2]
                        [--no-write]
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from msv_ros import convert
from msv_tools.benchmarks import BENCHMARKS_MD, machine_line, write_section

SCENARIO = "dp_lumped"
DT = 0.01  # s, the scenario's sim step (checked against the bag)
LATE_S = 2.0  # s of simulated time after which the real-time latency is also shown separately
LAYOUTS = ("executor", "lean", "composed", "composed+poll")
LOCKSTEP_LAYOUTS = ("executor", "lean", "composed")  # busy polling changes nothing when the chain never sleeps
MARKER = "MSV_BENCH_DP_OWNER"  # env marker inherited by every process this script starts (stray check)


# ------------------------------------------------------------------------------------------- listener
class GraphListener:
    """``/clock`` receive times and the sim's last diagnostics, from a thread of this process.

    Light on purpose (every remote reader of ``/clock`` costs the graph a delivery per step, and this process
    shares the 2 cores with it): the ``/clock`` subscription is raw (the CDR bytes are kept with their receive
    time and deserialized after the run, or the latest one when the CPU sampler asks) and the thread spins
    ``spin_lean`` instead of rclpy's executor."""

    def __init__(self, domain_id: int, namespace: str = "/msv") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        from msv_ros import qos

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("bench_dp_listener", context=self.context, start_parameter_services=False)
        self._raw: list[tuple[bytes, int]] = []  # (serialized Clock, monotonic ns)
        self.sim_diag: dict[str, str] = {}
        self.node.create_subscription(Clock, "/clock", self._on_clock, qos.CLOCK, raw=True)
        self.node.create_subscription(DiagnosticArray, f"{namespace}/msv_sim/diagnostics", self._on_diag,
                                      qos.COMMAND)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self.cpu = CpuSampler(self.latest_stamp, self._stop)

    def _on_clock(self, raw: bytes) -> None:
        self._raw.append((raw, time.monotonic_ns()))

    @staticmethod
    def _stamp(raw: bytes) -> int:
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock

        return convert.stamp_ns(deserialize_message(raw, Clock).clock)

    def latest_stamp(self) -> int:
        return self._stamp(self._raw[-1][0]) if self._raw else -1

    @property
    def clock(self) -> list[tuple[int, int]]:
        """(stamp ns, monotonic ns) of every /clock received."""
        return [(self._stamp(raw), t) for raw, t in self._raw]

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            self.sim_diag.update({kv.key: kv.value for kv in st.values})

    def _spin(self) -> None:
        from msv_ros.spin import spin_lean

        spin_lean(self.node)  # returns when close() shuts the context down

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self.cpu.join()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)
        self.node.destroy_node()


# ------------------------------------------------------------------------------------------- CPU time
_TCK = os.sysconf("SC_CLK_TCK")


def _proc_name(cmdline: str) -> str:
    if "msv_ros.container" in cmdline:
        return "container"
    m = re.search(r"__node:=(\S+)", cmdline)
    if m:
        return m.group(1)
    return "recorder" if "msv_tools.record" in cmdline else cmdline.split(" ")[0].rsplit("/", 1)[-1]


def _env_var(pid: int, name: str) -> str:
    try:
        for item in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0"):
            if item.startswith(name.encode() + b"="):
                return item.split(b"=", 1)[1].decode()
    except OSError:
        pass
    return ""


def _cpu_s(pid: int) -> float | None:
    """utime + stime [s] of a process (children not included), None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _TCK


class CpuSampler:
    """Every 0.2 s: the latest /clock stamp seen and the CPU time of every process carrying this run's marker
    (the launched nodes and the recorder), so the CPU per step of the stepping phase can be taken."""

    def __init__(self, stamp: Any, stop: threading.Event, period: float = 0.2) -> None:
        self.samples: list[tuple[int, dict[str, float]]] = []  # (latest stamp ns, {process: cpu s})
        self._stamp, self._stop, self._period = stamp, stop, period
        self._pids: dict[int, str] = {}
        self.spin_seen: set[str] = set()  # MSV_SPIN in the environment of the launched processes
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_scan = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_scan > 1.0:
                for pid, cmd in marked_processes():
                    if pid not in self._pids:
                        self._pids[pid] = _proc_name(cmd)
                        self.spin_seen.add(_env_var(pid, "MSV_SPIN"))
                last_scan = now
            stamp = self._stamp()
            cpu = {name: c for pid, name in list(self._pids.items()) if (c := _cpu_s(pid)) is not None}
            self.samples.append((stamp, cpu))
            self._stop.wait(self._period)

    def join(self) -> None:
        self._thread.join(timeout=2.0)

    def per_step(self, dt: float = DT) -> dict[str, float]:
        """CPU [ms] per simulator step of each process between the first sample of the stepping phase
        (stamp >= dt) and the last sample at which the same processes were still alive and time advanced."""
        step_ns = int(round(dt * 1e9))
        run = [(st, c) for st, c in self.samples if st >= step_ns]
        if len(run) < 2:
            return {}
        s0, c0 = run[0]
        alive = [(st, c) for st, c in run if set(c0) <= set(c) and st > s0]
        if not alive:
            return {}
        s1, c1 = alive[-1]
        steps = (s1 - s0) / step_ns
        return {k: 1e3 * (c1[k] - c0[k]) / steps for k in sorted(c0)}


# ------------------------------------------------------------------------------------------- figures
def stepping_rtf(stamps_ns: np.ndarray, wall_ns: np.ndarray, dt: float = DT) -> tuple[float, int]:
    """Real-time factor over the ticks with t >= dt (first occurrence of each stamp); (rtf, n ticks)."""
    stamps_ns, idx = np.unique(np.asarray(stamps_ns, dtype=np.int64), return_index=True)
    wall = np.asarray(wall_ns, dtype=np.int64)[idx]
    keep = stamps_ns >= int(round(dt * 1e9)) - 1000
    s, w = stamps_ns[keep], wall[keep]
    if s.size < 2 or w[-1] <= w[0]:
        return float("nan"), int(s.size)
    return float((s[-1] - s[0]) / (w[-1] - w[0])), int(s.size)


@dataclass
class BagFigures:
    rtf: float
    n_ticks: int
    dt: float
    # per lockstep step, median wall time [ms] of each hop seen by the recorder (receive times)
    hops_ms: dict[str, float] = field(default_factory=dict)
    latency_ms: np.ndarray | None = None  # /clock(t_k) -> allocation/actuators(t_k) at the recorder
    latency_t: np.ndarray | None = None  # t_k of each latency [s]


def bag_figures(path: Path) -> BagFigures:
    from msv_tools.bag import read_bag

    bag = read_bag(path)
    clock = bag.messages("/clock")
    stamps = np.array([convert.stamp_ns(m.clock) for _, m in clock], dtype=np.int64)
    logs = np.array([lt for lt, _ in clock], dtype=np.int64)
    us = np.unique(stamps)
    dt = float(np.median(np.diff(us))) * 1e-9 if us.size > 1 else DT
    rtf, n = stepping_rtf(stamps, logs, dt)
    first_clock: dict[int, int] = {}
    for s, lt in zip(stamps.tolist(), logs.tolist(), strict=True):
        first_clock.setdefault(s, lt)

    def first_by_stamp(topic: str) -> dict[int, int]:
        out: dict[int, int] = {}
        for r in bag.raw[bag.resolve(topic)]:
            out.setdefault(int(r.publish_time), int(r.log_time))
        return out

    chain = ["/clock", "estimator/odometry", "controller/tau", "allocation/actuators"]
    seen = {"/clock": first_clock, **{t: first_by_stamp(t) for t in chain[1:]}}
    hops: dict[str, float] = {}
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        common = sorted(set(seen[a]) & set(seen[b]))
        if common:
            d = np.array([seen[b][s] - seen[a][s] for s in common]) * 1e-6
            hops[f"{a} -> {b}"] = float(np.median(d))
    # command of step k -> tick of step k+1 (the sim's integration step and publishing)
    step = int(round(dt * 1e9))
    nxt = [s for s in seen["allocation/actuators"] if s + step in first_clock]
    if nxt:
        d = np.array([first_clock[s + step] - seen["allocation/actuators"][s] for s in nxt]) * 1e-6
        hops["allocation/actuators -> next /clock"] = float(np.median(d))
    common = sorted(set(first_clock) & set(seen["allocation/actuators"]))
    lat = np.array([seen["allocation/actuators"][s] - first_clock[s] for s in common]) * 1e-6
    return BagFigures(rtf, n, dt, hops, lat if lat.size else None, np.array(common, dtype=float) * 1e-9)


@dataclass
class RunFigures:
    label: str
    spin: str
    mode: str
    record: bool
    returncode: int
    wall: float
    rtf: float  # stepping phase
    rtf_source: str
    rtf_sim: float | None
    lat_median_ms: float | None = None
    lat_p99_ms: float | None = None
    lat_n: int = 0
    bag_lat_median_ms: float | None = None
    bag_lat_p99_ms: float | None = None
    bag_lat_late: tuple[float, float] | None = None  # median, p99 [ms] for t >= LATE_S
    hops_ms: dict[str, float] = field(default_factory=dict)
    cpu_ms: dict[str, float] = field(default_factory=dict)  # CPU per step of each process (stepping phase)


def _float(d: dict[str, str], key: str) -> float | None:
    try:
        return float(d[key])
    except (KeyError, ValueError):
        return None


def run_graph(spin: str, mode_name: str, record: bool, duration: float, domain: int, bag_dir: Path) -> RunFigures:
    from msv_tools.launch import Mode, StopReason, launch_scenario

    # the launcher passes MSV_SPIN on to its nodes (its own default is lean); "executor" opts out; "composed"
    # runs every node in one msv-container process (which always spins spin_lean)
    msv_spin = "executor" if spin == "executor" else "lean"
    os.environ["MSV_SPIN"] = msv_spin
    composed = spin.startswith("composed")
    mode = Mode.LOCKSTEP if mode_name == "lockstep" else Mode.REALTIME
    listener = GraphListener(domain)
    try:
        res = launch_scenario(SCENARIO, mode=mode, duration=duration, domain_id=domain, record=record,
                              bag_dir=bag_dir, quiet=True, summarize=False, timeout=max(240.0, 20 * duration),
                              console=open(os.devnull, "w"), compose=composed, busy_poll=spin == "composed+poll")
    finally:
        time.sleep(0.2)
        listener.close()
        os.environ.pop("MSV_SPIN", None)
    if listener.cpu.spin_seen - {msv_spin}:
        raise RuntimeError(f"asked for MSV_SPIN={spin}, the launched processes had {listener.cpu.spin_seen}")
    if res.reason is StopReason.INTERRUPTED:
        raise KeyboardInterrupt  # the launcher stopped its nodes; do not start the next run
    label = f"{mode_name}, {'recorded' if record else '--no-record'}"
    c = np.array(listener.clock, dtype=np.int64).reshape(-1, 2)
    rtf_l, _ = stepping_rtf(c[:, 0], c[:, 1]) if c.size else (float("nan"), 0)
    fig = RunFigures(label, spin, mode_name, record, res.returncode, res.wall_time, rtf_l, "listener",
                     _float(listener.sim_diag, "real_time_factor"), cpu_ms=listener.cpu.per_step())
    if mode is Mode.REALTIME:
        fig.lat_median_ms = _float(listener.sim_diag, "latency_median_ms")
        fig.lat_p99_ms = _float(listener.sim_diag, "latency_p99_ms")
    if res.bag_path is not None and res.bag_path.exists():
        bf = bag_figures(res.bag_path)
        fig.rtf, fig.rtf_source, fig.hops_ms = bf.rtf, "bag", bf.hops_ms
        if bf.latency_ms is not None and mode is Mode.REALTIME:
            fig.bag_lat_median_ms = float(np.median(bf.latency_ms))
            fig.bag_lat_p99_ms = float(np.percentile(bf.latency_ms, 99))
            fig.lat_n = int(bf.latency_ms.size)
            late = bf.latency_ms[bf.latency_t >= LATE_S] if bf.latency_t is not None else np.empty(0)
            if late.size:
                fig.bag_lat_late = (float(np.median(late)), float(np.percentile(late, 99)))
        res.bag_path.unlink()
    return fig


# ------------------------------------------------------------------------------------------- helpers
def marked_processes() -> list[tuple[int, str]]:
    """Processes (other than this one) that carry this run's env marker: (pid, command line)."""
    mark = f"{MARKER}={os.getpid()}".encode()
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            if mark in (p / "environ").read_bytes().split(b"\0"):
                out.append((int(p.name), (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()))
        except OSError:
            continue
    return out


def quoted_figures() -> list[str]:
    """Headline figures of the allocation and estimator sections of docs/BENCHMARKS.md (their own scripts)."""
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else ""
    lines = []

    def section(name: str) -> str:
        m = re.search(rf"<!-- BEGIN {name} -->(.*?)<!-- END {name} -->", text, re.S)
        return m.group(1) if m else ""

    alloc = section("allocation")
    when = re.search(r"(\d{4}-\d\d-\d\d \d\d:\d\d UTC)", alloc)
    row = re.search(r"\| QP \(OSQP solve[^|]*\| *\d+ *\| *([\d.]+) *\| *([\d.]+) *\| *([\d.]+)", alloc)
    if row:
        lines.append(f"- allocation QP (OSQP solve, `scripts/bench_allocation.py`, {when.group(1) if when else '?'}): "
                     f"median {row.group(1)} µs, p95 {row.group(2)} µs, p99 {row.group(3)} µs (target median "
                     f"≤ 100 µs: {'met' if float(row.group(1)) <= 100 else 'NOT met'})")
    est = section("estimator")
    when = re.search(r"(\d{4}-\d\d-\d\d \d\d:\d\d UTC)", est)
    for m in re.finditer(r"\| (lumped[^|]*|combined[^|]*|Mariner[^|]*)\| *\d+ *\| *([\d.]+) / ([\d.]+) *\| *"
                         r"([\d.]+) / ([\d.]+)", est):
        pred, upd = float(m.group(2)), float(m.group(4))
        ok = "met" if pred <= 200 and upd <= 500 else "NOT met"
        lines.append(f"- estimator {m.group(1).strip()} (`scripts/bench_estimator.py`, "
                     f"{when.group(1) if when else '?'}): predict median {m.group(2)} µs, update median "
                     f"{m.group(4)} µs (targets 200 / 500 µs: {ok})")
    return lines or ["- allocation / estimator: see their sections (not found in docs/BENCHMARKS.md)"]


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "–" if v is None or not np.isfinite(v) else format(v, spec)


# ------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=35.0,
                    help="simulated time of each lockstep run [s] (default: the scenario's final time)")
    ap.add_argument("--rt-duration", type=float, default=10.0, help="simulated time of each real-time run [s]")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "77")))
    ap.add_argument("--layout", choices=["all", *LAYOUTS], default="all",
                    help="node layout(s) to run: one process per node (executor / lean spin) or composed")
    ap.add_argument("--repeats", type=int, default=2,
                    help="lockstep --no-record runs per layout (the host's load varies between runs)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not touch docs/BENCHMARKS.md")
    a = ap.parse_args(argv)

    os.environ[MARKER] = str(os.getpid())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("AMENT_PREFIX_PATH", str(Path(sys.prefix)))
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started in the background
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    spins = list(LAYOUTS) if a.layout == "all" else [a.layout]
    t_start = time.monotonic()
    load0 = os.getloadavg()[0]

    from msv_tools.inprocess import run_inprocess

    runs: list[RunFigures] = []
    inproc: list[Any] = []
    inproc_cpu: list[float] = []  # CPU ms per step of the in-process loop

    def in_process() -> None:
        # CPU of the loop alone: a full run minus a one-step run (the set-up: models, casadi functions, solvers)
        c0 = time.process_time()
        run_inprocess(SCENARIO, 0.0)
        c1 = time.process_time()
        r = run_inprocess(SCENARIO, a.duration)
        inproc_cpu.append(1e3 * ((time.process_time() - c1) - (c1 - c0)) / (r.t.size - 1))
        inproc.append(r)
        print(f"in process: RTF {r.real_time_factor:.2f}, CPU {inproc_cpu[-1]:.3f} ms/step", flush=True)

    interrupted = False
    try:
        with tempfile.TemporaryDirectory(prefix="bench_dp_") as tmp:
            bag_dir = Path(tmp)
            in_process()
            plan = [*[("lockstep", False, a.duration)] * a.repeats, ("lockstep", True, a.duration),
                    ("realtime", True, a.rt_duration), ("realtime", False, a.rt_duration)]
            for mode_name, record, dur in plan:
                for spin in spins:  # interleaved: the layouts see the same machine load
                    if mode_name == "lockstep" and spin not in LOCKSTEP_LAYOUTS:
                        continue
                    if mode_name == "realtime" and not record and spin == "executor":
                        continue  # the slowest layout, recorded above
                    f = run_graph(spin, mode_name, record, dur, a.domain_id, bag_dir)
                    runs.append(f)
                    print(f"{f.label:<26} {spin:<8}: exit {f.returncode}, wall {f.wall:5.1f} s, "
                          f"RTF {_fmt(f.rtf)} ({f.rtf_source}), sim's RTF {_fmt(f.rtf_sim)}"
                          + (f", latency median {_fmt(f.lat_median_ms, '.3f')} ms p99 "
                             f"{_fmt(f.lat_p99_ms, '.3f')} ms (bag {_fmt(f.bag_lat_median_ms, '.3f')} / "
                             f"{_fmt(f.bag_lat_p99_ms, '.3f')} ms)" if f.mode == "realtime" else ""), flush=True)
                    if f.cpu_ms:
                        print("  CPU ms/step: " + ", ".join(f"{k} {v:.3f}" for k, v in f.cpu_ms.items()),
                              flush=True)
            in_process()
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: nothing written", flush=True)
    time.sleep(1.0)
    strays = marked_processes()
    for pid, cmd in strays:  # ours by construction (they carry this process's marker)
        print(f"stray process {pid} ({cmd[:160]}): SIGKILL", flush=True)
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    if interrupted:
        return 130
    total = time.monotonic() - t_start
    load1 = os.getloadavg()[0]

    # ---------------------------------------------------------------- table
    ip = max(inproc, key=lambda r: r.real_time_factor)
    ip_rtf = ip.real_time_factor
    md = [
        "## DP node graph (`scripts/bench_dp.py`)",
        "",
        f"`python scripts/bench_dp.py --duration {a.duration:g} --rt-duration {a.rt_duration:g}` · {machine_line()}"
        f" · load average (1 min) {load0:.1f} at start, {load1:.1f} at end · total {total:.0f} s",
        "",
        f"`{SCENARIO}` (5 nodes, Fast DDS on loopback) for {a.duration:g} s simulated time in lockstep "
        f"and {a.rt_duration:g} s in real time, in three layouts: `executor` = one process per node, each "
        "spinning rclpy's SingleThreadedExecutor (`MSV_SPIN=executor`); `lean` = one process per node, each "
        "spinning `msv_ros.spin.spin_lean` (the launcher's default); `composed` = the same five nodes as "
        "components of one `msv-container` process, spun by one `spin_lean` thread (`msv-launch --compose`; "
        "the recorder stays a process of its own); in real time also `composed+poll` = composed with "
        "`--busy-poll` (the container's thread polls instead of sleeping: one core kept busy). Runs interleaved. "
        "RTF = real-time factor "
        "of the stepping phase (ticks with t ≥ dt: start-up and the first answer excluded); source `bag` = "
        "`/clock` stamps vs their `log_time`, `listener` = the same on the receive times of a `/clock` "
        "subscriber in the benchmark process; `sim` = the sim's diagnostics `real_time_factor` (from its first "
        "received command) as a cross-check. Middleware cost = RTF in process / RTF of the graph.",
        "",
        "| run | layout | exit | RTF | source | sim's RTF | in-process RTF / graph RTF |",
        "|---|---|---:|---:|---|---:|---:|",
    ]
    for f in runs:
        if f.mode != "lockstep":
            continue
        ratio = ip_rtf / f.rtf if f.rtf and np.isfinite(f.rtf) else float("nan")
        md.append(f"| {f.label} | {f.spin} | {f.returncode} | {_fmt(f.rtf)} | {f.rtf_source} | {_fmt(f.rtf_sim)} "
                  f"| {_fmt(ratio, '.1f')} |")
    md.append(f"| in one process, no ROS (`msv_tools.inprocess.run_inprocess`) | – | – | {ip_rtf:.2f} | "
              f"wall of the loop | – | 1.0 |")
    parts = ", ".join(f"{k} {np.median(v) * 1e6:.0f}" for k, v in ip.step_times.items())
    md += ["", f"In process, median µs per step: {parts} (in-process RTFs of the two runs: "
           f"{', '.join(f'{r.real_time_factor:.2f}' for r in inproc)}; the table uses the better)."]
    speeds = [r.real_time_factor for r in inproc]
    if len(speeds) == 2 and min(speeds) < 0.8 * max(speeds):
        md += ["", f"**The host's speed changed during this benchmark**: the same in-process loop ran at "
               f"{speeds[0]:.1f}x real time before the graph runs and {speeds[1]:.1f}x after them (the host shares "
               "its cores with other machines). Compare the layouts of one plan step (they run interleaved), "
               "not one run with another, and not these absolute figures with another run's."]
    cpu_runs = [f for f in runs if f.mode == "lockstep" and f.cpu_ms]
    if cpu_runs:
        names = sorted({k for f in cpu_runs for k in f.cpu_ms}, key=lambda k: (k == "recorder", k))
        ip_cpu = min(inproc_cpu)
        md += ["", "CPU time per step (ms; utime + stime from `/proc/<pid>/stat` every 0.2 s over the stepping "
               "phase; less sensitive to the other jobs on the machine than the RTF). Graph = the five nodes, "
               "or the container holding them (recorder and launcher not included); "
               "middleware cost = graph CPU / in-process CPU "
               f"({ip_cpu:.3f} ms per step, the lower of the two in-process runs).", "",
               "| run | layout | " + " | ".join(names) + " | graph | graph / in process |",
               "|---|---|" + "---:|" * (len(names) + 2)]
        for f in cpu_runs:
            graph = sum(v for k, v in f.cpu_ms.items() if k != "recorder")
            md.append(f"| {f.label} | {f.spin} | " + " | ".join(_fmt(f.cpu_ms.get(k), '.3f') for k in names)
                      + f" | {graph:.3f} | {graph / ip_cpu:.1f} |")
        best = min(sum(v for k, v in f.cpu_ms.items() if k != "recorder") for f in cpu_runs)
        ncpu = os.cpu_count() or 1
        md += ["", f"CPU bound on the lockstep RTF: even with the {ncpu} cores fully used in parallel, the graph "
               f"cannot step faster than {ncpu} × {DT * 1e3:g} ms / {best:.2f} ms = {ncpu * DT * 1e3 / best:.1f}× "
               "real time (the lowest graph CPU per step above); the chain sim → estimator → controller → "
               "allocation → sim is serial, so the real bound is lower. The in-process loop needs "
               f"{ip_cpu:.2f} ms per step."]
    hop_runs = [f for f in runs if f.mode == "lockstep" and f.hops_ms]
    if hop_runs:
        keys = list(hop_runs[0].hops_ms)
        md += ["", "Where a lockstep step's wall time goes (recorded runs; median per step of the recorder's "
               "receive times, ms):", "",
               "| layout | " + " | ".join(keys) + " |", "|---|" + "---:|" * len(keys)]
        for f in hop_runs:
            md.append(f"| {f.spin} | " + " | ".join(_fmt(f.hops_ms.get(k), '.2f') for k in keys) + " |")
    md += ["", "Closed-loop latency in real-time mode (`mode=Mode.REALTIME`, recorded and `--no-record`, with the "
           "scenario's "
           "`realtime_parameters`: the allocation fallback's 4 ms `nlp_deadline` and per-solve CPU limit; "
           "before them the fallback's up-to-70 ms solves in the first 5 s made the p99 ~107 ms): `sim` = the sim's "
           "own measurement, wall time from publishing step k to receiving `allocation/actuators` stamped t_k "
           "(`latency_median_ms` / `latency_p99_ms` of `/msv/msv_sim/diagnostics`, its last publication); "
           "`bag` = `log_time` of that command minus `log_time` of `/clock` t_k at the recorder; "
           f"`bag, t ≥ {LATE_S:g} s` = the same without the first {LATE_S:g} s of the run. Commands matched = "
           "steps whose command the recorder saw.", "",
           "| layout | recorded | exit | sim: median ms | sim: p99 ms | bag: median ms | bag: p99 ms | "
           f"bag, t ≥ {LATE_S:g} s: median / p99 ms | commands matched (bag) | RTF (bag) |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for f in runs:
        if f.mode == "realtime":
            md.append(f"| {f.spin} | {'yes' if f.record else 'no'} | {f.returncode} | "
                      f"{_fmt(f.lat_median_ms, '.3f')} | {_fmt(f.lat_p99_ms, '.3f')}"
                      f" | {_fmt(f.bag_lat_median_ms, '.3f')} | {_fmt(f.bag_lat_p99_ms, '.3f')} | "
                      + (f"{f.bag_lat_late[0]:.3f} / {f.bag_lat_late[1]:.3f}" if f.bag_lat_late else "–")
                      + f" | {f.lat_n} | {_fmt(f.rtf)} |")
    def lock_rtfs(layout: str) -> list[float]:
        return [f.rtf for f in runs if f.mode == "lockstep" and f.spin == layout and np.isfinite(f.rtf)]

    def lock_best(layout: str) -> float:
        v = lock_rtfs(layout)
        return max(v) if v else float("nan")

    def lat_line(layout: str) -> str:
        rt = [f for f in runs if f.mode == "realtime" and f.spin == layout]
        if not rt:
            return f"{layout}: not run"
        parts = []
        for f in rt:
            ok = (f.lat_median_ms is not None and f.lat_median_ms <= 2.0 and f.lat_p99_ms is not None
                  and f.lat_p99_ms <= 10.0)
            parts.append(f"{'recorded' if f.record else '--no-record'} {'met' if ok else 'NOT met'} (median "
                         f"{_fmt(f.lat_median_ms, '.2f')} ms, p99 {_fmt(f.lat_p99_ms, '.2f')} ms)")
        return f"{layout}: " + ", ".join(parts)

    md += ["", "Targets, per layout: lockstep graph ≥ 5× real time (best of the lockstep runs): "
           + "; ".join(f"{lay}: {'met' if lock_best(lay) >= 5 else 'NOT met'} ({_fmt(lock_best(lay))}×; "
                       f"{sum(r >= 5 for r in lock_rtfs(lay))} of {len(lock_rtfs(lay))} runs ≥ 5×)"
                       for lay in spins if lay in LOCKSTEP_LAYOUTS)
           + ". Latency median ≤ 2 ms and p99 ≤ 10 ms in real-time mode (the sim's measurement): "
           + "; ".join(lat_line(lay) for lay in spins) + ".",
           "", "Per part (their own scripts and sections):", "", *quoted_figures()]
    if strays:
        md += ["", f"Stray processes after the runs (killed): {len(strays)}."]
    text = "\n".join(md)
    print("\n" + text)
    if not a.no_write:
        write_section("dp_graph", text)
        print(f"\nwrote section dp_graph of {BENCHMARKS_MD}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
