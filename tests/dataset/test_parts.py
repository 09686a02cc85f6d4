"""An export split into parts by episode-seed range holds exactly the frames of the unsplit export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from quadwbg_ms.dataset import DatasetReader, ExportConfig, run_export
from quadwbg_ms.dataset.parts import ExportJob, part_configs, run_export_job


def _tiny(out, **kw) -> dict:
    return dict(out=out, frames=6, shard_size=3, frames_per_episode=3, frames_per_viewpoint=3, steps_between_frames=2,
                object_category="Ball", support_height="0", grasp_label_views=2, record_episodes=0, **kw)


def test_part_configs_cover_the_episodes_once(tmp_path):
    cfg = ExportConfig(**_tiny(tmp_path, seed=7) | dict(frames=10))
    parts = part_configs(cfg, 3)
    assert [p.seed for p in parts] == [7, 9, 10]  # 4 episodes of 3 frames: 2 + 1 + 1
    assert [p.frames for p in parts] == [6, 3, 1] and sum(p.frames for p in parts) == 10
    assert len({p.out for p in parts}) == 3


def test_two_parts_in_processes_equal_the_whole_export(tmp_path):
    whole = tmp_path / "whole"
    run_export(ExportConfig(**_tiny(whole)))
    split = tmp_path / "split"
    summary = run_export_job(ExportJob(**_tiny(split), parts=2, backend="process", workers=2))
    assert summary["frames"] == 6 and summary["parts"] == 2
    index = json.loads((split / "parts.json").read_text())
    assert [p["seed"] for p in index["parts"]] == [0, 1]
    with DatasetReader(whole) as a:
        frames = [a[i] for i in range(len(a))]
    got = []
    for p in index["parts"]:
        with DatasetReader(split / p["out"]) as ds:
            got += [ds[i] for i in range(len(ds))]
    assert len(got) == len(frames) == 6
    for expected, actual in zip(frames, got, strict=True):
        for key in ("rgb", "ir_left", "depth_ideal_mm", "object/pose"):
            if key in expected:
                np.testing.assert_array_equal(actual[key], expected[key], err_msg=key)
    assert any(k in frames[0] for k in ("rgb", "ir_left"))


def test_bad_parts(tmp_path):
    with pytest.raises(ValueError, match="parts"):
        run_export_job(ExportJob(**_tiny(tmp_path / "x"), parts=0))
    with pytest.raises(ValueError, match="backend"):
        run_export_job(ExportJob(**_tiny(tmp_path / "y"), parts=2, backend="slurm"))
