"""``make demo``: a short perception-in-the-loop pick-up with the shipped planner, and the report.

Writes to ``--out`` (default ``out/demo``):

* the stand-and-look part (``QuadWBG-PickUp-v1`` reset, the robot stands and raises the arm):
  ``third_person.png``, ``wrist_rgb.png``, ``ir_left.png``, ``ir_right.png``, ``depth.png``
  (ideal depth of the IR-left camera, colour-mapped), ``stand.mp4``;
* ``pickup/``: one mobile pick-up per category in ``pickup_categories`` with the GORM planner,
  perception in the loop (:mod:`quadwbg_ms.eval.pickup_planner`): ``pickup.json``,
  ``pickup_trials.jsonl`` and a video per trial in ``pickup/videos/``;
* ``report/index.html`` (+ ``report.md``) built from everything under ``--out``;
* ``demo.json``: the settings and what was measured.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)


@dataclass
class DemoConfig:
    """Settings of the stand-and-look demo."""

    out: Path = Path("out/demo")
    """Output folder."""
    seed: int = 0
    """Reset seed."""
    seconds: float = 3.0
    """Simulated time to stand (s)."""
    object_category: str | None = "Cup"
    """Object category (None: any)."""
    support_height: float = 0.0
    """Support height of the object (0, 0.3, 0.75, 1.0 m)."""
    video_fps: int = 25
    pickup_categories: tuple[str, ...] = ("Ball", "Bottle", "Cup")
    """One mobile pick-up (GORM planner, perception in the loop) per category; empty: skip."""
    report: bool = True
    """Build ``report/`` from the demo's outputs."""


def colourise_depth(depth_m: np.ndarray, max_m: float = 4.0) -> np.ndarray:
    """Turbo colour map of a depth image in metres (0 = invalid, drawn black). (H, W) -> (H, W, 3) uint8."""
    import matplotlib

    valid = depth_m > 0
    norm = np.clip(depth_m / max_m, 0, 1)
    rgb = (matplotlib.colormaps["turbo"](norm)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def arm_blend(t: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Smooth-step interpolation of arm joints for t in [0, 1]."""
    s = np.clip(t, 0, 1)
    s = s * s * (3 - 2 * s)
    return start + (end - start) * s


def run_demo(cfg: DemoConfig) -> dict:
    import gymnasium as gym
    import imageio.v2 as imageio
    import torch
    from tqdm import tqdm

    import quadwbg_ms  # noqa: F401  (registers the task)
    from quadwbg_ms.robot import spec

    cfg.out.mkdir(parents=True, exist_ok=True)
    # state obs while stepping (fast); the wrist cameras render once at the end
    env = gym.make("QuadWBG-PickUp-v1", obs_mode="state_dict", render_mode="rgb_array",
                   object_category=cfg.object_category, support_height=cfg.support_height,
                   control_mode="pd_joint_pos")
    try:
        obs, _ = env.reset(seed=cfg.seed)
        u = env.unwrapped
        kf = u.agent.keyframe_qpos("stand")
        legs = kf[u.agent.joint_indices(spec.LEG_JOINT_NAMES).cpu()].numpy()
        steps = int(round(cfg.seconds * u.control_freq))
        frame_every = max(1, int(round(u.control_freq / cfg.video_fps)))
        frames, heights = [], []
        for i in tqdm(range(steps), desc="demo"):
            arm = arm_blend(np.array(i / max(steps * 0.5, 1)), spec.ARM_STOW_QPOS, spec.ARM_READY_QPOS)
            action = np.concatenate([legs, arm, [spec.GRIPPER.max_opening_m / 2]]).astype(np.float32)
            obs, _, _, _, info = env.step(torch.as_tensor(action)[None])
            heights.append(float(u.base_pose.p[0, 2]))
            if i % frame_every == 0:
                frames.append(env.render()[0].cpu().numpy())
        wrist = {k: v[0].cpu().numpy() for k, v in u._get_obs_sensor_data()["wrist"].items()}
        third = env.render()[0].cpu().numpy()
        imageio.imwrite(cfg.out / "third_person.png", third)
        imageio.imwrite(cfg.out / "wrist_rgb.png", wrist["rgb"])
        imageio.imwrite(cfg.out / "ir_left.png", wrist["ir_left"][..., 0])
        imageio.imwrite(cfg.out / "ir_right.png", wrist["ir_right"][..., 0])
        imageio.imwrite(cfg.out / "depth.png", colourise_depth(wrist["depth"][..., 0].astype(np.float32) / 1000))
        imageio.mimwrite(cfg.out / "stand.mp4", frames, fps=cfg.video_fps, macro_block_size=8)
        summary = dict(
            settings={k: str(v) for k, v in asdict(cfg).items()},
            object_instance=u.object_instance[0],
            base_height_m=dict(start=heights[0], end=heights[-1], min=min(heights), max=max(heights)),
            fallen=bool(info["fallen"][0]),
            video_frames=len(frames),
            version=quadwbg_ms.__version__,
        )
    finally:
        env.close()
    if cfg.pickup_categories:
        summary["pickup"] = run_pickup(cfg)
    if cfg.report:
        from quadwbg_ms.eval.report_html import ReportConfig, build_report

        summary["report"] = str(build_report(ReportConfig(out=cfg.out / "report", inputs=(cfg.out,), seed=cfg.seed)))
    (cfg.out / "demo.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def run_pickup(cfg: DemoConfig) -> dict:
    """One pick-up per category with the GORM planner (seed ``cfg.seed``), each recorded to a video."""
    from quadwbg_ms.eval.pickup_planner import PickupPlannerConfig, run

    doc = run(cfg.out / "pickup", 1, planners=("gorm",), categories=cfg.pickup_categories, heights=(0.0,),
              seed=cfg.seed, config=PickupPlannerConfig(video_trials=1))
    trials = [json.loads(line) for line in (cfg.out / "pickup" / "pickup_trials.jsonl").read_text().splitlines()]
    return dict(success_rate=doc["overall"]["gorm"]["mean_success_rate"],
                outcomes={t["category"]: t["outcome"] for t in trials}, videos=[t.get("video") for t in trials])
