"""Shared helpers of the benchmark scripts: each script owns one section of ``docs/BENCHMARKS.md``.

A section is delimited by ``<!-- BEGIN name -->`` / ``<!-- END name -->`` markers and is replaced whole
when the script runs again, so the file collects the latest figures of every benchmark.
"""

from __future__ import annotations

import os
import platform
import re
import time
from pathlib import Path

import numpy as np

BENCHMARKS_MD = Path(__file__).resolve().parents[2] / "docs" / "BENCHMARKS.md"
_HEADER = (
    "# Benchmarks\n\n"
    "Figures printed and written here by the scripts in `scripts/` (each owns one section; re-running a\n"
    "script replaces its section). Timing figures are of the machine named in each section; ratios are\n"
    "measured within one run.\n"
)


def machine_line() -> str:
    """One line naming the machine and time of a measurement."""
    return (
        f"{platform.node()} · {platform.processor() or platform.machine()} · {os.cpu_count()} cores · "
        f"Python {platform.python_version()} · {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )


def write_section(name: str, markdown: str, path: Path = BENCHMARKS_MD) -> None:
    """Replace (or append) the section ``name`` of the benchmarks file with ``markdown``."""
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    block = f"{begin}\n{markdown.rstrip()}\n{end}\n"
    text = path.read_text() if path.exists() else _HEADER
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end) + r"\n?", re.S)
    text = pattern.sub(lambda _m: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def emit_section(name: str, lines: str | list[str], write: bool = True, path: Path = BENCHMARKS_MD) -> str:
    """Print a benchmark's markdown (one text, or its lines) and, if ``write``, make it section ``name`` of the
    benchmarks file (:func:`write_section`); returns the text."""
    text = lines if isinstance(lines, str) else "\n".join(lines)
    print(text)
    if write:
        write_section(name, text, path)
    return text


def summarize(samples_s: np.ndarray | list[float]) -> dict[str, float]:
    """Median / p95 / p99 / max of a sample of durations in seconds, returned in microseconds."""
    a = np.asarray(samples_s, dtype=float) * 1e6
    return {
        "n": float(a.size),
        "median_us": float(np.median(a)),
        "p95_us": float(np.percentile(a, 95)),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
    }
