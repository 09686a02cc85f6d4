"""PPO (rsl-rl-lib 5.5) training of the high-level planner on the batched kinematic twin.

    python -m quadwbg_ms.rl.train_planner --reward gorm --num-envs 2048 --iterations 300 \\
        --out assets/checkpoints/planner_gorm

Writes, together, to ``out``: ``policy.pt`` (TorchScript: obs normaliser + deterministic actor,
``(N, 38) -> (N, 5)`` normalised actions; with ``--obs masked_depth``
``(N, 26), [(N, 1, H, W)] -> (N, 5)``, see ``vec_env.masked_depth_groups``), ``model.pt`` (rsl-rl
checkpoint), ``config.yaml`` (this config and the resolved rsl-rl config), ``command.txt``,
``figures.json`` (curves, budget, final figures) and ``training_curve.png``.
"""

from __future__ import annotations

import json
import logging
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import torch
import yaml

from quadwbg_ms.reach import GORMConfig, ReachabilityMap, RMConfig, load_or_build
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.planner_rewards import GORMRewardWeights, VBCRewardWeights
from quadwbg_ms.rl.run_files import load_policy, plain
from quadwbg_ms.rl.twin_contacts import ContactBlockingConfig
from quadwbg_ms.rl.vec_env import OBS_GROUPS, PlannerVecEnv

logger = logging.getLogger(__name__)
FORMAT_VERSION = 1


@dataclass
class PPOConfig:
    """PPO and network settings passed to rsl-rl."""

    num_steps_per_env: int = 24
    """Rollout length per env and iteration (high-level steps)."""
    learning_rate: float = 1e-3
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    entropy_coef: float = 0.005
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    init_noise_std: float = 0.8
    """Initial std of the Gaussian action distribution (normalised action units)."""
    hidden_dims: tuple[int, ...] = (128, 64)
    """Actor and critic MLP hidden layers."""
    cnn_channels: tuple[int, ...] = (8, 16, 16)
    """With ``obs="masked_depth"``: output channels of the actor's depth encoder (one conv layer each)."""
    cnn_kernels: tuple[int, ...] = (5, 3, 3)
    cnn_strides: tuple[int, ...] = (2, 2, 2)


@dataclass
class TrainPlannerConfig:
    """PPO of the high-level planner on the batched base_5d twin (GORM or VBC rewards)."""

    reward: Literal["gorm", "vbc"] = "gorm"
    """Reward set: GORM (paper) or VBC approach/assistant terms (the "w/o GORM" ablation)."""
    obs: Literal["pose", "masked_depth"] = "pose"
    """Actor input: the target grasp pose (paper, 38-D) or the masked wrist depth image plus the 26-D
    proprioception (the paper's masked-depth ablation, trained with ``--reward vbc``); the critic of
    the masked-depth policy sees the 38-D observation."""
    num_envs: int = 2048
    """Parallel twin envs."""
    iterations: int = 300
    """PPO iterations."""
    seed: int = 0
    """Seed of torch, the scene pool and the resets."""
    out: Path = Path("out/planner")
    """Output folder."""
    pool_size: int = 2048
    """Targets in the scene pool (GORM built once for each, ~10 ms per target)."""
    num_threads: int = 1
    """torch CPU threads (the machine is shared)."""
    resume: Path | None = None
    """An rsl-rl ``model.pt`` to continue from (its iteration count carries on; the curve of the
    ``figures.json`` beside it is kept in front of the new one)."""
    gorm_selection: Literal["random", "top_reachability"] = "top_reachability"
    """GORM candidates: a random feasible subset or the most reachable ones (``PlannerEnvConfig``)."""
    gorm_candidates: int = 16
    """GORM candidates kept per target (``GORMConfig.num_candidates``)."""
    support_collision_weight: float = 0.0
    """Weight of the ``support_collision`` term (per step with the body touching the support; e.g.
    -1.0), added to either reward set; 0 = off."""
    body_blocked_weight: float = 0.0
    """Weight of the ``body_blocked`` term (per step the twin blocked the body; e.g. -0.5); 0 = off."""
    gorm_ik_fallback_below: int = 0
    """``GORMConfig.ik_fallback_below``: targets with fewer feasible candidates also take proposals
    that IK verifies (RM >= 0.2), so the box and table targets the RM threshold leaves without any
    candidate (8-12 %) join the pool; 0 = off (the shipped checkpoints)."""
    gorm_contact_free: bool = False
    """``PlannerEnvConfig.gorm_contact_free``: GORM candidates at which the blocked body would touch
    the support or the object (the ready arm over a table) rank after the free ones."""
    contact_blocking: bool = True
    """Block the twin's body at the support and the object (``rl.twin_contacts``; False: it drives
    through them, as the checkpoints before session 10 were trained)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)


def rsl_rl_config(cfg: TrainPlannerConfig) -> dict:
    """The rsl-rl runner config for ``cfg``."""
    p = cfg.ppo
    mlp = dict(class_name="MLPModel", hidden_dims=list(p.hidden_dims), activation="elu", obs_normalization=True)
    actor = dict(mlp)
    if cfg.obs == "masked_depth":
        actor.update(class_name="CNNModel", cnn_cfg=dict(
            output_channels=list(p.cnn_channels), kernel_size=list(p.cnn_kernels), stride=list(p.cnn_strides),
            activation="elu", flatten=True))
    return dict(
        num_steps_per_env=p.num_steps_per_env, save_interval=10**9, check_for_nan=True,
        obs_groups=OBS_GROUPS[cfg.obs],
        algorithm=dict(class_name="PPO", learning_rate=p.learning_rate, num_learning_epochs=p.num_learning_epochs,
                       num_mini_batches=p.num_mini_batches, clip_param=p.clip_param, gamma=p.gamma, lam=p.lam,
                       value_loss_coef=1.0, entropy_coef=p.entropy_coef, max_grad_norm=p.max_grad_norm,
                       use_clipped_value_loss=True, schedule="adaptive", desired_kl=p.desired_kl),
        actor=dict(actor, distribution_cfg=dict(class_name="GaussianDistribution", init_std=p.init_noise_std)),
        critic=dict(mlp),
    )


class _StatsVecEnv(PlannerVecEnv):
    """Accumulates the mean step reward and the final reachability of finished episodes."""

    def __init__(self, env: PlannerTwinEnv):
        super().__init__(env)
        self.clear()

    def clear(self) -> None:
        self.reward_sum, self.steps, self.reach = 0.0, 0, []

    def step(self, actions):
        obs, reward, done, extras = super().step(actions)
        self.reward_sum += float(reward.mean())
        self.steps += 1
        fin = extras["log"].get("/planner/final_reachability")
        if fin is not None:
            self.reach.append((float(fin), int(done.sum())))
        return obs, reward, done, extras


def run_train(cfg: TrainPlannerConfig, rm: ReachabilityMap | None = None, command: str | None = None) -> dict:
    """Trains a planner and writes the outputs (module docstring). Returns the figures dict.

    Args:
        cfg: the training config.
        rm: reachability map (default: ``load_or_build(RMConfig())``, the cached default map).
        command: the command line recorded in ``command.txt`` (default: ``sys.argv``).
    """
    from rsl_rl.runners import OnPolicyRunner

    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rm = rm if rm is not None else load_or_build(RMConfig(), progress=False)
    env_cfg = PlannerEnvConfig(num_envs=cfg.num_envs, reward=cfg.reward, obs=cfg.obs, pool_size=cfg.pool_size,
                               seed=cfg.seed,
                               gorm_selection=cfg.gorm_selection, gorm_contact_free=cfg.gorm_contact_free,
                               gorm=GORMConfig(num_candidates=cfg.gorm_candidates,
                                               ik_fallback_below=cfg.gorm_ik_fallback_below),
                               gorm_weights=GORMRewardWeights(support_collision=cfg.support_collision_weight,
                                                              body_blocked=cfg.body_blocked_weight),
                               vbc_weights=VBCRewardWeights(support_collision=cfg.support_collision_weight,
                                                            body_blocked=cfg.body_blocked_weight),
                               contacts=ContactBlockingConfig(enabled=cfg.contact_blocking))
    env = _StatsVecEnv(PlannerTwinEnv(env_cfg, rm))
    setup_s = time.perf_counter() - t0
    train_cfg = rsl_rl_config(cfg)
    runner = OnPolicyRunner(env, json.loads(json.dumps(train_cfg)), log_dir=None, device="cpu")
    curve, start, previous = [], 0, None
    if cfg.resume is not None:
        runner.load(str(cfg.resume))
        start = int(runner.current_learning_iteration) + 1  # model.pt holds its last iteration
        prev_fig = Path(cfg.resume).parent / "figures.json"
        if prev_fig.is_file():
            previous = json.loads(prev_fig.read_text())
            start = int(previous["iterations"])  # checkpoints written before resume existed hold iter 0
            curve = [dict(c, stage=c.get("stage", 0)) for c in previous["curve"] if c["iteration"] < start]
        logger.info("resumed from %s at iteration %d", cfg.resume, start)
    stage = (previous.get("stages", 1) if previous else 0)
    t1 = time.perf_counter()
    for it in range(start, start + cfg.iterations):
        env.clear()
        runner.current_learning_iteration = it  # learn(1) per call would otherwise restart at 0 (model.pt's iter)
        runner.learn(1, init_at_random_ep_len=(it == start))
        n_done = sum(n for _, n in env.reach)
        reach = sum(r * n for r, n in env.reach) / n_done if n_done else float("nan")
        curve.append(dict(iteration=it, mean_step_reward=env.reward_sum / max(env.steps, 1),
                          final_reachability=reach, episodes=n_done, stage=stage))
        if it % 10 == 0 or it == start + cfg.iterations - 1:
            logger.info("it %d  reward %.4f  final reachability %.3f (%d episodes)  %.0f s", it,
                        curve[-1]["mean_step_reward"], reach, n_done, time.perf_counter() - t1)
    train_s = time.perf_counter() - t1
    runner.current_learning_iteration = start + cfg.iterations - 1
    runner.save(str(out / "model.pt"))
    runner.export_policy_to_jit(str(out), "policy.pt")
    steps = cfg.iterations * cfg.ppo.num_steps_per_env * cfg.num_envs
    total_it = start + cfg.iterations
    tail = [c for c in curve[-10:] if c["episodes"]]
    # the earlier stages, oldest first: the resumed run's own record and the stages before it
    earlier = previous.get("previous_stages", []) + [{k: previous.get(k) for k in (
        "iterations", "num_envs", "env_steps_high_level", "train_wall_s", "seed", "gorm_selection",
        "gorm_candidates")}] if previous else []
    figures = dict(
        format_version=FORMAT_VERSION, reward=cfg.reward, obs=cfg.obs, iterations=total_it, num_envs=cfg.num_envs,
        env_steps_high_level=steps, env_steps_control=steps * 8, train_wall_s=round(train_s, 1),
        setup_wall_s=round(setup_s, 1), torch_threads=cfg.num_threads, seed=cfg.seed,
        stages=stage + 1, resumed_from=str(cfg.resume) if cfg.resume else None,
        iterations_this_stage=cfg.iterations,
        previous_stages=earlier,
        env_steps_high_level_total=steps + sum(p.get("env_steps_high_level") or 0 for p in earlier),
        gorm_selection=cfg.gorm_selection, gorm_candidates=cfg.gorm_candidates,
        final_mean_step_reward=curve[-1]["mean_step_reward"],
        final_reachability_last10=(sum(c["final_reachability"] * c["episodes"] for c in tail)
                                   / max(sum(c["episodes"] for c in tail), 1)) if tail else None,
        curve=curve)
    (out / "figures.json").write_text(json.dumps(figures, indent=1))
    (out / "config.yaml").write_text(yaml.safe_dump(dict(train=plain(asdict(cfg)), env=plain(asdict(env_cfg)),
                                                         rsl_rl=train_cfg), sort_keys=False))
    line = (command or " ".join(shlex.quote(a) for a in sys.argv)) + "\n"
    prev_cmd = Path(cfg.resume).parent / "command.txt" if cfg.resume is not None else None
    if prev_cmd is not None and prev_cmd.is_file():  # one line per stage, oldest first
        line = prev_cmd.read_text().rstrip("\n") + "\n" + line
    (out / "command.txt").write_text(line)
    _plot(curve, out / "training_curve.png", cfg.reward)
    return figures


def _plot(curve: list[dict], path: Path, reward: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [c["iteration"] for c in curve]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(it, [c["mean_step_reward"] for c in curve])
    ax[0].set(xlabel="PPO iteration", ylabel="mean reward per high-level step", title=f"reward: {reward}")
    ax[1].plot(it, [c["final_reachability"] for c in curve])
    ax[1].set(xlabel="PPO iteration", ylabel="RM reachability at episode end", ylim=(0, 1))
    for a, b in zip(curve, curve[1:]):  # resumed stages (e.g. changed settings) start at a dashed line
        if a.get("stage", 0) != b.get("stage", 0):
            for axis in ax:
                axis.axvline(b["iteration"], color="grey", ls="--", lw=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> None:
    import tyro

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    cmd = "python -m quadwbg_ms.rl.train_planner " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    run_train(tyro.cli(TrainPlannerConfig), command=cmd)


if __name__ == "__main__":
    main()


__all__ = ["PPOConfig", "TrainPlannerConfig", "load_policy", "rsl_rl_config", "run_train"]
