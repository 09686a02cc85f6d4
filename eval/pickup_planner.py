"""``quadwbg eval pickup --planner gorm|vbc|masked_depth``: the paper's mobile pick-up, perception in the loop.

Per trial (``QuadWBG-PickUp-v1``, ``base_5d`` mode: the body follows the 5D command through the
lag/noise fitted to the model-based legged controller, see ``quadwbg_ms.control.base5d_fitted``):

1. reset with the trial's seed: robot and object at random poses, 1.5-3 m apart; the robot stands
   until the object is at rest and its rest height is taken again (as in the oracle run);
2. the arm is posed looking at the object (the stand-in for the operator pointing the camera at
   it) and the first frame is annotated with the ground-truth mask (the paper's one human
   annotation); from then on only the wrist renders are used: IR-stereo depth, tracked mask,
   detected grasps;
3. every high-level step (8 env steps, 6.25 Hz): the planner policy reads the 38-D observation
   with the **detected** grasp as target (best grasp; before the first grasp, a top-down pose at
   the tracked target's centroid), outputs the 5D command; the arm's look-at controller keeps the
   camera on the target centroid; a new frame is rendered and tracked, and grasps are detected
   once the target is within ``detect_within_m`` of the camera; the look-at feeds the body's own
   (odometry) motion forward; a target the tracker loses is re-acquired where it stands: the
   pixels whose stereo depth falls into a prism around its nearest tracked cloud, completed
   by GrabCut (the last tracked cloud's hull, moved by the robot's known motion, when there is no
   depth on it). The observation's arm joints are
   the ready pose's: the shipped planners were trained (on the twin) with the arm held there, and
   the look-at arm poses are outside what they saw (measured: the GORM planner walks away).
   Frames are rendered and tracked ``frames_per_high_level_step`` times per step;
4. the RM switch (:class:`~quadwbg_ms.control.manipulation.PhaseSwitch`) on the most reachable
   detected grasp; when it latches, the command's velocities are zeroed and the body's measured
   height and pitch held; tracking and detection go on until the body is at rest, then the grasping
   phase of the oracle evaluation runs from the rest pose (plan over the grasps detected so far,
   newest first, ranked as the oracle ranks them; pre-grasp -> grasp -> close -> lift) in the env
   steps left; when the planner finds no feasible grasp from there, the switch is released and the
   planner drives on (re-tested once the body moved 0.1 m or turned 0.2 rad; ``max_replans``).
   ``grasp_start="switch"`` plans at once from the moving body (the rule before);
5. success = the task's success within 150 high-level steps (1,200 env steps) in all.

Planners: ``gorm`` (GORM reward, the paper's method), ``vbc`` (VBC's approach/assistant
rewards: the paper's "w/o GORM" baseline) and ``masked_depth`` (VBC's rewards, observing the masked
wrist depth image instead of the detected grasp pose: the paper's reachability ablation, here the
stand-in for its VBC row), the shipped checkpoints ``assets/checkpoints/planner_<name>``. The
masked-depth planner sees the last frame's stereo depth under the tracked mask, min-pooled to its
48 x 27 image, and the look-at arm's joints (as trained); the RM switch and the grasping phase are
the same for all three (they read the detected grasps). VBC itself (its own end-to-end low-level
grasping policy) is not reproduced.
The trial itself is :class:`~quadwbg_ms.eval.pickup_planner_trial.PlannerTrialRunner`.
Trials append to ``DIR/pickup_trials.jsonl`` (keyed by planner, category, height, trial); a
rerun with the same ``DIR`` skips finished ones.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.eval.pickup_oracle import DT, PickupOracleConfig, validate_pickup_args
from quadwbg_ms.eval.report import append_finished_trials, load_finished_trials, print_table, result_header
from quadwbg_ms.eval.shards import map_jobs

logger = logging.getLogger(__name__)

PLANNERS = ("gorm", "vbc", "masked_depth")
REASONS = ("no_grasp", "unreachable", "ik_failure", "collision", "missed", "slipped", "fallen", "lost_target")


@dataclass
class PickupPlannerConfig(PickupOracleConfig):
    """Settings of the planner-driven pick-up evaluation (the oracle's, plus the episode)."""

    level_first_deg: float = 0.0
    """The oracle's level-first ranking (``PickupOracleConfig.level_first_deg``), off here: session 17's
    benchmark ran without it; in session 18, with it and the two settings below GORM had 123 of 140 against
    126 without, paired on the same checkout (7 trials held only with them, 10 only without, McNemar
    p ~ 0.63; see the README), so the planner runs keep session 17's settings."""
    detector_width_margin_m: float | None = None
    """The oracle's narrower detector margin (``PickupOracleConfig.detector_width_margin_m``), not taken
    here (the detector's default; see ``level_first_deg``)."""
    empty_close_max_m: float = 0.004
    """The oracle's wider empty-close limit (``PickupOracleConfig.empty_close_max_m``), not taken here (the
    executor's default; see ``level_first_deg``)."""

    high_level_steps: int = 150
    """Episode length in high-level steps (8 env steps each), the paper's 150."""
    detect_within_m: float = 1.6
    """Run the grasp detector once the tracked target is this close to the camera (m)."""
    frames_per_high_level_step: int = 2
    """Wrist frames rendered and tracked per high-level step (1, 2, 4 or 8; the tracker needs small
    motion between frames: at 1 (6.25 Hz) the first fast posture change loses the target)."""
    lost_after_frames: int = 15
    """High-level steps in a row with an empty tracked mask before the trial ends as ``lost_target``."""
    max_reacquisitions: int = 10
    """Times per trial the lost target may be re-acquired at its expected place (0: a loss is final);
    attempts that find nothing (the target not in view) do not count."""
    look_at_feedforward: bool = True
    """Feed the body's own motion forward into the look-at controller (False: feedback only)."""
    reacquire_from: str = "cylinder"
    """Where a lost target is searched: ``cylinder`` (the prism around the nearest tracked cloud, see
    :class:`~quadwbg_ms.eval.pickup_reacquire.TargetAnchor`) or ``hull`` (the last tracked cloud's projected hull, every
    attempt counted: the rule before, kept as an ablation)."""
    reacquire_margin_m: float = 0.03
    """Margin of the prism around the tracked target cloud in which a lost target is searched (m)."""
    reacquire_disparity_px: float = 0.25
    """Disparity error (px) that stretches that prism along the line of sight, by
    ``disparity · range² / (focal length · baseline)``: 3 cm at 1.5 m, 8.5 cm at 2.5 m (D415 IR at 424 px).
    At 0.5 px the stretch reached the stereo artefacts at a table's far edge behind a small cup.
    0: a cylinder around the cloud (the rule before session 22)."""
    reacquire_without_cloud: bool = True
    """A target first tracked without depth on its mask (far, small) gets a prism around its mask's ray
    (:meth:`~quadwbg_ms.eval.pickup_reacquire.TargetAnchor.around_point`), so that a loss before its first
    cloud can be re-acquired (before session 22: never)."""
    reacquire_refresh_ratio: float = 0.8
    """The prism is rebuilt from a tracked frame whose cloud is nearer than this share of the range it was
    built from (nearer: less depth error); 0: only from the first frame with a cloud. Before session 22,
    only from the first frame, and none when that frame had no cloud."""
    reacquire_above_support_m: float = 0.015
    """Re-acquired pixels lie this far above the lowest point of that cloud (drops the support) (m)."""
    reacquire_min_px: int = 8
    """Fewest in-cylinder pixels for a re-acquisition from depth (fewer: the last cloud's hull)."""
    grasp_start: str = "rest"
    """When the grasp is planned after the RM switch: ``rest`` (the body held still at its measured posture
    until it is at rest, then planned from the rest pose over the grasps detected so far, newest first;
    nothing plannable releases the switch, see ``max_replans``) or ``switch`` (planned at once from the
    switch step's body pose over that step's detection, the posture held at the command's: the rule
    before, kept as an ablation). The body follows the command with a 0.28 s lag: switched at up to
    0.8 m/s and 1 rad/s it went on 0.1-0.2 m, 0.1-0.3 rad and sank up to 7 cm, and the lift the planner
    had checked from the switch pose then ran into the floor or the table (``collision``)."""
    hold_measured_posture: bool = True
    """Hold the body's measured height and pitch after the switch (False: the last command's)."""
    rest_speed_m_s: float = 0.02
    """The body is at rest below this speed over a high-level step (m/s)..."""
    rest_rate_rad_s: float = 0.05
    """...and this turn rate (rad/s)."""
    max_settle_steps: int = 12
    """High-level steps after the switch before planning regardless of the body's motion."""
    max_replans: int = 2
    """Times the switch is released when the planner finds no feasible grasp from the rest pose (the
    planner policy drives on and the switch is re-tested once the body has moved ``rearm_move_m`` or
    turned ``rearm_turn_rad`` from that pose); 0: the first plan's failure ends the trial."""
    max_regrasps: int = 2
    """Times a grasp that was executed and failed (``regrasp_after``) is followed by another within the
    episode's steps: the arm goes back to the tracking pose with the fingers open, the target is searched
    again around where it was last seen (``regrasp_search_margin_m``), the grasps detected before are
    dropped, the switch is released and the planner drives on (the switch may latch at once). The grasp's
    env steps and the arm's way back count against ``high_level_steps``. 0: the first executed grasp ends
    the trial (the rule up to session 18)."""
    regrasp_after: tuple[str, ...] = ("missed", "slipped", "collision")
    """Failures of an executed grasp that ``max_regrasps`` retries (not ``fallen``: the robot fell)."""
    regrasp_search_margin_m: float = 0.08
    """Margin of the cylinder around the last tracked target cloud in which the target is searched after a
    failed grasp (m; a slipped object falls back a few cm from where it stood)."""
    rearm_move_m: float = 0.1
    """Distance from a pose where nothing was plannable before the switch is re-tested (m)..."""
    rearm_turn_rad: float = 0.2
    """...or turn (rad)."""
    switch_threshold: float = 0.65
    """RM reachability of the selected (most reachable) detected grasp at which the switch latches (the
    :class:`~quadwbg_ms.control.manipulation.SwitchConfig` default; the paper gives no value). On the
    twin, the VBC planner passes 0.65 on its way as often as GORM (floor: both 100 %), at 0.85 GORM
    98.5 % against VBC's 77 % (``README``, "Mobile pick-up benchmark")."""
    settle_object: bool = True
    """Before the first frame, stand until the object rests and take its rest height again (the oracle
    run's :meth:`settle_object`; an upright lemon falls over); False: the spawn height."""
    video_trials: int = 1
    """Trials (per planner and category, first height only) recorded to ``DIR/videos/*.mp4``."""
    trace: bool = False
    """Diagnosis: log every perceived frame in the trial record (``record["trace"]``: tracker state,
    mask area, lost reason, the true object's pixels and IoU, camera-to-object distance, look-at
    errors). The ground truth is read for this log only, never fed to the perception."""
    trace_frames_dir: str | None = None
    """Diagnosis: with ``trace``, write each perceived frame (RGB in the depth view, tracked mask
    green, true mask red) to ``DIR/<planner>_<object>_h<height>_s<seed>/``."""


def top_down_target(centre_world: torch.Tensor, base_world: torch.Tensor) -> torch.Tensor:
    """A top-down TCP pose at a point, jaw axis across the line from the body (world). Shape: (4, 4)."""
    x = torch.tensor([0.0, 0.0, -1.0], dtype=DT)
    d = centre_world[:2].to(DT) - base_world[:2, 3].to(DT)
    d = d / d.norm().clamp_min(1e-9)
    y = torch.tensor([-float(d[1]), float(d[0]), 0.0], dtype=DT)
    pose = torch.eye(4, dtype=DT)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, torch.linalg.cross(x, y)
    pose[:3, 3] = centre_world.to(DT)
    return pose


# ---------------------------------------------------------------------- the evaluation


def _trial_keys(planners, categories, heights, trials) -> list[tuple[str, str, float, int]]:
    """Every trial of a run as ``(planner, category, height, trial index)``."""
    return [(p, c, float(h), k) for p in planners for c in categories for h in heights for k in range(trials)]


def _env_groups(keys) -> list[list[tuple[str, str, float, int]]]:
    """Trials grouped by (object instance, height): one env (one shard) per group."""
    from quadwbg_ms.objects import names_in_category

    groups: dict[tuple[str, float], list] = {}
    for p, category, height, k in keys:
        names = names_in_category(category)
        groups.setdefault((names[k % len(names)], height), []).append((p, category, height, k))
    return list(groups.values())


def _run_group(args) -> list[dict]:
    """Shard: the trials of one object instance at one height (one env); returns their records."""
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401
    from quadwbg_ms.objects import names_in_category

    keys, cfg, seed, checkpoints, video_dir, first_height = args
    torch.set_num_threads(1)
    out, runners = [], {}
    _, category0, height, k0 = keys[0]
    names = names_in_category(category0)
    env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", object_id=names[k0 % len(names)],
                   support_height=height, camera_resolution=cfg.camera_resolution,
                   robot_mode="base_5d", control_mode="base_5d", render_mode="rgb_array")
    try:
        for p, category, h, k in keys:
            if p not in runners:
                from quadwbg_ms.eval.pickup_planner_trial import PlannerTrialRunner

                runners[p] = PlannerTrialRunner(cfg, p, Path(checkpoints))
            video = None
            if k < cfg.video_trials and h == first_height and video_dir is not None:
                video = Path(video_dir) / f"{p}_{category.replace(' ', '_')}_h{h:.2f}_t{k}.mp4"
            record = dict(runners[p].run_trial(env, seed + k, h, video), category=category, trial=k)
            logger.info("%s %s h=%.2f trial %d: %s", p, category, h, k, record["outcome"])
            out.append(record)
    finally:
        env.close()
    return out


def run(out_dir, trials_per_object: int, planners=PLANNERS, categories=None, heights=(0.0,), seed: int = 0,
        workers: int = 1, config: PickupPlannerConfig | None = None, checkpoints_dir: Path | None = None,
        backend: str = "process") -> dict:
    """Run the planner-driven pick-up evaluation and write ``out_dir/pickup.json``.

    Args:
        out_dir: output folder (``pickup.json``, ``pickup_trials.jsonl``).
        trials_per_object: trials per planner, category and height (instances cycle through the
            category; trial k uses seed ``seed + k``).
        planners: shipped planners to compare ("gorm", "vbc", "masked_depth").
        categories: categories (default: all 7).
        heights: support heights.
        seed: first seed.
        workers: processes (``process``) or local Ray CPUs (``ray``); a shard is the trials of one
            object instance at one height (one env).
        config: further settings.
        checkpoints_dir: folder holding ``planner_<name>/`` (default ``assets/checkpoints``).
        backend: ``serial``, ``process`` or ``ray`` (:func:`quadwbg_ms.eval.shards.map_jobs`; with
            ``RAY_ADDRESS`` set, the shards run on that cluster's machines).
    """
    from quadwbg_ms.paths import assets_dir

    cfg = config or PickupPlannerConfig()
    categories = validate_pickup_args(trials_per_object, categories, heights)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if cfg.reacquire_from not in ("cylinder", "hull"):
        raise ValueError(f"reacquire_from must be 'cylinder' or 'hull', got {cfg.reacquire_from!r}")
    if cfg.grasp_start not in ("rest", "switch"):
        raise ValueError(f"grasp_start must be 'rest' or 'switch', got {cfg.grasp_start!r}")
    if cfg.max_replans < 0:
        raise ValueError(f"max_replans must be >= 0, got {cfg.max_replans}")
    if cfg.max_regrasps < 0:
        raise ValueError(f"max_regrasps must be >= 0, got {cfg.max_regrasps}")
    if not 0.0 <= cfg.switch_threshold <= 1.0:
        raise ValueError(f"switch_threshold must be in [0, 1], got {cfg.switch_threshold}")
    checkpoints = Path(checkpoints_dir) if checkpoints_dir else assets_dir() / "checkpoints"
    for p in planners:
        if p not in PLANNERS:
            raise ValueError(f"unknown planner {p!r}; valid: {PLANNERS} (or 'oracle')")
        if not (checkpoints / f"planner_{p}" / "policy.pt").is_file():
            raise FileNotFoundError(f"no planner checkpoint {checkpoints / f'planner_{p}' / 'policy.pt'}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials_path = out / "pickup_trials.jsonl"
    key = lambda r: (r["planner"], r["category"], float(r["height_m"]), int(r["trial"]))  # noqa: E731
    done = load_finished_trials(trials_path, key)
    todo = [k for k in _trial_keys(planners, categories, heights, trials_per_object) if k not in done]
    t0 = time.perf_counter()
    video_dir = str(out / "videos")
    jobs = [(group, cfg, seed, str(checkpoints), video_dir, float(heights[0])) for group in _env_groups(todo)]

    def write(records: list[dict]) -> None:  # in the driver, as each shard finishes
        append_finished_trials(trials_path, records, key, done)

    map_jobs(_run_group, jobs, backend=backend, workers=workers, on_result=write)
    wall = time.perf_counter() - t0
    return summarise(out, cfg, done, planners, categories, heights, trials_per_object, seed, wall, workers)


def summarise(out: Path, cfg, done: dict, planners, categories, heights, trials: int, seed: int,
              wall_s: float, workers: int) -> dict:
    """Per planner and category: success rate (``cfg.success_rule``, and the other task rule beside it),
    failure counts, std across categories; table + JSON."""
    from quadwbg_ms.tasks.pickup import SUCCESS_RULES

    other = next(rule for rule in SUCCESS_RULES if rule != cfg.success_rule)
    per, rows, overall = {}, [], {}
    for p in planners:
        rates, rates_other = [], []
        for category in categories:
            recs = [r for (pp, c, h, k), r in done.items()
                    if pp == p and c == category and h in map(float, heights) and k < trials]
            # under the configured rule, also for a resumed log written under the other one
            outcomes = [r.get(f"outcome_{cfg.success_rule}", r["outcome"]) for r in recs]
            rate = float(np.mean([o == "success" for o in outcomes])) if recs else 0.0
            rates.append(rate)
            fails = {o: outcomes.count(o) for o in REASONS}
            # older records lack outcome_<rule> (they did not lift: their outcome holds for both rules)
            rate_other = float(np.mean([r.get(f"outcome_{other}", r["outcome"]) == "success" for r in recs])) \
                if recs else 0.0
            rates_other.append(rate_other)
            per.setdefault(p, {})[category] = dict(trials=len(recs), success_rate=rate, failures=fails,
                                                   **{f"success_rate_{other}": rate_other})
            rows.append([p, category, len(recs), f"{100 * rate:.1f}", f"{100 * rate_other:.1f}",
                         " ".join(f"{k}={v}" for k, v in fails.items() if v) or "-"])
        overall[p] = dict(mean_success_rate=float(np.mean(rates)), std_across_categories=float(np.std(rates)),
                          **{f"mean_success_rate_{other}": float(np.mean(rates_other)),
                             f"std_across_categories_{other}": float(np.std(rates_other))})
        rows.append([p, "mean (std)", "", f"{100 * np.mean(rates):.1f} ({100 * np.std(rates):.1f})",
                     f"{100 * np.mean(rates_other):.1f} ({100 * np.std(rates_other):.1f})", ""])
    print_table(f"pick-up success, planner-driven, perception in the loop, base_5d, heights {list(heights)}",
                ["planner", "category", "trials", f"success % ({cfg.success_rule})", f"success % ({other})",
                 "failures"], rows)
    secs = [r.get("seconds", 0.0) for r in done.values()]
    mean_s = float(np.mean(secs)) if secs else 0.0
    full = 300 * 7 * len(planners) * mean_s
    print(f"mean {mean_s:.1f} s per trial (1 process); the paper's 300 trials x 7 categories x {len(planners)} "
          f"planners would take ~{full / 3600:.1f} h on one core")
    doc = dict(result_header("pickup", seeds=list(range(seed, seed + trials)), trials=trials,
                             settings=dict(asdict(cfg), planners=list(planners), categories=list(categories),
                                           heights=list(heights), workers=workers, robot_mode="base_5d")),
               per_planner=per, overall=overall, wall_s=wall_s, mean_trial_s=mean_s,
               full_run_estimate_h_one_core=full / 3600,
               paper={"ours": "81.3-91.7 % per category, std 3.46", "vbc": "28.6-80 %, std 14.53"},
               notes="'vbc' = the planner trained with VBC's approach/assistant rewards (the paper's "
                     "'w/o GORM'); 'masked_depth' = VBC's rewards on the masked wrist depth image (the paper's "
                     "reachability ablation; stands in for its VBC row, whose end-to-end grasping is not reproduced)")
    (out / "pickup.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
