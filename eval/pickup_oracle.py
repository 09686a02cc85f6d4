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
   backed off 1.5 / 3 cm along the approach; pre-grasp -> grasp -> close -> lift, the lift following
   the joint path of the lift line the planner checked;
6. **second base**: when nothing was executed (no grasp detected, or none the planner could solve),
   the robot is placed once more, at the checked candidate >= 0.1 m away from which the planner
   can execute the most of the grasps detected so far, and steps 3-5 run again (perception starts
   over with the ground-truth first-frame mask). ``placement`` and ``earlier_placements`` say so.

Success = the task's own success (lifted > 0.35 m, held 25 steps) under both of its rules: the TCP
within 0.1 m of the object's centre (``tcp_distance``, the task's default: ``outcome``) and both
finger pads on the object (``grasped``: ``outcome_grasped``). Failure reasons: ``no_grasp``,
``unreachable``, ``ik_failure``, ``collision``, ``missed``, ``slipped``, ``fallen``. Trials append to
``DIR/pickup_oracle_trials.jsonl``; a rerun with the same ``DIR`` skips finished ones.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.eval.report import load_finished_trials, print_table, result_header

logger = logging.getLogger(__name__)

DT = torch.float64


class NoBasePoseError(RuntimeError):
    """GORM found no feasible base pose for the target."""


@dataclass
class PickupOracleConfig:
    """Settings of the oracle-base pick-up evaluation."""

    camera_resolution: str = "424x240"
    """Wrist camera resolution."""
    tracking_high_level_steps: int = 3
    """Planning steps of tracking before giving up on a switch (each: 8 env steps + one detection)."""
    settle_steps: int = 25
    """Env steps standing still after the placement before the first frame."""
    max_candidates: int = 12
    """Detected grasps passed to the switch and the planner (best scores first)."""
    max_grasp_steps: int = 450
    """Env steps of the grasping phase before the trial ends."""
    max_pool: int = 24
    """Grasps kept over the tracking detections (newest first)."""
    near_centre_m: float = 0.06
    """Grasps with the TCP this close to the target's centre estimate are preferred (see ``_rank``)."""
    back_off_m: tuple[float, ...] = (0.015, 0.03)
    """Back-offs along the approach of the extra, shallower copies of the candidates (m)."""
    plan_without_switch: bool = True
    """When no grasp reached the RM threshold during tracking, plan over the grasps anyway (the base
    is fixed in this evaluation, so the planner's IK + collision check decides); False: ``unreachable``."""
    object_settle_steps: int = 200
    """Most env steps after the reset (robot standing in its reset pose) for the object to come to rest
    before the base is chosen: an object spawned in an unstable pose (the upright lemon) falls over in
    ~2 s and rolled away from the detected grasp. Its resting height is then taken again
    (:meth:`PickUpEnv.record_rest_height`)."""
    base_check_candidates: int = 24
    """Standable GORM candidates (nearest first) on which the planner checks the oracle grasp and its
    yaw variants; the base is the nearest with the most plannable variants (0: the nearest, unchecked)."""
    max_placements: int = 2
    """Bases tried per trial: when the planner finds no feasible detected grasp (before any contact),
    the robot is placed at the next base choice (>= 0.1 m away) and perception starts again."""
    success_rule: str = "tcp_distance"
    """The task's success rule giving ``outcome`` (``tcp_distance`` or ``grasped``, see
    ``quadwbg_ms.tasks.pickup.SUCCESS_RULES``); both are recorded (``outcome_<rule>``)."""


def _pose_from_raw(raw: torch.Tensor) -> torch.Tensor:
    """ManiSkill raw pose (N, 7: p, wxyz) -> (N, 4, 4)."""
    from quadwbg_ms.reach.so3 import make_pose, quaternion_to_matrix

    raw = raw.to(DT)
    return make_pose(quaternion_to_matrix(raw[:, 3:]), raw[:, :3])


def _support_boxes(u, height_m: float):
    from quadwbg_ms.reach.supports import SupportBoxes
    from quadwbg_ms.tasks.pickup import SUPPORT_FOOTPRINTS_M

    if height_m <= 0:
        return None
    depth, width = SUPPORT_FOOTPRINTS_M[height_m]
    pose = _pose_from_raw(u.supports[height_m].pose.raw_pose.cpu())[:, None]
    half = torch.tensor([[[depth / 2, width / 2, height_m / 2]]], dtype=DT)
    return SupportBoxes(pose, half, torch.ones(1, 1, dtype=torch.bool))


def _step(u, legs: torch.Tensor, arm: torch.Tensor, fingers: float) -> None:
    """One env step without rendering observations."""
    from quadwbg_ms.tasks.base import step_without_obs

    step_without_obs(u, torch.cat([legs.float().reshape(-1), arm.float().reshape(-1), torch.tensor([float(fingers)])]))


def _standable(height_m: torch.Tensor, pitch_rad: torch.Tensor, margin_rad: float = 0.02) -> torch.Tensor:
    """Body heights / pitches inside the leg workspace (:func:`quadwbg_ms.control.commands.pitch_limit_rad`
    plus ``margin_rad``). Shape: (K,), (K,) -> (K,) bool."""
    from quadwbg_ms.control.commands import pitch_limit_rad
    from quadwbg_ms.robot import spec

    lo, hi = spec.BODY_HEIGHT_RANGE_M
    return (pitch_rad.abs() <= pitch_limit_rad(height_m.float()).to(pitch_rad) + margin_rad) & \
        (height_m >= lo) & (height_m <= hi)


def rank_candidates(grasps_world: torch.Tensor, reach: torch.Tensor, centre: torch.Tensor | None,
                    threshold: float, near_centre_m: float):
    """Candidates re-ordered for the planner: TCP within ``near_centre_m`` of the target's centre
    estimate before farther (the task wants the TCP within 0.1 m of the object's centre while
    lifted), and within each, RM-reachable (``reach >= threshold``) before not; the given (detector)
    order within a near group, closest first within a far group.

    Shape: (K, 4, 4), (K,), (3,) -> ordered poses (K, 4, 4), reachable flags (K,), reachabilities (K,).
    """
    ok = reach >= threshold
    dist = torch.zeros_like(reach) if centre is None else \
        torch.linalg.norm(grasps_world[:, :3, 3] - centre.to(grasps_world), dim=-1)
    near = dist <= near_centre_m
    # groups (near, reachable) first; the far groups by distance to the centre (closest first)
    key = 10.0 * (2 * (~near).long() + (~ok).long()).to(reach) + torch.where(near, 0.0, dist.clamp(max=9.0))
    order = torch.sort(key, stable=True).indices
    return grasps_world[order], ok[order], reach[order]


def oracle_variants(name: str, pose: torch.Tensor) -> torch.Tensor:
    """The oracle TCP pose turned about world z (top-down: 4 hand yaws over 135 deg; side: the approach
    turned +-0.4 rad), the spread of grasps the detector returns around it. Shape: (4, 4) -> (V, 4, 4)."""
    angles = (0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4) if name.startswith("top") else (-0.4, -0.2, 0.0, 0.2, 0.4)
    from quadwbg_ms.reach.so3 import rot_z

    out = pose.expand(len(angles), 4, 4).clone()
    out[:, :3, :3] = rot_z(torch.tensor(angles, dtype=DT)) @ pose[:3, :3]
    return out


def _oracle_targets(centre: torch.Tensor, robot_xyz: torch.Tensor, half_height_m: float):
    """Oracle TCP poses GORM places the base for, tried in turn until one has a feasible base:
    top-down at the object's centre; a horizontal side grasp at the centre, approaching from the
    robot's reset position (tall objects on a support: top-down at the centre puts the fingers in
    the support); top-down 3 cm below the object's top. Yields (name, (4, 4) pose)."""
    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    d = centre[:2] - robot_xyz[:2].to(DT)
    d = d / torch.linalg.norm(d).clamp_min(1e-9)
    side = torch.tensor([[d[0], -d[1], 0.0], [d[1], d[0], 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    top = centre.clone()
    top[2] = centre[2] + max(half_height_m - 0.03, 0.0)
    from quadwbg_ms.reach.so3 import make_pose

    for name, rot, pos in (("top_centre", down, centre), ("side_centre", side, centre), ("top", down, top)):
        yield name, make_pose(rot, pos.to(DT))


class OracleTrialRunner:
    """Everything a trial needs, built once per process (RMs, kinematics, perception)."""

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
        self.planner = GraspPlanner(self.chain)
        self.perception = Perception()
        self.switch_config = SwitchConfig()
        self._executor_cls, self._switch_cls = GraspExecutor, PhaseSwitch

    # ------------------------------------------------------------------ placement
    def _plannable(self, bases: torch.Tensor, grasps: torch.Tensor, supports) -> torch.Tensor:
        """How many of ``grasps`` the planner finds feasible (IK + collision + lift) from each base, arm
        at the ready pose. Shape: (M, 4, 4), (V, 4, 4) -> (M,) long."""
        from quadwbg_ms.control.manipulation import with_floor
        from quadwbg_ms.control.manipulation.planning import arm_ready_qpos
        from quadwbg_ms.reach.supports import SupportBoxes

        m = bases.shape[0]
        if supports is not None:
            supports = SupportBoxes(supports.pose.expand(m, -1, -1, -1), supports.half_extents_m.expand(m, -1, -1),
                                    supports.valid.expand(m, -1))
        plan = self.planner.plan(arm_ready_qpos(m), grasps[None].expand(m, -1, -1, -1), bases,
                                 with_floor(supports, m))
        return (plan.candidate_failure == 0).sum(-1)

    def base_choices(self, u, height_m: float, generator: torch.Generator) -> list[dict]:
        """Bases to place the robot at, best first (at most ``max_placements``, >= 0.1 m apart).

        For each oracle target (:func:`_oracle_targets`) GORM samples feasible bases; of those the legs
        can stand in (GORM samples pitch over the full +-0.4 rad at every height; outside the leg
        workspace the body tips over), the ``base_check_candidates`` nearest to the reset pose are
        scored by how many of the target's :func:`oracle_variants` the planner can execute from there;
        the order is most plannable, then nearest. A target whose best base plans at least half of the
        variants is taken; otherwise the next target is tried and the best seen is kept."""
        from quadwbg_ms.reach import GORM

        centre = u.object_centre().cpu().to(DT)
        base_now = _pose_from_raw(u.base_pose.raw_pose.cpu())
        supports = _support_boxes(u, height_m)
        best = None
        for name, target in _oracle_targets(centre[0], base_now[0, :3, 3], float(u.object_half_height_m[0])):
            gorm = GORM.build(target[None], self.rm, supports, generator=generator)
            if int(gorm.num_valid[0]) == 0:
                continue
            world = gorm.candidates_world()[0].to(DT)  # (K, 4, 4)
            dist = gorm.distances(base_now.float())[0].to(DT)
            ok = _standable(world[:, 2, 3], torch.asin((-world[:, 2, 0]).clamp(-1.0, 1.0)))
            ok &= torch.arange(len(dist)) < int(gorm.num_valid[0])
            if not bool(ok.any()):
                continue
            idx = torch.where(ok)[0]
            idx = idx[torch.argsort(dist[idx])]
            m = self.cfg.base_check_candidates
            if m > 0:
                idx = idx[:m]
                variants = oracle_variants(name, target)
                score = self._plannable(world[idx], variants, supports)
                n_var = len(variants)
            else:
                idx, score, n_var = idx[:1], torch.zeros(1, dtype=torch.long), 0
            ranked = torch.sort(-score, stable=True)
            order, score = idx[ranked.indices], ranked.values.neg()
            pool, pool_reachability = world[order], gorm.reachability[0, order]
            picks = []
            for i, sc in zip(order.tolist(), score.tolist()):
                if all(float(torch.linalg.norm(world[i, :3, 3] - world[j, :3, 3])) >= 0.1 for j, _ in picks):
                    picks.append((i, sc))
                if len(picks) >= self.cfg.max_placements:
                    break
            choices = [dict(kind=name, base=world[i][None], plannable=f"{sc}/{n_var}", score=sc / max(n_var, 1),
                            gorm_reachability=float(gorm.reachability[0, i]), pool=pool,
                            pool_reachability=pool_reachability) for i, sc in picks]
            if best is None or choices[0]["score"] > best[0]["score"]:
                best = choices
            if m <= 0 or 2 * picks[0][1] >= n_var:
                break
        if best is None:
            raise NoBasePoseError("GORM found no feasible base pose the legs can stand in")
        return best

    def place_at(self, u, choice: dict) -> dict:
        """Put the robot at a base choice (legs posed in closed form, arm looking at the object) and let
        it settle; returns the settings used."""
        from mani_skill.utils.structs.pose import Pose

        from quadwbg_ms.reach.so3 import invert_pose, matrix_to_quaternion
        from quadwbg_ms.robot import spec
        from quadwbg_ms.robot.legs import leg_qpos

        centre = u.object_centre().cpu().to(DT)
        kind, base = choice["kind"], choice["base"]
        rot = base[0, :3, :3]
        yaw = math.atan2(float(rot[1, 0]), float(rot[0, 0]))
        pitch = math.asin(max(-1.0, min(1.0, float(-rot[2, 0]))))
        height = float(base[0, 2, 3])
        legs = leg_qpos(torch.tensor([height]), torch.tensor([pitch]))[0]
        q_look = self.tracker.converge(torch.as_tensor(spec.ARM_READY_QPOS, dtype=DT)[None],
                                       (invert_pose(base) @ torch.cat([centre, torch.ones(1, 1, dtype=DT)], 1)[
                                           :, :, None])[:, :3, 0], steps=400).qpos
        qpos = u.agent.robot.get_qpos().clone()
        qpos[0, u.agent.joint_indices(spec.LEG_JOINT_NAMES)] = legs
        qpos[0, u.agent.joint_indices(spec.ARM_JOINT_NAMES)] = q_look[0].float()
        qpos[0, u.agent.joint_indices(spec.GRIPPER_JOINT_NAMES)] = spec.GRIPPER.max_opening_m / 2
        u.agent.robot.set_pose(Pose.create_from_pq(base[:, :3, 3].float(), matrix_to_quaternion(rot[None]).float()))
        u.agent.robot.set_qpos(qpos)
        u.agent.robot.set_qvel(torch.zeros_like(qpos))
        u.agent.controller.reset()
        self.legs, self.q_cmd = legs, q_look
        for _ in range(self.cfg.settle_steps):
            _step(u, legs, q_look[0], spec.GRIPPER.max_opening_m / 2)
        return dict(base_height_m=height, base_pitch_rad=pitch, base_yaw_rad=yaw, gorm_target=kind,
                    gorm_reachability=choice["gorm_reachability"], base_plannable=choice["plannable"])

    # ------------------------------------------------------------------ one trial
    def run_trial(self, env, seed: int, height_m: float) -> dict:
        """One trial: base choices, then perception + grasp from each until one got to execution."""
        from quadwbg_ms.control.manipulation import GraspFailure

        t0 = time.perf_counter()
        env.reset(seed=seed)
        u = env.unwrapped
        record = dict(seed=seed, object=u.object_instance[0], height_m=height_m)
        gen = torch.Generator().manual_seed(seed)
        record["object_settle_steps"] = self.settle_object(u)
        try:
            choices = self.base_choices(u, height_m, gen)
        except NoBasePoseError as exc:
            return self._with_rules(dict(record, outcome=GraspFailure.UNREACHABLE.label, reason=str(exc)))
        earlier, tried = [], []
        for i in range(self.cfg.max_placements):
            choice = choices[0] if i == 0 else self._next_base(choices, tried, height_m, u)
            if choice is None:  # no other base: the last attempt is the result
                earlier.pop()
                break
            tried.append(choice["base"][0, :3, 3])
            self._last_candidates = None
            rec = self._attempt(u, dict(record, placement=i + 1, **self.place_at(u, choice)), height_m, t0)
            if rec.get("executed"):
                break
            # nothing touched yet (no grasp, or nothing the planner could solve): the next base
            earlier.append({k: rec.get(k) for k in ("outcome", "gorm_target", "base_plannable", "plan_failure")})
        return self._with_rules(dict(rec, earlier_placements=earlier))

    def _next_base(self, choices: list[dict], tried: list[torch.Tensor], height_m: float, u) -> dict | None:
        """The base for another try: of the checked GORM candidates >= 0.1 m from the bases tried, the one
        from which the planner can execute the most of the grasps detected so far (the object has not
        been touched; in the base-choice order among equals: most plannable oracle variants, nearest);
        without detected grasps (or none plannable), the first of them in the base-choice order."""
        pool, first = choices[0]["pool"], choices[0]
        keep = torch.stack([torch.linalg.norm(pool[:, :3, 3] - t, dim=-1) >= 0.1 for t in tried]).all(0)
        if not bool(keep.any()):
            return None
        idx = torch.where(keep)[0]
        grasps = self._last_candidates
        j, label = int(idx[0]), "next"
        if grasps is not None and len(grasps) > 0:
            grasps = grasps[: self.cfg.max_candidates]
            score = self._plannable(pool[idx], grasps, _support_boxes(u, height_m))
            if int(score.max()) > 0:
                j, label = int(idx[int(score.argmax())]), f"{int(score.max())}/{len(grasps)} detected"
        return dict(kind=first["kind"], base=pool[j][None], plannable=label,
                    gorm_reachability=float(first["pool_reachability"][j]))

    def settle_object(self, u) -> int:
        """Step with the robot standing (reset pose) until the object rests: 10 consecutive steps under
        5 mm/s and 0.05 rad/s, at most ``object_settle_steps``; then its rest height is recorded again.
        Returns the steps taken."""
        from quadwbg_ms.robot import spec

        kf = u.agent.keyframe_qpos("stand")
        legs = kf[u.agent.joint_indices(spec.LEG_JOINT_NAMES).cpu()]
        arm = kf[u.agent.joint_indices(spec.ARM_JOINT_NAMES).cpu()]
        still, steps = 0, 0
        while steps < self.cfg.object_settle_steps and still < 10:
            _step(u, legs, arm, spec.GRIPPER.max_opening_m / 2)
            steps += 1
            slow = float(torch.linalg.norm(u.object.linear_velocity[0])) < 0.005 and \
                float(torch.linalg.norm(u.object.angular_velocity[0])) < 0.05
            still = still + 1 if slow else 0
        u.record_rest_height()
        return steps

    def _with_rules(self, rec: dict) -> dict:
        """``outcome_<rule>`` for both success rules (a trial that never lifted fails both alike) and
        ``outcome`` under ``cfg.success_rule``."""
        from quadwbg_ms.tasks.pickup import SUCCESS_RULES

        for rule in SUCCESS_RULES:
            rec.setdefault(f"outcome_{rule}", rec["outcome"])
        rec["outcome"] = rec[f"outcome_{self.cfg.success_rule}"]
        return rec

    def _attempt(self, u, record: dict, height_m: float, t0: float) -> dict:
        """Perception, switch, plan and grasp from the current placement."""
        from quadwbg_ms.control.manipulation import GraspFailure, with_floor
        from quadwbg_ms.perception import Annotation, PerceptionError
        from quadwbg_ms.perception_io import frame_from_obs, target_mask
        from quadwbg_ms.robot import spec

        actor_id = int(u.object._objs[0].per_scene_id)
        arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
        supports = with_floor(_support_boxes(u, height_m), 1)
        switch = self._switch_cls(1, self.rm, self.switch_config)
        obs = u.get_obs()
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        try:
            frame = frame_from_obs(obs, world_from_base=base[0].numpy())
            self.perception.reset(frame, Annotation.from_mask(target_mask(obs, actor_id, "rgb")))
            self._remember(frame, base)
        except PerceptionError as exc:
            return dict(record, outcome=GraspFailure.NO_GRASP.label, reason=f"{type(exc).__name__}: {exc}")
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
        if candidates is None:
            return dict(record, outcome=GraspFailure.NO_GRASP.label, seconds=time.perf_counter() - t0)
        if switched_by is None:
            if not self.cfg.plan_without_switch:
                return dict(record, outcome=GraspFailure.UNREACHABLE.label, seconds=time.perf_counter() - t0)
            # the base is fixed here: the RM said no, the planner's IK + collision check has the last word
            candidates, _, _ = self._rank(pool, base, centre)
            switched_by = "planner"
        record["switched_by"] = switched_by
        self._last_candidates = candidates
        if centre is not None:
            record["grasp_to_centre_m"] = [round(float(d), 4) for d in
                                           torch.linalg.norm(candidates[:, :3, 3] - centre, dim=-1)[:4]]
        return self._grasp(u, record, candidates, base, supports, arm_idx, t0)

    def _remember(self, frame, base: torch.Tensor) -> None:
        """The camera and body poses of the frame the perception just processed."""
        self._frame_T, self._frame_base, self._fresh = frame.T_base_from_cam, base.clone(), True

    def _grasps_world(self):
        """Detected grasps (TCP poses, world; best first), the target centroid (world) and the target's
        box-centre estimate (world: mean x, y; mid-height of the seen points) of the last processed
        frame, or Nones (also when the last perception step failed)."""
        from quadwbg_ms.perception import grasps_to_tcp_poses
        from quadwbg_ms.robot import spec

        out = self.perception.last_output
        if out is None or len(out.object_points) == 0 or not self._fresh:
            return None, None, None
        frame_T, base = self._frame_T, self._frame_base
        world_from_cam = base[0] @ torch.as_tensor(frame_T, dtype=DT)
        cloud = torch.as_tensor(out.object_points, dtype=DT) @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        target_world = cloud.mean(0)
        centre = target_world.clone()
        centre[2] = 0.5 * (cloud[:, 2].min() + cloud[:, 2].max())
        g = out.grasps[: self.cfg.max_candidates]
        if len(g) == 0:
            return None, target_world, centre
        poses = grasps_to_tcp_poses(g, frame_T, g.depths - spec.GRIPPER.fingertip_beyond_tcp_m)
        return base[0] @ torch.as_tensor(poses, dtype=DT), target_world, centre

    def _rank(self, grasps_world: torch.Tensor, base: torch.Tensor, centre: torch.Tensor | None):
        """:func:`rank_candidates` with this runner's RM, threshold and ``near_centre_m``."""
        reach = self.rm.reachability(torch.linalg.inv(base) @ grasps_world).to(DT)
        return rank_candidates(grasps_world, reach, centre, self.switch_config.reachability_threshold,
                               self.cfg.near_centre_m)

    def _look_at(self, u, target_world: torch.Tensor | None) -> None:
        """One look-at step of the arm command on a world point (none: the command stays)."""
        if target_world is not None:
            inv = torch.linalg.inv(_pose_from_raw(u.base_pose.raw_pose.cpu()))
            tgt = (inv[:, :3, :3] @ target_world[None, :, None])[:, :, 0] + inv[:, :3, 3]
            self.q_cmd = self.tracker.step(self.q_cmd, tgt).qpos

    def _send(self, u, arm: torch.Tensor, fingers: float) -> None:
        """One env step of the grasping phase: legs held at the placement, arm and fingers as given."""
        _step(u, self.legs, arm, fingers)

    def _grasp(self, u, record, candidates, base, supports, arm_idx, t0, max_steps: int | None = None) -> dict:
        from quadwbg_ms.control.manipulation import GraspFailure, Stage
        from quadwbg_ms.control.manipulation.planning import offset_along_approach

        # the same grasps backed off along the approach, tried after all of them (a grasp whose fingers
        # touch the support or the floor in the collision model may be feasible a little shallower)
        candidates = torch.cat([candidates] + [offset_along_approach(candidates, -d) for d in self.cfg.back_off_m])
        plan = self.planner.plan(self.q_cmd, candidates[None], base, supports)
        record.update(plan_failure=GraspFailure(int(plan.failure[0])).label,
                      candidate_failures=[GraspFailure(int(f)).label for f in plan.candidate_failure[0]])
        if int(plan.failure[0]) != int(GraspFailure.NONE):
            # planned without an RM switch and nothing feasible: the grasps were out of reach
            label = GraspFailure.UNREACHABLE.label if record.get("switched_by") == "planner" else \
                GraspFailure(int(plan.failure[0])).label
            return dict(record, outcome=label, seconds=time.perf_counter() - t0)
        record["chosen_candidate"] = int(plan.index[0])
        ex = self._executor_cls(self.planner, 1)
        ex.start(torch.ones(1, dtype=torch.bool), candidates[plan.index][None][0], self.q_cmd, plan.q_pre, supports,
                 plan)
        from quadwbg_ms.tasks.pickup import SUCCESS_RULES

        record["executed"] = True
        success, lost_stage, max_gain, steps = {r: False for r in SUCCESS_RULES}, None, 0.0, 0
        for _ in range(self.cfg.max_grasp_steps if max_steps is None else max_steps):
            steps += 1
            base = _pose_from_raw(u.base_pose.raw_pose.cpu())
            q_meas = u.agent.robot.get_qpos()[:, arm_idx].to(DT)
            grasping = u.agent.is_grasping(u.object).cpu()
            if lost_stage is None and bool(ex.held_after_close[0]) and not bool(grasping[0]) \
                    and int(ex.stage[0]) >= int(Stage.LIFT):
                lost_stage = Stage(int(ex.stage[0])).name.lower()  # first step without both pads after the close
            arm, fingers = ex.step(q_meas, base, grasping)
            self._send(u, arm[0], float(fingers[0]))
            info = u.evaluate()
            for r in SUCCESS_RULES:
                success[r] |= bool(info[f"success_{r}"][0])
            max_gain = max(max_gain, float(info["object_height_gain_m"][0]))
            if int(ex.stage[0]) in (int(Stage.DONE), int(Stage.FAILED)):
                break
        info = u.evaluate()
        for r in SUCCESS_RULES:
            outcome = ex.outcome(torch.tensor([success[r]]), info["is_grasped"].cpu(), info["fallen"].cpu())
            record[f"outcome_{r}"] = "success" if success[r] else GraspFailure(int(outcome[0])).label
        return dict(record, outcome=record[f"outcome_{self.cfg.success_rule}"],
                    final_stage=Stage(int(ex.stage[0])).name.lower(), held_after_close=bool(ex.held_after_close[0]),
                    lost_grasp_in=lost_stage, held_at_end=bool(info["is_grasped"][0]), grasp_steps=steps,
                    lift_commanded_m=float(ex.progress[0]),
                    max_lift_m=max_gain, tcp_to_object_m=float(info["tcp_to_object_m"][0]),
                    lift_m=float(info["object_height_gain_m"][0]), seconds=time.perf_counter() - t0)


# ---------------------------------------------------------------------- the evaluation


def validate_pickup_args(trials_per_object: int, categories, heights) -> tuple[str, ...]:
    """Checks a pick-up run's trial count, categories and heights; returns the categories (default: all 7)."""
    from quadwbg_ms.objects import CATEGORIES, names_in_category
    from quadwbg_ms.tasks.pickup import SUPPORT_HEIGHTS_M

    if trials_per_object < 1:
        raise ValueError(f"trials_per_object must be >= 1, got {trials_per_object}")
    categories = tuple(categories or CATEGORIES)
    for c in categories:
        names_in_category(c)
    for h in heights:
        if float(h) not in SUPPORT_HEIGHTS_M:
            raise ValueError(f"unknown height {h!r}; valid: {SUPPORT_HEIGHTS_M}")
    return categories


def run(out_dir, trials_per_object: int, categories=None, heights=(0.0, 0.75), seed: int = 0,
        config: PickupOracleConfig | None = None) -> dict:
    """Run the oracle-base pick-up evaluation and write ``out_dir/pickup_oracle.json``.

    Args:
        out_dir: output folder (``pickup_oracle.json``, ``pickup_oracle_trials.jsonl``).
        trials_per_object: trials per target category and height (instances cycle through the
            category; trial k uses seed ``seed + k``).
        categories: categories to run (default: all 7).
        heights: support heights (0 = floor, 0.75 = table, also 0.3 and 1.0).
        seed: first seed.
        config: further settings.
    """
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401
    from quadwbg_ms.objects import names_in_category

    cfg = config or PickupOracleConfig()
    categories = validate_pickup_args(trials_per_object, categories, heights)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials_path = out / "pickup_oracle_trials.jsonl"
    done = load_finished_trials(trials_path, lambda r: (r["category"], float(r["height_m"]), int(r["trial"])))
    runner = OracleTrialRunner(cfg)
    with trials_path.open("a") as log:
        for category in categories:
            names = names_in_category(category)
            for height in heights:
                todo = [k for k in range(trials_per_object) if (category, float(height), k) not in done]
                for name in names:
                    mine = [k for k in todo if names[k % len(names)] == name]
                    if not mine:
                        continue
                    env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", object_id=name,
                                   support_height=float(height), camera_resolution=cfg.camera_resolution,
                                   robot_mode="legged", control_mode="pd_joint_pos")
                    try:
                        for k in mine:
                            record = dict(runner.run_trial(env, seed + k, float(height)), category=category, trial=k)
                            done[(category, float(height), k)] = record
                            log.write(json.dumps(record) + "\n")
                            log.flush()
                            logger.info("%s h=%.2f trial %d: %s", category, height, k, record["outcome"])
                    finally:
                        env.close()
    return summarise(out, cfg, done, categories, heights, trials_per_object, seed)


REASONS = ("no_grasp", "unreachable", "ik_failure", "collision", "missed", "slipped", "fallen")


def summarise(out: Path, cfg: PickupOracleConfig, done: dict, categories, heights, trials: int, seed: int) -> dict:
    """Per category and height: success rate and failure counts under ``cfg.success_rule`` (``outcome``),
    and the success rate under each task success rule (``outcome_<rule>``; older logs have ``outcome``
    only, the ``tcp_distance`` rule); prints the table, writes the JSON."""
    from quadwbg_ms.tasks.pickup import SUCCESS_RULES

    def rule_outcome(r: dict, rule: str) -> str:
        return r.get(f"outcome_{rule}", r["outcome"] if rule == "tcp_distance" else "unknown")

    per, rows = {}, []
    for category in categories:
        for height in heights:
            recs = [r for (c, h, k), r in done.items() if c == category and h == float(height) and k < trials]
            outcomes = [r["outcome"] for r in recs]
            rate = float(np.mean([o == "success" for o in outcomes])) if recs else 0.0
            fails = {o: outcomes.count(o) for o in REASONS}
            outs = {rule: [rule_outcome(r, rule) for r in recs] for rule in SUCCESS_RULES}
            by_rule = {rule: float(np.mean([o == "success" for o in outs[rule]])) if recs else 0.0
                       for rule in SUCCESS_RULES}
            per.setdefault(category, {})[f"{float(height):.2f}"] = dict(
                trials=len(recs), success_rate=rate, failures=fails,
                success_rate_by_rule=by_rule,
                failures_by_rule={rule: {o: outs[rule].count(o) for o in REASONS} for rule in SUCCESS_RULES})
            rows.append([category, f"{float(height):.2f}", len(recs)] + [f"{100 * by_rule[rule]:.1f}" for rule in
                                                                           SUCCESS_RULES]
                        + [" ".join(f"{k}={v}" for k, v in fails.items() if v) or "-"])
    print_table("pick-up success, oracle base (GORM, planner-checked), perception in the loop, legged, standing",
                ["category", "height_m", "trials"] + [f"success % ({rule})" for rule in SUCCESS_RULES]
                + [f"failures ({cfg.success_rule})"], rows)
    all_recs = [r for (c, h, k), r in done.items() if c in categories and h in map(float, heights) and k < trials]
    doc = dict(result_header("pickup_oracle", seeds=list(range(seed, seed + trials)), trials=trials,
                             settings=dict(asdict(cfg), categories=list(categories), heights=list(heights))),
               per_category=per,
               overall_success_rate=float(np.mean([r["outcome"] == "success" for r in all_recs])) if all_recs else 0.0,
               overall_success_rate_by_rule={
                   rule: float(np.mean([rule_outcome(r, rule) == "success" for r in all_recs])) if all_recs else 0.0
                   for rule in SUCCESS_RULES},
               success_rule=cfg.success_rule,
               base_placement="GORM candidates for an oracle TCP pose at the object's true centre (top-down, else "
                              "side, else top-down at the top), the standable ones nearest the reset pose checked "
                              "by the planner on yaw variants of that pose; most plannable then nearest; a second "
                              "base when the planner finds no feasible detected grasp",
               issue_target=">= 90 % per category at floor and table heights, >= 30 trials per category")
    (out / "pickup_oracle.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
