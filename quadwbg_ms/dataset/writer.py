"""Writing one shard: frames go to ``shard_XXXXX.h5.partial``, renamed atomically when complete."""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from quadwbg_ms.dataset.manifest import TEMP_SUFFIX
from quadwbg_ms.dataset.schema import IMAGE_KEYS, SCHEMA_VERSION, STRING_KEYS, frame_dtypes


class ShardWriter:
    """Appends frames to one HDF5 shard of a known size; nothing is visible until :meth:`close`.

    Use as a context manager: leaving the block normally closes (renames) the shard; on an
    exception (KeyboardInterrupt included) the temporary file is deleted, so an interrupted
    shard leaves nothing behind.

    Args:
        path: Final path of the shard (``.../shard_00000.h5``).
        num_frames: Frames the shard will hold (``F``).
        height, width: Image size, pixels.
        max_grasps: Rows of ``grasps/array`` per frame (``G``).
        attrs: Extra shard attributes (JSON-serialisable values).
        compression_level: gzip level of the image datasets (0 = uncompressed).
    """

    def __init__(self, path: Path, num_frames: int, height: int, width: int, max_grasps: int,
                 attrs: dict | None = None, compression_level: int = 4):
        if num_frames < 1:
            raise ValueError(f"a shard needs >= 1 frame, got {num_frames}")
        self.path = Path(path)
        self.temp_path = self.path.with_name(self.path.name + TEMP_SUFFIX)
        self.num_frames = num_frames
        self.max_grasps = max_grasps
        self.dtypes = frame_dtypes(height, width, max_grasps)
        self._written = 0
        self._closed = False
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = h5py.File(self.temp_path, "w")
        self._file.attrs["schema_version"] = SCHEMA_VERSION
        self._file.attrs["num_frames"] = num_frames
        for key, value in (attrs or {}).items():
            self.set_attr(key, value)
        for key, (shape, dtype) in self.dtypes.items():
            opts = {}
            if key in IMAGE_KEYS:
                opts = dict(chunks=(1, *shape))
                if compression_level > 0:
                    opts.update(compression="gzip", compression_opts=compression_level, shuffle=True)
            self._file.create_dataset(key, shape=(num_frames, *shape), dtype=dtype, **opts)
        for key in STRING_KEYS:
            self._file.create_dataset(key, shape=(num_frames,), dtype=h5py.string_dtype())

    def set_attr(self, key: str, value) -> None:
        """Set a shard attribute (non-scalar values are stored as JSON)."""
        self._file.attrs[key] = value if isinstance(value, (int, float, str)) else json.dumps(value)

    @property
    def frames_written(self) -> int:
        return self._written

    def add_frame(self, frame: dict) -> None:
        """Append one frame.

        Args:
            frame: One value per dataset of :func:`~quadwbg_ms.dataset.schema.frame_dtypes` plus
                the string keys; arrays without the leading F axis. ``grasps/array`` may have
                fewer than ``G`` rows (padded with NaN here; ``grasps/count`` is set from it).

        Raises:
            ValueError: On a missing key, a wrong shape, or more frames than announced.
        """
        if self._written >= self.num_frames:
            raise ValueError(f"shard {self.path.name} already holds its {self.num_frames} frames")
        grasps = np.asarray(frame["grasps/array"], np.float32).reshape(-1, self.dtypes["grasps/array"][0][1])
        padded = np.full(self.dtypes["grasps/array"][0], np.nan, np.float32)
        count = min(len(grasps), self.max_grasps)
        padded[:count] = grasps[:count]
        values = dict(frame, **{"grasps/array": padded, "grasps/count": count})
        arrays = {}
        for key, (shape, dtype) in self.dtypes.items():
            if key not in values:
                raise ValueError(f"frame lacks {key!r}")
            value = np.asarray(values[key])
            if value.shape != shape:
                raise ValueError(f"{key}: expected shape {shape}, got {value.shape}")
            arrays[key] = value.astype(dtype, copy=False)
        missing = [k for k in STRING_KEYS if k not in values]
        if missing:
            raise ValueError(f"frame lacks {missing[0]!r}")
        i = self._written
        for key, value in arrays.items():
            self._file[key][i] = value
        for key in STRING_KEYS:
            self._file[key][i] = str(values[key])
        self._written += 1

    def close(self) -> Path:
        """Finish the shard: flush, fsync, rename to its final name. Returns the final path.

        Raises:
            ValueError: If fewer frames than announced were added (the temp file is removed).
        """
        if self._closed:
            return self.path
        if self._written != self.num_frames:
            self.abort()
            raise ValueError(f"shard {self.path.name}: {self._written} of {self.num_frames} frames written")
        self._file.flush()
        self._file.close()
        with open(self.temp_path, "rb") as f:
            os.fsync(f.fileno())
        os.replace(self.temp_path, self.path)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Discard the partial shard."""
        self._closed = True
        try:
            self._file.close()
        finally:
            self.temp_path.unlink(missing_ok=True)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()


__all__ = ["ShardWriter"]
