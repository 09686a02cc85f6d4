"""Candidate handling of ``quadwbg eval pickup --planner oracle``: ranking the detected grasps, the
target's box-centre estimate from above, and the deeper copies of top-down grasps."""

from __future__ import annotations

import math

import numpy as np
import torch


def closing_lever_m(grasps_world: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Lever of the target's weight about each grasp's closing line (m): the horizontal distance from the
    centre to that line, times the horizontal part of the closing axis (gravity's torque about the line
    per newton). A rim grasp closing along the radius has none; one closing across it lets the held bowl
    turn about the pads. Shape: (K, 4, 4), (3,) -> (K,)."""
    rel = centre.to(grasps_world)[None, :2] - grasps_world[:, :2, 3]  # centre (3,) or (2,)
    y = grasps_world[:, :2, 1]
    return (rel[:, 0] * y[:, 1] - rel[:, 1] * y[:, 0]).abs()


def ring_centre_xy(points: torch.Tensor, band_m: float = 0.01, max_rms_m: float = 0.004,
                   min_points: int = 20) -> torch.Tensor | None:
    """Centre (world xy) of a circle fitted (least squares, Kasa) to the seen points within ``band_m`` of
    the highest one, when they lie on a ring (rms distance to the circle at most ``max_rms_m``): the rim of
    a bowl or a cup, whose seen points (near lip, far inner wall) crowd one side of the box seen from
    above; None for a filled top (a box, a can) or too few points. Shape: (N, 3) -> (2,) or None."""
    top = points[points[:, 2] >= points[:, 2].max() - band_m]
    if len(top) < min_points:
        return None
    xy = top[:, :2].to(torch.float64)
    a = torch.cat([2 * xy, torch.ones(len(xy), 1, dtype=xy.dtype)], 1)
    sol = torch.linalg.lstsq(a, (xy ** 2).sum(-1, keepdim=True)).solution[:, 0]
    centre, radius2 = sol[:2], sol[2] + (sol[:2] ** 2).sum()
    if float(radius2) <= 0:
        return None
    rms = ((torch.linalg.norm(xy - centre, dim=-1) - radius2.sqrt()) ** 2).mean().sqrt()
    return centre.to(points.dtype) if float(rms) <= max_rms_m else None


def rank_candidates(grasps_world: torch.Tensor, reach: torch.Tensor, centre: torch.Tensor | None,
                    threshold: float, near_centre_m: float, far_max_lever_m: float = float("inf"),
                    lever_centre: torch.Tensor | None = None, level_max_rad: float | None = None):
    """Candidates re-ordered for the planner: TCP within ``near_centre_m`` of the target's centre
    estimate before farther (the task wants the TCP within 0.1 m of the object's centre while
    lifted), and within each, RM-reachable (``reach >= threshold``) before not; the given (detector)
    order within a near group, those whose closing axis is within ``level_max_rad`` of horizontal
    first where it is given (pads pressing on faces tilted like the closing line let a heavy object
    turn out of them); within a far group, those whose weight's lever about the closing line
    (:func:`closing_lever_m`, about ``lever_centre`` where given, e.g. :func:`ring_centre_xy`, else
    ``centre``) is at most ``far_max_lever_m`` first, each part closest first.

    Shape: (K, 4, 4), (K,), (3,) -> ordered poses (K, 4, 4), reachable flags (K,), reachabilities (K,).
    """
    ok = reach >= threshold
    dist = torch.zeros_like(reach) if centre is None else \
        torch.linalg.norm(grasps_world[:, :3, 3] - centre.to(grasps_world), dim=-1)
    near = dist <= near_centre_m
    levered = torch.zeros_like(near) if centre is None else \
        ~near & (closing_lever_m(grasps_world, centre if lever_centre is None else lever_centre) > far_max_lever_m)
    # groups (near, reachable) first; the far groups by lever, then distance to the centre (closest first)
    tilted = torch.zeros_like(near) if level_max_rad is None else ~closing_is_level(grasps_world, level_max_rad)
    key = 10.0 * (2 * (~near).long() + (~ok).long()).to(reach) + 5.0 * levered.to(reach) + \
        torch.where(near, tilted.to(reach), dist.clamp(max=4.0))
    order = torch.sort(key, stable=True).indices
    return grasps_world[order], ok[order], reach[order]


def level_first(grasps_world: torch.Tensor, centre: torch.Tensor, near_centre_m: float, level_max_rad: float
                ) -> torch.Tensor:
    """The grasps with those near the centre estimate (TCP within ``near_centre_m``) whose closing axis is
    within ``level_max_rad`` of horizontal moved to the front, the order kept within both parts: the
    planner executes the first feasible one, and a level copy (backed off, or leaning about its level
    closing axis) then goes before an unmoved grasp closing diagonally across a box's top edge.
    Shape: (K, 4, 4), (3,) -> (K, 4, 4)."""
    near = torch.linalg.norm(grasps_world[:, :3, 3] - centre.to(grasps_world), dim=-1) <= near_centre_m
    level = closing_is_level(grasps_world, level_max_rad)
    return grasps_world[torch.sort((~(near & level)).long(), stable=True).indices]


def closing_is_level(grasps_world: torch.Tensor, level_max_rad: float) -> torch.Tensor:
    """Whether each grasp's closing axis (y) is within ``level_max_rad`` of horizontal. Shape: (K, 4, 4) -> (K,)."""
    return grasps_world[:, 2, 1].abs() <= math.sin(level_max_rad)


def source_widths(candidates: torch.Tensor, sources: torch.Tensor, widths: torch.Tensor, tol_m: float = 2e-3,
                  min_cos: float = 0.999) -> torch.Tensor:
    """The width of the detection each candidate derives from: the first source whose closing axis (y) is the
    candidate's (|cos| >= ``min_cos``) and whose approach line (through its TCP along its x) passes within
    ``tol_m`` of the candidate's TCP. The copies made here keep both: deeper, backed-off and palm-cleared
    ones move along the approach, the tilted ones turn about the closing axis through the TCP. NaN where no
    source matches. Shape: (K, 4, 4), (S, 4, 4), (S,) -> (K,)."""
    out = torch.full((len(candidates),), float("nan"), dtype=widths.dtype)
    if len(candidates) == 0 or len(sources) == 0:
        return out
    cos = (candidates[:, None, :3, 1] * sources[None, :, :3, 1]).sum(-1).abs()  # (K, S)
    rel = candidates[:, None, :3, 3] - sources[None, :, :3, 3]
    along = (rel * sources[None, :, :3, 0]).sum(-1, keepdim=True)
    off = torch.linalg.norm(rel - along * sources[None, :, :3, 0], dim=-1)
    match = (cos >= min_cos) & (off <= tol_m)
    first = match.to(torch.long).argmax(-1)
    hit = match.any(-1)
    out[hit] = widths[first[hit]]
    return out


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


def palm_clearance_backoff(candidates: torch.Tensor, cloud_world: torch.Tensor, margin_m: float = 0.01,
                           max_backoff_m: float = 0.03, finger_margin_m: float = 0.0) -> torch.Tensor:
    """How far each candidate must be backed off along its approach so that no seen target point lies
    within ``margin_m`` of the gripper's palm (the simulated 2F-85 body: 9 x 9 x 3.5 cm, its front face
    4 cm behind the TCP; the detector's finger model is 3.8 cm long, so it lets the palm reach a cup's or a
    bowl's rim) nor within ``finger_margin_m`` ahead of an open finger's tip (a bowl's inside bottom under
    the inner finger of a rim grasp stopped the hand 2 cm short); inf where more than ``max_backoff_m``
    would be needed. Shape: (K, 4, 4), (N, 3) -> (K,)."""
    from quadwbg_ms.robot import spec

    g = spec.GRIPPER
    front = g.body_size_m[0] - g.tcp_x_m  # palm front face along the approach, from the TCP (< 0)
    rel = (cloud_world[None, :, :] - candidates[:, None, :3, 3]) @ candidates[:, :3, :3]  # (K, N, 3) gripper frame
    x, y, z = rel.unbind(-1)
    palm = (x > -g.tcp_x_m) & (x < front + margin_m) & (y.abs() < g.body_size_m[1] / 2 + margin_m) & \
        (z.abs() < g.body_size_m[2] / 2 + margin_m)
    need = torch.where(palm, front + margin_m - x, torch.zeros_like(x))
    if finger_margin_m > 0:
        tip = g.fingertip_beyond_tcp_m
        inner = g.max_opening_m / 2
        finger = (x > tip - g.finger_size_m[0]) & (x < tip + finger_margin_m) & (y.abs() > inner) & \
            (y.abs() < inner + g.finger_size_m[1]) & (z.abs() < g.finger_size_m[2] / 2)
        need = torch.maximum(need, torch.where(finger, tip + finger_margin_m - x, torch.zeros_like(x)))
    need = need.amax(-1) if rel.shape[1] else torch.zeros(len(candidates), dtype=candidates.dtype)
    return torch.where(need > max_backoff_m, torch.full_like(need, float("inf")), need)


def points_between_pads(candidates: torch.Tensor, cloud_world: torch.Tensor) -> torch.Tensor:
    """Seen target points between the open pads of each candidate: along the approach over the pads' length
    (from their tips back), across the full opening, within the pads' width. Shape: (K, 4, 4), (N, 3) -> (K,)"""
    from quadwbg_ms.robot import spec

    g = spec.GRIPPER
    tip = g.fingertip_beyond_tcp_m
    rel = (cloud_world[None, :, :] - candidates[:, None, :3, 3]) @ candidates[:, :3, :3]
    x, y, z = rel.unbind(-1)
    inside = (x > tip - g.finger_size_m[0]) & (x < tip) & (y.abs() < g.max_opening_m / 2) & \
        (z.abs() < g.finger_size_m[2] / 2)
    return inside.sum(-1)


def with_palm_clearance(candidates: torch.Tensor, cloud_world: torch.Tensor | None, margin_m: float,
                        max_backoff_m: float, finger_margin_m: float = 0.0, min_held_share: float = 0.0
                        ) -> torch.Tensor:
    """The candidates with the palm kept clear of the seen target points (:func:`palm_clearance_backoff`):
    each backed off as far as needed; those needing more than ``max_backoff_m``, and those whose pads keep
    less than ``min_held_share`` of the seen points they had between them (:func:`points_between_pads`: backed
    off a handle's corner, the pads close on its edge or on nothing), unmoved at the end (in their order).
    Shape: (K, 4, 4), (N, 3) -> (K, 4, 4)."""
    from quadwbg_ms.control.manipulation.planning import offset_along_approach

    if cloud_world is None or len(cloud_world) == 0 or len(candidates) == 0:
        return candidates
    cloud = cloud_world.to(candidates)
    need = palm_clearance_backoff(candidates, cloud, margin_m, max_backoff_m, finger_margin_m)
    ok = torch.isfinite(need)
    moved = offset_along_approach(candidates, -torch.where(ok, need, torch.zeros_like(need)))
    ok &= keeps_target(moved, candidates, cloud, min_held_share)
    return torch.cat([moved[ok], candidates[~ok]])


def keeps_target(moved: torch.Tensor, original: torch.Tensor, cloud_world: torch.Tensor | None,
                 min_held_share: float) -> torch.Tensor:
    """Whether each moved copy of a candidate keeps at least ``min_held_share`` of the seen target points its
    original had between the open pads (:func:`points_between_pads`); all True without a cloud or with the
    share 0. Shape: (K, 4, 4), (K, 4, 4), (N, 3) -> (K,)"""
    if cloud_world is None or len(cloud_world) == 0 or min_held_share <= 0:
        return torch.ones(len(moved), dtype=torch.bool)
    cloud = cloud_world.to(moved)
    return points_between_pads(moved, cloud) >= min_held_share * points_between_pads(original, cloud)


def tilted_copies(candidates: torch.Tensor, tilts_rad: tuple[float, ...]) -> torch.Tensor:
    """Copies of the top-down candidates (approach within 45 deg of straight down) turned about their own
    closing axis (y) through the TCP by each of ``tilts_rad``: both fingers stay at the same height and the
    pads on the same faces, the approach leans over. A straight-down grasp on the 0.75 m table is out of the
    Z1's reach from a standing body (its pre-grasp 10 cm above and the lift); leaning 0.5-0.7 rad it is not.
    Shape: (K, 4, 4) -> (K', 4, 4), candidate-major (all tilts of the first, then of the second...)."""
    from quadwbg_ms.reach.so3 import rot_y

    top_down = candidates[:, 2, 0] < -math.sqrt(0.5)
    if not tilts_rad or not bool(top_down.any()):
        return candidates[:0]
    rot = rot_y(torch.tensor(tilts_rad, dtype=candidates.dtype))  # (T, 3, 3)
    src = candidates[top_down]
    out = src[:, None].expand(-1, len(tilts_rad), 4, 4).clone()
    out[..., :3, :3] = src[:, None, :3, :3] @ rot
    return out.reshape(-1, 4, 4)
