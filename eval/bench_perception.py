"""Perception benchmark on synthetic D415 scenes: depth error, mask IoU, ms per stage.

Run: ``python -m quadwbg_ms.eval.bench_perception --out-dir out/bench`` (CPU only).
Figures: stereo depth error against ideal depth on opaque / transparent / specular
targets; mask IoU of the full pipeline (stereo depth -> registration -> tracker) over
100-frame camera trajectories with the target in view; median ms per frame of stereo
(424x240, 640x360, 640x480), registration, tracking and grasp detection at 424x240, next
to Open3D's normal estimation on the same masked cloud as a yardstick.
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys
import time
from dataclasses import asdict

import numpy as np

from quadwbg_ms.perception import (
    Annotation,
    Perception,
    PerceptionConfig,
    StereoConfig,
    StereoDepth,
    depth_error_stats,
    mask_iou,
    masked_cloud,
)
from quadwbg_ms.perception.synthetic_render import SyntheticRig, look_at, render_view
from quadwbg_ms.perception.synthetic_trajectory import TARGET_ID, approach_trajectory, tabletop_scene

logger = logging.getLogger(__name__)

DEPTH_CASES = [("cylinder", "opaque"), ("box", "opaque"), ("sphere", "transparent"), ("box", "specular")]
RESOLUTIONS = [(424, 240), (640, 360), (640, 480)]


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def bench_depth(num_poses: int = 3) -> dict:
    """Stereo depth error per material on the target and on the floor (424x240)."""
    rig = SyntheticRig()
    stereo = StereoDepth()
    out: dict = {}
    for target, material in DEPTH_CASES:
        scene = tabletop_scene(target, material)
        tgt, floor = [], []
        for k, T in enumerate(approach_trajectory(num_poses, seed=10)):
            v = render_view(scene, rig, T, seed=k)
            f = v.frame
            d = stereo.compute(f.ir_left, f.ir_right, f.K_ir, f.baseline_m).depth_m
            tgt.append(depth_error_stats(d, v.depth_gt_m, v.seg_gt == TARGET_ID).as_dict())
            floor.append(depth_error_stats(d, v.depth_gt_m, v.seg_gt == 0).as_dict())
        out[f"{target}_{material}"] = {
            "target": {k: float(np.nanmean([s[k] for s in tgt])) for k in tgt[0]},
            "floor": {k: float(np.nanmean([s[k] for s in floor])) for k in floor[0]},
        }
    return out


def bench_stereo_speed(repeats: int = 15) -> dict:
    """Median ms of StereoDepth.compute per resolution and left-right check mode."""
    out = {}
    for w, h in RESOLUTIONS:
        rig = SyntheticRig(width=w, height=h)
        v = render_view(tabletop_scene("cylinder"), rig, look_at(np.array([0.05, -0.3, 0.4]), np.array([0, 0, 0.03])))
        f = v.frame
        for mode in ("internal", "full"):
            sd = StereoDepth(StereoConfig(lr_check=mode))
            ms = _median_ms(lambda sd=sd, f=f: sd.compute(f.ir_left, f.ir_right, f.K_ir, f.baseline_m), repeats)
            out[f"{w}x{h}_{mode}_lr"] = ms
    return out


class _TimedDetector:
    """Wraps a grasp detector and records the ms of each ``detect`` call (the detector alone,
    without the target-cloud completion that the pipeline's ``grasps`` stage also counts)."""

    def __init__(self, detector):
        self.detector = detector
        self.last_ms = float("nan")

    def detect(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.detector.detect(*args, **kwargs)
        finally:
            self.last_ms = 1e3 * (time.perf_counter() - t0)


def bench_trajectories(num_trajectories: int = 3, num_frames: int = 100) -> dict:
    """Full pipeline over approach trajectories: IoU per frame and ms per stage (``grasps``: the
    target cloud and its grasps; ``grasp_detection``: the detector's share of it)."""
    import open3d as o3d

    rig = SyntheticRig()
    targets = ["cylinder", "box", "sphere"]
    per_traj, timings, o3d_ms, cloud_sizes, grasp_counts = [], [], [], [], []
    for k in range(num_trajectories):
        target = targets[k % len(targets)]
        scene = tabletop_scene(target)
        p = Perception(PerceptionConfig())
        timed = p.detector = _TimedDetector(p.detector)
        ious = []
        for i, T in enumerate(approach_trajectory(num_frames, seed=100 + k)):
            v = render_view(scene, rig, T, seed=i)
            if i == 0:
                mask, grasps = p.reset(v.frame, Annotation.from_mask(v.seg_gt_rgb == TARGET_ID))
            else:
                timed.last_ms = float("nan")
                mask, grasps = p.step(v.frame)
                timings.append({**p.last_output.timings_ms, "grasp_detection": timed.last_ms})
                grasp_counts.append(len(grasps))
                if i % 10 == 1:  # yardstick on the same raw masked cloud the detector got
                    raw = masked_cloud(p.last_output.depth_m, v.frame.K_ir, mask, 1, p.config.mask_erode_px)
                    cloud_sizes.append(len(raw))
                    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(raw))
                    knn = o3d.geometry.KDTreeSearchParamKNN(10)
                    o3d_ms.append(_median_ms(lambda pc=pc, knn=knn: pc.estimate_normals(knn), 3))
            ious.append(mask_iou(mask, v.seg_gt == TARGET_ID))
        per_traj.append({"target": target, "frames": num_frames, "mean_iou": float(np.mean(ious)),
                         "min_iou": float(np.min(ious))})
        logger.info("trajectory %d (%s): mean IoU %.3f", k, target, per_traj[-1]["mean_iou"])
    stage_ms = {key: float(np.nanmedian([t[key] for t in timings])) for key in timings[0]}
    stage_ms["open3d_normals_knn10"] = float(np.median(o3d_ms))
    return {
        "trajectories": per_traj,
        "mean_iou": float(np.mean([t["mean_iou"] for t in per_traj])),
        "stage_ms_424x240": stage_ms,
        "stage_p90_ms_424x240": {key: float(np.nanpercentile([t[key] for t in timings], 90)) for key in timings[0]},
        "masked_cloud_points_median": float(np.median(cloud_sizes)),
        "frames_with_grasps": float(np.mean(np.array(grasp_counts) > 0)),
    }


def format_table(results: dict) -> str:
    """Readable summary of :func:`run`'s figures."""
    lines = ["Stereo depth error vs ideal depth (424x240, mean over poses)",
             f"{'case':22s} {'region':7s} {'valid':>6s} {'median mm':>10s} {'p90 mm':>8s} {'outliers>2cm':>13s}"]
    for case, regions in results["depth"].items():
        for region, s in regions.items():
            lines.append(f"{case:22s} {region:7s} {s['valid_fraction']:6.2f} {1e3 * s['median_abs_error_m']:10.1f} "
                         f"{1e3 * s['p90_abs_error_m']:8.1f} {s['outlier_fraction']:13.3f}")
    t = results["tracking"]
    lines.append(f"Mask IoU over trajectories: mean {t['mean_iou']:.3f}  " + ", ".join(
        f"{x['target']} {x['mean_iou']:.3f} (min {x['min_iou']:.3f})" for x in t["trajectories"]))
    lines.append("ms per frame (median), this machine, CPU")
    for k, v in results["stereo_ms"].items():
        lines.append(f"  stereo {k:24s} {v:7.1f}")
    for k, v in t["stage_ms_424x240"].items():
        lines.append(f"  424x240 {k:23s} {v:7.1f}   (p90 {t['stage_p90_ms_424x240'].get(k, float('nan')):.1f})")
    lines.append(f"  masked cloud: {t['masked_cloud_points_median']:.0f} points (median); "
                 f"frames with >= 1 grasp: {t['frames_with_grasps']:.2f}")
    return "\n".join(lines)


def run(out_dir: pathlib.Path, num_trajectories: int = 3, num_frames: int = 100) -> dict:
    """Run the benchmark, write ``out_dir/perception.json`` and return the figures."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = {
        "config": asdict(PerceptionConfig()),
        "depth": bench_depth(),
        "stereo_ms": bench_stereo_speed(),
        "tracking": bench_trajectories(num_trajectories, num_frames),
    }
    results["wall_s"] = time.perf_counter() - t0
    (out_dir / "perception.json").write_text(json.dumps(results, indent=2, default=float))
    logger.info("\n%s", format_table(results))
    return results


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=pathlib.Path, default=pathlib.Path("out/bench"))
    parser.add_argument("--trajectories", type=int, default=3)
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    results = run(args.out_dir, args.trajectories, args.frames)
    sys.stdout.write(format_table(results) + "\n")


if __name__ == "__main__":
    main()
