"""Scores against renderer ground truth (used by tests and the benchmark, never as input)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["DepthErrorStats", "depth_error_stats", "mask_iou"]


@dataclass(frozen=True)
class DepthErrorStats:
    """Depth error of estimated against ideal depth over a region."""

    valid_fraction: float
    """Share of region pixels that have estimated depth."""
    median_abs_error_m: float
    """Median absolute error over valid region pixels, metres (nan if none)."""
    mean_abs_error_m: float
    """Mean absolute error over valid region pixels, metres."""
    p90_abs_error_m: float
    """90th percentile of the absolute error, metres."""
    outlier_fraction: float
    """Share of valid pixels whose error exceeds ``outlier_threshold_m``."""
    num_pixels: int
    """Pixels in the region."""

    def as_dict(self) -> dict:
        """Plain dict for JSON output."""
        return asdict(self)


def depth_error_stats(depth_m: np.ndarray, depth_gt_m: np.ndarray, region: np.ndarray,
                      outlier_threshold_m: float = 0.02) -> DepthErrorStats:
    """Compare estimated and ideal depth over a region.

    Args:
        depth_m: Estimated depth, 0 = invalid. Shape: (H, W).
        depth_gt_m: Ideal depth. Shape: (H, W).
        region: Pixels to score (e.g. an object's ground-truth mask). Shape: (H, W).
        outlier_threshold_m: Error above which a valid pixel counts as an outlier.

    Returns:
        The statistics.
    """
    region = region.astype(bool) & (depth_gt_m > 0)
    n = int(region.sum())
    valid = region & (depth_m > 0)
    err = np.abs(depth_m[valid].astype(np.float64) - depth_gt_m[valid])
    if err.size == 0:
        return DepthErrorStats(0.0, float("nan"), float("nan"), float("nan"), float("nan"), n)
    return DepthErrorStats(
        valid_fraction=float(valid.sum() / max(n, 1)),
        median_abs_error_m=float(np.median(err)),
        mean_abs_error_m=float(err.mean()),
        p90_abs_error_m=float(np.percentile(err, 90)),
        outlier_fraction=float((err > outlier_threshold_m).mean()),
        num_pixels=n,
    )


def mask_iou(mask: np.ndarray, mask_gt: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 if both are empty)."""
    a, b = mask.astype(bool), mask_gt.astype(bool)
    union = np.logical_or(a, b).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(a, b).sum() / union)
