"""Diagnosis log of the planner pick-up: one entry per perceived frame (``PickupPlannerConfig.trace``).

The ground truth (true mask, object centre) is read here for the log only, never given to the
perception or the planner.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["trace_entry", "write_trace_frame"]


def trace_entry(frame, true_mask: np.ndarray, mask: np.ndarray | None, world_from_cam: np.ndarray,
                object_centre: np.ndarray, target_centre: np.ndarray | None, status: str, step: int, sub: int,
                command, base_xyz) -> dict:
    """Tracker status, mask area, IoU with and pixels of the true mask, whether the object's centre
    projects into the image, camera-to-object distance, look-at errors, command and body position."""
    from quadwbg_ms.perception import mask_iou

    mask = np.zeros_like(true_mask) if mask is None else mask.astype(bool)
    rel = np.linalg.inv(world_from_cam) @ np.append(object_centre, 1.0)
    axis = world_from_cam[:3, 2]

    def angle_to(point) -> float:
        d = np.asarray(point, dtype=np.float64) - world_from_cam[:3, 3]
        return float(np.arccos(np.clip(axis @ d / max(np.linalg.norm(d), 1e-9), -1.0, 1.0)))

    h, w = true_mask.shape
    uv = (frame.K_ir @ (rel[:3] / max(rel[2], 1e-6)))[:2] if rel[2] > 0 else np.array([-1.0, -1.0])
    entry = dict(step=step, sub=sub, status=status, mask_px=int(mask.sum()), true_px=int(true_mask.sum()),
                 iou=round(float(mask_iou(mask, true_mask)), 3) if true_mask.any() or mask.any() else 0.0,
                 centre_in_image=bool(rel[2] > 0 and 0 <= uv[0] < w and 0 <= uv[1] < h),
                 centre_uv=[round(float(x), 1) for x in uv],
                 cam_to_object_m=round(float(np.linalg.norm(rel[:3])), 3),
                 look_err_true_rad=round(angle_to(object_centre), 3),
                 command=[round(float(x), 3) for x in command], base_xyz=[round(float(x), 3) for x in base_xyz])
    if target_centre is not None:
        entry["look_err_cmd_rad"] = round(angle_to(target_centre), 3)
        entry["target_err_m"] = round(float(np.linalg.norm(target_centre - object_centre)), 3)
    if mask.any() and true_mask.any():
        vs, us = np.nonzero(mask)
        vt, ut = np.nonzero(true_mask)
        entry["mask_centroid_err_px"] = round(float(np.hypot(us.mean() - ut.mean(), vs.mean() - vt.mean())), 1)
        entry["mask_outside_true_px"] = int((mask & ~true_mask).sum())
    return entry


def write_trace_frame(path: Path, frame, true_mask: np.ndarray, mask: np.ndarray | None, true_mask_rgb: np.ndarray,
                      label: str) -> None:
    """Left: IR-left, true mask blue, tracked mask green; right: the raw RGB with its own true mask blue."""
    import cv2

    def tint(img, m, colour):
        img[m] = (0.5 * img[m] + colour).astype(np.uint8)
        return img

    mask = np.zeros_like(true_mask) if mask is None else mask.astype(bool)
    ir = tint(tint(np.repeat(frame.ir_left[..., None], 3, -1), true_mask, [0, 0, 127]), mask, [0, 127, 0])
    raw = tint(frame.rgb.copy(), true_mask_rgb, [0, 0, 127])
    rgb = np.hstack([ir, cv2.resize(raw, ir.shape[1::-1])])
    cv2.putText(rgb, label[:64], (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgb[..., ::-1])
