"""The oracle pick-up run's pieces that need no simulator: rim targets, the centre estimate, the trial log."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from quadwbg_ms.eval.pickup_oracle import (
    OracleTrialRunner,
    PickupOracleConfig,
    _oracle_targets,
    oracle_variants,
)

DT = torch.float64


def test_rim_target_sits_on_the_near_rim_closing_radially():
    centre = torch.tensor([2.0, 1.0, 0.78], dtype=DT)
    targets = dict(_oracle_targets(centre, torch.tensor([0.0, 1.0, 0.5]), 0.03, rim_radius_m=0.077))
    assert list(targets) == ["top_centre", "side_centre", "top", "rim"]
    rim = targets["rim"]
    assert torch.allclose(rim[:3, 3], torch.tensor([2.0 - 0.077, 1.0, 0.78 + 0.015], dtype=DT))  # robot side
    assert torch.allclose(rim[:3, 0], torch.tensor([0.0, 0.0, -1.0], dtype=DT))  # top-down
    assert abs(float(rim[0, 1])) == pytest.approx(1.0)  # closing along the radius (world x here)
    assert float(torch.linalg.det(rim[:3, :3])) == pytest.approx(1.0)
    variants = oracle_variants("rim", rim, centre[:2])
    assert variants.shape == (5, 4, 4)
    radius = torch.linalg.norm(variants[:, :2, 3] - centre[:2], dim=-1)
    assert torch.allclose(radius, torch.full((5,), 0.077, dtype=DT))  # moved along the rim
    radial = (variants[:, :2, 3] - centre[:2]) / radius[:, None]
    assert torch.allclose((variants[:, :2, 1] * radial).sum(-1).abs(), torch.ones(5, dtype=DT))  # still radial
    assert torch.allclose(variants[:, 2, 3], rim[2, 3].expand(5))
    assert "rim" not in dict(_oracle_targets(centre, torch.tensor([0.0, 1.0, 0.5]), 0.03))


def _runner_with_cloud(points: np.ndarray, support_top_m: float | None) -> OracleTrialRunner:
    runner = object.__new__(OracleTrialRunner)  # no RMs or perception needed for the estimate
    runner.cfg = PickupOracleConfig()
    runner.perception = SimpleNamespace(last_output=SimpleNamespace(object_points=points, grasps=[]))
    runner._frame_T, runner._frame_base, runner._fresh = np.eye(4), torch.eye(4, dtype=DT)[None], True
    runner._support_top_m = support_top_m
    return runner


def test_centre_estimate_takes_the_bottom_from_the_support():
    """Seen from above, the lowest seen point of a can is well above its bottom; the support's top is not."""
    pts = np.array([[0.0, 0.0, 0.10], [0.02, 0.0, 0.20], [0.0, 0.02, 0.25]])
    _, target, centre = _runner_with_cloud(pts, None)._grasps_world()
    assert float(centre[2]) == pytest.approx(0.175)
    assert torch.allclose(target, torch.as_tensor(pts.mean(0)))
    runner = _runner_with_cloud(pts, 0.0)
    _, _, centre = runner._grasps_world()
    assert float(centre[2]) == pytest.approx(0.125)
    runner.cfg = PickupOracleConfig(centre_xy="mean")
    _, _, centre = runner._grasps_world()
    assert float(centre[0]) == pytest.approx(pts[:, 0].mean())


def test_box_centre_is_the_middle_of_the_top_view_rectangle():
    """An L of points (a dense body, a sparse handle), turned and shifted: the rectangle's middle is the
    bounding-box centre, the points' mean is pulled towards the body."""
    import math

    from quadwbg_ms.eval.pickup_oracle import box_centre_xy

    body = [(x, y, 0.0) for x in np.linspace(0, 0.2, 40) for y in np.linspace(0, 0.06, 12)]
    handle = [(x, y, 0.0) for x in np.linspace(0.02, 0.06, 5) for y in np.linspace(0.06, 0.18, 6)]
    c, s = math.cos(0.5), math.sin(0.5)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    shift = torch.tensor([1.0, 2.0, 0.0], dtype=DT)
    pts = torch.tensor(body + handle, dtype=DT) @ rot.T + shift
    true = (torch.tensor([0.1, 0.09, 0.0], dtype=DT) @ rot.T + shift)[:2]
    assert torch.allclose(box_centre_xy(pts), true, atol=1e-6)
    assert float(torch.linalg.norm(pts.mean(0)[:2] - true)) > 0.03


def _all_feasible_planner(planned: list, index: int):
    """A fake ``GraspPlanner.plan`` finding every candidate feasible and choosing ``index``; it keeps the
    candidates it got in ``planned``."""
    from quadwbg_ms.control.manipulation import GraspFailure

    def plan(q_now, cands, base, supports):
        planned.append(cands[0].clone())
        return SimpleNamespace(failure=torch.tensor([int(GraspFailure.NONE)]), index=torch.tensor([index]),
                               candidate_failure=torch.zeros(1, len(cands[0]), dtype=torch.long),
                               q_pre=torch.zeros(1, 6, dtype=DT), via=None, self_free_from=None)

    return plan


def test_earlier_placements_list_only_the_attempts_before_the_result():
    runner = object.__new__(OracleTrialRunner)
    runner.cfg = PickupOracleConfig(max_placements=2)
    u = SimpleNamespace(object_instance=["apple"])
    env = SimpleNamespace(reset=lambda seed, options=None: None, unwrapped=u)
    base = torch.eye(4, dtype=DT)[None]
    runner.settle_object = lambda u: 100
    runner.base_choices = lambda u, h, gen, supports: [dict(base=base)]
    runner.place_at = lambda u, choice: dict(gorm_target="top_centre")
    seen = []

    def next_base(choices, tried, supports, grasps):
        seen.append(grasps)
        return dict(base=base + 0.2)

    runner._next_base = next_base
    outcomes = iter(["unreachable", "no_grasp"])
    runner._attempt = lambda u, rec, h, t0, carried: (dict(rec, outcome=next(outcomes)), torch.zeros(3, 4, 4))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("quadwbg_ms.eval.pickup_oracle._support_boxes", lambda u, h: None)
        rec = runner.run_trial(env, 7, 0.0)
    assert rec["outcome"] == "no_grasp" and rec["placement"] == 2
    assert [e["outcome"] for e in rec["earlier_placements"]] == ["unreachable"]  # not the final attempt again
    assert len(seen) == 1 and seen[0].shape == (3, 4, 4)  # the next base saw the first attempt's candidates
    assert rec["outcome_grasped"] == "no_grasp"


def test_deeper_copies_only_for_top_down_grasps_above_the_centre():
    from quadwbg_ms.eval.pickup_oracle import with_deeper_copies
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    side = torch.eye(3, dtype=DT)
    grasps = torch.stack([make_pose(down, torch.tensor([0.0, 0.0, 0.23], dtype=DT)),  # top of a tall can
                          make_pose(side, torch.tensor([0.0, 0.0, 0.12], dtype=DT)),  # side grasp
                          make_pose(down, torch.tensor([0.0, 0.0, 0.13], dtype=DT))])  # ball top-down at its equator
    out = with_deeper_copies(grasps, torch.tensor([0.0, 0.0, 0.125], dtype=DT), (0.03,))
    assert [round(float(z), 3) for z in out[:, 2, 3]] == [0.2, 0.23, 0.12, 0.13]
    assert torch.equal(out[1:], grasps)
    assert torch.equal(with_deeper_copies(grasps, torch.zeros(3, dtype=DT), ()), grasps)


def test_palm_clearance_backs_grasps_off_a_rim_under_the_palm():
    """A cup-rim grasp whose palm front (4 cm behind the TCP) would sit 5 mm above the rim is backed off
    until it is 1 cm clear; one that would need more than the limit goes last; points beside the palm do
    not count."""
    from quadwbg_ms.eval.pickup_oracle import with_palm_clearance
    from quadwbg_ms.eval.pickup_oracle_rank import palm_clearance_backoff
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    rim = torch.tensor([[0.02, 0.0, 0.10], [-0.02, 0.01, 0.10]], dtype=DT)
    shallow = make_pose(down, torch.tensor([0.0, 0.0, 0.055], dtype=DT))  # palm front at 0.095
    deep = make_pose(down, torch.tensor([0.0, 0.0, 0.01], dtype=DT))  # palm front at 0.05: 6 cm to back off
    clear = make_pose(down, torch.tensor([0.0, 0.0, 0.08], dtype=DT))  # palm front at 0.12
    need = palm_clearance_backoff(torch.stack([shallow, deep, clear]), rim, 0.01, 0.03)
    assert float(need[0]) == pytest.approx(0.015)
    assert torch.isinf(need[1]) and float(need[2]) == 0.0
    out = with_palm_clearance(torch.stack([deep, shallow, clear]), rim, 0.01, 0.03)
    assert [round(float(z), 3) for z in out[:, 2, 3]] == [0.07, 0.08, 0.01]
    beside = rim + torch.tensor([0.2, 0.0, 0.0], dtype=DT)
    assert float(palm_clearance_backoff(shallow[None], beside, 0.01, 0.03)[0]) == 0.0
    assert torch.equal(with_palm_clearance(shallow[None], None, 0.01, 0.03), shallow[None])


def test_palm_clearance_keeps_no_back_off_that_loses_the_target():
    """A grasp whose pads hold only an edge near their tips, with a body under the palm (a drill handle's
    corner, the motor ahead): backing it off for the palm would leave nothing between the pads, so it goes
    last, unmoved; a grasp on a tall wall keeps its back-off (the wall stays between the pads)."""
    from quadwbg_ms.eval.pickup_oracle_rank import keeps_target, points_between_pads, with_palm_clearance
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    edge_grasp = make_pose(down, torch.tensor([0.0, 0.0, 0.05], dtype=DT))  # tips at 0.035, palm front at 0.09
    edge = torch.tensor([[0.0, y, 0.04] for y in (-0.01, 0.0, 0.01)], dtype=DT)  # 5 mm above the tips
    body = torch.tensor([[0.0, 0.05, 0.095]], dtype=DT)  # 5 mm above the palm front, beside the pads
    cloud = torch.cat([edge, body])
    assert int(points_between_pads(edge_grasp[None], cloud)[0]) == 3
    off = with_palm_clearance(edge_grasp[None], cloud, 0.01, 0.03)
    assert float(off[0, 2, 3]) == pytest.approx(0.065)  # the rule off: backed off, the edge is past the tips
    assert int(points_between_pads(off, cloud)[0]) == 0
    assert not bool(keeps_target(off, edge_grasp[None], cloud, 0.5)[0])  # a back-off copy like it is dropped
    assert bool(keeps_target(off, edge_grasp[None], cloud, 0.0)[0]) and bool(keeps_target(off, edge_grasp[None],
                                                                                           None, 0.5)[0])
    wall_grasp = make_pose(down, torch.tensor([0.3, 0.0, 0.05], dtype=DT))
    wall = torch.tensor([[0.3, 0.02, 0.002 + 0.005 * k] for k in range(14)] + [[0.3, 0.05, 0.095]], dtype=DT)
    out = with_palm_clearance(torch.stack([edge_grasp, wall_grasp]), torch.cat([cloud, wall]), 0.01, 0.03,
                              min_held_share=0.5)
    assert [round(float(z), 3) for z in out[:, 2, 3]] == [0.065, 0.05]  # the wall grasp moved, the edge one last
    assert float(out[0, 0, 3]) == pytest.approx(0.3) and float(out[1, 0, 3]) == 0.0


def test_finger_clearance_backs_a_rim_grasp_off_the_bowls_bottom():
    """The inner finger of a bowl-rim grasp (open: its inner face 4.25 cm from the TCP) with the bowl's
    inside bottom 5 mm ahead of its tip is backed off until the tip is 1 cm clear; between the fingers
    (the wall) nothing counts."""
    from quadwbg_ms.eval.pickup_oracle_rank import palm_clearance_backoff
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    grasp = make_pose(down, torch.tensor([0.0, 0.0, 0.03], dtype=DT))  # fingertips at 0.015
    bottom = torch.tensor([[0.0, -0.048, 0.01]], dtype=DT)  # under the right finger, 5 mm below its tip
    wall = torch.tensor([[0.0, 0.02, 0.02]], dtype=DT)  # between the pads
    assert float(palm_clearance_backoff(grasp[None], bottom, 0.01, 0.03)[0]) == 0.0  # palm only
    need = palm_clearance_backoff(grasp[None], torch.cat([bottom, wall]), 0.01, 0.03, finger_margin_m=0.01)
    assert float(need[0]) == pytest.approx(0.005)
    assert float(palm_clearance_backoff(grasp[None], wall, 0.01, 0.03, finger_margin_m=0.01)[0]) == 0.0


def test_tilted_copies_lean_top_down_grasps_about_their_closing_axis():
    """Only top-down candidates get copies; the TCP and the closing axis stay, the approach leans by the tilt."""
    import math

    from quadwbg_ms.eval.pickup_oracle_rank import tilted_copies

    down = torch.eye(4, dtype=DT)
    down[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    down[:3, 3] = torch.tensor([1.0, 2.0, 0.78], dtype=DT)
    side = torch.eye(4, dtype=DT)  # approach along world x
    out = tilted_copies(torch.stack([side, down]), (0.6, -0.6))
    assert out.shape == (2, 4, 4)
    assert torch.allclose(out[:, :3, 3], down[:3, 3].expand(2, 3))
    assert torch.allclose(out[:, :3, 1], down[:3, 1].expand(2, 3))  # closing axis kept: fingers level
    assert torch.allclose(out[:, 2, 0], torch.full((2,), -math.cos(0.6), dtype=DT))
    assert float(out[0, 0, 0]) == pytest.approx(-float(out[1, 0, 0]))  # both ways
    assert torch.allclose(torch.linalg.det(out[:, :3, :3]), torch.ones(2, dtype=DT))
    assert tilted_copies(side[None], (0.6,)).shape == (0, 4, 4)
    assert tilted_copies(down[None], ()).shape == (0, 4, 4)


def test_top_tilted_target_leans_away_from_the_robot_and_clears_the_support():
    import math

    from quadwbg_ms.robot import spec

    centre = torch.tensor([2.0, 1.0, 0.764], dtype=DT)  # a 2.8 cm box on the table
    robot = torch.tensor([0.0, 1.0, 0.5])
    assert "top_tilted" not in dict(_oracle_targets(centre, robot, 0.014))
    assert "top_tilted" not in dict(_oracle_targets(centre, robot, 0.014, rim_radius_m=0.07, tilt_rad=0.6))
    t = dict(_oracle_targets(centre, robot, 0.014, tilt_rad=0.6))["top_tilted"]
    assert torch.allclose(t[:3, 0], torch.tensor([math.sin(0.6), 0.0, -math.cos(0.6)], dtype=DT))  # away: +x
    assert float(t[2, 1]) == pytest.approx(0.0)  # closing axis level
    g = spec.GRIPPER
    tip_z = float(t[2, 3]) - g.fingertip_beyond_tcp_m * math.cos(0.6) - g.finger_size_m[2] / 2 * math.sin(0.6)
    assert tip_z == pytest.approx(0.75 + 0.01)
    variants = oracle_variants("top_tilted", t, centre[:2], 0.6)
    assert variants.shape == (8, 4, 4)
    assert torch.allclose(variants[:, 2, 0], torch.full((8,), -math.cos(0.6), dtype=DT))
    assert torch.allclose(variants[:, 2, 1], torch.zeros(8, dtype=DT))
    assert torch.allclose(variants[:, :3, 3], t[:3, 3].expand(8, 3))
    assert any(torch.allclose(v, t) for v in variants)  # the target is one of them


def test_grasp_tries_the_tilted_copies_after_all_other_candidates():
    """The planner gets the ranked candidates, their back-offs, then the leaning copies of the top-down ones
    (and of their first back-off); with ``tilt_rad=()`` the list is as before."""
    from quadwbg_ms.control.manipulation import GraspFailure

    seen = []

    def plan(q, grasps, base, supports):
        seen.append(grasps[0])
        k = grasps.shape[1]
        return SimpleNamespace(failure=torch.tensor([int(GraspFailure.IK_FAILURE)]),
                               candidate_failure=torch.full((1, k), int(GraspFailure.IK_FAILURE)))

    down = torch.eye(4, dtype=DT)
    down[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    down[:3, 3] = torch.tensor([1.0, 2.0, 0.78], dtype=DT)
    cands = torch.stack([down, torch.eye(4, dtype=DT)])  # a top-down and a side grasp
    for tilt, extra in (((0.6, -0.6), 4), ((), 0)):
        runner = object.__new__(OracleTrialRunner)
        runner.cfg, runner._cloud_world = PickupOracleConfig(tilt_rad=tilt), None
        runner.planner, runner.q_cmd = SimpleNamespace(plan=plan), torch.zeros(1, 6, dtype=DT)
        rec = runner._grasp(None, {}, cands, torch.eye(4, dtype=DT)[None], None, None, 0.0)
        assert rec["outcome"] == "ik_failure"
        got = seen[-1]
        assert got.shape[0] == 2 * (1 + len(runner.cfg.back_off_m)) + extra
        assert torch.allclose(got[:2], cands)
        if extra:
            assert torch.allclose(got[-extra:, 2, 0], torch.full((extra,), -0.8253356149, dtype=DT))
            assert float(got[-2, 2, 3]) == pytest.approx(0.78 + runner.cfg.back_off_m[0])


def test_far_rim_grasps_closing_along_the_radius_come_first():
    """Around a bowl (centre at the origin, rim at 8 cm, all grasps far), a grasp whose fingers close along
    the radius has no lever about its closing line and goes before closer ones closing across it; with
    ``far_max_lever_m`` infinite the far ones stay closest first; near grasps keep the detector's order."""
    from quadwbg_ms.eval.pickup_oracle_rank import closing_lever_m, rank_candidates
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)  # closing along world y
    at = [(0.075, 0.0), (0.0, 0.08), (0.0, 0.02), (0.01, 0.0)]  # across, radial (far); near, near
    g = torch.stack([make_pose(down, torch.tensor([x, y, 0.03], dtype=DT)) for x, y in at])
    centre = torch.tensor([0.0, 0.0, 0.02], dtype=DT)
    assert closing_lever_m(g, centre).tolist() == pytest.approx([0.075, 0.0, 0.0, 0.01])
    reach = torch.full((4,), 0.9, dtype=DT)

    def order(lever_m):
        poses, _, _ = rank_candidates(g, reach, centre, 0.65, 0.06, lever_m)
        return [(round(float(p[0, 3]), 3), round(float(p[1, 3]), 3)) for p in poses]

    assert order(0.03) == [(0.0, 0.02), (0.01, 0.0), (0.0, 0.08), (0.075, 0.0)]
    assert order(float("inf")) == [(0.0, 0.02), (0.01, 0.0), (0.075, 0.0), (0.0, 0.08)]
    assert PickupOracleConfig().far_max_lever_m == float("inf")  # off by default: no gain on the tuning seeds


def test_ring_centre_fits_a_rim_seen_from_one_side_and_not_a_filled_top():
    """Points on a 120-degree arc of a bowl's rim (8 cm, centred at (0.5, -0.2)) and an inner wall below it
    give the rim's centre (the box around the seen points is off by centimetres); a box's filled top gives
    none."""
    from quadwbg_ms.eval.pickup_oracle_rank import box_centre_xy, ring_centre_xy

    gen = torch.Generator().manual_seed(0)
    ang = torch.linspace(-1.0, 1.0, 60, dtype=DT)
    rim = torch.stack([0.5 + 0.08 * ang.cos(), -0.2 + 0.08 * ang.sin(), 0.04 + 0.002 * torch.rand(60, generator=gen,
                                                                                                  dtype=DT)], -1)
    wall = torch.stack([0.5 + 0.06 * ang.cos(), -0.2 + 0.06 * ang.sin(), torch.full_like(ang, 0.015)], -1)
    cloud = torch.cat([rim, wall])
    centre = ring_centre_xy(cloud)
    assert centre is not None and torch.allclose(centre, torch.tensor([0.5, -0.2], dtype=DT), atol=2e-3)
    assert float(torch.linalg.norm(box_centre_xy(cloud) - torch.tensor([0.5, -0.2], dtype=DT))) > 0.02
    xy = torch.rand(400, 2, generator=gen, dtype=DT) * 0.1
    top = torch.cat([xy, torch.full((400, 1), 0.05, dtype=DT)], 1)
    assert ring_centre_xy(top) is None
    assert ring_centre_xy(rim[:10]) is None  # too few points


def test_rank_takes_the_lever_about_the_given_lever_centre():
    """With the lever centre given (the rim's), a grasp closing along the line to it goes first even where
    the centre estimate (off to one side) would call it levered."""
    from quadwbg_ms.eval.pickup_oracle_rank import rank_candidates
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)  # closing along world y
    g = torch.stack([make_pose(down, torch.tensor(p, dtype=DT)) for p in ([0.08, 0.0, 0.03], [0.0, 0.08, 0.03])])
    reach = torch.full((2,), 0.9, dtype=DT)
    off = torch.tensor([0.08, 0.03, 0.02], dtype=DT)  # centre estimate off the true centre (the origin)
    poses, _, _ = rank_candidates(g, reach, off, 0.65, 0.0, 0.03)
    assert float(poses[0, 0, 3]) == pytest.approx(0.08)  # about the estimate, the first has no lever
    poses, _, _ = rank_candidates(g, reach, off, 0.65, 0.0, 0.03, torch.zeros(2, dtype=DT))
    assert float(poses[0, 1, 3]) == pytest.approx(0.08)  # about the rim's centre, the second


def test_runner_applies_the_lever_rule_only_where_the_top_is_a_ring():
    """Without a fitted rim (a drill, a box) the far grasps stay closest first; with one, the grasp closing
    along the line to the rim's centre goes first."""
    from quadwbg_ms.control.manipulation import SwitchConfig
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)  # closing along world y
    g = torch.stack([make_pose(down, torch.tensor(p, dtype=DT)) for p in ([0.075, 0.0, 0.03], [0.0, 0.08, 0.03])])
    runner = object.__new__(OracleTrialRunner)
    runner.cfg, runner.switch_config = PickupOracleConfig(far_max_lever_m=0.03), SwitchConfig()
    runner.rm = SimpleNamespace(reachability=lambda poses: torch.full((len(poses),), 0.9))
    centre = torch.tensor([0.0, 0.0, 0.02], dtype=DT)
    runner._ring_xy = None
    poses, _, _ = runner._rank(g, torch.eye(4, dtype=DT)[None], centre)
    assert float(poses[0, 0, 3]) == pytest.approx(0.075)
    runner._ring_xy = torch.zeros(2, dtype=DT)
    poses, _, _ = runner._rank(g, torch.eye(4, dtype=DT)[None], centre)
    assert float(poses[0, 1, 3]) == pytest.approx(0.08)


def test_oracle_lift_extends_the_default_lift_line():
    """The oracle's higher lift keeps the planner's waypoint spacing: the default line's waypoints come first
    (a grasp liftable 0.42 m before still is), then one more; a planned grasp's lift path reaches it."""
    from quadwbg_ms.control.manipulation import GraspPlanner, PlannerConfig, with_floor
    from quadwbg_ms.eval.pickup_oracle import planner_config
    from quadwbg_ms.reach import ArmChain
    from quadwbg_ms.reach.so3 import make_pose
    from quadwbg_ms.robot import spec

    default, cfg = PlannerConfig(), planner_config(PickupOracleConfig().lift_m)
    assert cfg.lift_m > default.lift_m + 0.04  # bowls held by the rim hang 4-5 cm below the lifted TCP
    heights = torch.linspace(0.0, cfg.lift_m, cfg.lift_waypoints + 1)[1:]
    old = torch.linspace(0.0, default.lift_m, default.lift_waypoints + 1)[1:]
    assert torch.allclose(heights[: len(old)], old, atol=1e-6)
    assert planner_config(default.lift_m) == default
    planner = GraspPlanner(ArmChain.from_kinematics(), config=cfg)
    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    base = torch.eye(4, dtype=DT)[None].clone()
    base[:, 2, 3] = 0.54
    grasp = make_pose(down, torch.tensor([0.6, 0.0, 0.30], dtype=DT))[None, None]
    plan = planner.plan(torch.as_tensor(spec.ARM_READY_QPOS, dtype=DT)[None], grasp, base, with_floor(None, 1))
    assert int(plan.index[0]) == 0
    assert float(plan.lift_ok_m[0]) == pytest.approx(cfg.lift_m)
    tcp = base[0] @ planner.chain.fk(plan.q_lift[:, -1])[0]
    assert float(tcp[2, 3] - grasp[0, 0, 2, 3]) == pytest.approx(cfg.lift_m, abs=6e-3)



def test_next_base_falls_back_to_an_unchecked_candidate_when_the_checked_ones_crowd_the_first():
    """GORM's checked candidates may all lie within 0.1 m of the base tried (no other view of the target):
    the next base is then the nearest unchecked standable candidate, not none; a checked one far enough
    away is still preferred."""
    runner = object.__new__(OracleTrialRunner)
    runner.cfg = PickupOracleConfig()
    pool = torch.eye(4, dtype=DT).repeat(5, 1, 1)
    pool[:, 0, 3] = torch.tensor([0.0, 0.03, 0.06, 0.5, 0.8], dtype=DT)  # 3 checked near, 2 unchecked
    choices = [dict(kind="top_centre", pool=pool, pool_reachability=torch.ones(5), checked=3)]
    tried = [pool[0, :3, 3]]
    nxt = runner._next_base(choices, tried, None, None)
    assert float(nxt["base"][0, 0, 3]) == pytest.approx(0.5) and nxt["plannable"] == "next"
    pool[2, 0, 3] = 0.3  # a checked one 0.3 m away
    assert float(runner._next_base(choices, tried, None, None)["base"][0, 0, 3]) == pytest.approx(0.3)
    pool[3:, 0, 3] = 0.05  # nothing 0.1 m away at all
    pool[2, 0, 3] = 0.06
    assert runner._next_base(choices, tried, None, None) is None


def test_next_base_scans_past_the_checked_candidates_for_one_that_plans_a_detected_grasp():
    """When no checked candidate can execute any of the last attempt's grasps, the next base is looked for
    among the unchecked ones, block by block (``next_base_blocks``); the base that executes the most is taken
    and the label says how many. With one block, or when nothing plans, the first in the base-choice order."""
    runner = object.__new__(OracleTrialRunner)
    pool = torch.eye(4, dtype=DT).repeat(6, 1, 1)
    pool[:, 0, 3] = torch.tensor([0.0, 0.2, 0.4, 0.6, 0.8, 1.0], dtype=DT)  # 3 checked, 3 unchecked
    choices = [dict(kind="top_centre", pool=pool, pool_reachability=torch.ones(6), checked=3)]
    tried = [pool[0, :3, 3]]
    grasps = torch.eye(4, dtype=DT).repeat(5, 1, 1)
    plannable = {0.6: 1, 0.8: 3, 1.0: 4}  # how many of the 5 grasps each base executes (others: none)
    scored = []

    def fake(bases, g, supports):  # base m executes the first plannable[m] grasps
        scored.append([round(float(x), 1) for x in bases[:, 0, 3]])
        assert g is grasps and supports is None
        n = torch.tensor([plannable.get(round(float(x), 1), 0) for x in bases[:, 0, 3]])
        return torch.arange(len(g))[None] < n[:, None]

    runner._plannable = fake
    runner.cfg = PickupOracleConfig(base_check_candidates=2, next_base_blocks=3)
    nxt = runner._next_base(choices, tried, None, grasps)
    assert float(nxt["base"][0, 0, 3]) == pytest.approx(0.8) and nxt["plannable"] == "3/5 detected"
    assert scored == [[0.2, 0.4], [0.6, 0.8]]  # checked first; the best of the first block with a plannable base
    assert nxt["carried"] is not None and torch.equal(nxt["carried"], grasps[:3])  # those that made the choice
    runner.cfg = PickupOracleConfig(base_check_candidates=2, next_base_blocks=3, carry_grasps=False)
    assert runner._next_base(choices, tried, None, grasps)["carried"] is None
    scored.clear()
    runner.cfg = PickupOracleConfig(base_check_candidates=2, next_base_blocks=1)
    nxt = runner._next_base(choices, tried, None, grasps)
    assert float(nxt["base"][0, 0, 3]) == pytest.approx(0.2) and nxt["plannable"] == "next"
    assert nxt["carried"] is None
    assert scored == [[0.2, 0.4]]
    plannable.clear()
    runner.cfg = PickupOracleConfig(base_check_candidates=2, next_base_blocks=5)
    nxt = runner._next_base(choices, tried, None, grasps)
    assert float(nxt["base"][0, 0, 3]) == pytest.approx(0.2) and nxt["plannable"] == "next"


def test_a_grasp_backed_out_of_is_followed_by_the_best_feasible_one_away_from_it():
    """``_grasp`` with a fake planner and executor: the first grasp closes on nothing and backs out; after
    the new detection the planner gets only candidates 2 cm or more from it, and the second grasp's result
    is the trial's, with both openings logged."""
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    grasps = torch.stack([make_pose(down, torch.tensor([x, 0.0, 0.1], dtype=DT)) for x in (0.0, 0.01, 0.05)])
    runner = object.__new__(OracleTrialRunner)
    runner.cfg = PickupOracleConfig(push_in_m=(), back_off_m=(), tilt_rad=(), palm_margin_m=-1.0)
    runner.q_cmd = torch.zeros(1, 6, dtype=DT)
    runner._seen_grasps = (grasps, torch.full((3,), 0.03, dtype=DT))
    planned = []
    plan = _all_feasible_planner(planned, 0)
    runner.planner = SimpleNamespace(plan=plan)
    started = []

    class FakeExecutor:
        def __init__(self, planner, n, config):
            assert config.empty_close_max_m == runner.cfg.empty_close_max_m
            self.q_cmd = torch.ones(1, 6, dtype=DT)
            self.retreated = torch.tensor([not started])  # the first one backs out
            self.opening_after_close_m = torch.tensor([0.001 if not started else 0.028], dtype=DT)

        def start(self, mask, grasp_world, q_now, q_pre, supports, plan, expected_width_m=None):
            started.append((grasp_world.clone(), expected_width_m.clone()))

    runner._executor_cls = FakeExecutor
    runner._redetect = lambda u, ex, cands, centre: (cands, centre, torch.zeros(3, dtype=DT))
    outcomes = iter(["missed", "success"])
    u = SimpleNamespace(base_pose=SimpleNamespace(raw_pose=torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]])))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("quadwbg_ms.eval.pickup_oracle.run_executor",
                   lambda u, ex, arm_idx, steps, send, rule: dict(outcome=next(outcomes), executed=True))
        rec = runner._grasp(u, {}, grasps, torch.eye(4, dtype=DT)[None], None, None, 0.0)
    assert rec["outcome"] == "success" and rec["grasp_attempts"] == 2
    assert rec["opening_after_close_m"] == [0.001, 0.028]
    assert len(planned) == 2 and len(planned[0]) == 3
    assert [round(float(x), 3) for x in planned[1][:, 0, 3]] == [0.05]  # 0.0 tried, 0.01 within 2 cm of it
    assert float(started[0][1][0]) == pytest.approx(0.03)  # the detection's width reached the executor


@pytest.mark.parametrize("fallback", [0, 4])
def test_base_choice_builds_gorm_with_the_configured_ik_fallback(fallback):
    """Every oracle target's GORM build takes ``gorm_ik_fallback_below``; with no feasible base for any
    of them the base choice says so."""
    from quadwbg_ms.eval.pickup_oracle_base import NoBasePoseError
    from quadwbg_ms.reach import GORM

    runner = object.__new__(OracleTrialRunner)
    runner.cfg = PickupOracleConfig(gorm_ik_fallback_below=fallback)
    runner.rm = None
    raw = torch.tensor([[0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]])
    u = SimpleNamespace(object_centre=lambda: torch.tensor([[2.0, 0.0, 0.05]]),
                        base_pose=SimpleNamespace(raw_pose=raw), object_half_height_m=torch.tensor([0.05]),
                        object_category_idx=torch.tensor([0]))
    built = []

    def build(target, rm, supports, config, generator=None):
        built.append(config.ik_fallback_below)
        return SimpleNamespace(num_valid=torch.zeros(1, dtype=torch.long))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(GORM, "build", staticmethod(build))
        with pytest.raises(NoBasePoseError, match="no feasible base pose"):
            runner.base_choices(u, 0.0, torch.Generator().manual_seed(0), supports=None)
    assert len(built) == 3 and set(built) == {fallback}  # top_centre, side_centre, top


def test_oracle_run_shards_trials_by_instance_and_resumes(tmp_path, monkeypatch):
    """``run`` hands out one shard per object instance and height (its trials, the first seed, one torch
    thread per worker process), writes each shard's records as it finishes, and a rerun into the same
    folder runs only the trials missing from the log."""
    import quadwbg_ms.eval.pickup_oracle as po
    import quadwbg_ms.eval.shards as shards_mod
    from quadwbg_ms.objects import names_in_category

    shards, pools = [], []

    def fake_group(args):
        name, height, keys, cfg, seed, threads = args
        shards.append((name, height, [k for _, k in keys], seed, threads))
        outcome = lambda k: "success" if k % 2 else "missed"  # noqa: E731
        return [dict(seed=seed + k, object=name, height_m=height, category=c, trial=k, outcome=outcome(k),
                     outcome_grasped=outcome(k), outcome_tcp_distance=outcome(k)) for c, k in keys]

    def fake_map(fn, jobs, backend, workers, on_result):  # in order, in this process
        pools.append((fn, backend, workers))
        for job in jobs:
            on_result(fake_group(job))

    monkeypatch.setattr(shards_mod, "map_jobs", fake_map)
    names = names_in_category("Ball")
    n = len(names) + 2  # the first two instances get two trials each
    doc = po.run(tmp_path, n, categories=("Ball",), heights=(0.0, 0.75), seed=100, workers=2)
    assert pools == [(po._run_group, "process", 2)]
    assert [s[0] for s in shards] == names + names and [s[1] for s in shards] == [0.0] * len(names) + [0.75] * len(
        names)
    assert shards[0][2] == [0, len(names)] and shards[1][2] == [1, len(names) + 1] and shards[2][2] == [2]
    assert {s[3] for s in shards} == {100} and {s[4] for s in shards} == {1}
    cell = doc["per_category"]["Ball"]["0.00"]
    assert cell["trials"] == n and cell["failures"]["missed"] == sum(k % 2 == 0 for k in range(n))
    assert doc["settings"]["workers"] == 2
    log = tmp_path / "pickup_oracle_trials.jsonl"
    assert len(log.read_text().splitlines()) == 2 * n
    shards.clear()
    po.run(tmp_path, n + 1, categories=("Ball",), heights=(0.0,), seed=100, workers=1, backend="serial")
    assert [(s[0], s[2], s[4]) for s in shards] == [(names[n % len(names)], [n], None)]  # only the new trial
    assert len(log.read_text().splitlines()) == 2 * n + 1


def test_level_closing_lines_go_first_among_the_near_grasps_only():
    """With ``level_max_rad``, near grasps whose closing axis is within it of horizontal come before the
    tilted near ones (each part in the detector's order); reachability still ranks within near, and far
    grasps keep their order by distance; without it, the detector's order."""
    import math

    from quadwbg_ms.eval.pickup_oracle_rank import rank_candidates
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)

    def grasp(x, roll):  # top-down at (x, 0, 0), the closing axis rolled ``roll`` out of the horizontal
        c, s = math.cos(roll), math.sin(roll)
        rot_x = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=DT)
        return make_pose(rot_x @ down, torch.tensor([x, 0.0, 0.0], dtype=DT))

    g = torch.stack([grasp(0.01, 0.6), grasp(0.02, 0.1), grasp(0.03, 0.5), grasp(0.0, 0.0), grasp(0.2, 0.0),
                     grasp(0.1, 0.7)])
    assert float(g[0, 2, 1].abs()) > math.sin(math.radians(20)) > float(g[1, 2, 1].abs())
    reach = torch.tensor([0.9, 0.9, 0.9, 0.1, 0.9, 0.9])
    centre = torch.zeros(3, dtype=DT)
    ordered, _, _ = rank_candidates(g, reach, centre, 0.65, 0.06, level_max_rad=math.radians(20))
    xs = [round(float(x), 2) for x in ordered[:, 0, 3]]
    assert xs == [0.02, 0.01, 0.03, 0.0, 0.1, 0.2]  # near reachable: level, then tilted; near unreachable; far
    ordered, _, _ = rank_candidates(g, reach, centre, 0.65, 0.06)
    assert [round(float(x), 2) for x in ordered[:, 0, 3]] == [0.01, 0.02, 0.03, 0.0, 0.1, 0.2]


def test_level_first_moves_near_level_copies_before_the_diagonal_ones():
    """Over the planner's expanded list, near grasps closing within the angle of horizontal go first (a
    leaning copy of a level top-down grasp before an unmoved grasp closing across a box's edge); the order
    is kept within both parts, and far level grasps stay where they were."""
    import math

    from quadwbg_ms.eval.pickup_oracle_rank import level_first
    from quadwbg_ms.reach.so3 import make_pose

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)

    def grasp(x, roll):
        c, s = math.cos(roll), math.sin(roll)
        rot_x = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=DT)
        return make_pose(rot_x @ down, torch.tensor([x, 0.0, 0.0], dtype=DT))

    g = torch.stack([grasp(0.01, 0.75), grasp(0.02, 0.6), grasp(0.2, 0.0), grasp(0.03, 0.0), grasp(0.04, 0.2)])
    out = level_first(g, torch.zeros(3, dtype=DT), 0.06, math.radians(20))
    assert [round(float(x), 2) for x in out[:, 0, 3]] == [0.03, 0.04, 0.01, 0.02, 0.2]
    assert torch.equal(level_first(g, torch.zeros(3, dtype=DT), 0.06, math.radians(1)), g[[3, 0, 1, 2, 4]])


def test_trial_goes_to_the_next_base_after_backing_out_of_every_grasp():
    """A placement whose grasps were all backed out of (the hand holds nothing) is followed by the next base,
    scored on that attempt's candidates; the grasps chosen there are carried into the next attempt with the
    detections' widths. With ``next_base_after_backing_out=False`` the trial ends at the first."""
    base = torch.eye(4, dtype=DT)[None]
    carried = torch.eye(4, dtype=DT)[None].repeat(2, 1, 1)
    for go_on in (True, False):
        runner = object.__new__(OracleTrialRunner)
        runner.cfg = PickupOracleConfig(max_placements=3, next_base_after_backing_out=go_on)
        runner._seen_grasps = ("widths table",)
        u = SimpleNamespace(object_instance=["gelatin_box"])
        env = SimpleNamespace(reset=lambda seed, options=None: None, unwrapped=u)
        runner.settle_object = lambda u: 100
        runner.base_choices = lambda u, h, gen, supports: [dict(base=base)]
        runner.place_at = lambda u, choice: dict(gorm_target="side_centre")
        runner._next_base = lambda choices, tried, supports, grasps: dict(base=base + 0.2, carried=carried)
        got = []
        results = iter([dict(outcome="missed", executed=True, backed_out=True),
                        dict(outcome="success", executed=True, backed_out=False)])

        def attempt(u, rec, h, t0, carry, got=got, results=results):
            got.append(carry)
            return dict(rec, **next(results)), torch.zeros(3, 4, 4)

        runner._attempt = attempt
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr("quadwbg_ms.eval.pickup_oracle._support_boxes", lambda u, h: None)
            rec = runner.run_trial(env, 7, 0.75)
        if go_on:
            assert rec["outcome"] == "success" and rec["placement"] == 2
            assert [e["outcome"] for e in rec["earlier_placements"]] == ["missed"]
            assert got[0] is None and got[1][0] is carried and got[1][1] == ("widths table",)
        else:
            assert rec["outcome"] == "missed" and rec["placement"] == 1 and len(got) == 1


def test_carried_grasps_are_tried_after_the_new_detections_and_move_with_the_target():
    """``_grasp`` with grasps carried from the last base: the planner gets this base's expanded candidates,
    then the carried ones; after backing out, the carried ones are shifted with the target's centre."""
    from quadwbg_ms.reach.so3 import make_pose

    side = torch.eye(3, dtype=DT)
    own = torch.stack([make_pose(side, torch.tensor([0.0, 0.0, 0.8], dtype=DT))])
    fallback = torch.stack([make_pose(side, torch.tensor([x, 0.0, 0.8], dtype=DT)) for x in (0.3, 0.4)])
    runner = object.__new__(OracleTrialRunner)
    runner.cfg = PickupOracleConfig(push_in_m=(), back_off_m=(), tilt_rad=(), palm_margin_m=-1.0, grasp_attempts=2)
    runner.q_cmd = torch.zeros(1, 6, dtype=DT)
    runner._seen_grasps, runner._cloud_world = None, None
    planned = []
    plan = _all_feasible_planner(planned, 1)
    class BacksOut:
        def __init__(self, planner, n, config):
            self.q_cmd, self.retreated = torch.ones(1, 6, dtype=DT), torch.tensor([True])
            self.opening_after_close_m = torch.tensor([0.0], dtype=DT)

        def start(self, *a, **k):
            pass

    runner.planner, runner._executor_cls = SimpleNamespace(plan=plan), BacksOut
    shift = torch.tensor([0.0, 0.05, 0.0], dtype=DT)
    runner._redetect = lambda u, ex, cands, centre: (cands, centre, shift)
    u = SimpleNamespace(base_pose=SimpleNamespace(raw_pose=torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]])))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("quadwbg_ms.eval.pickup_oracle.run_executor",
                   lambda u, ex, arm_idx, steps, send, rule: dict(outcome="missed", executed=True))
        rec = runner._grasp(u, {}, own, torch.eye(4, dtype=DT)[None], None, None, 0.0, fallback=fallback)
    assert torch.allclose(planned[0], torch.cat([own, fallback]))
    # second try: this base's grasps as the (fake) new detection returned them, then the carried one not
    # backed out of, moved 5 cm with the target
    assert [tuple(round(float(v), 2) for v in p[:3, 3]) for p in planned[1]] == [(0.0, 0.0, 0.8), (0.4, 0.05, 0.8)]
    assert rec["backed_out"] is True and rec["grasp_attempts"] == 2
    assert len(runner._backed_out_tcps) == 2


def test_oracle_run_sets_the_detector_margin_and_nothing_else():
    from dataclasses import replace

    from quadwbg_ms.eval.pickup_oracle_config import perception_config
    from quadwbg_ms.eval.pickup_planner import PickupPlannerConfig
    from quadwbg_ms.perception import PerceptionConfig

    oracle = perception_config(PickupOracleConfig().detector_width_margin_m)
    assert oracle.grasp.width_margin_m == pytest.approx(0.003)
    default = PerceptionConfig()
    assert perception_config(PickupPlannerConfig().detector_width_margin_m) == default  # the planner runs
    assert oracle == replace(default, grasp=replace(default.grasp, width_margin_m=0.003))  # only the margin
