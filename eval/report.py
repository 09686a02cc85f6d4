"""Shared pieces of every evaluation's output: the JSON header and the printed table."""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path


def result_header(name: str, seeds, trials: int | None = None, settings: dict | None = None) -> dict:
    """Fields every ``DIR/<name>.json`` starts with: what ran, where, with which seeds."""
    import quadwbg_ms

    return dict(
        name=name,
        version=quadwbg_ms.__version__,
        created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        machine=dict(cpus=os.cpu_count(), platform=platform.platform(), python=platform.python_version()),
        seeds=list(seeds),
        trials=trials,
        settings=settings or {},
    )


def format_table(title: str, columns: list[str], rows: list[list]) -> str:
    cells = [[str(c) for c in columns]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    line = "  ".join("-" * w for w in widths)
    out = [title, line, "  ".join(c.ljust(w) for c, w in zip(cells[0], widths)), line]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in cells[1:]]
    return "\n".join(out + [line])


def print_table(title: str, columns: list[str], rows: list[list]) -> None:
    print(format_table(title, columns, rows), flush=True)


def load_finished_trials(path: Path, key: Callable[[dict], tuple]) -> dict[tuple, dict]:
    """Records of a resumable evaluation's JSONL log (one finished trial per line), by ``key``."""
    done = {}
    if Path(path).exists():
        for line in Path(path).read_text().splitlines():
            if line.strip():
                record = json.loads(line)
                done[key(record)] = record
    return done


def append_finished_trials(path: Path, records: list[dict], key: Callable[[dict], tuple],
                           done: dict[tuple, dict]) -> None:
    """Appends finished trials to a resumable evaluation's JSONL log (read back by
    :func:`load_finished_trials`) and enters them in ``done`` by ``key``."""
    with Path(path).open("a") as log:
        for record in records:
            log.write(json.dumps(record) + "\n")
            done[key(record)] = record
