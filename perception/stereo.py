"""Active-IR stereo depth from the wrist D415 pair (OpenCV semi-global matching).

Steps, following the D415's own processing: SGBM on the rectified IR pair, an explicit
left-right consistency check, speckle / uniqueness / weak-texture rejection, removal of
flying pixels at depth discontinuities (optionally guided by RGB edges), then
``Z = fx * B / d``. Invalid pixels are 0, as in the sensor's depth stream.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from .errors import InvalidFrameError

__all__ = ["StereoConfig", "StereoResult", "StereoDepth"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StereoConfig:
    """Parameters of :class:`StereoDepth`."""

    min_depth_m: float = 0.2
    """Closest depth to resolve; sets the disparity search range (rounded up to 16)."""
    max_depth_m: float = 3.0
    """Depth beyond which pixels are reported invalid."""
    block_size: int = 5
    """SGBM matching window, odd, pixels."""
    p1_scale: float = 8.0
    """SGBM smoothness penalty P1 = p1_scale * block_size^2 (small disparity changes)."""
    p2_scale: float = 32.0
    """SGBM smoothness penalty P2 = p2_scale * block_size^2 (large disparity changes)."""
    uniqueness_ratio: int = 10
    """Best cost must beat the second best by this percentage."""
    speckle_window_px: int = 80
    """Disparity blobs smaller than this many pixels are removed (0 = off)."""
    speckle_range_px: int = 2
    """Maximum disparity variation inside one speckle blob, pixels."""
    lr_check: Literal["full", "internal", "off"] = "internal"
    """internal: SGBM's own left-right check (``disp12MaxDiff``, right disparities taken
    from the same cost volume, no extra pass); full: a second SGBM pass on the mirrored pair
    and an explicit check (about 2x the time); off: none."""
    lr_max_diff_px: float = 1.0
    """Largest left/right disparity disagreement kept, pixels."""
    min_texture: float = 3.0
    """Pixels whose local IR standard deviation (block window) is below this are invalid."""
    discontinuity_rel: float = 0.04
    """Relative depth jump within 3x3 pixels that marks a discontinuity (flying pixels)."""
    discontinuity_band_px: int = 1
    """Half width of the band removed around depth discontinuities, pixels (0 = off)."""
    fuse_rgb_edges: bool = False
    """If an RGB image registered to the IR-left view is given, also remove pixels on
    RGB edges within half a matching block of a depth discontinuity (SGBM's foreground
    fattening)."""
    mode: Literal["sgbm", "sgbm_3way", "hh4"] = "sgbm_3way"
    """OpenCV SGBM variant (3-way is the fastest on CPU)."""


@dataclass
class StereoResult:
    """Output of :meth:`StereoDepth.compute`."""

    depth_m: np.ndarray
    """Z-depth in the IR-left frame, 0 = invalid, float32. Shape: (H, W)."""
    disparity_px: np.ndarray
    """Sub-pixel disparity, 0 = invalid, float32. Shape: (H, W)."""

    @property
    def valid(self) -> np.ndarray:
        """Pixels with depth. Shape: (H, W)."""
        return self.depth_m > 0


_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}


class StereoDepth:
    """Depth from a rectified active-IR pair.

    Args:
        config: Matching and filtering parameters.
    """

    def __init__(self, config: StereoConfig | None = None):
        self.config = config or StereoConfig()
        self._matchers: dict[int, cv2.StereoSGBM] = {}

    def num_disparities(self, fx_px: float, baseline_m: float) -> int:
        """Disparity search range for the configured closest depth, multiple of 16."""
        d_max = fx_px * baseline_m / self.config.min_depth_m
        return int(np.ceil(d_max / 16.0) * 16)

    def _matcher(self, num_disp: int) -> cv2.StereoSGBM:
        if num_disp not in self._matchers:
            c = self.config
            bs2 = c.block_size * c.block_size
            self._matchers[num_disp] = cv2.StereoSGBM_create(
                minDisparity=0,
                numDisparities=num_disp,
                blockSize=c.block_size,
                P1=int(c.p1_scale * bs2),
                P2=int(c.p2_scale * bs2),
                disp12MaxDiff=int(np.ceil(c.lr_max_diff_px)) if c.lr_check == "internal" else -1,
                uniquenessRatio=c.uniqueness_ratio,
                speckleWindowSize=c.speckle_window_px,
                speckleRange=c.speckle_range_px,
                mode=_MODES[c.mode],
            )
        return self._matchers[num_disp]

    def compute(self, ir_left: np.ndarray, ir_right: np.ndarray, K: np.ndarray, baseline_m: float,
                rgb_in_ir: np.ndarray | None = None) -> StereoResult:
        """Compute depth for the IR-left view.

        Args:
            ir_left: Left IR image, uint8. Shape: (H, W).
            ir_right: Right IR image rectified to the left one, uint8. Shape: (H, W).
            K: Intrinsics of both IR cameras. Shape: (3, 3).
            baseline_m: Distance of the right camera along +x of the left one, metres.
            rgb_in_ir: Optional RGB image registered to the IR-left view, used only when
                ``config.fuse_rgb_edges``. Shape: (H, W, 3).

        Returns:
            Depth and disparity with invalid pixels set to 0.

        Raises:
            InvalidFrameError: If the images are not matching uint8 greyscale arrays.
        """
        if ir_left.ndim != 2 or ir_left.shape != ir_right.shape or ir_left.dtype != np.uint8 \
                or ir_right.dtype != np.uint8:
            raise InvalidFrameError("IR images must be uint8 greyscale arrays of equal shape (H, W)")
        c = self.config
        fx = float(K[0, 0])
        num_disp = self.num_disparities(fx, baseline_m)
        if num_disp >= ir_left.shape[1]:
            raise InvalidFrameError(
                f"image width {ir_left.shape[1]} px is too small for {num_disp} disparities "
                f"(min_depth_m={c.min_depth_m})"
            )
        matcher = self._matcher(num_disp)
        disp = matcher.compute(ir_left, ir_right).astype(np.float32) / 16.0
        valid = disp > 0.5
        if c.lr_check == "full":
            # Right-view disparity: SGBM on the mirrored pair; pad so that the mirrored
            # image keeps disparities for its first num_disp columns.
            pad = ((0, 0), (num_disp, 0))
            r_flip = np.pad(ir_right[:, ::-1], pad)
            l_flip = np.pad(ir_left[:, ::-1], pad)
            disp_r = matcher.compute(r_flip, l_flip)[:, num_disp:]
            disp_r = disp_r[:, ::-1].astype(np.float32) / 16.0
            valid &= self._lr_consistent(disp, disp_r)
        if c.min_texture > 0:
            valid &= self._local_std(ir_left, c.block_size) >= c.min_texture
        depth = np.zeros_like(disp)
        depth[valid] = fx * baseline_m / disp[valid]
        valid &= (depth >= c.min_depth_m * 0.95) & (depth <= c.max_depth_m)
        if c.discontinuity_band_px > 0:
            valid &= ~self._discontinuity_band(np.where(valid, depth, 0.0), rgb_in_ir)
        depth[~valid] = 0.0
        disp[~valid] = 0.0
        return StereoResult(depth_m=depth, disparity_px=disp)

    def apply_rgb_edges(self, depth_m: np.ndarray, rgb_in_ir: np.ndarray) -> np.ndarray:
        """Remove SGBM foreground fattening on RGB-confirmed boundaries (post-processing).

        Use when the RGB image can only be registered after a first depth estimate (the
        pipeline does so). Same rule as ``fuse_rgb_edges`` in :meth:`compute`.

        Args:
            depth_m: Depth from :meth:`compute`, 0 = invalid. Shape: (H, W).
            rgb_in_ir: RGB registered to the IR-left view, uint8. Shape: (H, W, 3).

        Returns:
            A copy of the depth with the removed pixels set to 0. Shape: (H, W).
        """
        c = self.config
        out = depth_m.copy()
        valid = out > 0
        grey = cv2.cvtColor(rgb_in_ir, cv2.COLOR_RGB2GRAY)
        edges = cv2.dilate(cv2.Canny(grey, 40, 120), np.ones((3, 3), np.uint8)) > 0
        wide = c.block_size // 2 + c.discontinuity_band_px
        # after the discontinuity band, boundaries show up as hole borders
        near_hole = cv2.dilate((~valid).astype(np.uint8), np.ones((2 * wide + 1,) * 2, np.uint8)) > 0
        out[valid & near_hole & edges] = 0.0
        return out

    def _lr_consistent(self, disp_l: np.ndarray, disp_r: np.ndarray) -> np.ndarray:
        h, w = disp_l.shape
        u = np.arange(w, dtype=np.float32)[None, :]
        u_r = np.rint(u - disp_l).astype(np.int64)
        inside = (u_r >= 0) & (u_r < w)
        rows = np.arange(h)[:, None]
        d_r = disp_r[rows, np.clip(u_r, 0, w - 1)]
        return inside & (d_r > 0.5) & (np.abs(disp_l - d_r) <= self.config.lr_max_diff_px)

    @staticmethod
    def _local_std(img: np.ndarray, win: int) -> np.ndarray:
        f = img.astype(np.float32)
        mean = cv2.boxFilter(f, -1, (win, win))
        sq = cv2.boxFilter(f * f, -1, (win, win))
        return np.sqrt(np.maximum(sq - mean * mean, 0.0))

    def _discontinuity_band(self, depth: np.ndarray, rgb_in_ir: np.ndarray | None) -> np.ndarray:
        c = self.config
        kernel = np.ones((3, 3), np.uint8)
        big = np.where(depth > 0, depth, 0.0).astype(np.float32)
        small = np.where(depth > 0, depth, np.float32(1e6)).astype(np.float32)
        d_max = cv2.dilate(big, kernel)
        d_min = cv2.erode(small, kernel)
        jump = (depth > 0) & (d_max - d_min > c.discontinuity_rel * depth)
        size = 2 * c.discontinuity_band_px + 1
        band = cv2.dilate(jump.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
        if c.fuse_rgb_edges and rgb_in_ir is not None:
            # SGBM fattens foreground by about half a block: on boundaries that RGB confirms,
            # remove a wider band (the block half width) than the default one.
            grey = cv2.cvtColor(rgb_in_ir, cv2.COLOR_RGB2GRAY)
            edges = cv2.dilate(cv2.Canny(grey, 40, 120), kernel) > 0
            wide = c.block_size // 2 + c.discontinuity_band_px
            near_jump = cv2.dilate(jump.astype(np.uint8), np.ones((2 * wide + 1,) * 2, np.uint8)) > 0
            band |= near_jump & edges
        return band
