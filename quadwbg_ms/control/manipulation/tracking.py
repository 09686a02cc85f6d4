"""Tracking phase (paper §III-C): keep the wrist camera in the tracking sphere, looking at the target.

Each control step, for the camera frame ``camera_link`` (x = optical axis, y left, z up) at
``p`` with axes ``(x_c, y_c, z_c)`` in the body frame, and the target point ``t`` (body frame):

* position: ``v* = k_p (proj_S(p) - p)``, ``proj_S`` the projection onto the tracking sphere
  shrunk by ``sphere_margin_m``: zero while the camera is inside (no redundant motion), pulls it
  back in when the body's motion or a start outside the sphere leaves it out;
* pointing: ``d = (t - p) / |t - p|``, ``w* = k_a atan2(|x_c x d|, x_c . d) (x_c x d) / |x_c x d|``
  (turn the optical axis onto the target);
* roll: ``w* += -k_r atan2(y_c . e_z, z_c . e_z) x_c`` (keep the image upright: ``y_c`` level);
* camera speed (motion blur): ``|v*| <= max_camera_speed_m_s``, ``|w*| <= max_camera_angular_speed_rad_s``
  (each scaled down as a vector; speeds relative to the body);
* damped least squares on the 5 primary rows (``v*`` and the components of ``w*`` along
  ``y_c``, ``z_c``, i.e. the pointing), roll levelling and joint-limit avoidance in the 1-D null
  space, joint speed capped, joints that would cross a limit frozen and the step re-solved::

    dq = J5^+ e5 + (I - J5^+ J5) dq_0,   J5^+ = J5^T (J5 J5^T + lambda I)^-1,
    q <- clip(q + dt dq, lower + m, upper - m)

Batched over envs in torch on :class:`~quadwbg_ms.reach.chain.ArmChain` (the pinocchio model's
chain). The sphere comes from the camera-frame RM (:meth:`LookAtTracker.from_rm`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from quadwbg_ms.reach.chain import ArmChain
from quadwbg_ms.robot import spec

__all__ = ["LookAtTracker", "TrackingConfig", "TrackingState", "camera_fov_contains"]


@dataclass(frozen=True)
class TrackingConfig:
    """Gains and limits of the look-at tracking controller."""

    control_dt_s: float = 0.02
    """Control period (s): one env step at 50 Hz."""
    position_gain_per_s: float = 3.0
    """Gain pulling the camera back into the sphere (1/s)."""
    pointing_gain_per_s: float = 5.0
    """Gain turning the optical axis onto the target (1/s)."""
    roll_gain_per_s: float = 2.0
    """Gain levelling the camera's y axis (upright image) (1/s)."""
    max_camera_speed_m_s: float = 0.3
    """Largest camera speed relative to the body (m/s): limits motion blur."""
    max_camera_angular_speed_rad_s: float = 1.0
    """Largest camera angular speed relative to the body (rad/s)."""
    max_joint_speed_rad_s: float = 2.0
    """Largest joint speed (rad/s); the step is scaled down to it."""
    damping: float = 1e-2
    """Levenberg damping ``lambda`` of the DLS solve."""
    joint_limit_margin_rad: float = 0.02
    """Joints stay this far inside their limits (rad)."""
    sphere_margin_m: float = 0.01
    """The camera is pulled back into the sphere shrunk by this (m)."""
    limit_zone_rad: float = 0.3
    """Joints closer than this to a limit are pushed away from it in the task's null space (rad)."""
    limit_avoidance_gain_per_s: float = 3.0
    """Gain of that push (1/s)."""
    max_feedforward_rad_s: float = 2.0
    """Largest feed-forward turn rate of the optical axis (rad/s) that follows the target's motion
    relative to the body when the body's twist is given (:meth:`LookAtTracker.step`); it comes on
    top of ``max_camera_angular_speed_rad_s``, which bounds the feedback only."""


@dataclass
class TrackingState:
    """Diagnostics of one tracking step (all batched over envs)."""

    qpos: torch.Tensor
    """Arm joint targets after the step. Shape: (N, 6)."""
    camera_position_m: torch.Tensor
    """Camera origin in the body frame before the step. Shape: (N, 3)."""
    pointing_error_rad: torch.Tensor
    """Angle between the optical axis and the target direction before the step. Shape: (N,)."""
    sphere_distance_m: torch.Tensor
    """Distance of the camera from the sphere centre minus the radius (<= 0 inside). Shape: (N,)."""


class LookAtTracker:
    """Differential-IK look-at controller of the wrist camera.

    Args:
        chain: arm chain (float64 recommended).
        sphere_centre_m: tracking sphere centre in the body frame. Shape: (3,).
        sphere_radius_m: tracking sphere radius (m).
        config: gains and limits.
        frame: the camera frame of the chain.
    """

    def __init__(self, chain: ArmChain, sphere_centre_m, sphere_radius_m: float,
                 config: TrackingConfig = TrackingConfig(), frame: str = spec.CAMERA_LINK):
        self.chain = chain
        self.config = config
        self.frame = frame
        self.sphere_centre_m = torch.as_tensor(sphere_centre_m, dtype=chain.placements.dtype,
                                               device=chain.placements.device).reshape(3)
        self.sphere_radius_m = float(sphere_radius_m)
        m = config.joint_limit_margin_rad
        self.lower, self.upper = chain.lower + m, chain.upper - m

    @classmethod
    def from_rm(cls, chain: ArmChain, camera_rm, config: TrackingConfig = TrackingConfig(),
                threshold: float = 0.2) -> LookAtTracker:
        """Tracker whose sphere is :meth:`ReachabilityMap.tracking_sphere` of a camera-frame RM."""
        if camera_rm.ee_frame != spec.CAMERA_LINK:
            raise ValueError(f"the tracking sphere needs a {spec.CAMERA_LINK!r} RM, got {camera_rm.ee_frame!r}")
        centre, radius = camera_rm.tracking_sphere(threshold)
        return cls(chain, centre, radius, config)

    def camera_pose(self, q: torch.Tensor) -> torch.Tensor:
        """Camera pose in the body frame. Shape: (N, 6) -> (N, 4, 4)."""
        return self.chain.fk(q.to(self.chain.placements.dtype), self.frame)

    def desired_twist(self, cam: torch.Tensor, target_m: torch.Tensor,
                      target_velocity_m_s: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """Speed-limited camera twist ``[v; w]`` (body axes) and the errors it acts on.

        ``target_velocity_m_s`` (body frame): the target's velocity relative to the body (from the
        body's own motion); the optical axis then also turns with the target's direction,
        ``w_ff = d x t_dot / |t - p|`` (at most ``max_feedforward_rad_s``), so a turning or pitching
        body does not leave the camera behind.

        Shape: (N, 4, 4), (N, 3), (N, 3) -> (N, 6), (N,) pointing error rad, (N,) sphere distance m.
        """
        c = self.config
        p, x_c, y_c, z_c = cam[:, :3, 3], cam[:, :3, 0], cam[:, :3, 1], cam[:, :3, 2]
        rel = p - self.sphere_centre_m
        dist = rel.norm(dim=-1, keepdim=True)
        inner = max(self.sphere_radius_m - c.sphere_margin_m, 0.0)
        outside = (dist - inner).clamp_min(0.0)
        v = -c.position_gain_per_s * outside * rel / dist.clamp_min(1e-9)
        d = target_m - p
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        axis = torch.linalg.cross(x_c, d, dim=-1)
        sin = axis.norm(dim=-1, keepdim=True)
        angle = torch.atan2(sin, (x_c * d).sum(-1, keepdim=True))
        w = c.pointing_gain_per_s * angle * axis / sin.clamp_min(1e-9)
        roll = torch.atan2(y_c[:, 2:3], z_c[:, 2:3])
        w = w - c.roll_gain_per_s * roll * x_c
        v = v * (c.max_camera_speed_m_s / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
        w = w * (c.max_camera_angular_speed_rad_s / w.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
        if target_velocity_m_s is not None:
            rng = (target_m - p).norm(dim=-1, keepdim=True).clamp_min(1e-3)
            w_ff = torch.linalg.cross(d, target_velocity_m_s.to(d.dtype), dim=-1) / rng
            w_ff = w_ff * (c.max_feedforward_rad_s / w_ff.norm(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
            w = w + w_ff
        return torch.cat([v, w], -1), angle.squeeze(-1), (dist.squeeze(-1) - self.sphere_radius_m)

    def step(self, q: torch.Tensor, target_body_m: torch.Tensor,
             target_velocity_m_s: torch.Tensor | None = None) -> TrackingState:
        """One control step towards looking at ``target_body_m`` from inside the sphere.

        The primary task has 5 rows (camera position, and the two angular rates that turn the
        optical axis); the 1-D null space carries the roll levelling and a push away from joints
        within ``limit_zone_rad`` of a limit. Joints that would cross a limit are frozen (their
        Jacobian column zeroed) and the step is solved again.

        Args:
            q: current arm joint targets (or measured positions). Shape: (N, 6).
            target_body_m: target point in the body frame. Shape: (N, 3).
            target_velocity_m_s: optional velocity of the target relative to the body, body frame
                (for a target standing in the world: ``-(v_body + w_body x t)``): feed-forward
                of the pointing (see :meth:`desired_twist`). Shape: (N, 3).

        Returns:
            The new joint targets and the errors before the step.
        """
        c = self.config
        dtype = self.chain.placements.dtype
        q = q.to(dtype)
        target = target_body_m.to(dtype)
        jp = self.chain.joint_poses(q)
        cam = self.chain.frame_pose(jp, self.frame)
        twist, angle, sphere_dist = self.desired_twist(cam, target, target_velocity_m_s)
        jac = self.chain.jacobian(jp, cam)  # (N, 6, 6)
        x_c, y_c, z_c = cam[:, :3, 0], cam[:, :3, 1], cam[:, :3, 2]
        # primary rows: linear velocity, angular velocity about y_c and z_c (pointing)
        sel = torch.stack([y_c, z_c], 1)  # (N, 2, 3)
        j5 = torch.cat([jac[:, :3], sel @ jac[:, 3:]], 1)  # (N, 5, 6)
        e5 = torch.cat([twist[:, :3], (sel @ twist[:, 3:, None]).squeeze(-1)], 1)
        j_roll = (x_c[:, None, :] @ jac[:, 3:]).squeeze(1)  # (N, 6)
        roll_rate = (x_c * twist[:, 3:]).sum(-1, keepdim=True)
        free = torch.ones_like(q, dtype=torch.bool)
        for _ in range(2):  # solve, freeze joints that would cross a limit, solve again
            dq = self._solve(j5 * free[:, None], e5, j_roll * free, roll_rate, q, free)
            q_next = q + c.control_dt_s * dq
            free = free & (q_next > self.lower) & (q_next < self.upper)
        scale = (c.max_joint_speed_rad_s / dq.abs().amax(-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
        q_next = torch.minimum(torch.maximum(q + c.control_dt_s * dq * scale, self.lower), self.upper)
        return TrackingState(q_next, cam[:, :3, 3], angle, sphere_dist)

    def _solve(self, j5: torch.Tensor, e5: torch.Tensor, j_roll: torch.Tensor, roll_rate: torch.Tensor,
               q: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
        """Damped pseudo-inverse of the primary task plus the null-space terms. Shape: -> (N, 6)."""
        c = self.config
        eye5 = torch.eye(5, dtype=q.dtype, device=q.device) * c.damping
        pinv = j5.transpose(1, 2) @ torch.linalg.inv(j5 @ j5.transpose(1, 2) + eye5)  # (N, 6, 5)
        dq = (pinv @ e5[..., None]).squeeze(-1)
        null = torch.eye(6, dtype=q.dtype, device=q.device) - pinv @ j5
        # secondary: roll levelling (its 1-D least squares) and joint-limit avoidance
        secondary = j_roll * roll_rate / (j_roll.square().sum(-1, keepdim=True) + c.damping)
        near_low = (self.lower + c.limit_zone_rad - q).clamp_min(0.0)
        near_high = (q - (self.upper - c.limit_zone_rad)).clamp_min(0.0)
        secondary = secondary + c.limit_avoidance_gain_per_s * (near_low - near_high)
        return (dq + (null @ (secondary * free)[..., None]).squeeze(-1)) * free

    def converge(self, q: torch.Tensor, target_body_m: torch.Tensor, steps: int = 200,
                 tol_rad: float = 1e-3) -> TrackingState:
        """Run :meth:`step` until the pointing error is below ``tol_rad`` (e.g. an initial view)."""
        state = self.step(q, target_body_m)
        for _ in range(steps - 1):
            if bool((state.pointing_error_rad < tol_rad).all()) and bool((state.sphere_distance_m <= 0).all()):
                break
            state = self.step(state.qpos, target_body_m)
        return state


def camera_fov_contains(cam_pose: torch.Tensor, points_m: torch.Tensor, half_fov_h_rad: float,
                        half_fov_v_rad: float, margin_rad: float = 0.0) -> torch.Tensor:
    """Whether points lie inside a camera's field of view (camera_link axes: x optical, y left, z up).

    Shape: (N, 4, 4), (N, 3) -> (N,) bool.
    """
    rel = ((points_m - cam_pose[:, :3, 3])[:, None, :] @ cam_pose[:, :3, :3]).squeeze(1)  # camera coords
    ahead = rel[:, 0] > 1e-6
    h = torch.atan2(rel[:, 1].abs(), rel[:, 0])
    v = torch.atan2(rel[:, 2].abs(), rel[:, 0])
    return ahead & (h <= half_fov_h_rad - margin_rad) & (v <= half_fov_v_rad - margin_rad)
