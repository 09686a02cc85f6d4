"""rsl-rl ``VecEnv`` adapter of ``QuadWBG-Loco5D-v1`` (the low-level 5D locomotion task).

One adapter, two ways to batch the ManiSkill task (:func:`make_loco_vec_env` picks):

* one batched ManiSkill env, ``gym.make(..., num_envs=N)`` (``physx_cuda``; or ``physx_cpu`` with N = 1, in
  process), auto-reset by ManiSkill's :class:`~mani_skill.vector.wrappers.gymnasium.ManiSkillVectorEnv`;
* a ``gymnasium.vector.AsyncVectorEnv`` of N worker processes with one ``physx_cpu`` env each (ManiSkill's CPU
  backend allows one env per process).

Both are gymnasium vector envs with *same-step* auto-reset: the observation returned with ``done`` is the first
one of the next episode, which is what rsl-rl expects. Each env is wrapped in :class:`Loco5DPolicyInterface`,
so the policy interface below is the same for both, and the wrapper runs inside the workers.

Observation groups (TensorDict, batch N):

* ``policy``     (N, 64) ``proprio_obs()``: command, gravity, angular velocity, q, qdot, previous leg action,
  gait phase, with the task's Table-I latency and noise;
* ``privileged`` (N, 21) ``privileged_obs()``: base linear velocity, friction, payloads, CoM offset, motor strengths.

The teacher's actor and critic read ``["policy", "privileged"]``; the student reads ``["policy"]``.

Actions (N, 12), policy units: leg joint targets ``q = q_stand + action_scale_rad * clip(a, -action_clip,
action_clip)`` (``spec.LEG_JOINT_NAMES`` order; ``q_stand`` is the agent's ``stand`` keyframe, 0.54 m trunk
height), with ``action_scale_rad`` = 0.25 rad by default (legged_gym / walk-these-ways). The arm and gripper part of
the 19-D ``pd_joint_pos`` action holds the stand keyframe's arm joints and a half-open gripper; with
``Loco5DConfig.arm_motion`` (default) the task replaces it by its own random arm motion.

Dones: ``dones = terminated | truncated`` (terminated: the trunk fell; truncated: the episode's time limit, 1000
steps = 20 s by default); ``extras["time_outs"] = truncated & ~terminated``, so PPO bootstraps on time-outs.
``extras["log"]``: ``/loco/tracking_reward`` (mean over envs of the weighted sum of the four command-tracking
terms, the positive part of the task reward, at most 2.5 per step) and ``/loco/fallen`` (fraction of envs that fell
this step).
"""

from __future__ import annotations

from dataclasses import asdict
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from quadwbg_ms.rl import loco_rewards as R
from quadwbg_ms.robot import spec

ENV_ID = "QuadWBG-Loco5D-v1"
PROPRIO_DIM, PRIVILEGED_DIM, NUM_LEG_ACTIONS = 64, 21, 12


def tracking_reward(u) -> torch.Tensor:
    """Weighted sum of the task's four command-tracking terms (vx/vy, yaw rate, height, pitch). Shape: (N,)"""
    w, sc = u.cfg.rewards, u.cfg.reward_scales
    cmd, got = u.command, u.achieved_command()
    return (w.lin_vel_xy_tracking_exp * R.lin_vel_xy_tracking_exp(cmd[:, :2], got[:, :2], sc.lin_vel_sigma_m2_s2)
            + w.yaw_rate_tracking_exp * R.yaw_rate_tracking_exp(cmd[:, 2], got[:, 2], sc.yaw_rate_sigma_rad2_s2)
            + w.height_tracking_exp * R.height_tracking_exp(cmd[:, 3], got[:, 3], sc.height_sigma_m2)
            + w.pitch_tracking_exp * R.pitch_tracking_exp(cmd[:, 4], got[:, 4], sc.pitch_sigma_rad2))


class Loco5DPolicyInterface(gym.Wrapper):
    """A (batched) ``QuadWBG-Loco5D-v1`` env as the locomotion policy sees it.

    Takes policy actions (N, 12) (module docstring), returns observations (N, 85) = ``[proprio 64 | privileged 21]``
    and ``info["tracking_reward"]`` (N,). The env must be made with ``obs_mode="state_dict"``.

    Args:
        env: the ManiSkill env (``gym.make(ENV_ID, obs_mode="state_dict", ...)``).
        action_scale_rad: leg joint offset per policy action unit (rad).
        action_clip: bound of the policy actions (policy units).
    """

    def __init__(self, env: gym.Env, action_scale_rad: float = 0.25, action_clip: float = 5.0):
        super().__init__(env)
        u = env.unwrapped
        self.action_scale_rad, self.action_clip = action_scale_rad, action_clip
        stand = u.agent.keyframe_qpos("stand").to(u.device)
        self._stand_legs = stand[u.agent.joint_indices(spec.LEG_JOINT_NAMES).to(u.device)]
        arm = stand[u.agent.joint_indices(spec.ARM_JOINT_NAMES).to(u.device)]
        self._arm_and_gripper = torch.cat([arm, torch.tensor([spec.GRIPPER.max_opening_m / 2], device=u.device)])
        dim = PROPRIO_DIM + PRIVILEGED_DIM
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.single_action_space = gym.spaces.Box(-action_clip, action_clip, (NUM_LEG_ACTIONS,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, u.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, u.num_envs)

    @property
    def episode_steps(self) -> torch.Tensor:
        """Control steps elapsed in each env's episode (the task's time-limit clock). Shape: (N,)"""
        return self.env.unwrapped.elapsed_steps

    @episode_steps.setter
    def episode_steps(self, value) -> None:
        u = self.env.unwrapped
        u._elapsed_steps[:] = torch.as_tensor(value, device=u.device).to(u._elapsed_steps.dtype)

    def joint_targets(self, actions) -> torch.Tensor:
        """The 19-D ``pd_joint_pos`` action of policy actions. (N, 12) -> (N, 19)"""
        u = self.env.unwrapped
        a = torch.as_tensor(actions, dtype=torch.float32, device=u.device).reshape(u.num_envs, NUM_LEG_ACTIONS)
        legs = self._stand_legs + self.action_scale_rad * a.clamp(-self.action_clip, self.action_clip)
        return torch.cat([legs, self._arm_and_gripper.expand(u.num_envs, -1)], dim=1)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._flat(obs), info

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(self.joint_targets(actions))
        info["tracking_reward"] = tracking_reward(self.env.unwrapped)
        return self._flat(obs), reward, terminated, truncated, info

    @staticmethod
    def _flat(obs: dict) -> torch.Tensor:
        return torch.cat([obs["extra"]["proprio"], obs["extra"]["privileged"]], dim=1)


class _SingleCPUEnv(gym.Wrapper):
    """One ``physx_cpu`` env (N = 1) with numpy, unbatched outputs, for an ``AsyncVectorEnv`` worker."""

    def __init__(self, env: Loco5DPolicyInterface):
        super().__init__(env)
        self.observation_space = env.single_observation_space
        self.action_space = env.single_action_space

    @property
    def episode_steps(self) -> int:
        return int(self.env.episode_steps[0])

    @episode_steps.setter
    def episode_steps(self, value) -> None:
        self.env.episode_steps = int(value)

    def reset(self, *, seed=None, options=None):
        obs, _ = self.env.reset(seed=seed, options=options)
        return obs[0].cpu().numpy(), {}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(torch.as_tensor(action)[None])
        return (obs[0].cpu().numpy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                {"tracking_reward": float(info["tracking_reward"][0])})


def _make_env(env_kwargs: dict, action_scale_rad: float, action_clip: float, num_threads: int = 0) -> gym.Env:
    import quadwbg_ms.tasks.loco5d  # noqa: F401  (registers the task; also in spawned workers)

    if num_threads:
        torch.set_num_threads(num_threads)
    env = gym.make(ENV_ID, obs_mode="state_dict", **env_kwargs)
    return Loco5DPolicyInterface(env, action_scale_rad, action_clip)


def _make_worker_env(env_kwargs: dict, action_scale_rad: float, action_clip: float) -> gym.Env:
    return _SingleCPUEnv(_make_env(env_kwargs, action_scale_rad, action_clip, num_threads=1))


class LocoVecEnv(VecEnv):
    """rsl-rl view of a gymnasium vector env of :class:`Loco5DPolicyInterface` envs (module docstring).

    Args:
        vec: a ``ManiSkillVectorEnv`` over one batched env, or an ``AsyncVectorEnv`` (same-step auto-reset) of
            :class:`_SingleCPUEnv` workers; :func:`make_loco_vec_env` builds either.
        max_episode_length: the envs' time limit (control steps).
        seed: seed of the first reset.
        env_cfg: what rsl-rl's logger records as the env config.
    """

    def __init__(self, vec: gym.vector.VectorEnv, max_episode_length: int, seed: int = 0, env_cfg: dict | None = None):
        from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

        self.vec = vec
        self.num_envs = vec.num_envs
        self.num_actions = NUM_LEG_ACTIONS
        self.max_episode_length = max_episode_length
        self.cfg = env_cfg or {}
        self._batched = isinstance(vec, ManiSkillVectorEnv)
        self.device = vec.device if self._batched else torch.device("cpu")
        obs, _ = vec.reset(seed=seed)
        self._obs = self._tensor(obs).float()
        self._episode_length = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Steps into each env's episode; setting it also moves the envs' time-limit clocks. Shape: (N,)"""
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self._episode_length = value.to(self.device, torch.long).clone()
        if self._batched:
            self.vec._env.episode_steps = self._episode_length
        else:
            self.vec.set_attr("episode_steps", self._episode_length.tolist())

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": self._obs[:, :PROPRIO_DIM], "privileged": self._obs[:, PROPRIO_DIM:]},
                          batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        actions = actions.to(self.device) if self._batched else actions.detach().cpu().numpy()
        obs, reward, terminated, truncated, info = self.vec.step(actions)
        reward, terminated, truncated = (self._tensor(x) for x in (reward, terminated, truncated))
        terminated, truncated = terminated.bool(), truncated.bool()
        done = terminated | truncated
        tracking = self._step_info(info, "tracking_reward", done)
        self._obs = self._tensor(obs).float()
        self._episode_length = torch.where(done, 0, self._episode_length + 1)
        extras = dict(time_outs=truncated & ~terminated,
                      log={"/loco/tracking_reward": tracking.mean(), "/loco/fallen": terminated.float().mean()})
        return self.get_observations(), reward.float(), done.long(), extras

    def close(self) -> None:
        self.vec.close()

    def _tensor(self, x) -> torch.Tensor:
        return torch.as_tensor(x, device=self.device)

    def _step_info(self, info: dict, key: str, done: torch.Tensor) -> torch.Tensor:
        """Per-env value of a step info entry: for envs reset this step it sits in ``info["final_info"]``."""
        value = torch.zeros(self.num_envs, device=self.device)
        for source, mask in ((info, ~done), (info.get("final_info", {}), done)):
            if key in source:
                present = self._tensor(source.get("_" + key, np.ones(self.num_envs, dtype=bool))).bool()
                value = torch.where(present & (mask | self._batched), self._tensor(source[key]).float(), value)
        return value


def make_loco_vec_env(num_envs: int, sim_backend: str = "physx_cpu", seed: int = 0, loco_config=None,
                      max_episode_steps: int | None = None, action_scale_rad: float = 0.25, action_clip: float = 5.0,
                      reconfigure_each_episode: bool = True, context: str = "forkserver") -> LocoVecEnv:
    """The Loco5D task as an rsl-rl ``VecEnv``.

    ``physx_cuda`` (any N) or N = 1: one batched env in this process; ``physx_cpu`` with N > 1: N worker processes.

    Args:
        num_envs: parallel envs N.
        sim_backend: ``physx_cpu`` or ``physx_cuda``.
        seed: seed of the first reset (worker i gets ``seed + i``).
        loco_config: :class:`~quadwbg_ms.tasks.loco5d.Loco5DConfig` (default: the task's).
        max_episode_steps: time limit (control steps; default the task's 1000 = 20 s).
        action_scale_rad: leg joint offset per policy action unit (rad).
        action_clip: bound of the policy actions.
        reconfigure_each_episode: redraw the per-env dynamics of Table I (friction, payloads, CoM) at every
            episode (``reconfiguration_freq=1``; ~0.3 s per reset on CPU). Only where each env is its own scene
            (N = 1 per process); a batched GPU env draws them once per env at creation.
        context: multiprocessing start method of the workers.
    """
    from quadwbg_ms.tasks.base import CONTROL_FREQ_HZ
    from quadwbg_ms.tasks.loco5d import EPISODE_S, Loco5DConfig

    steps = max_episode_steps or int(EPISODE_S * CONTROL_FREQ_HZ)
    single = num_envs == 1 or sim_backend != "physx_cpu"
    one_scene_per_env = num_envs == 1 or not single
    env_kwargs = dict(num_envs=num_envs if single else 1, sim_backend=sim_backend, max_episode_steps=steps,
                      reconfiguration_freq=int(reconfigure_each_episode and one_scene_per_env))
    if loco_config is not None:
        env_kwargs["loco_config"] = loco_config
    if single:
        from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

        vec = ManiSkillVectorEnv(_make_env(env_kwargs, action_scale_rad, action_clip), auto_reset=True)
    else:
        fns = [partial(_make_worker_env, env_kwargs, action_scale_rad, action_clip)] * num_envs
        vec = gym.vector.AsyncVectorEnv(fns, context=context, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    cfg = dict(env_id=ENV_ID, num_envs=num_envs, sim_backend=sim_backend, workers=not single,
               max_episode_steps=steps, action_scale_rad=action_scale_rad, action_clip=action_clip,
               reconfiguration_freq=env_kwargs["reconfiguration_freq"],
               loco_config=asdict(loco_config if loco_config is not None else Loco5DConfig()))
    return LocoVecEnv(vec, steps, seed=seed, env_cfg=cfg)


__all__ = ["ENV_ID", "Loco5DPolicyInterface", "LocoVecEnv", "NUM_LEG_ACTIONS", "PRIVILEGED_DIM", "PROPRIO_DIM",
           "make_loco_vec_env", "tracking_reward"]
