"""One trial of the planner-driven pick-up (``quadwbg eval pickup --planner gorm|vbc|masked_depth``).

See :mod:`quadwbg_ms.eval.pickup_planner` for the benchmark. The trial loop per high-level step:
perception's latest grasps -> RM switch -> planner policy command (gated by the switch) -> 8 env
steps of look-at control with frames tracked in between. When the switch latches
(``PickupPlannerConfig.grasp_start="rest"``) the body is held still at its measured posture
until it is at rest, then the grasp planner runs from the rest pose over the grasps detected so
far; when it finds nothing feasible, the switch is released (the planner drives on; the switch
is re-tested once the body has moved away from the pose that failed) up to ``max_replans`` times.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.eval.pickup_oracle import DT, OracleTrialRunner, _pose_from_raw, _support_boxes
from quadwbg_ms.eval.pickup_oracle_base import reset_fresh, settle_until_still
from quadwbg_ms.eval.pickup_planner import PickupPlannerConfig, top_down_target
from quadwbg_ms.eval.pickup_reacquire import TargetAnchor

logger = logging.getLogger(__name__)

__all__ = ["PlannerTrialRunner", "mask_ray_point"]


def _posture(base: torch.Tensor) -> torch.Tensor:
    """Measured body height and pitch (positive nose down) of body poses. Shape: (N, 4, 4) -> (N, 2)."""
    return torch.stack([base[:, 2, 3], torch.asin((-base[:, 2, 0]).clamp(-1.0, 1.0))], -1)


def _motion(before: torch.Tensor, after: torch.Tensor) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) from one body pose to another. Shape: (4, 4) each."""
    rel = torch.linalg.inv(before) @ after
    cos = ((rel[0, 0] + rel[1, 1] + rel[2, 2] - 1.0) / 2.0).clamp(-1.0, 1.0)
    return float(rel[:3, 3].norm()), float(torch.arccos(cos))


def mask_ray_point(mask: np.ndarray, depth_m: np.ndarray, K: np.ndarray, beyond_range_m: float) -> np.ndarray:
    """A point for a tracked target without a cloud (a far target whose few pixels got no valid stereo
    depth after erosion), camera frame: the mask centroid's ray at the median valid depth in the mask
    grown by 3 px; with no valid depth there either the target lies beyond the stereo's range, and the
    ray is taken at ``beyond_range_m`` (``StereoConfig.max_depth_m``, 3 m: a target 3.0 m from the body
    is ~3.2 m from the camera, and the body had stood still in front of it).

    Args:
        mask: Tracked target mask. Shape: (H, W).
        depth_m: Stereo depth, 0 or NaN where invalid. Shape: (H, W).
        K: Camera intrinsics. Shape: (3, 3).
        beyond_range_m: Depth along the optical axis used when nothing near the mask has depth.

    Returns:
        The point. Shape: (3,).
    """
    import cv2

    grown = cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    z = depth_m[grown & np.isfinite(depth_m) & (depth_m > 0)]
    vs, us = np.nonzero(mask)
    ray = np.linalg.solve(K, np.array([us.mean(), vs.mean(), 1.0]))  # unit depth along the optical axis
    return ray * (float(np.median(z)) if len(z) else beyond_range_m)


def _rules_over(executed: list[dict]) -> dict:
    """``outcome_<rule>`` of a trial that executed these grasps: ``success`` where any of them succeeded under
    that rule, else the last one's failure (empty: nothing)."""
    from quadwbg_ms.tasks.pickup import SUCCESS_RULES

    if not executed:
        return {}
    return {f"outcome_{r}": "success" if any(e.get(f"outcome_{r}") == "success" for e in executed)
            else executed[-1].get(f"outcome_{r}", executed[-1]["outcome"]) for r in SUCCESS_RULES}


class PlannerTrialRunner(OracleTrialRunner):
    """A trial driven by a shipped planner policy (one process; RMs, kinematics and perception built once)."""

    def __init__(self, cfg: PickupPlannerConfig, planner: str, checkpoints: Path):
        from dataclasses import replace

        from quadwbg_ms.rl.planner_policy import PlannerPolicy

        super().__init__(cfg)
        self.cfg: PickupPlannerConfig = cfg
        self.switch_config = replace(self.switch_config, reachability_threshold=cfg.switch_threshold)
        self.planner_name = planner
        self.policy = PlannerPolicy(checkpoints / f"planner_{planner}")
        self._detect_on = self.perception.config
        self._detect_off = replace(self.perception.config, detect_grasps=False)
        self._command = None
        self._video = None
        self._target_world_pts: np.ndarray | None = None
        self._anchor: TargetAnchor | None = None
        self.reacquisitions = 0

    def _send(self, u, arm: torch.Tensor, fingers: float) -> None:
        """One env step with the held (gated) command, the arm and the fingers."""
        from quadwbg_ms.tasks.base import step_without_obs

        self.steps_sent += 1
        step_without_obs(u, torch.cat([self._command.float().reshape(5), arm.float().reshape(6),
                                       torch.tensor([float(fingers)])]))
        if self._video is not None:
            self._video.step()

    def settle_object(self, u) -> int:
        """The oracle's object settling in the ``base_5d`` mode: the robot stands (nominal command, arm at
        its reset pose) until the object rests (10 steps under 5 mm/s and 0.05 rad/s, at most
        ``object_settle_steps``), then the object's rest height is recorded again (an upright lemon falls
        over). Not counted in the episode's steps, as in the oracle run. Returns the steps taken."""
        from quadwbg_ms.rl.twin import NOMINAL_COMMAND
        from quadwbg_ms.robot import spec
        from quadwbg_ms.tasks.base import step_without_obs

        arm = u.agent.robot.get_qpos()[0, u.agent.joint_indices(spec.ARM_JOINT_NAMES)].cpu().float()
        action = torch.cat([NOMINAL_COMMAND.float().reshape(5), arm, torch.tensor([spec.GRIPPER.max_opening_m / 2])])
        # no minimum wait here (the oracle's min_object_settle_steps): the benchmark was measured without it
        return settle_until_still(u, lambda: step_without_obs(u, action), self.cfg.object_settle_steps)

    # ------------------------------------------------------------------ perception
    def _perceive(self, u, obs, base) -> str:
        """Track the target into the new frame; after a loss, re-acquire it where it stands (at most
        ``max_reacquisitions`` times). Returns what happened (for the trace): ``tracked``, ``no_depth``,
        ``lost: ...``, ``reacquired``, ``reacquire_failed: ...`` or ``not_tracking``."""
        from quadwbg_ms.perception import EmptyCloudError, PerceptionError
        from quadwbg_ms.perception_io import frame_from_obs

        self._last_frame, status = None, "tracked"
        try:
            frame = frame_from_obs(obs, world_from_base=base[0].numpy())
            self._last_frame = frame
            if self._video is not None:
                self._video.set_wrist(frame.rgb)
            if self.perception.initialised:
                self.perception.step(frame)
            elif (self._target_world_pts is not None or self._anchor is not None) \
                    and self.reacquisitions < self.cfg.max_reacquisitions:
                status = "reacquired"
                if self.cfg.reacquire_from == "hull":  # the earlier rule (an ablation): every attempt counts
                    self.reacquisitions += 1
                    self._reacquire_hull(frame, np.linalg.inv(base[0].numpy() @ frame.T_base_from_cam))
                else:
                    self._reacquire(frame, base)
                    self.reacquisitions += 1  # failed attempts (target not in view yet) do not count
            else:
                self._fresh = self._tracked = False
                return "not_tracking"
            self._remember(frame, base)
            if status == "tracked":  # not from a re-acquired mask: it may have caught something else
                self._refresh_anchor(frame, base)
            self._tracked = True
        except EmptyCloudError as exc:  # the mask was tracked, but too little depth on it for grasps
            self._fresh, self._tracked = False, True
            logger.info("no grasps this frame: %s", exc)
            status = "no_depth"
        except PerceptionError as exc:
            self._fresh, self._tracked = False, False
            logger.info("perception step failed: %s", exc)
            status = f"{'reacquire_failed' if status == 'reacquired' else 'lost'}: {exc}"
        return status

    def _refresh_anchor(self, frame, base) -> None:
        """Build the re-acquisition prism (:class:`TargetAnchor`) from this tracked frame's cloud when there
        is none yet or this cloud is nearer than ``reacquire_refresh_ratio`` of the range the prism came
        from (the stereo's depth error grows with the range squared)."""
        c = self.cfg
        out = self.perception.last_output
        if out is None:
            return
        camera = (base[0].numpy() @ frame.T_base_from_cam)[:3, 3]
        sigma = c.reacquire_disparity_px / (float(frame.K_ir[0, 0]) * float(frame.baseline_m))
        if len(out.object_points) < 3:  # a far target without depth on its mask: around its mask's ray
            point = self._mask_centre_world() if self._anchor is None else None
            if point is not None and c.reacquire_without_cloud:
                self._anchor = TargetAnchor.around_point(point.numpy(), c.reacquire_margin_m, camera, sigma)
            return
        range_m = float(np.linalg.norm(np.median(self._target_world_pts, axis=0) - camera))
        if self._anchor is not None and range_m >= c.reacquire_refresh_ratio * self._anchor.range_m:
            return
        self._anchor = TargetAnchor.from_points(self._target_world_pts, c.reacquire_margin_m, camera, sigma)

    def _reacquire(self, frame, base) -> None:
        """Restart the tracker on the lost target: the pixels whose stereo depth falls into the prism
        around its nearest tracked cloud (:class:`TargetAnchor`, :meth:`_refresh_anchor`), above its bottom,
        completed by GrabCut (:meth:`Perception.reacquire_in_region`); without enough of them (no depth on
        the target, e.g. transparent) the convex hull of the last tracked cloud, moved by the robot's known
        motion.

        Raises:
            PerceptionError: the target is not in view (nothing re-acquired).
        """
        from quadwbg_ms.perception import transform_points

        world_from_cam = base[0].numpy() @ frame.T_base_from_cam
        cam_from_world = np.linalg.inv(world_from_cam)
        anchor = self._anchor
        if anchor is not None:
            region = anchor.image_region(frame.K_ir, cam_from_world, frame.ir_left.shape[:2])
            above = self.cfg.reacquire_above_support_m
            mask = self.perception.reacquire_in_region(
                frame, region, lambda pts: anchor.contains(transform_points(world_from_cam, pts), above),
                self.cfg.reacquire_min_px)
            if mask is not None:
                return
        self._reacquire_hull(frame, cam_from_world)

    def _reacquire_hull(self, frame, cam_from_world: np.ndarray) -> None:
        """Re-acquire on the convex hull of the last tracked cloud, moved into this camera frame.

        Raises:
            TargetOutOfViewError: no cloud was tracked yet (only a prism around a mask's ray).
        """
        from quadwbg_ms.perception import TargetOutOfViewError, transform_points

        if self._target_world_pts is None:
            raise TargetOutOfViewError("no target depth in the expected place")
        self.perception.reacquire(frame, transform_points(cam_from_world, self._target_world_pts))

    def _remember(self, frame, base: torch.Tensor) -> None:
        super()._remember(frame, base)
        self._last_frame_K = frame.K_ir
        out = self.perception.last_output
        if out is not None and len(out.object_points):
            from quadwbg_ms.perception import transform_points

            world_from_cam = base[0].numpy() @ frame.T_base_from_cam
            self._target_world_pts = transform_points(world_from_cam, out.object_points)

    def _mask_centre_world(self) -> torch.Tensor | None:
        """Where the tracked mask points when its target cloud is empty (:func:`mask_ray_point` in the
        world frame; None without a fresh tracked mask). Without it the body stood still for the
        whole episode in front of a far, tracked target (no cloud, no centroid, no planner target)."""
        out = self.perception.last_output
        if out is None or not self._fresh or len(out.object_points) or not out.mask.any():
            return None
        p = mask_ray_point(out.mask, out.depth_m, np.asarray(self._last_frame_K, dtype=np.float64),
                           float(self.perception.config.stereo.max_depth_m))
        world_from_cam = self._frame_base[0] @ torch.as_tensor(self._frame_T, dtype=DT)
        return world_from_cam[:3, :3] @ torch.as_tensor(p, dtype=DT) + world_from_cam[:3, 3]

    def _masked_depth(self) -> torch.Tensor:
        """The masked-depth planner's image: the last frame's stereo depth under the tracked mask, the nearest
        depth per cell (:func:`~quadwbg_ms.rl.masked_depth.downsample_masked_depth`, at the image size of the
        checkpoint's config); zeros while the last frame gave no tracked mask with depth (as the twin's image
        of a target out of view). Shape: (1, 1, H, W)."""
        from quadwbg_ms.rl.masked_depth import downsample_masked_depth

        config = self.policy.masked_depth
        out = self.perception.last_output
        if out is None or not self._fresh:
            return torch.zeros(1, 1, config.height, config.width)
        return downsample_masked_depth(np.nan_to_num(out.depth_m), out.mask.astype(bool), config)

    def _search_again(self) -> None:
        """After a failed grasp that may have moved the target: tracking stops and the target is
        re-acquired (:meth:`_perceive`) in a cylinder ``regrasp_search_margin_m`` wider than the target's
        last tracked cloud; the grasps detected before are forgotten."""
        self.perception.lose_target()
        self._fresh = False
        self._forget_grasps()
        if self._target_world_pts is not None:  # range 0: kept until the target is re-acquired in it
            anchor = TargetAnchor.from_points(self._target_world_pts, self.cfg.regrasp_search_margin_m)
            self._anchor = None if anchor is None else replace(anchor, range_m=0.0)

    def _look_at(self, u, target_world: torch.Tensor | None) -> None:
        """One look-at step on a world point, with the body's own motion fed forward: the point's
        velocity relative to the body is the change of its body-frame position over the last control
        step at the same world point (odometry; see :meth:`LookAtTracker.step`)."""
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        prev, self._look_base = self._look_base, base
        if target_world is None:
            return

        def in_body(pose):
            inv = torch.linalg.inv(pose)
            return (inv[:, :3, :3] @ target_world[None, :, None])[:, :, 0] + inv[:, :3, 3]

        tgt = in_body(base)
        vel = None
        if self.cfg.look_at_feedforward and prev is not None:
            vel = (tgt - in_body(prev)) / self.tracker.config.control_dt_s
        self.q_cmd = self.tracker.step(self.q_cmd, tgt, vel).qpos

    def _trace_frame(self, u, obs, base, status: str, step: int, sub: int, target_centre) -> None:
        """Diagnosis only: one trace entry of the frame just perceived (:mod:`~quadwbg_ms.eval.pickup_trace`)."""
        from quadwbg_ms.eval.pickup_trace import trace_entry, write_trace_frame
        from quadwbg_ms.perception_io import target_mask

        frame = self._last_frame
        if frame is None:
            return
        true = target_mask(obs, self._actor_id, "depth")
        tracked = status in ("tracked", "reacquired", "no_depth")  # the tracker holds this frame's mask
        mask = self.perception.tracker.mask if tracked else None
        world_from_cam = base[0].numpy() @ frame.T_base_from_cam
        centre = u.object_centre().cpu()[0].numpy().astype(np.float64)
        tc = None if target_centre is None else target_centre.numpy()
        self._trace.append(trace_entry(frame, true, mask, world_from_cam, centre, tc, status, step, sub,
                                       self._command.reshape(-1), base[0, :3, 3]))
        if self.cfg.trace_frames_dir:
            write_trace_frame(self._trace_dir / f"{step:03d}_{sub}.png", frame, true, mask,
                              target_mask(obs, self._actor_id, "rgb"), f"{step}.{sub} {status}")

    # ------------------------------------------------------------------ one trial
    def run_trial(self, env, seed: int, height_m: float, video: Path | None = None) -> dict:
        """One episode; with ``video`` (an MP4 path; the env needs ``render_mode="rgb_array"``) it is recorded."""
        from quadwbg_ms.eval.video import EpisodeVideo

        self._video = EpisodeVideo(env, video) if video is not None else None
        path = None
        try:
            record = self._run_trial(env, seed, height_m)
        finally:
            if self._video is not None:
                path, self._video = self._video.close(), None
        if video is not None and path is not None:
            record["video"] = str(path)
        return self._with_rules(record)

    def _start(self, env, seed: int, height_m: float):
        """Reset, object settling, the camera on the object and the first (annotated) frame.
        Returns the env, the record and the body pose; raises PerceptionError when the first frame fails."""
        from quadwbg_ms.perception import Annotation
        from quadwbg_ms.perception_io import frame_from_obs, target_mask
        from quadwbg_ms.reach.so3 import invert_pose
        from quadwbg_ms.rl.twin import NOMINAL_COMMAND
        from quadwbg_ms.robot import spec

        c = self.cfg
        reset_fresh(env, seed)
        u = env.unwrapped
        record = dict(seed=seed, object=u.object_instance[0], height_m=height_m, planner=self.planner_name)
        record["object_settle_steps"] = self.settle_object(u) if c.settle_object else 0
        arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
        self._actor_id = int(u.object._objs[0].per_scene_id)
        self._trace_dir = Path(c.trace_frames_dir or ".") / (
            f"{self.planner_name}_{record['object']}_h{height_m:.2f}_s{seed}")
        # the camera starts on the object (the operator's annotation view)
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        centre = u.object_centre().cpu().to(DT)
        centre_body = (invert_pose(base) @ torch.cat([centre, torch.ones(1, 1, dtype=DT)], 1)[:, :, None])[:, :3, 0]
        self.q_cmd = self.tracker.converge(torch.as_tensor(spec.ARM_READY_QPOS, dtype=DT)[None], centre_body,
                                           steps=400).qpos
        qpos = u.agent.robot.get_qpos().clone()
        qpos[0, arm_idx] = self.q_cmd[0].float()
        u.agent.robot.set_qpos(qpos)
        self._command = NOMINAL_COMMAND.clone()
        for _ in range(c.settle_steps):
            self._send(u, self.q_cmd[0], spec.GRIPPER.max_opening_m / 2)
        obs = u.get_obs()
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        self.perception.config = self._detect_off
        frame = frame_from_obs(obs, world_from_base=base[0].numpy())
        self.perception.reset(frame, Annotation.from_mask(target_mask(obs, self._actor_id, "rgb")))
        self._remember(frame, base)
        self._refresh_anchor(frame, base)
        if self._video is not None:
            self._video.set_wrist(frame.rgb)
        return u, record, base

    def _run_trial(self, env, seed: int, height_m: float) -> dict:
        self._target_world_pts, self._anchor, self.reacquisitions, self._tracked = None, None, 0, True
        self._trace, self._last_frame, self._look_base = [], None, None
        self._forget_grasps()
        from quadwbg_ms.control.manipulation import ExecutorConfig, GraspFailure, with_floor
        from quadwbg_ms.perception import PerceptionError
        from quadwbg_ms.reach.so3 import invert_pose
        from quadwbg_ms.rl.planner_obs import planner_observation
        from quadwbg_ms.rl.twin import NOMINAL_COMMAND, action_from_command, command_from_action
        from quadwbg_ms.robot import spec

        c = self.cfg
        t0 = time.perf_counter()
        try:
            u, record, base = self._start(env, seed, height_m)
        except PerceptionError as exc:
            u = env.unwrapped
            return dict(seed=seed, object=u.object_instance[0], height_m=height_m, planner=self.planner_name,
                        outcome="lost_target", reason=f"{type(exc).__name__}: {exc}")
        arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
        joint_idx = u.agent.joint_indices(list(spec.LEG_JOINT_NAMES) + list(spec.ARM_JOINT_NAMES))
        open_m = spec.GRIPPER.max_opening_m / 2
        ready_arm = torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32)
        env_steps, budget = c.settle_steps, c.high_level_steps * 8 + c.settle_steps
        supports = with_floor(_support_boxes(u, height_m), 1)
        switch = self._switch_cls(1, self.rm, self.switch_config)
        last_action = action_from_command(NOMINAL_COMMAND)[None]
        target, target_centre, box_centre, candidates, pool = None, None, None, None, None
        detected_steps, lost, steps_run, settling = 0, 0, 0, -1
        failed_at, attempts, step_base, result, executed = None, [], base, None, []
        while steps_run < c.high_level_steps:
            steps_run += 1
            grasps_world, centre_world, box_now = self._grasps_world()
            if centre_world is None and target_centre is None:
                centre_world = self._mask_centre_world()
            lost = 0 if self._tracked else lost + 1  # a tracked mask without depth on it is not lost
            if lost >= c.lost_after_frames:
                break
            target_centre = centre_world if centre_world is not None else target_centre
            box_centre = box_now if box_now is not None else box_centre
            if grasps_world is not None:
                detected_steps += 1
                # this detection first, then the earlier ones (the object stays put until touched)
                pool = grasps_world if pool is None else torch.cat([grasps_world, pool])[: c.max_pool]
                body = invert_pose(base) @ grasps_world
                reach = self.rm.reachability(body).to(DT)
                best = int(reach.argmax())
                target = grasps_world[best]
                record["reachability"] = float(reach[best])
                armed = failed_at is None or max(a / b for a, b in zip(_motion(failed_at, base[0]), (
                    c.rearm_move_m, c.rearm_turn_rad))) >= 1.0
                if settling < 0 and armed and bool(switch.update(body[best:best + 1])[0]):
                    if c.grasp_start == "switch":  # the earlier rule: plan at once, from the moving body
                        candidates, _, _ = self._rank(grasps_world, base, box_now)
                        break
                    settling = 0
                    record.setdefault("switch_steps", []).append(steps_run)
            elif detected_steps == 0 and target_centre is not None:
                target = top_down_target(target_centre, base[0])  # until the first grasp is detected
            if settling >= 0:
                moved, turned = _motion(step_base[0], base[0])
                at_rest = moved / 0.16 <= c.rest_speed_m_s and turned / 0.16 <= c.rest_rate_rad_s  # one step: 0.16 s
                if settling > 0 and ((at_rest and grasps_world is not None) or settling >= c.max_settle_steps):
                    candidates, _, _ = self._rank(pool, base, box_centre)
                    sent = self.steps_sent
                    attempt = self._grasp(u, dict(record, rest_steps=settling, at_rest=at_rest), candidates, base,
                                          supports, arm_idx, t0, max_steps=max(budget - env_steps, 0))
                    attempts.append({k: attempt.get(k) for k in ("plan_failure", "rest_steps", "at_rest", "outcome")}
                                    | dict(step=steps_run, executed=bool(attempt.get("executed")),
                                           base=[round(float(x), 3) for x in base[0, :3, 3]]))
                    if attempt.get("executed"):
                        executed.append(attempt)
                        if attempt["outcome"] == "success" or attempt["outcome"] not in c.regrasp_after \
                                or len(executed) > c.max_regrasps or env_steps + self.steps_sent - sent >= budget:
                            result = attempt
                            break
                        # a failed grasp: the arm goes back, the target is searched again around where it
                        # was last seen, the switch is released and the planner drives on
                        self._arm_back(u, u.agent.robot.get_qpos()[0, arm_idx].to(DT), ExecutorConfig())
                        used = self.steps_sent - sent
                        env_steps, steps_run = env_steps + used, steps_run + math.ceil(used / 8)
                        self._search_again()
                        pool, failed_at = None, None
                        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
                    elif sum(not a["executed"] for a in attempts) > c.max_replans:
                        result = attempt
                        break
                    else:  # nothing plannable from here: the planner drives on, re-tested away from this pose
                        failed_at = base[0].clone()
                    switch.reset()
                    settling = -1
                else:
                    settling += 1
            step_base = base
            if target is None:  # nothing tracked yet: stand still
                self._command = switch.gate_command(NOMINAL_COMMAND[None])[0]
            else:
                joints = u.agent.robot.get_qpos().cpu()[:, joint_idx].float()
                depth = None
                if self.policy.obs == "pose":  # the shipped pose planners were trained with the arm at the ready pose
                    joints[:, 12:] = ready_arm
                else:  # the masked-depth planner, with the look-at arm's joints (as on the twin)
                    depth = self._masked_depth()
                action = self.policy(planner_observation(base.float(), target[None].float(), joints, last_action),
                                     depth)
                action = action.detach().clamp(-1.0, 1.0)
                posture = _posture(base) if c.hold_measured_posture else None
                self._command = switch.gate_command(command_from_action(action), posture)[0]
                last_action = action
            every = 8 // c.frames_per_high_level_step
            for j in range(8):
                self._look_at(u, target_centre)
                self._send(u, self.q_cmd[0], open_m)
                if (j + 1) % every == 0:  # a frame: tracked every time, grasps on the step's last one when near
                    obs = u.get_obs()
                    base = _pose_from_raw(u.base_pose.raw_pose.cpu())
                    near = target_centre is not None and float(
                        (target_centre - base[0, :3, 3]).norm()) < c.detect_within_m + 0.6  # camera ~0.6 m ahead
                    self.perception.config = self._detect_on if near and j == 7 else self._detect_off
                    status = self._perceive(u, obs, base)
                    if c.trace:
                        self._trace_frame(u, obs, base, status, steps_run, j, target_centre)
                    if self._fresh and j < 7:
                        _, centre_now, _ = self._grasps_world()
                        target_centre = centre_now if centre_now is not None else target_centre
            env_steps += 8
        record.update(high_level_steps=steps_run, detected_steps=detected_steps, reacquisitions=self.reacquisitions,
                      final_distance_m=float((u.object_centre().cpu()[0].to(DT) - base[0, :3, 3]).norm()),
                      plan_attempts=attempts, grasps_executed=len(executed))
        if c.trace:
            record["trace"] = self._trace
        self.perception.config = self._detect_on
        if executed and not (result or {}).get("executed"):  # a failed grasp, then none other in the steps left
            result = executed[-1]
        if result is not None:  # the grasp ran (or the last plan failed) from a rest pose
            result = dict(result, **_rules_over(executed))
            return dict(result, **{k: v for k, v in record.items() if k not in result or k == "reachability"})
        if lost >= c.lost_after_frames:
            return dict(record, outcome="lost_target", seconds=time.perf_counter() - t0)
        if attempts:  # the episode ended with nothing plannable from where the body stopped
            return dict(record, outcome=attempts[-1]["plan_failure"], seconds=time.perf_counter() - t0)
        if candidates is None:
            outcome = GraspFailure.NO_GRASP.label if detected_steps == 0 else GraspFailure.UNREACHABLE.label
            return dict(record, outcome=outcome, seconds=time.perf_counter() - t0)
        self._command = switch.gate_command(self._command[None], _posture(base) if c.hold_measured_posture else None)[0]
        return self._grasp(u, record, candidates, base, supports, arm_idx, t0,
                           max_steps=max(budget - env_steps, 0))
