"""The evaluations behind ``quadwbg eval <name>``: name -> (config dataclass, function)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class WorkspaceEval:
    """Arm-only vs whole-body workspace (convex hulls) beside the paper's figures."""

    out: Path = Path("out/eval")
    """Output folder; writes workspace.json and the hull plot."""


def _workspace(cfg: WorkspaceEval) -> None:
    from quadwbg_ms.eval.workspace import run

    run(cfg.out)


@dataclass
class GormFigure:
    """Picture of GORM for a target on a table: target gripper, base-pose candidates, the nearest one."""

    out: Path = Path("out/eval")
    """Output folder; writes gorm.png."""
    table_height_m: float = 0.75
    """Height of the support the target grasp lies on."""


def _gorm_figure(cfg: GormFigure) -> None:
    from quadwbg_ms.eval.gorm_figure import run

    print(f"GORM figure: {run(cfg.out, table_height_m=cfg.table_height_m)}")


@dataclass
class LocoEval:
    """5D command tracking of the low-level controllers (tracking error, falls, torque)."""

    out: Path = Path("out/eval")
    """Output folder; writes loco.json, loco_traces.png, loco_traces.npz."""
    episodes: int = 20
    """Randomised 20 s episodes (commands resampled every 5 s)."""
    seed: int = 0
    """First seed; episode k uses seed + k."""
    randomize_dynamics: bool = False
    """Apply the paper's Table I randomisation (friction, payloads, CoM, motor strength, latency)."""
    randomize_only: str = ""
    """Only these Table I factors (comma-separated: friction, base_payload, com_x, com_yz,
    gripper_payload, motor_strength, latency; ``name=lo:hi`` narrows a range), others nominal."""


def _loco(cfg: LocoEval) -> None:
    from quadwbg_ms.eval.loco import run

    if cfg.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {cfg.episodes}")
    run(cfg.out, cfg.episodes, seed=cfg.seed, randomize_dynamics=cfg.randomize_dynamics,
        randomize_only=cfg.randomize_only)


def _track(cfg) -> None:
    from quadwbg_ms.eval.track import run

    run(cfg)


def _track_config():
    from quadwbg_ms.eval.track import TrackEvalConfig

    return TrackEvalConfig


def _grasp(cfg) -> None:
    from quadwbg_ms.eval.grasp import run

    run(cfg)


def _grasp_config():
    from quadwbg_ms.eval.grasp import GraspEvalConfig

    return GraspEvalConfig


@dataclass
class PickupEval:
    """Whole-body pick-up with perception in the loop: a shipped planner (gorm, vbc, masked_depth) or an oracle base."""

    planner: str = "oracle"
    """oracle (GORM nearest base, body standing, no planner), gorm (GORM-reward planner), vbc
    (VBC-reward planner, the paper's 'w/o GORM') or masked_depth (VBC reward, masked wrist depth in place
    of the grasp pose)."""
    baselines: bool = True
    """With --planner gorm: also run the vbc and masked_depth planners in the same run (same seeds)."""
    trials_per_object: int = 3
    """Trials per planner, category and height (instances cycle within a category)."""
    out: Path = Path("out/eval")
    """Output folder; writes pickup.json / pickup_oracle.json and the resumable *_trials.jsonl."""
    categories: tuple[str, ...] = ()
    """Categories (default: all 7)."""
    heights: tuple[float, ...] = (0.0, 0.75)
    """Support heights (0 floor, 0.3 box, 0.75 table, 1.0 shelf)."""
    seed: int = 0
    """First seed; trial k uses seed + k."""
    workers: int = 1
    """Processes (one env and one torch thread each; 2 on this 2-core machine)."""
    backend: str = "process"
    """How shards (one object instance and height each) run: serial, process or ray
    (``pip install -e ".[ray]"``; with ``RAY_ADDRESS`` set, on that cluster)."""
    checkpoints_dir: Path | None = None
    """Folder holding ``planner_<name>/`` (default: the shipped ``assets/checkpoints``), e.g. your
    own ``quadwbg train planner --out`` folders side by side."""
    grasp_start: str = "rest"
    """Planner runs: plan the grasp once the body is at rest after the switch (``rest``) or at once from
    the moving body (``switch``, the rule before session 6)."""
    max_replans: int = 2
    """Planner runs: times the switch is released and re-tested when nothing is plannable from rest."""
    max_regrasps: int = 2
    """Planner runs: times a failed grasp (missed, slipped, collision) is followed by another in the episode."""
    switch_threshold: float = 0.65
    """Planner runs: RM reachability of the selected detected grasp at which the grasp phase starts."""
    hold_measured_posture: bool = True
    """Planner runs: after the switch hold the body's measured height and pitch (off: the last command's)."""
    settle_object: bool = True
    """Planner runs: wait for the object to rest before the first frame (off: start at once)."""


def _pickup(cfg: PickupEval) -> None:
    if cfg.planner == "oracle":
        from quadwbg_ms.eval.pickup_oracle import run

        run(cfg.out, cfg.trials_per_object, categories=cfg.categories or None, heights=cfg.heights, seed=cfg.seed,
            workers=cfg.workers, backend=cfg.backend)
        return
    from quadwbg_ms.eval.pickup_planner import PLANNERS, PickupPlannerConfig, run

    if cfg.planner not in PLANNERS:
        raise ValueError(f"unknown --planner {cfg.planner!r}; valid: 'oracle', {', '.join(map(repr, PLANNERS))}")
    planners = PLANNERS if cfg.planner == "gorm" and cfg.baselines else (cfg.planner,)
    run(cfg.out, cfg.trials_per_object, planners=planners, categories=cfg.categories or None, heights=cfg.heights,
        seed=cfg.seed, workers=cfg.workers, backend=cfg.backend, checkpoints_dir=_checked_dir(cfg.checkpoints_dir),
        config=PickupPlannerConfig(grasp_start=cfg.grasp_start, max_replans=cfg.max_replans,
                                   max_regrasps=cfg.max_regrasps,
                                   switch_threshold=cfg.switch_threshold,
                                   hold_measured_posture=cfg.hold_measured_posture, settle_object=cfg.settle_object))


def _checked_dir(path: Path | None) -> Path | None:
    """``--checkpoints-dir`` as given, or a clear error before any work when it is not a folder."""
    if path is not None and not Path(path).is_dir():
        raise FileNotFoundError(f"--checkpoints-dir {path} is not a folder")
    return path


@dataclass
class ReachEval:
    """Reachability of the target grasp after high-level step 150 per height (the paper's ablation table)."""

    out: Path = Path("out/eval")
    """Output folder; writes reach.json and reach_maniskill_shards.jsonl (finished ManiSkill shards; a rerun
    with the same folder resumes from it)."""
    trials: int = 500
    """Trials per height and policy on the batched kinematic twin."""
    maniskill_trials: int = 24
    """Trials per height and policy on QuadWBG-PickUp-v1 (base_5d); ~3 s each on CPU."""
    heights: tuple[float, ...] = (0.0, 0.3, 0.75, 1.0)
    """Support heights of the Cup (floor, box, table, shelf)."""
    policies: tuple[str, ...] = ("gorm", "vbc", "masked_depth")
    """Shipped planners (assets/checkpoints/planner_<name>): GORM, w/o GORM (VBC reward), masked depth."""
    seed: int = 0
    """First seed."""
    checkpoints_dir: Path | None = None
    """Folder holding ``planner_<name>/`` (default: the shipped ``assets/checkpoints``)."""
    workers: int = 1
    """Processes for the ManiSkill episodes (shards of 25 seeds; 2 on this 2-core machine)."""
    backend: str = "process"
    """How the ManiSkill shards run: serial, process or ray."""


def _reach(cfg: ReachEval) -> None:
    from quadwbg_ms.eval.reach_eval import run

    if cfg.trials < 1 or cfg.maniskill_trials < 0:
        raise ValueError(f"--trials must be >= 1 and --maniskill-trials >= 0, got {cfg.trials}, {cfg.maniskill_trials}")
    run(cfg.out, cfg.trials, tuple(cfg.heights), tuple(cfg.policies), cfg.seed, maniskill_trials=cfg.maniskill_trials,
        checkpoints_dir=_checked_dir(cfg.checkpoints_dir), workers=cfg.workers, backend=cfg.backend)


EVALUATIONS = {
    "reach": (ReachEval, _reach),
    "pickup": (PickupEval, _pickup),
    "workspace": (WorkspaceEval, _workspace),
    "grasp": (_grasp_config(), _grasp),
    "track": (_track_config(), _track),
    "loco": (LocoEval, _loco),
    "gorm-figure": (GormFigure, _gorm_figure),
}
