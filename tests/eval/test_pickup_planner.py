"""``quadwbg eval pickup --planner gorm|vbc|masked_depth``: the planner-driven pick-up with perception in the loop."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from quadwbg_ms.eval.pickup_planner import REASONS, PickupPlannerConfig, run, top_down_target
from quadwbg_ms.eval.pickup_planner_trial import PlannerTrialRunner, _motion, _posture, _rules_over, mask_ray_point
from quadwbg_ms.reach.so3 import make_pose, rot_z


def test_far_target_without_depth_is_placed_beyond_the_stereo_range():
    """A tracked mask with no valid depth anywhere near it (a target past the stereo's 3 m) still gives the
    planner a point: on the mask centroid's ray at the range given; with depth near the mask, at its median."""
    K = np.array([[300.0, 0.0, 212.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    mask = np.zeros((240, 424), bool)
    mask[100:104, 260:264] = True  # centroid (261.5, 101.5)
    depth = np.zeros((240, 424))
    p = mask_ray_point(mask, depth, K, 3.0)
    assert p == pytest.approx([(261.5 - 212.0) / 300.0 * 3.0, (101.5 - 120.0) / 300.0 * 3.0, 3.0])
    depth[98:106, 258:266] = np.nan
    depth[99:101, 259:262] = 2.0  # within the mask grown by 3 px
    assert mask_ray_point(mask, depth, K, 3.0)[2] == pytest.approx(2.0)


def test_top_down_target_is_a_rotation_pointing_down():
    pose = top_down_target(torch.tensor([1.0, 2.0, 0.1], dtype=torch.float64), torch.eye(4, dtype=torch.float64))
    rot = pose[:3, :3]
    assert torch.allclose(rot.T @ rot, torch.eye(3, dtype=torch.float64), atol=1e-9)
    assert float(torch.linalg.det(rot)) == pytest.approx(1.0)
    assert rot[:, 0].tolist() == pytest.approx([0.0, 0.0, -1.0])  # approach (x) straight down
    assert float(rot[:2, 1] @ torch.tensor([1.0, 2.0], dtype=torch.float64)) == pytest.approx(0.0, abs=1e-9)


def test_short_episode_records_an_outcome_and_resumes(tmp_path):
    """One GORM-planner Ball trial cut to 12 high-level steps: a recorded outcome, the JSON, the per-frame
    trace (with its frame images), and a rerun that runs nothing new."""
    cfg = PickupPlannerConfig(high_level_steps=12, trace=True, trace_frames_dir=str(tmp_path / "frames"))
    doc = run(tmp_path, 1, planners=("gorm",), categories=("Ball",), heights=(0.0,), config=cfg)
    lines = (tmp_path / "pickup_trials.jsonl").read_text().splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    assert record["outcome"] in ("success",) + REASONS
    assert record["planner"] == "gorm" and record["high_level_steps"] <= 12
    assert record["outcome_grasped"] == record["outcome"] and "outcome_tcp_distance" in record  # every record
    assert 10 <= record["object_settle_steps"] <= cfg.object_settle_steps and isinstance(record["plan_attempts"], list)
    trace = record["trace"]
    n = record["high_level_steps"]
    assert 2 * (n - 1) <= len(trace) <= 2 * n  # two frames per high-level step (none after the switch)
    first = trace[0]
    assert first["status"] == "tracked" and first["true_px"] > 0 and 0.0 < first["iou"] <= 1.0
    assert first["centre_in_image"] and 1.0 < first["cam_to_object_m"] < 4.0
    assert 0.0 <= first["look_err_true_rad"] < 0.5
    assert len(list((tmp_path / "frames").rglob("*.png"))) == len(trace)
    assert doc["per_planner"]["gorm"]["Ball"]["trials"] == 1
    assert json.loads((tmp_path / "pickup.json").read_text())["settings"]["planners"] == ["gorm"]
    run(tmp_path, 1, planners=("gorm",), categories=("Ball",), heights=(0.0,), config=cfg)
    assert len((tmp_path / "pickup_trials.jsonl").read_text().splitlines()) == 1


def test_masked_depth_planner_sees_the_tracked_targets_stereo_depth(tmp_path, monkeypatch):
    """The masked-depth baseline in the pick-up loop: its policy gets the 48 x 27 image of the last frame's
    stereo depth under the tracked mask (the target ~1.5-3.5 m from the camera fills a few cells), and the
    trial is recorded under its name."""
    images = []
    image = PlannerTrialRunner._masked_depth

    def recorded(self):
        images.append(image(self))
        return images[-1]

    monkeypatch.setattr(PlannerTrialRunner, "_masked_depth", recorded)
    cfg = PickupPlannerConfig(high_level_steps=6, video_trials=0)
    doc = run(tmp_path, 1, planners=("masked_depth",), categories=("Ball",), heights=(0.0,), config=cfg)
    record = json.loads((tmp_path / "pickup_trials.jsonl").read_text())
    assert record["planner"] == "masked_depth" and record["outcome"] in ("success",) + REASONS
    assert doc["per_planner"]["masked_depth"]["Ball"]["trials"] == 1
    assert len(images) >= 5 and all(im.shape == (1, 1, 27, 48) for im in images)
    seen = [im[im > 0] for im in images]
    assert all(len(d) > 0 for d in seen[1:])  # the target is tracked from the first frame on
    assert all(float(d.min()) > 0.5 and float(d.max()) < 4.0 for d in seen if len(d))


def test_failed_grasp_is_followed_by_another_within_the_episode(tmp_path, monkeypatch):
    """A Ball trial whose executed grasps are replaced by ones that fail (slipped, then missed) after 40 env
    steps: with ``max_regrasps=1`` the trial re-acquires the target where it stands and executes a second
    grasp, in the steps the first one left, and ends with the second one's failure."""
    calls = []

    def failing_grasp(self, u, record, candidates, base, supports, arm_idx, t0, max_steps=None, **kw):
        calls.append(dict(max_steps=max_steps, tracking=self.perception.initialised))
        for _ in range(40):
            self._send(u, self.q_cmd[0], 0.0)  # fingers closed on nothing
        label = "slipped" if len(calls) == 1 else "missed"
        return dict(record, executed=True, outcome=label, outcome_grasped=label, outcome_tcp_distance=label,
                    grasp_steps=40)

    monkeypatch.setattr(PlannerTrialRunner, "_grasp", failing_grasp)
    cfg = PickupPlannerConfig(high_level_steps=100, max_regrasps=1, video_trials=0)
    run(tmp_path, 1, planners=("gorm",), categories=("Ball",), heights=(0.0,), config=cfg)
    record = json.loads((tmp_path / "pickup_trials.jsonl").read_text())
    assert len(calls) == 2 and record["grasps_executed"] == 2
    assert record["outcome"] == "missed" and record["outcome_tcp_distance"] == "missed"
    assert [a["outcome"] for a in record["plan_attempts"]] == ["slipped", "missed"]
    assert calls[1]["tracking"]  # the target was found again before the second grasp was planned
    assert record["reacquisitions"] >= 1
    # the first grasp's 40 steps and the arm's way back came out of the second one's steps
    assert calls[1]["max_steps"] <= calls[0]["max_steps"] - 40 - cfg.settle_steps
    assert record["plan_attempts"][1]["step"] >= record["plan_attempts"][0]["step"] + 5


def test_outcome_under_each_rule_over_the_executed_grasps():
    first = dict(outcome="slipped", outcome_grasped="success", outcome_tcp_distance="slipped")
    second = dict(outcome="missed", outcome_grasped="missed", outcome_tcp_distance="missed")
    assert _rules_over([first, second]) == dict(outcome_grasped="success", outcome_tcp_distance="missed")
    assert _rules_over([second]) == dict(outcome_grasped="missed", outcome_tcp_distance="missed")
    assert _rules_over([]) == {}


def test_posture_and_motion_of_body_poses():
    pitch = 0.3  # nose down: the body's x axis points below the horizon
    rot = torch.tensor([[math.cos(pitch), 0.0, math.sin(pitch)], [0.0, 1.0, 0.0],
                        [-math.sin(pitch), 0.0, math.cos(pitch)]], dtype=torch.float64)
    pose = make_pose(rot, torch.tensor([1.0, 2.0, 0.42], dtype=torch.float64))
    assert _posture(pose[None])[0].tolist() == pytest.approx([0.42, pitch])
    moved = make_pose(rot_z(torch.tensor(0.25, dtype=torch.float64)) @ rot,
                      torch.tensor([1.3, 2.4, 0.42], dtype=torch.float64))
    dist, angle = _motion(pose, moved)
    assert dist == pytest.approx(0.5) and angle == pytest.approx(0.25, abs=1e-6)


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="unknown planner"):
        run(tmp_path, 1, planners=("nope",))
    with pytest.raises(ValueError, match="workers"):
        run(tmp_path, 1, workers=0)
    with pytest.raises(ValueError, match="reacquire_from"):
        run(tmp_path, 1, config=PickupPlannerConfig(reacquire_from="nope"))
    with pytest.raises(ValueError, match="grasp_start"):
        run(tmp_path, 1, config=PickupPlannerConfig(grasp_start="nope"))
    with pytest.raises(ValueError, match="max_replans"):
        run(tmp_path, 1, config=PickupPlannerConfig(max_replans=-1))
    with pytest.raises(ValueError, match="max_regrasps"):
        run(tmp_path, 1, config=PickupPlannerConfig(max_regrasps=-1))
    with pytest.raises(ValueError, match="switch_threshold"):
        run(tmp_path, 1, config=PickupPlannerConfig(switch_threshold=1.5))
    assert not list(tmp_path.iterdir())  # nothing written before the checks


def test_switch_threshold_reaches_the_runners_switch():
    """The runner's phase switch latches on a grasp pose just above the configured threshold, not below."""
    from quadwbg_ms.paths import assets_dir

    runner = PlannerTrialRunner(PickupPlannerConfig(switch_threshold=0.8), "gorm", assets_dir() / "checkpoints")
    assert runner.switch_config.reachability_threshold == 0.8
    # a pose in front of the arm's base, with the reachability the RM gives it
    pose = make_pose(torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=torch.float64),
                     torch.tensor([0.55, 0.0, 0.1], dtype=torch.float64))[None]
    r = float(runner.rm.reachability(pose)[0])
    assert r > 0.0
    for threshold, latches in ((r - 0.01, True), (min(r + 0.01, 1.0), False)):
        runner.switch_config = type(runner.switch_config)(reachability_threshold=threshold)
        switch = runner._switch_cls(1, runner.rm, runner.switch_config)
        assert bool(switch.update(pose)[0]) is latches


@pytest.mark.slow
def test_two_shards_on_a_local_ray_cluster(tmp_path):
    """Two object instances = two shards, run by a 2-worker Ray cluster; the driver logs both."""
    cfg = PickupPlannerConfig(high_level_steps=8, video_trials=0)
    doc = run(tmp_path, 2, planners=("gorm",), categories=("Ball",), heights=(0.0,), config=cfg, workers=2,
              backend="ray")
    assert doc["per_planner"]["gorm"]["Ball"]["trials"] == 2
    assert len((tmp_path / "pickup_trials.jsonl").read_text().splitlines()) == 2


def test_report_puts_the_papers_row_beside_each_planner():
    """The report's pick-up table: GORM beside the paper's Ours, the VBC-reward planner beside w/o GORM, the
    masked-depth planner beside VBC (per category and the mean with the paper's std); unknown planners get none."""
    from quadwbg_ms.eval.report_html import _planner_pickup_section

    cell = dict(trials=4, success_rate=0.75, failures={"missed": 1})
    doc = dict(per_planner={p: {"Long Box": cell} for p in ("gorm", "vbc", "masked_depth", "mine")},
               overall={p: dict(mean_success_rate=0.75, std_across_categories=0.0)
                        for p in ("gorm", "vbc", "masked_depth", "mine")}, settings={"success_rule": "grasped"})
    header, rows = _planner_pickup_section(doc)
    assert header[-1] == "paper %"
    paper = {(r[0], r[1]): r[-1] for r in rows}
    assert paper[("gorm", "Long Box")] == 89.67 and paper[("vbc", "Long Box")] == 55.85
    assert paper[("masked_depth", "Long Box")] == 28.57 and paper[("mine", "Long Box")] == "–"
    assert paper[("masked_depth", "mean (std)")] == "57.3 (14.53)" and paper[("gorm", "mean (std)")] == "87.9 (3.46)"
    assert [r[2] for r in rows if r[1] == "Long Box"] == ["75.0 (4)"] * 4


def _stub_runner(cfg=None):
    """A trial runner without a simulator: only what the re-acquisition prism reads (``_remember``,
    ``_refresh_anchor``, ``_reacquire``) on a stub perception whose last output is set by the test."""
    from types import SimpleNamespace

    from quadwbg_ms.perception import StereoConfig

    r = PlannerTrialRunner.__new__(PlannerTrialRunner)
    r.cfg = cfg or PickupPlannerConfig()
    r._anchor, r._target_world_pts, r._fresh = None, None, False
    r.perception = SimpleNamespace(last_output=None, config=SimpleNamespace(stereo=StereoConfig()))
    return r


def _looking_along_x(camera_xyz):
    """A frame whose IR-left camera (OpenCV axes) sits at ``camera_xyz`` looking along world +x (base = world)."""
    from types import SimpleNamespace

    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = camera_xyz
    K = np.array([[333.0, 0.0, 212.0], [0.0, 333.0, 120.0], [0.0, 0.0, 1.0]])
    frame = SimpleNamespace(T_base_from_cam=T, K_ir=K, baseline_m=0.055, ir_left=np.zeros((240, 424), np.uint8))
    return frame, torch.eye(4, dtype=torch.float64)[None]


def _output(points_cam, mask=None, depth=None):
    from types import SimpleNamespace

    mask = np.zeros((240, 424), bool) if mask is None else mask
    return SimpleNamespace(object_points=np.asarray(points_cam, dtype=np.float64).reshape(-1, 3), mask=mask,
                           depth_m=np.zeros((240, 424)) if depth is None else depth, grasps=None)


def test_reacquisition_prism_follows_the_nearest_tracked_cloud_and_starts_without_one():
    """Where the lost target is searched (session 22): a first frame with a mask but no depth on it gives a
    prism around the mask's ray; the first cloud replaces it, stretched along the line of sight by the
    stereo's depth error at its range; a cloud only a little nearer keeps it, a much nearer one (less
    depth error) rebuilds it; the prism a failed grasp leaves is kept; without a cloud and nothing with
    depth in the prism, the re-acquisition reports the target out of view instead of failing."""
    from quadwbg_ms.perception import TargetOutOfViewError

    r = _stub_runner()
    frame, base = _looking_along_x([0.0, 0.0, 0.8])
    mask = np.zeros((240, 424), bool)
    mask[118:123, 210:215] = True  # a target straight ahead, no depth on it; the table around it at 2.5 m
    depth = np.zeros((240, 424))
    depth[115:126, 207:218] = 2.5
    depth[mask] = 0.0
    r.perception.last_output = _output(np.zeros((0, 3)), mask, depth)
    r._remember(frame, base)
    r._refresh_anchor(frame, base)
    a = r._anchor
    assert a is not None and np.isinf(a.range_m) and a.centre[0] == pytest.approx(2.5, abs=0.02)
    assert a.along == pytest.approx([1.0, 0.0], abs=1e-6) and a.along_m > 0.0

    def cloud_at(x):  # a 6 cm ball of points straight ahead, x metres away (camera frame: z forward)
        rng = np.random.default_rng(0)
        return np.stack([rng.uniform(-0.03, 0.03, 200), rng.uniform(-0.03, 0.03, 200),
                         x + rng.uniform(-0.03, 0.03, 200)], 1)

    for x, rebuilt in ((2.4, True), (2.2, False), (1.5, True)):
        before = r._anchor
        r.perception.last_output = _output(cloud_at(x))
        r._remember(frame, base)
        r._refresh_anchor(frame, base)
        assert (r._anchor is not before) == rebuilt, x
        assert r._anchor.range_m == pytest.approx(x if rebuilt else before.range_m, abs=0.01)
    sigma = r.cfg.reacquire_disparity_px / (333.0 * 0.055)
    assert r._anchor.along_m == pytest.approx(sigma * r._anchor.range_m ** 2, rel=0.05)  # ~3 cm at 1.5 m
    r._search_again = PlannerTrialRunner._search_again.__get__(r)
    r.perception.lose_target = lambda: None
    r._forget_grasps = lambda: None
    r._search_again()
    kept = r._anchor
    assert kept.range_m == 0.0 and kept.along_m == 0.0
    r.perception.last_output = _output(cloud_at(0.6))
    r._remember(frame, base)
    r._refresh_anchor(frame, base)
    assert r._anchor is kept

    r = _stub_runner()
    r._anchor = a  # the mask-ray prism, no cloud yet, and nothing with depth inside it in this frame
    r.perception.reacquire_in_region = lambda frame, region, accept, min_px: None
    with pytest.raises(TargetOutOfViewError):
        r._reacquire(frame, base)
    with pytest.raises(TargetOutOfViewError):  # the hull rule (an ablation) has no cloud to project either
        r._reacquire_hull(frame, np.eye(4))
