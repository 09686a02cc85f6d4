"""Timings of the reach module: RM build / load, 4096 RM queries, GORM reward for 4096 envs.

``run(out_dir)`` prints a table (with the settings) and writes ``reach.json``. Targets of the
issue: RM build <= 120 s at the default resolution, 4096 queries <= 5 ms, GORM reward for
4096 envs <= 5 ms.
"""

from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import torch

import quadwbg_ms
from quadwbg_ms.reach import GORM, GORMConfig, RMConfig, SupportBoxes, load_or_build
from quadwbg_ms.reach.rm import cache_path
from quadwbg_ms.reach.so3 import make_pose, quaternion_to_matrix, rot_y, rot_z

TARGETS_S = {"rm_build_s": 120.0, "rm_query_4096_ms": 5.0, "gorm_reward_4096_ms": 5.0}


def _median_ms(fn, repeats: int = 30, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _targets(n: int, gen: torch.Generator) -> tuple[torch.Tensor, SupportBoxes]:
    height = torch.tensor([0.0, 0.3, 0.75, 1.0])[torch.arange(n) % 4]
    yaw = torch.rand(n, generator=gen) * 2 * math.pi
    rot = rot_z(yaw) @ rot_y(math.pi / 2 - 0.8 * torch.rand(n, generator=gen))
    pos = torch.stack([torch.rand(n, generator=gen) * 4 - 2, torch.rand(n, generator=gen) * 4 - 2,
                       height + 0.05], -1)
    away = torch.stack([torch.cos(yaw), torch.sin(yaw)], -1)
    return make_pose(rot, pos), SupportBoxes.table(pos[:, :2] + 0.2 * away, (0.6, 0.6), height)


def run(out_dir: Path, rebuild: bool = True, num_envs: int = 4096, gorm_build_envs: int = 256,
        threads: int | None = 1) -> dict:
    """Measures and writes ``out_dir/reach.json``.

    Args:
        out_dir: output folder.
        rebuild: time a fresh RM build in a temporary cache (else only the cached load).
        num_envs: batch of the query and reward timings.
        gorm_build_envs: envs whose GORM build is timed (reported per env too).
        threads: torch threads for the query/reward timings (1: on the shared 2-core machine a
            second intra-op thread mostly spin-waits; None keeps torch's setting).
    """
    previous_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        return _run(Path(out_dir), rebuild, num_envs, gorm_build_envs)
    finally:
        torch.set_num_threads(previous_threads)


def _run(out_dir: Path, rebuild: bool, num_envs: int, gorm_build_envs: int) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    config = RMConfig()
    figures: dict = {}
    if rebuild:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            rm = load_or_build(config, cache_root=Path(tmp), force=True, progress=True)
            figures["rm_build_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            load_or_build(config, cache_root=Path(tmp))
            figures["rm_load_s"] = time.perf_counter() - t0
            load_or_build(config)  # make sure the default cache holds it as well
    else:
        rm = load_or_build(config)
        t0 = time.perf_counter()
        load_or_build(config)
        figures["rm_load_s"] = time.perf_counter() - t0
    gen = torch.Generator().manual_seed(0)
    pos = rm.grid.centres()[rm.voxel_index > 0]
    pos = pos[torch.randint(pos.shape[0], (num_envs,), generator=gen)]
    quat = torch.randn(num_envs, 4, generator=gen)
    queries = make_pose(quaternion_to_matrix(quat), pos)
    figures["rm_query_4096_ms"] = _median_ms(lambda: rm.reachability(queries))
    targets, supports = _targets(num_envs, gen)
    t0 = time.perf_counter()
    sub = SupportBoxes(supports.pose[:gorm_build_envs], supports.half_extents_m[:gorm_build_envs],
                       supports.valid[:gorm_build_envs])
    part = GORM.build(targets[:gorm_build_envs], rm, sub, generator=gen)
    build_s = time.perf_counter() - t0
    figures["gorm_build_per_env_ms"] = build_s / gorm_build_envs * 1e3
    figures["gorm_feasible_share"] = float((part.num_valid > 0).float().mean())
    # the reward timing needs E full candidate sets: tile the built ones over the 4096 envs
    reps = -(-num_envs // gorm_build_envs)
    tile = lambda x: x.repeat(reps, *([1] * (x.dim() - 1)))[:num_envs]  # noqa: E731
    gorm = GORM(tile(part.target_pose), tile(part.position_m), tile(part.quaternion), tile(part.reachability),
                tile(part.num_valid), part.config)
    base = gorm.candidates_world()[:, 0].clone()
    base[:, :3, 3] += torch.randn(num_envs, 3, generator=gen) * 0.3
    figures["gorm_reward_4096_ms"] = _median_ms(lambda: gorm.reward(base))
    settings = {"rm": asdict(config), "gorm": asdict(GORMConfig()), "num_envs": num_envs,
                "gorm_build_envs": gorm_build_envs, "torch_threads": torch.get_num_threads(),
                "device": "cpu", "rm_bins": list(rm.reachable.shape),
                "rm_reachable_bins": int(rm.reachable.sum()), "rm_cache": str(cache_path(config))}
    rows = [("RM build (default resolution)", "rm_build_s", "s"), ("RM load from cache", "rm_load_s", "s"),
            ("RM reachability, 4096 poses", "rm_query_4096_ms", "ms"),
            ("GORM build per env", "gorm_build_per_env_ms", "ms"),
            ("GORM reward, 4096 envs", "gorm_reward_4096_ms", "ms")]
    print(f"{'reach benchmark':<34}{'measured':>12}{'target':>10}")
    print("-" * 56)
    for label, key, unit in rows:
        if key in figures:
            target = TARGETS_S.get(key)
            print(f"{label:<34}{figures[key]:>9.3f} {unit:<2}{(f'<= {target:g}' if target else ''):>10}")
    print(f"settings: voxel {config.voxel_size_m} m, {config.num_orientations} orientations, "
          f"{config.num_samples / 1e6:.0f} M FK samples, K = {GORMConfig().num_candidates} candidates, "
          f"torch threads {torch.get_num_threads()} (RM build: 1), cpu")
    payload = {"figures": figures, "targets": TARGETS_S, "settings": settings,
               "quadwbg_ms_version": quadwbg_ms.__version__}
    (out_dir / "reach.json").write_text(json.dumps(payload, indent=2))
    return payload
