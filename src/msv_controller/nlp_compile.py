"""IPOPT solvers whose NLP functions are compiled C instead of CasADi's SX virtual machine.

CasADi generates C code for an NLP's functions and derivatives (objective, constraints, their gradient and
Jacobian, the Lagrangian Hessian: ``Function.generate_dependencies``), a C compiler turns it into a shared
library, and ``nlpsol`` loads it in place of the symbolic NLP (CasADi's documented code-generation workflow).
IPOPT's iterations do not change, only the cost of each function evaluation: on the NMPC's NLP without obstacle
slots the solves took ~23 % less time (docs/MPC.md). Compiling takes long (16 s for that NLP at ``-O1``, ~50 s
for the one with 4 obstacle slots), so every library is cached under a hash of the NLP, the Hessian option, the
flags and the CasADi version: a second start with the same NLP loads it at once, without building the symbolic
solver. ``python -m msv_tools.compile_nlp SCENARIO DIR`` fills the cache for a scenario's NMPC before a run (a
node compiles nothing while it runs: ``msv_mpc`` builds all its NLPs at start when ``mpc.compiled_nlp_dir`` is
set).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Any

import casadi as ca

# generate_dependencies writes into the working directory, which is the process's: one build at a time
_CWD_LOCK = threading.Lock()


def compiled_nlpsol(name: str, nlp: dict[str, Any], opts: dict[str, Any], cache_dir: str | Path,
                    flags: str = "-O1", compiler: str = "cc") -> tuple[Any, Path]:
    """``ca.nlpsol(name, "ipopt", ...)`` on the compiled functions of ``nlp``; the solver and its library.

    The library is ``<cache_dir>/<name>-<hash>.so``, built once (written to a temporary file and renamed, so
    processes building the same NLP at once do not see a half-written file).

    Raises
    ------
    RuntimeError
        If there is no C compiler or it fails (the caller may fall back to the symbolic NLP).
    """
    cache = Path(cache_dir).expanduser()
    cache.mkdir(parents=True, exist_ok=True)
    # the key: what fixes the generated code, i.e. the NLP itself (its serialization), whether IPOPT uses the exact
    # Hessian (IPOPT's other options do not change the functions), the flags and the CasADi version; so a cache
    # hit needs no symbolic solver (building its derivatives costs ~0.2 s per NLP)
    problem = ca.Function(name, [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    hessian = str(opts.get("ipopt.hessian_approximation", "exact"))
    key = b"\0".join([problem.serialize().encode(), hessian.encode(), flags.encode(),
                      str(ca.CasadiMeta.version()).encode()])
    lib = cache / f"{name}-{hashlib.sha256(key).hexdigest()[:16]}.so"
    if not lib.exists():
        _build(name, ca.nlpsol(name, "ipopt", nlp, opts), lib, flags, compiler)
    return ca.nlpsol(name, "ipopt", str(lib), opts), lib


def _build(name: str, symbolic: Any, lib: Path, flags: str, compiler: str) -> None:
    """C of ``symbolic``'s functions (``generate_dependencies``) compiled into ``lib``."""
    cc = shutil.which(compiler)
    if cc is None:
        raise RuntimeError(f"no C compiler '{compiler}' on PATH to compile the NLP")
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        src = Path(tmp) / f"{name}.c"
        with _CWD_LOCK:
            cwd = os.getcwd()
            os.chdir(tmp)
            try:
                symbolic.generate_dependencies(src.name)
            finally:
                os.chdir(cwd)
        out = Path(tmp) / lib.name
        run = subprocess.run([cc, "-fPIC", "-shared", *flags.split(), str(src), "-o", str(out)],
                             capture_output=True, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"compiling the NLP failed: {run.stderr.strip()[-500:]}")
        os.replace(out, lib)
