"""Teacher-student training of the 5D locomotion policy: the ManiSkill adapter with real steps, PPO learning,
the distillation loss falling, checkpoints resuming.

The real ``QuadWBG-Loco5D-v1`` steps at ~100-200 control steps/s per CPU core, far too slow for a learning
curve in a unit test, so learning is shown on :class:`ContextualTrackingEnv`, a torch stand-in with the same
VecEnv interface (observation groups, 12 actions, time-outs, ``/loco/tracking_reward``); the adapter and both
runners are run on the real task as well.
"""

from __future__ import annotations

import time

import pytest
import torch
import yaml
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from quadwbg_ms.rl.loco_vec_env import PRIVILEGED_DIM, PROPRIO_DIM, make_loco_vec_env
from quadwbg_ms.rl.train_loco import (
    LocoDistillationConfig,
    LocoPPOConfig,
    TrainLocoConfig,
    load_policy,
    rsl_rl_config,
    run_train,
)

SMALL_PPO = LocoPPOConfig(num_steps_per_env=16, hidden_dims=(64, 64), encoder_hidden_dims=(32,), latent_dim=8,
                          init_noise_std=0.5, entropy_coef=0.0)
SMALL_DAGGER = LocoDistillationConfig(num_steps_per_env=16, gradient_length=16, hidden_dims=(64, 64),
                                      rnn_hidden_dim=32, learning_rate=3e-3)


class ContextualTrackingEnv(VecEnv):
    """Torch stand-in of the Loco5D VecEnv: the best action depends on the command and on a hidden per-episode
    parameter vector, which the ``privileged`` group shows exactly and ``policy`` only through noise.

    reward = exp(-4 mean_j (a_j - a*_j)^2), a* = tanh(A c + B p): c the 5-D command (resampled every step), p the 21-D
    privileged vector (drawn per episode). Episodes time out after ``episode_steps``; |a| > 6 somewhere "falls".
    """

    def __init__(self, num_envs: int = 64, episode_steps: int = 16, seed: int = 0):
        self.num_envs, self.num_actions, self.max_episode_length = num_envs, 12, episode_steps
        self.device, self.cfg = "cpu", {"env": "ContextualTrackingEnv"}
        self.gen = torch.Generator().manual_seed(seed)
        self.A = torch.randn(12, 5, generator=self.gen) / 5**0.5
        self.B = torch.randn(12, PRIVILEGED_DIM, generator=self.gen) / PRIVILEGED_DIM**0.5
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.priv = self._rand(num_envs, PRIVILEGED_DIM)
        self._new_command()

    def _rand(self, *shape):
        return 2 * torch.rand(*shape, generator=self.gen) - 1

    def _new_command(self):
        self.command = self._rand(self.num_envs, 5)
        noisy_priv = self.priv + 0.5 * self._rand(self.num_envs, PRIVILEGED_DIM)
        rest = 0.1 * self._rand(self.num_envs, PROPRIO_DIM - 5 - PRIVILEGED_DIM)
        self.proprio = torch.cat([self.command, noisy_priv, rest], dim=1)

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": self.proprio, "privileged": self.priv}, batch_size=[self.num_envs])

    def step(self, actions):
        target = torch.tanh(self.command @ self.A.T + self.priv @ self.B.T)
        reward = torch.exp(-4 * ((actions - target) ** 2).mean(dim=1))
        fell = actions.abs().amax(dim=1) > 6
        self.episode_length_buf += 1
        time_out = self.episode_length_buf >= self.max_episode_length
        done = fell | time_out
        self.priv = torch.where(done[:, None], self._rand(self.num_envs, PRIVILEGED_DIM), self.priv)
        self.episode_length_buf[done] = 0
        self._new_command()
        extras = dict(time_outs=time_out & ~fell, log={"/loco/tracking_reward": reward.mean()})
        return self.get_observations(), reward, done.long(), extras


def _mean(xs):
    return sum(xs) / len(xs)


# ---------------------------------------------------------------------------------------------- the real task


@pytest.fixture(scope="module")
def loco_env():
    """One in-process physx_cpu Loco5D env behind the adapter, 12-step episodes."""
    env = make_loco_vec_env(1, max_episode_steps=12, seed=0)
    yield env
    env.close()


def test_adapter_maps_actions_and_observations(loco_env):
    u = loco_env.vec.unwrapped
    obs = loco_env.get_observations()
    assert obs["policy"].shape == (1, PROPRIO_DIM) and obs["privileged"].shape == (1, PRIVILEGED_DIM)
    action = torch.linspace(-1, 1, 12)[None]
    arm_target = u.arm_target()[0].clone()  # what this step sends to the arm
    obs, reward, done, extras = loco_env.step(action)
    stand = u.agent.keyframe_qpos("stand")[u._leg_idx.cpu()]
    assert torch.allclose(u.last_leg_action[0], stand + 0.25 * action[0], atol=1e-6)  # 0.25 rad per unit
    assert torch.allclose(obs["policy"][0, 47:59], 0.25 * action[0], atol=1e-5)  # previous leg action, re stand
    assert torch.allclose(obs["policy"][:, :5], u.command)  # the command part carries no noise
    assert torch.allclose(obs["privileged"], u.privileged_obs())
    arm_drive = u.agent.controller.controllers["arm"]._target_qpos[0]
    assert torch.allclose(arm_drive, arm_target, atol=1e-5)  # the task, not the adapter, drives the arm
    assert reward.shape == (1,) and torch.isfinite(reward).all() and done.dtype == torch.long
    assert 0.0 < float(extras["log"]["/loco/tracking_reward"]) <= 2.5


def test_adapter_times_out_and_resets(loco_env):
    loco_env.episode_length_buf = torch.tensor([4])  # also moves the task's own time-limit clock
    ends = []
    for step in range(1, 21):
        obs, _, done, extras = loco_env.step(torch.zeros(1, 12))
        if done[0]:
            ends.append((step, bool(extras["time_outs"][0])))
            assert int(loco_env.episode_length_buf[0]) == 0
            assert int(loco_env.vec.unwrapped.elapsed_steps[0]) == 0  # the returned obs opens the next episode
            assert float(extras["log"]["/loco/tracking_reward"]) > 0.0  # read from the final step's info
    assert ends == [(8, True), (20, True)], ends  # 12 - 4 steps, then a whole 12-step episode


def test_worker_processes_batch_like_the_batched_env():
    env = make_loco_vec_env(2, max_episode_steps=6, seed=0)  # two physx_cpu worker processes (~15 s to start)
    try:
        assert not env._batched and env.get_observations()["policy"].shape == (2, PROPRIO_DIM)
        env.episode_length_buf = torch.tensor([0, 3])
        dones = []
        for _ in range(6):
            obs, reward, done, extras = env.step(torch.zeros(2, 12))
            dones.append(done.tolist())
            assert torch.isfinite(obs["policy"]).all() and torch.isfinite(reward).all()
            assert float(extras["log"]["/loco/tracking_reward"]) > 0.0  # also on the steps that end episodes
        assert dones[2] == [0, 1] and dones[5] == [1, 0], dones
        assert env.episode_length_buf.tolist() == [0, 3]
    finally:
        env.close()


def test_both_stages_run_on_the_real_task(tmp_path, loco_env):
    teacher = TrainLocoConfig(stage="teacher", iterations=2, out=tmp_path / "teacher", ppo=SMALL_PPO)
    fig = run_train(teacher, env=loco_env, command="pytest teacher")
    assert [c["iteration"] for c in fig["curve"]] == [0, 1]
    assert all(abs(c["mean_step_reward"]) < 20 and c["tracking_reward"] > 0 for c in fig["curve"])
    student = TrainLocoConfig(stage="student", iterations=2, out=tmp_path / "student", teacher=tmp_path / "teacher"
                              / "model.pt", ppo=SMALL_PPO, distillation=SMALL_DAGGER)
    fig = run_train(student, env=loco_env, command="pytest student")
    assert all(c["losses"]["action"] >= 0 and c["losses"]["latent"] >= 0 for c in fig["curve"])
    conf = yaml.safe_load((tmp_path / "teacher" / "config.yaml").read_text())
    assert conf["env"]["env_id"] == "QuadWBG-Loco5D-v1" and conf["env"]["action_scale_rad"] == 0.25
    assert conf["rsl_rl"]["obs_groups"]["actor"] == ["policy", "privileged"]
    assert load_policy(tmp_path / "student")(loco_env.get_observations()["policy"]).shape == (1, 12)


# ---------------------------------------------------------------------------------------------- learning


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
    """PPO of the teacher on the stand-in: 40 iterations x 64 envs x 16 steps (~5 s)."""
    out = tmp_path_factory.mktemp("loco") / "teacher"
    cfg = TrainLocoConfig(stage="teacher", iterations=40, seed=0, out=out, ppo=SMALL_PPO)
    t0 = time.perf_counter()
    fig = run_train(cfg, env=ContextualTrackingEnv(seed=0), command="pytest")
    return out, fig, time.perf_counter() - t0


def test_ppo_raises_the_tracking_reward(teacher_run):
    out, fig, wall_s = teacher_run
    reward = [c["mean_step_reward"] for c in fig["curve"]]
    tracking = [c["tracking_reward"] for c in fig["curve"]]
    first, last = _mean(reward[:3]), _mean(reward[-3:])
    print(f"PPO on the stand-in: reward first 3 {first:.3f}, last 3 {last:.3f}, {wall_s:.1f} s")
    assert last > 1.5 * first and last > first + 0.08, reward  # measured (seeds 0-2): 0.13-0.15 -> 0.25-0.27
    assert _mean(tracking[-3:]) > 1.5 * _mean(tracking[:3])
    for name in ("model.pt", "policy.pt", "config.yaml", "command.txt", "figures.json"):
        assert (out / name).is_file(), name


def test_distillation_loss_falls(teacher_run, tmp_path):
    teacher_out, _, _ = teacher_run
    cfg = TrainLocoConfig(stage="student", iterations=25, seed=0, out=tmp_path / "student",
                          teacher=teacher_out / "model.pt", ppo=SMALL_PPO, distillation=SMALL_DAGGER)
    t0 = time.perf_counter()
    fig = run_train(cfg, env=ContextualTrackingEnv(seed=1), command="pytest")
    loss = [c["losses"]["behavior"] for c in fig["curve"]]
    action = [c["losses"]["action"] for c in fig["curve"]]
    latent = [c["losses"]["latent"] for c in fig["curve"]]
    print(f"distillation: loss first 2 {_mean(loss[:2]):.4f}, last 2 {_mean(loss[-2:]):.4f} (action "
          f"{_mean(action[:2]):.4f} -> {_mean(action[-2:]):.4f}, latent {_mean(latent[:2]):.4f} -> "
          f"{_mean(latent[-2:]):.4f}), {time.perf_counter() - t0:.1f} s")
    # measured (seeds 0-2): loss 0.25-0.29 -> 0.04-0.06, action 0.07 -> 0.002, latent 0.18-0.22 -> 0.04-0.05
    assert _mean(loss[-2:]) < 0.4 * _mean(loss[:2]), loss
    assert _mean(action[-2:]) < 0.2 * _mean(action[:2]) and _mean(latent[-2:]) < 0.5 * _mean(latent[:2])


def test_no_latent_term_gives_rsl_rls_action_loss():
    cfg = rsl_rl_config(TrainLocoConfig(stage="student", distillation=LocoDistillationConfig(latent_loss_coef=0.0)))
    assert cfg["algorithm"]["latent_loss_coef"] == 0.0 and cfg["obs_groups"]["student"] == ["policy"]
    assert cfg["student"]["rnn_type"] == "gru"


# ---------------------------------------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("stage", ["teacher", "student"])
def test_checkpoint_round_trips_and_resume_continues(teacher_run, tmp_path, stage):
    from rsl_rl.runners import DistillationRunner, OnPolicyRunner

    teacher_out, _, _ = teacher_run
    cfg = TrainLocoConfig(stage=stage, iterations=2, seed=0, out=tmp_path / stage, teacher=teacher_out / "model.pt",
                          ppo=SMALL_PPO, distillation=SMALL_DAGGER)
    run_train(cfg, env=ContextualTrackingEnv(seed=2), command="pytest")
    saved = torch.load(tmp_path / stage / "model.pt", weights_only=False)
    assert saved["infos"]["iterations_done"] == 2 and saved["iter"] == 1
    runner_cls = OnPolicyRunner if stage == "teacher" else DistillationRunner
    runner = runner_cls(ContextualTrackingEnv(seed=3), rsl_rl_config(cfg), log_dir=None, device="cpu")
    runner.load(str(tmp_path / stage / "model.pt"))
    key = "actor_state_dict" if stage == "teacher" else "student_state_dict"
    loaded = runner.alg.get_policy().state_dict()
    assert loaded.keys() == saved[key].keys()
    assert all(torch.equal(loaded[k], saved[key][k]) for k in loaded)  # incl. the observation normaliser
    obs = ContextualTrackingEnv(seed=4).get_observations()
    policy = load_policy(tmp_path / stage)  # the TorchScript export computes what the runner's policy does
    x = torch.cat([obs["policy"], obs["privileged"]], 1) if stage == "teacher" else obs["policy"]
    runner.alg.get_policy().reset()
    assert torch.allclose(policy(x), runner.alg.get_policy()(obs), atol=1e-5)

    resumed = TrainLocoConfig(stage=stage, iterations=2, seed=0, out=tmp_path / stage,
                              resume=tmp_path / stage / "model.pt", ppo=SMALL_PPO, distillation=SMALL_DAGGER)
    fig = run_train(resumed, env=ContextualTrackingEnv(seed=2), command="pytest resume")
    assert [c["iteration"] for c in fig["curve"]] == [0, 1, 2, 3] and fig["start_iteration"] == 2
    again = torch.load(tmp_path / stage / "model.pt", weights_only=False)
    assert again["infos"]["iterations_done"] == 4 and again["iter"] == 3
    assert not all(torch.equal(again[key][k], saved[key][k]) for k in saved[key])  # it trained on


def test_student_needs_a_teacher(tmp_path):
    with pytest.raises(ValueError, match="teacher"):
        run_train(TrainLocoConfig(stage="student", out=tmp_path), env=ContextualTrackingEnv())
