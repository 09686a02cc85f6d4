"""Teacher-student training (rsl-rl-lib 5.5) of the low-level 5D locomotion policy on ``QuadWBG-Loco5D-v1``.

    python -m quadwbg_ms.rl.train_loco --stage teacher --num-envs 4096 --sim-backend physx_cuda \\
        --device cuda --iterations 3000 --out out/loco_teacher
    python -m quadwbg_ms.rl.train_loco --stage student --teacher out/loco_teacher/model.pt \\
        --num-envs 4096 --sim-backend physx_cuda --device cuda --iterations 1000 --out out/loco_student

Stages (paper §III-A; networks in :mod:`quadwbg_ms.rl.loco_models`):

* ``teacher``: PPO (rsl-rl ``OnPolicyRunner``). Actor: privileged encoder + MLP on ``["policy", "privileged"]``;
  critic: MLP on the same groups (asymmetric information is not needed: both see the privileged state).
* ``student``: DAgger (rsl-rl ``DistillationRunner``): the student's own actions drive the rollouts, the frozen
  teacher labels them. Student: GRU over ``["policy"]`` (64-D proprioception with latency and noise) -> latent,
  MLP on ``[o_prop, latent]``. Loss ``L = |l_bar - l|^2 + |a_bar - a|^2``: rsl-rl's action term plus the latent
  term of :class:`~quadwbg_ms.rl.loco_models.LatentDistillation` (weight ``distillation.latent_loss_coef``; 0
  gives rsl-rl's action-only distillation). The teacher is loaded from ``--teacher`` (a teacher ``model.pt``).

Writes, together, to ``out``: ``model.pt`` (rsl-rl checkpoint; ``infos.iterations_done`` counts iterations over
all resumed runs), ``policy.pt`` (TorchScript: normaliser + deterministic policy; teacher ``(N, 85) -> (N, 12)``
on ``[proprio | privileged]``, student ``(N, 64) -> (N, 12)`` with its GRU state, ``reset()`` clears it),
``config.yaml`` (this config, the env settings and the resolved rsl-rl config), ``command.txt`` and
``figures.json`` (per-iteration curve, budget). ``--resume out/.../model.pt`` continues the same stage: weights,
optimiser, normalisers and the iteration count (``iterations`` more are run).

Actions are leg-joint offsets around the stand pose, 0.25 rad per unit (:mod:`quadwbg_ms.rl.loco_vec_env`).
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
from rsl_rl.env import VecEnv

from quadwbg_ms.rl.run_files import load_policy, plain

logger = logging.getLogger(__name__)
FORMAT_VERSION = 1
MODELS = "quadwbg_ms.rl.loco_models"


@dataclass
class LocoPPOConfig:
    """PPO of the teacher and the networks passed to rsl-rl."""

    num_steps_per_env: int = 24
    """Rollout length per env and iteration (control steps, 50 Hz)."""
    learning_rate: float = 1e-3
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    entropy_coef: float = 0.01
    desired_kl: float = 0.01
    max_grad_norm: float = 1.0
    init_noise_std: float = 1.0
    """Initial std of the Gaussian action distribution (policy units: 0.25 rad of leg joint each)."""
    hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Actor and critic MLP hidden layers."""
    encoder_hidden_dims: tuple[int, ...] = (64,)
    """Hidden layers of the teacher's privileged encoder."""
    latent_dim: int = 16
    """Size of the privileged latent l_bar (the student estimates it)."""


@dataclass
class LocoDistillationConfig:
    """DAgger of the GRU student."""

    num_steps_per_env: int = 24
    """Rollout length per env and iteration (control steps)."""
    learning_rate: float = 1e-3
    num_learning_epochs: int = 1
    gradient_length: int = 24
    """Steps of truncated backpropagation through the GRU; should divide epochs * num_steps_per_env."""
    max_grad_norm: float = 1.0
    latent_loss_coef: float = 1.0
    """Weight of |l_bar - l|^2 beside the action term |a_bar - a|^2 (0: action term only)."""
    init_noise_std: float = 0.05
    """Std of the student's action noise in the DAgger rollouts (policy units; not learned)."""
    hidden_dims: tuple[int, ...] = (512, 256, 128)
    """Student MLP hidden layers."""
    rnn_hidden_dim: int = 256
    rnn_num_layers: int = 1


@dataclass
class TrainLocoConfig:
    """Teacher (PPO) or student (DAgger, GRU) training of the 5D locomotion policy on QuadWBG-Loco5D-v1."""

    stage: Literal["teacher", "student"] = "teacher"
    """teacher: PPO with privileged observations; student: distillation into a GRU on proprioception."""
    num_envs: int = 1
    """Parallel envs. physx_cuda: one batched env; physx_cpu: 1 runs in this process (the fastest on 2 cores), N > 1
    runs N worker processes (worth it with more cores than envs)."""
    iterations: int = 100
    """Iterations to run in this call (a resumed run continues its count)."""
    seed: int = 0
    """Seed of torch and of the env resets."""
    out: Path = Path("out/loco_teacher")
    """Output folder."""
    resume: Path | None = None
    """Checkpoint (model.pt) of the same stage to continue from."""
    teacher: Path | None = None
    """Teacher checkpoint (model.pt of a teacher run); required for the student stage."""
    device: str = "cpu"
    """Torch device of the networks (cpu, cuda)."""
    sim_backend: Literal["physx_cpu", "physx_cuda"] = "physx_cpu"
    """ManiSkill simulation backend."""
    randomization: bool = True
    """Domain randomisation of Table I (dynamics, latency, observation noise)."""
    arm_motion: bool = True
    """Random arm motion during locomotion (the task's; off: the arm holds the stand pose)."""
    action_scale_rad: float = 0.25
    """Leg joint offset around the stand pose per policy action unit (rad)."""
    max_episode_steps: int | None = None
    """Episode time limit (control steps; default the task's 1000 = 20 s)."""
    num_threads: int = 1
    """torch CPU threads of this process."""
    save_every: int = 50
    """Write model.pt every this many iterations (and at the end)."""
    ppo: LocoPPOConfig = field(default_factory=LocoPPOConfig)
    distillation: LocoDistillationConfig = field(default_factory=LocoDistillationConfig)


def rsl_rl_config(cfg: TrainLocoConfig) -> dict:
    """The rsl-rl runner config for ``cfg`` (``OnPolicyRunner`` for the teacher, ``DistillationRunner`` else)."""
    p, d = cfg.ppo, cfg.distillation
    teacher = dict(class_name=f"{MODELS}:PrivilegedEncoderModel", hidden_dims=list(p.hidden_dims), activation="elu",
                   obs_normalization=True, encoder_hidden_dims=list(p.encoder_hidden_dims), latent_dim=p.latent_dim,
                   distribution_cfg=dict(class_name="GaussianDistribution", init_std=p.init_noise_std))
    if cfg.stage == "teacher":
        return dict(
            num_steps_per_env=p.num_steps_per_env, save_interval=10**9, check_for_nan=True,
            obs_groups={"actor": ["policy", "privileged"], "critic": ["policy", "privileged"]},
            algorithm=dict(class_name="PPO", learning_rate=p.learning_rate, num_learning_epochs=p.num_learning_epochs,
                           num_mini_batches=p.num_mini_batches, clip_param=p.clip_param, gamma=p.gamma, lam=p.lam,
                           value_loss_coef=1.0, entropy_coef=p.entropy_coef, max_grad_norm=p.max_grad_norm,
                           use_clipped_value_loss=True, schedule="adaptive", desired_kl=p.desired_kl),
            actor=teacher,
            critic=dict(class_name="MLPModel", hidden_dims=list(p.hidden_dims), activation="elu",
                        obs_normalization=True),
        )
    return dict(
        num_steps_per_env=d.num_steps_per_env, save_interval=10**9, check_for_nan=True,
        obs_groups={"student": ["policy"], "teacher": ["policy", "privileged"]},
        algorithm=dict(class_name=f"{MODELS}:LatentDistillation", learning_rate=d.learning_rate,
                       num_learning_epochs=d.num_learning_epochs, gradient_length=d.gradient_length,
                       max_grad_norm=d.max_grad_norm, loss_type="mse", latent_loss_coef=d.latent_loss_coef),
        student=dict(class_name=f"{MODELS}:GRUStudentModel", hidden_dims=list(d.hidden_dims), activation="elu",
                     obs_normalization=True, rnn_type="gru", rnn_hidden_dim=d.rnn_hidden_dim,
                     rnn_num_layers=d.rnn_num_layers, latent_dim=p.latent_dim,
                     distribution_cfg=dict(class_name="GaussianDistribution", init_std=d.init_noise_std,
                                           learn_std=False)),
        teacher=teacher,
    )


class _StatsVecEnv(VecEnv):
    """Passes a VecEnv through and sums, per iteration, the step reward, the tracking reward and the falls."""

    def __init__(self, env: VecEnv):
        self.env = env
        self.num_envs, self.num_actions, self.device = env.num_envs, env.num_actions, env.device
        self.max_episode_length, self.cfg = env.max_episode_length, env.cfg
        self.clear()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def clear(self) -> None:
        self.reward_sum, self.tracking_sum, self.falls, self.episodes, self.steps = 0.0, 0.0, 0, 0, 0

    def get_observations(self):
        return self.env.get_observations()

    def step(self, actions):
        obs, reward, done, extras = self.env.step(actions)
        self.reward_sum += float(reward.mean())
        self.tracking_sum += float(extras["log"]["/loco/tracking_reward"])
        self.falls += int((done.bool() & ~extras["time_outs"].bool()).sum())
        self.episodes += int(done.sum())
        self.steps += 1
        return obs, reward, done, extras


def _record_losses(alg) -> list[dict]:
    """Keeps the loss dict of every ``alg.update()`` (rsl-rl hands it only to its writer, off here)."""
    losses, update = [], alg.update

    def recorded():
        losses.append(update())
        return losses[-1]

    alg.update = recorded
    return losses


def make_env(cfg: TrainLocoConfig) -> VecEnv:
    """The Loco5D ``VecEnv`` of ``cfg``."""
    from quadwbg_ms.rl.loco_vec_env import make_loco_vec_env
    from quadwbg_ms.tasks.loco5d import Loco5DConfig, Loco5DRandomization

    loco = Loco5DConfig(arm_motion=cfg.arm_motion, randomization=Loco5DRandomization(enabled=cfg.randomization))
    return make_loco_vec_env(cfg.num_envs, cfg.sim_backend, seed=cfg.seed, loco_config=loco,
                             max_episode_steps=cfg.max_episode_steps, action_scale_rad=cfg.action_scale_rad,
                             reconfigure_each_episode=cfg.randomization)


def run_train(cfg: TrainLocoConfig, env: VecEnv | None = None, command: str | None = None) -> dict:
    """Trains the teacher or the student and writes the outputs (module docstring). Returns the figures dict.

    Args:
        cfg: the training config.
        env: the VecEnv to train in (default: :func:`make_env`, closed at the end); any VecEnv with the observation
            groups ``policy`` / ``privileged``, 12 actions and ``extras["log"]["/loco/tracking_reward"]``.
        command: the command line recorded in ``command.txt`` (default: ``sys.argv``).
    """
    from rsl_rl.runners import DistillationRunner, OnPolicyRunner

    if cfg.stage == "student" and cfg.teacher is None and cfg.resume is None:
        raise ValueError("the student stage needs --teacher (a teacher model.pt) or --resume")
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    own_env = env is None
    env = _StatsVecEnv(env if env is not None else make_env(cfg))
    setup_s = time.perf_counter() - t0
    train_cfg = rsl_rl_config(cfg)
    runner_cls = OnPolicyRunner if cfg.stage == "teacher" else DistillationRunner
    runner = runner_cls(env, json.loads(json.dumps(train_cfg)), log_dir=None, device=cfg.device)
    start = 0
    if cfg.resume is not None:
        infos = runner.load(str(cfg.resume), map_location=cfg.device)
        start = int((infos or {}).get("iterations_done", runner.current_learning_iteration + 1))
    elif cfg.stage == "student":
        runner.load(str(cfg.teacher), map_location=cfg.device)  # rsl-rl: an actor checkpoint fills the teacher
    losses = _record_losses(runner.alg)
    curve = _previous_curve(out, start) if cfg.resume is not None else []
    t1 = time.perf_counter()
    for it in range(start, start + cfg.iterations):
        env.clear()
        t_it = time.perf_counter()
        runner.current_learning_iteration = it
        runner.learn(1, init_at_random_ep_len=(it == start and cfg.resume is None))
        steps = max(env.steps, 1)
        row = dict(iteration=it, mean_step_reward=env.reward_sum / steps, tracking_reward=env.tracking_sum / steps,
                   episodes=env.episodes, falls=env.falls, wall_s=round(time.perf_counter() - t_it, 3),
                   losses={k: float(v) for k, v in losses[-1].items()})
        curve.append(row)
        loss_text = "  ".join(f"{k} {v:.4g}" for k, v in row["losses"].items())
        logger.info("it %d  reward %.4f  tracking %.4f  falls %d/%d  %s  %.1f s", it, row["mean_step_reward"],
                    row["tracking_reward"], row["falls"], row["episodes"], loss_text, time.perf_counter() - t1)
        if (it + 1 - start) % cfg.save_every == 0:
            runner.save(str(out / "model.pt"), infos=dict(iterations_done=it + 1, stage=cfg.stage))
    train_s = time.perf_counter() - t1
    done = start + cfg.iterations
    runner.save(str(out / "model.pt"), infos=dict(iterations_done=done, stage=cfg.stage))
    runner.export_policy_to_jit(str(out), "policy.pt")
    n_steps = cfg.iterations * train_cfg["num_steps_per_env"] * env.num_envs
    figures = dict(format_version=FORMAT_VERSION, stage=cfg.stage, iterations_done=done, start_iteration=start,
                   num_envs=env.num_envs, env_steps=n_steps, train_wall_s=round(train_s, 1),
                   setup_wall_s=round(setup_s, 1), env_steps_per_s=round(n_steps / max(train_s, 1e-9), 1),
                   torch_threads=cfg.num_threads, seed=cfg.seed, curve=curve)
    (out / "figures.json").write_text(json.dumps(figures, indent=1))
    (out / "config.yaml").write_text(yaml.safe_dump(dict(train=plain(asdict(cfg)), env=plain(env.cfg),
                                                         rsl_rl=train_cfg), sort_keys=False))
    (out / "command.txt").write_text((command or " ".join(shlex.quote(a) for a in sys.argv)) + "\n")
    if own_env:
        env.env.close()
    return figures


def _previous_curve(out: Path, start: int) -> list[dict]:
    """The curve rows before ``start`` of an earlier run into the same folder (a resumed run extends it)."""
    path = out / "figures.json"
    if not path.is_file():
        return []
    return [row for row in json.loads(path.read_text()).get("curve", []) if row["iteration"] < start]


def main() -> None:
    import tyro

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    cmd = "python -m quadwbg_ms.rl.train_loco " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    run_train(tyro.cli(TrainLocoConfig), command=cmd)


if __name__ == "__main__":
    main()


__all__ = ["LocoDistillationConfig", "LocoPPOConfig", "TrainLocoConfig", "load_policy", "make_env", "rsl_rl_config",
           "run_train"]
