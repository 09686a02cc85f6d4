"""First-frame target annotation (the paper's human annotation) and its conversion to a mask."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from .errors import EmptyMaskError, InvalidAnnotationError
from .registration import RegistrationMaps

__all__ = ["Annotation", "AnnotationSegmenter", "AnnotationSegmenterConfig"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Annotation:
    """A target given as a mask, a box or a click point, in the RGB or the depth view.

    Build it with :meth:`from_mask`, :meth:`from_box` or :meth:`from_point`.
    """

    kind: Literal["mask", "box", "point"]
    """Which of the fields below is set."""
    view: Literal["rgb", "depth"] = "rgb"
    """Image the annotation was drawn on: the RGB image (what a person sees) or the depth view."""
    mask: np.ndarray | None = None
    """Boolean mask. Shape: (H, W)."""
    box_px: tuple[int, int, int, int] | None = None
    """Box ``(u_min, v_min, u_max, v_max)``, pixels, inclusive."""
    point_px: tuple[int, int] | None = None
    """Click ``(u, v)``, pixels."""

    @classmethod
    def from_mask(cls, mask: np.ndarray, view: Literal["rgb", "depth"] = "rgb") -> Annotation:
        """Annotation from a boolean mask. Shape: (H, W)."""
        mask = np.asarray(mask)
        if mask.ndim != 2:
            raise InvalidAnnotationError(f"mask must be 2-D, got shape {mask.shape}")
        if not mask.any():
            raise EmptyMaskError("annotation mask has no pixel")
        return cls("mask", view, mask=mask.astype(bool))

    @classmethod
    def from_box(cls, box_px, view: Literal["rgb", "depth"] = "rgb") -> Annotation:
        """Annotation from a box ``(u_min, v_min, u_max, v_max)``."""
        b = tuple(int(round(x)) for x in box_px)
        if len(b) != 4 or b[2] <= b[0] or b[3] <= b[1]:
            raise InvalidAnnotationError(f"box must be (u_min, v_min, u_max, v_max) with max > min, got {box_px}")
        return cls("box", view, box_px=b)  # type: ignore[arg-type]

    @classmethod
    def from_point(cls, point_px, view: Literal["rgb", "depth"] = "rgb") -> Annotation:
        """Annotation from a click ``(u, v)``."""
        p = tuple(int(round(x)) for x in point_px)
        if len(p) != 2:
            raise InvalidAnnotationError(f"point must be (u, v), got {point_px}")
        return cls("point", view, point_px=p)  # type: ignore[arg-type]

    def to_depth_view(self, maps: RegistrationMaps, rgb_shape: tuple[int, int]) -> Annotation:
        """The same annotation expressed in the depth view.

        Args:
            maps: RGB coordinates of each depth-view pixel.
            rgb_shape: ``(H, W)`` of the RGB image.
        """
        if self.view == "depth":
            return self
        h, w = rgb_shape
        if self.kind == "mask":
            if self.mask.shape != (h, w):
                raise InvalidAnnotationError(f"mask shape {self.mask.shape} differs from the RGB image {(h, w)}")
            return Annotation.from_mask(maps.warp_mask(self.mask), "depth")
        if self.kind == "box":
            u0, v0, u1, v1 = self.box_px
            if u1 < 0 or v1 < 0 or u0 >= w or v0 >= h:
                raise InvalidAnnotationError(f"box {self.box_px} lies outside the {w}x{h} RGB image")
            box_mask = np.zeros((h, w), bool)
            box_mask[max(v0, 0):v1 + 1, max(u0, 0):u1 + 1] = True
            warped = maps.warp_mask(box_mask)
            if not warped.any():
                raise InvalidAnnotationError("box does not overlap the depth view")
            vs, us = np.nonzero(warped)
            return Annotation.from_box((us.min(), vs.min(), us.max(), vs.max()), "depth")
        u, v = self.point_px
        if not (0 <= u < w and 0 <= v < h):
            raise InvalidAnnotationError(f"point {self.point_px} lies outside the {w}x{h} RGB image")
        return Annotation.from_point(maps.rgb_point_to_depth_view(u, v), "depth")


@dataclass(frozen=True)
class AnnotationSegmenterConfig:
    """Parameters of :class:`AnnotationSegmenter`."""

    grabcut_iterations: int = 4
    """GrabCut iterations for box and click annotations."""
    flood_colour_diff: int = 40
    """Colour tolerance of the click flood fill relative to the clicked colour (0-255)."""
    depth_edge_rel: float = 0.03
    """Relative depth jump between neighbours that stops the flood fill."""
    box_margin_px: int = 15
    """Context added around the box / flood region for GrabCut."""


class AnnotationSegmenter:
    """Classical stand-in for SAM: GrabCut for boxes, colour+depth flood fill for clicks."""

    def __init__(self, config: AnnotationSegmenterConfig | None = None):
        self.config = config or AnnotationSegmenterConfig()

    def segment(self, image_rgb: np.ndarray, depth_m: np.ndarray, annotation: Annotation) -> np.ndarray:
        """See :meth:`Segmenter.segment`; the annotation must be in the depth view."""
        if annotation.view != "depth":
            raise InvalidAnnotationError("AnnotationSegmenter expects an annotation in the depth view")
        h, w = depth_m.shape
        if annotation.kind == "mask":
            if annotation.mask.shape != (h, w):
                raise InvalidAnnotationError(f"mask shape {annotation.mask.shape} differs from {(h, w)}")
            mask = annotation.mask.copy()
        elif annotation.kind == "box":
            u0, v0, u1, v1 = annotation.box_px
            u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w - 1), min(v1, h - 1)
            if u1 <= u0 or v1 <= v0:
                raise InvalidAnnotationError(f"box {annotation.box_px} lies outside the {w}x{h} image")
            init = np.zeros((h, w), np.uint8)  # GC_BGD
            init[v0:v1 + 1, u0:u1 + 1] = cv2.GC_PR_FGD
            mask = self._grabcut(image_rgb, init)
        else:
            u, v = annotation.point_px
            if not (0 <= u < w and 0 <= v < h):
                raise InvalidAnnotationError(f"point {annotation.point_px} lies outside the {w}x{h} image")
            mask = self._from_click(image_rgb, depth_m, u, v)
        if not mask.any():
            raise EmptyMaskError(f"segmenting the {annotation.kind} annotation gave an empty mask")
        return mask

    def _from_click(self, image_rgb: np.ndarray, depth_m: np.ndarray, u: int, v: int) -> np.ndarray:
        c = self.config
        h, w = depth_m.shape
        blur = cv2.GaussianBlur(image_rgb, (5, 5), 0)
        d = depth_m.astype(np.float32)
        k = np.ones((3, 3), np.uint8)
        dmax = cv2.dilate(np.where(d > 0, d, 0).astype(np.float32), k)
        dmin = cv2.erode(np.where(d > 0, d, 1e6).astype(np.float32), k)
        barrier = (d > 0) & (dmax - dmin > c.depth_edge_rel * np.maximum(d, 1e-3))
        ff_mask = np.zeros((h + 2, w + 2), np.uint8)
        ff_mask[1:-1, 1:-1] = barrier.astype(np.uint8)
        ff_mask[1 + v, 1 + u] = 0
        diff = (c.flood_colour_diff,) * 3
        flags = 4 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (2 << 8)
        cv2.floodFill(blur, ff_mask, (u, v), (0, 0, 0), diff, diff, flags)
        region = ff_mask[1:-1, 1:-1] == 2
        region = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
        if region.sum() < 10:
            return region
        init = np.zeros((h, w), np.uint8)
        vs, us = np.nonzero(region)
        m = c.box_margin_px
        init[max(vs.min() - m, 0):vs.max() + m + 1, max(us.min() - m, 0):us.max() + m + 1] = cv2.GC_PR_BGD
        init[region] = cv2.GC_PR_FGD
        init[cv2.erode(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0] = cv2.GC_FGD
        out = self._grabcut(image_rgb, init)
        # GrabCut may only refine the flood region, not replace it
        plausible = out[v, u] and 0.5 * region.sum() <= out.sum() <= 2.0 * region.sum()
        return out if plausible else region

    def _grabcut(self, image_rgb: np.ndarray, init: np.ndarray) -> np.ndarray:
        fg = (init == cv2.GC_FGD) | (init == cv2.GC_PR_FGD)
        if fg.all() or not fg.any():
            return fg
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        gc = init.copy()
        try:
            cv2.grabCut(image_rgb, gc, None, bgd, fgd, self.config.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
        except cv2.error:  # degenerate colour statistics (e.g. one colour): keep the prior
            logger.warning("GrabCut failed; using the annotation prior as the mask")
            return fg
        out = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(out.astype(np.uint8), connectivity=4)
        if n > 2:
            overlap = np.bincount(labels[fg], minlength=n)
            overlap[0] = 0
            out = labels == int(np.argmax(overlap))
        return out
