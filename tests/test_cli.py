"""The ``quadwbg`` command: help, and one-line errors with exit code 2 on bad input."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "quadwbg_ms.cli", *args], capture_output=True, text=True,
                          timeout=120)


def test_help_lists_commands():
    out = run_cli("--help")
    assert out.returncode == 0
    for name in ("build-assets", "demo", "bench", "eval"):
        assert name in out.stdout


@pytest.mark.parametrize("args, match", [
    (("frobnicate",), "unknown command"),
    (("eval", "nonsense"), "unknown command"),
    (("bench", "--only", "nope"), "unknown bench suite"),
    (("eval", "pickup", "--planner", "nope"), "unknown --planner"),
    (("eval", "pickup", "--planner", "gorm", "--trials-per-object", "0"), "trials_per_object must be >= 1"),
    (("eval", "pickup", "--planner", "gorm", "--categories", "Spoon"), "Spoon"),
    (("eval", "pickup", "--planner", "gorm", "--grasp-start", "later"), "grasp_start must be"),
    (("eval", "pickup", "--planner", "vbc", "--switch-threshold", "1.5"), "switch_threshold must be"),
    (("eval", "pickup", "--planner", "gorm", "--max-replans", "-1"), "max_replans must be >= 0"),
    (("eval", "pickup", "--planner", "gorm", "--max-regrasps", "-1"), "max_regrasps must be >= 0"),
    (("train", "loco", "--stage", "student"), "teacher"),
])
def test_bad_input_is_one_line_exit_2(args, match):
    out = run_cli(*args)
    assert out.returncode == 2
    lines = [line for line in out.stderr.strip().splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and match in lines[0]


def _unwritable(tmp_path):
    if os.geteuid() == 0:  # root writes anywhere a mode allows: use a file system that refuses folders
        return "/proc/quadwbg-cli-test/out"
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    return str(locked / "out")


@pytest.mark.parametrize("command", [("eval", "grasp"), ("eval", "pickup", "--planner", "oracle"),
                                     ("eval", "reach"), ("export",)])
def test_unwritable_output_folder_is_one_line_exit_2(tmp_path, command):
    out = run_cli(*command, "--out", _unwritable(tmp_path))
    assert out.returncode == 2
    lines = [line for line in out.stderr.strip().splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "cannot write output folder" in lines[0]


def test_bad_input_leaves_no_output_folder(tmp_path):
    out_dir = tmp_path / "new" / "run"
    out = run_cli("eval", "pickup", "--planner", "gorm", "--trials-per-object", "0", "--out", str(out_dir))
    assert out.returncode == 2
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("args", [
    ("eval", "reach", "--trials", "1", "--maniskill-trials", "0"),
    ("eval", "pickup", "--planner", "gorm", "--trials-per-object", "1", "--categories", "Ball"),
])
def test_missing_checkpoints_dir_is_one_line_exit_2(tmp_path, args):
    out_dir = tmp_path / "new" / "run"
    out = run_cli(*args, "--checkpoints-dir", str(tmp_path / "nope"), "--out", str(out_dir))
    assert out.returncode == 2
    assert "--checkpoints-dir" in out.stderr and "is not a folder" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not (tmp_path / "new").exists()


def test_checkpoints_dir_is_used(tmp_path):
    """The reach eval with the shipped checkpoints copied elsewhere: it loads them from there."""
    import json
    import shutil

    from quadwbg_ms.paths import assets_dir

    mine = tmp_path / "mine"
    shutil.copytree(assets_dir() / "checkpoints" / "planner_gorm", mine / "planner_gorm")
    out = run_cli("eval", "reach", "--trials", "2", "--maniskill-trials", "0", "--heights", "0.0", "--policies", "gorm",
                  "--checkpoints-dir", str(mine), "--out", str(tmp_path / "out"))
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads((tmp_path / "out" / "reach.json").read_text())["settings"]["checkpoints"] == str(mine)
