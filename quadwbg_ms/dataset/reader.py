"""Reading a dataset folder written by ``quadwbg export``."""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from quadwbg_ms.dataset.manifest import DatasetIntegrityError, load_manifest, verify_entry
from quadwbg_ms.dataset.schema import STRING_KEYS
from quadwbg_ms.perception import GraspGroup


def _read_all(group: h5py.Group, prefix: str = "") -> dict[str, np.ndarray]:
    out = {}
    for name, item in group.items():
        key = f"{prefix}{name}"
        if isinstance(item, h5py.Group):
            out.update(_read_all(item, key + "/"))
        elif key in STRING_KEYS:
            out[key] = np.array(item.asstr()[()], dtype=object)
        else:
            out[key] = item[()]
    return out


class DatasetReader:
    """Frames, shards and grasp labels of an exported dataset.

    Args:
        root: The dataset folder (holds ``manifest.json``).
        verify: Check every file's sha256 against the manifest on opening.
        allow_incomplete: Open a dataset whose export has not finished (its finished shards).

    Raises:
        FileNotFoundError: If ``root`` holds no manifest.
        DatasetIntegrityError: If ``verify`` and a file is missing or corrupt.
        ValueError: If the export is incomplete and ``allow_incomplete`` is False.

    Example::

        with DatasetReader("out/export") as ds:
            frame = ds[0]                       # dict: "rgb" (H, W, 3) uint8, ...
            grasps = ds.grasps(0)               # GraspGroup in the IR-left camera frame
    """

    def __init__(self, root, verify: bool = True, allow_incomplete: bool = False):
        self.root = Path(root)
        manifest = load_manifest(self.root)
        if manifest is None:
            raise FileNotFoundError(f"{self.root} holds no manifest.json (not an exported dataset)")
        if not manifest["complete"] and not allow_incomplete:
            raise ValueError(f"{self.root}: the export is incomplete; rerun it to resume")
        self.manifest = manifest
        self.shards = sorted(manifest["shards"], key=lambda e: e["first_frame"])
        self._starts = [e["first_frame"] for e in self.shards]
        self._files: dict[int, h5py.File] = {}
        if verify:
            self.verify()

    def verify(self) -> None:
        """Check every shard, grasp-label and episode file against its sha256."""
        entries = list(self.shards) + list(self.manifest["grasp_labels"])
        episodes = self.manifest.get("episodes") or {}
        entries += list(episodes.get("files", []))
        for entry in entries:
            verify_entry(self.root, entry)

    def __len__(self) -> int:
        return sum(e["frames"] for e in self.shards)

    @property
    def config(self) -> dict:
        """The settings the dataset was exported with."""
        return self.manifest["config"]

    def _file(self, shard: int) -> h5py.File:
        if shard not in self._files:
            self._files[shard] = h5py.File(self.root / self.shards[shard]["file"], "r")
        return self._files[shard]

    def locate(self, index: int) -> tuple[int, int]:
        """(shard position, row in the shard) of global frame ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} out of range [0, {len(self)})")
        shard = bisect.bisect_right(self._starts, index) - 1
        return shard, index - self._starts[shard]

    def read_shard(self, shard: int) -> dict[str, np.ndarray]:
        """Every dataset of one shard, each with the leading frame axis. Strings as object arrays."""
        return _read_all(self._file(shard))

    def shard_attrs(self, shard: int) -> dict:
        return dict(self._file(shard).attrs)

    def __getitem__(self, index: int) -> dict:
        """One frame: every dataset without the leading axis (see the schema)."""
        shard, row = self.locate(int(index))
        f = self._file(shard)
        out = {}

        def visit(name, item):
            if isinstance(item, h5py.Dataset):
                out[name] = item.asstr()[row] if name in STRING_KEYS else item[row]

        f.visititems(visit)
        return out

    def __iter__(self) -> Iterator[dict]:
        for i in range(len(self)):
            yield self[i]

    def grasps(self, index: int) -> GraspGroup:
        """Grasp labels of frame ``index`` in its IR-left camera frame (detector-made, see the schema)."""
        shard, row = self.locate(int(index))
        f = self._file(shard)
        return GraspGroup(f["grasps/array"][row, : int(f["grasps/count"][row])].astype(np.float64))

    def grasp_labels(self, instance: str) -> GraspGroup:
        """Object-frame grasp labels of one object instance."""
        for entry in self.manifest["grasp_labels"]:
            if entry["instance"] == instance:
                return GraspGroup(np.load(self.root / entry["file"]))
        raise KeyError(f"no grasp labels for {instance!r}")

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    def __enter__(self) -> DatasetReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["DatasetIntegrityError", "DatasetReader"]
