"""Mask tracker: optical-flow warp of the previous mask, refined by colour and depth.

Per frame: (1) dense DIS optical flow from the new to the previous image warps the
previous mask into a soft prior; (2) in a band around the prior's boundary every pixel
is re-labelled from the prior, a colour likelihood ratio (target vs surrounding histogram)
and depth consistency with the target's depth range; (3) the result is cleaned
morphologically and restricted to the components that overlap the prior's core.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import EmptyMaskError, NotInitialisedError, TargetOutOfViewError

__all__ = ["FlowTrackerConfig", "FlowTracker"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FlowTrackerConfig:
    """Parameters of :class:`FlowTracker`."""

    band_px: int = 7
    """Half width of the band around the warped mask boundary that is re-labelled."""
    colour_bins: int = 8
    """Histogram bins per RGB channel of the colour model."""
    colour_update_rate: float = 0.2
    """Exponential update rate of the colour histograms per frame."""
    weight_prior: float = 1.5
    """Weight of the warped-mask log-odds."""
    weight_colour: float = 1.0
    """Weight of the colour log-likelihood ratio."""
    weight_depth: float = 1.5
    """Log-odds added for depth inside (subtracted twice for outside) the target range."""
    depth_tolerance_m: float = 0.02
    """Margin around the target's depth range."""
    min_area_px: int = 8
    """Below this many pixels the target counts as lost / out of view (an absolute floor: a target
    annotated 3 m away covers only 30-60 px at 424x240)."""
    min_area_fraction: float = 0.3
    """Lost if the new mask covers less than this share of the previous one (a sudden collapse,
    not the gradual shrinking of a target moving away)."""
    min_in_view_fraction: float = 0.25
    """Lost if less than this share of the previous mask's flow lands inside the image."""
    min_mean_colour_llr: float = 0.0
    """Lost if the new mask's mean colour log-likelihood ratio (target vs surroundings) is
    below this: the region no longer looks like the target."""


def _log_odds(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 0.02, 0.98)
    return np.log(p / (1.0 - p))


class FlowTracker:
    """Depth- and colour-aware mask tracker (implements :class:`Tracker`)."""

    def __init__(self, config: FlowTrackerConfig | None = None):
        self.config = config or FlowTrackerConfig()
        self._flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
        self._grey: np.ndarray | None = None
        self._mask: np.ndarray | None = None
        self._hist_fg: np.ndarray | None = None
        self._hist_bg: np.ndarray | None = None
        self._depth_extent_m: tuple[float, float] = (0.05, 0.05)

    @property
    def mask(self) -> np.ndarray | None:
        """Last mask. Shape: (H, W)."""
        return self._mask

    def _colour_index(self, image_rgb: np.ndarray) -> np.ndarray:
        b = self.config.colour_bins
        q = (image_rgb.astype(np.int32) * b) >> 8
        return (q[..., 0] * b + q[..., 1]) * b + q[..., 2]

    def _histograms(self, idx: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = self.config.colour_bins ** 3
        ring = cv2.dilate(mask.astype(np.uint8), np.ones((3 * self.config.band_px,) * 2, np.uint8)) > 0
        ring &= ~mask
        fg = np.bincount(idx[mask], minlength=n).astype(np.float64) + 0.5
        bg = np.bincount(idx[ring], minlength=n).astype(np.float64) + 0.5
        return fg / fg.sum(), bg / bg.sum()

    def _update_models(self, idx: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, rate: float) -> None:
        fg, bg = self._histograms(idx, mask)
        if self._hist_fg is None or rate >= 1.0:
            self._hist_fg, self._hist_bg = fg, bg
        else:
            self._hist_fg = (1 - rate) * self._hist_fg + rate * fg
            self._hist_bg = (1 - rate) * self._hist_bg + rate * bg
        z = depth_m[mask & (depth_m > 0)]
        if z.size >= 10:
            med = float(np.median(z))
            lo, hi = np.percentile(z, [3, 97])
            self._depth_extent_m = (max(med - float(lo), 0.005), max(float(hi) - med, 0.005))

    def init(self, image_rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray) -> None:
        """Start tracking (see :meth:`Tracker.init`).

        Raises:
            EmptyMaskError: If ``mask`` has no pixel.
        """
        mask = mask.astype(bool)
        if not mask.any():
            raise EmptyMaskError("cannot track an empty mask")
        self._grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
        self._mask = mask
        self._hist_fg = None
        self._update_models(self._colour_index(image_rgb), depth_m, mask, rate=1.0)

    def track(self, image_rgb: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Propagate the mask to a new frame (see :meth:`Tracker.track`)."""
        if self._grey is None or self._mask is None:
            raise NotInitialisedError("FlowTracker.track called before init")
        c = self.config
        grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
        if grey.shape != self._grey.shape:
            raise ValueError(f"image shape {grey.shape} differs from the initial {self._grey.shape}")
        h, w = grey.shape
        flow = self._flow.calc(grey, self._grey, None)  # new -> previous
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        prior = cv2.remap(self._mask.astype(np.float32), gx + flow[..., 0], gy + flow[..., 1],
                          cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        self._check_in_view(prior)
        prior = cv2.GaussianBlur(prior, (5, 5), 1.0)

        idx = self._colour_index(image_rgb)
        pf, pb = self._hist_fg[idx], self._hist_bg[idx]
        colour_llr = np.log(pf / pb)

        core = prior > 0.5
        z_core = depth_m[core & (depth_m > 0)]
        depth_term = np.zeros((h, w), np.float32)
        if z_core.size >= 10:
            med = float(np.median(z_core))
            lo = med - self._depth_extent_m[0] - c.depth_tolerance_m
            hi = med + self._depth_extent_m[1] + c.depth_tolerance_m
            valid = depth_m > 0
            inside = valid & (depth_m >= lo) & (depth_m <= hi)
            depth_term[inside] = c.weight_depth
            depth_term[valid & ~inside] = -2.0 * c.weight_depth

        score = c.weight_prior * _log_odds(prior) + c.weight_colour * np.clip(colour_llr, -4, 4) + depth_term
        k = np.ones((2 * c.band_px + 1,) * 2, np.uint8)
        band = cv2.dilate(core.astype(np.uint8), k) > 0
        mask = band & (score > 0)
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
        mask = self._keep_supported_components(mask, core)
        area, prev_area = int(mask.sum()), int(self._mask.sum())
        if area < c.min_area_px or area < c.min_area_fraction * prev_area:
            raise TargetOutOfViewError(f"tracked mask shrank to {area} px (previous frame {prev_area} px, "
                                       f"limits {c.min_area_px} px and {c.min_area_fraction:.0%})")
        mean_llr = float(colour_llr[mask].mean())
        if mean_llr < c.min_mean_colour_llr:
            raise TargetOutOfViewError(f"tracked region no longer looks like the target (colour LLR {mean_llr:.2f})")
        self._grey, self._mask = grey, mask
        self._update_models(idx, depth_m, mask, c.colour_update_rate)
        return mask

    def _check_in_view(self, prior: np.ndarray) -> None:
        prev_area = float(self._mask.sum())
        kept = float(prior.sum())
        if kept < self.config.min_area_px or kept < self.config.min_in_view_fraction * prev_area:
            raise TargetOutOfViewError(
                f"target left the image ({kept:.0f} of {prev_area:.0f} px remain after the flow warp)"
            )

    @staticmethod
    def _keep_supported_components(mask: np.ndarray, core: np.ndarray) -> np.ndarray:
        n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        if n <= 2:
            return mask
        support = np.bincount(labels[core], minlength=n)
        support[0] = 0
        keep = support >= 0.1 * support.max()
        return keep[labels]
