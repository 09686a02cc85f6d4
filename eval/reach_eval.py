"""Reachability after 150 high-level steps, Cup on the floor / box / table / shelf (paper Table IV).

For each support height and planner, episodes are drawn like ``QuadWBG-PickUp-v1`` resets (Cup,
target grasp from the annotation model of :mod:`quadwbg_ms.rl.grasp_targets`); the planner
drives the ``base_5d`` robot for 150 high-level steps (8 control steps each, arm at the ready
pose); the figure is the mean RM reachability (``rm.reachability``, default RM) of the target
grasp relative to the body at the end, in %. Measured on the batched twin (many trials) and on
the ManiSkill task (fewer: one CPU env runs a few hundred control steps/s). A ``stand_still``
row (nominal command throughout) shows the reachability of the start poses. The paper's
masked-depth policy is not reproduced here.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from quadwbg_ms.paths import assets_dir
from quadwbg_ms.reach import RMConfig, load_or_build
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.train_planner import load_policy
from quadwbg_ms.rl.twin import NOMINAL_COMMAND, action_from_command

PAPER_PERCENT = {
    "gorm": (91.6, 99.6, 79.4, 76.0),
    "vbc": (63.3, 55.5, 45.6, 51.4),
    "masked_depth": (32.7, 15.5, 37.4, 52.7),
}
"""Paper Table IV (Floor 0 / Box 0.3 / Table 0.75 / Shelf 1.0 m); ``vbc`` is "w/o GORM"."""
PAPER_HEIGHTS_M = (0.0, 0.3, 0.75, 1.0)
HIGH_LEVEL_STEPS = 150
REACH_THRESHOLD = 0.65
"""The manipulation module's phase switch (``PhaseSwitch``): above it the grasp phase starts.
The tables also give the share of trials ending at or above it (not a paper figure)."""
TRACE_STEPS = (25, 50, 75, 100, 125)
"""Twin: the mean reachability is also recorded after steps 25, 50, 75, 100, 125 (horizon check)."""


def _policy_fn(name: str, checkpoints: Path):
    if name == "stand_still":
        nominal = action_from_command(NOMINAL_COMMAND)
        return lambda obs: nominal.expand(obs.shape[0], 5)
    policy = load_policy(checkpoints / f"planner_{name}")
    return lambda obs: policy(obs)


def twin_reachability(policy, height_m: float, trials: int, seed: int, rm) -> dict:
    """Final reachability of ``trials`` twin episodes at one support height (the policy maps (N, 38) -> (N, 5))."""
    # the GORM candidates only give the share of targets with a feasible base pose here (random: cheaper)
    cfg = PlannerEnvConfig(num_envs=trials, pool_size=trials, heights_m=(height_m,), require_candidates=False,
                           sequential_pool=True, resample_heading=False, seed=seed, gorm_selection="random")
    env = PlannerTwinEnv(cfg, rm)
    feasible = float((env.gorm.num_valid > 0).float().mean())
    obs = env.observation()
    by_step = {}
    with torch.inference_mode():
        for step in range(1, HIGH_LEVEL_STEPS + 1):
            obs, _, done, extras = env.step(policy(obs))
            if step in TRACE_STEPS:  # before the auto-reset at step 150
                by_step[str(step)] = float(env.reachability().mean())
    assert bool(done.all())
    reach = extras["final_reachability"]
    by_step[str(HIGH_LEVEL_STEPS)] = float(reach.mean())
    return dict(mean=float(reach.mean()), std=float(reach.std()), trials=trials,
                share_above_threshold=float((reach >= REACH_THRESHOLD).float().mean()),
                share_with_gorm_candidates=feasible, mean_by_step=by_step)


def reachability_upper_bound(height_m: float, targets: int = 64, proposals: int = 8192, seed: int = 0,
                             rm=None) -> dict:
    """Mean over ``targets`` twin targets of the best RM reachability among ``proposals`` GORM proposals.

    The proposals pass GORM's feasibility filters (height range, ground clearance, support collision);
    a target without a feasible proposal of reachability >= 0.3 counts 0. A planner that always
    stopped at the best such base pose would score about this (an upper bound up to sampling).
    """
    from quadwbg_ms.reach import GORM, GORMConfig
    from quadwbg_ms.rl.grasp_targets import sample_scenes

    rm = rm if rm is not None else load_or_build(RMConfig(), progress=False)
    gen = torch.Generator().manual_seed(seed)
    scenes = sample_scenes(targets, gen, (height_m,))
    cfg = GORMConfig(num_candidates=proposals, num_proposals=proposals, reachability_threshold=0.3, chunk_envs=4)
    g = GORM.build(scenes.target_pose, rm, scenes.supports(), cfg, gen)
    best = torch.where(g.num_valid > 0, g.reachability.max(1).values, torch.zeros(()))
    return dict(mean=float(best.mean()), q10=float(best.quantile(0.1)), targets=targets, proposals=proposals, seed=seed)


def maniskill_reachability(policy, height_m: float, trials: int, seed: int, rm) -> dict:
    """Final reachability of ``trials`` episodes of ``QuadWBG-PickUp-v1`` (base_5d), seeds seed..seed+trials-1."""
    from quadwbg_ms.rl.maniskill_planner import ManiSkillPlannerEnv, reachability_now

    env = ManiSkillPlannerEnv(support_height=height_m)
    values, t0 = [], time.perf_counter()
    try:
        with torch.inference_mode():
            for k in range(trials):
                obs = env.reset(seed=seed + k)
                for _ in range(HIGH_LEVEL_STEPS):
                    obs = env.step(policy(obs))
                values.append(reachability_now(env, rm))
    finally:
        env.close()
    t = torch.tensor(values)
    return dict(mean=float(t.mean()), std=float(t.std()) if trials > 1 else 0.0, trials=trials,
                share_above_threshold=float((t >= REACH_THRESHOLD).float().mean()),
                seeds=[seed + k for k in range(trials)], values=values,
                wall_s_per_episode=round((time.perf_counter() - t0) / max(trials, 1), 1))


def _row(name: str, vals) -> str:
    return f"{name:<28}" + "".join(f"{v:>9.1f}" if v is not None else f"{'-':>9}" for v in vals)


def run(out_dir: Path, trials: int, heights: tuple[float, ...] = PAPER_HEIGHTS_M,
        policies: tuple[str, ...] = ("gorm", "vbc"), seed: int = 0, maniskill_trials: int = 5,
        twin_baseline: bool = True, checkpoints_dir: Path | None = None) -> dict:
    """Measures the reachability table, prints it beside the paper's, writes ``out_dir/reach.json``.

    Args:
        out_dir: output folder (created).
        trials: twin episodes per height and policy (the paper: 500).
        heights: support heights (m).
        policies: planners from ``assets/checkpoints/planner_<name>`` ("gorm", "vbc"), or "stand_still".
        seed: seed of the twin scenes; ManiSkill episodes use seeds seed..seed+maniskill_trials-1.
        maniskill_trials: ManiSkill episodes per height and policy (0: twin only).
        twin_baseline: add the ``stand_still`` row on the twin.
        checkpoints_dir: folder holding ``planner_<name>/`` (default ``assets/checkpoints``).

    Returns:
        The JSON payload.
    """
    import quadwbg_ms

    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoints = Path(checkpoints_dir) if checkpoints_dir else assets_dir() / "checkpoints"
    rm = load_or_build(RMConfig(), progress=False)
    twin_names = list(policies) + (["stand_still"] if twin_baseline and "stand_still" not in policies else [])
    results: dict = {"twin": {}, "maniskill": {}}
    for name in twin_names:
        fn = _policy_fn(name, checkpoints)
        results["twin"][name] = {str(h): twin_reachability(fn, h, trials, seed, rm) for h in heights}
    if maniskill_trials > 0:
        for name in policies:
            fn = _policy_fn(name, checkpoints)
            results["maniskill"][name] = {str(h): maniskill_reachability(fn, h, maniskill_trials, seed, rm)
                                          for h in heights}
    print(f"\nReachability (%) after {HIGH_LEVEL_STEPS} high-level steps, Cup; heights {heights} m")
    print(f"{'':<28}" + "".join(f"{h:>9.2f}" for h in heights))
    for where, rows in results.items():
        for name, per_h in rows.items():
            n = next(iter(per_h.values()))["trials"]
            print(_row(f"{where}: {name} (n={n})", [100 * per_h[str(h)]["mean"] for h in heights]))
    for name, vals in PAPER_PERCENT.items():
        paper = dict(zip(PAPER_HEIGHTS_M, vals))
        print(_row(f"paper: {name}", [paper.get(h) for h in heights]))
    print(f"\nShare of trials (%) ending with reachability >= {REACH_THRESHOLD} (the phase switch's threshold)")
    for where, rows in results.items():
        for name, per_h in rows.items():
            print(_row(f"{where}: {name}", [100 * per_h[str(h)]["share_above_threshold"] for h in heights]))
    payload = dict(
        figures_percent={where: {name: {str(h): round(100 * v[str(h)]["mean"], 2) for h in heights}
                                 for name, v in rows.items()} for where, rows in results.items()},
        share_above_threshold_percent={where: {name: {str(h): round(100 * v[str(h)]["share_above_threshold"], 2)
                                                      for h in heights} for name, v in rows.items()}
                                       for where, rows in results.items()},
        details=results, paper_percent={k: dict(zip(map(str, PAPER_HEIGHTS_M), v)) for k, v in PAPER_PERCENT.items()},
        settings=dict(trials_twin=trials, trials_maniskill=maniskill_trials, heights_m=list(heights),
                      policies=list(policies), seed=seed, high_level_steps=HIGH_LEVEL_STEPS,
                      control_steps_per_high_level=8, object_category="Cup", rm="RMConfig() default",
                      reach_threshold=REACH_THRESHOLD,
                      checkpoints=str(checkpoints), masked_depth="not reproduced"),
        quadwbg_ms_version=quadwbg_ms.__version__)
    (out_dir / "reach.json").write_text(json.dumps(payload, indent=1))
    return payload


__all__ = ["PAPER_PERCENT", "maniskill_reachability", "reachability_upper_bound", "run", "twin_reachability"]
