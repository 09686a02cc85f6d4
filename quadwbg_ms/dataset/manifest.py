"""``manifest.json`` of a dataset folder: sha256 checksums, atomic writes, verification."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from quadwbg_ms.dataset.schema import FORMAT_NAME, SCHEMA_VERSION

MANIFEST_NAME = "manifest.json"
TEMP_SUFFIX = ".partial"
"""Files being written carry this suffix until they are complete and renamed."""


class DatasetIntegrityError(ValueError):
    """A dataset file is missing or its sha256 differs from the manifest."""


def sha256_file(path: Path, chunk_bytes: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        while block := f.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


def file_entry(root: Path, relative: str, **extra) -> dict:
    """Manifest entry of one finished file: its relative path, size and sha256."""
    path = root / relative
    return dict(file=relative, bytes=path.stat().st_size, sha256=sha256_file(path), **extra)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=TEMP_SUFFIX)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def new_manifest(header: dict, config: dict) -> dict:
    """An empty manifest for an export with the content-defining ``config``."""
    return dict(format=FORMAT_NAME, schema_version=SCHEMA_VERSION, header=header, config=config,
                shards=[], grasp_labels=[], episodes=None, total_frames=0, complete=False)


def load_manifest(root: Path) -> dict | None:
    """The manifest of folder ``root``, or None if it has none.

    Raises:
        ValueError: If the manifest is unreadable or of another format / schema version.
    """
    path = Path(root) / MANIFEST_NAME
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a readable manifest ({exc})") from None
    if manifest.get("format") != FORMAT_NAME or manifest.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path} is not a {FORMAT_NAME} v{SCHEMA_VERSION} manifest")
    return manifest


def save_manifest(root: Path, manifest: dict) -> None:
    """Write the manifest atomically (a reader never sees a half-written one)."""
    atomic_write_text(Path(root) / MANIFEST_NAME, json.dumps(manifest, indent=2) + "\n")


def entry_is_intact(root: Path, entry: dict) -> bool:
    """True if the entry's file exists with the recorded size and sha256."""
    path = Path(root) / entry["file"]
    return path.is_file() and path.stat().st_size == entry["bytes"] and sha256_file(path) == entry["sha256"]


def verify_entry(root: Path, entry: dict) -> None:
    """Raise :class:`DatasetIntegrityError` unless the entry's file is intact."""
    if not entry_is_intact(root, entry):
        raise DatasetIntegrityError(f"{Path(root) / entry['file']} is missing or fails its sha256 check")


def remove_stale_temporaries(root: Path) -> list[Path]:
    """Delete ``*.partial`` files left by an interrupted export; returns what was removed."""
    removed = []
    for path in Path(root).rglob(f"*{TEMP_SUFFIX}"):
        if path.is_file():
            path.unlink()
            removed.append(path)
        elif path.is_dir():
            shutil.rmtree(path)
            removed.append(path)
    return removed


__all__ = ["DatasetIntegrityError", "MANIFEST_NAME", "TEMP_SUFFIX", "atomic_write_text", "entry_is_intact",
           "file_entry", "load_manifest", "new_manifest", "remove_stale_temporaries", "save_manifest",
           "sha256_file", "verify_entry"]
