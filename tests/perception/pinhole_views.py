"""Single-view point sets for the detector tests: what a pinhole camera at ``eye`` sees."""

from __future__ import annotations

import numpy as np


def visible_points(points: np.ndarray, eye: np.ndarray, pixel_rad: float = 0.003) -> np.ndarray:
    """Indices of the points nearest to ``eye`` along each ray bin (a pinhole z-buffer)."""
    rel = points - eye
    dist = np.linalg.norm(rel, axis=1)
    forward = -eye / np.linalg.norm(eye)  # the camera looks at the origin
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    u = np.round((rel @ right) / (rel @ forward) / pixel_rad).astype(int)
    v = np.round((rel @ up) / (rel @ forward) / pixel_rad).astype(int)
    key = u * 100003 + v
    order = np.lexsort((dist, key))
    first = np.ones(len(order), bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return order[first]
