"""rsl-rl ``VecEnv`` adapter of :class:`~quadwbg_ms.rl.planner_env.PlannerTwinEnv`."""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from quadwbg_ms.rl.planner_env import PlannerTwinEnv
from quadwbg_ms.rl.planner_obs import OBS_SLICES

OBS_GROUPS = {"pose": {"actor": ["policy"], "critic": ["policy"]},
              "masked_depth": {"actor": ["policy", "depth"], "critic": ["critic"]}}
"""rsl-rl ``obs_groups`` per observation kind. The masked-depth critic sees the full 38-D observation
(target pose included: an asymmetric actor-critic; only the actor is exported and run)."""


def masked_depth_groups(obs: torch.Tensor, depth: torch.Tensor) -> dict[str, torch.Tensor]:
    """The masked-depth policy's groups: ``policy`` = the 38-D observation without the target pose
    (gravity, joints, last action: 26-D), ``depth`` = the image (E, 1, H, W), ``critic`` = the 38-D."""
    return {"policy": obs[:, OBS_SLICES["gravity"].start:], "depth": depth, "critic": obs}


class PlannerVecEnv(VecEnv):
    """Exposes the twin planner env to rsl-rl: one observation group ``policy`` (38-D) for actor and
    critic, or with ``obs="masked_depth"`` the groups of :func:`masked_depth_groups`.

    The episode clock is ``episode_length_buf`` (rsl-rl may randomise it at the start of learning
    to spread the resets); the wrapped env's own counter is kept in sync with it.
    """

    def __init__(self, env: PlannerTwinEnv):
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = 5
        self.max_episode_length = env.config.episode_high_level_steps
        self.device = "cpu"
        self.cfg = {"planner_env": type(env.config).__name__}
        self._obs = env.observation()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length = value.to(torch.long)

    def get_observations(self) -> TensorDict:
        if self.env.config.obs == "masked_depth":
            return TensorDict(masked_depth_groups(self._obs, self.env.masked_depth()), batch_size=[self.num_envs])
        return TensorDict({"policy": self._obs}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        obs, reward, done, extras = self.env.step(actions)
        self._obs = obs
        return self.get_observations(), reward, done.to(torch.long), dict(time_outs=extras["time_outs"],
                                                                          log=extras["log"])


__all__ = ["OBS_GROUPS", "PlannerVecEnv", "masked_depth_groups"]
