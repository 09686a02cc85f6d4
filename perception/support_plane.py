"""The support under a target (floor or table top) from a noisy scene cloud, gravity known.

Active stereo spreads a level floor over a band of heights: on the 424x240 wrist renders a
floor 0.4-0.6 m away spans about -10 to +8 mm around its true height (5th to 95th percentile).
A low quantile of the scene's heights then sits 10 mm or more below the floor, and the floor's
upper noise blocks every finger that goes down to it: a 28 mm gelatin box on stereo depth kept
no collision-free grasp while ideal depth kept 33. Here the support is the densest height
among the scene points at or below the target's bottom, refined to the median of the points
near it, and its noise band is measured from their spread; the detector keeps its fingers
above that height and lays the band's points flat just under it before checking collisions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SupportConfig", "SupportLevel", "estimate_support", "flatten_support"]


@dataclass(frozen=True)
class SupportConfig:
    """How the support's height and noise band are estimated."""

    search_above_target_m: float = 0.02
    """Scene points up to this far above the target's lowest visible point are support
    candidates (a ball's lowest visible point lies well above the floor)."""
    bin_m: float = 0.004
    """Height histogram bin for the densest height."""
    window_m: float = 0.02
    """Points within this of the densest bin's centre give the median height and the spread."""
    min_points: int = 20
    """Fewer support candidates than this: no robust estimate (the old rule is used)."""
    band_sigmas: float = 2.5
    """Noise band half-width in robust standard deviations (1.4826 x the median absolute
    deviation) of the support points."""
    band_min_m: float = 0.002
    """Smallest noise band (ideal depth has almost none)."""
    band_max_m: float = 0.015
    """Largest noise band: anything this far above the support is an obstacle whatever the
    spread."""


@dataclass(frozen=True)
class SupportLevel:
    """The support's height along ``up`` and its noise band, metres."""

    height_m: float
    band_m: float
    robust: bool
    """Whether the height comes from enough support points (else the band is 0)."""


def estimate_support(target_up: np.ndarray, scene_up: np.ndarray, config: SupportConfig | None = None
                     ) -> SupportLevel:
    """Support height from the heights (along ``up``) of the target and the nearby scene points.

    Args:
        target_up: Heights of the target's points. Shape: (N,).
        scene_up: Heights of the scene points around it. Shape: (S,).
        config: Estimation settings.

    Returns:
        The densest height among the scene points at most ``search_above_target_m`` above the
        target's lowest point, refined to the median of those within ``window_m`` of it, with a
        band of ``band_sigmas`` robust deviations. With too few such points: the lower of the
        target's lowest point and the scene's 5th percentile (when it has >= 20 points), band 0.
    """
    c = config or SupportConfig()
    target_up = np.asarray(target_up, float)
    scene_up = np.asarray(scene_up, float)
    lowest = float(np.min(target_up))
    low = scene_up[scene_up <= lowest + c.search_above_target_m]
    if low.size < c.min_points:
        fallback = lowest if scene_up.size < 20 else min(lowest, float(np.quantile(scene_up, 0.05)))
        return SupportLevel(fallback, 0.0, False)
    edges = np.arange(low.min(), low.max() + c.bin_m, c.bin_m)
    if edges.size < 2:
        edges = np.array([low.min(), low.min() + c.bin_m])
    counts, edges = np.histogram(low, bins=edges)
    densest = int(np.argmax(counts))
    centre = 0.5 * (edges[densest] + edges[densest + 1])
    near = low[np.abs(low - centre) <= c.window_m]
    height = float(np.median(near))
    sigma = 1.4826 * float(np.median(np.abs(near - height)))
    band = float(np.clip(c.band_sigmas * sigma, c.band_min_m, c.band_max_m))
    return SupportLevel(height, band, True)


def flatten_support(points: np.ndarray, up: np.ndarray, level: SupportLevel, below_m: float) -> np.ndarray:
    """The points with those in the support's noise band moved to ``below_m`` under its height.

    Points higher than the band stay where they are (obstacles), and so do those lower than it
    (the floor past a table's edge).

    Args:
        points: Scene points. Shape: (S, 3).
        up: Unit vector against gravity. Shape: (3,).
        level: The support (:func:`estimate_support`); nothing moves unless it is robust.
        below_m: Where the band's points are laid, below the support's height.

    Returns:
        A new array of the same shape.
    """
    points = np.asarray(points, float)
    if not level.robust or points.shape[0] == 0:
        return points.copy()
    h = points @ up
    band = np.abs(h - level.height_m) <= level.band_m
    out = points.copy()
    out[band] -= (h[band] - (level.height_m - below_m))[:, None] * up[None, :]
    return out
