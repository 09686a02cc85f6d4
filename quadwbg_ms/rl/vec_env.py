"""rsl-rl ``VecEnv`` adapter of :class:`~quadwbg_ms.rl.planner_env.PlannerTwinEnv`."""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from quadwbg_ms.rl.planner_env import PlannerTwinEnv


class PlannerVecEnv(VecEnv):
    """Exposes the twin planner env to rsl-rl: one observation group ``policy`` (38-D) for actor and critic.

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
        return TensorDict({"policy": self._obs}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        obs, reward, done, extras = self.env.step(actions)
        self._obs = obs
        return self.get_observations(), reward, done.to(torch.long), dict(time_outs=extras["time_outs"],
                                                                          log=extras["log"])


__all__ = ["PlannerVecEnv"]
