"""Candidate handling of ``quadwbg eval pickup --planner oracle``: ranking the detected grasps, the
target's box-centre estimate from above, and the deeper copies of top-down grasps."""

from __future__ import annotations

import math

import numpy as np
import torch


def rank_candidates(grasps_world: torch.Tensor, reach: torch.Tensor, centre: torch.Tensor | None,
                    threshold: float, near_centre_m: float):
    """Candidates re-ordered for the planner: TCP within ``near_centre_m`` of the target's centre
    estimate before farther (the task wants the TCP within 0.1 m of the object's centre while
    lifted), and within each, RM-reachable (``reach >= threshold``) before not; the given (detector)
    order within a near group, closest first within a far group.

    Shape: (K, 4, 4), (K,), (3,) -> ordered poses (K, 4, 4), reachable flags (K,), reachabilities (K,).
    """
    ok = reach >= threshold
    dist = torch.zeros_like(reach) if centre is None else \
        torch.linalg.norm(grasps_world[:, :3, 3] - centre.to(grasps_world), dim=-1)
    near = dist <= near_centre_m
    # groups (near, reachable) first; the far groups by distance to the centre (closest first)
    key = 10.0 * (2 * (~near).long() + (~ok).long()).to(reach) + torch.where(near, 0.0, dist.clamp(max=9.0))
    order = torch.sort(key, stable=True).indices
    return grasps_world[order], ok[order], reach[order]

def box_centre_xy(points: torch.Tensor) -> torch.Tensor:
    """Middle of the smallest rectangle around the points seen from above (world xy). Shape: (N, 3) -> (2,)."""
    from quadwbg_ms.perception.pointcloud import min_area_rectangle_axes

    pts = points.detach().cpu().numpy()
    axes = torch.as_tensor(min_area_rectangle_axes(pts, np.array([0.0, 0.0, 1.0]))[:, :2], dtype=points.dtype)
    proj = points[:, :2] @ axes.T  # (N, 2) along the rectangle's edges
    mid = 0.5 * (proj.min(0).values + proj.max(0).values)
    return mid @ axes  # the edge directions are orthonormal in the plane


def with_deeper_copies(candidates: torch.Tensor, centre: torch.Tensor, push_in_m: tuple[float, ...]) -> torch.Tensor:
    """The candidates with, just before each top-down one (approach within 45 deg of straight down), its
    copies moved ``push_in_m`` further along the approach, those whose TCP stays at or above the centre
    estimate ``centre``. Shape: (K, 4, 4), (3,) -> (K', 4, 4)."""
    from quadwbg_ms.control.manipulation.planning import offset_along_approach

    top_down = candidates[:, 2, 0] < -math.sqrt(0.5)
    rows = []
    for i in range(len(candidates)):
        for d in push_in_m if bool(top_down[i]) else ():
            deeper = offset_along_approach(candidates[i:i + 1], d)
            if float(deeper[0, 2, 3]) >= float(centre[2]):
                rows.append(deeper)
        rows.append(candidates[i:i + 1])
    return torch.cat(rows) if rows else candidates
