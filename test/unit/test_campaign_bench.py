"""scripts/bench_pf_seeds.py as a campaign: its options become a campaign (the default variants those of
config/campaigns/pf_seeds.yaml, --variant in its own [NODE:]PARAM=VALUE form), and its table's figures are the
campaign statistics of the rows (no runs here: rows made up with known values)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

from msv_tools import campaign_core as core

REPO = Path(__file__).resolve().parents[2]


def _bench() -> Any:
    spec = importlib.util.spec_from_file_location("bench_pf_seeds", REPO / "scripts" / "bench_pf_seeds.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _args(argv: list[str]) -> Any:
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="pf_kiel")
    ap.add_argument("--seeds", default="1-16")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--variant", nargs="+", action="append")
    return ap.parse_args(argv)


def test_options_become_the_campaign_and_the_campaign_file_is_its_default() -> None:
    b = _bench()
    c = b.build_campaign(_args(["--seeds", "1-3", "--duration", "5"]))
    f = core.load_campaign(REPO / "config" / "campaigns" / "pf_seeds.yaml")
    assert c.variants == f.variants and len(c.variants) == 5
    assert (c.scenarios, c.seeds, c.duration, c.runner) == (["pf_kiel"], [1, 2, 3], 5.0, "inprocess")
    assert len(core.expand(c, "v")) == 15  # every override accepted by pf_kiel
    v = b.build_campaign(_args(["--seeds", "2", "--variant", "mine", "mpc.terminal_tau=120",
                                "msv_sim:wind_speed=0"]))
    assert v.variants == {"mine": ["msv_mpc.mpc.terminal_tau=120", "msv_sim.wind_speed=0"]}
    (spec,) = core.expand(v, "v")
    sc = core.load_run_scenario(spec)
    assert sc.resolved["msv_sim"]["wind_speed"] == 0 and sc.resolved["msv_sim"]["seed"] == 2


def test_table_figures_are_the_rows_statistics() -> None:
    b = _bench()
    c = b.build_campaign(_args(["--seeds", "1-3", "--variant", "a", "--variant", "b", "mpc.terminal_tau=120"]))
    rows: list[dict[str, Any]] = []
    for cell, vals in (("a", [(10.0, 5.0), (14.0, -0.5), (12.5, 3.0)]), ("b", [(20.0, 8.0), (30.0, 9.0)])):
        for seed, (rms, sd) in enumerate(vals, 1):
            rows.append({"scenario": "pf_kiel", "cell": cell, "family": "pf", "status": "ok", "seed": seed,
                         "rms_cross_track": rms, "min_signed_distance": sd, "closest_target": f"T{seed}",
                         "closest_t": 10.0 * seed, "overrides": "[]", "duration": None, "runner": "inprocess"})
    rows.append({**rows[-1], "seed": 3, "status": "failed", "error": "RuntimeError: boom"})
    text = b.table(c, rows, "1-3")
    assert "| a | 12.2 / 12.5 / 14.0 | 1 of 3 | -0.5 (seed 2, T2, t = 20 s) |" in text
    assert "| b | 25.0 / 25.0 / 30.0 | 0 of 2 (1 failed) | 8.0 (seed 1, T1, t = 10 s) |" in text
    assert "seed 3 failed: RuntimeError: boom (alone: `python -m msv_tools.campaign --one pf_kiel --seed 3" in text
    assert "- a (`no overrides`): 1: 10.0 / 5.0, 2: 14.0 / -0.5, 3: 12.5 / 3.0" in text
