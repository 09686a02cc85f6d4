"""Object-frame grasp labels per object instance, made by the geometric grasp detector.

These are **detector-made labels, not ground truth**: :class:`AntipodalGraspDetector` runs on
dense points sampled from the instance's visual mesh, once per virtual viewpoint (the points
whose normals face that viewpoint stand in for what a camera there would see), with a floor
disk at z = 0 (the object frame's resting plane) as the scene; the grasps of all views are
merged and NMS-filtered. Nothing here executes a grasp to check it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadwbg_ms.dataset.manifest import TEMP_SUFFIX
from quadwbg_ms.perception import AntipodalGraspDetector, GraspGroup

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GraspLabelConfig:
    """How the object-frame labels are made."""

    surface_points: int = 6000
    """Points sampled (evenly) on the visual mesh."""
    azimuths: int = 8
    """Virtual viewpoints around the object per elevation."""
    elevations_rad: tuple[float, ...] = (0.35, 0.9)
    """Elevations of the viewpoints above the resting plane."""
    view_distance_m: float = 0.6
    """Distance of the viewpoints from the object's bounding-box centre."""
    floor_radius_m: float = 0.3
    """Radius of the floor disk used as scene points."""
    floor_spacing_m: float = 0.01
    """Grid spacing of the floor disk."""
    nms_translation_m: float = 0.02
    """NMS of the merged grasps: translation threshold."""
    nms_rotation_rad: float = float(np.deg2rad(30.0))
    """NMS of the merged grasps: rotation threshold."""
    max_grasps: int = 64
    """Labels kept per instance (best first)."""
    seed: int = 0
    """Seed of the surface sampling."""


def _floor_points(cfg: GraspLabelConfig) -> np.ndarray:
    r = np.arange(-cfg.floor_radius_m, cfg.floor_radius_m + 1e-9, cfg.floor_spacing_m)
    x, y = np.meshgrid(r, r)
    keep = x * x + y * y <= cfg.floor_radius_m ** 2
    return np.stack([x[keep], y[keep], np.full(keep.sum(), -0.002)], axis=1)


def make_object_grasp_labels(mesh_path: Path, cfg: GraspLabelConfig | None = None) -> GraspGroup:
    """Grasp labels of one mesh in its own frame (metres; z = 0 is the resting plane).

    Args:
        mesh_path: The instance's ``visual.obj`` (or any mesh trimesh reads).
        cfg: Sampling, viewpoints and NMS.

    Returns:
        Up to ``cfg.max_grasps`` grasps, best first, graspnetAPI layout (N, 17), object frame.
    """
    import trimesh

    cfg = cfg or GraspLabelConfig()
    mesh = trimesh.load(str(mesh_path), force="mesh")
    points, faces = trimesh.sample.sample_surface_even(mesh, cfg.surface_points, seed=cfg.seed)
    normals = mesh.face_normals[faces]
    centre = mesh.bounds.mean(axis=0)
    floor = _floor_points(cfg)
    detector = AntipodalGraspDetector()
    groups = []
    for elevation in cfg.elevations_rad:
        for azimuth in np.linspace(0.0, 2 * np.pi, cfg.azimuths, endpoint=False):
            direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                  np.sin(elevation)])
            viewpoint = centre + cfg.view_distance_m * direction
            seen = np.einsum("ij,ij->i", normals, viewpoint - points) > 0
            if seen.sum() < 20:
                continue
            groups.append(detector.detect(points[seen], scene_points=floor, viewpoint=viewpoint))
    merged = GraspGroup.concatenate(groups)
    if len(merged) == 0:
        logger.warning("no grasp labels for %s", mesh_path)
        return merged
    return merged.nms(cfg.nms_translation_m, cfg.nms_rotation_rad)[: cfg.max_grasps]


def cached_object_grasp_labels(instance: str, mesh_path: Path, cache_path: Path,
                               cfg: GraspLabelConfig | None = None) -> GraspGroup:
    """Labels of ``instance`` from ``cache_path`` (an ``.npy``), computed and saved if absent.

    The file is written under a temporary name and renamed, so a cache file is always complete.
    """
    cache_path = Path(cache_path)
    if cache_path.exists():
        return GraspGroup.from_npy(cache_path)
    logger.info("making grasp labels for %s", instance)
    grasps = make_object_grasp_labels(mesh_path, cfg)
    cache_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache_path.with_name(cache_path.name + TEMP_SUFFIX)
    with tmp.open("wb") as f:
        np.save(f, grasps.grasp_group_array)
    tmp.replace(cache_path)
    return grasps


def labels_in_camera(object_labels: GraspGroup, T_cam_from_object: np.ndarray, object_id: int) -> GraspGroup:
    """Object-frame labels moved into a camera frame, with the object's segmentation id.

    Args:
        object_labels: Labels in the object frame. Shape: (N, 17).
        T_cam_from_object: Object pose in the camera frame. Shape: (4, 4).
        object_id: Written into the ``object_id`` column.
    """
    out = object_labels.transform(T_cam_from_object)
    out.grasp_group_array[:, 16] = object_id
    return out


__all__ = ["GraspLabelConfig", "cached_object_grasp_labels", "labels_in_camera", "make_object_grasp_labels"]
