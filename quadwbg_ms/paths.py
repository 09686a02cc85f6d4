"""Where the package finds its assets and writes its caches."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def assets_dir() -> Path:
    """The ``assets/`` folder (override with the environment variable ``QUADWBG_ASSETS``)."""
    return Path(os.environ.get("QUADWBG_ASSETS", REPO_ROOT / "assets"))


def robot_dir() -> Path:
    """Processed robot description, built by ``quadwbg build-assets``."""
    return assets_dir() / "robots" / "b1_z1"


def robot_urdf_path(mode: str = "legged") -> Path:
    """URDF of the processed B1 + Z1 for a control mode (``legged``, ``base_5d``; ``arm``: IK chain)."""
    name = {"legged": "b1_z1.urdf", "base_5d": "b1_z1_base5d.urdf", "arm": "b1_z1_arm.urdf"}.get(mode)
    if name is None:
        raise ValueError(f"unknown robot mode {mode!r}; valid: 'legged', 'base_5d', 'arm'")
    path = robot_dir() / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `make setup` (or `quadwbg build-assets`)")
    return path


def objects_dir() -> Path:
    """Procedural object set, built by ``quadwbg build-assets``."""
    return assets_dir() / "objects"


def cache_dir() -> Path:
    """Caches (reachability maps, ...); override with ``QUADWBG_CACHE``."""
    return Path(os.environ.get("QUADWBG_CACHE", assets_dir() / "cache"))
