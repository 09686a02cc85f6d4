"""PPO on the twin: a few iterations raise the GORM reward; the outputs are written together."""

from __future__ import annotations

import json

import pytest
import torch
import yaml

from quadwbg_ms.reach import RMConfig, cache_path, load_or_build
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.train_planner import PPOConfig, TrainPlannerConfig, load_policy, run_train

COARSE = RMConfig(voxel_size_m=0.1, num_orientations=64, num_samples=1_000_000)


@pytest.fixture(scope="module")
def rm(tmp_path_factory):
    """The cached default RM when present (loads in < 0.1 s), else a coarse one (~10 s)."""
    if cache_path(RMConfig()).exists():
        return load_or_build(RMConfig(), progress=False)
    torch.manual_seed(0)
    return load_or_build(COARSE, cache_root=tmp_path_factory.mktemp("rm"), progress=False)


def test_env_rewards_and_episode_end(rm):
    env = PlannerTwinEnv(PlannerEnvConfig(num_envs=16, pool_size=16, episode_high_level_steps=5, reward="vbc"), rm)
    for _ in range(5):
        obs, reward, done, extras = env.step(torch.zeros(16, 5))
        assert obs.shape == (16, 38) and reward.shape == (16,) and torch.isfinite(reward).all()
    assert bool(done.all()) and bool(extras["time_outs"].all())
    assert torch.isfinite(extras["final_reachability"]).all()
    assert bool((env.episode_length == 0).all())  # auto-reset


def test_few_ppo_iterations_raise_the_gorm_reward(rm, tmp_path):
    cfg = TrainPlannerConfig(reward="gorm", num_envs=256, iterations=12, pool_size=128, seed=0, out=tmp_path / "p",
                             ppo=PPOConfig(num_steps_per_env=16))
    fig = run_train(cfg, rm=rm, command="pytest")
    curve = [c["mean_step_reward"] for c in fig["curve"]]
    assert sum(curve[-3:]) / 3 > 1.5 * sum(curve[:2]) / 2, curve
    for name in ("policy.pt", "model.pt", "config.yaml", "command.txt", "figures.json", "training_curve.png"):
        assert (tmp_path / "p" / name).is_file(), name
    conf = yaml.safe_load((tmp_path / "p" / "config.yaml").read_text())
    assert conf["train"]["reward"] == "gorm" and conf["env"]["num_envs"] == 256
    assert json.loads((tmp_path / "p" / "figures.json").read_text())["iterations"] == 12
    policy = load_policy(tmp_path / "p")
    assert policy(torch.zeros(3, 38)).shape == (3, 5)
