"""``quadwbg eval pickup --planner gorm|vbc``: the paper's mobile pick-up, perception in the loop.

Per trial (``QuadWBG-PickUp-v1``, ``base_5d`` mode: the body follows the 5D command through the
lag/noise fitted to the model-based legged controller, see ``quadwbg_ms.control.base5d_fitted``):

1. reset with the trial's seed: robot and object at random poses, 1.5-3 m apart;
2. the arm is posed looking at the object (the stand-in for the operator pointing the camera at
   it) and the first frame is annotated with the ground-truth mask (the paper's one human
   annotation); from then on only the wrist renders are used: IR-stereo depth, tracked mask,
   detected grasps;
3. every high-level step (8 env steps, 6.25 Hz): the planner policy reads the 38-D observation
   with the **detected** grasp as target (best grasp; before the first grasp, a top-down pose at
   the tracked target's centroid), outputs the 5D command; the arm's look-at controller keeps the
   camera on the target centroid; a new frame is rendered and tracked, and grasps are detected
   once the target is within ``detect_within_m`` of the camera; the look-at feeds the body's own
   (odometry) motion forward; a target the tracker loses is re-acquired where it stands: the
   pixels whose stereo depth falls into a cylinder around the first frame's target cloud, completed
   by GrabCut (the last tracked cloud's hull, moved by the robot's known motion, when there is no
   depth on it). The observation's arm joints are
   the ready pose's: the shipped planners were trained (on the twin) with the arm held there, and
   the look-at arm poses are outside what they saw (measured: the GORM planner walks away).
   Frames are rendered and tracked ``frames_per_high_level_step`` times per step;
4. the RM switch (:class:`~quadwbg_ms.control.manipulation.PhaseSwitch`) on the most reachable
   detected grasp; when it latches, the command's velocities are zeroed (posture held) and the
   grasping phase of the oracle evaluation runs (plan over the detected grasps, pre-grasp ->
   grasp -> close -> lift) in the env steps left;
5. success = the task's success within 150 high-level steps (1,200 env steps) in all.

Planners: ``gorm`` (GORM reward, the paper's method) and ``vbc`` (VBC's approach/assistant
rewards: the paper's "w/o GORM" baseline), the shipped checkpoints
``assets/checkpoints/planner_<name>``. VBC's end-to-end visuomotor baseline is not reproduced.
Trials append to ``DIR/pickup_trials.jsonl`` (keyed by planner, category, height, trial); a
rerun with the same ``DIR`` skips finished ones.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from quadwbg_ms.eval.pickup_oracle import (
    DT,
    OracleTrialRunner,
    PickupOracleConfig,
    _pose_from_raw,
    _support_boxes,
    validate_pickup_args,
)
from quadwbg_ms.eval.report import load_finished_trials, print_table, result_header
from quadwbg_ms.eval.shards import map_jobs

logger = logging.getLogger(__name__)

PLANNERS = ("gorm", "vbc")
REASONS = ("no_grasp", "unreachable", "ik_failure", "collision", "missed", "slipped", "fallen", "lost_target")


@dataclass
class PickupPlannerConfig(PickupOracleConfig):
    """Settings of the planner-driven pick-up evaluation (the oracle's, plus the episode)."""

    high_level_steps: int = 150
    """Episode length in high-level steps (8 env steps each), the paper's 150."""
    detect_within_m: float = 1.6
    """Run the grasp detector once the tracked target is this close to the camera (m)."""
    frames_per_high_level_step: int = 2
    """Wrist frames rendered and tracked per high-level step (1, 2, 4 or 8; the tracker needs small
    motion between frames: at 1 (6.25 Hz) the first fast posture change loses the target)."""
    lost_after_frames: int = 15
    """High-level steps in a row with an empty tracked mask before the trial ends as ``lost_target``."""
    max_reacquisitions: int = 10
    """Times per trial the lost target may be re-acquired at its expected place (0: a loss is final);
    attempts that find nothing (the target not in view) do not count."""
    look_at_feedforward: bool = True
    """Feed the body's own motion forward into the look-at controller (False: feedback only)."""
    reacquire_from: str = "cylinder"
    """Where a lost target is searched: ``cylinder`` (around the first frame's cloud, see
    ``PlannerTrialRunner._reacquire``) or ``hull`` (the last tracked cloud's projected hull, every
    attempt counted: the rule before, kept as an ablation)."""
    reacquire_margin_m: float = 0.03
    """Margin of the cylinder around the first frame's target cloud in which a lost target is searched (m)."""
    reacquire_above_support_m: float = 0.015
    """Re-acquired pixels lie this far above the lowest point of that cloud (drops the support) (m)."""
    reacquire_min_px: int = 8
    """Fewest in-cylinder pixels for a re-acquisition from depth (fewer: the last cloud's hull)."""
    video_trials: int = 1
    """Trials (per planner and category, first height only) recorded to ``DIR/videos/*.mp4``."""
    trace: bool = False
    """Diagnosis: log every perceived frame in the trial record (``record["trace"]``: tracker state,
    mask area, lost reason, the true object's pixels and IoU, camera-to-object distance, look-at
    errors). The ground truth is read for this log only, never fed to the perception."""
    trace_frames_dir: str | None = None
    """Diagnosis: with ``trace``, write each perceived frame (RGB in the depth view, tracked mask
    green, true mask red) to ``DIR/<planner>_<object>_h<height>_s<seed>/``."""


def top_down_target(centre_world: torch.Tensor, base_world: torch.Tensor) -> torch.Tensor:
    """A top-down TCP pose at a point, jaw axis across the line from the body (world). Shape: (4, 4)."""
    x = torch.tensor([0.0, 0.0, -1.0], dtype=DT)
    d = centre_world[:2].to(DT) - base_world[:2, 3].to(DT)
    d = d / d.norm().clamp_min(1e-9)
    y = torch.tensor([-float(d[1]), float(d[0]), 0.0], dtype=DT)
    pose = torch.eye(4, dtype=DT)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, torch.linalg.cross(x, y)
    pose[:3, 3] = centre_world.to(DT)
    return pose


class PlannerTrialRunner(OracleTrialRunner):
    """A trial driven by a shipped planner policy (one process; RMs, kinematics and perception built once)."""

    def __init__(self, cfg: PickupPlannerConfig, planner: str, checkpoints: Path):
        from dataclasses import replace

        from quadwbg_ms.rl.train_planner import load_policy

        super().__init__(cfg)
        self.cfg: PickupPlannerConfig = cfg
        self.planner_name = planner
        self.policy = load_policy(checkpoints / f"planner_{planner}")
        self._detect_on = self.perception.config
        self._detect_off = replace(self.perception.config, detect_grasps=False)
        self._command = None
        self._video = None
        self._target_world_pts: np.ndarray | None = None
        self.reacquisitions = 0

    def _send(self, u, arm: torch.Tensor, fingers: float) -> None:
        """One env step with the held (gated) command, the arm and the fingers."""
        from quadwbg_ms.tasks.base import step_without_obs

        step_without_obs(u, torch.cat([self._command.float().reshape(5), arm.float().reshape(6),
                                       torch.tensor([float(fingers)])]))
        if self._video is not None:
            self._video.step()

    def _perceive(self, u, obs, base) -> str:
        """Track the target into the new frame; after a loss, re-acquire it where the last tracked cloud
        is expected (moved by the known body and arm motion; at most ``max_reacquisitions`` times).

        Returns what happened (for the trace): ``tracked``, ``no_depth``, ``lost: ...``,
        ``reacquired``, ``reacquire_failed: ...`` or ``not_tracking``."""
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
            elif self._target_world_pts is not None and self.reacquisitions < self.cfg.max_reacquisitions:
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

    def _reacquire(self, frame, base) -> None:
        """Restart the tracker on the lost target. The target stands still until it is grasped, so its
        place in the world is known from the first (annotated) frame's cloud: a vertical cylinder
        around it (``_anchor``). The pixels whose stereo depth back-projects into that cylinder, above
        its bottom (the support), are the new annotation; without enough of them (no depth on the
        target, e.g. transparent) the convex hull of the last tracked cloud, moved by the robot's known
        motion, is used (:meth:`Perception.reacquire`).

        Raises:
            PerceptionError: the target is not in view (nothing re-acquired).
        """
        import cv2

        from quadwbg_ms.perception import (
            Annotation,
            PerceptionError,
            TargetOutOfViewError,
            backproject_depth,
            transform_points,
        )

        c = self.cfg
        world_from_cam = base[0].numpy() @ frame.T_base_from_cam
        cam_from_world = np.linalg.inv(world_from_cam)
        if self._anchor is None:
            self._reacquire_hull(frame, cam_from_world)
            return
        centre, radius, z_lo, z_hi = self._anchor
        h, w = frame.ir_left.shape[:2]
        # the cylinder's image region: project its rim
        ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        rim = np.stack(np.broadcast_arrays(centre[0] + radius * np.cos(ang)[:, None],
                                           centre[1] + radius * np.sin(ang)[:, None],
                                           np.array([[z_lo, z_hi]])), -1).reshape(-1, 3)
        rim_cam = transform_points(cam_from_world, rim)
        region = np.zeros((h, w), np.uint8)
        if (rim_cam[:, 2] > 0.05).all():
            uv = (frame.K_ir @ (rim_cam / rim_cam[:, 2:3]).T).T[:, :2]
            cv2.fillConvexPoly(region, cv2.convexHull(np.round(np.clip(uv, -w, 2 * w)).astype(np.int32)), 1)
        region = region.astype(bool)
        if not region.any():  # before the stereo match: failed attempts repeat every frame
            raise TargetOutOfViewError("the expected target is out of view")
        depth = self.perception.stereo.compute(frame.ir_left, frame.ir_right, frame.K_ir, frame.baseline_m).depth_m
        valid = region & np.isfinite(depth) & (depth > 0)
        vs, us = np.nonzero(valid)
        world = transform_points(world_from_cam, backproject_depth(depth, frame.K_ir, valid))
        inside = ((np.linalg.norm(world[:, :2] - centre[:2], axis=1) <= radius)
                  & (world[:, 2] >= z_lo + c.reacquire_above_support_m) & (world[:, 2] <= z_hi))
        mask = np.zeros((h, w), bool)
        mask[vs[inside], us[inside]] = True
        mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
        if int(mask.sum()) >= c.reacquire_min_px:
            # the in-cylinder pixels miss the target's depth holes and its bottom: GrabCut in their box
            # grown by half its size completes the mask, kept when it stays within the cylinder's image
            # region and keeps most of the in-cylinder pixels (else the in-cylinder pixels themselves)
            vs, us = np.nonzero(mask)
            pu, pv = max(2, (us.max() - us.min()) // 2), max(2, (vs.max() - vs.min()) // 2)
            box = (max(us.min() - pu, 0), max(vs.min() - pv, 0), min(us.max() + pu, w - 1),
                   min(vs.max() + pv, h - 1))
            config, self.perception.config = self.perception.config, self._detect_off  # masks only here
            try:
                grown, _ = self.perception.reset(frame, Annotation.from_box(box, view="depth"))
                grown = grown.astype(bool)
                ok = ((grown & ~region).sum() <= 0.2 * grown.sum()
                      and (grown & mask).sum() >= 0.7 * mask.sum())
            except PerceptionError:
                ok = False
            try:
                if not ok:
                    self.perception.reset(frame, Annotation.from_mask(mask, view="depth"))
            finally:
                self.perception.config = config
            return
        self._reacquire_hull(frame, cam_from_world)

    def _reacquire_hull(self, frame, cam_from_world: np.ndarray) -> None:
        """Re-acquire on the convex hull of the last tracked cloud, moved into this camera frame."""
        from quadwbg_ms.perception import transform_points

        self.perception.reacquire(frame, transform_points(cam_from_world, self._target_world_pts))

    def _set_anchor(self, frame, base) -> None:
        """The target's place in the world from the first frame's tracked cloud (see :meth:`_reacquire`)."""
        pts = self._target_world_pts
        if pts is None or len(pts) < 3:
            self._anchor = None
            return
        centre = np.median(pts, axis=0)
        spread = float(np.percentile(np.linalg.norm(pts[:, :2] - centre[:2], axis=1), 95))
        radius = float(np.clip(spread, 0.03, 0.15)) + self.cfg.reacquire_margin_m
        z_lo, z_hi = np.percentile(pts[:, 2], [2, 98])
        self._anchor = (centre, radius, float(z_lo) - 0.01, float(z_hi) + self.cfg.reacquire_margin_m)

    def _trace_frame(self, u, obs, base, status: str, step: int, sub: int, target_centre) -> None:
        """Diagnosis only: one trace entry of the frame just perceived (ground truth read here, not
        given to the perception); with ``trace_frames_dir`` the frame is written as a PNG."""
        from quadwbg_ms.perception import mask_iou
        from quadwbg_ms.perception_io import target_mask

        frame = self._last_frame
        if frame is None:
            return
        true = target_mask(obs, self._actor_id, "depth")
        tracked = status in ("tracked", "reacquired", "no_depth")  # the tracker holds this frame's mask
        mask = self.perception.tracker.mask if tracked else None
        mask = np.zeros_like(true) if mask is None else mask.astype(bool)
        world_from_cam = base[0].numpy() @ frame.T_base_from_cam
        centre = u.object_centre().cpu()[0].numpy().astype(np.float64)
        rel = np.linalg.inv(world_from_cam) @ np.append(centre, 1.0)
        axis = world_from_cam[:3, 2]

        def angle_to(point) -> float:
            d = np.asarray(point, dtype=np.float64) - world_from_cam[:3, 3]
            return float(np.arccos(np.clip(axis @ d / max(np.linalg.norm(d), 1e-9), -1.0, 1.0)))

        h, w = true.shape
        uv = (frame.K_ir @ (rel[:3] / max(rel[2], 1e-6)))[:2] if rel[2] > 0 else np.array([-1.0, -1.0])
        entry = dict(step=step, sub=sub, status=status, mask_px=int(mask.sum()), true_px=int(true.sum()),
                     iou=round(float(mask_iou(mask, true)), 3) if true.any() or mask.any() else 0.0,
                     centre_in_image=bool(rel[2] > 0 and 0 <= uv[0] < w and 0 <= uv[1] < h),
                     centre_uv=[round(float(x), 1) for x in uv],
                     cam_to_object_m=round(float(np.linalg.norm(rel[:3])), 3),
                     look_err_true_rad=round(angle_to(centre), 3),
                     command=[round(float(x), 3) for x in self._command.reshape(-1)],
                     base_xyz=[round(float(x), 3) for x in base[0, :3, 3]])
        if target_centre is not None:
            entry["look_err_cmd_rad"] = round(angle_to(target_centre.numpy()), 3)
            entry["target_err_m"] = round(float(np.linalg.norm(target_centre.numpy() - centre)), 3)
        if tracked and mask.any() and true.any():
            vs, us = np.nonzero(mask)
            vt, ut = np.nonzero(true)
            entry["mask_centroid_err_px"] = round(float(np.hypot(us.mean() - ut.mean(), vs.mean() - vt.mean())), 1)
            entry["mask_outside_true_px"] = int((mask & ~true).sum())
        self._trace.append(entry)
        if self.cfg.trace_frames_dir:
            import cv2

            def tint(img, m, colour):
                img[m] = (0.5 * img[m] + colour).astype(np.uint8)
                return img

            # left: IR-left, true mask blue, tracked mask green; right: the raw RGB, its own true mask blue
            ir = tint(tint(np.repeat(frame.ir_left[..., None], 3, -1), true, [0, 0, 127]), mask, [0, 127, 0])
            raw = tint(frame.rgb.copy(), target_mask(obs, self._actor_id, "rgb"), [0, 0, 127])
            rgb = np.hstack([ir, cv2.resize(raw, ir.shape[1::-1])])
            cv2.putText(rgb, f"{step}.{sub} {status[:60]}", (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (255, 255, 255), 1)
            self._trace_dir.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(self._trace_dir / f"{step:03d}_{sub}.png"), rgb[..., ::-1])

    def _remember(self, frame, base: torch.Tensor) -> None:
        super()._remember(frame, base)
        out = self.perception.last_output
        if out is not None and len(out.object_points):
            from quadwbg_ms.perception import transform_points

            world_from_cam = base[0].numpy() @ frame.T_base_from_cam
            self._target_world_pts = transform_points(world_from_cam, out.object_points)

    def run_trial(self, env, seed: int, height_m: float, video: Path | None = None) -> dict:
        """One episode; with ``video`` (an MP4 path; the env needs ``render_mode="rgb_array"``) it is recorded."""
        from quadwbg_ms.eval.video import EpisodeVideo

        self._video = EpisodeVideo(env, video) if video is not None else None
        try:
            record = self._run_trial(env, seed, height_m)
        finally:
            if self._video is not None:
                path, self._video = self._video.close(), None
        if video is not None and path is not None:
            record["video"] = str(path)
        return record

    def _run_trial(self, env, seed: int, height_m: float) -> dict:
        self._target_world_pts, self.reacquisitions, self._tracked = None, 0, True
        self._trace, self._last_frame, self._anchor, self._look_base = [], None, None, None
        from quadwbg_ms.control.manipulation import GraspFailure, with_floor
        from quadwbg_ms.perception import Annotation, PerceptionError
        from quadwbg_ms.perception_io import frame_from_obs, target_mask
        from quadwbg_ms.reach.so3 import invert_pose
        from quadwbg_ms.rl.planner_obs import planner_observation
        from quadwbg_ms.rl.twin import NOMINAL_COMMAND, action_from_command, command_from_action
        from quadwbg_ms.robot import spec

        c = self.cfg
        t0 = time.perf_counter()
        env.reset(seed=seed)
        u = env.unwrapped
        record = dict(seed=seed, object=u.object_instance[0], height_m=height_m, planner=self.planner_name)
        arm_idx = u.agent.joint_indices(spec.ARM_JOINT_NAMES)
        joint_idx = u.agent.joint_indices(list(spec.LEG_JOINT_NAMES) + list(spec.ARM_JOINT_NAMES))
        open_m = spec.GRIPPER.max_opening_m / 2
        ready_arm = torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32)
        actor_id = self._actor_id = int(u.object._objs[0].per_scene_id)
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
            self._send(u, self.q_cmd[0], open_m)
        env_steps = c.settle_steps
        budget = c.high_level_steps * 8 + c.settle_steps
        obs = u.get_obs()
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        self.perception.config = self._detect_off
        try:
            frame = frame_from_obs(obs, world_from_base=base[0].numpy())
            self.perception.reset(frame, Annotation.from_mask(target_mask(obs, actor_id, "rgb")))
            self._remember(frame, base)
            self._set_anchor(frame, base)
            if self._video is not None:
                self._video.set_wrist(frame.rgb)
        except PerceptionError as exc:
            return dict(record, outcome="lost_target", reason=f"{type(exc).__name__}: {exc}")
        supports = with_floor(_support_boxes(u, height_m), 1)
        switch = self._switch_cls(1, self.rm, self.switch_config)
        last_action = action_from_command(NOMINAL_COMMAND)[None]
        target, target_centre, candidates = None, None, None
        detected_steps, lost, steps_run = 0, 0, 0
        while steps_run < c.high_level_steps:
            steps_run += 1
            grasps_world, centre_world, box_centre = self._grasps_world()
            lost = 0 if self._tracked else lost + 1  # a tracked mask without depth on it is not lost
            if lost >= c.lost_after_frames:
                break
            if centre_world is not None:
                target_centre = centre_world
            if grasps_world is not None:
                detected_steps += 1
                body = invert_pose(base) @ grasps_world
                reach = self.rm.reachability(body).to(DT)
                best = int(reach.argmax())
                target = grasps_world[best]
                record["reachability"] = float(reach[best])
                if bool(switch.update(body[best:best + 1])[0]):
                    candidates, _, _ = self._rank(grasps_world, base, box_centre)  # as the oracle run ranks them
                    break
            elif detected_steps == 0 and target_centre is not None:
                target = top_down_target(target_centre, base[0])  # until the first grasp is detected
            if target is None:  # nothing tracked yet: stand still
                self._command = switch.gate_command(NOMINAL_COMMAND[None])[0]
            else:
                joints = u.agent.robot.get_qpos().cpu()[:, joint_idx].float()
                joints[:, 12:] = ready_arm  # the shipped planners were trained with the arm at the ready pose
                action = self.policy(planner_observation(base.float(), target[None].float(), joints, last_action))
                action = action.detach().clamp(-1.0, 1.0)
                self._command = switch.gate_command(command_from_action(action))[0]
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
                      final_distance_m=float((u.object_centre().cpu()[0].to(DT) - base[0, :3, 3]).norm()))
        if c.trace:
            record["trace"] = self._trace
        self.perception.config = self._detect_on
        if lost >= c.lost_after_frames:
            return dict(record, outcome="lost_target", seconds=time.perf_counter() - t0)
        if candidates is None:
            outcome = GraspFailure.NO_GRASP.label if detected_steps == 0 else GraspFailure.UNREACHABLE.label
            return dict(record, outcome=outcome, seconds=time.perf_counter() - t0)
        self._command = switch.gate_command(self._command[None])[0]
        return self._grasp(u, record, candidates, base, supports, arm_idx, t0,
                           max_steps=max(budget - env_steps, 0))


# ---------------------------------------------------------------------- the evaluation


def _trial_keys(planners, categories, heights, trials) -> list[tuple[str, str, float, int]]:
    """Every trial of a run as ``(planner, category, height, trial index)``."""
    return [(p, c, float(h), k) for p in planners for c in categories for h in heights for k in range(trials)]


def _env_groups(keys) -> list[list[tuple[str, str, float, int]]]:
    """Trials grouped by (object instance, height): one env (one shard) per group."""
    from quadwbg_ms.objects import names_in_category

    groups: dict[tuple[str, float], list] = {}
    for p, category, height, k in keys:
        names = names_in_category(category)
        groups.setdefault((names[k % len(names)], height), []).append((p, category, height, k))
    return list(groups.values())


def _run_group(args) -> list[dict]:
    """Shard: the trials of one object instance at one height (one env); returns their records."""
    import gymnasium as gym

    import quadwbg_ms  # noqa: F401
    from quadwbg_ms.objects import names_in_category

    keys, cfg, seed, checkpoints, video_dir, first_height = args
    torch.set_num_threads(1)
    out, runners = [], {}
    _, category0, height, k0 = keys[0]
    names = names_in_category(category0)
    env = gym.make("QuadWBG-PickUp-v1", obs_mode="rgb+depth+segmentation", object_id=names[k0 % len(names)],
                   support_height=height, camera_resolution=cfg.camera_resolution,
                   robot_mode="base_5d", control_mode="base_5d", render_mode="rgb_array")
    try:
        for p, category, h, k in keys:
            if p not in runners:
                runners[p] = PlannerTrialRunner(cfg, p, Path(checkpoints))
            video = None
            if k < cfg.video_trials and h == first_height and video_dir is not None:
                video = Path(video_dir) / f"{p}_{category.replace(' ', '_')}_h{h:.2f}_t{k}.mp4"
            record = dict(runners[p].run_trial(env, seed + k, h, video), category=category, trial=k)
            logger.info("%s %s h=%.2f trial %d: %s", p, category, h, k, record["outcome"])
            out.append(record)
    finally:
        env.close()
    return out


def run(out_dir, trials_per_object: int, planners=PLANNERS, categories=None, heights=(0.0,), seed: int = 0,
        workers: int = 1, config: PickupPlannerConfig | None = None, checkpoints_dir: Path | None = None,
        backend: str = "process") -> dict:
    """Run the planner-driven pick-up evaluation and write ``out_dir/pickup.json``.

    Args:
        out_dir: output folder (``pickup.json``, ``pickup_trials.jsonl``).
        trials_per_object: trials per planner, category and height (instances cycle through the
            category; trial k uses seed ``seed + k``).
        planners: shipped planners to compare ("gorm", "vbc").
        categories: categories (default: all 7).
        heights: support heights.
        seed: first seed.
        workers: processes (``process``) or local Ray CPUs (``ray``); a shard is the trials of one
            object instance at one height (one env).
        config: further settings.
        checkpoints_dir: folder holding ``planner_<name>/`` (default ``assets/checkpoints``).
        backend: ``serial``, ``process`` or ``ray`` (:func:`quadwbg_ms.eval.shards.map_jobs`; with
            ``RAY_ADDRESS`` set, the shards run on that cluster's machines).
    """
    from quadwbg_ms.paths import assets_dir

    cfg = config or PickupPlannerConfig()
    categories = validate_pickup_args(trials_per_object, categories, heights)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if cfg.reacquire_from not in ("cylinder", "hull"):
        raise ValueError(f"reacquire_from must be 'cylinder' or 'hull', got {cfg.reacquire_from!r}")
    checkpoints = Path(checkpoints_dir) if checkpoints_dir else assets_dir() / "checkpoints"
    for p in planners:
        if p not in PLANNERS:
            raise ValueError(f"unknown planner {p!r}; valid: {PLANNERS} (or 'oracle')")
        if not (checkpoints / f"planner_{p}" / "policy.pt").is_file():
            raise FileNotFoundError(f"no planner checkpoint {checkpoints / f'planner_{p}' / 'policy.pt'}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trials_path = out / "pickup_trials.jsonl"
    key = lambda r: (r["planner"], r["category"], float(r["height_m"]), int(r["trial"]))  # noqa: E731
    done = load_finished_trials(trials_path, key)
    todo = [k for k in _trial_keys(planners, categories, heights, trials_per_object) if k not in done]
    t0 = time.perf_counter()
    video_dir = str(out / "videos")
    jobs = [(group, cfg, seed, str(checkpoints), video_dir, float(heights[0])) for group in _env_groups(todo)]

    def write(records: list[dict]) -> None:  # in the driver, as each shard finishes
        with trials_path.open("a") as log:
            for r in records:
                log.write(json.dumps(r) + "\n")
                done[key(r)] = r

    map_jobs(_run_group, jobs, backend=backend, workers=workers, on_result=write)
    wall = time.perf_counter() - t0
    return summarise(out, cfg, done, planners, categories, heights, trials_per_object, seed, wall, workers)


def summarise(out: Path, cfg, done: dict, planners, categories, heights, trials: int, seed: int,
              wall_s: float, workers: int) -> dict:
    """Per planner and category: success rate, failure counts, std across categories; table + JSON."""
    per, rows, overall = {}, [], {}
    for p in planners:
        rates = []
        for category in categories:
            recs = [r for (pp, c, h, k), r in done.items()
                    if pp == p and c == category and h in map(float, heights) and k < trials]
            outcomes = [r["outcome"] for r in recs]
            rate = float(np.mean([o == "success" for o in outcomes])) if recs else 0.0
            rates.append(rate)
            fails = {o: outcomes.count(o) for o in REASONS}
            per.setdefault(p, {})[category] = dict(trials=len(recs), success_rate=rate, failures=fails)
            rows.append([p, category, len(recs), f"{100 * rate:.1f}",
                         " ".join(f"{k}={v}" for k, v in fails.items() if v) or "-"])
        overall[p] = dict(mean_success_rate=float(np.mean(rates)), std_across_categories=float(np.std(rates)))
        rows.append([p, "mean (std)", "", f"{100 * np.mean(rates):.1f} ({100 * np.std(rates):.1f})", ""])
    print_table(f"pick-up success, planner-driven, perception in the loop, base_5d, heights {list(heights)}",
                ["planner", "category", "trials", "success %", "failures"], rows)
    secs = [r.get("seconds", 0.0) for r in done.values()]
    mean_s = float(np.mean(secs)) if secs else 0.0
    full = 300 * 7 * len(planners) * mean_s
    print(f"mean {mean_s:.1f} s per trial (1 process); the paper's 300 trials x 7 categories x {len(planners)} "
          f"planners would take ~{full / 3600:.1f} h on one core")
    doc = dict(result_header("pickup", seeds=list(range(seed, seed + trials)), trials=trials,
                             settings=dict(asdict(cfg), planners=list(planners), categories=list(categories),
                                           heights=list(heights), workers=workers, robot_mode="base_5d")),
               per_planner=per, overall=overall, wall_s=wall_s, mean_trial_s=mean_s,
               full_run_estimate_h_one_core=full / 3600,
               paper={"ours": "81.3-91.7 % per category, std 3.46", "vbc": "28.6-80 %, std 14.53"},
               notes="'vbc' = the planner trained with VBC's approach/assistant rewards (the paper's "
                     "'w/o GORM'); VBC's end-to-end visuomotor baseline is not reproduced")
    (out / "pickup.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
