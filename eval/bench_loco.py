"""Env steps/s of QuadWBG-Loco5D-v1 on this machine (CPU, 1 env, state obs).

Two rows: random leg actions (the task alone, as a policy's rollout sees it) and the model-based
controller in the loop (task + controller). Wall-clock time of the steps only, after a reset.
Writes ``out_dir/loco.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from quadwbg_ms.eval.report import print_table, result_header

STEPS = 300


def _make_env():
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401
    import quadwbg_ms.tasks.loco5d  # noqa: F401

    return gym.make("QuadWBG-Loco5D-v1", obs_mode="state")


def steps_per_second(controller: str, steps: int = STEPS, seed: int = 0) -> float:
    from quadwbg_ms.control.model_based import BaseState, ModelBased5DController

    env = _make_env()
    try:
        env.reset(seed=seed)
        u = env.unwrapped
        stand = u.agent.keyframe_qpos("stand")[u._leg_idx.cpu()]
        g = torch.Generator().manual_seed(seed)
        ctrl = ModelBased5DController(1)
        start = time.perf_counter()
        for _ in range(steps):
            action = torch.zeros(1, 19)
            if controller == "random":
                action[:, :12] = stand + 0.1 * torch.randn(12, generator=g)
            else:
                action[:, :12] = ctrl.act(u.command, BaseState.from_env(u))
            env.step(action)
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def run(out_dir: Path, steps: int = STEPS, seed: int = 0) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for controller in ("random", "model_based"):
        sps = steps_per_second(controller, steps, seed)
        rows.append(dict(env_id="QuadWBG-Loco5D-v1", obs_mode="state", actions=controller, steps=steps,
                         steps_per_s=sps, ms_per_step=1000.0 / sps))
    print_table("Loco5D env steps/s (CPU, 1 env, state obs)", ["env", "actions", "steps", "steps/s", "ms/step"],
                [[r["env_id"], r["actions"], r["steps"], f"{r['steps_per_s']:.1f}", f"{r['ms_per_step']:.2f}"]
                 for r in rows])
    doc = dict(result_header("bench_loco", seeds=[seed]), rows=rows)
    (out_dir / "loco.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


__all__ = ["run", "steps_per_second"]
