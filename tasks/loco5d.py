"""QuadWBG-Loco5D-v1: track 5D locomotion commands with the legged B1 + Z1 (paper §III-A)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import sapien
import torch
from mani_skill.utils.registration import register_env

from quadwbg_ms.control.commands import sample_commands
from quadwbg_ms.control.gait import GaitConfig, gait_phase_features, leg_phases
from quadwbg_ms.control.leg_ik import nominal_foot_positions
from quadwbg_ms.control.model_based import heading_frame_velocity, roll_pitch_yaw
from quadwbg_ms.rl import loco_rewards as R
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.agent import LEG_KD, LEG_KP
from quadwbg_ms.tasks.base import CONTROL_FREQ_HZ, QuadWBGBaseEnv

EPISODE_S = 20.0
ARM_TARGET_LOW = (-1.2, 0.3, -2.0, -0.8, -0.8, -1.2)
ARM_TARGET_HIGH = (1.2, 2.2, -0.3, 0.8, 0.8, 1.2)
"""Box of the random Z1 joint targets (rad), inside the URDF limits, away from the body."""


@dataclass
class Loco5DRandomization:
    """Domain randomisation of the paper's Table I (what is implemented; see the task sheet)."""

    enabled: bool = True
    friction_range: tuple[float, float] = (0.1, 3.0)
    """Foot material static = dynamic friction (PhysX averages it with the ground's)."""
    base_payload_kg: tuple[float, float] = (0.0, 20.0)
    com_offset_x_m: tuple[float, float] = (-0.20, 0.20)
    com_offset_yz_m: tuple[float, float] = (-0.15, 0.15)
    gripper_payload_kg: tuple[float, float] = (0.0, 2.0)
    motor_strength: tuple[float, float] = (0.7, 1.3)
    """Per leg joint scale of the PD error, i.e. of Kp at each 50 Hz update."""
    latency_s: tuple[float, float] = (0.005, 0.045)
    """Proprioception latency (interpolated between 50 Hz frames)."""
    gravity_noise: float = 0.05
    joint_pos_noise_rad: float = 0.01
    joint_vel_noise_rad_s: float = 1.5
    ang_vel_noise_rad_s: float = 0.20


@dataclass
class Loco5DConfig:
    """Task settings of QuadWBG-Loco5D-v1."""

    command_resample_s: float = 5.0
    """Interval between command draws (s)."""
    arm_motion: bool = True
    """Drive the Z1 to random joint targets (the task overrides the arm part of the action)."""
    arm_move_s: tuple[float, float] = (1.0, 3.0)
    """Duration of one arm move (s), uniform."""
    gait: GaitConfig = field(default_factory=GaitConfig)
    randomization: Loco5DRandomization = field(default_factory=Loco5DRandomization)
    rewards: R.Loco5DRewardWeights = field(default_factory=R.Loco5DRewardWeights)
    reward_scales: R.Loco5DRewardScales = field(default_factory=R.Loco5DRewardScales)


@register_env("QuadWBG-Loco5D-v1", max_episode_steps=int(EPISODE_S * CONTROL_FREQ_HZ))
class Loco5DEnv(QuadWBGBaseEnv):
    """**Task Description:**
    The legged B1 + Z1 tracks a 5D command ``[vx, vy, yaw_rate, height, pitch]`` (heading-frame
    m/s and rad/s, trunk height m, pitch rad positive nose down) on flat ground while the arm
    moves to random joint targets. Action: the agent's controller (``pd_joint_pos``: 12 leg
    targets, 6 arm targets, gripper); with ``arm_motion`` the task replaces the arm and gripper
    part by its own arm trajectory. 50 Hz control on a 200 Hz simulation, 20 s episodes.

    Observations (``proprio_obs()``, 64-D, latency + noise applied): command 5, projected
    gravity 3, base angular velocity 3 (body), joint positions 18 (minus the stand keyframe),
    joint velocities 18, previous leg action 12, gait phase 5 (sin of the four leg phases and
    the duty). ``privileged_obs()`` (21-D): base linear velocity 3 (body), friction 1, base
    payload 1, CoM offset 3, gripper payload 1, motor strengths 12.

    **Randomizations:**
    - robot heading uniform in [-pi, pi], position uniform in [-0.5, 0.5]^2 m
    - commands every ``command_resample_s`` (5 s): h ~ U(0.30, 0.62) m, theta ~ f(h),
      (vx, vy, omega) ~ g(h, theta) (``quadwbg_ms.control.commands``)
    - arm joint targets uniform in ``ARM_TARGET_LOW/HIGH``, reached in 1-3 s (joint-space,
      a cheap stand-in for the paper's height- and pitch-invariant spherical EE sampling)
    - Table I, drawn per env at reconfiguration (``reconfiguration_freq=1`` for per-episode
      draws): foot friction, base payload, CoM offset, gripper payload; per episode: motor
      strength, latency; per step: observation noise. Not implemented: rough terrain
      (0-0.1 m heightfield) -- the ground is flat.

    **Success Conditions:**
    - none (a tracking task); ``fail`` / ``fallen`` when the trunk falls or tips over.

    Args:
        loco_config: :class:`Loco5DConfig` (commands, arm motion, randomisation, reward weights).
    """

    def __init__(self, *args, loco_config: Loco5DConfig | None = None, **kwargs):
        self.cfg = loco_config or Loco5DConfig()
        kwargs.setdefault("robot_mode", "legged")
        if kwargs["robot_mode"] != "legged":
            raise ValueError("QuadWBG-Loco5D-v1 needs robot_mode='legged'")
        kwargs.setdefault("ir_projector", False)
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ scene

    def _load_scene(self, options: dict):
        super()._load_scene(options)
        self._randomize_dynamics()

    def _randomize_dynamics(self):
        dr, n = self.cfg.randomization, self.num_envs
        rng = self._batched_episode_rng

        def draw(bounds, size=None):
            shape = (n,) if size is None else (n, size)
            return torch.as_tensor(rng.uniform(bounds[0], bounds[1], size=size), dtype=torch.float32).reshape(shape)

        on = dr.enabled
        self.friction = draw(dr.friction_range) if on else torch.full((n,), 1.5)
        self.base_payload_kg = draw(dr.base_payload_kg) if on else torch.zeros(n)
        com = torch.cat([draw(dr.com_offset_x_m, 1), draw(dr.com_offset_yz_m, 2)], dim=1)
        self.com_offset_m = com if on else torch.zeros(n, 3)
        self.gripper_payload_kg = draw(dr.gripper_payload_kg) if on else torch.zeros(n)
        links = self.agent.robot.links_map
        for i in range(n):
            for name in spec.FOOT_LINK_NAMES:
                mat = sapien.physx.PhysxMaterial(float(self.friction[i]), float(self.friction[i]), 0.0)
                for shape in links[name]._objs[i].collision_shapes:
                    shape.physical_material = mat
            trunk = links[spec.BODY_LINK]._objs[i]
            trunk.mass = trunk.mass + float(self.base_payload_kg[i])
            trunk.cmass_local_pose = sapien.Pose(p=trunk.cmass_local_pose.p + self.com_offset_m[i].numpy(),
                                                 q=trunk.cmass_local_pose.q)
            grip = links["gripper_base"]._objs[i] if "gripper_base" in links else links["link06"]._objs[i]
            grip.mass = grip.mass + float(self.gripper_payload_kg[i])
        for name in ("friction", "base_payload_kg", "com_offset_m", "gripper_payload_kg"):
            setattr(self, name, getattr(self, name).to(self.device))

    # ------------------------------------------------------------------ episodes

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        dr = self.cfg.randomization
        with torch.device(self.device):
            b = len(env_idx)
            self.reset_robot(env_idx, torch.rand(b, 2) - 0.5, (torch.rand(b) * 2 - 1) * torch.pi)
            if not hasattr(self, "command"):
                self._allocate_buffers()
            # step-time draws (command resampling, arm goals, sensor noise) come from this generator, seeded
            # from the episode seed, so an episode does not depend on what else used torch's global RNG.
            self._step_rng.manual_seed(int(torch.randint(2**62, (1,), device="cpu")))
            self.command[env_idx] = sample_commands(b, device=self.device)
            self.gait_phase[env_idx] = 0.0
            stand = self.agent.keyframe_qpos("stand").to(self.device)
            legs = stand[self._leg_idx]
            for buf in (self.last_leg_action, self.prev_leg_action, self.prev2_leg_action):
                buf[env_idx] = legs
            self.arm_start[env_idx] = stand[self._arm_idx]
            self.arm_goal[env_idx] = stand[self._arm_idx]
            self.arm_t[env_idx] = 0.0
            self.arm_duration[env_idx] = self.cfg.arm_move_s[0]
            strength = (dr.motor_strength[0] + (dr.motor_strength[1] - dr.motor_strength[0]) * torch.rand(b, 12))
            self.motor_strength[env_idx] = strength if dr.enabled else torch.ones(b, 12)
            lat = dr.latency_s[0] + (dr.latency_s[1] - dr.latency_s[0]) * torch.rand(b)
            self.latency_steps[env_idx] = (lat if dr.enabled else torch.zeros(b)) * CONTROL_FREQ_HZ
            self._sensor_history[:, env_idx] = self._sensor_frame()[env_idx][None]

    def _allocate_buffers(self):
        n = self.num_envs
        self._leg_idx = self.agent.joint_indices(spec.LEG_JOINT_NAMES)
        self._arm_idx = self.agent.joint_indices(spec.ARM_JOINT_NAMES)
        self._obs_idx = torch.cat([self._leg_idx, self._arm_idx])
        self._default_q = self.agent.keyframe_qpos("stand").to(self.device)[self._obs_idx]
        self.command = torch.zeros(n, 5)
        self._step_rng = torch.Generator(device="cpu")
        self.gait_phase = torch.zeros(n)
        self._gait_offsets = torch.tensor(self.cfg.gait.offsets)
        self.last_leg_action, self.prev_leg_action, self.prev2_leg_action = (torch.zeros(n, 12) for _ in range(3))
        self.arm_start, self.arm_goal = torch.zeros(n, 6), torch.zeros(n, 6)
        self.arm_t, self.arm_duration = torch.zeros(n), torch.ones(n)
        self.motor_strength = torch.ones(n, 12)
        self.latency_steps = torch.zeros(n)
        self._sensor_history = torch.zeros(4, n, 42)
        """Last 4 sensor frames (gravity 3, ang vel 3, q 18, qdot 18), newest first."""

    def _step_action(self, action):
        if isinstance(action, torch.Tensor) or hasattr(action, "shape"):
            action = torch.as_tensor(action, dtype=torch.float32, device=self.device)
            action = action.reshape(self.num_envs, -1).clone()
            legs = action[:, :12]
            self.prev2_leg_action = self.prev_leg_action.clone()
            self.prev_leg_action = self.last_leg_action.clone()
            self.last_leg_action = legs.clone()
            q = self.agent.robot.get_qpos()[:, self._leg_idx]
            action[:, :12] = q + self.motor_strength * (legs - q)
            if self.cfg.arm_motion:
                action[:, 12:18] = self.arm_target()
                action[:, 18] = spec.GRIPPER.max_opening_m / 2
        return super()._step_action(action)

    def _uniform(self, *shape: int) -> torch.Tensor:
        """U(0, 1) draws from the episode-seeded step generator, on the env's device."""
        return torch.rand(*shape, generator=self._step_rng).to(self.device)

    def arm_target(self) -> torch.Tensor:
        """Current arm joint target on the straight joint-space move. Shape: (N, 6)"""
        s = (self.arm_t / self.arm_duration).clamp(0, 1)[:, None]
        return self.arm_start + s * (self.arm_goal - self.arm_start)

    def _after_control_step(self):
        dt = 1.0 / CONTROL_FREQ_HZ
        with torch.device(self.device):
            n = self.num_envs
            self.gait_phase = torch.remainder(self.gait_phase + dt / self.cfg.gait.period_s, 1.0)
            steps = self.elapsed_steps + 1  # counted after this hook
            every = int(round(self.cfg.command_resample_s * CONTROL_FREQ_HZ))
            resample = (steps % every) == 0
            if bool(resample.any()):
                fresh = sample_commands(n, generator=self._step_rng, device=self.device)
                self.command = torch.where(resample[:, None], fresh, self.command)
            self.arm_t = self.arm_t + dt
            done = self.arm_t >= self.arm_duration
            if self.cfg.arm_motion and bool(done.any()):
                low, high = torch.tensor(ARM_TARGET_LOW), torch.tensor(ARM_TARGET_HIGH)
                goal = low + (high - low) * self._uniform(n, 6)
                lo, hi = self.cfg.arm_move_s
                self.arm_start = torch.where(done[:, None], self.arm_goal, self.arm_start)
                self.arm_goal = torch.where(done[:, None], goal, self.arm_goal)
                self.arm_duration = torch.where(done, lo + (hi - lo) * self._uniform(n), self.arm_duration)
                self.arm_t = torch.where(done, torch.zeros(n), self.arm_t)
            self._sensor_history = torch.cat([self._sensor_frame()[None], self._sensor_history[:-1]], dim=0)

    # ------------------------------------------------------------------ observations

    def _sensor_frame(self) -> torch.Tensor:
        """Noise-free proprioceptive sensor readings now. Shape: (N, 42)"""
        pose = self.base_pose
        robot = self.agent.robot
        gravity = _rotate_inv(pose.q, torch.tensor([0.0, 0.0, -1.0], device=self.device).expand(self.num_envs, 3))
        ang_vel = _rotate_inv(pose.q, robot.root_angular_velocity)
        q = robot.get_qpos()[:, self._obs_idx] - self._default_q
        qd = robot.get_qvel()[:, self._obs_idx]
        return torch.cat([gravity, ang_vel, q, qd], dim=1)

    def proprio_obs(self, noise: bool = True) -> torch.Tensor:
        """The 64-D proprioceptive observation (latency and noise of Table I). Shape: (N, 64)"""
        k = self.latency_steps.clamp(0, self._sensor_history.shape[0] - 1.001)
        lo = k.floor().long()
        w = (k - lo)[:, None]
        idx = torch.arange(self.num_envs, device=self.device)
        frame = (1 - w) * self._sensor_history[lo, idx] + w * self._sensor_history[lo + 1, idx]
        dr = self.cfg.randomization
        if noise and dr.enabled:
            scale = torch.tensor([dr.gravity_noise] * 3 + [dr.ang_vel_noise_rad_s] * 3 + [dr.joint_pos_noise_rad] * 18
                                 + [dr.joint_vel_noise_rad_s] * 18, device=self.device)
            frame = frame + (2 * self._uniform(*frame.shape) - 1) * scale
        phase = gait_phase_features(self.gait_phase, self._gait_offsets.to(self.device), self.cfg.gait.duty)
        default_legs = self._default_q[:12]
        return torch.cat([self.command, frame, self.last_leg_action - default_legs, phase], dim=1)

    def privileged_obs(self) -> torch.Tensor:
        """The 21-D privileged observation. Shape: (N, 21)"""
        lin_vel = _rotate_inv(self.base_pose.q, self.agent.robot.root_linear_velocity)
        return torch.cat([lin_vel, self.friction[:, None], self.base_payload_kg[:, None], self.com_offset_m,
                          self.gripper_payload_kg[:, None], self.motor_strength], dim=1)

    def achieved_command(self) -> torch.Tensor:
        """Measured ``[vx, vy, yaw_rate, height, pitch]`` (heading frame). Shape: (N, 5)"""
        pose, robot = self.base_pose, self.agent.robot
        from quadwbg_ms.control.model_based import BaseState

        state = BaseState(pose.p, pose.q, robot.root_linear_velocity, robot.root_angular_velocity)
        rpy = roll_pitch_yaw(pose.q)
        return torch.cat([heading_frame_velocity(state), pose.p[:, 2:3], rpy[:, 1:2]], dim=1)

    def leg_torque_nm(self) -> torch.Tensor:
        """PD torques of the leg drives at the current state (Kp, Kd, 140 Nm limit). Shape: (N, 12)"""
        robot = self.agent.robot
        q, qd = robot.get_qpos()[:, self._leg_idx], robot.get_qvel()[:, self._leg_idx]
        target = q + self.motor_strength * (self.last_leg_action - q)
        return (LEG_KP * (target - q) - LEG_KD * qd).clamp(-140.0, 140.0)

    def evaluate(self):
        fallen = self.agent.is_fallen()
        return dict(fallen=fallen, fail=fallen)

    def _get_obs_extra(self, info: dict):
        obs = dict(proprio=self.proprio_obs())
        if self.obs_mode_struct.use_state:
            obs["privileged"] = self.privileged_obs()
        return obs

    # ------------------------------------------------------------------ rewards

    def reward_terms(self) -> dict[str, torch.Tensor]:
        """Every reward term, unweighted. Each Shape: (N,)"""
        sc, gait = self.cfg.reward_scales, self.cfg.gait
        pose, robot = self.base_pose, self.agent.robot
        achieved = self.achieved_command()
        lin_vel_b = _rotate_inv(pose.q, robot.root_linear_velocity)
        ang_vel_b = _rotate_inv(pose.q, robot.root_angular_velocity)
        feet = [robot.links_map[n] for n in spec.FOOT_LINK_NAMES]
        yaw = roll_pitch_yaw(pose.q)[:, 2]
        c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        rel = torch.stack([f.pose.p - pose.p for f in feet], dim=1)
        foot_xy = torch.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], dim=-1)
        foot_z = torch.stack([f.pose.p[:, 2] for f in feet], dim=1) - spec.FOOT_RADIUS_M
        foot_vel = torch.stack([f.linear_velocity for f in feet], dim=1)
        phi = leg_phases(self.gait_phase, self._gait_offsets.to(self.device))
        stance = phi < gait.duty
        swing_s = ((phi - gait.duty) / (1 - gait.duty)).clamp(0, 1)
        nominal = nominal_foot_positions(self.device)[None, :, :2]
        cmd = self.command
        hip_v = cmd[:, None, :2] + cmd[:, 2, None, None] * torch.stack([-nominal[..., 1], nominal[..., 0]], -1)
        frac = torch.where(stance, 0.5 - phi / gait.duty, swing_s - 0.5)
        target_xy = nominal + hip_v * gait.stance_s * frac[..., None]
        forces = robot.get_net_contact_forces(spec.FOOT_LINK_NAMES)
        torque = self.leg_torque_nm()
        return dict(
            lin_vel_xy_tracking_exp=R.lin_vel_xy_tracking_exp(cmd[:, :2], achieved[:, :2], sc.lin_vel_sigma_m2_s2),
            yaw_rate_tracking_exp=R.yaw_rate_tracking_exp(cmd[:, 2], achieved[:, 2], sc.yaw_rate_sigma_rad2_s2),
            height_tracking_exp=R.height_tracking_exp(cmd[:, 3], achieved[:, 3], sc.height_sigma_m2),
            pitch_tracking_exp=R.pitch_tracking_exp(cmd[:, 4], achieved[:, 4], sc.pitch_sigma_rad2),
            vertical_velocity_l2=R.vertical_velocity_l2(lin_vel_b),
            roll_pitch_rate_l2=R.roll_pitch_rate_l2(ang_vel_b),
            raibert_foot_placement_l2=R.raibert_foot_placement_l2(foot_xy, target_xy),
            swing_foot_clearance_l2=R.swing_foot_clearance_l2(
                foot_z, torch.sin(torch.pi * swing_s) * gait.clearance_m, ~stance),
            action_rate_l2=R.action_rate_l2(self.last_leg_action, self.prev_leg_action),
            action_smoothness_l2=R.action_smoothness_l2(self.last_leg_action, self.prev_leg_action,
                                                        self.prev2_leg_action),
            swing_contact_force_exp=R.swing_contact_force_exp(forces, ~stance, sc.contact_force_sigma_n),
            stance_foot_velocity_exp=R.stance_foot_velocity_exp(foot_vel, stance, sc.foot_velocity_sigma_m_s),
            mechanical_power_abs=R.mechanical_power_abs(torque, robot.get_qvel()[:, self._leg_idx]),
            fallen=self.agent.is_fallen().float(),
        )

    def compute_dense_reward(self, obs, action, info: dict):
        weights = self.cfg.rewards.as_dict()
        terms = self.reward_terms()
        return sum(weights[k] * v for k, v in terms.items())

    def compute_normalized_dense_reward(self, obs, action, info: dict):
        w = self.cfg.rewards
        positive = w.lin_vel_xy_tracking_exp + w.yaw_rate_tracking_exp + w.height_tracking_exp + w.pitch_tracking_exp
        return self.compute_dense_reward(obs, action, info) / positive

    def config_dict(self) -> dict:
        return asdict(self.cfg)


def _rotate_inv(quat_wxyz: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate world vectors into the body frame: R(q)^T v. (N, 4), (N, 3) -> (N, 3)"""
    w, xyz = quat_wxyz[:, :1], -quat_wxyz[:, 1:]
    t = 2 * torch.cross(xyz, v, dim=1)
    return v + w * t + torch.cross(xyz, t, dim=1)


__all__ = ["EPISODE_S", "Loco5DConfig", "Loco5DEnv", "Loco5DRandomization"]
