"""``quadwbg eval loco``: 5D command tracking of the low-level controllers in QuadWBG-Loco5D-v1.

Per controller, ``episodes`` episodes of 20 s (1000 env steps at 50 Hz), seeds ``seed + k``,
commands resampled every 5 s inside ``quadwbg_ms.control.commands``' ranges, the arm moving to
random joint targets. Figures per command dimension (vx, vy, yaw rate, height, pitch):

* ``mean_abs_error``: mean |command - achieved| over the steps at least ``settle_s`` after a
  command change, over the episodes that did not fall (instantaneous trunk velocity);
* ``mean_abs_error_gait_avg``: the same with the achieved velocities averaged over one gait
  period (removes the trot's within-cycle oscillation);
* ``fall_rate`` (fraction of episodes where the trunk fell or tipped), ``mean_torque_nm``
  (mean |tau| of the 12 leg drives, PD torque from target and state, sampled at 50 Hz).

``randomize_dynamics`` applies the task's Table I randomisation; ``randomize_only`` just some of its
factors (per-factor diagnosis, :func:`randomization`). Writes ``loco.json`` (figures, settings,
the randomisation used, seeds, episode counts, package version) and
``loco_traces.png`` (commanded vs achieved traces of the first episode).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.eval.report import print_table, result_header

logger = logging.getLogger(__name__)

DIMS = ("vx_m_s", "vy_m_s", "yaw_rate_rad_s", "height_m", "pitch_rad")
SETTLE_S = 1.0


FACTORS = {
    "friction": ("friction_range", (1.5, 1.5)),
    "base_payload": ("base_payload_kg", (0.0, 0.0)),
    "com_x": ("com_offset_x_m", (0.0, 0.0)),
    "com_yz": ("com_offset_yz_m", (0.0, 0.0)),
    "gripper_payload": ("gripper_payload_kg", (0.0, 0.0)),
    "motor_strength": ("motor_strength", (1.0, 1.0)),
    "latency": ("latency_s", (0.0, 0.0)),
}
"""Table I factors of ``Loco5DRandomization`` by short name: (field, the nominal range that switches it off)."""


def randomization(randomize_dynamics: bool, only: str = ""):
    """The task's Table I randomisation; ``only`` (comma-separated :data:`FACTORS` names, optionally
    ``name=lo:hi`` to narrow the range, e.g. ``base_payload=20:20``) keeps just those factors and
    holds the others at their nominal values (friction 1.5, no payload or offset, full strength, no
    latency). Observation noise stays on whenever the randomisation is."""
    from quadwbg_ms.tasks.loco5d import Loco5DRandomization

    if not only:
        return Loco5DRandomization(enabled=randomize_dynamics)
    kw = {field: nominal for field, nominal in FACTORS.values()}
    for item in only.split(","):
        name, _, bounds = item.strip().partition("=")
        if name not in FACTORS:
            raise ValueError(f"unknown factor {name!r}; available: {', '.join(FACTORS)}")
        field = FACTORS[name][0]
        default = getattr(Loco5DRandomization, field)
        if bounds:
            lo, _, hi = bounds.partition(":")
            default = (float(lo), float(hi or lo))
        kw[field] = default
    return Loco5DRandomization(enabled=True, **kw)


def make_env(randomize_dynamics: bool, arm_motion: bool = True, only: str = ""):
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401
    import quadwbg_ms.tasks.loco5d  # noqa: F401
    from quadwbg_ms.tasks.loco5d import Loco5DConfig

    randomize_dynamics = randomize_dynamics or bool(only)
    cfg = Loco5DConfig(arm_motion=arm_motion, randomization=randomization(randomize_dynamics, only))
    return gym.make("QuadWBG-Loco5D-v1", obs_mode="state", loco_config=cfg,
                    reconfiguration_freq=1 if randomize_dynamics else 0), cfg


def _model_based_policy(u):
    from quadwbg_ms.control.model_based import BaseState, ModelBased5DController

    ctrl = ModelBased5DController(u.num_envs, device=u.device)

    def act(reset: bool) -> torch.Tensor:
        if reset:
            ctrl.reset()
        legs = ctrl.act(u.command, BaseState.from_env(u))
        return torch.cat([legs, u.arm_target(), torch.full((u.num_envs, 1), 0.04, device=u.device)], dim=1)

    return act, asdict(ctrl.cfg)


POLICIES = {"model_based": _model_based_policy}
"""Controllers this evaluation can run: name -> factory(env.unwrapped) -> (act, config)."""


def run_episode(env, act, seed: int) -> dict:
    """One episode; returns per-step commanded / achieved arrays (T, 5), torques, fallen."""
    env.reset(seed=seed)
    u = env.unwrapped
    cmds, achieved, torques = [], [], []
    fallen = False
    from quadwbg_ms.tasks.base import CONTROL_FREQ_HZ
    from quadwbg_ms.tasks.loco5d import EPISODE_S

    for t in range(int(EPISODE_S * CONTROL_FREQ_HZ)):
        cmds.append(u.command[0].cpu().numpy().copy())
        _, _, terminated, truncated, info = env.step(act(reset=(t == 0)))
        achieved.append(u.achieved_command()[0].cpu().numpy())
        torques.append(float(u.leg_torque_nm()[0].abs().mean()))
        if bool(info["fallen"][0]):
            fallen = True
            break
    return dict(command=np.array(cmds), achieved=np.array(achieved), torque=np.array(torques), fallen=fallen)


def tracking_errors(command: np.ndarray, achieved: np.ndarray, control_hz: float, period_s: float,
                    settle_s: float = SETTLE_S) -> tuple[np.ndarray, np.ndarray]:
    """Mean |error| per dimension on settled steps: instantaneous and gait-averaged. (T, 5) -> (5,), (5,)"""
    changed = np.r_[True, np.any(command[1:] != command[:-1], axis=1)]
    last_change = np.maximum.accumulate(np.where(changed, np.arange(len(command)), 0))
    settled = (np.arange(len(command)) - last_change) >= settle_s * control_hz
    window = max(1, int(round(period_s * control_hz)))
    kernel = np.ones(window) / window
    smoothed = achieved.copy()
    for d in range(3):
        smoothed[:, d] = np.convolve(achieved[:, d], kernel, mode="same")
    settled_avg = settled & ((np.arange(len(command)) - last_change) >= settle_s * control_hz + window // 2)
    settled_avg[-(window // 2):] = False
    err = np.abs(command - achieved)[settled].mean(axis=0)
    err_avg = np.abs(command - smoothed)[settled_avg].mean(axis=0)
    return err, err_avg


def _plot(trace: dict, path: Path, control_hz: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(trace["achieved"])) / control_hz
    fig, axes = plt.subplots(5, 1, figsize=(9, 10), sharex=True)
    for d, ax in enumerate(axes):
        ax.plot(t, trace["achieved"][:, d], lw=0.8, label="achieved")
        ax.plot(t, trace["command"][: len(t), d], lw=1.5, label="commanded")
        ax.set_ylabel(DIMS[d])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("QuadWBG-Loco5D-v1, model-based controller, episode 0")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out_dir: Path, episodes: int = 20, controllers=("model_based",), seed: int = 0,
        randomize_dynamics: bool = False, randomize_only: str = "") -> dict:
    """Evaluate each controller over ``episodes`` episodes (seeds seed..seed+episodes-1);
    ``randomize_only`` restricts Table I to some factors (see :func:`randomization`)."""
    from quadwbg_ms.tasks.base import CONTROL_FREQ_HZ

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env, task_cfg = make_env(randomize_dynamics, only=randomize_only)
    randomize_dynamics = task_cfg.randomization.enabled
    results, rows = {}, []
    try:
        for name in controllers:
            if name not in POLICIES:
                raise ValueError(f"unknown controller {name!r}; available: {', '.join(POLICIES)}")
            act, ctrl_cfg = POLICIES[name](env.unwrapped)
            start = time.perf_counter()
            errs, errs_avg, torques, falls, traces = [], [], [], 0, []
            for k in range(episodes):
                tr = run_episode(env, act, seed + k)
                falls += tr["fallen"]
                torques.append(tr["torque"].mean())
                if not tr["fallen"]:
                    period = ctrl_cfg.get("gait", {}).get("period_s", task_cfg.gait.period_s)
                    e, ea = tracking_errors(tr["command"], tr["achieved"], CONTROL_FREQ_HZ, period)
                    errs.append(e)
                    errs_avg.append(ea)
                traces.append(tr)
                logger.info("%s episode %d: fallen=%s", name, k, tr["fallen"])
            err = np.mean(errs, axis=0) if errs else np.full(5, np.nan)
            err_avg = np.mean(errs_avg, axis=0) if errs_avg else np.full(5, np.nan)
            results[name] = dict(
                episodes=episodes, falls=int(falls), fall_rate=falls / episodes,
                mean_abs_error=dict(zip(DIMS, err.tolist())),
                mean_abs_error_gait_avg=dict(zip(DIMS, err_avg.tolist())),
                per_episode_error=[e.tolist() for e in errs],
                mean_torque_nm=float(np.mean(torques)), wall_s=time.perf_counter() - start, config=ctrl_cfg)
            rows.append([name, episodes, f"{falls / episodes:.2f}", *[f"{x:.3f}" for x in err],
                         *[f"{x:.3f}" for x in err_avg[:3]], f"{np.mean(torques):.1f}"])
            if name == controllers[0]:
                _plot(traces[0], out_dir / "loco_traces.png", CONTROL_FREQ_HZ)
                np.savez_compressed(out_dir / "loco_traces.npz", **{
                    f"ep{k}_{key}": tr[key] for k, tr in enumerate(traces) for key in ("command", "achieved")})
    finally:
        env.close()
    print_table("5D tracking, QuadWBG-Loco5D-v1 (|error| on settled steps; 'avg' = gait-period averaged)",
                ["controller", "episodes", "fall rate", *DIMS, "vx avg", "vy avg", "yaw avg", "|tau| Nm"], rows)
    doc = dict(result_header("eval_loco", seeds=list(range(seed, seed + episodes)), trials=episodes, settings=dict(
        episode_s=20.0, command_resample_s=task_cfg.command_resample_s, settle_s=SETTLE_S, arm_motion=True,
        randomize_dynamics=randomize_dynamics, randomize_only=randomize_only,
        randomization=asdict(task_cfg.randomization), terrain="flat")), results=results)
    (out_dir / "loco.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
    return doc


__all__ = ["DIMS", "FACTORS", "POLICIES", "randomization", "run", "run_episode", "tracking_errors"]
