"""What the training runs (planner and locomotion) share for their output folders."""

from __future__ import annotations

from pathlib import Path

import torch


def plain(obj):
    """Nested dicts / lists / tuples / Paths as YAML-safe builtins (tuples -> lists, Paths -> str)."""
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def load_policy(path: Path | str) -> torch.jit.ScriptModule:
    """An exported TorchScript policy (``policy.pt``, or the folder holding it), in eval mode."""
    policy = torch.jit.load(str(Path(path) / "policy.pt") if Path(path).is_dir() else str(path))
    policy.eval()
    return policy


__all__ = ["load_policy", "plain"]
