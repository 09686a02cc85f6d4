"""An export split into independent parts by episode-seed range, run in processes or on Ray.

Part ``i`` is a complete dataset of its own (``OUT/part_<i>/``: shards, manifest, checksums,
resumable) whose episodes are a contiguous range of the whole export's episode seeds, so the
parts together hold exactly the frames one ``quadwbg export`` with the same settings would
write (episode ``e`` resets with ``seed + e``). ``OUT/parts.json`` lists them; read each with
:class:`~quadwbg_ms.dataset.DatasetReader`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from quadwbg_ms.dataset.export import ExportConfig, run_export, validate_export_config
from quadwbg_ms.eval.shards import BACKENDS, map_jobs, split_range


@dataclass
class ExportJob(ExportConfig):
    """``quadwbg export``: the export settings, and how to split and run them."""

    parts: int = 1
    """Independent parts by episode-seed range (1: one dataset in ``--out``)."""
    backend: str = "process"
    """How parts run: serial, process or ray (``pip install -e ".[ray]"``; ``RAY_ADDRESS`` for a cluster)."""
    workers: int = 2
    """Processes (or local Ray CPUs) running parts at once."""

    def export_config(self) -> ExportConfig:
        """The plain export settings (without the splitting options)."""
        return ExportConfig(**{f.name: getattr(self, f.name) for f in fields(ExportConfig)})


def part_configs(cfg: ExportConfig, parts: int) -> list[ExportConfig]:
    """The settings of each part: whole episodes, contiguous seed ranges, frames summing to ``cfg.frames``."""
    episodes = math.ceil(cfg.frames / cfg.frames_per_episode)
    out, frames_left = [], cfg.frames
    for i, (first, n) in enumerate(split_range(0, episodes, parts)):
        frames = min(n * cfg.frames_per_episode, frames_left)
        frames_left -= frames
        out.append(replace(cfg, out=Path(cfg.out) / f"part_{i:03d}", frames=frames, seed=cfg.seed + first,
                           record_episodes=cfg.record_episodes if i == 0 else 0))
    return out


def run_export_job(job: ExportJob) -> dict:
    """Run an export, split into ``job.parts`` parts when more than one; returns a summary."""
    cfg = job.export_config()
    if job.parts == 1:
        return run_export(cfg)
    if job.parts < 1:
        raise ValueError(f"--parts must be >= 1, got {job.parts}")
    if job.backend not in BACKENDS:
        raise ValueError(f"unknown --backend {job.backend!r}; valid: {BACKENDS}")
    validate_export_config(cfg)
    configs = part_configs(cfg, job.parts)
    for c in configs:
        validate_export_config(c)
    root = Path(cfg.out)
    root.mkdir(parents=True, exist_ok=True)
    summaries = map_jobs(run_export, configs, backend=job.backend, workers=job.workers)
    index = dict(parts=[dict(out=str(c.out.relative_to(root)), seed=c.seed, frames=c.frames) for c in configs],
                 frames=sum(s["frames"] for s in summaries), frames_per_episode=cfg.frames_per_episode,
                 first_seed=cfg.seed)
    (root / "parts.json").write_text(json.dumps(index, indent=2) + "\n")
    seconds = max(s["seconds"] for s in summaries)
    return dict(out=str(root), frames=index["frames"], parts=len(configs), seconds=seconds,
                frames_per_s=index["frames"] / seconds if seconds else None)
