"""``make bench``: every speed benchmark of the package, each writing ``out/bench/<suite>.json``."""

from __future__ import annotations

import importlib
import logging
from pathlib import Path

logger = logging.getLogger(__name__)

SUITES = {
    "env": "quadwbg_ms.eval.bench_env",
    "perception": "quadwbg_ms.eval.bench_perception",
    "reach": "quadwbg_ms.eval.bench_reach",
    "loco": "quadwbg_ms.eval.bench_loco",
}


def run_benchmarks(out_dir: Path, only: str | None = None) -> dict:
    if only is not None and only not in SUITES:
        raise ValueError(f"unknown bench suite {only!r}; valid: {', '.join(SUITES)}")
    results = {}
    for name, module in SUITES.items():
        if only is not None and name != only:
            continue
        results[name] = importlib.import_module(module).run(Path(out_dir))
    return results
