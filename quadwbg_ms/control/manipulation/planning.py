"""Grasp planning in the body frame: IK of pre-grasp / grasp / lift, collision checks, failure reasons.

For each candidate grasp ``G`` (a TCP pose, x = approach, held in the world) and the current body
pose ``B``, the body-frame waypoints are

* pre-grasp ``P = B^-1 G T_x(-pre_grasp_m)`` (backed off along the approach; for grasps within
  ``vertical_descent_rad`` of straight down first ``P = B^-1 T_z(pre_grasp_m) G``, straight above the
  grasp, the approach line along world z, and where that is not feasible the line along the approach),
* approach line: ``approach_waypoints`` poses from ``P`` to ``B^-1 G``,
* lift line: ``lift_waypoints`` poses from ``B^-1 G`` to ``B^-1 T_z(lift_m) G`` (world up),
  upright where IK solves it, else position-first (the hand tilts, :attr:`PlannerConfig.lift_ik`).

``P`` is solved by batched DLS IK (:func:`quadwbg_ms.reach.solve_ik_batch`) from several seeds
(the current arm, the ready pose, fixed spreads), then each line is followed by IK warm-started
from the previous waypoint, so the arm's solution branch stays continuous. Every configuration,
the solved waypoints of the lift line, and ``path_samples`` joint-space samples of the move from
the current arm to ``P``, is checked
with the reach module's sphere model: arm vs body boxes and gripper vs upper arm
(:class:`~quadwbg_ms.reach.BodyCollisionModel`), arm spheres vs the supports and the floor
(:class:`~quadwbg_ms.reach.SupportBoxes`). mplib 0.1.1 (ManiSkill's pin) segfaults while loading
this URDF + SRDF, so it is not used; this sphere model is also the one the RM is built with.

The first candidate (in the caller's order, e.g. detector score) that passes is chosen; when none
does, the reason of the candidate that got furthest is reported (:class:`GraspFailure`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import torch

from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.reach.collision import BodyCollisionModel
from quadwbg_ms.reach.ik import IKConfig, solve_ik_batch
from quadwbg_ms.reach.so3 import invert_pose
from quadwbg_ms.reach.supports import SupportBoxes, spheres_hit_boxes
from quadwbg_ms.robot import spec

__all__ = ["GraspFailure", "GraspPlan", "GraspPlanner", "PlannerConfig", "with_floor"]


class GraspFailure(IntEnum):
    """Outcome of a grasp attempt (``NONE`` = success / no failure); ``label`` is its report name."""

    NONE = 0
    NO_GRASP = 1
    """The perception returned no grasp (or raised)."""
    UNREACHABLE = 2
    """No grasp reached the RM switch threshold in the body frame."""
    IK_FAILURE = 3
    """No IK solution for the pre-grasp, the approach line or the lift line."""
    COLLISION = 4
    """Every IK solution or the path to it hits the body or a support."""
    MISSED = 5
    """Closed the gripper but not holding the object."""
    SLIPPED = 6
    """Held after closing, lost while lifting or holding."""
    FALLEN = 7
    """The robot fell or tipped."""

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True)
class PlannerConfig:
    """Waypoints, IK and collision settings of the grasp planner."""

    pre_grasp_m: float = 0.10
    """Back-off of the pre-grasp along the approach axis (m)."""
    lift_m: float = 0.42
    """Lift of the grasp pose, world up (m); above the task's 0.35 m success height."""
    min_lift_m: float = 0.37
    """The lift line must be solvable at least this high (m); the executor lifts as far as IK allows."""
    approach_waypoints: int = 6
    """Poses checked on the approach line (pre-grasp -> grasp)."""
    lift_waypoints: int = 8
    """Poses checked on the lift line."""
    path_samples: int = 8
    """Joint-space samples checked on the move from the current arm to the pre-grasp."""
    seeds: tuple[tuple[float, ...], ...] = ((0.0, 1.5, -1.0, 0.1, 0.0, 0.0), (0.0, 2.0, -1.6, -0.4, 0.0, 0.0),
                                            (0.0, 1.0, -1.8, 0.8, 0.0, 0.0), (0.6, 1.5, -1.2, 0.0, 0.0, 0.0),
                                            (-0.6, 1.5, -1.2, 0.0, 0.0, 0.0))
    """Fixed IK seeds of the pre-grasp, besides the current arm."""
    ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=80, pos_tol_m=3e-3, rot_tol_rad=3e-2))
    """IK of the pre-grasp."""
    line_ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=25, pos_tol_m=3e-3, rot_tol_rad=3e-2))
    """IK of each waypoint on the lines, warm-started from the previous one."""
    lift_ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=40, pos_tol_m=5e-3, rot_tol_rad=1.6,
                                                               rotation_weight=0.02))
    """Fallback IK of the lift line where the upright pose fails: position first, the held object
    may tilt up to 1.6 rad. A top-down grasp
    on a 0.75 m table lifted 0.4 m with the hand kept upright is out of the Z1's reach from a
    standing body; tilted, it is not."""
    max_waypoint_jump_rad: float = 0.5
    """Largest joint change between consecutive line waypoints (larger = branch switch)."""
    support_margin_m: float = 0.0
    """Clearance of the arm spheres from the supports and the floor (m)."""
    vertical_descent_rad: float = 0.785
    """Grasps whose approach is within this angle of straight down get their pre-grasp straight above the
    grasp (``pre_grasp_m`` world up, same hand orientation) and descend vertically instead of along their
    tilted approach: descending along a tilted approach, the inner finger of a cup-rim grasp swept over the
    far rim and knocked the cup over. 0 = always along the approach."""
    via_qpos: tuple[tuple[float, ...], ...] = (tuple(spec.ARM_READY_QPOS),)
    """Arm poses the move to the pre-grasp may pass through, tried in order for an env where no candidate is
    feasible along the straight joint line from the current arm: the line to the via pose, then the line from
    it to the pre-grasp, both checked like the direct one. The look-at tracking pose can be far from any
    pre-grasp in joint space (turned 2-3 rad in the first joint, the wrist folded onto the upper arm), and
    every straight line from it then crossed the body or the table. Empty: the direct line only."""
    check_lift: bool = True
    """Also collision-check the solved waypoints of the lift line (the executor checks every command it
    sends and stops on a hit: a lift through the body model had stopped held bowls): a hit up to
    ``min_lift_m`` rules the candidate out, one above it ends the lift below it (``GraspPlan.lift_ok_m``; with
    the default 8 waypoints over 0.42 m the first waypoint at or above ``min_lift_m`` is the last one)."""


@dataclass
class GraspPlan:
    """Result of :meth:`GraspPlanner.plan` (batched over envs)."""

    index: torch.Tensor
    """Chosen candidate per env, -1 when none. Shape: (N,) long."""
    failure: torch.Tensor
    """:class:`GraspFailure` code per env (NONE when a candidate was chosen). Shape: (N,) long."""
    q_pre: torch.Tensor
    """Arm joints of the pre-grasp of the chosen candidate. Shape: (N, 6)."""
    q_grasp: torch.Tensor
    """Arm joints of the grasp of the chosen candidate. Shape: (N, 6)."""
    candidate_failure: torch.Tensor
    """Reason per candidate (NONE = feasible). Shape: (N, K) long."""
    q_lift: torch.Tensor | None = None
    """Arm joints along the checked lift line of the chosen candidate (heights ``lift_heights_m``). Shape: (N, W, 6)."""
    lift_ok_m: torch.Tensor | None = None
    """Highest lift height solved continuously from the grasp on that line (m). Shape: (N,)."""
    lift_heights_m: torch.Tensor | None = None
    """Heights of the lift waypoints above the grasp (m). Shape: (W,)."""
    descend_vertically: torch.Tensor | None = None
    """Per env: the chosen candidate's pre-grasp is straight above it (True) or back along its approach
    (False; see :attr:`PlannerConfig.vertical_descent_rad`). Shape: (N,) bool."""
    q_via: torch.Tensor | None = None
    """Arm pose the move to the pre-grasp passes through (:attr:`PlannerConfig.via_qpos`), where ``via``.
    Shape: (N, 6)."""
    via: torch.Tensor | None = None
    """Per env: the move goes through ``q_via`` (False: the straight line to the pre-grasp). Shape: (N,) bool."""
    self_free_from: torch.Tensor | None = None
    """Per env: fraction of the move's first line (to ``q_via``, else to the pre-grasp) from which on the gripper
    must be clear of the upper arm; before it, an arm that starts with the gripper on the upper arm (in the
    sphere model) is only checked against the body and the supports while the line takes it off (0: checked
    from the start). Shape: (N,)."""


def solve_with_fallback(chain: ArmChain, target: torch.Tensor, q_init: torch.Tensor, ik: IKConfig,
                        fallback: IKConfig | None = None):
    """:func:`solve_ik_batch` with ``ik``; the problems it fails are solved again with ``fallback``."""
    res = solve_ik_batch(chain, target, q_init, ik)
    if fallback is not None and not bool(res.success.all()):
        bad = ~res.success
        again = solve_ik_batch(chain, target[bad], q_init[bad], fallback)
        for name in ("qpos", "success", "position_error_m", "rotation_error_rad"):
            getattr(res, name)[bad] = getattr(again, name)
    return res


def with_floor(supports: SupportBoxes | None, num_envs: int, floor_z_m: float = 0.0,
               dtype: torch.dtype = torch.float64) -> SupportBoxes:
    """The supports plus the floor as a box 1 m deep below ``floor_z_m`` (centred on the origin)."""
    big = 50.0
    floor = SupportBoxes.from_aabb(torch.tensor([[[-big, -big, floor_z_m - 1.0]]], dtype=dtype).repeat(num_envs, 1, 1),
                                   torch.tensor([[[big, big, floor_z_m]]], dtype=dtype).repeat(num_envs, 1, 1))
    if supports is None:
        return floor
    return SupportBoxes(torch.cat([supports.pose.to(dtype), floor.pose], 1),
                        torch.cat([supports.half_extents_m.to(dtype), floor.half_extents_m], 1),
                        torch.cat([supports.valid, floor.valid], 1))


def offset_along_approach(pose: torch.Tensor, distance_m: torch.Tensor | float) -> torch.Tensor:
    """Poses moved by ``distance_m`` along their own x (approach) axis. Shape: (..., 4, 4)."""
    t = pose[..., :3, 3] + torch.as_tensor(distance_m, dtype=pose.dtype)[..., None] * pose[..., :3, 0]
    out = pose.expand(*t.shape[:-1], 4, 4).clone()
    out[..., :3, 3] = t
    return out


def descends_vertically(grasps_world: torch.Tensor, max_tilt_rad: float) -> torch.Tensor:
    """Grasps (world) whose approach is within ``max_tilt_rad`` of straight down. Shape: (..., 4, 4) -> (...,)."""
    import math

    return grasps_world[..., 2, 0] < -math.cos(max_tilt_rad) if max_tilt_rad > 0 else \
        torch.zeros(grasps_world.shape[:-2], dtype=torch.bool)


def backed_off(grasps_world: torch.Tensor, distance_m: torch.Tensor | float, vertical: torch.Tensor) -> torch.Tensor:
    """Grasps (world) moved ``distance_m`` back: straight up where ``vertical``, else back along their
    approach. Shape: (..., 4, 4), broadcastable distance, (...,) bool -> (..., 4, 4)."""
    along = offset_along_approach(grasps_world, -torch.as_tensor(distance_m, dtype=grasps_world.dtype))
    up = lifted(grasps_world, distance_m)
    return torch.where(vertical[..., None, None], up, along)


def lifted(pose_world: torch.Tensor, height_m: torch.Tensor | float) -> torch.Tensor:
    """World poses raised by ``height_m`` along world z. Shape: (..., 4, 4)."""
    z = pose_world[..., 2, 3] + torch.as_tensor(height_m, dtype=pose_world.dtype)
    out = pose_world.expand(*z.shape, 4, 4).clone()
    out[..., 2, 3] = z
    return out


class GraspPlanner:
    """IK + collision feasibility of grasp candidates, batched over envs and candidates.

    Args:
        chain: arm chain (float64).
        collision: arm-body sphere model built on ``chain``.
        config: waypoints and tolerances.
    """

    def __init__(self, chain: ArmChain, collision: BodyCollisionModel | None = None,
                 config: PlannerConfig = PlannerConfig()):
        self.chain = chain
        self.collision = collision or BodyCollisionModel(chain)
        self.config = config

    # ------------------------------------------------------------------ checks
    def in_collision(self, q: torch.Tensor, base_world: torch.Tensor, supports: SupportBoxes,
                     self_collision: bool = True) -> torch.Tensor:
        """Arm vs body / self, and arm vs supports (incl. floor) in the world.

        Args:
            q: arm joints. Shape: (E, P, 6).
            base_world: body poses. Shape: (E, 4, 4).
            supports: boxes per env (E, B), e.g. from :func:`with_floor`.
            self_collision: also the gripper against the upper arm (False: body and supports only).

        Returns:
            Shape: (E, P) bool.
        """
        e, p = q.shape[:2]
        jp = self.chain.joint_poses(q.reshape(-1, 6).to(self.chain.placements.dtype))
        body_hit = self.collision.in_collision(jp, self_collision).view(e, p)
        centres = self.collision.sphere_centres_body(jp).view(e, p, -1, 3)
        rot, pos = base_world[:, None, None, :3, :3], base_world[:, None, None, :3, 3]
        world = (rot @ centres[..., None]).squeeze(-1) + pos
        sup = SupportBoxes(supports.pose.to(world), supports.half_extents_m.to(world), supports.valid)
        return body_hit | spheres_hit_boxes(world, self.collision.sphere_radii, sup, self.config.support_margin_m)

    def _follow_line(self, poses: torch.Tensor, q0: torch.Tensor, fallback: IKConfig | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """IK along waypoints, warm-started; where ``line_ik`` fails, ``fallback`` (if given) is tried.

        Shape: (M, W, 4, 4), (M, 6) -> (M, W, 6), (M, W) bool (all waypoints up to this one solved).
        """
        qs, oks, ok, q = [], [], torch.ones(q0.shape[0], dtype=torch.bool), q0
        for w in range(poses.shape[1]):  # loop over the few waypoints of a line
            res = solve_with_fallback(self.chain, poses[:, w], q, self.config.line_ik, fallback)
            ok &= res.success & ((res.qpos - q).abs().amax(-1) <= self.config.max_waypoint_jump_rad)
            q = res.qpos
            qs.append(q)
            oks.append(ok.clone())
        return torch.stack(qs, 1), torch.stack(oks, 1)

    def line_clear(self, q_from: torch.Tensor, q_to: torch.Tensor, base_world: torch.Tensor, supports: SupportBoxes
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Whether the straight joint line from ``q_from`` to ``q_to`` (``path_samples`` samples) is clear, allowing
        a start with the gripper on the upper arm as long as the line takes it off and keeps it off, and keeps
        clear of the body and the supports all along.

        Shape: (M, 6), (M, 6), (M, 4, 4), boxes (M rows) -> (M,) bool, (M,) fraction of the line from which
        on the self-collision check applies (0 where the start is clear).
        """
        dt = self.chain.placements.dtype
        n = self.config.path_samples
        path = q_from[:, None] + (q_to - q_from)[:, None] * torch.linspace(0, 1, n, dtype=dt)[:, None]  # (M, P, 6)
        hit_env = self.in_collision(path, base_world, supports, self_collision=False)
        hit_self = self.collision.gripper_hits_upper_arm(self.chain.joint_poses(path.reshape(-1, 6))).view(
            hit_env.shape)
        hit = hit_env | hit_self
        free = ~hit
        first_free = torch.where(free.any(-1), free.float().argmax(-1), torch.full_like(hit[:, 0], n, dtype=torch.long))
        after = torch.arange(n)[None] >= first_free[:, None]
        ok = ~hit_env.any(-1) & ~(hit & after).any(-1) & (first_free < n)
        return ok, first_free.to(dt) / max(n - 1, 1)

    # ------------------------------------------------------------------ plan
    def plan(self, q_now: torch.Tensor, grasps_world: torch.Tensor, base_world: torch.Tensor,
             supports: SupportBoxes, candidate_valid: torch.Tensor | None = None) -> GraspPlan:
        """Choose the first feasible candidate per env.

        Args:
            q_now: current arm joints. Shape: (E, 6).
            grasps_world: candidate TCP poses in the world, in preference order. Shape: (E, K, 4, 4).
            base_world: body poses. Shape: (E, 4, 4).
            supports: supports and floor per env (see :func:`with_floor`).
            candidate_valid: padding mask of the candidates. Shape: (E, K) bool.
        """
        dt = self.chain.placements.dtype
        e, k = grasps_world.shape[:2]
        grasps_world = grasps_world.to(dt)
        valid = torch.ones(e, k, dtype=torch.bool) if candidate_valid is None else candidate_valid.clone()
        vertical = descends_vertically(grasps_world, self.config.vertical_descent_rad)  # (E, K)
        if not bool(vertical.any()):
            return self._plan(q_now, grasps_world, base_world, supports, valid, vertical)
        # each candidate twice: descending vertically first, then along its approach (where the vertical
        # pre-grasp is out of reach); the second copy only for the candidates that have a vertical one
        both = torch.stack([vertical, torch.zeros_like(vertical)], -1).reshape(e, 2 * k)
        valid2 = valid.repeat_interleave(2, 1)
        valid2[:, 1::2] &= vertical
        p = self._plan(q_now, grasps_world.repeat_interleave(2, 1), base_world, supports, valid2, both)
        rows = torch.arange(e)
        chosen = p.index >= 0
        index = torch.where(chosen, p.index // 2, p.index)
        pair = p.candidate_failure.view(e, k, 2)
        reason = pair[..., 0].clone()
        for code in (GraspFailure.IK_FAILURE, GraspFailure.COLLISION, GraspFailure.NONE):  # the further copy
            reason[(pair == int(code)).any(-1)] = int(code)
        return GraspPlan(index, p.failure, p.q_pre, p.q_grasp, reason, p.q_lift, p.lift_ok_m, p.lift_heights_m,
                         both[rows, p.index.clamp_min(0)] & chosen, p.q_via, p.via, p.self_free_from)

    def _plan(self, q_now: torch.Tensor, grasps_world: torch.Tensor, base_world: torch.Tensor,
              supports: SupportBoxes, valid: torch.Tensor, vertical: torch.Tensor) -> GraspPlan:
        """:meth:`plan` with the descent of each candidate given (``vertical``: straight down from above it,
        else along its approach). Shape: (E, 6), (E, K, 4, 4), (E, 4, 4), boxes, (E, K) bool, (E, K) bool."""
        c = self.config
        dt = self.chain.placements.dtype
        e, k = grasps_world.shape[:2]
        q_now, grasps_world, base_world = q_now.to(dt), grasps_world.to(dt), base_world.to(dt)
        pre = invert_pose(base_world)[:, None] @ backed_off(grasps_world, c.pre_grasp_m, vertical)
        seeds = torch.cat([q_now[:, None], torch.tensor(c.seeds, dtype=dt)[None].expand(e, -1, -1)], 1)  # (E, S, 6)
        s = seeds.shape[1]
        res = solve_ik_batch(self.chain, pre[:, :, None].expand(e, k, s, 4, 4).reshape(-1, 4, 4),
                             seeds[:, None].expand(e, k, s, 6).reshape(-1, 6), c.ik)
        q_pre = res.qpos.view(e, k, s, 6)
        ik_ok = res.success.view(e, k, s)
        collide = self.in_collision(q_pre.reshape(e, k * s, 6), base_world, supports).view(e, k, s)
        # approach and lift lines, only from the pre-grasp solutions that passed so far
        frac = torch.linspace(0.0, 1.0, c.approach_waypoints, dtype=dt)
        line = invert_pose(base_world)[:, None, None] @ backed_off(
            grasps_world[:, :, None], c.pre_grasp_m * (1.0 - frac), vertical[:, :, None])  # (E, K, W, 4, 4)
        lift_h = torch.linspace(0.0, c.lift_m, c.lift_waypoints + 1, dtype=dt)[1:]
        lift_body = invert_pose(base_world)[:, None, None] @ lifted(grasps_world[:, :, None], lift_h)
        line_ok = torch.zeros(e, k, s, dtype=torch.bool)
        line_free = torch.zeros(e, k, s, dtype=torch.bool)
        self_from_all = torch.zeros(e, k, s, dtype=dt)  # where the self-collision check starts on the first line
        line_free_lines = torch.zeros(0, dtype=torch.bool)  # per solved row: approach and lift lines clear
        q_grasp_all = q_pre.clone()
        w_l = c.lift_waypoints
        q_lift_all = q_pre[:, :, :, None].expand(e, k, s, w_l, 6).clone()
        lift_ok_all = torch.zeros(e, k, s, w_l, dtype=torch.bool)
        ei, ki, si = (ik_ok & ~collide & valid[:, :, None]).nonzero(as_tuple=True)
        if ei.numel():
            q_line, ok_a = self._follow_line(line[ei, ki], q_pre[ei, ki, si])
            q_l, ok_l = self._follow_line(lift_body[ei, ki], q_line[:, -1], c.lift_ik)  # upright, else tilted
            need = int(torch.searchsorted(lift_h, torch.tensor(c.min_lift_m, dtype=dt)).clamp(max=len(lift_h) - 1))
            solved_to_need = ok_l[:, need]
            sup_rows = supports.rows(ei)
            hit = self.in_collision(q_line, base_world[ei], sup_rows).any(-1)
            # the lift the executor will follow (every solved waypoint; its commands are checked too): a hit up to
            # the required height rules the candidate out; above it the lift ends below the first hit
            if c.check_lift:
                lift_hit = self.in_collision(q_l, base_world[ei], sup_rows) & ok_l
                hit |= lift_hit[:, :need + 1].any(-1)
                ok_l = ok_l & (lift_hit.cumsum(-1) == 0)
            q_lift_all[ei, ki, si], lift_ok_all[ei, ki, si] = q_l, ok_l
            ok_a, ok_l = ok_a[:, -1], solved_to_need
            line_free_lines = ~hit
            path_ok, path_from = self.line_clear(q_now[ei], q_pre[ei, ki, si], base_world[ei], sup_rows)
            line_ok[ei, ki, si] = ok_a & ok_l
            line_free[ei, ki, si] = ~hit & path_ok
            self_from_all[ei, ki, si] = path_from
            q_grasp_all[ei, ki, si] = q_line[:, -1]
        feasible = ik_ok & ~collide & line_ok & line_free & valid[:, :, None]
        # no direct line anywhere: through a via pose (its first line per env, then a line to each pre-grasp)
        via_index = torch.full((e,), -1, dtype=torch.long)
        for vi, v in enumerate(c.via_qpos if ei.numel() else ()):
            todo = ~feasible.flatten(1).any(-1) & (via_index < 0)
            if not bool(todo.any()):
                break
            q_v = torch.tensor(v, dtype=dt).expand(e, 6)
            first_ok, first_from = self.line_clear(q_now, q_v, base_world, supports)
            rows_m = (todo & first_ok)[ei]
            if not bool(rows_m.any()):
                continue
            e2, k2, s2 = ei[rows_m], ki[rows_m], si[rows_m]
            second_ok, second_from = self.line_clear(q_v[e2], q_pre[e2, k2, s2], base_world[e2], supports.rows(e2))
            lines_clear = torch.zeros(e, k, s, dtype=torch.bool)
            lines_clear[e2, k2, s2] = line_free_lines[rows_m] & second_ok & (second_from == 0)
            via_feasible = ik_ok & ~collide & line_ok & lines_clear & valid[:, :, None]
            got = todo & via_feasible.flatten(1).any(-1)
            feasible[got] = via_feasible[got]
            via_index[got] = vi
            self_from_all[got] = first_from[got][:, None, None]
        # solved but blocked: the pre-grasp collides, or the lines are solved and their path collides
        blocked = ik_ok & (collide | (line_ok & ~line_free))
        # best seed per candidate: feasible, then the one closest to the current arm
        cost = (q_pre - q_now[:, None, None]).abs().sum(-1) + 1e3 * (~feasible)
        seed = cost.argmin(-1)  # (E, K)
        cand_ok = feasible.any(-1)
        reason = torch.full((e, k), int(GraspFailure.NONE), dtype=torch.long)
        # IK solvable somewhere but every solution / path collides -> collision; otherwise IK failure
        reason[~cand_ok & blocked.any(-1)] = int(GraspFailure.COLLISION)
        reason[~cand_ok & (reason == int(GraspFailure.NONE))] = int(GraspFailure.IK_FAILURE)
        reason[~valid] = int(GraspFailure.NO_GRASP)
        has = cand_ok.any(-1)
        index = torch.where(has, cand_ok.to(torch.long).argmax(-1), torch.full((e,), -1))
        # no feasible candidate: the furthest any got (collision beats IK failure beats nothing)
        worst = torch.where((reason == int(GraspFailure.COLLISION)).any(-1), int(GraspFailure.COLLISION),
                            torch.where((reason == int(GraspFailure.IK_FAILURE)).any(-1),
                                        int(GraspFailure.IK_FAILURE), int(GraspFailure.NO_GRASP)))
        failure = torch.where(has, int(GraspFailure.NONE), worst)
        rows = torch.arange(e)
        pick = index.clamp_min(0)
        q_grasp = q_grasp_all[rows, pick, seed[rows, pick]]
        ok_chosen = lift_ok_all[rows, pick, seed[rows, pick]]  # (E, W), prefix-closed
        n_ok = ok_chosen.sum(-1)
        lift_ok_m = torch.where(n_ok > 0, lift_h[(n_ok - 1).clamp_min(0)], torch.zeros((), dtype=dt))
        via = (via_index >= 0) & has
        q_via = torch.tensor(c.via_qpos, dtype=dt)[via_index.clamp_min(0)] if c.via_qpos else q_now.clone()
        self_free_from = torch.where(has, self_from_all[rows, pick, seed[rows, pick]], torch.zeros((), dtype=dt))
        return GraspPlan(index, failure, q_pre[rows, pick, seed[rows, pick]], q_grasp, reason,
                         q_lift_all[rows, pick, seed[rows, pick]], lift_ok_m, lift_h, vertical[rows, pick] & has,
                         q_via, via, self_free_from)

    def body_frame_waypoints(self, grasp_world: torch.Tensor, base_world: torch.Tensor) -> dict[str, torch.Tensor]:
        """Pre-grasp, grasp and lifted poses of grasps in the body frame. Shape: (E, 4, 4) each."""
        inv = invert_pose(base_world.to(grasp_world))
        g = inv @ grasp_world
        vertical = descends_vertically(grasp_world, self.config.vertical_descent_rad)
        return dict(pre=inv @ backed_off(grasp_world, self.config.pre_grasp_m, vertical), grasp=g,
                    lift=inv @ lifted(grasp_world, self.config.lift_m))


def arm_ready_qpos(num_envs: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The ready arm pose, batched. Shape: (N, 6)."""
    return torch.as_tensor(spec.ARM_READY_QPOS, dtype=dtype).repeat(num_envs, 1)
