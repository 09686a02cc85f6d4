"""Model-based 5D locomotion controller of the legged B1: trot + Raibert + closed-form leg IK.

Tracks the 5D command ``[vx, vy, yaw_rate, height, pitch]`` (heading-frame m/s, rad/s, trunk
height m, pitch rad positive nose down) with no training. Each 50 Hz control step:

1. the gait clock advances (:mod:`quadwbg_ms.control.gait`, a trot by default);
2. integrators on the errors of the filtered measured velocities, trunk height and pitch
   correct the command fed to the feet (PD sag, foot slip, the arm's weight);
3. stance feet move backwards under the body at the corrected hip velocity ``v + omega x p``,
   at the corrected height below the trunk; swing feet travel from lift-off to the Raibert
   touchdown point on a smooth bump of ``clearance_m``;
4. stance-foot targets, in the level heading frame, are rotated into the trunk frame by the
   corrected commanded pitch (so the stance legs set body height and pitch); swing-foot
   targets by the measured roll and pitch and the measured height (so they land on the
   ground); the closed-form IK (:func:`quadwbg_ms.control.leg_ik.leg_ik`) gives joint targets;
   stance legs get a load feed-forward ``-J^T F / Kp`` (their share of the weight), without
   which each loaded leg sags, its foot slides under the hip at touchdown and the trot
   ratchets the robot backwards (measured 0.2-0.7 m/s at zero command);
   posture commands are slew-rate limited (0.15 m/s, 0.6 rad/s);
   a roll integrator (on the low-passed measured roll) tilts the stance legs against a lopsided
   load, and an online CoM-offset estimate (driven by the low-passed pitch and roll the stance
   legs need) shifts the nominal feet under the CoM -- both from the IMU attitude only;
5. the caller sends the targets to the agent's ``pd_joint_pos`` leg controller.

All state is batched over envs (no Python loops over envs); :meth:`reset` takes a mask, so
partial resets work.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from quadwbg_ms.control.gait import (
    GaitConfig,
    gait_phase_features,
    hip_planar_velocity,
    leg_phases,
    raibert_touchdown,
    swing_height,
    swing_progress,
)
from quadwbg_ms.control.leg_ik import leg_ik, leg_jacobian, nominal_foot_positions
from quadwbg_ms.robot import spec


@dataclass
class ModelBased5DConfig:
    """Gains of the model-based 5D controller."""

    gait: GaitConfig = field(default_factory=lambda: GaitConfig(period_s=0.38, duty=0.6, raibert_gain_s=0.2))
    """Gait timing and swing shape: a faster trot than the task's clock (0.45 s), with 20 % four-leg
    support and a stronger Raibert velocity feedback; against Table I these cut the falls most
    (``quadwbg eval loco --randomize-dynamics``, README "Locomotion")."""
    control_dt_s: float = 0.02
    """Control period (s): one env step at 50 Hz."""
    velocity_filter_s: float = 0.15
    """Time constant of the low-pass filter on the measured velocities (s)."""
    velocity_ki_per_s: float = 0.5
    """Integral gain on the (filtered) vx, vy, yaw-rate errors (1/s)."""
    height_ki_per_s: float = 1.0
    """Integral gain on the trunk-height error (1/s)."""
    pitch_ki_per_s: float = 3.0
    """Integral gain on the trunk-pitch error (1/s)."""
    max_velocity_correction: tuple[float, float, float] = (0.3, 0.3, 0.6)
    """Bounds of the vx (m/s), vy (m/s), yaw-rate (rad/s) integrators."""
    max_height_correction_m: float = 0.08
    max_pitch_correction_rad: float = 0.15
    height_rate_limit_m_s: float = 0.15
    """Slew-rate limit on the commanded height (m/s): a step in h becomes a ramp."""
    pitch_rate_limit_rad_s: float = 0.6
    """Slew-rate limit on the commanded pitch (rad/s)."""
    stance_width_offset_m: float = 0.08
    """Extra lateral spread of the nominal feet (m), positive = wider. With hip-width feet (0) the trot's
    diagonal support line passes up to 9 cm beside a CoM shifted 0.2 m forward (Table I) and the
    crouched body rolls over; 8 cm wider cut the Table I falls on the tuning seeds from 7/20 to 0/20
    (README "Locomotion")."""
    touchdown_depth_m: float = 0.01
    """Swing feet aim this far below the measured ground level, so they land by the end of swing (m)."""
    robot_mass_kg: float = 61.9
    """Mass the stance legs carry (the B1 + Z1 + gripper of the description) for the load feed-forward (kg)."""
    leg_kp_nm_rad: float = 600.0
    """Stiffness of the agent's leg PD drive (``quadwbg_ms.robot.agent.LEG_KP``) (Nm/rad)."""
    load_feedforward: float = 1.3
    """Scale of the stance-load feed-forward ``-J^T F / Kp`` added to the stance-leg targets (0 = off):
    without it a loaded leg sags, its foot slides forward under the hip at each touchdown and the
    trot ratchets the body backwards (measured ~0.2-0.7 m/s at zero command)."""
    roll_ki_per_s: float = 1.0
    """Integral gain on the measured trunk roll (commanded roll is 0): the stance legs are set for a
    body rolled by the integrator, which removes the sag of the more loaded side (1/s)."""
    max_roll_correction_rad: float = 0.15
    com_shift_gain: float = 0.5
    """Rate of the online CoM-offset estimate per rad of pitch / roll the stance legs need (pitch
    integrator plus pitch error, roll integrator minus roll, both low-passed) (m / (rad s)); 0 = off.
    The nominal feet, hence the Raibert touchdown points, move by the estimate, so the support
    centres under the CoM again."""
    attitude_filter_s: float = 0.3
    """Time constant of the low-pass filter on roll and on the pitch the stance legs need, which the
    roll integrator and the CoM-shift estimate use (removes the trot's within-cycle rocking) (s)."""
    max_com_shift_m: tuple[float, float] = (0.2, 0.15)
    """Bounds of the CoM-shift estimate, x and y (m)."""
    target_lead_s: float = 0.0
    """Joint targets lead the planned joint trajectory by ``lead * qdot_planned``: compensates the
    velocity lag of the position-only PD drive (Kd / Kp = 0.02 s for the B1's legs) (s)."""


@dataclass
class BaseState:
    """Measured state of the legged robot that the controller needs (world frame, batched)."""

    position_m: torch.Tensor
    """Trunk origin. Shape: (N, 3)"""
    quat_wxyz: torch.Tensor
    """Trunk orientation. Shape: (N, 4)"""
    linear_velocity_m_s: torch.Tensor
    """Trunk linear velocity, world frame. Shape: (N, 3)"""
    angular_velocity_rad_s: torch.Tensor
    """Trunk angular velocity, world frame. Shape: (N, 3)"""

    @classmethod
    def from_env(cls, env) -> BaseState:
        """Read the state of a legged QuadWBG env (``env.unwrapped`` or the env itself)."""
        u = getattr(env, "unwrapped", env)
        pose = u.base_pose
        robot = u.agent.robot
        return cls(pose.p, pose.q, robot.root_linear_velocity, robot.root_angular_velocity)


def roll_pitch_yaw(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """ZYX Euler angles (roll, pitch, yaw); pitch positive nose down. Shape: (N, 4) -> (N, 3)"""
    w, x, y, z = quat_wxyz.unbind(-1)
    roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = torch.asin((2 * (w * y - x * z)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return torch.stack([roll, pitch, yaw], dim=-1)


def heading_frame_velocity(state: BaseState) -> torch.Tensor:
    """Measured ``[vx, vy, yaw_rate]`` in the heading (yaw-only) frame. Shape: (N, 3)"""
    yaw = roll_pitch_yaw(state.quat_wxyz)[:, 2]
    c, s = torch.cos(yaw), torch.sin(yaw)
    v = state.linear_velocity_m_s
    return torch.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], state.angular_velocity_rad_s[:, 2]],
                       dim=1)


def measured_command(state: BaseState) -> torch.Tensor:
    """The achieved 5D quantities ``[vx, vy, yaw_rate, height, pitch]``. Shape: (N, 5)"""
    rpy = roll_pitch_yaw(state.quat_wxyz)
    return torch.cat([heading_frame_velocity(state), state.position_m[:, 2:3], rpy[:, 1:2]], dim=1)


class ModelBased5DController:
    """Batched model-based 5D controller; :meth:`act` returns leg joint targets.

    Args:
        num_envs: batch size N.
        cfg: gains and gait.
        device: torch device of the env's tensors.
    """

    def __init__(self, num_envs: int, cfg: ModelBased5DConfig | None = None, device=None):
        self.cfg = cfg or ModelBased5DConfig()
        self.num_envs = num_envs
        self.device = torch.device(device or "cpu")
        nominal = nominal_foot_positions(self.device)
        nominal[:, 1] += torch.sign(nominal[:, 1]) * self.cfg.stance_width_offset_m
        self.nominal_body = nominal
        self.offsets = torch.tensor(self.cfg.gait.offsets, device=self.device)
        n = num_envs
        self.phase = torch.zeros(n, device=self.device)
        self.correction = torch.zeros(n, 5, device=self.device)
        self.velocity_filtered = torch.zeros(n, 3, device=self.device)
        self.roll_correction = torch.zeros(n, device=self.device)
        self.attitude_filtered = torch.zeros(n, 2, device=self.device)
        """Low-passed [pitch the stance legs need beyond the command, measured roll] (rad)."""
        self.com_shift = torch.zeros(n, 2, device=self.device)
        """Online estimate of the CoM's planar offset from the trunk origin, level heading frame (m)."""
        self.foot_xy = self.nominal_body[None, :, :2].repeat(n, 1, 1)
        self.liftoff_xy = self.foot_xy.clone()
        self.was_stance = torch.ones(n, 4, dtype=torch.bool, device=self.device)
        self.planned_q = torch.full((n, 12), float("nan"), device=self.device)
        self.posture = torch.full((n, 2), float("nan"), device=self.device)
        """Rate-limited height and pitch command (NaN: take the measured posture at the next step)."""

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Reset the gait and integrators of the envs in ``mask`` (bool (N,) or indices; all if None)."""
        if mask is None:
            mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self.phase[mask] = 0.0
        self.correction[mask] = 0.0
        self.velocity_filtered[mask] = 0.0
        self.roll_correction[mask] = 0.0
        self.com_shift[mask] = 0.0
        self.attitude_filtered[mask] = 0.0
        self.foot_xy[mask] = self.nominal_body[:, :2]
        self.liftoff_xy[mask] = self.nominal_body[:, :2]
        self.was_stance[mask] = True
        self.planned_q[mask] = float("nan")
        self.posture[mask] = float("nan")

    def phase_features(self) -> torch.Tensor:
        """Gait-phase observation of the current clock. Shape: (N, 5)"""
        return gait_phase_features(self.phase, self.offsets, self.cfg.gait.duty)

    def act(self, command: torch.Tensor, state: BaseState) -> torch.Tensor:
        """One control step.

        Args:
            command: ``[vx, vy, yaw_rate, height, pitch]``. Shape: (N, 5)
            state: measured trunk state.

        Returns:
            Leg joint targets in spec.LEG_JOINT_NAMES order. Shape: (N, 12)
        """
        cfg, gait = self.cfg, self.cfg.gait
        dt = cfg.control_dt_s
        command = command.to(self.device, torch.float32)
        self.phase = torch.remainder(self.phase + dt / gait.period_s, 1.0)
        phi = leg_phases(self.phase, self.offsets)
        stance = phi < gait.duty
        swing_s = (phi - gait.duty) / (1.0 - gait.duty)

        measured = measured_command(state).to(self.device)
        command = self._limit_posture_rate(command, measured)
        alpha = 1.0 - float(torch.exp(torch.tensor(-dt / cfg.velocity_filter_s)))
        self.velocity_filtered += alpha * (measured[:, :3] - self.velocity_filtered)
        rpy = roll_pitch_yaw(state.quat_wxyz.to(self.device))
        self._integrate(command, measured, rpy[:, 0])
        eff = command + self.correction
        height, pitch = eff[:, 3], eff[:, 4]

        cos_p = torch.cos(pitch)[:, None]
        nominal_xy = self.nominal_body[None, :, :2].repeat(self.num_envs, 1, 1)
        nominal_xy[..., 0] = nominal_xy[..., 0] * cos_p
        nominal_xy = nominal_xy + self.com_shift[:, None, :]
        # stance: the foot stays on the ground while the body moves over it
        rel = eff[:, None, :2] + eff[:, 2, None, None] * torch.stack([-self.foot_xy[..., 1], self.foot_xy[..., 0]], -1)
        stance_xy = self.foot_xy - rel * dt
        # swing: from lift-off to the Raibert touchdown point
        lifting = ~stance & self.was_stance
        self.liftoff_xy = torch.where(lifting[..., None], self.foot_xy, self.liftoff_xy)
        hip_v = hip_planar_velocity(eff[:, :2], eff[:, 2], nominal_xy)
        touchdown = raibert_touchdown(nominal_xy, hip_v, self.velocity_filtered[:, :2] - command[:, :2], gait)
        progress = swing_progress(swing_s, *gait.planar_swing_window)[..., None]
        swing_xy = self.liftoff_xy + (touchdown - self.liftoff_xy) * progress
        self.foot_xy = torch.where(stance[..., None], stance_xy, swing_xy)
        self.was_stance = stance

        # stance legs: corrected commanded height and pitch (they set the body posture);
        # swing legs: the measured posture, so the swing foot lands where the ground is
        z_stance = (-height + spec.FOOT_RADIUS_M)[:, None].expand(-1, 4)
        z_swing = (-measured[:, 3] + spec.FOOT_RADIUS_M - cfg.touchdown_depth_m)[:, None] \
            + swing_height(swing_s, gait.clearance_m)
        p_stance = _level_to_body(torch.cat([self.foot_xy, z_stance[..., None]], dim=-1), pitch,
                                  self.roll_correction if cfg.roll_ki_per_s else None)
        p_swing = _level_to_body(torch.cat([self.foot_xy, z_swing[..., None]], dim=-1), rpy[:, 1], rpy[:, 0])
        planned = leg_ik(torch.where(stance[..., None], p_stance, p_swing))
        if cfg.load_feedforward:
            planned = planned + cfg.load_feedforward * self._load_offset(planned, stance, pitch)
        previous = torch.where(torch.isnan(self.planned_q), planned, self.planned_q)
        self.planned_q = planned
        return planned + (cfg.target_lead_s / dt) * (planned - previous)

    def _limit_posture_rate(self, command: torch.Tensor, measured: torch.Tensor) -> torch.Tensor:
        cfg, dt = self.cfg, self.cfg.control_dt_s
        self.posture = torch.where(torch.isnan(self.posture), measured[:, 3:5], self.posture)
        rate = torch.tensor([cfg.height_rate_limit_m_s, cfg.pitch_rate_limit_rad_s], device=self.device) * dt
        self.posture = self.posture + torch.maximum(torch.minimum(command[:, 3:5] - self.posture, rate), -rate)
        return torch.cat([command[:, :3], self.posture], dim=1)

    def _load_offset(self, leg_q: torch.Tensor, stance: torch.Tensor, pitch: torch.Tensor) -> torch.Tensor:
        """Joint offsets ``-J^T F / Kp`` that make the PD drive hold each stance leg's share of the weight.

        The ground force on a stance foot is the weight shared by the stance feet, vertical in the
        level frame, i.e. ``W (-sin pitch, 0, cos pitch)`` in the trunk frame. Shape: (N, 12)
        """
        n_stance = stance.float().sum(dim=1, keepdim=True).clamp(min=1.0)
        weight = self.cfg.robot_mass_kg * 9.81 / n_stance * stance.float()  # (N, 4)
        up = torch.stack([-torch.sin(pitch), torch.zeros_like(pitch), torch.cos(pitch)], dim=-1)  # (N, 3)
        force = weight[..., None] * up[:, None, :]  # (N, 4, 3)
        torque = -torch.einsum("nlij,nli->nlj", leg_jacobian(leg_q), force)  # joint torques the drive must give
        return (torque / self.cfg.leg_kp_nm_rad).reshape(-1, 12)

    def _integrate(self, command: torch.Tensor, measured: torch.Tensor, roll: torch.Tensor) -> None:
        cfg, dt = self.cfg, self.cfg.control_dt_s
        err = torch.cat([command[:, :3] - self.velocity_filtered, command[:, 3:] - measured[:, 3:]], dim=1)
        if cfg.roll_ki_per_s or cfg.com_shift_gain:
            # pitch the stance legs need beyond the command (nose down > 0 when the front is heavy) and
            # roll (left down < 0 when the left is heavy), low-passed over about a gait cycle
            need_pitch = -(self.correction[:, 4] + err[:, 4])
            alpha = 1.0 - float(torch.exp(torch.tensor(-dt / cfg.attitude_filter_s)))
            self.attitude_filtered += alpha * (torch.stack([need_pitch, roll], dim=1) - self.attitude_filtered)
            roll_f = self.attitude_filtered[:, 1]
            if cfg.roll_ki_per_s:
                self.roll_correction = (self.roll_correction - cfg.roll_ki_per_s * roll_f * dt).clamp(
                    -cfg.max_roll_correction_rad, cfg.max_roll_correction_rad)
            if cfg.com_shift_gain:
                # the CoM sits forward / left of the support centre: move the feet that way
                need = torch.stack([self.attitude_filtered[:, 0], self.roll_correction - roll_f], dim=1)
                bound = torch.tensor(cfg.max_com_shift_m, device=self.device)
                self.com_shift = torch.maximum(torch.minimum(self.com_shift + cfg.com_shift_gain * need * dt, bound),
                                               -bound)
        gains = torch.tensor([cfg.velocity_ki_per_s] * 3 + [cfg.height_ki_per_s, cfg.pitch_ki_per_s],
                             device=self.device)
        bound = torch.tensor([*cfg.max_velocity_correction, cfg.max_height_correction_m,
                              cfg.max_pitch_correction_rad], device=self.device)
        self.correction = torch.maximum(torch.minimum(self.correction + gains * err * dt, bound), -bound)


def _level_to_body(p_level: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor | None = None) -> torch.Tensor:
    """Rotate points of the level heading frame into a trunk frame pitched (and rolled).

    ``p_body = R_x(roll)^T R_y(pitch)^T p_level`` (ZYX Euler, yaw already removed).
    Shapes: (N, 4, 3), (N,), (N,) -> (N, 4, 3)
    """
    c, s = torch.cos(pitch)[:, None], torch.sin(pitch)[:, None]
    x, y, z = p_level.unbind(-1)
    x, z = c * x - s * z, s * x + c * z
    if roll is not None:
        cr, sr = torch.cos(roll)[:, None], torch.sin(roll)[:, None]
        y, z = cr * y + sr * z, -sr * y + cr * z
    return torch.stack([x, y, z], dim=-1)


__all__ = ["BaseState", "ModelBased5DConfig", "ModelBased5DController", "heading_frame_velocity",
           "measured_command", "roll_pitch_yaw"]
