"""The perception pipeline of one wrist camera: stereo depth -> target mask -> 6-DoF grasps.

Usage (arrays from the simulator or the real D415)::

    perception = Perception()
    mask, grasps = perception.reset(frame, Annotation.from_box((u0, v0, u1, v1)))
    mask, grasps = perception.step(next_frame)      # every frame
    tcp_in_base = grasps_to_tcp_poses(grasps[:1], next_frame.T_base_from_cam)

Masks are in the depth (IR-left) view; grasps in the IR-left camera frame (OpenCV).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from .annotation import Annotation, AnnotationSegmenter
from .camera import backproject_depth
from .errors import EmptyCloudError, EmptyMaskError, NotInitialisedError, TargetOutOfViewError
from .face_planes import FacePlaneConfig, TopEdgeConfig, far_top_edge_points
from .frame import Frame
from .grasp_detector import AntipodalGraspDetector, GraspDetectorConfig
from .grasp_group import GraspGroup
from .pointcloud import complete_depth_in_mask, drop_detached, drop_detached_depth, masked_cloud
from .protocols import Segmenter, Tracker
from .registration import registration_maps
from .silhouette import (
    SilhouetteConfig,
    height_above_support,
    inside_silhouette_solid,
    looks_opaque,
    looks_see_through,
    silhouette_height,
    solid_from_profile,
    support_height,
)
from .stereo import StereoConfig, StereoDepth
from .tracker import FlowTracker, FlowTrackerConfig

__all__ = ["PerceptionConfig", "PerceptionOutput", "Perception"]

logger = logging.getLogger(__name__)

GRAVITY_SOURCES = ("body_z", "imu")
"""Values of :attr:`PerceptionConfig.gravity_source`."""


@dataclass(frozen=True)
class PerceptionConfig:
    """Parameters of :class:`Perception`."""

    stereo: StereoConfig = field(default_factory=StereoConfig)
    """Stereo matching and filtering."""
    tracker: FlowTrackerConfig = field(default_factory=FlowTrackerConfig)
    """Default tracker parameters (ignored if a tracker instance is passed)."""
    grasp: GraspDetectorConfig = field(default_factory=GraspDetectorConfig)
    """Grasp detector parameters."""
    fuse_rgb_edges: bool = True
    """Trim stereo foreground fattening on RGB edges after registration."""
    min_cloud_points: int = 50
    """Fewer valid target points raise :class:`EmptyCloudError`."""
    mask_erode_px: int = 1
    """Mask erosion before building the target cloud (drops boundary pixels)."""
    complete_target_depth: bool = True
    """Stereo depth only: clean and complete the depth under the target mask before building the
    target cloud (:func:`~quadwbg_ms.perception.pointcloud.complete_depth_in_mask`: outliers
    against the local median dropped, masked median filter, holes filled from their rim), so the
    cloud spans the mask's RGB silhouette. The scene cloud and the tracker see the raw depth.
    Then the target cloud's parts detached from its main body are dropped
    (:func:`~quadwbg_ms.perception.pointcloud.drop_detached`)."""
    detach_before_completion: bool = True
    """Drop the masked stereo pixels detached from the target's main body before completing
    its depth (:func:`~quadwbg_ms.perception.pointcloud.drop_detached_depth`), so that holes are
    not filled from a patch matched to the support behind the target."""
    target_depth_fit: str = "plane"
    """How :func:`~quadwbg_ms.perception.pointcloud.complete_depth_in_mask` smooths and fills
    the target's depth: ``median`` or ``plane`` (the neighbourhood's least-squares plane)."""
    fill_from_faces: bool = False
    """Stereo depth with gravity known (``use_gravity``): then fill the holes next to the target's
    horizontal planar faces (a box's top face, whose far band stereo loses) from planes fitted
    over each whole face (:func:`~quadwbg_ms.perception.face_planes.fill_from_face_planes`)."""
    face_planes: FacePlaneConfig = field(default_factory=FacePlaneConfig)
    """Face detection and fill for ``fill_from_faces``."""
    far_top_edge: bool = True
    """With gravity known: add to the target cloud the far edge of its level top face, where
    the mask's outline meets the face's plane
    (:func:`~quadwbg_ms.perception.face_planes.far_top_edge_points`): stereo shortens a box's
    top towards the camera and a top-down grasp came out centred off towards it."""
    top_edge: TopEdgeConfig = field(default_factory=TopEdgeConfig)
    """Parameters of ``far_top_edge``."""
    scene_margin_m: float = 0.15
    """Scene points are gathered in the image region this far around the target."""
    see_through_fallback: bool = True
    """Stereo depth with gravity known: when the target cloud is the support seen through the
    target (a glass), grasp the solid of revolution that the mask's silhouette gives over the
    support plane instead (:mod:`~quadwbg_ms.perception.silhouette`)."""
    robust_support: bool = False
    """The see-through tests measure heights from the support's densest height near the target's
    lowest point (:func:`~quadwbg_ms.perception.silhouette.support_height` with the target's points);
    False (the default): from the median height of the scene around the target. With ``imu`` gravity it
    fixed a flat bowl on the table that the median had put 5 cm under; with ``body_z`` (then the default) it
    cost the pudding and jello boxes on the table 3 of 15 trials (session 14), so it is off (not rerun
    with ``imu``)."""
    silhouette: SilhouetteConfig = field(default_factory=SilhouetteConfig)
    """See-through test and silhouette solid."""
    level_edges_on_silhouette: bool = False
    """Let the detector's level-top-edge rule (``GraspDetectorConfig.level_edge``) act on the
    silhouette solid. Off: its top disk and its missing back half are a model, not seen faces
    (a glass sphere's solid took a top-down grasp 21 mm off its centre towards the back)."""
    detect_grasps: bool = True
    """Run the grasp detector (False: masks, depth and the target cloud only)."""
    object_id: int = 0
    """Written into the grasps' ``object_id`` column."""
    use_gravity: bool = True
    """Use gravity (see ``gravity_source``): top-down grasp candidates, the support estimate, level tops,
    the see-through tests."""
    gravity_source: str = "imu"
    """``imu`` (the default): ``Frame.gravity_base`` (the world's down also on a pitched body);
    ``body_z``: the body frame's -z (``Frame.T_base_from_cam``; exact for a level body, tilted by the
    body's pitch otherwise). On the floor the oracle's bases pitch the body up to 0.4 rad nose down; with
    ``body_z`` the detector then took closing lines tilted by as much for level ones, and a flat box's
    pads closed one above the other (session 16: Square Box on the floor 26 of 30 with ``body_z``, 29
    with ``imu``)."""

    def __post_init__(self) -> None:
        if self.gravity_source not in GRAVITY_SOURCES:
            raise ValueError(f"gravity_source must be one of {', '.join(map(repr, GRAVITY_SOURCES))}, "
                             f"got {self.gravity_source!r}")


@dataclass
class PerceptionOutput:
    """Everything one pipeline step produced."""

    mask: np.ndarray
    """Target mask in the depth view. Shape: (H, W)."""
    grasps: GraspGroup
    """Grasps in the IR-left camera frame, best first; empty = no grasp."""
    depth_m: np.ndarray
    """Stereo depth, 0 = invalid. Shape: (H, W)."""
    rgb_in_depth_view: np.ndarray
    """RGB registered to the depth view. Shape: (H, W, 3)."""
    object_points: np.ndarray
    """Target cloud used for grasping, camera frame. Shape: (N, 3)."""
    timings_ms: dict[str, float]
    """Wall time per stage: stereo, registration, tracking, grasps."""


class Perception:
    """Stereo depth, segmentation + tracking and grasp detection for the wrist D415.

    Args:
        config: Pipeline parameters.
        segmenter: First-frame segmenter; :class:`AnnotationSegmenter` by default.
        tracker: Mask tracker; :class:`FlowTracker` by default.
        detector: Grasp detector; :class:`AntipodalGraspDetector` by default.
    """

    def __init__(self, config: PerceptionConfig | None = None, segmenter: Segmenter | None = None,
                 tracker: Tracker | None = None, detector: AntipodalGraspDetector | None = None):
        self.config = config or PerceptionConfig()
        self.stereo = StereoDepth(self.config.stereo)
        self.segmenter: Segmenter = segmenter or AnnotationSegmenter()
        self.tracker: Tracker = tracker or FlowTracker(self.config.tracker)
        self.detector = detector or AntipodalGraspDetector(self.config.grasp)
        self._initialised = False
        self.last_see_through = False
        """The latest grasps came from the silhouette solid (a see-through target)."""
        self.last_output: PerceptionOutput | None = None
        """Full output of the latest ``reset`` / ``step``."""
        self._stereo_cache: tuple[Frame, np.ndarray] | None = None

    @property
    def initialised(self) -> bool:
        """A target is being tracked (``reset`` succeeded and the target was not lost since)."""
        return self._initialised

    def lose_target(self) -> None:
        """Forget the tracked target (e.g. a failed grasp moved it): :meth:`step` raises
        :class:`NotInitialisedError` until :meth:`reset` or a re-acquisition starts tracking again."""
        self._initialised = False

    def reset(self, frame: Frame, annotation: Annotation) -> tuple[np.ndarray, GraspGroup]:
        """Start on a new target from its first-frame annotation.

        Args:
            frame: First frame.
            annotation: Mask, box or click (RGB or depth view).

        Returns:
            ``(mask, grasps)`` for this frame, as :meth:`step`.

        Raises:
            InvalidFrameError, InvalidAnnotationError, EmptyMaskError, EmptyCloudError.
        """
        self._initialised = False
        timings: dict[str, float] = {}
        depth, rgb_ir, maps = self._depth_and_registration(frame, timings)
        t0 = time.perf_counter()
        ann = annotation.to_depth_view(maps, frame.rgb.shape[:2])
        mask = self.segmenter.segment(rgb_ir, depth, ann)
        if not mask.any():
            raise EmptyMaskError("the segmenter returned an empty mask")
        self.tracker.init(rgb_ir, depth, mask)
        timings["tracking"] = 1e3 * (time.perf_counter() - t0)
        self._initialised = True
        return self._finish(frame, mask, depth, rgb_ir, timings)

    def reacquire(self, frame: Frame, points_cam: np.ndarray, min_pixels: int = 30) -> tuple[np.ndarray, GraspGroup]:
        """Restart tracking where the target is expected after the tracker lost it.

        The convex hull of 3-D target points, given in this frame's IR-left camera frame (e.g. the
        last tracked cloud moved by the camera motion the robot's kinematics report), is projected
        into the depth view and used as the annotation of a :meth:`reset`.

        Args:
            frame: the current frame.
            points_cam: expected target points, IR-left camera frame (OpenCV). Shape: (N, 3).
            min_pixels: smallest projected area accepted.

        Raises:
            TargetOutOfViewError: the points project outside the image or onto fewer pixels.
            And what :meth:`reset` raises.
        """
        import cv2

        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        pts = pts[pts[:, 2] > 0.05]
        h, w = frame.ir_left.shape[:2]
        if len(pts) < 3:
            raise TargetOutOfViewError("the expected target is behind the camera")
        uv = (frame.K_ir @ (pts / pts[:, 2:3]).T).T[:, :2]
        uv = uv[(uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)]
        mask = np.zeros((h, w), np.uint8)
        if len(uv) >= 3:
            cv2.fillConvexPoly(mask, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
        if int(mask.sum()) < min_pixels:
            raise TargetOutOfViewError(f"the expected target covers {int(mask.sum())} px in view (< {min_pixels})")
        return self.reset(frame, Annotation.from_mask(mask.astype(bool), view="depth"))

    def reacquire_in_region(self, frame: Frame, region: np.ndarray,
                            accept: Callable[[np.ndarray], np.ndarray], min_pixels: int = 8,
                            max_outside_region: float = 0.2, min_kept: float = 0.7) -> np.ndarray | None:
        """Restart tracking on the pixels of a candidate image region whose stereo points pass a rule.

        The caller knows roughly where a lost target stands (e.g. a cylinder around its first cloud in
        the world) and gives that as ``region`` (the image area it covers) and ``accept`` (which
        back-projected points lie inside it). The accepted pixels miss the target's depth holes and its
        bottom, so GrabCut in their box grown by half its size completes them; the grown mask is kept
        when at most ``max_outside_region`` of it lies outside ``region`` and it keeps ``min_kept`` of
        the accepted pixels, else the accepted pixels themselves start the tracker. Masks only (no grasp
        detection); the frame's stereo match is computed once and reused by the restart.

        Args:
            frame: the current frame.
            region: where the target may be in the depth view. Shape: (H, W) bool.
            accept: rule on stereo points of the region (IR-left camera frame). Shape: (N, 3) -> (N,) bool.
            min_pixels: fewest accepted pixels for a restart.
            max_outside_region: share of the grown mask allowed outside ``region``.
            min_kept: share of the accepted pixels the grown mask must keep.

        Returns:
            The new mask (depth view), or None when fewer than ``min_pixels`` pixels passed (nothing is
            restarted; e.g. a transparent target without depth: the caller may fall back to
            :meth:`reacquire`).

        Raises:
            TargetOutOfViewError: ``region`` is empty (checked before the stereo match).
        """
        import cv2

        from .errors import PerceptionError

        region = np.asarray(region, dtype=bool)
        if not region.any():
            raise TargetOutOfViewError("the expected target is out of view")
        depth = self._stereo_depth(frame)
        valid = region & np.isfinite(depth) & (depth > 0)
        vs, us = np.nonzero(valid)
        inside = np.asarray(accept(backproject_depth(depth, frame.K_ir, valid)), dtype=bool)
        mask = np.zeros(region.shape, np.uint8)
        mask[vs[inside], us[inside]] = 1
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
        if int(mask.sum()) < min_pixels:
            return None
        h, w = mask.shape
        vs, us = np.nonzero(mask)
        pu, pv = max(2, (us.max() - us.min()) // 2), max(2, (vs.max() - vs.min()) // 2)
        box = (max(us.min() - pu, 0), max(vs.min() - pv, 0), min(us.max() + pu, w - 1), min(vs.max() + pv, h - 1))
        config, self.config = self.config, replace(self.config, detect_grasps=False)
        try:
            try:
                grown, _ = self.reset(frame, Annotation.from_box(box, view="depth"))
                grown = grown.astype(bool)
                ok = ((grown & ~region).sum() <= max_outside_region * grown.sum()
                      and (grown & mask).sum() >= min_kept * mask.sum())
            except PerceptionError:
                ok = False
            if not ok:
                grown, _ = self.reset(frame, Annotation.from_mask(mask, view="depth"))
        finally:
            self.config = config
        return grown

    def step(self, frame: Frame) -> tuple[np.ndarray, GraspGroup]:
        """Track the target into a new frame and detect grasps on it.

        Returns:
            mask: Target mask in the depth view. Shape: (H, W).
            grasps: Grasps in the IR-left camera frame, best first; empty if none is
                collision-free and good enough ("no grasp").

        Raises:
            NotInitialisedError: Before :meth:`reset`.
            TargetOutOfViewError: The target left the image; call :meth:`reset` again.
            EmptyCloudError: The target is visible but (almost) without valid depth,
                e.g. transparent; the tracker keeps its state, later steps may succeed.
            InvalidFrameError: Malformed frame.
        """
        out = self.process(frame)
        return out.mask, out.grasps

    def process(self, frame: Frame) -> PerceptionOutput:
        """Like :meth:`step` but returns every intermediate (see :class:`PerceptionOutput`)."""
        if not self._initialised:
            raise NotInitialisedError("Perception.step called before reset")
        timings: dict[str, float] = {}
        depth, rgb_ir, _ = self._depth_and_registration(frame, timings)
        t0 = time.perf_counter()
        try:
            mask = self.tracker.track(rgb_ir, depth)
        except TargetOutOfViewError:
            self._initialised = False
            raise
        timings["tracking"] = 1e3 * (time.perf_counter() - t0)
        self._finish(frame, mask, depth, rgb_ir, timings)
        return self.last_output

    def _depth_and_registration(self, frame: Frame, timings: dict[str, float]):
        frame.validate()
        t0 = time.perf_counter()
        depth = self._stereo_depth(frame)
        t1 = time.perf_counter()
        maps = registration_maps(depth, frame.K_ir, frame.K_rgb, frame.T_rgb_from_irleft)
        rgb_ir = maps.warp_image(frame.rgb)
        if self.config.fuse_rgb_edges and frame.depth_m is None:
            depth = self.stereo.apply_rgb_edges(depth, rgb_ir)
        t2 = time.perf_counter()
        timings["stereo"] = 1e3 * (t1 - t0)
        timings["registration"] = 1e3 * (t2 - t1)
        return depth, rgb_ir, maps

    def _stereo_depth(self, frame: Frame) -> np.ndarray:
        """The frame's depth (its own, else the stereo match), computed once per frame object."""
        if frame.depth_m is not None:
            return np.asarray(frame.depth_m, dtype=np.float32)
        if self._stereo_cache is not None and self._stereo_cache[0] is frame:
            return self._stereo_cache[1]
        depth = self.stereo.compute(frame.ir_left, frame.ir_right, frame.K_ir, frame.baseline_m).depth_m
        self._stereo_cache = (frame, depth)
        return depth

    def _finish(self, frame: Frame, mask: np.ndarray, depth: np.ndarray, rgb_ir: np.ndarray,
                timings: dict[str, float]) -> tuple[np.ndarray, GraspGroup]:
        c = self.config
        grasps = GraspGroup()
        obj = np.zeros((0, 3))
        self.last_see_through = False
        t0 = time.perf_counter()
        target_depth = depth
        up = -self._down(frame)
        if c.complete_target_depth and frame.depth_m is None:
            target_depth = drop_detached_depth(depth, frame.K_ir, mask) if c.detach_before_completion else depth
            faces = c.face_planes if c.fill_from_faces and c.use_gravity else None
            target_depth = complete_depth_in_mask(target_depth, mask, fit=c.target_depth_fit, faces=faces,
                                                  K=frame.K_ir, up=up)
        if not c.detect_grasps:  # the target cloud still comes out, however sparse (its centroid steers the arm)
            try:
                obj = masked_cloud(target_depth, frame.K_ir, mask, 3, c.mask_erode_px)
            except EmptyCloudError:
                pass
        else:
            stereo = frame.depth_m is None
            down = self._down(frame) if c.use_gravity else None
            fallback = c.see_through_fallback and stereo and down is not None
            try:
                obj = masked_cloud(target_depth, frame.K_ir, mask, c.min_cloud_points, c.mask_erode_px)
            except EmptyCloudError:
                if not fallback:
                    raise
                obj = np.zeros((0, 3))  # a transparent target may have (almost) no depth of its own
            if c.complete_target_depth and stereo:
                obj = drop_detached(obj)
            if c.far_top_edge and down is not None and len(obj):
                edge = far_top_edge_points(obj, mask, frame.K_ir, -down, c.top_edge)
                obj = np.concatenate([obj, edge]) if len(edge) else obj
            scene = backproject_depth(depth, frame.K_ir, self._scene_region(mask, obj, frame.K_ir, depth))
            if fallback:
                valid_share = float(np.mean(depth[mask] > 0)) if mask.any() else 0.0
                obj = self._see_through(obj, scene, mask, frame.K_ir, -down, valid_share)
            if len(obj) < c.min_cloud_points:
                raise EmptyCloudError(f"only {len(obj)} target points (need {c.min_cloud_points}); "
                                      "the target may be transparent, specular or too close")
            detector = self.detector
            if self.last_see_through and not c.level_edges_on_silhouette \
                    and isinstance(detector, AntipodalGraspDetector):
                edge = replace(detector.config.level_edge, prior=0.0, skip_mirror=False)
                detector = AntipodalGraspDetector(replace(detector.config, level_edge=edge))
            grasps = detector.detect(obj, scene, np.zeros(3), c.object_id, down=down)
            if len(grasps) == 0:
                logger.info("no collision-free grasp on the target in this frame")
        timings["grasps"] = 1e3 * (time.perf_counter() - t0)
        self.last_output = PerceptionOutput(mask, grasps, depth, rgb_ir, obj, timings)
        return mask, grasps

    def _down(self, frame: Frame) -> np.ndarray:
        """Gravity's direction in the depth camera frame (see :attr:`PerceptionConfig.gravity_source`)."""
        if self.config.gravity_source == "imu":
            return frame.down_cam
        return frame.T_base_from_cam[:3, :3].T @ np.array([0.0, 0.0, -1.0])

    def _see_through(self, obj: np.ndarray, scene: np.ndarray, mask: np.ndarray, K: np.ndarray,
                     up: np.ndarray, valid_share: float = 0.0) -> np.ndarray:
        """The target cloud without the support seen through the target (see
        :mod:`~quadwbg_ms.perception.silhouette`): the silhouette solid when the cloud is (almost)
        all support, the cloud without its points on the support when they are most of it (a
        partly see-through target), else ``obj`` unchanged; unchanged too when the target looks
        opaque (``valid_share``: the share of the mask's pixels with raw stereo depth, see
        :func:`~quadwbg_ms.perception.silhouette.looks_opaque`)."""
        sc = self.config.silhouette
        h_support = support_height(scene, up, obj if self.config.robust_support else None)
        if h_support is None or looks_opaque(obj, valid_share, up, h_support, sc):
            return obj
        profile = silhouette_height(mask, K, up, h_support, sc)
        if profile is not None and looks_see_through(obj, profile["top"], up, h_support, sc):
            solid = solid_from_profile(profile, sc)
            if len(solid) >= self.config.min_cloud_points:
                logger.info("the target looks see-through: grasping its silhouette solid (%d points)", len(solid))
                self.last_see_through = True
                return solid
        on_support = height_above_support(obj, up, h_support) < sc.support_band_m
        if len(obj) == 0 or on_support.mean() < sc.min_on_support:
            return obj
        rest = obj[~on_support]
        if profile is not None and len(rest) and inside_silhouette_solid(rest, profile, sc).mean() < sc.min_consistent:
            solid = solid_from_profile(profile, sc)
            if len(solid) >= self.config.min_cloud_points:
                logger.info("the target looks see-through (stereo points outside its silhouette solid)")
                self.last_see_through = True
                return solid
        return rest if len(rest) >= self.config.min_cloud_points else obj

    def _scene_region(self, mask: np.ndarray, obj: np.ndarray, K: np.ndarray,
                      depth: np.ndarray | None = None) -> np.ndarray:
        """Non-target pixels in the mask's box grown by ``scene_margin_m`` at the target depth
        (the target cloud's median depth; without target points, the median valid depth in the
        mask's box)."""
        h, w = mask.shape
        vs, us = np.nonzero(mask)
        if len(obj):
            z = float(np.median(obj[:, 2]))
        else:
            box = depth[vs.min():vs.max() + 1, us.min():us.max() + 1] if depth is not None else np.zeros(0)
            z = float(np.median(box[box > 0])) if np.any(box > 0) else 0.5
        pad = int(np.ceil(K[0, 0] * self.config.scene_margin_m / max(z, 1e-3)))
        region = np.zeros_like(mask, dtype=bool)
        v0, v1 = max(vs.min() - pad, 0), min(vs.max() + pad + 1, h)
        u0, u1 = max(us.min() - pad, 0), min(us.max() + pad + 1, w)
        region[v0:v1, u0:u1] = True
        return region & ~mask
