"""``run_export`` on the real task: an interrupted tiny export resumes, the reader returns exactly
what was written, and the frames are physically consistent (cameras, grasp labels, episodes)."""

from __future__ import annotations

import copy
import json

import h5py
import numpy as np
import pytest

from quadwbg_ms.dataset import DatasetReader, ExportConfig, run_export
from quadwbg_ms.dataset import manifest as mf
from quadwbg_ms.dataset.schema import STRING_KEYS, shard_name
from quadwbg_ms.dataset.writer import ShardWriter


def tiny_config(out) -> ExportConfig:
    return ExportConfig(out=out, frames=6, shard_size=3, frames_per_episode=3, frames_per_viewpoint=2,
                        steps_between_frames=2, object_category="Square Box", support_height="0",
                        grasp_label_views=4, record_episodes=1)


class _Recorder:
    """Wraps ShardWriter.add_frame: keeps a deep copy of every frame, optionally interrupts."""

    def __init__(self, monkeypatch, interrupt_at: int | None = None):
        self.frames: list[dict] = []
        original = ShardWriter.add_frame
        recorder = self

        def add_frame(writer, frame):
            if interrupt_at is not None and len(recorder.frames) == interrupt_at:
                raise KeyboardInterrupt
            recorder.frames.append(copy.deepcopy(frame))
            original(writer, frame)

        monkeypatch.setattr(ShardWriter, "add_frame", add_frame)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Export 2 shards x 3 frames, interrupted in the second shard, then resumed."""
    mp = pytest.MonkeyPatch()
    out = tmp_path_factory.mktemp("export") / "ds"
    first = _Recorder(mp, interrupt_at=4)  # frames 0-2 finish shard 0; the 5th frame is interrupted
    with pytest.raises(KeyboardInterrupt):
        run_export(tiny_config(out))
    after_interrupt = dict(
        files=sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()),
        manifest=mf.load_manifest(out),
        shard0_sha=mf.sha256_file(out / shard_name(0)),
    )
    mp.undo()
    second = _Recorder(mp)
    summary = run_export(tiny_config(out))
    mp.undo()
    return dict(out=out, first=first.frames, second=second.frames, summary=summary, **after_interrupt)


def test_interrupt_keeps_finished_shards_only(exported):
    files, manifest = exported["files"], exported["manifest"]
    assert shard_name(0) in files and shard_name(1) not in files
    assert not [f for f in files if f.endswith(mf.TEMP_SUFFIX)]
    assert [e["index"] for e in manifest["shards"]] == [0] and manifest["complete"] is False
    assert manifest["episodes"] is None


def test_resume_skips_the_finished_shard(exported):
    s = exported["summary"]
    assert s["shards_skipped"] == [0] and s["shards_written"] == [1]
    assert s["frames"] == 6 and s["complete"] and s["episodes"] == 1
    assert len(exported["second"]) == 3  # only shard 1 was rendered again
    assert mf.sha256_file(exported["out"] / shard_name(0)) == exported["shard0_sha"]
    assert not list(exported["out"].rglob(f"*{mf.TEMP_SUFFIX}"))


def test_reader_returns_exactly_what_was_written(exported):
    written = exported["first"][:3] + exported["second"]
    with DatasetReader(exported["out"]) as ds:  # verifies every sha256
        assert len(ds) == 6
        for i, expected in enumerate(written):
            got = ds[i]
            assert int(got["frame/index"]) == i
            for key, value in expected.items():
                if key == "grasps/array":
                    n = int(got["grasps/count"])
                    assert n == min(len(value), ds.config["max_grasps_per_frame"])
                    np.testing.assert_array_equal(got[key][:n], value[:n])
                elif key in STRING_KEYS:
                    assert got[key] == value
                else:
                    np.testing.assert_array_equal(got[key], np.asarray(value).astype(got[key].dtype), err_msg=key)


def test_resumed_shard_is_deterministic(exported):
    """The interrupted run had rendered frame 3 before stopping; the resumed run renders it the same."""
    before, after = exported["first"][3], exported["second"][0]
    assert before["frame/index"] == after["frame/index"] == 3
    for key in ("robot/qpos", "object/pose", "cameras/wrist_ir_left/extrinsic_cv"):
        np.testing.assert_allclose(after[key], before[key], atol=1e-5, err_msg=key)
    assert np.mean(after["rgb"] == before["rgb"]) > 0.99


def test_frames_are_consistent(exported):
    with DatasetReader(exported["out"]) as ds:
        shard = {k: np.concatenate([ds.read_shard(0)[k], ds.read_shard(1)[k]]) for k in ds.read_shard(0)}
        width = 424
        fx = shard["cameras/wrist_ir_left/intrinsic_cv"][:, 0, 0]
        np.testing.assert_allclose(fx, 896.9 * width / 1280, rtol=1e-4)
        assert set(shard["object/category"]) == {"Square Box"}
        assert (shard["frame/support_height_m"] == 0).all()
        assert (shard["object/pixels_ir_left"] > 0).mean() >= 0.5  # the script points the camera at the object
        # stereo depth agrees with the ideal depth where both are valid
        stereo, ideal = shard["depth_stereo_mm"].astype(float), shard["depth_ideal_mm"].astype(float)
        both = (stereo > 0) & (ideal > 0)
        assert both.mean() > 0.3
        assert np.median(np.abs(stereo[both] - ideal[both]) / ideal[both]) < 0.03
        # grasp labels: object-frame labels moved by T_irleft_from_object, centres project onto the object
        hits, total = 0, 0
        for i in range(len(ds)):
            frame = ds[i]
            labels = ds.grasp_labels(frame["object/instance"])
            T = frame["object/T_irleft_from_object"]
            np.testing.assert_allclose(ds.grasps(i).translations, labels.translations[: len(ds.grasps(i))] @ T[:3, :3].T
                                       + T[:3, 3], atol=1e-5)
            if frame["object/pixels_ir_left"] < 50:
                continue
            t = ds.grasps(i).translations
            K = frame["cameras/wrist_ir_left/intrinsic_cv"]
            uv = (t @ K.T)[:, :2] / t[:, 2:3]
            mask = frame["segmentation"] == frame["object/actor_id"]
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < mask.shape[0])
            u_px, v_px = uv[ok].astype(int).T
            near = np.zeros_like(mask)
            for du in range(-3, 4):
                near |= np.roll(np.roll(mask, du, 0), du, 1) | np.roll(mask, du, 1) | np.roll(mask, du, 0)
            hits += int(near[v_px, u_px].sum())
            total += len(t)
        assert total > 0 and hits / total > 0.8


def test_episodes_in_maniskill_format(exported):
    out = exported["out"]
    meta = json.loads((out / "episodes" / "pickup.json").read_text())
    assert meta["env_info"]["env_id"] == "QuadWBG-PickUp-v1"
    episode = meta["episodes"][0]
    assert episode["reset_kwargs"]["seed"] == 0
    with DatasetReader(out) as ds, h5py.File(out / "episodes" / "pickup.h5", "r") as f:
        actions = f["traj_0/actions"][()]
        script = tiny_config(out).view_script()
        assert len(actions) == script.settle_steps + script.frames_per_episode * script.steps_between_frames
        # the rendered frames of episode 0 are taken after steps settle + k * steps_between_frames
        for i in range(3):
            frame = ds[i]
            assert frame["frame/episode"] == 0
            np.testing.assert_allclose(actions[frame["frame/step"] - 1, 12:18], frame["robot/arm_target"], atol=1e-6)
        assert "env_states" in f["traj_0"]


def test_interrupt_before_any_shard_leaves_no_folder(tmp_path, monkeypatch):
    """A first run stopped inside its first shard removes the folder it created (no env needed)."""
    from quadwbg_ms.dataset import export

    def write_shard(self, shard, bar):
        with ShardWriter(self.root / shard_name(shard), 3, 8, 8, 4):
            assert (self.root / "manifest.json").exists()
            raise KeyboardInterrupt

    monkeypatch.setattr(export._Exporter, "open", lambda self: None)
    monkeypatch.setattr(export._Exporter, "write_shard", write_shard)
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        run_export(tiny_config(out))
    assert not out.exists()
