"""Shard writer, manifest and reader on synthetic frames (no simulator): exact round trip, atomicity, checksums."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from quadwbg_ms.dataset import DatasetIntegrityError, DatasetReader, ShardWriter, sha256_file
from quadwbg_ms.dataset import manifest as mf
from quadwbg_ms.dataset.schema import STRING_KEYS, frame_dtypes, shard_name

H, W, G = 12, 16, 5


def synthetic_frame(rng: np.random.Generator, index: int, num_grasps: int) -> dict:
    frame = {}
    for key, (shape, dtype) in frame_dtypes(H, W, G).items():
        if np.issubdtype(np.dtype(dtype), np.integer):
            info = np.iinfo(dtype)
            frame[key] = rng.integers(max(info.min, -30000), min(info.max, 30000), size=shape, endpoint=True
                                      ).astype(dtype)
        else:
            frame[key] = rng.normal(size=shape).astype(dtype)
    frame["grasps/array"] = rng.normal(size=(num_grasps, 17)).astype(np.float32)
    del frame["grasps/count"]
    frame["frame/index"] = index
    frame["object/instance"] = f"thing_{index}"
    frame["object/category"] = "Cup"
    return frame


def write_dataset(root, frames_per_shard=(3, 2), seed=0) -> list[dict]:
    rng = np.random.default_rng(seed)
    manifest = mf.new_manifest(header={}, config=dict(test=True))
    frames, first = [], 0
    for s, n in enumerate(frames_per_shard):
        with ShardWriter(root / shard_name(s), n, H, W, G, attrs=dict(shard_index=s)) as w:
            for i in range(n):
                frame = synthetic_frame(rng, first + i, num_grasps=(first + i) % (G + 2))  # 0..G+1 rows
                w.add_frame(frame)
                frames.append(frame)
        manifest["shards"].append(mf.file_entry(root, shard_name(s), index=s, first_frame=first, frames=n))
        first += n
    manifest.update(total_frames=first, complete=True)
    mf.save_manifest(root, manifest)
    return frames


def test_round_trip_is_exact(tmp_path):
    frames = write_dataset(tmp_path)
    with DatasetReader(tmp_path) as ds:
        assert len(ds) == len(frames) == 5
        for i, expected in enumerate(frames):
            got = ds[i]
            n = min(len(expected["grasps/array"]), G)
            assert int(got["grasps/count"]) == n
            np.testing.assert_array_equal(got["grasps/array"][:n], expected["grasps/array"][:n])
            assert np.isnan(got["grasps/array"][n:]).all()
            np.testing.assert_array_equal(ds.grasps(i).grasp_group_array, expected["grasps/array"][:n])
            for key, value in expected.items():
                if key == "grasps/array":
                    continue
                if key in STRING_KEYS:
                    assert got[key] == value, key
                else:
                    assert got[key].dtype == frame_dtypes(H, W, G)[key][1], key
                    np.testing.assert_array_equal(got[key], value, err_msg=key)
        whole = ds.read_shard(1)
        np.testing.assert_array_equal(whole["rgb"], np.stack([f["rgb"] for f in frames[3:]]))
        assert list(whole["object/instance"]) == ["thing_3", "thing_4"]
        assert ds.locate(3) == (1, 0)
        with pytest.raises(IndexError):
            ds[5]


def test_sha256_matches_hashlib(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"quadwbg" * 100_000)
    assert sha256_file(path, chunk_bytes=4096) == hashlib.sha256(path.read_bytes()).hexdigest()


def test_reader_detects_a_corrupt_shard(tmp_path):
    write_dataset(tmp_path)
    path = tmp_path / shard_name(1)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetIntegrityError, match="shard_00001"):
        DatasetReader(tmp_path)
    DatasetReader(tmp_path, verify=False).close()  # opening without verification still works


def test_interrupted_shard_leaves_nothing(tmp_path):
    rng = np.random.default_rng(1)
    target = tmp_path / shard_name(0)
    with pytest.raises(KeyboardInterrupt), ShardWriter(target, 3, H, W, G) as w:
        w.add_frame(synthetic_frame(rng, 0, 2))
        assert w.temp_path.exists() and not target.exists()  # in progress: only the temp name
        raise KeyboardInterrupt
    assert list(tmp_path.rglob("*.h5*")) == []


def test_short_shard_is_discarded_with_an_error(tmp_path):
    rng = np.random.default_rng(2)
    w = ShardWriter(tmp_path / shard_name(0), 2, H, W, G)
    w.add_frame(synthetic_frame(rng, 0, 1))
    with pytest.raises(ValueError, match="1 of 2 frames"):
        w.close()
    assert list(tmp_path.rglob("*.h5*")) == []


def test_writer_rejects_wrong_shapes_and_extra_frames(tmp_path):
    rng = np.random.default_rng(3)
    with ShardWriter(tmp_path / shard_name(0), 1, H, W, G) as w:
        bad = synthetic_frame(rng, 0, 1)
        bad["rgb"] = bad["rgb"][:, :-1]
        with pytest.raises(ValueError, match="rgb"):
            w.add_frame(bad)
        w.add_frame(synthetic_frame(rng, 0, 1))
        with pytest.raises(ValueError, match="already holds"):
            w.add_frame(synthetic_frame(rng, 1, 1))
    assert (tmp_path / shard_name(0)).exists()


def test_incomplete_export_needs_allow_incomplete(tmp_path):
    write_dataset(tmp_path)
    manifest = mf.load_manifest(tmp_path)
    manifest["complete"] = False
    mf.save_manifest(tmp_path, manifest)
    with pytest.raises(ValueError, match="incomplete"):
        DatasetReader(tmp_path)
    with DatasetReader(tmp_path, allow_incomplete=True) as ds:
        assert len(ds) == 5


def test_reader_on_a_folder_without_manifest(tmp_path):
    with pytest.raises(FileNotFoundError, match="manifest"):
        DatasetReader(tmp_path)
