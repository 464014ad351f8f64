"""``python -m msv_tools.compile_nlp SCENARIO DIR [--flags -O1]``: compile every NLP of a scenario's NMPC (the
full one and each slot-sized one) into DIR (:mod:`msv_controller.nlp_compile`), so that ``msv_mpc`` started with
``--set msv_mpc.mpc.compiled_nlp_dir=DIR`` loads them at once instead of compiling at start (minutes at -O1).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from msv_controller.nmpc import PathFollowingNMPC
from msv_tools.inprocess_pf import mpc_configs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", help="scenario name (config/scenarios/<name>.yaml) or YAML path")
    ap.add_argument("directory", help="cache of compiled NLPs")
    ap.add_argument("--flags", default="-O1", help="C compiler flags (default -O1)")
    a = ap.parse_args(argv)
    _, cfg = mpc_configs(a.scenario)
    cfg = dataclasses.replace(cfg, compiled_nlp_dir=a.directory, compile_flags=a.flags)
    t0 = time.perf_counter()
    mpc = PathFollowingNMPC(cfg)
    mpc.prebuild()
    for lib in mpc.compiled_libraries:
        print(lib)
    n = len(mpc.compiled_libraries)
    print(f"{n} of {mpc.n_nlps} NLPs compiled or found in {time.perf_counter() - t0:.0f} s")
    return 0 if n == mpc.n_nlps else 1


if __name__ == "__main__":
    raise SystemExit(main())
