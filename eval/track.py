"""``quadwbg eval track``: mask IoU of the perception's tracker on rendered camera trajectories.

Per trajectory (``QuadWBG-PickUp-v1``, ``base_5d`` mode, the robot 1.5-3 m from the object, as in
the pick-up benchmark): a scripted body motion walks toward the object while the body height and
pitch oscillate and, once near, the body sways sideways; the look-at controller keeps the wrist
camera on the object's true centre (the motion is the test harness, so it may use ground truth).
A wrist frame is rendered every ``steps_per_frame`` control steps (50 Hz). The first frame is
annotated with the ground-truth mask (the paper's one human annotation); from then on the
pipeline sees only IR-stereo depth and RGB (``Perception`` with grasp detection off).

Scored per frame against the renderer's segmentation of the IR-left view: the IoU of the tracked
mask, over the frames where the target is in view. A frame where the tracker has lost the target
while the target is in view scores 0, and so do all later in-view frames of that trajectory (no
re-annotation: a lost target stays lost). The table gives the mean IoU per category, the share
of frames on small targets (< ``small_px`` ground-truth pixels), the IoU on the others, and the
losses. Trajectories append to ``DIR/track_trajectories.jsonl``; a rerun skips finished ones.
``DIR/track_frames/*.png`` shows four frames of each trajectory (true mask red, tracked green).
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from quadwbg_ms.eval.report import load_finished_trials, print_table, result_header
from quadwbg_ms.objects import CATEGORIES

__all__ = ["TrackEvalConfig", "TrajectoryScript", "run", "run_trajectory", "script_command"]

logger = logging.getLogger(__name__)

@dataclass(frozen=True)
class TrajectoryScript:
    """The scripted body motion of one trajectory (all in the body frame, SI units)."""

    approach_speed_mps: float = 0.5
    """Largest forward speed while approaching."""
    stop_distance_m: float = 0.8
    """Trunk-to-object distance the approach slows down to (then the sideways sway takes over)."""
    yaw_gain: float = 2.0
    """Yaw rate per rad of bearing to the object (clipped to ±0.8 rad/s)."""
    sway_mps: float = 0.15
    """Amplitude of the sideways velocity once near."""
    sway_period_s: float = 3.0
    height_amplitude_m: float = 0.05
    height_period_s: float = 3.5
    pitch_amplitude_rad: float = 0.12
    pitch_period_s: float = 5.0


@dataclass
class TrackEvalConfig:
    """Mask tracking on rendered camera trajectories (IoU vs the renderer's segmentation)."""

    out: Path = Path("out/eval")
    """Output folder; writes track.json, track_trajectories.jsonl and track_iou.png."""
    trajectories_per_category: int = 1
    """Trajectories per category and height (each a fresh reset with its own seed)."""
    frames: int = 100
    """Frames per trajectory (the first is the annotated one and is not scored)."""
    steps_per_frame: int = 4
    """Control steps (50 Hz) between two frames: 4 = 12.5 Hz, the pick-up benchmark's rate."""
    categories: tuple[str, ...] = CATEGORIES
    heights: tuple[float, ...] = (0.0, 0.75)
    """Support heights (m) of the trajectories (0 = floor)."""
    seed: int = 0
    """Trajectory k of a (category, height) uses seed + k."""
    small_px: int = 200
    """Ground-truth masks below this many pixels count as small (far) targets in the table."""
    camera_resolution: str = "424x240"
    """Wrist D415 resolution (640x360, 424x240 or 1280x720)."""
    script: TrajectoryScript = field(default_factory=TrajectoryScript)


def script_command(t_s: float, distance_m: float, bearing_rad: float, nominal_height_m: float,
                   script: TrajectoryScript) -> torch.Tensor:
    """The scripted 5D command ``[vx, vy, yaw rate, h, pitch]`` at time ``t_s``. Shape: (5,)."""
    s = script
    near = distance_m < s.stop_distance_m + 0.2
    vx = float(np.clip(0.8 * (distance_m - s.stop_distance_m), -0.2, s.approach_speed_mps)) * math.cos(bearing_rad)
    vy = s.sway_mps * math.sin(2 * math.pi * t_s / s.sway_period_s) if near else 0.0
    yaw = float(np.clip(s.yaw_gain * bearing_rad, -0.8, 0.8))
    h = nominal_height_m + s.height_amplitude_m * math.sin(2 * math.pi * t_s / s.height_period_s)
    pitch = s.pitch_amplitude_rad * math.sin(2 * math.pi * t_s / s.pitch_period_s)
    return torch.tensor([vx, vy, yaw, h, pitch], dtype=torch.float32)


def _overlay(rgb: np.ndarray, mask: np.ndarray | None, truth: np.ndarray, caption: str) -> np.ndarray:
    """RGB (depth view) with the true mask's outline in red and the tracked one in green."""
    import cv2

    img = np.ascontiguousarray(rgb[..., :3]).copy()
    for m, colour in ((truth, (255, 0, 0)), (mask, (0, 255, 0))):
        if m is not None and m.any():
            contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(img, contours, -1, colour, 1)
    cv2.putText(img, caption, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1, cv2.LINE_AA)
    return img


def run_trajectory(env, tracker, perception, seed: int, cfg: TrackEvalConfig,
                   snapshot_frames: tuple[int, ...] = ()) -> dict:
    """One trajectory; returns its record (per-frame IoU and ground-truth areas included) and, under
    the key ``snapshots``, overlay images (H, W, 3) of the frames listed in ``snapshot_frames``."""
    from quadwbg_ms.perception import Annotation, EmptyCloudError, TargetOutOfViewError
    from quadwbg_ms.perception.metrics import mask_iou
    from quadwbg_ms.perception_io import frame_from_obs, target_mask
    from quadwbg_ms.robot import spec
    from quadwbg_ms.tasks.base import step_without_obs

    env.reset(seed=seed)
    u = env.unwrapped
    actor_id = int(u.object._objs[0].per_scene_id)
    arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
    centre = u.object_centre().cpu().to(torch.float64)

    def body_pose() -> torch.Tensor:
        return u.base_pose.to_transformation_matrix()[0].cpu().to(torch.float64)

    def centre_in_body() -> torch.Tensor:
        return (torch.linalg.inv(body_pose()) @ torch.cat([centre[0], torch.ones(1, dtype=torch.float64)]))[None, :3]

    q = tracker.converge(torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float64)[None], centre_in_body(),
                         steps=400).qpos
    qpos = u.agent.robot.get_qpos().clone()
    qpos[0, arm_idx] = q[0].float()
    u.agent.robot.set_qpos(qpos)
    fingers = spec.GRIPPER.max_opening_m / 2
    record = dict(seed=seed, object=u.object_instance[0])
    ious, areas, lost_at, out_of_view, snapshots = [], [], None, 0, []
    t0 = time.perf_counter()
    for k in range(cfg.frames):
        if k > 0:
            for j in range(cfg.steps_per_frame):
                t_s = ((k - 1) * cfg.steps_per_frame + j) * 0.02
                rel = centre_in_body()
                command = script_command(t_s, float(rel[0, :2].norm()), math.atan2(float(rel[0, 1]), float(rel[0, 0])),
                                         spec.NOMINAL_BASE_HEIGHT_M, cfg.script)
                q = tracker.step(q, rel).qpos
                step_without_obs(u, torch.cat([command, q[0].float(), torch.tensor([fingers])]))
        obs = u.get_obs()
        frame = frame_from_obs(obs, world_from_base=body_pose().numpy())
        truth = target_mask(obs, actor_id, "depth")
        if k == 0:
            perception.reset(frame, Annotation.from_mask(target_mask(obs, actor_id, "rgb")))
            continue
        if not truth.any():
            out_of_view += 1
            continue
        if lost_at is None:
            try:
                mask, _ = perception.step(frame)
            except EmptyCloudError:
                mask = perception.tracker.mask
            except TargetOutOfViewError as exc:
                lost_at, mask = k, None
                record["lost_reason"] = str(exc)
        else:
            mask = None
        ious.append(0.0 if mask is None else float(mask_iou(mask, truth)))
        areas.append(int(truth.sum()))
        if k in snapshot_frames and perception.last_output is not None:
            snapshots.append(_overlay(perception.last_output.rgb_in_depth_view, mask, truth,
                                      f"frame {k}  IoU {ious[-1]:.2f}"))
    return dict(record, ious=ious, gt_areas_px=areas, lost_at_frame=lost_at, frames_out_of_view=out_of_view,
                mean_iou=float(np.mean(ious)) if ious else None, seconds=time.perf_counter() - t0,
                snapshots=snapshots)


def _run_group(category: str, height: float, seeds: list[int], cfg: TrackEvalConfig, on_record) -> None:
    from dataclasses import replace

    import gymnasium as gym

    import quadwbg_ms  # noqa: F401
    from quadwbg_ms.control.manipulation import LookAtTracker
    from quadwbg_ms.perception import Perception, PerceptionConfig
    from quadwbg_ms.reach import ArmChain, RMConfig, load_or_build
    from quadwbg_ms.robot import spec

    tracker = LookAtTracker.from_rm(ArmChain.from_kinematics(),
                                    load_or_build(RMConfig(ee_frame=spec.CAMERA_LINK), progress=False))
    env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", object_category=category,
                   support_height=height, camera_resolution=cfg.camera_resolution,
                   robot_mode="base_5d", control_mode="base_5d")
    snapshot_frames = tuple(int(round(x)) for x in np.linspace(1, cfg.frames - 1, 4))
    try:
        for s in seeds:
            perception = Perception(replace(PerceptionConfig(), detect_grasps=False))
            record = run_trajectory(env, tracker, perception, s, cfg, snapshot_frames)
            on_record(dict(record, category=category, height_m=height))
    finally:
        env.close()


def _key(r: dict) -> tuple:
    return (r["category"], float(r["height_m"]), int(r["seed"]))


def run(cfg: TrackEvalConfig) -> dict:
    """Run (or resume) the evaluation; prints the table and writes ``DIR/track.json``."""
    from quadwbg_ms.objects import names_in_category

    if cfg.trajectories_per_category < 1:
        raise ValueError(f"--trajectories-per-category must be >= 1, got {cfg.trajectories_per_category}")
    if cfg.frames < 2:
        raise ValueError(f"--frames must be >= 2 (the first is the annotated one), got {cfg.frames}")
    if cfg.steps_per_frame < 1:
        raise ValueError(f"--steps-per-frame must be >= 1, got {cfg.steps_per_frame}")
    for c in cfg.categories:
        names_in_category(c)  # raises on an unknown category
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "track_trajectories.jsonl"
    done = load_finished_trials(log, _key)
    seeds = [cfg.seed + k for k in range(cfg.trajectories_per_category)]
    todo = [(c, float(h), [s for s in seeds if (c, float(h), s) not in done])
            for c in cfg.categories for h in cfg.heights]
    todo = [t for t in todo if t[2]]
    bar = tqdm(total=sum(len(t[2]) for t in todo), desc="track trajectories", unit="traj")

    def on_record(record: dict) -> None:
        snapshots = record.pop("snapshots")
        if snapshots:
            import cv2

            (out / "track_frames").mkdir(exist_ok=True)
            name = f"{record['category'].replace(' ', '_')}_h{record['height_m']:.2f}_s{record['seed']}.png"
            cv2.imwrite(str(out / "track_frames" / name), cv2.cvtColor(np.hstack(snapshots), cv2.COLOR_RGB2BGR))
        with log.open("a") as f:
            f.write(json.dumps(record) + "\n")
        done[_key(record)] = record
        bar.update(1)
        logger.info("%s h=%.2f seed %d: mean IoU %s", record["category"], record["height_m"], record["seed"],
                    record["mean_iou"])

    for category, height, group_seeds in todo:
        _run_group(category, height, group_seeds, cfg, on_record)
    bar.close()
    wanted = {(c, float(h), s) for c in cfg.categories for h in cfg.heights for s in seeds}
    records = [r for k, r in done.items() if k in wanted]
    result = summarise(records, cfg, seeds)
    (out / "track.json").write_text(json.dumps(result, indent=1))
    plot(result, records, out / "track_iou.png")
    return result


def _stats(records: list[dict], small_px: int) -> dict:
    ious = np.array([x for r in records for x in r["ious"]], dtype=float)
    areas = np.array([a for r in records for a in r["gt_areas_px"]], dtype=float)
    large = areas >= small_px
    return dict(trajectories=len(records), frames_scored=int(ious.size),
                mean_iou=float(ious.mean()) if ious.size else None,
                mean_iou_large=float(ious[large].mean()) if large.any() else None,
                small_frame_share=float((~large).mean()) if ious.size else None,
                losses=int(sum(r["lost_at_frame"] is not None for r in records)),
                frames_out_of_view=int(sum(r["frames_out_of_view"] for r in records)))


def summarise(records: list[dict], cfg: TrackEvalConfig, seeds: list[int]) -> dict:
    """The JSON result and the printed table."""
    per_category = {c: _stats([r for r in records if r["category"] == c], cfg.small_px) for c in cfg.categories}
    overall = _stats(records, cfg.small_px)
    settings = asdict(cfg)
    settings["out"] = str(cfg.out)
    result = dict(result_header("track", seeds, trials=len(records), settings=settings),
                  per_category=per_category, overall=overall, target_mean_iou=0.85)

    def fmt(x, pct=False):
        return "-" if x is None else (f"{100 * x:.0f} %" if pct else f"{x:.3f}")

    rows = [[c, s["trajectories"], s["frames_scored"], fmt(s["mean_iou"]), fmt(s["mean_iou_large"]),
             fmt(s["small_frame_share"], pct=True), s["losses"], s["frames_out_of_view"]]
            for c, s in [*per_category.items(), ("all", overall)]]
    print_table(f"Mask tracking on rendered trajectories ({cfg.frames} frames every {cfg.steps_per_frame} control "
                f"steps; heights {list(cfg.heights)}; seeds {seeds}; IoU vs renderer segmentation, lost = 0)",
                ["category", "traj", "frames", "mean IoU", f"IoU (>= {cfg.small_px} px)", "small frames",
                 "losses", "out of view"], rows)
    return result


def plot(result: dict, records: list[dict], path: Path) -> None:
    """IoU per frame of every trajectory (one line each), with the ground-truth area below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    colours = plt.cm.tab20(np.linspace(0, 1, 20))
    for i, r in enumerate(records):
        label = f"{r['category']} h={r['height_m']:.2f} s{r['seed']}"
        a.plot(r["ious"], lw=0.8, label=label, color=colours[i % 20])
        b.plot(r["gt_areas_px"], lw=0.8, color=colours[i % 20])
    a.axhline(result["target_mean_iou"], color="k", ls="--", lw=0.8)
    a.set_ylabel("mask IoU")
    a.set_ylim(0, 1)
    b.set_ylabel("true mask area (px)")
    b.set_yscale("log")
    b.set_xlabel("scored frame")
    if len(records) <= 16:
        a.legend(fontsize=6, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
