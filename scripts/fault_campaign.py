"""Fault campaign: inject each fault class into the DP loop, its nodes and its tools, check what must hold.

Every row injects one fault and checks its expectation automatically (node alive, diagnostic named, estimate
recovered within a stated time, bag readable, exit code); the table (one row per fault, failing rows printed as
failing) goes to the terminal and to docs/RELIABILITY.md (section between the ``campaign`` markers).

Two kinds of rows:

- *in process* (``fast``): the DP loop's cores (simulator plant, estimator, controller, allocation) called in the
  lockstep order, as ``msv_tools.inprocess`` runs them, with injection points for measurements, commands, the
  force demand and the estimator's state. They take seconds and run in the test suite
  (test/unit/test_fault_campaign.py imports their functions). Command-line refusals of the launcher and the bag
  tools are fast too (no node starts).
- *graph* rows start ``msv-launch`` (separate node processes, lockstep) on the domain given by ``--domain-id``
  and inject from outside: a JointState on ``allocation/actuators``, SIGKILL of a node or of the recorder, SIGINT
  of the launcher, a second launcher on the same domain, the sockets of the running processes.

    python scripts/fault_campaign.py                 # every row, writes docs/RELIABILITY.md
    python scripts/fault_campaign.py --fast          # in-process and command-line rows only
    python scripts/fault_campaign.py --rows dropout_2s sigkill_estimator --no-write
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from msv_controller.feedback_linearization import (  # noqa: E402
    ReferencePoint,
    saturate,
)
from msv_estimator.estimator import Estimator, MeasurementStatus  # noqa: E402
from msv_estimator.models import Channel  # noqa: E402
from msv_model import CyberShip2  # noqa: E402
from msv_ros import convert, wire  # noqa: E402
from msv_ros.convert import MessageError  # noqa: E402
from msv_tools import scenario as scenarios  # noqa: E402
from msv_tools.inprocess import build_dp_cores  # noqa: E402

DOC = REPO / "docs" / "RELIABILITY.md"
BEGIN, END = "<!-- campaign:begin -->", "<!-- campaign:end -->"
PY = sys.executable
POS_TOL, HEAD_TOL = 0.05, np.radians(2.0)  # the DP set-point tolerances of the KPIs (docs/DP_RESULTS.md)


@dataclass
class Row:
    """One fault and what was checked."""

    name: str
    fault: str
    expectation: str
    passed: bool = False
    observed: str = ""
    seconds: float = 0.0


@dataclass
class Spec:
    name: str
    fast: bool
    fault: str
    expectation: str
    fn: Callable[[Row], None]  # fills observed, raises AssertionError (with the reason) if the expectation fails


ROWS: dict[str, Spec] = {}


RowFn = Callable[[Row], None]


def row(name: str, fast: bool, fault: str, expectation: str) -> Callable[[RowFn], RowFn]:
    def deco(fn: Callable[[Row], None]) -> Callable[[Row], None]:
        ROWS[name] = Spec(name, fast, fault, expectation, fn)
        return fn
    return deco


def run_row(name: str) -> Row:
    """Run one row; an unexpected exception is a failure with its text, never a crash of the campaign."""
    spec = ROWS[name]
    r = Row(spec.name, spec.fault, spec.expectation)
    t0 = time.monotonic()
    try:
        spec.fn(r)
        r.passed = True
    except AssertionError as e:
        r.observed = (r.observed + "; " if r.observed else "") + f"FAILED: {e}"
    except Exception as e:  # noqa: BLE001 - a row that crashes is reported as failing, the campaign goes on
        r.observed = (r.observed + "; " if r.observed else "") + f"FAILED: {type(e).__name__}: {e}"
    r.seconds = time.monotonic() - t0
    return r


def check(cond: bool, why: str) -> None:
    if not cond:
        raise AssertionError(why)


# ============================================================================ the DP loop with injection points


@dataclass
class LoopLog:
    t: np.ndarray
    x: np.ndarray  # true state
    x_hat: np.ndarray
    u: np.ndarray  # command sent
    u_applied: np.ndarray  # plant
    coasting: np.ndarray
    receiving: np.ndarray
    recovering: np.ndarray
    est: Estimator
    rejected_commands: int
    alloc_failures: int
    fault_counts: dict[str, int] = field(default_factory=dict)  # what the simulator's fault options injected

    def pose_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the set-point eta* = 0 [m] and |heading| [rad] per tick."""
        return np.hypot(self.x[:, 0], self.x[:, 1]), np.abs(self.x[:, 2])

    def held_from(self, t0: float) -> bool:
        """The vessel is within the set-point tolerances at every tick from t0 on."""
        pos, head = self.pose_error()
        m = self.t >= t0 - 1e-9
        return bool(np.all(pos[m] < POS_TOL) and np.all(head[m] < HEAD_TOL))

    def back_at(self, t0: float) -> float | None:
        """First time >= t0 from which the vessel stays within the tolerances to the end (None: never)."""
        pos, head = self.pose_error()
        inside = (pos < POS_TOL) & (head < HEAD_TOL)
        idx = np.flatnonzero(self.t >= t0 - 1e-9)
        out = [k for k in idx if inside[k:].all()]
        return float(self.t[out[0]]) if out else None

    def estimate_error(self) -> np.ndarray:
        return np.abs(self.x_hat[:, :3] - self.x[:, :3]).max(axis=1)


Meas = list[tuple[float, np.ndarray, np.ndarray | None]]


def dp_loop(duration: float, scenario: str = "dp_lumped", sim: dict[str, Any] | None = None,
            estimator: dict[str, Any] | None = None,
            on_measure: Callable[[float, Meas], Meas] | None = None,
            on_tick: Callable[[float, Estimator], None] | None = None,
            on_tau: Callable[[float, np.ndarray], np.ndarray] | None = None,
            on_command: Callable[[float, np.ndarray], np.ndarray] | None = None) -> LoopLog:
    """The lockstep DP loop of ``scenario`` (``msv_tools.inprocess.run_inprocess``'s order) with injection points:

    - ``on_measure(t, [(stamp, y, R)])`` -> the pose measurements delivered at tick t (drop, add, change);
    - ``on_tick(t, est)`` just before the estimator's tick (corrupt its state);
    - ``on_tau(t, tau)`` -> the force demand given to the allocation;
    - ``on_command(t, u)`` -> the command on ``allocation/actuators`` (both the plant and the estimator receive it;
      the plant refuses what its node refuses: a non-finite command keeps the last one).

    ``sim`` / ``estimator`` are parameter overrides of those nodes (e.g. fault options).
    """
    overrides = {k: v for k, v in (("msv_sim", sim), ("msv_estimator", estimator)) if v}
    sc = scenarios.load_scenario(scenario, overrides or None, duration=duration)
    cores = build_dp_cores(sc, duration)
    plant, est, reference, ctrl, alloc = cores.plant, cores.estimator, cores.reference, cores.controller, \
        cores.allocator
    model, tau_min, tau_max = cores.model, cores.tau_min, cores.tau_max
    sim_cfg = sc.config("msv_sim")
    n = int(round(duration / cores.dt)) + 1
    t = np.empty(n)
    xs, xh = np.empty((n, 6)), np.empty((n, 6))
    us, ua = np.empty((n, model.n_u)), np.empty((n, model.n_u))
    flags = np.zeros((n, 3), dtype=bool)
    rejected = failures = 0
    R_pose = np.diag(np.square(sim_cfg.pose_std))
    for k in range(n):
        out = plant.output()
        tk = out.t
        meas: Meas = []
        if out.pose_measurement is not None:
            meas.append((float(out.pose_stamp if out.pose_stamp is not None else tk), out.pose_measurement, R_pose))
        if on_measure is not None:
            meas = on_measure(tk, meas)
        for stamp, y, R in meas:
            est.add_measurement(Channel.POSE, stamp, y, R)
        if on_tick is not None:
            on_tick(tk, est)
        est.step(tk)
        x_hat = est.x[:6].copy()
        ref = ReferencePoint(*reference.evaluate(tk))
        c = ctrl.compute(x_hat, ref, est.disturbance, None if est.wind is None else np.asarray(est.wind))
        tau, _ = saturate(c.tau_c, tau_min, tau_max)
        if on_tau is not None:
            tau = on_tau(tk, tau)
        res = alloc.allocate(tau, x_hat)
        if not getattr(res, "success", True):
            failures += 1
        u = res.u if on_command is None else on_command(tk, res.u.copy())
        est.set_input(u, tk)
        try:
            plant.set_command(u)
        except ValueError:
            rejected += 1  # msv_sim: rejected_command, the last command kept
        t[k], xs[k], xh[k], us[k], ua[k] = tk, out.x, x_hat, u, out.u_applied
        flags[k] = (est.coasting, est.receiving(Channel.POSE), est.recovering)
        if k < n - 1:
            plant.step()
    return LoopLog(t, xs, xh, us, ua, flags[:, 0], flags[:, 1], flags[:, 2], est, rejected, failures,
                   dict(plant.fault_counts))


@contextlib.contextmanager
def native_output() -> Iterator[list[str]]:
    """Capture what native code (CasADi, IPOPT) writes to the process's stdout/stderr file descriptors."""
    got: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 1)
        os.dup2(tmp.fileno(), 2)
        try:
            yield got
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            got.append(tmp.read().decode(errors="replace"))


_CLEAN: dict[float, LoopLog] = {}


def clean(duration: float) -> LoopLog:
    """The fault-free loop (cached): the twin a rejected input must leave no trace against."""
    if duration not in _CLEAN:
        _CLEAN[duration] = dp_loop(duration)
    return _CLEAN[duration]


T_FAULT = 30.0  # s: the DP loop is at its set-point from ~27 s (Tab. 9.2 transient)
RECOVERY = 15.0  # s: the stated recovery time of the loop after a fault


def _recovered(r: Row, log: LoopLog, t_fault: float, t_end_fault: float | None = None) -> None:
    """The vessel at its set-point before the fault and back within RECOVERY s of the fault's end."""
    t_end = t_fault if t_end_fault is None else t_end_fault
    pos, head = log.pose_error()
    k = np.flatnonzero(log.t <= t_fault - 1e-9)[-1]
    back = log.back_at(t_end)
    r.observed += (f"{'; ' if r.observed else ''}pose error before {pos[k]:.3f} m, max after "
                   f"{pos[log.t >= t_fault].max():.3f} m / {np.degrees(head[log.t >= t_fault].max()):.2f} deg; "
                   f"back within tolerance at {'never' if back is None else f'{back - t_end:.2f} s after'}")
    check(pos[k] < POS_TOL and head[k] < HEAD_TOL, "not at the set-point before the fault")
    check(back is not None and back - t_end <= RECOVERY, f"not back at the set-point within {RECOVERY:.0f} s")


# ============================================================================ in-process rows


@row("actuators_1e9", True, "one JointState on allocation/actuators with shaft speeds of +-1e9 (t = 30 s)",
     f"saturated as the plant applies it (saturated_inputs 1); no divergence, no numerical failure, no CasADi "
     f"'Inf detected'; vessel back at the set-point within {RECOVERY:.0f} s")
def row_actuators_1e9(r: Row) -> None:
    bad = np.array([1e9, 0.0, -1e9, 0.0, 1e9])

    def cmd(t: float, u: np.ndarray) -> np.ndarray:
        return bad.copy() if abs(t - T_FAULT) < 1e-9 else u

    with native_output() as out:
        log = dp_loop(T_FAULT + 20.0, on_command=cmd)
    c = log.est.counters
    inf_lines = out[0].count("Inf detected")
    r.observed = (f"saturated_inputs {c['saturated_inputs']}, divergences {c['divergences']}, numerical_failures "
                  f"{c['numerical_failures']}, estimate error max {log.estimate_error()[log.t >= T_FAULT].max():.3f} "
                  f"m, allocation failures {log.alloc_failures}, 'Inf detected' lines {inf_lines}")
    check(c["saturated_inputs"] == 1, "the command was not counted as saturated")
    check(c["divergences"] == 0 and c["numerical_failures"] == 0, "the estimate failed")
    check(inf_lines == 0, "CasADi reported Inf")
    _recovered(r, log, T_FAULT)


@row("estimator_divergence", True, "estimate corrupted at t = 30 s (surge speed 1e3 m/s)",
     "divergence detected and named (divergences 1, last_divergence), re-initialised from the next pose "
     f"measurement (recovering for <= 0.05 s); vessel back at the set-point within {RECOVERY:.0f} s")
def row_estimator_divergence(r: Row) -> None:
    def corrupt(t: float, est: Estimator) -> None:
        if abs(t - T_FAULT) < 1e-9:
            est.filter.x = est.filter.x.copy()  # type: ignore[union-attr]
            est.filter.x[3] = 1e3  # type: ignore[union-attr]

    log = dp_loop(T_FAULT + 20.0, on_tick=corrupt)
    c = log.est.counters
    rec_s = float(log.recovering.sum()) * 0.01
    r.observed = f"divergences {c['divergences']} ({log.est.last_divergence}); recovering {rec_s:.2f} s"
    check(c["divergences"] == 1 and "speed" in log.est.last_divergence, "divergence not detected / named")
    check(0.0 < rec_s <= 0.05 + 1e-9, "not re-initialised from the next measurement")
    _recovered(r, log, T_FAULT)


@row("nan_inf", True, "NaN and Inf in pose measurements (1 s) and one NaN command, from t = 30 s",
     "each rejected and counted (non_finite_measurements, non_finite_inputs; the plant keeps its last command); "
     "the loop as if they never came (estimate equal to the clean run's until the gap's effect)")
def row_nan_inf(r: Row) -> None:
    def meas(t: float, m: Meas) -> Meas:
        if T_FAULT <= t < T_FAULT + 1.0 and m:
            stamp, y, R = m[0]
            y = y.copy()
            y[int(round(t * 20)) % 3] = np.nan if int(round(t * 20)) % 2 else np.inf
            return [(stamp, y, R)]
        return m

    def cmd(t: float, u: np.ndarray) -> np.ndarray:
        return np.full_like(u, np.nan) if abs(t - (T_FAULT + 0.5)) < 1e-9 else u

    log = dp_loop(T_FAULT + 20.0, on_measure=meas, on_command=cmd)
    c = log.est.counters
    r.observed = (f"non_finite_measurements {c['non_finite_measurements']}, non_finite_inputs "
                  f"{c['non_finite_inputs']}, plant rejected {log.rejected_commands}; estimate finite "
                  f"{bool(np.isfinite(log.x_hat).all())}")
    check(c["non_finite_measurements"] == 20 and c["non_finite_inputs"] == 1 and log.rejected_commands == 1,
          "not every bad value was counted")
    base = clean(T_FAULT + 20.0)
    m = log.t < T_FAULT
    check(np.array_equal(log.x_hat[m], base.x_hat[m]), "differs from the clean run before the fault")
    _recovered(r, log, T_FAULT, T_FAULT + 1.0)


@row("backwards_stamps", True, "every pose measurement of t in [30, 31) s delivered again 0.5 s later",
     "counted late/backwards, fused once: the estimate is bit-identical to the clean run's")
def row_backwards(r: Row) -> None:
    old: list[tuple[float, np.ndarray, np.ndarray | None]] = []

    def meas(t: float, m: Meas) -> Meas:
        if T_FAULT <= t < T_FAULT + 1.0:
            old.extend((s, y.copy(), R) for s, y, R in m)
        again = [p for p in old if abs(p[0] + 0.5 - t) < 1e-9]
        return m + again

    log = dp_loop(T_FAULT + 5.0, on_measure=meas)
    c = log.est.counters
    base = clean(T_FAULT + 5.0)
    same = np.array_equal(log.x_hat, base.x_hat[: log.t.size])
    r.observed = f"late {c['late_measurements']}, backwards {c['backwards_stamps']}; identical to clean: {same}"
    check(c["late_measurements"] + c["backwards_stamps"] == 20, "not every re-sent measurement was counted")
    check(same, "the re-sent measurements changed the estimate")


@row("future_stamps", True, "three pose measurements stamped +0.3 s ahead (inside max_future_stamp) at t = 30 s",
     "buffered, the real measurements after them neither backwards nor lost (only the 3 of the same stamps: "
     "duplicate); set-point held")
def row_future(r: Row) -> None:
    def meas(t: float, m: Meas) -> Meas:
        if abs(t - T_FAULT) < 1e-9 and m:
            s, y, R = m[0]
            return m + [(s + 0.3 + 0.05 * i, y.copy(), R) for i in range(3)]
        return m

    log = dp_loop(T_FAULT + 5.0, on_measure=meas)
    c = log.est.counters
    base = clean(T_FAULT + 5.0).est.counters
    r.observed = (f"backwards {c['backwards_stamps']}, duplicates {c['duplicate_stamps']}, updates "
                  f"{c['updates']} + gated {c['gate_rejections']} vs clean {base['updates']}")
    check(c["backwards_stamps"] == 0, "real measurements counted as backwards")
    check(c["duplicate_stamps"] == 3, "more than the 3 real measurements of the same stamps lost")
    check(c["updates"] + c["gate_rejections"] == base["updates"], "a measurement was lost")
    check(log.held_from(T_FAULT), "left the set-point")


@row("outlier_10sigma", True, "five single 10-sigma pose outliers (t = 30, 31, ..., 34 s)",
     "gated (gate_rejections 5): the estimate as if they never came (clean run to 1e-9) and the set-point held")
def row_outlier(r: Row) -> None:
    times = {round(T_FAULT + i, 6) for i in range(5)}

    def meas(t: float, m: Meas) -> Meas:
        if round(t, 6) in times and m:
            s, y, R = m[0]
            y = y.copy()
            y[0] += 10 * 0.05
            return [(s, y, R)]
        return m

    def drop(t: float, m: Meas) -> Meas:
        return [] if round(t, 6) in times else m

    log = dp_loop(T_FAULT + 6.0, on_measure=meas)
    twin = dp_loop(T_FAULT + 6.0, on_measure=drop)
    c = log.est.counters
    diff = float(np.abs(log.x_hat - twin.x_hat).max())
    r.observed = f"gate_rejections {c['gate_rejections']}, max difference to the twin without them {diff:.1e}"
    check(c["gate_rejections"] == 5, "not every outlier gated")
    check(diff < 1e-9, "an outlier moved the estimate")
    check(log.held_from(T_FAULT), "left the set-point")


@row("outlier_burst", True, "simulator fault option: 1 s burst of 10-sigma pose outliers (fault_pose_outlier)",
     "gated (about 20, re-acquisition after gate_max_consecutive), estimate within 0.1 m of the truth 2 s after; "
     f"vessel back at the set-point within {RECOVERY:.0f} s")
def row_outlier_burst(r: Row) -> None:
    log = dp_loop(T_FAULT + 20.0, sim={"fault_pose_outlier": [T_FAULT, T_FAULT + 1.0, 10.0]})
    c = log.est.counters
    err = log.estimate_error()[log.t >= T_FAULT + 3.0].max()
    r.observed = f"gate_rejections {c['gate_rejections']}, estimate error from 2 s after {err:.3f} m"
    check(c["gate_rejections"] >= 19, "the burst was not gated")
    check(err < 0.1, "estimate not recovered 2 s after the burst")
    _recovered(r, log, T_FAULT, T_FAULT + 1.0)


@row("dropout_2s", True, "simulator fault option: 2.5 s pose dropout (fault_pose_dropout)",
     "coasting flagged after measurement_timeout (2 s) with 'no measurement' (receiving false), cleared by the "
     "first measurement after the gap, estimate within 0.1 m of the truth 1 s after; set-point held")
def row_dropout(r: Row) -> None:
    t1 = T_FAULT + 2.5
    log = dp_loop(T_FAULT + 10.0, sim={"fault_pose_dropout": [T_FAULT, t1]})
    c = log.est.counters
    coast = log.coasting & (log.t < t1)
    after = log.t >= t1 + 1e-9
    err = log.estimate_error()[log.t >= t1 + 1.0].max()
    r.observed = (f"timeouts {c['timeouts']}, coasting {coast.sum() * 0.01:.2f} s (receiving during it: "
                  f"{bool(log.receiving[coast].any())}), coasting after the gap: {bool(log.coasting[after].any())}, "
                  f"estimate error 1 s after {err:.3f} m")
    check(c["timeouts"] == 1 and coast.any() and not log.receiving[coast].any(), "dropout not flagged as such")
    check(not log.coasting[after].any(), "coasting not cleared")
    check(err < 0.1, "estimate not recovered 1 s after the gap")
    check(log.held_from(T_FAULT), "left the set-point")


@row("frozen_sensor", True, "simulator fault option: pose sensor frozen for 3 s (fault_pose_frozen)",
     "from the 10th exact repeat on (frozen_repeats) the repeats are refused (frozen_measurements), the filter "
     f"coasts; estimate within 0.1 m 1 s after; vessel back at the set-point within {RECOVERY:.0f} s")
def row_frozen(r: Row) -> None:
    t1 = T_FAULT + 3.0
    log = dp_loop(T_FAULT + 20.0, sim={"fault_pose_frozen": [T_FAULT, t1]})
    c = log.est.counters
    err = log.estimate_error()[log.t >= t1 + 1.0].max()
    r.observed = f"frozen_measurements {c['frozen_measurements']}, estimate error 1 s after {err:.3f} m"
    check(c["frozen_measurements"] == 60 - 9, "the frozen values were not refused from the 10th repeat on")
    check(err < 0.1, "estimate not recovered")
    _recovered(r, log, T_FAULT, t1)


@row("stamp_jitter", True, "simulator fault option: pose stamps jittered by N(0, 5 ms) for 10 s "
     "(fault_pose_stamp_jitter)",
     "late/backwards/duplicate stamps counted, the rest fused at their stamps; estimate within 0.05 m of the "
     "truth; set-point held")
def row_jitter(r: Row) -> None:
    log = dp_loop(T_FAULT + 12.0, sim={"fault_pose_stamp_jitter": [T_FAULT, T_FAULT + 10.0, 0.005]})
    c = log.est.counters
    err = log.estimate_error()[log.t >= T_FAULT].max()
    r.observed = (f"late {c['late_measurements']}, backwards {c['backwards_stamps']}, updates {c['updates']}, "
                  f"estimate error max {err:.3f} m")
    check(err < 0.05, "estimate error too large")
    check(log.held_from(T_FAULT), "left the set-point")


@row("demand_1e6", True, "force demand tau* = 1e6 N / N m to the allocation for 0.1 s (t = 30 s)",
     "allocation answers within the actuator bounds (no NaN), plant applies it rate-limited; vessel back at the "
     f"set-point within {RECOVERY:.0f} s")
def row_demand(r: Row) -> None:
    def tau(t: float, tau: np.ndarray) -> np.ndarray:
        return np.full(3, 1e6) if T_FAULT <= t < T_FAULT + 0.1 else tau

    log = dp_loop(T_FAULT + 20.0, on_tau=tau)
    cs = CyberShip2()
    m = (log.t >= T_FAULT) & (log.t < T_FAULT + 0.1)
    ok = bool(np.isfinite(log.u).all() and np.all(log.u[m] <= cs.u_max + 1e-9) and np.all(log.u[m] >= cs.u_min - 1e-9))
    r.observed = f"commands finite and within bounds: {ok}"
    check(ok, "the allocation answered outside the bounds")
    _recovered(r, log, T_FAULT, T_FAULT + 0.1)


@row("pose_frame_covariance", True, "pose measurements in frame 'odom', with a negative variance, with an "
     "all-zero covariance", "frame refused by the decoder (MessageError naming it: node rejected_pose); negative / "
     "non-PSD covariance refused (bad_covariances); all-zero accepted and counted (zero_covariances)")
def row_pose_frame(r: Row) -> None:
    R = 0.0025 * np.eye(3)
    try:
        wire.decode_pose_measurement(wire.encode_pose_measurement(1.0, np.zeros(3), R, frame_id="odom"))
        frame_msg = ""
    except MessageError as e:
        frame_msg = str(e)
    est = Estimator(scenarios.load_scenario("dp_lumped").config("msv_estimator"))
    est.step(0.0)
    s1 = est.add_measurement(Channel.POSE, 0.05, np.zeros(3), np.diag([1.0, -1.0, 1.0]))
    s2 = est.add_measurement(Channel.POSE, 0.05, np.zeros(3), np.array([[1.0, 2, 0], [2, 1, 0], [0, 0, 1]]))
    s3 = est.add_measurement(Channel.POSE, 0.05, np.zeros(3), np.zeros((3, 3)))
    r.observed = f"decoder: {frame_msg!r}; statuses {s1.value}, {s2.value}, {s3.value}"
    check("frame_id 'odom', expected 'map'" in frame_msg, "frame not refused")
    check(s1 is s2 is MeasurementStatus.BAD_COVARIANCE and s3 is MeasurementStatus.BUFFERED
          and est.counters["zero_covariances"] == 1, "covariances not checked")


@row("scenario_dp_faults", True, "config/scenarios/dp_faults.yaml: dp_lumped with a 2 s dropout, 1 s of 10-sigma "
     "outliers, 2 s frozen sensor, 4 s of 2 ms stamp jitter (30-45 s), set in the scenario file",
     "the simulator injects each (its fault counters), the estimator names each (timeouts, gate_rejections, "
     f"frozen_measurements), no divergence; vessel back at the set-point within {RECOVERY:.0f} s of the last")
def row_scenario_faults(r: Row) -> None:
    log = dp_loop(50.0, scenario="dp_faults")
    f, c = log.fault_counts, log.est.counters
    r.observed = (f"injected: dropped {f['pose_dropped']}, outliers {f['pose_outliers']}, frozen {f['pose_frozen']}, "
                  f"jittered {f['pose_jittered']}; estimator: timeouts {c['timeouts']}, gate_rejections "
                  f"{c['gate_rejections']}, frozen_measurements {c['frozen_measurements']}, divergences "
                  f"{c['divergences']}")
    check(f["pose_dropped"] == 40 and f["pose_outliers"] == 20 and f["pose_frozen"] == 40
          and f["pose_jittered"] == 80, "the scenario's faults were not all injected")
    check(c["timeouts"] >= 1 and c["gate_rejections"] >= 19 and c["frozen_measurements"] >= 1,
          "a fault was not named by the estimator")
    check(c["divergences"] == 0, "the estimate diverged")
    _recovered(r, log, 30.0, 45.0)


def _mutations(data: bytes, n: int, seed: int) -> Iterator[bytes]:
    """``n`` seeded corruptions of ``data``: truncations, flipped bytes, random lengths, random bytes."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        b = bytearray(data)
        kind = i % 4
        if kind == 0:
            yield bytes(b[: int(rng.integers(0, len(b)))])
        elif kind == 1:
            for _ in range(int(rng.integers(1, 8))):
                b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            yield bytes(b)
        elif kind == 2:
            pos = 4 * int(rng.integers(1, len(b) // 4))
            b[pos : pos + 4] = int(rng.integers(0, 2**32)).to_bytes(4, "little")
            yield bytes(b)
        else:
            yield wire.ENCAPSULATION_LE + rng.integers(0, 256, int(rng.integers(0, 200))).astype(np.uint8).tobytes()


@row("malformed_messages", True, "4000 corrupted serialized JointState / pose / odometry / clock messages "
     "(truncated, flipped bytes, bad lengths, random) and JointStates with wrong names or lengths",
     "each decodes or raises MessageError (the nodes' rejected_* diagnostics), nothing else; no value non-finite "
     "passes the decoder")
def row_malformed(r: Row) -> None:
    cs = CyberShip2()
    samples = {
        "actuators": (wire.encode_actuators(1.0, np.ones(cs.n_u)), wire.decode_actuators),
        "pose": (wire.encode_pose_measurement(1.0, np.ones(3), np.eye(3)), wire.decode_pose_measurement),
        "odometry": (wire.encode_odometry(1.0, np.ones(3), np.ones(3), np.eye(6)), wire.decode_odometry),
        "clock": (wire.encode_clock(1.0), wire.decode_clock),
    }
    counts = {"decoded": 0, "refused": 0}
    others: list[str] = []
    for k, (name, (data, decode)) in enumerate(samples.items()):
        for bad in _mutations(data, 1000, seed=k):
            try:
                got = decode(bad)
                counts["decoded"] += 1
                values = got if isinstance(got, tuple) else (got,)
                if not all(np.isfinite(v).all() for v in values if isinstance(v, np.ndarray | float)):
                    others.append(f"{name}: a non-finite value decoded")
            except MessageError:
                counts["refused"] += 1
            except Exception as e:  # noqa: BLE001 - what this row looks for
                others.append(f"{name}: {type(e).__name__}: {e}")
    j = convert.actuators_msg(1.0, np.ones(cs.n_u))
    j.name = ["a", "b", "c", "d", "e"]
    wrong = [j, convert.actuators_msg(1.0, np.ones(cs.n_u))]
    wrong[1].velocity = [1.0, 2.0]
    for m in wrong:
        try:
            wire.decode_actuators(m)
            others.append("a JointState with wrong names/lengths decoded")
        except MessageError:
            counts["refused"] += 1
    r.observed = f"{counts['decoded']} decoded, {counts['refused']} refused, {len(others)} other errors"
    check(not others, "; ".join(others[:3]))


_BOX = np.array([[50.0, 10.0], [50.0, -10.0], [-50.0, -10.0], [-50.0, 10.0]])  # a 100 m x 20 m hull (FRD)


def _obstacles(n: int, seed: int, spread: float = 20000.0, clear: float = 1000.0) -> list[Any]:
    """``n`` moored targets in a square of +-``spread`` m, none within ``clear`` m of the path x in [0, 5000] m, y =
    0 (so that a plan exists: the row is about the number of targets, not an unavoidable one)."""
    from msv_ais_bridge.obstacles import Obstacle

    rng = np.random.default_rng(seed)
    out: list[Any] = []
    while len(out) < n:
        p = rng.uniform(-spread, spread, 2)
        if abs(p[1]) < clear and -clear < p[0] < 5000.0 + clear:
            continue
        out.append(Obstacle(mmsi=100000 + len(out), t_report=0.0, position=p, heading=float(rng.uniform(0, 2 * np.pi)),
                            sog=0.0, course=0.0, polygon=_BOX))
    return out


@row("mpc_obstacles", True, "MPC: garbage targets (NaN / Inf position, empty, 1- and 2-point, collapsed and "
     "collinear footprints, NaN speed) and 10 000 valid moored targets within 20 km (none within 1 km of the path)",
     "garbage refused and counted by the obstacle memory (the node's rejected_targets); with 10 000 targets the "
     "solve returns a finite plan with at most k_max obstacle slots (culling, the stated cap); step time measured")
def row_mpc_obstacles(r: Row) -> None:
    from msv_ais_bridge.obstacles import Obstacle
    from msv_controller.nmpc import MPCStatus, NMPCConfig, PathFollowingNMPC
    from msv_controller.obstacle_memory import ObstacleMemory
    from msv_guidance.path import WaypointPath

    def ob(**kw: Any) -> Any:
        base = dict(mmsi=1, t_report=0.0, position=np.array([300.0, 0.0]), heading=0.0, sog=0.0, course=0.0,
                    polygon=_BOX)
        base.update(kw)
        return Obstacle(**base)

    garbage = [ob(mmsi=1, position=np.array([np.nan, 0.0])), ob(mmsi=2, position=np.array([np.inf, 0.0])),
               ob(mmsi=3, polygon=np.zeros((0, 2))), ob(mmsi=4, polygon=np.array([[1.0, 1.0]])),
               ob(mmsi=5, polygon=np.array([[0.0, 0.0], [1.0, 0.0]])), ob(mmsi=6, polygon=np.zeros((4, 2))),
               ob(mmsi=7, polygon=np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])), ob(mmsi=8, sog=float("nan"))]
    memory = ObstacleMemory()
    bad = memory.add(garbage)
    cfg = NMPCConfig(k_max=2, max_cpu_time=20.0)
    mpc = PathFollowingNMPC(cfg)
    mpc.set_path(WaypointPath.from_waypoints([[0.0, 0.0], [5000.0, 0.0]]))
    x = mpc.model.initial_state()
    memory.add(_obstacles(10000, seed=1))
    many = memory.select(0.0)
    w0 = time.perf_counter()
    res = mpc.step(0.0, x, many)
    wall = time.perf_counter() - w0
    ok_status = (MPCStatus.OPTIMAL, MPCStatus.SUBOPTIMAL)
    r.observed = (f"garbage refused {bad} of {len(garbage)}; 10 000 targets: "
                  f"{res.status.name}, obstacles {res.n_obstacles_before} -> {res.n_obstacles_after} after culling, "
                  f"step {wall:.2f} s (one run, host load not controlled)")
    check(bad == len(garbage), "garbage targets accepted")
    check(len(many) == 10000, "valid targets lost")
    check(bool(np.isfinite(res.u_plan).all()) and res.status in ok_status, f"no usable plan: {res.message}")
    check(res.n_obstacles_after <= cfg.k_max, "more obstacles than slots")


@row("ais_garbage_and_10000", True, "AIS bridge: 5000 mutated / garbage NMEA inputs (the bridge's fuzz mutator), "
     "then 10 000 valid position reports of distinct MMSIs near the own vessel",
     "every garbage line dropped with a reason or decoded, nothing raises; 10 000 targets tracked (max_targets "
     "10 000, one more evicts the oldest); snapshot time measured")
def row_ais(r: Row) -> None:
    import random

    from pyais import encode_dict

    from msv_ais_bridge.decode import NmeaDecoder
    from msv_ais_bridge.fuzz import Mutator, seed_sentences
    from msv_ais_bridge.tracks import Tracker, TrackerConfig

    rng = random.Random(5)
    mut = Mutator(rng, seed_sentences(rng, n_targets=10, n_crowd=50))
    dec, trk = NmeaDecoder(), Tracker(TrackerConfig(radar_range=float("inf")))
    raised: list[str] = []
    t = 0.0
    for i in range(5000):
        _, lines = mut.next_input()
        for line in lines:
            try:
                trk.update_many(dec.feed(line, t))
            except Exception as e:  # noqa: BLE001 - what this row looks for
                raised.append(f"{type(e).__name__}: {e}")
        if i % 64 == 0:
            try:
                trk.snapshot(t)
            except Exception as e:  # noqa: BLE001
                raised.append(f"snapshot: {type(e).__name__}: {e}")
        t += 0.01
    drops = sum(dec.drops.values())
    dec2, trk2 = NmeaDecoder(), Tracker(TrackerConfig(radar_range=float("inf")))
    cfg = TrackerConfig()
    t0 = 100.0
    for i in range(10001):
        data = {"type": 1, "mmsi": 200000000 + i, "lat": cfg.origin_lat + 0.02 * (i % 100) / 100,
                "lon": cfg.origin_lon + 0.03 * (i // 100) / 100, "speed": 5.0, "course": 45.0, "heading": 45}
        for sentence in encode_dict(data, talker_id="AI", sentence_type="VDM"):
            trk2.update_many(dec2.feed(sentence.encode(), t0 + 1e-4 * i))
    w0 = time.perf_counter()
    snap = trk2.snapshot(t0 + 1.5)
    wall = time.perf_counter() - w0
    r.observed = (f"garbage: {dec.sentences} sentences, {drops} dropped with a reason, {len(raised)} raised; valid: "
                  f"{trk2.n_targets} tracked, {len(snap.obstacles)} in the snapshot, evicted "
                  f"{trk2.stats.get('evicted', 0)}; snapshot {wall * 1e3:.0f} ms (one run)")
    check(not raised, "; ".join(raised[:2]))
    check(trk2.n_targets == 10000 and trk2.stats.get("evicted", 0) == 1, "max_targets not held")
    check(len(snap.obstacles) == 10000, "targets missing from the snapshot")


@row("report_truncated_bag", False, "msv-report of a dp_lumped bag cut at 50 % (a recorder that could not close "
     "it)", "the KPIs printed with a 'truncated at t = ... s' banner, no traceback")
def row_report_truncated(r: Row) -> None:
    with tempfile.TemporaryDirectory() as d:
        launch = start_launch(Path(d), duration=10.0)
        rc = launch.wait(240)
        check(rc == 0, f"the run failed (rc {rc})")
        bag = launch.bag()
        assert bag is not None
        mcap = next(bag.glob("*.mcap")) if bag.is_dir() else bag
        data = mcap.read_bytes()
        cut = Path(d) / "cut"
        cut.mkdir()
        (cut / "cut_0.mcap").write_bytes(data[: len(data) // 2])
        p = _run([PY, "-m", "msv_tools.report", str(cut), "-o", str(Path(d) / "fig"), "--no-smooth"], timeout=300)
        text = p.stdout + p.stderr
        banner = [ln for ln in text.splitlines() if "truncated at t = " in ln]
        r.observed = f"rc {p.returncode}; {banner[0].strip()[:100] if banner else 'no banner'}"
        check("Traceback" not in text, "traceback")
        check(bool(banner), "no truncation banner")


# ============================================================================ command-line rows (no node starts)


def _run(args: list[str], timeout: float = 120.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=e, cwd=REPO)


def _one_line_refusal(r: Row, args: list[str], *, must: str = "") -> None:
    p = _run(args)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    started = "started" in p.stdout.lower() or "[msv_" in p.stdout
    r.observed += f"{'; ' if r.observed else ''}rc {p.returncode}: {lines[0][:110] if lines else '(no message)'}"
    check(p.returncode == 2, f"exit code {p.returncode}, expected 2")
    check("Traceback" not in p.stderr, "traceback instead of a one-line error")
    check(len(lines) >= 1, "no message")
    check(not started, "nodes were started")
    if must:
        check(must in p.stderr, f"message does not name {must!r}")


LAUNCH = [PY, "-m", "msv_tools.launch"]


@row("unknown_parameter", True, "msv-launch dp_lumped --set msv_controller.nonexistent=1",
     "refused before any node starts: one line naming the parameter and the nearest known names, rc 2")
def row_unknown_parameter(r: Row) -> None:
    _one_line_refusal(r, [*LAUNCH, "dp_lumped", "--set", "msv_controller.nonexistent=1", "--no-record"],
                      must="nonexistent")


@row("bad_parameter_values", True, "msv-launch dp_lumped with --set msv_sim.wind_speed=abc / "
     "msv_estimator.window=-1 / msv_sim.dt=0", "each refused before any node starts: one line per error naming "
     "node, parameter and rule, rc 2")
def row_bad_values(r: Row) -> None:
    for item, name in (("msv_sim.wind_speed=abc", "wind_speed"), ("msv_estimator.window=-1", "window"),
                       ("msv_sim.dt=0", "dt")):
        _one_line_refusal(r, [*LAUNCH, "dp_lumped", "--set", item, "--no-record"], must=name)


@row("bad_bag_files", True, "msv-replay of a missing file, a zero-byte file, a non-MCAP file",
     "one-line error naming the file, rc 2, no traceback")
def row_bad_bags(r: Row) -> None:
    with tempfile.TemporaryDirectory() as d:
        empty = Path(d) / "empty.mcap"
        empty.write_bytes(b"")
        text = Path(d) / "notes.mcap"
        text.write_text("not a bag\n" * 10)
        for path in (Path(d) / "missing.mcap", empty, text):
            _one_line_refusal(r, [PY, "-m", "msv_tools.replay", str(path), "--wait", "0"], must=path.name)


# ============================================================================ graph rows (msv-launch, node processes)


@dataclass
class Launch:
    proc: subprocess.Popen
    bag_dir: Path
    log_dir: Path
    out: list[str] = field(default_factory=list)

    def wait(self, timeout: float) -> int:
        try:
            o, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGINT)
            o, _ = self.proc.communicate(timeout=60)
        self.out.append(o or "")
        return int(self.proc.returncode)

    @property
    def text(self) -> str:
        return "".join(self.out)

    def bag(self) -> Path | None:
        found = sorted(self.bag_dir.glob("*"))
        return found[0] if found else None


DOMAIN = 64


def start_launch(tmp: Path, *extra: str, domain: int | None = None, duration: float = 20.0,
                 scenario: str = "dp_lumped") -> Launch:
    bag_dir, log_dir = tmp / "bags", tmp / "logs"
    args = [*LAUNCH, scenario, "--domain-id", str(DOMAIN if domain is None else domain), "--duration",
            str(duration), "--bag-dir", str(bag_dir), "--log-dir", str(log_dir), "--quiet", *extra]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=REPO,
                            start_new_session=True)
    return Launch(proc, bag_dir, log_dir)


def descendants(pid: int) -> dict[int, str]:
    """pid -> command line of every process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    cmd: dict[int, str] = {}
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmd[int(p.name)] = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(p.name))
    out: dict[int, str] = {}
    todo = [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out[c] = cmd.get(c, "")
            todo.append(c)
    return out


def find_node(launch: Launch, node: str, timeout: float = 60.0) -> int:
    """pid of the process of ``node`` (``__node:=<node>``, or the recorder) started by ``launch``."""
    key = "msv_tools.record" if node == "recorder" else f"__node:={node}"
    end = time.monotonic() + timeout
    while time.monotonic() < end and launch.proc.poll() is None:
        for pid, c in descendants(launch.proc.pid).items():
            if key in c or (node == "recorder" and "msv-record" in c):
                return pid
        time.sleep(0.2)
    if launch.proc.poll() is not None:
        launch.wait(10)
        raise AssertionError(f"the launcher ended before {node} was found: {launch.text.strip().splitlines()[-2:]}")
    raise AssertionError(f"no process of {node} found")


def wait_running(launch: Launch, seconds: float) -> None:
    """Let the graph run: until the simulator has its first command (its log says so), then ``seconds`` more."""
    log = launch.log_dir / "msv_sim.log"
    end = time.monotonic() + 120.0
    while time.monotonic() < end and launch.proc.poll() is None:
        with contextlib.suppress(OSError):
            if "the graph is running" in log.read_text(errors="replace"):
                break
        time.sleep(0.2)
    else:
        raise AssertionError("the graph did not start running")
    time.sleep(seconds)


def rosbags_count(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return sum(1 for _ in reader.messages())


def _bag_readable(r: Row, launch: Launch, recover: bool = False) -> None:
    bag = launch.bag()
    check(bag is not None, "no bag written")
    assert bag is not None
    if recover:
        p = _run([PY, "-m", "msv_tools.recover", "recover", str(bag)])
        r.observed += f"; msv-bag recover rc {p.returncode}: {(p.stdout + p.stderr).strip().splitlines()[-1:]}"
        check(p.returncode == 0, "msv-bag recover failed")
    n = rosbags_count(bag)
    r.observed += f"; rosbags reads {n} messages"
    check(n > 100, "bag (nearly) empty")


def _sigkill_row(node: str, scenario: str = "dp_lumped") -> Callable[[Row], None]:
    def fn(r: Row) -> None:
        with tempfile.TemporaryDirectory() as d:
            launch = start_launch(Path(d), duration=30.0, scenario=scenario)
            try:
                pid = find_node(launch, node)
                wait_running(launch, 4.0)
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    launch.wait(60)
                    raise AssertionError(f"{node} had exited before the kill: "
                                         f"{launch.text.strip().splitlines()[-1:]}") from None
                rc = launch.wait(120)
            finally:
                if launch.proc.poll() is None:
                    launch.proc.send_signal(signal.SIGINT)
                    launch.wait(60)
            said = [ln for ln in launch.text.splitlines() if "died" in ln]
            r.observed = f"rc {rc}; {said[0].strip()[:100] if said else 'no died line'}"
            check(rc == 1, f"exit code {rc}, expected 1")
            check(any(node in ln and "-9" in ln for ln in said), "the dead node is not named with its signal")
            _bag_readable(r, launch, recover=node == "recorder")
    return fn


for _node, _sc in (("msv_sim", "dp_lumped"), ("msv_estimator", "dp_lumped"), ("msv_controller", "dp_lumped"),
                   ("msv_allocation", "dp_lumped"), ("msv_guidance", "dp_lumped"), ("recorder", "dp_lumped"),
                   ("msv_mpc", "pf_kiel_short"), ("msv_ais_bridge", "pf_kiel_short")):
    row(f"sigkill_{_node}", False, f"SIGKILL of {_node} 4 s into a {_sc} run",
        "the launcher names it ('died with exit code -9'), stops the rest, rc 1; the bag is read by rosbags"
        + (" after msv-bag recover" if _node == "recorder" else ""))(_sigkill_row(_node, _sc))


@row("sigint_launcher", False, "SIGINT (Ctrl-C) to msv-launch 4 s into a dp_lumped run",
     "every node stopped, rc 130, the bag complete (rosbags reads it without recovery)")
def row_sigint(r: Row) -> None:
    with tempfile.TemporaryDirectory() as d:
        launch = start_launch(Path(d), duration=30.0)
        wait_running(launch, 4.0)
        launch.proc.send_signal(signal.SIGINT)
        rc = launch.wait(120)
        left = descendants(launch.proc.pid)
        r.observed = f"rc {rc}, processes left {len(left)}"
        check(rc == 130, f"exit code {rc}, expected 130")
        check(not left, "processes left running")
        _bag_readable(r, launch)


@row("domain_collision", False, "a second msv-launch dp_lumped on the domain of a running one",
     "the second refuses before starting anything: one line naming the domain, rc 2; the first ends normally (rc 0)")
def row_domain(r: Row) -> None:
    with tempfile.TemporaryDirectory() as d:
        first = start_launch(Path(d) / "a", domain=DOMAIN + 1, duration=15.0)
        try:
            wait_running(first, 3.0)
            p = _run([*LAUNCH, "dp_lumped", "--domain-id", str(DOMAIN + 1), "--duration", "5", "--no-record",
                      "--quiet", "--log-dir", str(Path(d) / "b")], timeout=120)
            lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
            r.observed = f"second: rc {p.returncode}: {lines[0][:100] if lines else '(no message)'}"
            rc = first.wait(180)
            r.observed += f"; first rc {rc}"
            check(p.returncode == 2, f"second launcher exit code {p.returncode}, expected 2")
            check(any(str(DOMAIN + 1) in ln for ln in lines), "the message does not name the domain")
            check(rc == 0, f"first launcher exit code {rc}, expected 0")
        finally:
            if first.proc.poll() is None:
                first.proc.send_signal(signal.SIGINT)
                first.wait(60)


def _inet_sockets() -> dict[str, list[tuple[str, str]]]:
    """socket inode -> [(protocol, local address)] of every IPv4/IPv6 UDP/TCP socket of this host."""
    out: dict[str, list[tuple[str, str]]] = {}
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{proto}").read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            out.setdefault(f[9], []).append((proto, _addr(f[1], proto.endswith("6"))))
    return out


def _addr(hexaddr: str, v6: bool) -> str:
    ip, _ = hexaddr.split(":")
    if not v6:
        return ".".join(str(int(ip[i : i + 2], 16)) for i in (6, 4, 2, 0))
    words = [ip[i : i + 8] for i in range(0, 32, 8)]
    raw = b"".join(bytes.fromhex(w)[::-1] for w in words)
    import ipaddress

    return str(ipaddress.IPv6Address(raw))


def _loopback(addr: str) -> bool:
    return addr.startswith("127.") or addr in ("::1", "::ffff:127.0.0.1") or addr.startswith("::ffff:127.")


@row("sockets_loopback", False, "the sockets of every process of a running dp_lumped graph (launcher, nodes, "
     "recorder)", "every IPv4/IPv6 socket bound to a loopback address (none on 0.0.0.0, :: or an external address)")
def row_sockets(r: Row) -> None:
    with tempfile.TemporaryDirectory() as d:
        launch = start_launch(Path(d), duration=15.0)
        try:
            wait_running(launch, 3.0)
            socks = _inet_sockets()
            bad: list[str] = []
            n = 0
            for pid, cmd in {launch.proc.pid: "msv-launch", **descendants(launch.proc.pid)}.items():
                try:
                    fds = list(Path(f"/proc/{pid}/fd").iterdir())
                except OSError:
                    continue
                for fd in fds:
                    try:
                        target = os.readlink(fd)
                    except OSError:
                        continue
                    m = re.match(r"socket:\[(\d+)\]", target)
                    for proto, addr in socks.get(m.group(1), []) if m else []:
                        n += 1
                        if not _loopback(addr):
                            name = re.search(r"__node:=(\S+)", cmd)
                            bad.append(f"{name.group(1) if name else cmd.split()[-1][:30]} {proto} {addr}")
            r.observed = f"{n} sockets, {len(bad)} not on loopback" + (f" (e.g. {', '.join(sorted(set(bad))[:3])})"
                                                                        if bad else "")
            check(n > 0, "no socket seen")
            check(not bad, "sockets not on loopback")
        finally:
            launch.proc.send_signal(signal.SIGINT)
            launch.wait(120)


@row("graph_actuators_1e9", False, "dp_lumped graph: one JointState with shaft speeds +-1e9 published on "
     "/msv/allocation/actuators at t = 30 s, stamped with the step the simulator waits for",
     "estimator saturated_inputs >= 1, divergences 0 (bag diagnostics); no 'Inf detected' in any node log; final "
     "pose error < 0.05 m at t = 45 s; rc 0")
def row_graph_1e9(r: Row) -> None:
    with tempfile.TemporaryDirectory() as d:
        launch = start_launch(Path(d), duration=T_FAULT + 15.0, domain=DOMAIN + 2)
        wait_running(launch, 0.0)  # after the launcher's check for a foreign graph on its domain
        injector = subprocess.Popen([PY, __file__, "--inject-1e9", str(DOMAIN + 2), str(T_FAULT)],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
        rc = launch.wait(400)
        try:
            inj_out, _ = injector.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            injector.kill()
            inj_out, _ = injector.communicate()
        logs = "".join(p.read_text(errors="replace") for p in launch.log_dir.rglob("*.log"))
        m = re.search(r"final pose error: position ([0-9.]+) m", launch.text)
        err = float(m.group(1)) if m else float("nan")
        from msv_tools.bag import read_bag

        bag_path = launch.bag()
        bag = read_bag(bag_path) if bag_path else None
        diag = _last_diag(bag, "/msv/msv_estimator/diagnostics") if bag else {}
        applied = "?"
        if bag is not None:  # did the plant take it (it wins the step's race with the allocation's answer or not)
            u = {round(wire.stamp_ns(rr.data) * 1e-9, 2): wire.decode_actuators(rr.data)[1]
                 for rr in bag.raw.get("/msv/sim/actuators_applied") or []}
            t1 = round(T_FAULT + 0.01, 2)
            if T_FAULT in u and t1 in u:
                applied = "yes" if u[t1][0] - u[T_FAULT][0] > 0.15 - 1e-6 else "no (the allocation's answer came first)"
        r.observed = (f"rc {rc}; injector: {inj_out.strip().splitlines()[-1:] if inj_out else '-'}; plant applied "
                      f"it: {applied}; estimator "
                      f"saturated_inputs {diag.get('saturated_inputs')}, divergences {diag.get('divergences')}; "
                      f"'Inf detected' {logs.count('Inf detected')}; final position error {err:.4f} m")
        check(rc == 0, f"exit code {rc}")
        check("published" in (inj_out or ""), "the injector did not publish")
        check(int(diag.get("saturated_inputs", 0)) >= 1, "the estimator did not see the command")
        check(int(diag.get("divergences", -1)) == 0, "the estimate diverged")
        check(logs.count("Inf detected") == 0, "CasADi reported Inf")
        check(err < POS_TOL, "not back at the set-point")


def _last_diag(bag: Any, topic: str) -> dict[str, str]:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    raws = bag.raw.get(topic) or []
    if not raws:
        return {}
    m = deserialize_message(raws[-1].data, DiagnosticArray)
    return {kv.key: kv.value for kv in m.status[0].values}


def inject_1e9(domain: int, t_inject: float) -> int:
    """Publish one +-1e9 JointState on /msv/allocation/actuators when /clock reaches ``t_inject`` (stamped with it)."""
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from msv_ros import qos

    rclpy.init()
    node = rclpy.create_node("fault_injector")  # not in the graph's namespace
    pub = node.create_publisher(JointState, "/msv/allocation/actuators", qos.COMMAND)
    done: list[float] = []

    def on_clock(msg: Clock) -> None:
        t = convert.from_clock(msg)
        if not done and t >= t_inject - 1e-9:
            pub.publish(convert.actuators_msg(t, np.array([1e9, 0.0, -1e9, 0.0, 1e9])))
            done.append(t)

    node.create_subscription(Clock, "/clock", on_clock, qos.CLOCK)
    end = time.monotonic() + 300.0
    while rclpy.ok() and not done and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    time.sleep(0.5)
    print(f"published at t = {done[0]:.2f} s" if done else "not published", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if done else 1


# ============================================================================ output


_TMP = re.compile(re.escape(tempfile.gettempdir()) + r"/tmp\w+")


def table(rows: list[Row]) -> str:
    lines = ["| fault | expectation | result | observed | s |", "|---|---|---|---|---|"]
    for r in rows:
        cells = [f"**{r.name}**: {r.fault}", r.expectation, "pass" if r.passed else "**FAIL**",
                 _TMP.sub("<tmp>", r.observed), f"{r.seconds:.0f}"]
        lines.append("| " + " | ".join(c.replace("|", "\\|").replace("\n", " ") for c in cells) + " |")
    n_pass = sum(r.passed for r in rows)
    lines.append("")
    lines.append(f"{n_pass} of {len(rows)} rows pass.")
    return "\n".join(lines)


def write_doc(text: str) -> None:
    doc = DOC.read_text() if DOC.exists() else ""
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in doc and END in doc:
        doc = doc[: doc.index(BEGIN)] + block + doc[doc.index(END) + len(END) :]
    else:
        doc = doc.rstrip() + "\n\n" + block + "\n"
    DOC.write_text(doc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fast", action="store_true", help="only the in-process and command-line rows")
    ap.add_argument("--rows", nargs="+", choices=sorted(ROWS), help="only these rows")
    ap.add_argument("--no-write", action="store_true", help="do not write docs/RELIABILITY.md")
    ap.add_argument("--domain-id", type=int, default=64, help="ROS_DOMAIN_ID of the graph rows (uses it and the "
                    "next two)")
    ap.add_argument("--inject-1e9", nargs=2, metavar=("DOMAIN", "T"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.inject_1e9:
        return inject_1e9(int(a.inject_1e9[0]), float(a.inject_1e9[1]))
    global DOMAIN
    DOMAIN = a.domain_id
    names = a.rows or [n for n, s in ROWS.items() if s.fast or not a.fast]
    rows = []
    for name in names:
        r = run_row(name)
        print(f"{'pass' if r.passed else 'FAIL'}  {r.name:<24} {r.seconds:6.1f} s  {r.observed}", flush=True)
        rows.append(r)
    text = table(rows)
    print()
    print(text)
    if not a.no_write:
        write_doc(text)
    return 0 if all(r.passed for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["ROWS", "Row", "dp_loop", "run_row", "table"]
