"""Reachability after 150 high-level steps, Cup on the floor / box / table / shelf (paper Table IV).

For each support height and planner, episodes are drawn like ``QuadWBG-PickUp-v1`` resets (Cup,
target grasp from the annotation model of :mod:`quadwbg_ms.rl.grasp_targets`); the planner
drives the ``base_5d`` robot for 150 high-level steps (8 control steps each, arm at the ready
pose); the figure is the mean RM reachability (``rm.reachability``, default RM) of the target
grasp relative to the body at the end, in %. Measured on the batched twin (many trials) and on
the ManiSkill task (fewer: one CPU env runs a few hundred control steps/s). A ``stand_still``
row (nominal command throughout) shows the reachability of the start poses.

The same final poses are also read two more ways: by the RM bin that holds them (no
interpolation, ``rm.bin_reachability``; the interpolated value blends the bins within ~1 rad and
reads ~0.87 on poses the arm does reach) and by the IK check (``reach.IKReachCheck``: does the
arm reach the exact pose within its limits and free of the body; the share of trials).

The ``masked_depth`` policy (the paper's ablation: the masked wrist depth image instead of the
target pose, trained with the VBC rewards) sees, on the twin, the ray-cast image of
:mod:`quadwbg_ms.rl.masked_depth` and, in ManiSkill, the renderer's depth under the ground-truth
target mask; in both the arm tracks the cup (``masked_depth.LookAtArm``), while the pose planners'
arm stays at the ready pose.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import torch

from quadwbg_ms.paths import assets_dir
from quadwbg_ms.reach import IKReachCheck, RMConfig, load_or_build
from quadwbg_ms.rl.masked_depth import MaskedDepthConfig
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.planner_policy import PlannerPolicy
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
LATCH_THRESHOLDS = (0.65, 0.75, 0.85)
"""Twin: the share of trials whose reachability reaches each of these at some step (where the RM
switch of the pick-up benchmark, set to it, would latch and stop the body) and the median first step."""


class _StandStill:
    obs = "pose"

    def __call__(self, obs: torch.Tensor, depth=None) -> torch.Tensor:
        return action_from_command(NOMINAL_COMMAND).expand(obs.shape[0], 5)


def _policy_fn(name: str, checkpoints: Path):
    return _StandStill() if name == "stand_still" else PlannerPolicy(checkpoints / f"planner_{name}")


def _obs_kind(policy) -> str:
    return getattr(policy, "obs", "pose")


def _image_config(policy) -> MaskedDepthConfig:
    """The masked depth image a policy was trained on (:attr:`PlannerPolicy.masked_depth`; the defaults for
    a pose policy or one without it)."""
    return getattr(policy, "masked_depth", None) or MaskedDepthConfig()


def twin_reachability(policy, height_m: float, trials: int, seed: int, rm,
                      ik_check: IKReachCheck | None = None) -> dict:
    """Final reachability of ``trials`` twin episodes at one support height (also read by the RM's
    bin and verified by IK, :func:`_other_readings`).

    ``policy(obs)`` maps (N, 38) -> (N, 5); a policy whose ``obs`` attribute is ``masked_depth`` is
    called ``policy(obs, depth)`` with the twin's masked depth image.
    """
    # the GORM candidates only give the share of targets with a feasible base pose here (random: cheaper)
    cfg = PlannerEnvConfig(num_envs=trials, pool_size=trials, heights_m=(height_m,), require_candidates=False,
                           sequential_pool=True, resample_heading=False, seed=seed, gorm_selection="random",
                           obs=_obs_kind(policy), masked_depth=_image_config(policy))
    env = PlannerTwinEnv(cfg, rm)
    feasible = float((env.gorm.num_valid > 0).float().mean())
    obs = env.observation()
    by_step, history = {}, []
    act = ((lambda o: policy(o, env.masked_depth())) if cfg.obs == "masked_depth" else policy)
    with torch.inference_mode():
        for step in range(1, HIGH_LEVEL_STEPS + 1):
            obs, _, done, extras = env.step(act(obs))
            if step < HIGH_LEVEL_STEPS:  # before the auto-reset at step 150
                history.append(env.reachability().clone())
            if step in TRACE_STEPS:
                by_step[str(step)] = float(history[-1].mean())
    assert bool(done.all())
    reach = extras["final_reachability"]
    by_step[str(HIGH_LEVEL_STEPS)] = float(reach.mean())
    final = extras["final_target_in_body"]
    return dict(mean=float(reach.mean()), std=float(reach.std()), trials=trials,
                share_above_threshold=float((reach >= REACH_THRESHOLD).float().mean()),
                share_with_gorm_candidates=feasible, mean_by_step=by_step,
                latch=latch_statistics(torch.stack(history + [reach])),
                **_readings_summary(*_other_readings(final, rm, ik_check)))


def _other_readings(target_in_body: torch.Tensor, rm, ik_check: IKReachCheck | None
                    ) -> tuple[list[float], list[int]]:
    """The final target poses read two more ways: the RM bin holding each (no interpolation) and the
    IK check (1 where the arm reaches the pose, within limits and free of the body). Shape: (N, 4, 4)."""
    ik_check = ik_check if ik_check is not None else IKReachCheck()
    return ([float(v) for v in rm.bin_reachability(target_in_body)],
            [int(v) for v in ik_check(target_in_body.double())])


def _readings_summary(bin_values: list[float] | None, ik_values: list[int] | None) -> dict:
    """Means and per-trial values of the bin and IK readings (empty where a reading is missing)."""
    out = {}
    if bin_values:
        out.update(bin_mean=sum(bin_values) / len(bin_values), bin_values=bin_values)
    if ik_values:
        out.update(ik_share=sum(ik_values) / len(ik_values), ik_values=ik_values)
    return out


def latch_statistics(history: torch.Tensor, thresholds: tuple[float, ...] = LATCH_THRESHOLDS) -> dict:
    """Per threshold: the share of trials whose reachability reached it at some step and the median first
    such step (1-based; None when none did). ``history``: (steps, trials) reachability after each step."""
    out = {}
    for t in thresholds:
        hit = history >= t
        ever = hit.any(0)
        first = hit.float().argmax(0) + 1
        out[str(t)] = dict(share=float(ever.float().mean()),
                           median_first_step=float(first[ever].float().median()) if bool(ever.any()) else None)
    return out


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

    masked = _obs_kind(policy) == "masked_depth"
    env = ManiSkillPlannerEnv(support_height=height_m, masked_depth=_image_config(policy) if masked else None)
    act = (lambda o: policy(o, env.masked_depth())) if masked else policy
    values, finals, t0 = [], [], time.perf_counter()
    try:
        with torch.inference_mode():
            for k in range(trials):
                obs = env.reset(seed=seed + k)
                for _ in range(HIGH_LEVEL_STEPS):
                    obs = env.step(act(obs))
                values.append(reachability_now(env, rm))
                finals.append(env.target_in_body()[0].to(torch.float64))
    finally:
        env.close()
    wall_s = time.perf_counter() - t0
    final = torch.stack(finals) if finals else torch.zeros(0, 4, 4, dtype=torch.float64)
    return _summary(values, [seed + k for k in range(trials)], wall_s, *_other_readings(final, rm, None))


def _summary(values: list[float], seeds: list[int], wall_s: float, bin_values: list[float] | None = None,
             ik_values: list[int] | None = None) -> dict:
    t = torch.tensor(values)
    return dict(mean=float(t.mean()), std=float(t.std()) if len(values) > 1 else 0.0, trials=len(values),
                share_above_threshold=float((t >= REACH_THRESHOLD).float().mean()), seeds=seeds, values=values,
                wall_s_per_episode=round(wall_s / max(len(values), 1), 1), **_readings_summary(bin_values, ik_values))


MANISKILL_SHARD_TRIALS = 25
"""ManiSkill episodes per shard (one policy and height each) when they run in worker processes."""


def _maniskill_shard(job: tuple) -> dict:
    """One shard: (policy name, checkpoints folder, height, first seed, trials) -> maniskill_reachability + keys."""
    name, checkpoints, height, first, count = job
    torch.set_num_threads(1)
    rm = load_or_build(RMConfig(), progress=False)
    out = maniskill_reachability(_policy_fn(name, Path(checkpoints)), height, count, first, rm)
    return dict(out, name=name, height=height, job=list(job))


def _finished_shards(path: Path | None, jobs: list[tuple]) -> list[dict]:
    """Shard results already in ``path`` (one JSON object per line) for any of ``jobs``."""
    if path is None or not path.is_file():
        return []
    wanted = {json.dumps(list(j)) for j in jobs}
    found: dict[str, dict] = {}
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:  # a line cut off by a crash
            continue
        key = json.dumps(r.get("job"))
        if key in wanted and "ik_values" in r:  # shards written before the IK check are run again
            found[key] = r
    return list(found.values())


def maniskill_table(policies: tuple[str, ...], heights: tuple[float, ...], trials: int, seed: int,
                    checkpoints: Path, workers: int = 1, backend: str = "process",
                    shards_path: Path | None = None) -> dict:
    """``maniskill_reachability`` of every policy and height, split into shards of at most
    ``MANISKILL_SHARD_TRIALS`` seeds run over ``workers`` processes (``eval.shards.map_jobs``).
    Each finished shard is appended to ``shards_path`` (JSON lines) when given, and shards
    found there (same policy, checkpoints folder, height and seeds) are not run again: an
    interrupted run resumes. Returns {policy: {str(height): summary}}; the seeds of each cell
    are seed..seed+trials-1."""
    from quadwbg_ms.eval.shards import map_jobs, split_range

    chunks = split_range(seed, trials, max(1, -(-trials // MANISKILL_SHARD_TRIALS)))
    jobs = [(name, str(checkpoints), h, first, n) for name in policies for h in heights for first, n in chunks]
    parts = _finished_shards(shards_path, jobs)
    done = {json.dumps(r["job"]) for r in parts}
    todo = [j for j in jobs if json.dumps(list(j)) not in done]
    if parts:
        print(f"  ManiSkill: {len(parts)} of {len(jobs)} shards found in {shards_path}, {len(todo)} to run", flush=True)
    finished = [len(parts)]

    def progress(r: dict) -> None:
        finished[0] += 1
        if shards_path is not None:
            with open(shards_path, "a") as f:
                f.write(json.dumps(r) + "\n")
        print(f"  ManiSkill shard {finished[0]}/{len(jobs)}: {r['name']} at {r['height']} m, seeds "
              f"{r['seeds'][0]}-{r['seeds'][-1]}: mean {100 * r['mean']:.1f} %", flush=True)

    parts += map_jobs(_maniskill_shard, todo, backend=backend, workers=workers, on_result=progress) if todo else []
    table: dict = {}
    for name in policies:
        for h in heights:
            mine = sorted((r for r in parts if r["name"] == name and r["height"] == h), key=lambda r: r["seeds"][0])
            table.setdefault(name, {})[str(h)] = _summary(
                [v for r in mine for v in r["values"]], [s for r in mine for s in r["seeds"]],
                sum(r["wall_s_per_episode"] * r["trials"] for r in mine),
                [v for r in mine for v in r["bin_values"]], [v for r in mine for v in r["ik_values"]])
    return table


def _pct(summary: dict, key: str) -> float | None:
    """``100 * summary[key]`` rounded, None where the reading is missing."""
    return round(100 * summary[key], 2) if summary.get(key) is not None else None


def _row(name: str, vals) -> str:
    return f"{name:<28}" + "".join(f"{v:>9.1f}" if v is not None else f"{'-':>9}" for v in vals)


def run(out_dir: Path, trials: int, heights: tuple[float, ...] = PAPER_HEIGHTS_M,
        policies: tuple[str, ...] = ("gorm", "vbc"), seed: int = 0, maniskill_trials: int = 5,
        twin_baseline: bool = True, checkpoints_dir: Path | None = None, workers: int = 1,
        backend: str = "process") -> dict:
    """Measures the reachability table, prints it beside the paper's, writes ``out_dir/reach.json``.

    Args:
        out_dir: output folder (created).
        trials: twin episodes per height and policy (the paper: 500).
        heights: support heights (m).
        policies: planners from ``assets/checkpoints/planner_<name>`` ("gorm", "vbc", "masked_depth"), or
            "stand_still".
        seed: seed of the twin scenes; ManiSkill episodes use seeds seed..seed+maniskill_trials-1.
        maniskill_trials: ManiSkill episodes per height and policy (0: twin only).
        twin_baseline: add the ``stand_still`` row on the twin.
        checkpoints_dir: folder holding ``planner_<name>/`` (default ``assets/checkpoints``).
        workers: processes for the ManiSkill episodes (shards of ``MANISKILL_SHARD_TRIALS`` seeds).
        backend: how the shards run (``eval.shards.BACKENDS``).

    Returns:
        The JSON payload.
    """
    import quadwbg_ms

    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoints = Path(checkpoints_dir) if checkpoints_dir else assets_dir() / "checkpoints"
    missing = [n for n in policies if n != "stand_still" and not (checkpoints / f"planner_{n}" / "policy.pt").is_file()]
    if missing:
        raise ValueError(f"no planner_{missing[0]}/policy.pt in {checkpoints} (policies: gorm, vbc, masked_depth, "
                         "stand_still, or your own folder name)")
    rm = load_or_build(RMConfig(), progress=False)
    twin_names = list(policies) + (["stand_still"] if twin_baseline and "stand_still" not in policies else [])
    results: dict = {"twin": {}, "maniskill": {}}
    ik_check = IKReachCheck()
    for name in twin_names:
        fn = _policy_fn(name, checkpoints)
        results["twin"][name] = {str(h): twin_reachability(fn, h, trials, seed, rm, ik_check) for h in heights}
    if maniskill_trials > 0:
        results["maniskill"] = maniskill_table(tuple(policies), tuple(heights), maniskill_trials, seed, checkpoints,
                                               workers, backend, out_dir / "reach_maniskill_shards.jsonl")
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
    print("\nThe same final poses read by the RM bin holding them (no interpolation), mean (%)")
    for where, rows in results.items():
        for name, per_h in rows.items():
            print(_row(f"{where}: {name}", [_pct(per_h[str(h)], "bin_mean") for h in heights]))
    print("\nIK-verified (%): share of trials whose target grasp the arm reaches from the final body pose"
          "\n(multi-start IK within the joint limits, free of the body; the RM's own criterion, exact pose)")
    for where, rows in results.items():
        for name, per_h in rows.items():
            print(_row(f"{where}: {name}", [_pct(per_h[str(h)], "ik_share") for h in heights]))
    print("\nTwin: share of trials (%) whose reachability reaches t at some step (an RM switch at t latches)")
    for name, per_h in results["twin"].items():
        for t in LATCH_THRESHOLDS:
            print(_row(f"twin: {name}, t = {t}", [100 * per_h[str(h)]["latch"][str(t)]["share"] for h in heights]))
    payload = dict(
        figures_percent={where: {name: {str(h): round(100 * v[str(h)]["mean"], 2) for h in heights}
                                 for name, v in rows.items()} for where, rows in results.items()},
        bin_reachability_percent={where: {name: {str(h): _pct(v[str(h)], "bin_mean") for h in heights}
                                          for name, v in rows.items()} for where, rows in results.items()},
        ik_reachable_percent={where: {name: {str(h): _pct(v[str(h)], "ik_share") for h in heights}
                                      for name, v in rows.items()} for where, rows in results.items()},
        share_above_threshold_percent={where: {name: {str(h): round(100 * v[str(h)]["share_above_threshold"], 2)
                                                      for h in heights} for name, v in rows.items()}
                                       for where, rows in results.items()},
        details=results, paper_percent={k: dict(zip(map(str, PAPER_HEIGHTS_M), v)) for k, v in PAPER_PERCENT.items()},
        settings=dict(trials_twin=trials, trials_maniskill=maniskill_trials, heights_m=list(heights),
                      policies=list(policies), seed=seed, workers=workers, backend=backend,
                      high_level_steps=HIGH_LEVEL_STEPS,
                      control_steps_per_high_level=8, object_category="Cup", rm="RMConfig() default",
                      reach_threshold=REACH_THRESHOLD, ik_check=asdict(ik_check.config),
                      checkpoints=str(checkpoints),
                      masked_depth_source=dict(twin="ray-cast cylinder + stereo-like noise",
                                               maniskill="ideal depth under the ground-truth mask")),
        quadwbg_ms_version=quadwbg_ms.__version__)
    (out_dir / "reach.json").write_text(json.dumps(payload, indent=1))
    return payload


__all__ = ["PAPER_PERCENT", "latch_statistics", "maniskill_reachability", "maniskill_table",
           "reachability_upper_bound", "run", "twin_reachability"]
