"""``quadwbg eval track``: the scripted camera trajectory and the tracker's IoU on real renders."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from quadwbg_ms.eval.track import TrackEvalConfig, TrajectoryScript, run, run_trajectory, script_command, summarise

SPHERE_CENTRE_M = (0.325, -0.075, 0.625)
"""Tracking sphere of the default camera-frame RM, fixed here so the test needs no RM build."""
SPHERE_RADIUS_M = 0.187


def test_script_walks_toward_the_object_and_turns_to_it():
    s = TrajectoryScript()
    far_left = script_command(0.0, 2.5, 0.3, 0.5, s)
    assert 0 < float(far_left[0]) <= s.approach_speed_mps  # forward
    assert float(far_left[1]) == 0.0  # no sway while far
    assert float(far_left[2]) == pytest.approx(s.yaw_gain * 0.3)  # turns left toward a target on the left
    assert float(script_command(0.0, 2.5, -2.0, 0.5, s)[2]) == pytest.approx(-0.8)  # yaw rate clipped
    near = script_command(0.75, s.stop_distance_m, 0.0, 0.5, s)
    assert abs(float(near[0])) < 1e-6
    assert float(near[1]) == pytest.approx(s.sway_mps * math.sin(2 * math.pi * 0.75 / s.sway_period_s))
    heights = [float(script_command(t, 2.0, 0.0, 0.5, s)[3]) for t in (0.0, s.height_period_s / 4)]
    assert heights == pytest.approx([0.5, 0.5 + s.height_amplitude_m])


@pytest.fixture(scope="module")
def cup_env():
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401

    env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", object_category="Cup", support_height=0.0,
                   camera_resolution="424x240", robot_mode="base_5d", control_mode="base_5d")
    yield env
    env.close()


def test_tracker_follows_the_cup_on_a_rendered_trajectory(cup_env, tmp_path):
    """Six frames of the approach: every frame scored, the tracked mask overlaps the true one well,
    the table/JSON summary counts them, and the report shows them."""
    import json

    from quadwbg_ms.control.manipulation import LookAtTracker
    from quadwbg_ms.eval.report_html import ReportConfig, build_report
    from quadwbg_ms.perception import Perception, PerceptionConfig
    from quadwbg_ms.reach import ArmChain

    cfg = TrackEvalConfig(frames=6, categories=("Cup",), heights=(0.0,))
    tracker = LookAtTracker(ArmChain.from_kinematics(), SPHERE_CENTRE_M, SPHERE_RADIUS_M)
    perception = Perception(replace(PerceptionConfig(), detect_grasps=False))
    record = run_trajectory(cup_env, tracker, perception, seed=3, cfg=cfg, snapshot_frames=(2,))
    assert len(record["ious"]) + record["frames_out_of_view"] == 5
    assert len(record["ious"]) == len(record["gt_areas_px"]) >= 4
    assert record["lost_at_frame"] is None
    assert min(record["ious"]) > 0.6, record["ious"]
    assert [img.shape for img in record.pop("snapshots")] == [(240, 424, 3)]  # the one frame asked for
    doc = summarise([dict(record, category="Cup", height_m=0.0)], cfg, [3])
    assert doc["per_category"]["Cup"]["frames_scored"] == len(record["ious"])
    assert doc["overall"]["mean_iou"] == pytest.approx(sum(record["ious"]) / len(record["ious"]))
    (tmp_path / "track.json").write_text(json.dumps(doc))
    build_report(ReportConfig(out=tmp_path / "report", inputs=(tmp_path,), sample_frame=False))
    page = (tmp_path / "report" / "report.md").read_text()
    assert "Mask tracking on rendered trajectories" in page
    assert f"| Cup | 1 | {len(record['ious'])} | {doc['overall']['mean_iou']:.3f} | 0 |" in page


@pytest.mark.parametrize("field, value, message", [
    ("trajectories_per_category", 0, "trajectories-per-category"),
    ("frames", 1, "frames"),
    ("steps_per_frame", 0, "steps-per-frame"),
])
def test_bad_settings_are_refused(tmp_path, field, value, message):
    with pytest.raises(ValueError, match=message):
        run(replace(TrackEvalConfig(out=tmp_path), **{field: value}))


def test_unknown_category_is_refused(tmp_path):
    with pytest.raises((ValueError, KeyError), match="Mug"):
        run(TrackEvalConfig(out=tmp_path, categories=("Mug",)))
