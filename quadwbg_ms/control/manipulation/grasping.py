"""Grasping phase (paper §III-C): pre-grasp -> grasp -> close -> lift with online trajectories.

The grasp pose is held in the world (from the last detection before the switch); every control
step it is re-expressed in the body frame with the current body pose, so the trajectory adapts
to the body's small motions while it stands. Stages per env:

``APPROACH``  straight joint-space line towards the pre-grasp IK solution (re-solved each step,
              warm-started; the line the planner checked), fastest joint at ``max_joint_speed_rad_s``;
              where the plan goes through a via pose (:attr:`GraspPlan.via`), first the line to it, then
              the line from it to the pre-grasp;
``DESCEND``   the TCP target slides along the approach axis (straight down where the plan chose the
              vertical descent, :attr:`GraspPlan.descend_vertically`) from the pre-grasp to the grasp at
              ``descend_speed_m_s`` (IK each step);
``CLOSE``     gripper closed for ``close_steps``, holding the grasp pose; then ``held_after_close``
              is recorded (both pads in contact);
``LIFT``      the target rises world-up at ``lift_speed_m_s`` up to ``lift_m``: along the joint path of
              the lift line the planner checked when ``start`` got one (interpolated in height, from the
              grasp joints; capped at the height the planner solved), else by IK each step as far as it
              solves (upright while IK solves it, else position first: the hand tilts, the planner's
              ``lift_ik``);
``HOLD``      stays at the lifted pose (``done`` after ``hold_steps``);
``RETREAT``   after a close on nothing or on an edge (the measured opening below
              ``empty_close_ratio`` of the grasp's expected width, where both are given, and
              below ``empty_close_max_m``): the
              gripper opens and the TCP backs out along the approach to the pre-grasp, then the env
              is ``FAILED`` with :attr:`GraspFailure.MISSED` and :attr:`GraspExecutor.retreated` set,
              so that the caller may start another grasp from there.

Every commanded configuration is checked against the body and the supports; a hit stops the
env with :attr:`GraspFailure.COLLISION` (the gripper against the upper arm is not checked on the first
line's stretch the planner found it leaving, :attr:`GraspPlan.self_free_from`). Batched over envs in torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import torch

from quadwbg_ms.control.manipulation.planning import (
    GraspFailure,
    GraspPlanner,
    backed_off,
    descends_vertically,
    lifted,
    solve_with_fallback,
)
from quadwbg_ms.reach.ik import IKConfig
from quadwbg_ms.reach.so3 import invert_pose
from quadwbg_ms.reach.supports import SupportBoxes
from quadwbg_ms.robot import spec

__all__ = ["ExecutorConfig", "GraspExecutor", "Stage"]


class Stage(IntEnum):
    """Stage of the grasping phase."""

    IDLE = 0
    APPROACH = 1
    DESCEND = 2
    CLOSE = 3
    LIFT = 4
    HOLD = 5
    DONE = 6
    FAILED = 7
    RETREAT = 8


@dataclass(frozen=True)
class ExecutorConfig:
    """Speeds and durations of the grasp execution."""

    control_dt_s: float = 0.02
    """Control period (s)."""
    max_joint_speed_rad_s: float = 1.2
    """Joint speed cap of the approach (rad/s)."""
    approach_tolerance_rad: float = 0.02
    """The approach ends when commanded and measured joints are this close to the pre-grasp (rad)."""
    max_approach_steps: int = 200
    """Approach steps before moving on regardless of the measured joints."""
    descend_speed_m_s: float = 0.08
    """TCP speed along the approach axis (m/s)."""
    settle_steps: int = 10
    """Steps held at the grasp pose before closing."""
    close_steps: int = 25
    """Steps with the gripper closing before the lift."""
    lift_speed_m_s: float = 0.15
    """Lift speed (m/s)."""
    hold_steps: int = 40
    """Steps held at the top."""
    empty_close_ratio: float = 0.25
    """After the close, a measured opening below this fraction of the grasp's expected width (the target's
    extent between the pads, :meth:`GraspExecutor.start`'s ``expected_width_m``) is a close on nothing or
    on an edge: the hand backs out (``RETREAT``) instead of lifting. Three drills on the 0.75 m table had
    closed to 0.9-2.7 mm on 28-42 mm handles, pinching an edge between the pads, and slipped in the lift.
    0 (or no widths given): off."""
    empty_close_max_m: float = 0.004
    """... and below this opening (m): a cup's rim held across its 3-4 mm wall closes at about 7 mm, 0.2-0.25
    of the detector's width there (the seen inner wall widens it), and was taken for an empty close."""
    retreat_speed_m_s: float = 0.1
    """TCP speed backing out along the approach (m/s)."""
    integral_gain: float = 0.1
    """Joint-space integral correction per step (fraction of the joint error ``command - measured``
    added to a per-joint bias sent on top of the command): the arm's joint PD runs with gravity on and
    sagged 0.01-0.03 rad (1-3 cm at the TCP), so a finger hit the side of a can on the way down. Integrated
    while descending, lifting and holding; kept while closing (the fingers push the object), reset at the
    start; 0 turns it off."""
    max_bias_rad: float = 0.08
    """Largest integral bias per joint (rad)."""
    windup_rad: float = 0.04
    """A joint integrates only while its error is below this (rad): larger errors are a blocked arm (a
    fingertip pressing on a cup's rim), not sag, and winding up on them threw the hand off."""
    open_m: float = spec.GRIPPER.max_opening_m / 2
    """Finger target while open (half opening, m)."""
    ik: IKConfig = field(default_factory=lambda: IKConfig(max_iters=8, pos_tol_m=2e-3, rot_tol_rad=2e-2))
    """Per-step IK, warm-started from the previous step's solution."""


class GraspExecutor:
    """Runs the grasping phase for a batch of envs.

    Args:
        planner: the planner (its chain, collision model and waypoint settings are shared).
        num_envs: batch size.
        config: speeds and durations.
    """

    def __init__(self, planner: GraspPlanner, num_envs: int, config: ExecutorConfig = ExecutorConfig()):
        self.planner = planner
        self.config = config
        dt = planner.chain.placements.dtype
        n = num_envs
        self.stage = torch.full((n,), int(Stage.IDLE), dtype=torch.long)
        self.failure = torch.full((n,), int(GraspFailure.NONE), dtype=torch.long)
        self.grasp_world = torch.eye(4, dtype=dt).repeat(n, 1, 1)
        self.q_cmd = torch.zeros(n, 6, dtype=dt)
        self.q_goal = torch.zeros(n, 6, dtype=dt)
        self.bias = torch.zeros(n, 6, dtype=dt)
        """Integral correction sent on top of ``q_cmd`` (see :attr:`ExecutorConfig.integral_gain`)."""
        self.progress = torch.zeros(n, dtype=dt)
        """Stage progress: steps (approach, close, hold) or metres (descend, lift)."""
        self.steps_in_stage = torch.zeros(n, dtype=torch.long)
        self.held_after_close = torch.zeros(n, dtype=torch.bool)
        self.expected_width_m = torch.full((n,), float("nan"), dtype=dt)
        """Expected opening of each env's grasp once closed (m; NaN: unknown, no empty-close check)."""
        self.opening_after_close_m = torch.full((n,), float("nan"), dtype=dt)
        """Measured opening at the end of the close (m; NaN until then or when not measured)."""
        self.retreated = torch.zeros(n, dtype=torch.bool)
        """Envs that backed out after an empty close (``FAILED`` with ``MISSED``, hand at the pre-grasp)."""
        self.supports: SupportBoxes | None = None
        self.has_lift_path = torch.zeros(n, dtype=torch.bool)
        self.lift_q: torch.Tensor | None = None
        """Joint path of the lift per env: the grasp joints, then the planned waypoints. Shape: (N, W+1, 6)."""
        self.lift_h: torch.Tensor | None = None
        """Heights of ``lift_q`` (m). Shape: (W+1,)."""
        self.lift_max = torch.full((n,), planner.config.lift_m, dtype=dt)
        """Height the lift goes to per env (m)."""
        self.vertical = torch.zeros(n, dtype=torch.bool)
        """Per env: the approach and descent run straight down from above the grasp (else along its approach)."""
        self.via_pending = torch.zeros(n, dtype=torch.bool)
        """Per env: the approach is still on its line to the via pose (:attr:`GraspPlan.via`)."""
        self.q_via = torch.zeros(n, 6, dtype=dt)
        self.q_pre = torch.zeros(n, 6, dtype=dt)
        """Planned pre-grasp joints (the IK warm start once the via pose is reached)."""
        self.q_start = torch.zeros(n, 6, dtype=dt)
        """Start of the approach's first line (the arm at :meth:`start`)."""
        self.self_free_from = torch.zeros(n, dtype=dt)
        """Fraction of the first line from which the gripper is checked against the upper arm again."""

    @property
    def active(self) -> torch.Tensor:
        """Envs executing (not idle, done or failed). Shape: (N,) bool."""
        return ((self.stage >= int(Stage.APPROACH)) & (self.stage <= int(Stage.HOLD))) | \
            (self.stage == int(Stage.RETREAT))

    def start(self, mask: torch.Tensor, grasp_world: torch.Tensor, q_now: torch.Tensor, q_pre: torch.Tensor,
              supports: SupportBoxes, plan=None, expected_width_m: torch.Tensor | None = None) -> None:
        """Begin executing planned grasps for the envs in ``mask``.

        Args:
            mask: envs to start. Shape: (N,) bool.
            grasp_world: chosen TCP poses in the world. Shape: (N, 4, 4).
            q_now: current arm joint targets. Shape: (N, 6).
            q_pre: planned pre-grasp joints (warm start). Shape: (N, 6).
            supports: supports and floor per env (all N envs).
            plan: the :class:`~quadwbg_ms.control.manipulation.planning.GraspPlan` (all N envs) whose
                checked lift line the lift follows; None: IK each step.
            expected_width_m: the target's extent between the pads of each grasp (m; NaN: unknown), for
                the empty-close check (:attr:`ExecutorConfig.empty_close_ratio`); None: unknown.
                Shape: (N,).
        """
        dt = self.q_cmd.dtype
        self.grasp_world[mask] = grasp_world[mask].to(dt)
        self.q_cmd[mask] = q_now[mask].to(dt)
        self.q_goal[mask] = q_pre[mask].to(dt)
        self.q_pre[mask] = q_pre[mask].to(dt)
        self.q_start[mask] = q_now[mask].to(dt)
        via = plan.via if plan is not None and plan.via is not None else torch.zeros_like(mask)
        self.via_pending[mask] = via[mask]
        if bool((mask & via).any()):
            self.q_via[mask & via] = plan.q_via[mask & via].to(dt)
            self.q_goal[mask & via] = self.q_via[mask & via]
        self.self_free_from[mask] = 0.0 if plan is None or plan.self_free_from is None else \
            plan.self_free_from[mask].to(dt)
        self.bias[mask] = 0.0
        self._enter(mask, Stage.APPROACH)
        self.failure[mask] = int(GraspFailure.NONE)
        self.held_after_close[mask] = False
        self.retreated[mask] = False
        self.opening_after_close_m[mask] = float("nan")
        self.expected_width_m[mask] = float("nan") if expected_width_m is None else \
            expected_width_m.to(dt)[mask]
        self.supports = supports
        chosen = plan.descend_vertically if plan is not None and plan.descend_vertically is not None else \
            descends_vertically(self.grasp_world, self.planner.config.vertical_descent_rad)
        self.vertical[mask] = chosen[mask]
        lift_path = plan is not None and plan.q_lift is not None
        self.has_lift_path[mask] = lift_path
        self.lift_max[mask] = self.planner.config.lift_m
        if lift_path:
            n, w = plan.q_lift.shape[:2]
            if self.lift_q is None:
                self.lift_q = torch.zeros(n, w + 1, 6, dtype=dt)
            self.lift_q[mask, 1:] = plan.q_lift[mask].to(dt)
            self.lift_h = torch.cat([torch.zeros(1, dtype=dt), plan.lift_heights_m.to(dt)])
            self.lift_max[mask] = plan.lift_ok_m[mask].to(dt).clamp(max=self.planner.config.lift_m)

    def fail(self, mask: torch.Tensor, reason: GraspFailure) -> None:
        """Mark envs as failed with a reason (e.g. from planning)."""
        self.stage[mask] = int(Stage.FAILED)
        self.failure[mask] = int(reason)

    def _enter(self, mask: torch.Tensor, stage: Stage) -> None:
        self.stage[mask] = int(stage)
        self.progress[mask] = 0.0
        self.steps_in_stage[mask] = 0

    def _targets(self, base_world: torch.Tensor) -> torch.Tensor:
        """Body-frame TCP target of each env's stage. Shape: (N, 4, 4) -> (N, 4, 4)."""
        pc = self.planner.config
        inv = invert_pose(base_world)
        st = self.stage
        back = torch.where(st == int(Stage.APPROACH), torch.full_like(self.progress, pc.pre_grasp_m),
                           torch.where(st == int(Stage.DESCEND), (pc.pre_grasp_m - self.progress).clamp_min(0.0),
                                       torch.zeros_like(self.progress)))
        back = torch.where(st == int(Stage.RETREAT), self.progress.clamp(max=pc.pre_grasp_m), back)
        target = inv @ backed_off(self.grasp_world, back, self.vertical)
        raise_mask = self._lifting()
        rise = torch.where(raise_mask, self.progress, torch.zeros_like(self.progress))
        up = inv @ lifted(self.grasp_world, rise)
        target[raise_mask] = up[raise_mask]
        return target

    def _lifting(self) -> torch.Tensor:
        """Envs lifting or holding (their TCP target rises from the grasp). Shape: (N,) bool."""
        return (self.stage == int(Stage.LIFT)) | (self.stage == int(Stage.HOLD))

    def step(self, q_measured: torch.Tensor, base_world: torch.Tensor, grasping: torch.Tensor,
             opening_m: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One control step.

        Args:
            q_measured: measured arm joints. Shape: (N, 6).
            base_world: measured body poses in the world. Shape: (N, 4, 4).
            grasping: both pads on the object (the agent's contact check). Shape: (N,) bool.
            opening_m: measured gripper opening (m, the finger joints' sum: the gripper's own encoder);
                None: not measured (no empty-close check). Shape: (N,).

        Returns:
            Arm joint targets (N, 6) and finger targets (half opening, m) (N,).
        """
        c = self.config
        dt = self.q_cmd.dtype
        q_measured, base_world = q_measured.to(dt), base_world.to(dt)
        act = self.active
        st = self.stage
        self.steps_in_stage += act.long()
        if bool(act.any()):
            # integral correction on the error of the command just executed
            integ = act & ((st == int(Stage.DESCEND)) | (st == int(Stage.LIFT)) | (st == int(Stage.HOLD)))
            if c.integral_gain > 0 and bool(integ.any()):
                err = self.q_cmd[integ] - q_measured[integ]
                err = torch.where(err.abs() < c.windup_rad, err, torch.zeros_like(err))
                self.bias[integ] = (self.bias[integ] + c.integral_gain * err).clamp(-c.max_bias_rad, c.max_bias_rad)
            target = self._targets(base_world)
            solved = torch.zeros_like(act)
            goal = self.q_goal.clone()
            lifting = self._lifting()
            on_path = act & lifting & self.has_lift_path
            if bool(on_path.any()):
                goal[on_path] = self._on_lift_path(on_path)
                solved[on_path] = True
            for mask, fallback in ((act & ~lifting & ~self.via_pending, None),
                                   (act & lifting & ~on_path, self.planner.config.lift_ik)):
                if bool(mask.any()):
                    res = solve_with_fallback(self.planner.chain, target[mask], self.q_goal[mask], c.ik, fallback)
                    solved[mask] = res.success
                    goal[mask] = res.qpos
            # an unsolved lift/hold step keeps the previous goal (the lift stops where IK stops solving)
            keep = act & ~solved & lifting
            goal[keep] = self.q_goal[keep]
            self.q_goal = goal
            # one scale for all joints: the approach follows the straight joint-space line the planner checked
            delta = self.q_goal - self.q_cmd
            cap = c.max_joint_speed_rad_s * c.control_dt_s
            step = delta * (cap / delta.abs().amax(-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
            approach = act & (st == int(Stage.APPROACH))
            self.q_cmd[approach] = self.q_cmd[approach] + step[approach]
            direct = act & (st != int(Stage.APPROACH))
            self.q_cmd[direct] = self.q_goal[direct]
            # where the first line starts with the gripper on the upper arm, that check waits until the line
            # has taken it off (the planner's self_free_from); then the via pose's line gives way to the pre-grasp's
            first_end = torch.where(self.via_pending[:, None], self.q_via, self.q_pre)
            span = (first_end - self.q_start).abs().amax(-1)
            along = 1.0 - (first_end - self.q_cmd).abs().amax(-1) / span.clamp_min(1e-12)
            leaving = approach & (span > 1e-12) & (along < self.self_free_from - 1e-9)
            reached = self.via_pending & approach & ((self.q_via - self.q_cmd).abs().amax(-1) < 1e-6)
            self.via_pending &= ~reached
            self.q_goal[reached] = self.q_pre[reached]
            self.q_start[reached] = self.q_cmd[reached]
            self.self_free_from[reached] = 0.0
            self._advance(q_measured, grasping, solved, opening_m)
            hit = self.planner.in_collision(self.q_cmd[:, None], base_world, self.supports)[:, 0]
            if bool(leaving.any()):
                hit[leaving] = self.planner.in_collision(self.q_cmd[leaving][:, None], base_world[leaving],
                                                         self.supports.rows(leaving), self_collision=False)[:, 0]
            self.fail(act & hit, GraspFailure.COLLISION)
        fingers = torch.where(self.stage >= int(Stage.CLOSE), 0.0, c.open_m).to(torch.float32)
        fingers[(self.stage == int(Stage.IDLE)) | (self.stage == int(Stage.RETREAT)) | self.retreated] = c.open_m
        out = self.q_cmd.clone()
        running = self.active
        out[running] = out[running] + self.bias[running]
        return out, fingers

    def _on_lift_path(self, mask: torch.Tensor) -> torch.Tensor:
        """Joints on the lift path at each env's lift progress (linear in height). Shape: (M, 6)."""
        h, q = self.lift_h, self.lift_q[mask]
        x = self.progress[mask].clamp(min=0.0, max=float(h[-1]))
        i = (torch.searchsorted(h, x, right=True) - 1).clamp(0, len(h) - 2)
        t = ((x - h[i]) / (h[i + 1] - h[i])).clamp(0.0, 1.0)[:, None]
        rows = torch.arange(q.shape[0])
        return q[rows, i] + t * (q[rows, i + 1] - q[rows, i])

    def _advance(self, q_measured: torch.Tensor, grasping: torch.Tensor, solved: torch.Tensor,
                 opening_m: torch.Tensor | None = None) -> None:
        c, pc = self.config, self.planner.config
        st, n = self.stage.clone(), self.steps_in_stage
        err = (q_measured - self.q_goal).abs().amax(-1)
        at_pre = (st == int(Stage.APPROACH)) & ((self.q_goal - self.q_cmd).abs().amax(-1) < 1e-6) & \
            ((err < c.approach_tolerance_rad) | (n >= c.max_approach_steps))
        self._enter(at_pre, Stage.DESCEND)
        desc = st == int(Stage.DESCEND)
        self.progress[desc] += c.descend_speed_m_s * c.control_dt_s
        self._enter(desc & (self.progress >= pc.pre_grasp_m + c.settle_steps * c.descend_speed_m_s * c.control_dt_s),
                    Stage.CLOSE)
        close = st == int(Stage.CLOSE)
        closed = close & (n >= c.close_steps)
        self.held_after_close[closed] = grasping[closed]
        empty = torch.zeros_like(closed)
        if opening_m is not None:
            opening_m = opening_m.to(self.progress)
            self.opening_after_close_m[closed] = opening_m[closed]
            if c.empty_close_ratio > 0:  # NaN widths compare False: no check
                empty = closed & (opening_m < c.empty_close_ratio * self.expected_width_m) & \
                    (opening_m < c.empty_close_max_m)
        self._enter(closed & ~empty, Stage.LIFT)
        self._enter(empty, Stage.RETREAT)
        back = st == int(Stage.RETREAT)
        self.progress[back] += c.retreat_speed_m_s * c.control_dt_s
        out = back & (self.progress >= pc.pre_grasp_m)
        self.fail(out, GraspFailure.MISSED)
        self.retreated[out] = True
        if self.lift_q is not None:
            self.lift_q[closed, 0] = self.q_goal[closed]  # the path starts at the grasp joints
        lift = (st == int(Stage.LIFT)) & solved
        self.progress[lift] = torch.minimum(self.progress[lift] + c.lift_speed_m_s * c.control_dt_s,
                                            self.lift_max[lift])
        top = (st == int(Stage.LIFT)) & ((self.progress >= self.lift_max - 1e-9) | (n >= int(pc.lift_m / (
            c.lift_speed_m_s * c.control_dt_s)) * 2))
        height = self.progress.clone()
        self._enter(top, Stage.HOLD)
        self.progress[top] = height[top]  # hold where the lift ended
        hold = st == int(Stage.HOLD)
        self.stage[hold & (n >= c.hold_steps)] = int(Stage.DONE)

    def outcome(self, success: torch.Tensor, grasping: torch.Tensor, fallen: torch.Tensor) -> torch.Tensor:
        """Failure code per env after execution: NONE on success, else the reason. Shape: (N,) long."""
        out = self.failure.clone()
        undecided = out == int(GraspFailure.NONE)
        out[undecided & ~success & ~self.held_after_close] = int(GraspFailure.MISSED)
        out[undecided & ~success & self.held_after_close] = int(GraspFailure.SLIPPED)
        out[undecided & fallen] = int(GraspFailure.FALLEN)
        return out
