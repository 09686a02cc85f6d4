"""The perception benchmark's per-stage figures on a short synthetic trajectory."""

import numpy as np

from quadwbg_ms.eval.bench_perception import bench_trajectories


def test_stage_figures_include_the_detector_alone():
    out = bench_trajectories(num_trajectories=1, num_frames=4)
    stages = out["stage_ms_424x240"]
    assert {"stereo", "registration", "tracking", "grasps", "grasp_detection", "open3d_normals_knn10"} <= set(stages)
    assert np.isfinite(stages["grasp_detection"])
    # the detector runs inside the pipeline's grasp stage (which also completes the target cloud)
    assert 0 < stages["grasp_detection"] <= stages["grasps"]
    assert out["trajectories"][0]["frames"] == 4 and 0.5 < out["mean_iou"] <= 1.0
