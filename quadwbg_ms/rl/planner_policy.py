"""A trained high-level planner as one callable, whatever it observes (target pose or masked depth)."""

from __future__ import annotations

from pathlib import Path

import torch
import yaml

from quadwbg_ms.rl.masked_depth import MaskedDepthConfig
from quadwbg_ms.rl.run_files import load_policy
from quadwbg_ms.rl.vec_env import masked_depth_groups


class PlannerPolicy:
    """The exported actor of a ``quadwbg train planner`` folder (``policy.pt`` + ``config.yaml``).

    ``policy(obs)`` for a pose planner; ``policy(obs, depth)`` for a masked-depth one, which
    drops the target pose from the 38-D ``obs`` and encodes ``depth`` (E, 1, H, W) instead.

    Attributes:
        obs: ``pose`` or ``masked_depth`` (``train.obs`` of the folder's config; folders written
            before that option existed are ``pose``).
        masked_depth: the image the masked-depth planner was trained on (``env.masked_depth`` of the
            folder's config, the defaults where absent); None for a pose planner.
    """

    def __init__(self, folder: Path | str):
        folder = Path(folder)
        self.module = load_policy(folder)
        config = folder / "config.yaml"
        doc = yaml.safe_load(config.read_text()) if config.is_file() else {}
        self.obs = doc.get("train", {}).get("obs", "pose")
        self.masked_depth = MaskedDepthConfig(**doc.get("env", {}).get("masked_depth", {})) \
            if self.obs == "masked_depth" else None

    def __call__(self, obs: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        """Normalised 5D actions. Shape: (E, 38) [, (E, 1, H, W)] -> (E, 5)."""
        if self.obs == "pose":
            with torch.no_grad():
                return self.module(obs)
        if depth is None:
            raise ValueError("this planner observes the masked wrist depth image: call policy(obs, depth)")
        groups = masked_depth_groups(obs, depth)
        with torch.no_grad():
            return self.module(groups["policy"], [groups["depth"]])


__all__ = ["PlannerPolicy"]
