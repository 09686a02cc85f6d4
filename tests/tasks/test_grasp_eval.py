"""QuadWBG-GraspEval-v1 and the grasp evaluation: a known-good grasp lifts; the eval resumes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from quadwbg_ms.eval.grasp import GraspEvalConfig, execute_grasp, run


def top_down_grasp(env) -> np.ndarray:
    u = env.unwrapped
    centre = u.object_centre()[0].numpy()
    q = u.object.pose.q[0].numpy()
    yaw = 2 * np.arctan2(q[3], q[0])
    approach, closing = np.array([0, 0, -1.0]), np.array([np.cos(yaw), np.sin(yaw), 0.0])
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = approach, closing, np.cross(approach, closing)
    pose[:3, 3] = centre
    return pose


def test_camera_looks_at_the_object(make_env):
    env = make_env("QuadWBG-GraspEval-v1", obs_mode="rgb+depth+segmentation", object_id="cube_box",
                   camera_resolution="424x240")
    obs, _ = env.reset(seed=0)
    actor_id = env.unwrapped.object._objs[0].per_scene_id
    seg = obs["sensor_data"]["wrist"]["segmentation"][0, ..., 0]
    vs, us = torch.nonzero(seg == actor_id, as_tuple=True)
    assert len(vs) > 200
    assert abs(float(us.float().mean()) - 212) < 60 and abs(float(vs.float().mean()) - 120) < 50


@pytest.mark.parametrize("object_id", ["cube_box", "orange"])
def test_known_good_grasp_lifts_and_bad_one_misses(make_env, object_id):
    env = make_env("QuadWBG-GraspEval-v1", obs_mode="state", object_id=object_id)
    env.reset(seed=0)
    assert execute_grasp(env, top_down_grasp(env)) == "success"
    env.reset(seed=0)
    pose = top_down_grasp(env)
    pose[:3, 3] += [0.3, 0.0, 0.0]  # 30 cm beside the object
    assert execute_grasp(env, pose) == "missed"


def test_eval_writes_json_and_resumes(tmp_path):
    cfg = GraspEvalConfig(trials=1, out=tmp_path, categories=("Ball",), variants=("stereo",))
    doc = run(cfg)
    assert doc["per_category"]["stereo"]["Ball"]["trials"] == 1
    written = json.loads((tmp_path / "grasp.json").read_text())
    assert written["trials"] == 1 and written["version"]
    lines = (tmp_path / "grasp_trials.jsonl").read_text().splitlines()
    assert len(lines) == 1
    run(cfg)  # resumes: nothing left to do, nothing appended
    assert len((tmp_path / "grasp_trials.jsonl").read_text().splitlines()) == 1
    # the report shows the measured row beside the paper's figure
    from quadwbg_ms.eval.report_html import ReportConfig, build_report

    page = build_report(ReportConfig(out=tmp_path / "report", inputs=(tmp_path,), sample_frame=False)).read_text()
    rate = 100 * doc["per_category"]["stereo"]["Ball"]["success_rate"]
    assert f"{rate:.1f} (1)" in page and "91.66" in page
    assert (tmp_path / "report" / "report.md").exists()


def test_report_without_inputs_says_so(tmp_path):
    from quadwbg_ms.eval.report_html import ReportConfig, build_report

    with pytest.raises(FileNotFoundError, match="no evaluation outputs"):
        build_report(ReportConfig(out=tmp_path / "r", inputs=(tmp_path / "empty",), sample_frame=False))


def test_eval_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="trials"):
        run(GraspEvalConfig(trials=0, out=tmp_path))
    with pytest.raises(ValueError, match="category"):
        run(GraspEvalConfig(trials=1, out=tmp_path, categories=("Banana",)))
