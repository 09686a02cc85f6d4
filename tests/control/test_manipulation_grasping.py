"""Grasp planning (IK, collisions, failure reasons) and the grasping-phase executor (kinematic loop)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from quadwbg_ms.control.manipulation import (
    GraspExecutor,
    GraspFailure,
    GraspPlanner,
    Stage,
    with_floor,
)
from quadwbg_ms.reach import ArmChain
from quadwbg_ms.reach.so3 import make_pose, rot_z
from quadwbg_ms.reach.supports import SupportBoxes
from quadwbg_ms.robot import spec

DT = torch.float64
DOWN = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
"""TCP orientation approaching straight down (x = -z_world)."""


@pytest.fixture(scope="module")
def planner():
    return GraspPlanner(ArmChain.from_kinematics())


def _base(n=1, height=0.54):
    b = torch.eye(4, dtype=DT).repeat(n, 1, 1)
    b[:, 2, 3] = height
    return b


def _grasp(xyz):
    return make_pose(DOWN, torch.tensor(xyz, dtype=DT))


def _ready(n=1):
    return torch.as_tensor(spec.ARM_READY_QPOS, dtype=DT).repeat(n, 1)


def test_plan_finds_reachable_grasp_within_limits(planner):
    g = _grasp([0.6, 0.0, 0.30])[None, None]  # 0.24 m below the trunk origin, 0.6 m ahead
    plan = planner.plan(_ready(), g, _base(), with_floor(None, 1))
    assert plan.failure.tolist() == [GraspFailure.NONE]
    assert plan.index.tolist() == [0]
    for q in (plan.q_pre, plan.q_grasp):
        assert (q >= planner.chain.lower - 1e-9).all() and (q <= planner.chain.upper + 1e-9).all()
    tcp = _base()[0] @ planner.chain.fk(plan.q_grasp)[0]
    assert torch.allclose(tcp[:3, 3], g[0, 0, :3, 3], atol=4e-3)
    assert torch.allclose(tcp[:3, 0], g[0, 0, :3, 0], atol=0.04)


def test_ik_converges_for_poses_of_random_reachable_configurations(planner):
    """Pre-grasp poses taken from FK of random collision-free arm configurations are solved."""
    from quadwbg_ms.reach.ik import solve_ik_batch

    gen = torch.Generator().manual_seed(0)
    q = planner.chain.sample_uniform(200, gen)
    q = q[~planner.collision.in_collision(planner.chain.joint_poses(q))][:40]
    target = planner.chain.fk(q)
    seeds = torch.tensor(planner.config.seeds, dtype=DT)
    res = solve_ik_batch(planner.chain, target.repeat_interleave(len(seeds), 0), seeds.repeat(len(q), 1),
                         planner.config.ik)
    solved = res.success.view(len(q), -1).any(-1)
    assert solved.float().mean() >= 0.9, solved.float().mean()
    assert (res.qpos >= planner.chain.lower - 1e-9).all() and (res.qpos <= planner.chain.upper + 1e-9).all()


def test_failure_reasons(planner):
    base, n = _base(4), 4
    good = _grasp([0.6, 0.0, 0.30])
    g = torch.stack([_grasp([2.5, 0.0, 0.05]), good, good, good])[:, None]
    # env 2: a box right where the pre-grasp and the approach are; env 3: the candidate is padding
    box = SupportBoxes.from_aabb(torch.tensor([[[0.45, -0.3, 0.25]]], dtype=DT).repeat(n, 1, 1),
                                 torch.tensor([[[0.75, 0.3, 0.55]]], dtype=DT).repeat(n, 1, 1))
    box.valid[[0, 1, 3]] = False
    valid = torch.tensor([[True], [True], [True], [False]])
    plan = planner.plan(_ready(n), g, base, with_floor(box, n), candidate_valid=valid)
    assert [GraspFailure(int(f)) for f in plan.failure] == [
        GraspFailure.IK_FAILURE, GraspFailure.NONE, GraspFailure.COLLISION, GraspFailure.NO_GRASP]
    assert plan.index.tolist() == [-1, 0, -1, -1]


def test_first_feasible_candidate_is_chosen(planner):
    g = torch.stack([_grasp([2.5, 0.0, 0.05]), _grasp([0.6, 0.05, 0.30])])[None]
    plan = planner.plan(_ready(), g, _base(), with_floor(None, 1))
    assert plan.index.tolist() == [1]
    assert plan.candidate_failure[0].tolist() == [GraspFailure.IK_FAILURE, GraspFailure.NONE]


def _run_executor(planner, grasp_world, base_fn, grasping_fn, steps=600, lift_path=False, sag=None, config=None,
                  expected_width_m=None, opening_fn=None):
    """Kinematic loop: the arm follows its targets exactly (less ``sag``, rad per joint, when given);
    returns the executor and the stage log (the TCP at the close: of the measured joints)."""
    ex = GraspExecutor(planner, 1) if config is None else GraspExecutor(planner, 1, config)
    plan = planner.plan(_ready(), grasp_world[:, None], base_fn(0), with_floor(None, 1))
    assert plan.failure.tolist() == [GraspFailure.NONE]
    ex.start(torch.ones(1, dtype=torch.bool), grasp_world, _ready(), plan.q_pre, with_floor(None, 1),
             plan if lift_path else None, expected_width_m=expected_width_m)
    q, stages, tcp_at_close = _ready(), [], None
    for k in range(steps):
        base = base_fn(k)
        q, fingers = ex.step(q, base, grasping_fn(ex), None if opening_fn is None else opening_fn(ex))
        if sag is not None:
            q = q - sag
        stages.append(int(ex.stage[0]))
        if int(ex.stage[0]) == Stage.CLOSE and tcp_at_close is None:
            tcp_at_close = base[0] @ planner.chain.fk(q)[0]
        if int(ex.stage[0]) in (Stage.DONE, Stage.FAILED):
            break
    return ex, stages, tcp_at_close, q, fingers


def test_executor_runs_all_stages_and_lifts(planner):
    g = _grasp([0.6, 0.0, 0.30])[None]
    ex, stages, _, q, fingers = _run_executor(planner, g, lambda k: _base(), lambda ex: torch.tensor([True]))
    order = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
    assert order == [Stage.APPROACH, Stage.DESCEND, Stage.CLOSE, Stage.LIFT, Stage.HOLD, Stage.DONE]
    tcp = _base()[0] @ planner.chain.fk(q)[0]
    assert tcp[2, 3] - g[0, 2, 3] == pytest.approx(planner.config.lift_m, abs=5e-3)
    assert float(fingers[0]) == 0.0
    assert ex.outcome(torch.tensor([True]), torch.tensor([True]), torch.tensor([False])).tolist() == [0]


def test_plan_returns_the_checked_lift_path(planner):
    g = _grasp([0.6, 0.0, 0.30])[None, None]
    plan = planner.plan(_ready(), g, _base(), with_floor(None, 1))
    assert plan.q_lift.shape == (1, planner.config.lift_waypoints, 6)
    assert float(plan.lift_ok_m[0]) >= planner.config.min_lift_m
    # the last lift waypoint puts the TCP lift_m above the grasp (upright or tilted)
    tcp = _base()[0] @ planner.chain.fk(plan.q_lift[:, -1])[0]
    assert float(tcp[2, 3] - g[0, 0, 2, 3]) == pytest.approx(float(plan.lift_heights_m[-1]), abs=6e-3)


def test_executor_follows_the_planned_lift_path(planner):
    """With the plan given, the lift interpolates the checked joint path and still reaches lift_m."""
    g = _grasp([0.6, 0.0, 0.30])[None]
    ex, stages, _, q, _ = _run_executor(planner, g, lambda k: _base(), lambda ex: torch.tensor([True]),
                                        lift_path=True)
    order = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
    assert order == [Stage.APPROACH, Stage.DESCEND, Stage.CLOSE, Stage.LIFT, Stage.HOLD, Stage.DONE]
    assert bool(ex.has_lift_path[0])
    tcp = _base()[0] @ planner.chain.fk(q)[0]
    assert float(tcp[2, 3] - g[0, 2, 3]) == pytest.approx(planner.config.lift_m, abs=6e-3)
    # interpolation between waypoints: halfway between the grasp joints and the first waypoint
    ex.progress[:] = 0.5 * float(ex.lift_h[1])
    mid = ex._on_lift_path(torch.tensor([True]))
    assert torch.allclose(mid, 0.5 * (ex.lift_q[:, 0] + ex.lift_q[:, 1]))


def test_rank_candidates_prefers_near_centre_then_reachable():
    from quadwbg_ms.eval.pickup_oracle import rank_candidates

    xs = [0.0, 0.2, 0.01, 0.02]  # candidates 1 is far from the centre
    g = torch.stack([_grasp([x, 0.0, 0.3]) for x in xs])
    reach = torch.tensor([0.2, 0.9, 0.9, 0.7], dtype=DT)
    poses, ok, r = rank_candidates(g, reach, torch.tensor([0.0, 0.0, 0.3], dtype=DT), 0.65, 0.06)
    assert [round(float(p[0, 3]), 2) for p in poses] == [0.01, 0.02, 0.0, 0.2]
    assert ok.tolist() == [True, True, False, True]
    assert r.tolist() == [0.9, 0.7, 0.2, 0.9]
    # far ones: closest to the centre first
    g2 = torch.stack([_grasp([x, 0.0, 0.3]) for x in (0.3, 0.1, 0.2)])
    poses, _, _ = rank_candidates(g2, torch.full((3,), 0.9, dtype=DT), torch.tensor([0.0, 0.0, 0.3], dtype=DT),
                                  0.65, 0.06)
    assert [round(float(p[0, 3]), 2) for p in poses] == [0.1, 0.2, 0.3]
    # no centre estimate: reachable first, detector order otherwise
    poses, _, _ = rank_candidates(g, reach, None, 0.65, 0.06)
    assert [round(float(p[0, 3]), 2) for p in poses] == [0.2, 0.01, 0.02, 0.0]


def test_standable_postures_follow_the_leg_workspace():
    """The oracle base skips GORM candidates the legs cannot stand in (low body, steep pitch)."""
    from quadwbg_ms.eval.pickup_oracle import _standable

    h = torch.tensor([0.327, 0.327, 0.45, 0.45, 0.25, 0.70], dtype=DT)
    p = torch.tensor([0.378, 0.15, 0.35, -0.35, 0.0, 0.0], dtype=DT)
    assert _standable(h, p).tolist() == [False, True, True, True, False, False]


def test_oracle_variants_turn_about_world_z():
    from quadwbg_ms.eval.pickup_oracle import _oracle_targets, oracle_variants

    targets = dict(_oracle_targets(torch.tensor([2.0, 1.0, 0.87], dtype=DT), torch.tensor([0.0, 1.0, 0.5]), 0.12))
    top = oracle_variants("top_centre", targets["top_centre"])
    side = oracle_variants("side_centre", targets["side_centre"])
    assert top.shape == (4, 4, 4) and side.shape == (5, 4, 4)
    for v, ref in ((top, targets["top_centre"]), (side, targets["side_centre"])):
        assert torch.allclose(v[:, :3, 3], ref[:3, 3].expand(len(v), 3))  # same TCP point
        assert torch.allclose(v[:, 2, 0], ref[2, 0].expand(len(v)))  # approach keeps its elevation
        assert torch.allclose(v[:, :3, :3] @ v[:, :3, :3].transpose(1, 2), torch.eye(3, dtype=DT).expand(len(v), 3, 3))
    assert len({round(float(a), 3) for a in torch.atan2(top[:, 1, 1], top[:, 0, 1])}) == 4  # distinct hand yaws


def test_oracle_summary_reports_both_success_rules(tmp_path):
    """Per category and height: the rate under each task rule; a log line without ``outcome_<rule>``
    (before the rules) counts as ``tcp_distance`` only."""
    import json

    from quadwbg_ms.eval.pickup_oracle import PickupOracleConfig, summarise

    recs = [dict(outcome="slipped", outcome_tcp_distance="slipped", outcome_grasped="success"),
            dict(outcome="success", outcome_tcp_distance="success", outcome_grasped="success"),
            dict(outcome="missed", outcome_tcp_distance="missed", outcome_grasped="missed"),
            dict(outcome="success")]
    done = {("Drill", 0.0, k): r for k, r in enumerate(recs)}
    doc = summarise(tmp_path, PickupOracleConfig(), done, ("Drill",), (0.0,), 4, 100)
    cell = doc["per_category"]["Drill"]["0.00"]
    assert cell["success_rate"] == 0.5
    assert cell["success_rate_by_rule"] == {"tcp_distance": 0.5, "grasped": 0.5}
    assert cell["failures_by_rule"]["tcp_distance"]["slipped"] == 1
    assert cell["failures_by_rule"]["grasped"]["slipped"] == 0
    assert doc["overall_success_rate_by_rule"]["grasped"] == 0.5
    assert json.loads((tmp_path / "pickup_oracle.json").read_text())["success_rule"] == "grasped"


def test_oracle_targets_side_grasp_faces_away_from_the_robot():
    from quadwbg_ms.eval.pickup_oracle import _oracle_targets

    centre = torch.tensor([2.0, 1.0, 0.87], dtype=DT)
    targets = dict(_oracle_targets(centre, torch.tensor([0.0, 1.0, 0.5]), 0.12))
    assert list(targets) == ["top_centre", "side_centre", "top"]
    side = targets["side_centre"]
    assert torch.allclose(side[:3, 0], torch.tensor([1.0, 0.0, 0.0], dtype=DT))  # approach: robot -> object
    assert torch.allclose(side[:3, :3] @ side[:3, :3].T, torch.eye(3, dtype=DT))
    assert float(torch.linalg.det(side[:3, :3])) == pytest.approx(1.0)
    assert float(targets["top"][2, 3]) == pytest.approx(0.87 + 0.09)
    assert torch.allclose(targets["top_centre"][:3, 0], torch.tensor([0.0, 0.0, -1.0], dtype=DT))


def test_executor_retargets_to_body_motion(planner):
    """The body drifts 3 cm and turns 0.05 rad during the approach: the TCP still closes on the world grasp.

    (A grasp away from joint 2's limit: at (0.6, 0, 0.30) joint 2 is at 2.93 of 2.97 rad and the
    drift pushes the pose out of reach.)"""
    g = _grasp([0.55, 0.0, 0.40])[None]

    def base(k):
        s = min(k / 100.0, 1.0)
        b = make_pose(rot_z(torch.tensor([0.05 * s], dtype=DT)), torch.tensor([[0.03 * s, -0.02 * s, 0.54]], dtype=DT))
        return b

    _, _, tcp_close, _, _ = _run_executor(planner, g, base, lambda ex: torch.tensor([True]))
    assert torch.allclose(tcp_close[:3, 3], g[0, :3, 3], atol=5e-3)


def test_integral_correction_removes_a_steady_sag(planner):
    """Measured joints sag 0.02 rad below every command (gravity on the joint PD): with the integral
    correction the TCP reaches the grasp on the way down; without it, it stays centimetres off."""
    from quadwbg_ms.control.manipulation import ExecutorConfig

    g = _grasp([0.55, 0.0, 0.40])[None]
    sag = torch.full((1, 6), 0.02, dtype=DT)
    errors = {}
    for gain in (0.1, 0.0):
        ex, _, tcp_close, _, _ = _run_executor(planner, g, lambda k: _base(), lambda ex: torch.tensor([True]),
                                               sag=sag, config=ExecutorConfig(integral_gain=gain))
        errors[gain] = float(torch.linalg.norm(tcp_close[:3, 3] - g[0, :3, 3]))
        assert float(ex.bias.abs().max()) <= ExecutorConfig().max_bias_rad
    assert errors[0.1] < 5e-3 < 0.01 < errors[0.0]


def test_an_empty_close_backs_out_to_the_pre_grasp(planner):
    """Fingers closed to 1 mm on a grasp expecting 30 mm between the pads: no lift; the gripper opens and
    the hand backs out along the approach, then the env fails as missed with ``retreated`` set. A close
    that stops at the expected width, at 7 mm (above ``empty_close_max_m``), or one with no expected
    width, lifts as before."""
    g = _grasp([0.6, 0.0, 0.30])[None]
    width = torch.tensor([0.03], dtype=DT)
    ex, stages, _, q, fingers = _run_executor(planner, g, lambda k: _base(), lambda ex: torch.tensor([True]),
                                              expected_width_m=width,
                                              opening_fn=lambda ex: torch.tensor([0.001], dtype=DT))
    order = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
    assert order == [Stage.APPROACH, Stage.DESCEND, Stage.CLOSE, Stage.RETREAT, Stage.FAILED]
    assert bool(ex.retreated[0]) and float(ex.opening_after_close_m[0]) == pytest.approx(0.001)
    assert GraspFailure(int(ex.failure[0])) == GraspFailure.MISSED
    assert float(fingers[0]) == pytest.approx(ex.config.open_m)
    # the hand ended at the pre-grasp: back along the approach (+z here) by pre_grasp_m, not lifted
    tcp = _base()[0] @ planner.chain.fk(q)[0]
    assert float(tcp[2, 3] - g[0, 2, 3]) == pytest.approx(planner.config.pre_grasp_m, abs=5e-3)
    for expected, opening in ((width, 0.029), (width, 0.007), (None, 0.001)):  # 0.007: a cup rim's close
        ex, stages, *_ = _run_executor(planner, g, lambda k: _base(), lambda ex: torch.tensor([True]),
                                       expected_width_m=expected,
                                       opening_fn=lambda ex, o=opening: torch.tensor([o], dtype=DT))
        assert Stage.RETREAT not in stages and stages[-1] == Stage.DONE and not bool(ex.retreated[0])


def test_source_widths_follow_copies_along_the_approach_and_tilts():
    from quadwbg_ms.control.manipulation.planning import offset_along_approach
    from quadwbg_ms.eval.pickup_oracle_rank import source_widths, tilted_copies

    src = torch.stack([_grasp([0.6, 0.0, 0.30]), make_pose(DOWN @ rot_z(torch.tensor(0.5, dtype=DT)),
                                                            torch.tensor([0.6, 0.1, 0.3], dtype=DT))])
    widths = torch.tensor([0.03, 0.05], dtype=DT)
    cands = torch.cat([offset_along_approach(src[1:], -0.03), tilted_copies(src[:1], (0.6,)), src[:1],
                       _grasp([0.6, 0.01, 0.30])[None]])
    out = source_widths(cands, src, widths)
    assert out[:3].tolist() == pytest.approx([0.05, 0.03, 0.03])
    assert torch.isnan(out[3])  # 1 cm to the side of every source: none matches


def test_outcome_reports_missed_and_slipped(planner):
    ex = GraspExecutor(planner, 3)
    ex.held_after_close[:] = torch.tensor([False, True, True])
    out = ex.outcome(torch.tensor([False, False, True]), torch.tensor([False, False, True]),
                     torch.tensor([False, False, False]))
    assert [GraspFailure(int(o)) for o in out] == [GraspFailure.MISSED, GraspFailure.SLIPPED, GraspFailure.NONE]
    ex.fail(torch.tensor([True, False, False]), GraspFailure.COLLISION)
    assert GraspFailure(int(ex.outcome(torch.zeros(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool),
                                       torch.zeros(3, dtype=torch.bool))[0])).label == "collision"


@pytest.mark.slow
def test_oracle_pickup_one_trial(tmp_path):
    """End to end in the legged PickUp env: one Ball trial on the floor (~15 s)."""
    from quadwbg_ms.eval.pickup_oracle import run

    doc = run(tmp_path, 1, categories=("Ball",), heights=(0.0,))
    assert (tmp_path / "pickup_oracle.json").exists()
    assert doc["per_category"]["Ball"]["0.00"]["trials"] == 1


def _tilted_down(xyz, tilt_rad):
    """Top-down TCP pose leaning ``tilt_rad`` about its closing axis (y): the approach gets an x part."""
    import math

    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    rot_y = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=DT)
    return make_pose(DOWN @ rot_y, torch.tensor(xyz, dtype=DT))


def test_tilted_top_down_grasps_descend_vertically(planner):
    """A top-down grasp leaning 0.4 rad gets its pre-grasp straight above it (a cup-rim grasp's inner finger
    swept over the far rim on the tilted line); a side grasp still backs off along its approach."""
    from quadwbg_ms.control.manipulation.planning import PlannerConfig, backed_off, descends_vertically

    g = _tilted_down([0.6, 0.0, 0.30], 0.4)
    assert abs(float(g[0, 0])) > 0.3  # leaning
    side = make_pose(torch.eye(3, dtype=DT), torch.tensor([0.6, 0.0, 0.30], dtype=DT))
    both = torch.stack([g, side])
    vertical = descends_vertically(both, planner.config.vertical_descent_rad)
    assert vertical.tolist() == [True, False]
    pre = backed_off(both, 0.1, vertical)
    assert torch.allclose(pre[0, :3, 3], g[:3, 3] + torch.tensor([0.0, 0.0, 0.1], dtype=DT))
    assert torch.allclose(pre[1, :3, 3], side[:3, 3] - 0.1 * side[:3, 0])
    assert torch.equal(pre[:, :3, :3], both[:, :3, :3])  # same hand orientation
    assert not descends_vertically(both, 0.0).any()
    plan = planner.plan(_ready(), g[None, None], _base(), with_floor(None, 1))
    assert plan.failure.tolist() == [GraspFailure.NONE] and plan.descend_vertically.tolist() == [True]
    tcp_pre = _base()[0] @ planner.chain.fk(plan.q_pre)[0]
    assert torch.allclose(tcp_pre[:3, 3], g[:3, 3] + torch.tensor([0.0, 0.0, 0.1], dtype=DT), atol=4e-3)
    # the executor descends on the same vertical line
    ex = GraspExecutor(planner, 1)
    ex.start(torch.tensor([True]), g[None], _ready(), plan.q_pre, with_floor(None, 1), plan)
    ex.stage[:] = int(Stage.DESCEND)
    ex.progress[:] = 0.04
    target = _base()[0] @ ex._targets(_base())[0]
    assert torch.allclose(target[:3, 3], g[:3, 3] + torch.tensor([0.0, 0.0, 0.06], dtype=DT), atol=1e-9)
    along = GraspPlanner(planner.chain, planner.collision, PlannerConfig(vertical_descent_rad=0.0))
    pre_along = along.body_frame_waypoints(g[None], _base())["pre"][0]
    assert torch.allclose(pre_along[:3, 3], g[:3, 3] - 0.1 * g[:3, 0] - _base()[0, :3, 3])


def test_vertical_descent_falls_back_to_the_approach_line(planner):
    """Where the vertical pre-grasp is not feasible, the same candidate is planned along its approach: the
    chosen index is the caller's, the plan says which descent, and the executor follows it."""
    from quadwbg_ms.control.manipulation.planning import PlannerConfig

    class NoVertical(GraspPlanner):  # as if every vertical pre-grasp were out of reach
        def _plan(self, q_now, grasps_world, base_world, supports, valid, vertical):
            return super()._plan(q_now, grasps_world, base_world, supports, valid & ~vertical, vertical)

    g = _tilted_down([0.6, 0.0, 0.30], 0.4)
    far = _grasp([3.0, 0.0, 0.30])  # out of reach either way
    cands = torch.stack([far, g])[None]
    fallback = NoVertical(planner.chain, planner.collision, planner.config)
    plan = fallback.plan(_ready(), cands, _base(), with_floor(None, 1))
    assert plan.index.tolist() == [1] and plan.descend_vertically.tolist() == [False]
    assert plan.candidate_failure.tolist() == [[GraspFailure.IK_FAILURE, GraspFailure.NONE]]
    tcp_pre = _base()[0] @ planner.chain.fk(plan.q_pre)[0]
    assert torch.allclose(tcp_pre[:3, 3], g[:3, 3] - 0.1 * g[:3, 0], atol=4e-3)
    ex = GraspExecutor(fallback, 1)
    ex.start(torch.tensor([True]), g[None], _ready(), plan.q_pre, with_floor(None, 1), plan)
    assert ex.vertical.tolist() == [False]
    plain = planner.plan(_ready(), cands, _base(), with_floor(None, 1))
    assert plain.index.tolist() == [1] and plain.descend_vertically.tolist() == [True]
    assert plain.candidate_failure.tolist() == plan.candidate_failure.tolist()
    off = GraspPlanner(planner.chain, planner.collision, PlannerConfig(vertical_descent_rad=0.0))
    assert off.plan(_ready(), cands, _base(), with_floor(None, 1)).descend_vertically.tolist() == [False]


def test_a_lift_hit_above_the_required_height_ends_the_lift_there(planner):
    """A collision on the lift line up to ``min_lift_m`` rules the grasp out; one above it (a lift longer than the
    default, e.g. the oracle's ``lift_m``) only ends the lift below it, so the choice is the default line's."""
    from quadwbg_ms.eval.pickup_oracle import planner_config

    cfg = planner_config(0.4725)
    g = _grasp([0.6, 0.0, 0.30])[None, None]
    free = GraspPlanner(planner.chain, planner.collision, cfg).plan(_ready(), g, _base(), with_floor(None, 1))
    assert float(free.lift_ok_m[0]) == pytest.approx(0.4725)

    class HitAt(GraspPlanner):
        """Reports a hit at one arm configuration (a waypoint of the free plan's lift)."""

        def __init__(self, q_hit):
            super().__init__(planner.chain, planner.collision, cfg)
            self.q_hit = q_hit

        def in_collision(self, q, base_world, supports, self_collision=True):
            return super().in_collision(q, base_world, supports, self_collision) | (
                (q - self.q_hit).abs().amax(-1) < 1e-9)

    top = HitAt(free.q_lift[0, -1]).plan(_ready(), g, _base(), with_floor(None, 1))
    assert top.index.tolist() == [0] and float(top.lift_ok_m[0]) == pytest.approx(0.42)
    assert torch.equal(top.q_pre, free.q_pre) and torch.equal(top.q_grasp, free.q_grasp)
    need = int(torch.searchsorted(free.lift_heights_m, torch.tensor(cfg.min_lift_m, dtype=DT)))
    low = HitAt(free.q_lift[0, need]).plan(_ready(), g, _base(), with_floor(None, 1))
    assert low.failure.tolist() == [GraspFailure.COLLISION]


LOOK_AT_FOLDED = (-2.31, 1.90, -0.32, 1.50, 0.17, -2.77)
"""A look-at tracking pose of the pick-up (session 21, seed 112 on the table): the arm turned round and folded,
the gripper's spheres on the upper arm's in the sphere model (not on the body)."""


def _reaching_grasp(base):
    """A tilted grasp 0.87 m ahead of and 0.2 m above the trunk (the detector's, in that pick-up), world frame."""
    x = torch.tensor([0.512, 0.405, -0.758], dtype=DT)
    x = x / x.norm()
    y = torch.tensor([0.640, 0.409, 0.651], dtype=DT)
    y = y - (y @ x) * x
    y = y / y.norm()
    return base @ make_pose(torch.stack([x, y, torch.linalg.cross(x, y)], 1), torch.tensor([0.866, 0.051, 0.198],
                                                                                         dtype=DT))


def _execute(planner, plan, grasp_world, q0, base, steps=900):
    """Kinematic loop of the executor from ``q0`` on ``plan``; returns it and the commanded joints per step."""
    ex = GraspExecutor(planner, 1)
    ex.start(torch.ones(1, dtype=torch.bool), grasp_world, q0, plan.q_pre, with_floor(None, 1), plan)
    q, sent = q0, []
    for _ in range(steps):
        q, _ = ex.step(q, base, torch.tensor([True]))
        sent.append(q[0].clone())
        if int(ex.stage[0]) in (Stage.DONE, Stage.FAILED):
            break
    return ex, torch.stack(sent)


def test_a_start_with_the_gripper_on_the_upper_arm_may_leave_it(planner):
    q0 = torch.tensor([LOOK_AT_FOLDED], dtype=DT)
    jp = planner.chain.joint_poses(q0)
    assert bool(planner.collision.in_collision(jp)[0]) and bool(planner.collision.gripper_hits_upper_arm(jp)[0])
    assert not bool(planner.collision.in_collision(jp, self_collision=False)[0])
    base = _base(height=0.615)
    g = _reaching_grasp(base[0])[None]
    plan = planner.plan(q0, g[:, None], base, with_floor(None, 1))
    assert plan.failure.tolist() == [GraspFailure.NONE] and plan.via.tolist() == [False]
    assert 0.0 < float(plan.self_free_from[0]) < 1.0
    ex, sent = _execute(planner, plan, g, q0, base)
    assert int(ex.stage[0]) == Stage.DONE, GraspFailure(int(ex.failure[0]))
    off = ~planner.collision.gripper_hits_upper_arm(planner.chain.joint_poses(sent))
    first_off = int(off.float().argmax())
    assert first_off > 0 and bool(off[first_off:].all())  # taken off the upper arm, and kept off


def test_a_line_that_runs_onto_the_upper_arm_is_not_allowed(planner):
    q_free = torch.tensor([[-2.31, 1.90, -1.6, 1.50, 0.17, -2.77]], dtype=DT)
    q_on = torch.tensor([LOOK_AT_FOLDED], dtype=DT)
    assert not bool(planner.collision.in_collision(planner.chain.joint_poses(q_free))[0])
    ok, free_from = planner.line_clear(q_free, q_on, _base(), with_floor(None, 1))
    assert not bool(ok[0])
    ok, free_from = planner.line_clear(q_on, q_free, _base(), with_floor(None, 1))
    assert bool(ok[0]) and 0.0 < float(free_from[0]) < 1.0


def test_the_move_goes_through_the_via_pose_where_the_direct_line_is_blocked(planner):
    g = _grasp([0.6, 0.0, 0.30])[None]
    free = planner.plan(_ready(), g[:, None], _base(), with_floor(None, 1))
    q_pre = free.q_pre[0]
    q0 = q_pre.clone()[None]
    q0[0, 0] += 0.8  # the same arm shape turned 0.8 rad

    class Blocked(GraspPlanner):
        """Reports a hit where the arm has the pre-grasp's shape turned 0.3-0.6 rad: on the direct line only."""

        def in_collision(self, q, base_world, supports, self_collision=True):
            band = (q[..., 0] - q_pre[0] > 0.3) & (q[..., 0] - q_pre[0] < 0.6) & (
                (q[..., 1:] - q_pre[1:]).abs().amax(-1) < 0.02)
            return super().in_collision(q, base_world, supports, self_collision) | band

    direct_only = Blocked(planner.chain, planner.collision, replace(planner.config, via_qpos=()))
    assert direct_only.plan(q0, g[:, None], _base(), with_floor(None, 1)).failure.tolist() == [GraspFailure.COLLISION]
    blocked = Blocked(planner.chain, planner.collision, planner.config)
    plan = blocked.plan(q0, g[:, None], _base(), with_floor(None, 1))
    assert plan.failure.tolist() == [GraspFailure.NONE] and plan.via.tolist() == [True]
    assert torch.allclose(plan.q_via[0], torch.as_tensor(spec.ARM_READY_QPOS, dtype=DT))
    ex, sent = _execute(blocked, plan, g, q0, _base())
    assert int(ex.stage[0]) == Stage.DONE, GraspFailure(int(ex.failure[0]))
    assert float((sent - plan.q_via).abs().amax(-1).min()) < 1e-6  # the arm passed through the via pose
