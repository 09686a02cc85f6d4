"""Env steps/s of the QuadWBG tasks on this machine, beside ManiSkill's own PickCube-v1.

Each row: one env (ManiSkill's CPU backend), random actions, ``steps`` env steps after a
reset, wall-clock time of the steps only. Observation modes: ``state`` and the wrist
``rgb+depth+segmentation`` (RGB camera + IR pair rendered every step).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from quadwbg_ms.eval.report import print_table, result_header

ROWS = (
    ("QuadWBG-PickUp-v1", "state", 300, {}),
    ("QuadWBG-PickUp-v1", "rgb+depth+segmentation", 30, dict(camera_resolution="640x360")),
    ("QuadWBG-PickUp-v1", "rgb+depth+segmentation", 30, dict(camera_resolution="424x240")),
    ("QuadWBG-PickUp-v1", "rgb+depth+segmentation", 30, dict(camera_resolution="424x240", ir_projector=False)),
    ("PickCube-v1", "state", 300, {}),
    ("PickCube-v1", "rgb+depth+segmentation", 30, {}),
)
"""(env id, obs mode, steps, gym.make kwargs). PickCube-v1's default camera: one 128x128."""


def steps_per_second(env_id: str, obs_mode: str, steps: int, seed: int = 0, **kwargs) -> float:
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401

    env = gym.make(env_id, obs_mode=obs_mode, **kwargs)
    try:
        env.reset(seed=seed)
        env.action_space.seed(seed)
        actions = [env.action_space.sample() for _ in range(steps)]
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def run(out_dir: Path, rows=ROWS, seed: int = 0) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for env_id, obs_mode, steps, kwargs in rows:
        sps = steps_per_second(env_id, obs_mode, steps, seed=seed, **kwargs)
        results.append(dict(env_id=env_id, obs_mode=obs_mode, kwargs=kwargs, steps=steps, steps_per_s=sps,
                            ms_per_step=1000.0 / sps))
    print_table("env steps/s (CPU, 1 env, random actions)", ["env", "obs mode", "options", "steps", "steps/s",
                                                             "ms/step"],
                [[r["env_id"], r["obs_mode"], " ".join(f"{k}={v}" for k, v in r["kwargs"].items()) or "-",
                  r["steps"], f"{r['steps_per_s']:.1f}", f"{r['ms_per_step']:.1f}"] for r in results])
    doc = dict(result_header("bench_env", seeds=[seed]), rows=results)
    (out_dir / "env.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


