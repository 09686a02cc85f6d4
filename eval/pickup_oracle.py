"""``quadwbg eval pickup --planner oracle``: whole-body pick-up with an oracle base pose.

Isolates manipulation + perception from the planner. Per trial (``QuadWBG-PickUp-v1``, legged
mode, ``pd_joint_pos``):

1. reset with the trial's seed (object instance cycles through the category); the robot stands in
   its reset pose until the object is at rest (an upright lemon falls over), whose height is then
   the task's resting height;
2. **oracle base**: GORM (:class:`quadwbg_ms.reach.GORM`, default TCP RM) is built for an oracle
   target — a top-down TCP pose at the object's ground-truth centre; where that has no feasible
   base (tall objects on the table: the fingers would be in the support), a horizontal side grasp
   at the centre, then top-down at the top — with the support box as an obstacle. Of the
   candidates the legs can stand in, the 24 nearest to the reset pose (position, yaw, height,
   pitch) are checked by the grasp planner on the oracle pose turned about world z (4 hand yaws
   top-down, approach +-0.4 rad for the side grasp); the robot is placed at the nearest of the most
   plannable (legs posed in closed form for that height and pitch, held by the leg PD: the body
   stands, no locomotion controller, no planner policy). The arm starts looking at the object
   (look-at IK to the ground-truth centre, camera in the tracking sphere) — the stand-in for "the
   robot sees the target" at the start of the paper's pipeline;
3. **perception**: first frame annotated with the ground-truth RGB mask (the human annotation);
   afterwards IR-stereo depth, tracked mask and detected grasps, one detection per high-level step
   (8 env steps at 50 Hz) while the tracking controller keeps the camera on the target; the grasps
   of all detections so far are pooled (world frame, newest first);
4. **switch**: candidates ranked by :func:`rank_candidates` (TCP near the centre estimated from the
   tracked cloud, then RM-reachable, then detector score); the best reachable one switches to
   grasping at the RM threshold. If none does within ``tracking_high_level_steps``, the planner is
   run anyway (``plan_without_switch``: the base is fixed here, so IK + collision decide;
   ``switched_by`` in the trial log says which), and ``unreachable`` if it finds nothing;
5. **grasping**: plan (IK + body/support collision) over the ranked grasps, then the same grasps
   backed off 1.5 / 3 cm along the approach, then the top-down ones leaning +-0.6 rad about their
   closing axis (``tilt_rad``: straight down on the table is out of reach); pre-grasp -> grasp ->
   close -> lift, the lift following the joint path of the lift line the planner checked;
6. **next bases**: when nothing was executed (no grasp detected, or none the planner could solve),
   the robot is placed again (up to ``max_placements`` bases in all), at the GORM candidate >= 0.1 m
   from the bases tried from which the planner can execute the most of the last attempt's candidates
   (checked candidates first, then the unchecked ones, block by block), and steps 3-5 run again
   (perception starts over with the ground-truth first-frame mask). ``placement`` and
   ``earlier_placements`` say so.

Success = the task's own success (lifted > 0.35 m, held 25 steps) under both of its rules: the TCP
within 0.1 m of the object's centre (``tcp_distance``, the task's default: ``outcome``) and both
finger pads on the object (``grasped``: ``outcome_grasped``). Failure reasons: ``no_grasp``,
``unreachable``, ``ik_failure``, ``collision``, ``missed``, ``slipped``, ``fallen``. Trials append to
``DIR/pickup_oracle_trials.jsonl``; a rerun with the same ``DIR`` skips finished ones.

Modules: this one (the trial runner, :func:`run`);
:mod:`~quadwbg_ms.eval.pickup_oracle_base` (base choice and placement, the object's settle wait, sim
helpers); :mod:`~quadwbg_ms.eval.pickup_oracle_rank` (candidate ranking, centre estimate, deeper copies);
:mod:`~quadwbg_ms.eval.pickup_oracle_log` (outcomes under both rules, the summary);
:mod:`~quadwbg_ms.eval.pickup_oracle_config` (:class:`PickupOracleConfig`).
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import torch

from quadwbg_ms.eval.pickup_oracle_base import (  # noqa: F401  (re-exported: the planner run and tests use them)
    DT,
    BasePlacement,
    NoBasePoseError,
    _oracle_targets,
    _pose_from_raw,
    _rim_radius_m,
    _standable,
    _step,
    _support_boxes,
    oracle_variants,
    reset_fresh,
    run_executor,
)
from quadwbg_ms.eval.pickup_oracle_config import PickupOracleConfig, perception_config, planner_config
from quadwbg_ms.eval.pickup_oracle_log import REASONS, summarise, validate_pickup_args, with_rules  # noqa: F401
from quadwbg_ms.eval.pickup_oracle_rank import (  # noqa: F401
    box_centre_xy,
    keeps_target,
    level_first,
    rank_candidates,
    ring_centre_xy,
    source_widths,
    tilted_copies,
    with_deeper_copies,
    with_palm_clearance,
)
from quadwbg_ms.eval.report import append_finished_trials, load_finished_trials

logger = logging.getLogger(__name__)


class OracleTrialRunner(BasePlacement):
    """Everything a trial needs, built once per process (RMs, kinematics, perception)."""

    _cloud_world: torch.Tensor | None = None
    """The target's seen points (world) of the last processed frame, for the palm's clearance."""
    _ring_xy: torch.Tensor | None = None
    """Centre (world xy) of the rim fitted to the target's top points of the last processed frame
    (:func:`ring_centre_xy`; None: not a ring, or not fitted), for the lever of far grasps."""
    _seen_grasps: tuple[torch.Tensor, torch.Tensor] | None = None
    """The detected grasps of this attempt so far (world TCP poses (K, 4, 4), newest first) and the target's
    extent between their pads (the detector's width less its margins, m; (K,)), for the executor's
    empty-close check; reset by :meth:`_forget_grasps`."""
    _backed_out_tcps: tuple[torch.Tensor, ...] = ()
    """TCP positions (world) of the grasps the last :meth:`_grasp` backed out of (moved with the target)."""
    steps_sent: int = 0
    """Env steps sent by :meth:`_send` so far (the clock of a step budget)."""
    _support_top_m: float | None = None
    """Height of the top the target rests on (m), set per attempt; None: the centre estimate uses the seen
    points only (see :meth:`_grasps_world`)."""

    def __init__(self, cfg: PickupOracleConfig):
        from quadwbg_ms.control.manipulation import (
            GraspExecutor,
            GraspPlanner,
            LookAtTracker,
            PhaseSwitch,
            SwitchConfig,
        )
        from quadwbg_ms.perception import Perception
        from quadwbg_ms.reach import ArmChain, RMConfig, load_or_build
        from quadwbg_ms.robot import spec

        self.cfg = cfg
        self.rm = load_or_build(RMConfig(), progress=False)
        self.camera_rm = load_or_build(RMConfig(ee_frame=spec.CAMERA_LINK), progress=False)
        self.chain = ArmChain.from_kinematics()
        self.tracker = LookAtTracker.from_rm(self.chain, self.camera_rm)
        self.planner = GraspPlanner(self.chain, config=planner_config(cfg.lift_m))
        self.perception = Perception(perception_config(cfg.detector_width_margin_m))
        self.switch_config = SwitchConfig()
        self._executor_cls, self._switch_cls = GraspExecutor, PhaseSwitch

    # ------------------------------------------------------------------ one trial
    def run_trial(self, env, seed: int, height_m: float) -> dict:
        """One trial: base choices, then perception + grasp from each until one got to execution."""
        from quadwbg_ms.control.manipulation import GraspFailure

        t0 = time.perf_counter()
        reset_fresh(env, seed)
        u = env.unwrapped
        record = dict(seed=seed, object=u.object_instance[0], height_m=height_m)
        gen = torch.Generator().manual_seed(seed)
        record["object_settle_steps"] = self.settle_object(u)
        supports = _support_boxes(u, height_m)
        try:
            choices = self.base_choices(u, height_m, gen, supports)
        except NoBasePoseError as exc:
            return self._with_rules(dict(record, outcome=GraspFailure.UNREACHABLE.label, reason=str(exc)))
        attempts, tried, candidates = [], [], None
        for i in range(self.cfg.max_placements):
            choice = choices[0] if i == 0 else self._next_base(choices, tried, supports, candidates)
            if choice is None:  # no other base: the last attempt is the result
                break
            tried.append(choice["base"][0, :3, 3])
            carried = choice.get("carried")
            carried = None if carried is None else (carried, self._seen_grasps)
            rec, candidates = self._attempt(u, dict(record, placement=i + 1, **self.place_at(u, choice)), height_m,
                                            t0, carried)
            attempts.append(rec)
            if self._holds_or_ended(rec):
                break
            # nothing touched yet (no grasp, or nothing the planner could solve): the next base
        earlier = [{k: r.get(k) for k in ("outcome", "gorm_target", "base_plannable", "plan_failure")}
                   for r in attempts[:-1]]
        return self._with_rules(dict(attempts[-1], earlier_placements=earlier))

    def _holds_or_ended(self, rec: dict) -> bool:
        """Whether the attempt ``rec`` ends the trial: a grasp was executed, and the hand did not back out of
        it (``next_base_after_backing_out``: then the next base is tried as when nothing was executed)."""
        return bool(rec.get("executed")) and not (rec.get("backed_out") and self.cfg.next_base_after_backing_out)

    def _with_rules(self, rec: dict) -> dict:
        """:func:`with_rules` under ``cfg.success_rule``."""
        return with_rules(rec, self.cfg.success_rule)

    def _attempt(self, u, record: dict, height_m: float, t0: float, carried=None) -> tuple[dict, torch.Tensor | None]:
        """Perception, switch, plan and grasp from the current placement; returns the trial record and the
        ranked candidates as the planner gets them (:meth:`_expand`; world TCP poses; None when nothing was
        detected or a grasp was executed: no other base is tried then). ``carried``: grasps of the last base
        the planner found feasible from this one (world TCP poses) and that base's table of detected grasps
        (:attr:`_seen_grasps`), tried after this base's own (``PickupOracleConfig.carry_grasps``)."""
        from quadwbg_ms.control.manipulation import GraspFailure, with_floor
        from quadwbg_ms.perception import Annotation, PerceptionError
        from quadwbg_ms.perception_io import frame_from_obs, target_mask
        from quadwbg_ms.robot import spec

        actor_id = int(u.object._objs[0].per_scene_id)
        arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
        supports = with_floor(_support_boxes(u, height_m), 1)
        self._support_top_m, self._cloud_world, self._ring_xy = float(height_m), None, None
        self._forget_grasps()
        fallback = None
        if carried is not None:
            fallback, self._seen_grasps = carried
        switch = self._switch_cls(1, self.rm, self.switch_config)
        obs = u.get_obs()
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        try:
            frame = frame_from_obs(obs, world_from_base=base[0].numpy())
            self.perception.reset(frame, Annotation.from_mask(target_mask(obs, actor_id, "rgb")))
            self._remember(frame, base)
        except PerceptionError as exc:
            return dict(record, outcome=GraspFailure.NO_GRASP.label, reason=f"{type(exc).__name__}: {exc}"), None
        pool, centre, visible, frames = None, None, 0, 0
        candidates, switched_by = None, None
        for _ in range(self.cfg.tracking_high_level_steps):
            grasps_world, target_world, centre_now = self._grasps_world()
            if centre_now is not None:
                centre = centre_now
            if grasps_world is not None:
                # this detection first, then the earlier ones (the object stays put until touched)
                pool = grasps_world if pool is None else torch.cat([grasps_world, pool])[: self.cfg.max_pool]
                candidates, ok, reach = self._rank(pool, base, centre)
                sel = int(ok.to(torch.long).argmax()) if bool(ok.any()) else 0  # the switch sees the best reachable
                record["reachability"] = float(reach[sel])
                if bool(switch.update(torch.linalg.inv(base) @ candidates[sel:sel + 1])[0]):
                    switched_by = "rm"
                    break
            # tracking: 8 env steps of look-at control on the target centroid, then a new detection
            for _ in range(8):
                self._look_at(u, target_world)
                self._send(u, self.q_cmd[0], spec.GRIPPER.max_opening_m / 2)
            obs = u.get_obs()
            base = _pose_from_raw(u.base_pose.raw_pose.cpu())
            frames += 1
            visible += int(target_mask(obs, actor_id, "depth").any())
            try:
                frame = frame_from_obs(obs, world_from_base=base[0].numpy())
                self.perception.step(frame)
                self._remember(frame, base)
            except PerceptionError as exc:
                self._fresh = False
                logger.info("perception step failed: %s", exc)
        record.update(tracking_frames=frames, target_visible_frames=visible)
        if candidates is None and fallback is None:
            return dict(record, outcome=GraspFailure.NO_GRASP.label, seconds=time.perf_counter() - t0), None
        if candidates is None:  # nothing detected here: the carried grasps only
            candidates = pool = fallback[:0]
        if switched_by is None:
            if not self.cfg.plan_without_switch:
                return dict(record, outcome=GraspFailure.UNREACHABLE.label,
                            seconds=time.perf_counter() - t0), self._expand(candidates, centre)
            # the base is fixed here: the RM said no, the planner's IK + collision check has the last word
            candidates, _, _ = self._rank(pool, base, centre)
            switched_by = "planner"
        record["switched_by"] = switched_by
        if centre is not None:
            record["grasp_to_centre_m"] = [round(float(d), 4) for d in
                                           torch.linalg.norm(candidates[:, :3, 3] - centre, dim=-1)[:4]]
        rec = self._grasp(u, record, candidates, base, supports, arm_idx, t0, centre=centre, fallback=fallback)
        # the next base (only when nothing is held: nothing executed, or every grasp backed out of) is scored
        # on the grasps the planner got here, less those backed out of
        if self._holds_or_ended(rec):
            return rec, None
        expanded = self._with_fallback(self._expand(candidates, centre), fallback)
        if rec.get("backed_out") and self._backed_out_tcps:
            far = torch.cdist(expanded[:, :3, 3], torch.stack(self._backed_out_tcps)).amin(-1)
            expanded = expanded[far >= self.cfg.regrasp_shift_m]
        return rec, expanded

    @staticmethod
    def _with_fallback(expanded: torch.Tensor, fallback: torch.Tensor | None) -> torch.Tensor:
        """The planner's candidates, then the grasps carried from the last base (if any)."""
        return expanded if fallback is None else torch.cat([expanded, fallback.to(expanded)])

    def _forget_grasps(self) -> None:
        """Start a new table of detected grasps (:attr:`_seen_grasps`)."""
        self._seen_grasps = None

    def _remember(self, frame, base: torch.Tensor) -> None:
        """The camera and body poses of the frame the perception just processed."""
        self._frame_T, self._frame_base, self._fresh = frame.T_base_from_cam, base.clone(), True

    def _grasps_world(self):
        """Detected grasps (TCP poses, world; best first), the target centroid (world) and the target's
        box-centre estimate (world: mean x, y; mid-height between the support's top, where
        ``_support_top_m`` is set, else the lowest seen point, and the highest seen point) of the last
        processed frame, or Nones (also when the last perception step failed)."""
        from quadwbg_ms.perception import grasps_to_tcp_poses
        from quadwbg_ms.robot import spec

        out = self.perception.last_output
        if out is None or len(out.object_points) == 0 or not self._fresh:
            return None, None, None
        frame_T, base = self._frame_T, self._frame_base
        world_from_cam = base[0] @ torch.as_tensor(frame_T, dtype=DT)
        cloud = torch.as_tensor(out.object_points, dtype=DT) @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        self._cloud_world = cloud
        self._ring_xy = ring_centre_xy(cloud) if self.cfg.far_max_lever_m < float("inf") else None
        target_world = cloud.mean(0)
        centre = target_world.clone()
        if self.cfg.centre_xy == "box" and len(cloud) >= 3:
            centre[:2] = box_centre_xy(cloud)
        # the object rests on the support: its bottom is the support's top, not the lowest seen point
        # (seen from above, the lowest seen point of a ball or a tall can is well above its bottom)
        bottom = cloud[:, 2].min() if self._support_top_m is None else \
            torch.clamp(cloud[:, 2].min(), max=self._support_top_m)
        centre[2] = 0.5 * (bottom + cloud[:, 2].max())
        g = out.grasps[: self.cfg.max_candidates]
        if len(g) == 0:
            return None, target_world, centre
        poses = grasps_to_tcp_poses(g, frame_T, g.depths - spec.GRIPPER.fingertip_beyond_tcp_m)
        world = base[0] @ torch.as_tensor(poses, dtype=DT)
        extent = torch.as_tensor(g.widths, dtype=DT) - 2 * self.perception.detector.config.width_margin_m
        old = self._seen_grasps
        keep = 4 * self.cfg.max_pool
        self._seen_grasps = (world, extent) if old is None else \
            (torch.cat([world, old[0]])[:keep], torch.cat([extent, old[1]])[:keep])
        return world, target_world, centre

    def _rank(self, grasps_world: torch.Tensor, base: torch.Tensor, centre: torch.Tensor | None):
        """:func:`rank_candidates` with this runner's RM, threshold, ``near_centre_m`` and, where the target's
        top is a ring (``_ring_xy``), ``far_max_lever_m`` about the ring's centre."""
        reach = self.rm.reachability(torch.linalg.inv(base) @ grasps_world).to(DT)
        lever_m = self.cfg.far_max_lever_m if self._ring_xy is not None else float("inf")  # rims only
        level = math.radians(self.cfg.level_first_deg) if self.cfg.level_first_deg > 0 else None
        return rank_candidates(grasps_world, reach, centre, self.switch_config.reachability_threshold,
                               self.cfg.near_centre_m, lever_m, self._ring_xy, level)

    def _look_at(self, u, target_world: torch.Tensor | None) -> None:
        """One look-at step of the arm command on a world point (none: the command stays)."""
        if target_world is not None:
            inv = torch.linalg.inv(_pose_from_raw(u.base_pose.raw_pose.cpu()))
            tgt = (inv[:, :3, :3] @ target_world[None, :, None])[:, :, 0] + inv[:, :3, 3]
            self.q_cmd = self.tracker.step(self.q_cmd, tgt).qpos

    def _send(self, u, arm: torch.Tensor, fingers: float) -> None:
        """One env step of the grasping phase: legs held at the placement, arm and fingers as given."""
        self.steps_sent += 1
        _step(u, self.legs, arm, fingers)

    def _expand(self, candidates: torch.Tensor, centre: torch.Tensor | None) -> torch.Tensor:
        """The ranked candidates as the planner gets them: with deeper copies (``push_in_m``) when the
        target's centre estimate ``centre`` is given, the palm's clearance, then backed-off copies, then
        the tilted top-down ones (none: nothing detected at this base, only grasps carried to it)."""
        from quadwbg_ms.control.manipulation.planning import offset_along_approach

        if len(candidates) == 0:
            return candidates
        # the same grasps backed off along the approach, tried after all of them (a grasp whose fingers
        # touch the support or the floor in the collision model may be feasible a little shallower)
        # (only those whose pads keep the target: backed off a handle's corner, they pinch its edge)
        backed = [offset_along_approach(candidates, -d) for d in self.cfg.back_off_m]
        backed = [b[keeps_target(b, candidates, self._cloud_world, self.cfg.palm_min_held_share)] for b in backed]
        # last: the top-down ones (and their first back-off) leaning about the closing axis
        n = self.cfg.max_candidates
        tilted = tilted_copies(torch.cat([candidates[:n]] + [b[:n] for b in backed[:1]]), self.cfg.tilt_rad)

        def clear(grasps: torch.Tensor) -> torch.Tensor:  # the palm's clearance, where it is on
            if self.cfg.palm_margin_m < 0 or len(grasps) == 0:
                return grasps
            return with_palm_clearance(grasps, self._cloud_world, self.cfg.palm_margin_m,
                                       self.cfg.palm_max_backoff_m, self.cfg.finger_margin_m,
                                       self.cfg.palm_min_held_share)

        if centre is not None:
            candidates = with_deeper_copies(candidates, centre, self.cfg.push_in_m)
        expanded = torch.cat([clear(candidates)] + backed + [clear(tilted)])
        if centre is None or self.cfg.level_first_deg <= 0 or not self.cfg.level_first_copies:
            return expanded
        return level_first(expanded, centre, self.cfg.near_centre_m, math.radians(self.cfg.level_first_deg))

    def _redetect(self, u, ex, candidates: torch.Tensor, centre: torch.Tensor | None):
        """After executor ``ex`` backed out of a grasp: the arm goes from the pre-grasp back to the tracking
        pose along the joint line the approach came, at the approach's joint speed (fingers open), and the
        perception takes one new frame.
        Returns its grasps and the earlier ``candidates`` (moved with the target's centre estimate, which
        the failed grasp may have nudged), ranked together (the earlier ones alone when the new frame gives
        nothing), the new centre estimate and that move (world, (3,))."""
        from quadwbg_ms.perception import PerceptionError
        from quadwbg_ms.perception_io import frame_from_obs

        self._arm_back(u, ex.q_cmd[0], ex.config)
        obs = u.get_obs()
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        try:
            frame = frame_from_obs(obs, world_from_base=base[0].numpy())
            self.perception.step(frame)
            self._remember(frame, base)
        except PerceptionError as exc:
            logger.info("perception step after backing out failed: %s", exc)
            return candidates, centre, torch.zeros(3, dtype=DT)
        grasps_world, _, centre_now = self._grasps_world()
        shift = torch.zeros(3, dtype=DT)
        if centre_now is not None and centre is not None:
            shift = centre_now - centre
            candidates = _moved(candidates, shift)
            if self._seen_grasps is not None:  # the earlier detections move with them (their widths stay)
                seen, fresh = self._seen_grasps[0].clone(), 0 if grasps_world is None else len(grasps_world)
                seen[fresh:, :3, 3] += shift
                self._seen_grasps = (seen, self._seen_grasps[1])
        centre = centre if centre_now is None else centre_now
        pool = candidates if grasps_world is None else torch.cat([grasps_world, candidates])[: self.cfg.max_pool]
        return self._rank(pool, base, centre)[0], centre, shift

    def _arm_back(self, u, q_from: torch.Tensor, ex_config) -> None:
        """Fingers open, the arm from joint pose ``q_from`` back to the tracking pose (:attr:`q_cmd`) along the
        joint line, at the executor's joint speed (``ex_config``: its :class:`ExecutorConfig`), then
        ``settle_steps`` there (counted in :attr:`steps_sent`)."""
        from quadwbg_ms.robot import spec

        q_to = self.q_cmd[0]
        q_from = q_from.to(q_to)
        step_rad = ex_config.max_joint_speed_rad_s * ex_config.control_dt_s
        n = max(1, math.ceil(float((q_to - q_from).abs().max()) / step_rad))
        for i in range(1, n + 1 + self.cfg.settle_steps):
            self._send(u, q_from + (q_to - q_from) * min(1.0, i / n), spec.GRIPPER.max_opening_m / 2)

    def _grasp(self, u, record, candidates, base, supports, arm_idx, t0, max_steps: int | None = None,
               centre: torch.Tensor | None = None, fallback: torch.Tensor | None = None) -> dict:
        """Plan over the ranked candidates (:meth:`_expand`, then ``fallback``: grasps carried from the last
        base) and execute the first feasible one; when it closes on nothing or on an edge and backs out,
        detect again from the tracking pose and try the best feasible grasp at least ``regrasp_shift_m`` from
        the ones backed out of (``grasp_attempts``). ``max_steps``: env steps for all of it, the arm's way
        back to redetect included (None: ``max_grasp_steps`` per executed grasp)."""
        from quadwbg_ms.control.manipulation import ExecutorConfig, GraspFailure

        result, openings, failed, stop, start = None, [], [], None, self.steps_sent
        for attempt in range(max(1, self.cfg.grasp_attempts)):
            left = self.cfg.max_grasp_steps if max_steps is None else max_steps - (self.steps_sent - start)
            if result is not None and left <= 0:
                stop = "steps"
                break
            expanded = self._with_fallback(self._expand(candidates, centre), fallback)
            if failed:
                far = torch.cdist(expanded[:, :3, 3], torch.stack(failed)).amin(-1) >= self.cfg.regrasp_shift_m
                expanded = expanded[far]
                if len(expanded) == 0:
                    stop = "none_far"
                    break
            widths = source_widths(expanded, *self._seen_grasps) if self._seen_grasps is not None else \
                torch.full((len(expanded),), float("nan"), dtype=DT)
            plan = self.planner.plan(self.q_cmd, expanded[None], base, supports)
            if attempt == 0:
                record.update(plan_failure=GraspFailure(int(plan.failure[0])).label,
                              candidate_failures=[GraspFailure(int(f)).label for f in plan.candidate_failure[0]])
            if int(plan.failure[0]) != int(GraspFailure.NONE):
                if result is not None:  # backed out of a grasp and no other one is feasible
                    stop = "infeasible"
                    logger.info("no feasible grasp after backing out: %d candidates, %s", len(expanded), {
                        GraspFailure(int(f)).label: int((plan.candidate_failure[0] == f).sum())
                        for f in plan.candidate_failure[0].unique()})
                    break
                # planned without an RM switch and nothing feasible: the grasps were out of reach
                label = GraspFailure.UNREACHABLE.label if record.get("switched_by") == "planner" else \
                    GraspFailure(int(plan.failure[0])).label
                return dict(record, outcome=label, seconds=time.perf_counter() - t0)
            k = int(plan.index[0])
            record.setdefault("chosen_candidate", k)
            if plan.via is not None:  # through the planner's via pose; where the self-collision check starts
                record.setdefault("approach_via", bool(plan.via[0]))
                record.setdefault("approach_self_free_from", round(float(plan.self_free_from[0]), 3))
            ex = self._executor_cls(self.planner, 1, ExecutorConfig(empty_close_max_m=self.cfg.empty_close_max_m))
            ex.start(torch.ones(1, dtype=torch.bool), expanded[k:k + 1], self.q_cmd, plan.q_pre, supports, plan,
                     expected_width_m=widths[k:k + 1])
            result = run_executor(u, ex, arm_idx, max(left, 0), self._send, self.cfg.success_rule)
            openings.append(round(float(ex.opening_after_close_m[0]), 4))
            if bool(ex.retreated[0]):  # backed out to the pre-grasp: the hand holds nothing
                failed.append(expanded[k, :3, 3])
            if not bool(ex.retreated[0]) or attempt + 1 >= self.cfg.grasp_attempts:
                break
            candidates, centre, shift = self._redetect(u, ex, candidates, centre)
            failed = [f + shift for f in failed]  # the grasps backed out of move with the target too
            fallback = None if fallback is None else _moved(fallback, shift)
            base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        self._backed_out_tcps = tuple(failed)
        return dict(record, **result, grasp_attempts=len(openings), opening_after_close_m=openings,
                    regrasp_stopped_by=stop, backed_out=bool(ex.retreated[0]), grasp_env_steps=self.steps_sent - start,
                    seconds=time.perf_counter() - t0)


def _moved(poses: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """A copy of the poses translated by ``shift`` (world; the target's move). Shape: (K, 4, 4), (3,)."""
    out = poses.clone()
    out[:, :3, 3] += shift
    return out


# ---------------------------------------------------------------------- the evaluation


def _run_group(args) -> list[dict]:
    """Shard: the trials of one object instance at one height (one env, one runner); returns their
    records. ``threads``: torch threads of a worker process (None: leave them)."""
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401

    name, height, keys, cfg, seed, threads = args
    if threads is not None:
        torch.set_num_threads(threads)
    runner = OracleTrialRunner(cfg)
    env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", object_id=name,
                   support_height=float(height), camera_resolution=cfg.camera_resolution,
                   robot_mode="legged", control_mode="pd_joint_pos")
    out = []
    try:
        for category, k in keys:
            record = dict(runner.run_trial(env, seed + k, float(height)), category=category, trial=k)
            logger.info("%s h=%.2f trial %d: %s", category, height, k, record["outcome"])
            out.append(record)
    finally:
        env.close()
    return out


def run(out_dir, trials_per_object: int, categories=None, heights=(0.0, 0.75), seed: int = 0,
        config: PickupOracleConfig | None = None, workers: int = 1, backend: str = "process") -> dict:
    """Run the oracle-base pick-up evaluation and write ``out_dir/pickup_oracle.json``.

    Args:
        out_dir: output folder (``pickup_oracle.json``, ``pickup_oracle_trials.jsonl``).
        trials_per_object: trials per target category and height (instances cycle through the
            category; trial k uses seed ``seed + k``).
        categories: categories to run (default: all 7).
        heights: support heights (0 = floor, 0.75 = table, also 0.3 and 1.0).
        seed: first seed.
        config: further settings.
        workers: processes (``process``) or local Ray CPUs (``ray``); a shard is the trials of one object
            instance at one height (one env), written when it finishes. Workers use one torch thread each
            (two single-process runs side by side on 2 cores took 2.5-3 times longer per trial than one).
        backend: ``serial``, ``process`` or ``ray`` (:func:`quadwbg_ms.eval.shards.map_jobs`).
    """
    from quadwbg_ms.eval.shards import map_jobs
    from quadwbg_ms.objects import names_in_category

    cfg = config or PickupOracleConfig()
    categories = validate_pickup_args(trials_per_object, categories, heights)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials_path = out / "pickup_oracle_trials.jsonl"
    key = lambda r: (r["category"], float(r["height_m"]), int(r["trial"]))  # noqa: E731
    done = load_finished_trials(trials_path, key)
    threads = 1 if workers > 1 and backend != "serial" else None
    jobs = []
    for category in categories:
        names = names_in_category(category)
        for height in heights:
            todo = [k for k in range(trials_per_object) if (category, float(height), k) not in done]
            for name in names:
                mine = [(category, k) for k in todo if names[k % len(names)] == name]
                if mine:
                    jobs.append((name, float(height), mine, cfg, seed, threads))

    def write(records: list[dict]) -> None:  # in the driver, as each shard finishes
        append_finished_trials(trials_path, records, key, done)

    t0 = time.perf_counter()
    map_jobs(_run_group, jobs, backend=backend, workers=workers, on_result=write)
    return summarise(out, cfg, done, categories, heights, trials_per_object, seed, workers,
                     time.perf_counter() - t0)
