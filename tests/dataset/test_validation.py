"""Bad export settings fail with a one-line ValueError / PermissionError before anything is written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from quadwbg_ms.dataset import ExportConfig, run_export, validate_export_config
from quadwbg_ms.dataset import manifest as mf


def one_line(exc_info) -> str:
    text = str(exc_info.value)
    assert text and "\n" not in text
    return text


@pytest.mark.parametrize("changes, match", [
    (dict(object_category="Teapot"), "unknown object category 'Teapot'"),
    (dict(frames=0), "--frames must be >= 1, got 0"),
    (dict(shard_size=0), "--shard-size must be >= 1"),
    (dict(frames_per_episode=-3), "--frames-per-episode must be >= 1"),
    (dict(record_episodes=-1), "--record-episodes must be >= 0"),
    (dict(support_height="0.5"), "unknown --support-height '0.5'"),
    (dict(support_height="high"), "unknown --support-height 'high'"),
    (dict(resolution="800x600"), "unknown camera resolution '800x600'"),
    (dict(compression_level=11), "--compression-level"),
])
def test_bad_settings(tmp_path, changes, match):
    out = tmp_path / "export"
    with pytest.raises(ValueError) as exc_info:
        run_export(ExportConfig(out=out, **changes))
    assert match in one_line(exc_info)
    assert not out.exists()


def _unwritable_folder(tmp_path: Path) -> Path:
    if os.geteuid() == 0:  # root writes anywhere a mode allows: use a file system that refuses folders
        return Path("/proc/quadwbg-export-test/export")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    return locked / "export"


def test_unwritable_output_folder(tmp_path):
    out = _unwritable_folder(tmp_path)
    try:
        with pytest.raises(PermissionError) as exc_info:
            run_export(ExportConfig(out=out, frames=3))
        assert "cannot write" in one_line(exc_info)
        assert not out.exists()
    finally:
        if out.parent.parent == tmp_path:
            out.parent.chmod(0o700)


def test_output_is_a_file(tmp_path):
    out = tmp_path / "file.txt"
    out.write_text("user data")
    with pytest.raises(ValueError, match="is a file"):
        run_export(ExportConfig(out=out))
    assert out.read_text() == "user data"


def test_non_empty_folder_without_manifest_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        run_export(ExportConfig(out=tmp_path, frames=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_resume_with_other_settings_is_refused(tmp_path):
    cfg = ExportConfig(out=tmp_path / "export", frames=6, shard_size=3)
    cfg.out.mkdir()
    mf.save_manifest(cfg.out, mf.new_manifest({}, cfg.content() | {"seed": 7}))
    before = {p: p.stat().st_mtime_ns for p in cfg.out.rglob("*")}
    with pytest.raises(ValueError) as exc_info:
        validate_export_config(cfg)
    assert "other settings (seed)" in one_line(exc_info)
    assert {p: p.stat().st_mtime_ns for p in cfg.out.rglob("*")} == before


def test_good_settings_pass(tmp_path):
    assert validate_export_config(ExportConfig(out=tmp_path / "new", object_category="Cup",
                                               support_height="0.75")) is None
    assert list(tmp_path.iterdir()) == []  # the write probe leaves nothing


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    """Runs once ``quadwbg export`` is wired into cli.py (skipped before)."""
    from quadwbg_ms import cli

    if "export" not in cli._commands():
        pytest.skip("quadwbg export is not wired into cli.py yet")
    out = tmp_path / "export"
    for argv in (["--frames", "0"], ["--object-category", "Teapot"]):
        with pytest.raises(SystemExit) as exc_info:
            cli.main(["export", "--out", str(out), *argv])
        assert exc_info.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err
        assert not out.exists()
