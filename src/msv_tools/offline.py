"""Offline RTS smoothing of a recorded run (Sec. 9.2: "as a post-processing step, the RTS smoother is applied").

Not a pure core: reads an MCAP bag with :mod:`msv_tools.bag` and the message readers of :mod:`msv_ros.convert`.
The forward pass is rebuilt by re-running the estimator on the bag's measurements, actuator commands and ticks
(:func:`msv_estimator.smoother.smooth_recorded`); the estimator's configuration comes from the scenario file
named in the bag's metadata (``config/scenarios/<name>.yaml``, ``msv_estimator: ros__parameters``) unless one
is given. With the same configuration (seed) the re-run reproduces the recorded ``estimator/odometry``.

Usage::

    python -m msv_tools.offline bags/dp_lumped-<time>.mcap      # prints filtered vs smoothed RMS errors
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from msv_estimator.config import EstimatorConfig, ModelKind
from msv_estimator.estimator import Estimator
from msv_estimator.models import Channel
from msv_estimator.smoother import SmootherResult, smooth_recorded
from msv_model.wind import apparent_wind_from_vector
from msv_ros import convert
from msv_ros.convert import CYBERSHIP2_ACTUATORS, MARINER_ACTUATORS, Frame
from msv_tools.bag import Bag, read_bag


@dataclass
class RecordedInputs:
    """What the estimator consumed during a run, as arrays (NED/FRD)."""

    ticks: np.ndarray  # (K,) tick times: odometry, command and /clock stamps
    measurements: dict[Channel, tuple[np.ndarray, np.ndarray]]
    inputs: tuple[np.ndarray, np.ndarray]  # (t (L,), u (L, n_u))


def scenario_config(bag: Bag, scenario_dir: Path | None = None) -> EstimatorConfig | None:
    """The estimator configuration of the scenario named in the bag's metadata, if the scenario is found (in
    ``scenario_dir``, else on :func:`msv_tools.scenario.search_path`), resolved as the launcher resolves it."""
    from msv_tools.scenario import ScenarioError, load_scenario, scenario_of_bag

    name = scenario_of_bag(bag.metadata)
    if not name:
        return None
    try:
        sc = load_scenario(scenario_dir / f"{name}.yaml" if scenario_dir is not None else name, check=False)
        cfg: EstimatorConfig = sc.config("msv_estimator")
    except (ScenarioError, KeyError, OSError):
        return None
    return cfg


def recorded_inputs(bag: Bag, model: ModelKind = ModelKind.LUMPED) -> RecordedInputs:
    """Ticks, measurements and commands of a recorded run (raises KeyError if a needed topic is missing)."""
    # ticks: every stamp at which the filter published or was answered (a recorder that missed a few odometry
    # messages must not merge two propagation steps with different commands), plus /clock where recorded
    stamps = [np.asarray(bag.extract("estimator/odometry", lambda m: convert.from_stamp(m.header.stamp)))]
    for topic, fn in (("allocation/actuators", lambda m: convert.from_stamp(m.header.stamp)),
                      ("/clock", convert.from_clock)):
        try:
            stamps.append(np.asarray(bag.extract(topic, fn), dtype=float))
        except KeyError:
            pass
    t_odom = np.unique(np.round(np.concatenate([a.ravel() for a in stamps]), 9))
    t_p, eta, _ = bag.extract("sim/pose_measurement", convert.from_pose_measurement)
    meas = {Channel.POSE: (np.asarray(t_p), np.asarray(eta))}
    if model is ModelKind.COMBINED:

        def wind(m: object) -> tuple[float, np.ndarray]:
            t, v, _ = convert.from_vector3_stamped(m, Frame.BODY)
            return t, np.array(apparent_wind_from_vector(v[:2]))

        t_w, y_w = bag.extract("sim/wind_measurement", wind)
        meas[Channel.WIND] = (np.asarray(t_w), np.asarray(y_w))
    layout = MARINER_ACTUATORS if model is ModelKind.MARINER else CYBERSHIP2_ACTUATORS
    t_u, u = bag.extract("allocation/actuators", lambda m: convert.from_actuators(m, layout))
    return RecordedInputs(t_odom, meas, (np.asarray(t_u), np.asarray(u)))


def smooth_bag(path: str | Path, config: EstimatorConfig | None = None) -> tuple[SmootherResult, Estimator, Bag]:
    """Re-run the estimator on a bag and smooth it (8.15); ``config`` default: the bag's scenario, else Tab. 9.2.

    Returns
    -------
    (SmootherResult, Estimator, Bag)
    """
    bag = read_bag(path)
    cfg = config or scenario_config(bag) or EstimatorConfig()
    rec = recorded_inputs(bag, cfg.model)
    res, est = smooth_recorded(rec.ticks, rec.measurements, rec.inputs, cfg)
    return res, est, bag


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="RTS-smooth a recorded run and compare with the ground truth")
    ap.add_argument("bag")
    opts = ap.parse_args(argv)
    res, est, bag = smooth_bag(opts.bag)
    print(f"{opts.bag}: {res.t.size} steps, {int(res.updated.sum())} updates, counters "
          f"{ {k: v for k, v in est.counters.items() if v} }")
    try:
        t_true, eta, nu, _ = bag.extract("sim/ground_truth", convert.from_odometry)
    except KeyError:
        return
    x_true = np.c_[eta, nu]
    idx = np.searchsorted(res.t, np.asarray(t_true) - 1e-7)  # stamps are ns-rounded: match within 1e-7 s
    ok = (idx < res.t.size) & (np.abs(res.t[np.clip(idx, 0, res.t.size - 1)] - t_true) < 1e-6)
    e_f = res.x_filtered[idx[ok], :6] - x_true[ok]
    e_s = res.x[idx[ok], :6] - x_true[ok]
    for i in (2,):
        e_f[:, i] = np.remainder(e_f[:, i] + np.pi, 2 * np.pi) - np.pi
        e_s[:, i] = np.remainder(e_s[:, i] + np.pi, 2 * np.pi) - np.pi
    names = ("x", "y", "psi", "u", "v", "r")
    rf, rs = np.sqrt(np.mean(e_f**2, axis=0)), np.sqrt(np.mean(e_s**2, axis=0))
    for n, a, b in zip(names, rf, rs, strict=True):
        print(f"  RMS error {n:>3}: filtered {a:.4g}, smoothed {b:.4g}")


if __name__ == "__main__":
    main()
