"""PPO on the twin: a few iterations raise the GORM reward; the outputs are written together."""

from __future__ import annotations

import json

import pytest
import torch
import yaml

from quadwbg_ms.reach import RMConfig, cache_path, load_or_build
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.planner_rewards import GORMRewardWeights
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


def test_top_reachability_candidates_are_the_best_feasible_ones(rm):
    from dataclasses import replace

    from quadwbg_ms.reach import GORM, GORMConfig
    from quadwbg_ms.rl.grasp_targets import sample_scenes
    from quadwbg_ms.rl.planner_env import build_gorm

    scenes = sample_scenes(6, torch.Generator().manual_seed(3), (0.0, 0.75))
    cfg = PlannerEnvConfig(gorm=GORMConfig(num_candidates=8), gorm_build_candidates=128, gorm_build_proposals=1024)
    top = build_gorm(cfg, scenes.target_pose, rm, scenes.supports(), torch.Generator().manual_seed(0))
    wide_cfg = replace(cfg.gorm, num_candidates=128, num_proposals=1024)  # as build_gorm widens it
    wide = GORM.build(scenes.target_pose, rm, scenes.supports(), wide_cfg, torch.Generator().manual_seed(0))
    assert top.position_m.shape == (6, 8, 3) and bool((top.num_valid == wide.num_valid.clamp(max=8)).all())
    for e in range(6):
        n = int(wide.num_valid[e])
        if n == 0:
            continue
        best = wide.reachability[e, :n].sort(descending=True).values[: min(n, 8)]
        got = top.reachability[e, : min(n, 8)]
        assert torch.allclose(got, best), (got, best)
        assert bool((top.reachability[e] >= cfg.gorm.reachability_threshold).all())


def test_resume_continues_iterations_and_curve(rm, tmp_path):
    kw = dict(reward="vbc", num_envs=64, pool_size=32, seed=0, gorm_selection="random",
              ppo=PPOConfig(num_steps_per_env=8))
    run_train(TrainPlannerConfig(iterations=2, out=tmp_path / "a", **kw), rm=rm, command="pytest")
    fig = run_train(TrainPlannerConfig(iterations=3, out=tmp_path / "b", resume=tmp_path / "a" / "model.pt", **kw),
                    rm=rm, command="pytest")
    assert fig["iterations"] == 5 and fig["stages"] == 2 and fig["iterations_this_stage"] == 3
    assert [c["iteration"] for c in fig["curve"]] == [0, 1, 2, 3, 4]
    assert [c["stage"] for c in fig["curve"]] == [0, 0, 1, 1, 1]
    assert fig["env_steps_high_level_total"] == 5 * 8 * 64
    assert (tmp_path / "b" / "training_curve.png").is_file()
    assert (tmp_path / "b" / "command.txt").read_text() == "pytest\npytest\n"


def test_support_collision_weight_reaches_the_reward(rm):
    cfg = PlannerEnvConfig(num_envs=32, pool_size=32, episode_high_level_steps=5, heights_m=(0.75,),
                           gorm_weights=GORMRewardWeights(support_collision=-1.0))
    env = PlannerTwinEnv(cfg, rm)
    # put every body inside its table: the term is 1 everywhere and costs exactly its weight
    table = env.pool_supports.pose[env.pool_idx, 0, :3, 3]
    env.twin.reset(torch.arange(32), table[:, :2], torch.zeros(32))
    assert bool((env.support_contact() == 1.0).all())
    base = env.twin.base_pose()
    parts = env._reward_terms(base, torch.zeros(32, 5), torch.zeros(32, 5))
    free = {k: v for k, v in parts.items() if k != "support_collision"}
    weights = cfg.gorm_weights.as_dict()
    total = sum(weights[k] * v for k, v in parts.items())
    assert torch.allclose(total, sum(weights[k] * v for k, v in free.items()) - 1)
