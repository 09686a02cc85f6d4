"""``quadwbg eval grasp``: top-1 grasp success of the perception pipeline in simulation.

Per trial (``QuadWBG-GraspEval-v1``): one object instance of a category, at a random yaw; a
free-floating D415 at a random wrist-like viewpoint renders RGB + the IR pair; the target is
annotated from the first frame (its ground-truth mask in the RGB view, standing in for the
human annotation); the pipeline computes stereo depth, the mask and grasps; the top-ranked grasp
is executed by a free-floating copy of the gripper: pre-grasp 10 cm back along the approach,
approach, close, lift 20 cm, shake (two 3 cm cycles), hold. Success = both pads on the object
and the object > 10 cm above its rest. The same trial is repeated with the renderer's ideal
depth instead of stereo ("ideal" variant) to separate depth errors from detector errors, and
with the transparent material for bottles and cups.

Failure reasons: ``no_grasp`` (the pipeline returned none or raised), ``missed`` (not held
after closing), ``slipped`` (held after closing, lost while lifting or shaking).

Trials are appended to ``DIR/grasp_trials.jsonl`` as they finish; a rerun with the same
``--out`` skips finished trials, so an interrupted run resumes.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from quadwbg_ms.eval.report import load_finished_trials, print_table, result_header

logger = logging.getLogger(__name__)

PRE_GRASP_M = 0.10
LIFT_M = 0.20
SHAKE_M = 0.03
STEPS = dict(approach=25, close=20, lift=30, shake=40, hold=10)
VARIANTS = ("stereo", "ideal", "transparent")


@dataclass
class GraspEvalConfig:
    """Top-1 grasp success of the perception pipeline, executed by a free-floating gripper."""

    trials: int = 30
    """Trials per category and variant."""
    out: Path = Path("out/eval")
    """Output folder: grasp.json, grasp_trials.jsonl."""
    seed: int = 0
    """First seed; trial k of a category uses seed + k."""
    categories: tuple[str, ...] = ()
    """Categories to run (default: all 7)."""
    variants: tuple[str, ...] = VARIANTS
    """stereo (IR-stereo depth), ideal (renderer depth), transparent (bottles, cups; stereo)."""
    camera_resolution: str = "424x240"
    """Wrist camera resolution."""


def _step(env, action) -> None:
    """One control step without rendering observations (the grasp execution needs none)."""
    from quadwbg_ms.tasks.base import step_without_obs

    step_without_obs(env, action)


def execute_grasp(env, tcp_world: np.ndarray) -> str:
    """Run the grasp with the floating gripper; returns ``success``, ``missed`` or ``slipped``."""
    import torch

    from quadwbg_ms.robot.floating_gripper import tcp_pose_to_qpos

    u = env.unwrapped
    approach = tcp_world[:3, 0]
    poses = {}
    for name, offset in (("pre", -PRE_GRASP_M * approach), ("grasp", np.zeros(3)), ("lift", [0, 0, LIFT_M])):
        pose = tcp_world.copy()
        pose[:3, 3] += offset
        poses[name] = tcp_pose_to_qpos(torch.as_tensor(pose, dtype=torch.float64)[None])[0].numpy()
    qpos = u.agent.robot.get_qpos().clone()
    qpos[0, :6] = torch.as_tensor(poses["pre"])
    qpos[0, 6:] = 0.0425
    u.agent.robot.set_qpos(qpos)
    u.agent.robot.set_qvel(torch.zeros_like(qpos))
    u.agent.controller.reset()
    opening = 0.0425
    for s in np.linspace(0, 1, STEPS["approach"]):
        _step(env, np.append(poses["pre"] + (poses["grasp"] - poses["pre"]) * s, opening))
    for _ in range(STEPS["close"]):
        _step(env, np.append(poses["grasp"], 0.0))
    held_after_close = bool(u.agent.is_grasping(u.object)[0])
    for s in np.linspace(0, 1, STEPS["lift"]):
        _step(env, np.append(poses["grasp"] + (poses["lift"] - poses["grasp"]) * s, 0.0))
    for t in range(STEPS["shake"]):
        shaken = poses["lift"].copy()
        shaken[:2] += SHAKE_M * np.sin(2 * np.pi * 2 * t / STEPS["shake"]) * np.array([1.0, 1.0]) / np.sqrt(2)
        _step(env, np.append(shaken, 0.0))
    for _ in range(STEPS["hold"]):
        _step(env, np.append(poses["lift"], 0.0))
    if bool(u.evaluate()["success"][0]):
        return "success"
    return "slipped" if held_after_close else "missed"


def run_trial(env, perception, seed: int, variant: str) -> dict:
    """Reset, perceive, execute one trial; returns its record."""
    from quadwbg_ms.perception import Annotation, PerceptionError, grasps_to_tcp_poses
    from quadwbg_ms.perception.metrics import mask_iou
    from quadwbg_ms.perception_io import frame_from_obs, target_mask
    from quadwbg_ms.robot import spec

    obs, _ = env.reset(seed=seed)
    u = env.unwrapped
    actor_id = int(u.object._objs[0].per_scene_id)
    record = dict(seed=seed, variant=variant, object=u.object_instance[0])
    frame = frame_from_obs(obs, ideal_depth=(variant == "ideal"))
    try:
        mask, grasps = perception.reset(frame, Annotation.from_mask(target_mask(obs, actor_id, "rgb")))
        record["mask_iou"] = float(mask_iou(mask, target_mask(obs, actor_id, "depth")))
    except PerceptionError as exc:
        return dict(record, outcome="no_grasp", reason=f"{type(exc).__name__}: {exc}")
    if len(grasps) == 0:
        return dict(record, outcome="no_grasp", reason="no collision-free grasp")
    # graspnet's depth is how far the fingertips reach past the grasp point: align our fingertips
    offset = float(grasps.depths[0]) - spec.GRIPPER.fingertip_beyond_tcp_m
    tcp = grasps_to_tcp_poses(grasps[:1], frame.T_base_from_cam, approach_offset_m=offset)[0]
    record.update(grasp_width_m=float(grasps.widths[0]), grasp_score=float(grasps.scores[0]),
                  see_through=bool(getattr(perception, "last_see_through", False)))
    return dict(record, outcome=execute_grasp(env, tcp))


def run(cfg: GraspEvalConfig) -> dict:
    import gymnasium as gym
    from tqdm import tqdm

    import quadwbg_ms  # noqa: F401
    from quadwbg_ms.objects import CATEGORIES, TRANSPARENT_CATEGORIES, names_in_category
    from quadwbg_ms.perception import Perception

    if cfg.trials < 1:
        raise ValueError(f"--trials must be >= 1, got {cfg.trials}")
    categories = cfg.categories or CATEGORIES
    for c in categories:
        names_in_category(c)  # raises ValueError for an unknown category
    for v in cfg.variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown variant {v!r}; valid: {', '.join(VARIANTS)}")
    cfg.out.mkdir(parents=True, exist_ok=True)
    trials_path = cfg.out / "grasp_trials.jsonl"
    done = load_finished_trials(trials_path, lambda r: (r["variant"], r["category"], r["trial"]))
    jobs = [(v, c) for v in cfg.variants for c in categories if v != "transparent" or c in TRANSPARENT_CATEGORIES]
    perception = Perception()
    total = sum(cfg.trials for _ in jobs)
    bar = tqdm(total=total, desc="grasp trials", initial=sum(1 for k in done if (k[0], k[1]) in jobs))
    with trials_path.open("a") as log:
        for variant, category in jobs:
            names = names_in_category(category)
            todo = [k for k in range(cfg.trials) if (variant, category, k) not in done]
            for name in names:
                mine = [k for k in todo if names[k % len(names)] == name]
                if not mine:
                    continue
                env = gym.make("QuadWBG-GraspEval-v1", obs_mode="rgb+depth+segmentation", object_id=name,
                               transparent=(variant == "transparent"), camera_resolution=cfg.camera_resolution)
                try:
                    for k in mine:
                        record = dict(run_trial(env, perception, cfg.seed + k, variant), category=category, trial=k)
                        done[(variant, category, k)] = record
                        log.write(json.dumps(record) + "\n")
                        log.flush()
                        bar.update(1)
                finally:
                    env.close()
    bar.close()
    return summarise(cfg, done, jobs)


def summarise(cfg: GraspEvalConfig, done: dict, jobs) -> dict:
    per = {}
    for variant, category in jobs:
        records = [r for (v, c, k), r in done.items() if v == variant and c == category and k < cfg.trials]
        outcomes = [r["outcome"] for r in records]
        ious = [r["mask_iou"] for r in records if "mask_iou" in r]
        per.setdefault(variant, {})[category] = dict(
            trials=len(records), success_rate=float(np.mean([o == "success" for o in outcomes])) if records else 0.0,
            failures={o: outcomes.count(o) for o in ("no_grasp", "missed", "slipped")},
            mean_mask_iou=float(np.mean(ious)) if ious else None)
    summary = {}
    for variant, cats in per.items():
        rates = [100 * v["success_rate"] for v in cats.values()]
        summary[variant] = dict(mean_success_pct=float(np.mean(rates)), std_across_categories_pct=float(np.std(rates)))
    rows = []
    for category in {c for _, c in jobs}:
        row = [category]
        for variant in cfg.variants:
            v = per.get(variant, {}).get(category)
            row.append("-" if v is None else f"{100 * v['success_rate']:.1f} ({v['trials']})")
        rows.append(row)
    rows.sort(key=lambda r: r[0])
    means = [f"{summary[v]['mean_success_pct']:.1f} / {summary[v]['std_across_categories_pct']:.1f}"
             if v in summary else "-" for v in cfg.variants]
    rows.append(["mean / std", *means])
    print_table("top-1 grasp success % (trials) — QuadWBG-GraspEval-v1", ["category", *cfg.variants], rows)
    doc = dict(result_header("grasp", seeds=list(range(cfg.seed, cfg.seed + cfg.trials)), trials=cfg.trials,
                             settings={k: str(v) for k, v in asdict(cfg).items()}),
               per_category=per, summary=summary,
               paper_reference="QuadWBG's system: 81.3-91.7 % pick-up per category, std 3.46 (Table III)")
    (cfg.out / "grasp.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
