"""Settings of ``quadwbg eval pickup --planner oracle`` (:mod:`quadwbg_ms.eval.pickup_oracle`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from quadwbg_ms.control.manipulation import PlannerConfig
    from quadwbg_ms.perception import PerceptionConfig


@dataclass
class PickupOracleConfig:
    """Settings of the oracle-base pick-up evaluation."""

    camera_resolution: str = "424x240"
    """Wrist camera resolution."""
    tracking_high_level_steps: int = 3
    """Planning steps of tracking before giving up on a switch (each: 8 env steps + one detection)."""
    settle_steps: int = 25
    """Env steps standing still after the placement before the first frame."""
    detector_width_margin_m: float | None = 0.003
    """The grasp detector's clearance on each side of the outermost contacts
    (``GraspDetectorConfig.width_margin_m``, 0.005 by default; None: the default): the Z1 opens 85 mm, so
    with 5 mm a side the detector fits nothing wider than 75 mm, and it closed the thin gelatin (73 mm) and
    pudding (75 mm) boxes only across their corners or not at all. On the table, seeds 100-129, Square Box
    26 -> 29 of 30 with 3 mm. The fingers still approach fully open. The planner pick-up runs and
    ``quadwbg eval grasp`` keep the detector's default (``PickupPlannerConfig.detector_width_margin_m``)."""
    max_candidates: int = 12
    """Detected grasps passed to the switch and the planner (best scores first)."""
    max_grasp_steps: int = 450
    """Env steps of each grasp attempt before it ends."""
    grasp_attempts: int = 2
    """Grasps executed at most per placement: when the gripper closes on nothing or on an edge (the
    executor's empty-close check, ``ExecutorConfig.empty_close_ratio``, against the detector's width less
    its margins) the hand backs out to the pre-grasp, the arm returns to the tracking pose, one new
    detection is pooled with the earlier grasps (moved with the target's centre estimate: the object may
    have been nudged), and the best feasible grasp at least ``regrasp_shift_m`` from the ones backed out of
    is executed. 1: one grasp, as before."""
    empty_close_max_m: float = 0.0055
    """The executor's ``ExecutorConfig.empty_close_max_m`` (m; 0.004 by default): a gelatin box's corner
    pinched between the pads on the table closed to 4.9 mm and slipped in the lift (seed 115); a cup's rim
    held across its wall closes at about 7 mm. The planner pick-up runs keep 4 mm."""
    regrasp_shift_m: float = 0.02
    """Smallest TCP distance of the next attempt's grasp from the one backed out of (m)."""
    max_pool: int = 24
    """Grasps kept over the tracking detections (newest first)."""
    centre_xy: str = "box"
    """Horizontal centre estimate of the target: ``box`` (the middle of the smallest rectangle around the
    seen points seen from above: the task measures from the bounding-box centre, and a drill's points
    crowd its body) or ``mean`` (their mean)."""
    near_centre_m: float = 0.06
    """Grasps with the TCP this close to the target's centre estimate are preferred (see ``_rank``)."""
    far_max_lever_m: float = float("inf")
    """Where the target's top points form a ring (a bowl's or a cup's rim,
    :func:`~quadwbg_ms.eval.pickup_oracle_rank.ring_centre_xy`), the grasps farther than ``near_centre_m``
    from the centre estimate whose closing line passes within this of the ring's centre seen from above (the
    weight's lever about it, :func:`~quadwbg_ms.eval.pickup_oracle_rank.closing_lever_m`) are tried first: a
    bowl's rim held with the fingers closing across the radius turned out of the pads while lifting. The box
    centre estimate is 0.1-3.7 cm off for bowls seen from one side (the ring 0.1-1.1 cm, tuning seeds
    300-309), and about it the rule had swapped a good drill-handle grasp for a worse one. ``inf`` (the
    default): off; 0.03 changed the choice in 2 of 20 bowl tuning trials and gained no success (the bowl
    then hung from its rim short of the 0.35 m lift), and was not run end to end in its final form."""
    level_first_deg: float = 20.0
    """Among the grasps near the centre estimate (and RM-reachable or not alike), those whose closing axis is
    within this of horizontal go first, each part in the detector's order (:func:`rank_candidates`); 0: off
    (the detector's order). The slim drill on the table, closing lines 30-45 deg from level on its body,
    turned out of the pads 8 cm into the lift (seeds 104, 109; Drill on the table 26 -> 27 of 30 with it)."""
    level_first_copies: bool = True
    """The level-first order (``level_first_deg``) also over the candidates as the planner gets them (deeper,
    backed-off and tilted copies included, :func:`level_first`): the planner executes the first feasible
    one. A jello box on the table (seed 104) had its level top-down grasps out of reach and their tilted
    copies feasible, but a grasp closing 43 deg across its top edge went first and slipped."""
    push_in_m: tuple[float, ...] = (0.03,)
    """Extra depths along the approach (m) of deeper copies of top-down candidates (approach within 45 deg of
    straight down) whose TCP stays at or above the centre estimate when pushed in, each tried just before
    its candidate: a tall can or box grasped at its top gets more of the pads on its sides (and the TCP
    nearer its centre); a ball or a low box does not qualify."""
    palm_margin_m: float = 0.01
    """Each candidate is backed off along its approach until no seen target point is within this of the
    gripper's palm (:func:`with_palm_clearance`; a candidate needing more than ``palm_max_backoff_m`` is
    tried after the others); a negative value turns it off."""
    palm_max_backoff_m: float = 0.03
    """Largest back-off for the palm's clearance (m)."""
    finger_margin_m: float = 0.01
    """With the palm's clearance, seen target points this close ahead of an open finger's tip also back the
    candidate off (a bowl's inside bottom under the inner finger of a rim grasp); 0: the palm only."""
    palm_min_held_share: float = 0.5
    """A candidate backed off for the palm's clearance keeps its back-off only if at least this share of the
    seen target points between its open pads stay there (:func:`with_palm_clearance`); otherwise it goes to the
    end unmoved. A drill's motor body or battery ahead of the palm backed grasps 2 cm off the handle's corner,
    and the pads closed on its edge (0.9-2.7 mm). The ``back_off_m`` copies must keep as much, or they are
    dropped (:func:`keeps_target`; a handle grasp backed off 3 cm pinched its corner). 0: off."""
    back_off_m: tuple[float, ...] = (0.015, 0.03)
    """Back-offs along the approach of the extra, shallower copies of the candidates (m)."""
    tilt_rad: tuple[float, ...] = (0.6, -0.6)
    """Turns about the closing axis (rad) of the extra copies of the top-down candidates (and of their first
    back-off), tried after all the others (:func:`tilted_copies`): a straight-down grasp on the 0.75 m table
    is out of the arm's reach from a standing body; the detector gives thin boxes only straight-down ones.
    Empty: off."""
    base_tilt_rad: float = 0.0
    """Lean of the ``top_tilted`` oracle target of the base choice, tried after the others when none of
    them plans at least half of its variants (0: no such target). Off: on tuning seeds 300-309 (Square Box,
    table) 7/10 with it against 8/10 without, and each trial took 2-3 times longer (four GORM targets)."""
    plan_without_switch: bool = True
    """When no grasp reached the RM threshold during tracking, plan over the grasps anyway (the base
    is fixed in this evaluation, so the planner's IK + collision check decides); False: ``unreachable``."""
    object_settle_steps: int = 200
    """Most env steps after the reset (robot standing in its reset pose) for the object to come to rest
    before the base is chosen: an object spawned in an unstable pose (the upright lemon) falls over in
    ~2 s and rolled away from the detected grasp. Its resting height is then taken again
    (:meth:`PickUpEnv.record_rest_height`)."""
    min_object_settle_steps: int = 100
    """Fewest env steps of that wait: an upright lemon can sit still for 10 steps before it tips over."""
    gorm_ik_fallback_below: int = 0
    """``GORMConfig.ik_fallback_below`` of the base choice's GORM builds: an oracle target with fewer
    feasible candidates also takes the proposals (RM >= 0.2) that IK verifies (0: the paper's filters only)."""
    base_check_candidates: int = 24
    """Standable GORM candidates (nearest first) on which the planner checks the oracle grasp and its
    yaw variants; the base is the nearest with the most plannable variants (0: the nearest, unchecked)."""
    max_placements: int = 4
    """Bases tried per trial: when the planner finds no feasible detected grasp (before any contact),
    the robot is placed at the next base choice (>= 0.1 m away, :meth:`BasePlacement._next_base`) and
    perception starts again. 4 (was 2): on the 0.75 m table, seeds 100-129, Square Box 23 -> 26/30 and
    Bowl 24 -> 28/30 with the next base scored on the expanded candidates (session 17)."""
    next_base_blocks: int = 1
    """Blocks of ``base_check_candidates`` GORM candidates the next base choice scans, in order, for one from
    which the planner can execute a grasp detected at the last base (1: the checked candidates only, unless
    they are all within 0.1 m of the bases tried)."""
    carry_grasps: bool = True
    """At a next base chosen on the last attempt's candidates (:attr:`next_base_blocks`), those the planner found
    feasible from it are tried after the new detection's grasps, and the detected grasps' widths are kept for
    the empty-close check (the object has not been touched). The new frames' grasps alone were all out of
    reach there in table Square Box trials (seeds 121, 125): seen from the new base, the detector gave a thin box
    other straight-down grasps. False: perception starts over."""
    next_base_after_backing_out: bool = True
    """When the hand backed out of the last grasp it executed at a base (an empty close, no other feasible
    grasp there), the next base is tried as when nothing was executed, scored on that base's candidates
    less those backed out of (a gelatin box on the table, seed 115: its corner pinched to 4.9 mm; False:
    the trial ends ``missed``)."""
    lift_m: float = 0.4725
    """Lift of the grasp pose, world up (m; the planner's ``PlannerConfig.lift_m``, 0.42 by default), with
    its waypoints at the planner's default spacing (5.25 cm: the first eight are the default line, so a
    grasp lifted 0.42 m before is lifted at least as high). A bowl held by its rim turns 30-36 deg about
    the pads while it rises and its bottom (the task measures the object's origin) ends 4-5 cm below the
    lifted TCP: at 0.42 m held floor bowls ended 0.395 m up (median; one at 0.348 m, tuning seed 316), at
    0.4725 m 0.451 m (tuning seeds 300-319; Bowl 29 of 40 both ways, Cup 37 -> 35, within the spread)."""
    success_rule: str = "grasped"
    """The task's success rule giving ``outcome`` (``tcp_distance`` or ``grasped``, see
    ``quadwbg_ms.tasks.pickup.SUCCESS_RULES``); both are recorded (``outcome_<rule>``)."""


def planner_config(lift_m: float) -> PlannerConfig:
    """The grasp planner's default settings (``PlannerConfig``) with the lift going to ``lift_m``, its waypoints
    at the default spacing (the default line's waypoints, then more above them)."""
    from dataclasses import replace

    from quadwbg_ms.control.manipulation import PlannerConfig

    pc = PlannerConfig()
    spacing = pc.lift_m / pc.lift_waypoints
    return replace(pc, lift_m=float(lift_m), lift_waypoints=max(1, round(lift_m / spacing)))


def perception_config(width_margin_m: float | None = None) -> PerceptionConfig:
    """The perception's default settings (``PerceptionConfig``), the grasp detector's ``width_margin_m`` set
    where given."""
    from dataclasses import replace

    from quadwbg_ms.perception import PerceptionConfig

    pc = PerceptionConfig()
    return pc if width_margin_m is None else replace(pc, grasp=replace(pc.grasp, width_margin_m=float(width_margin_m)))
