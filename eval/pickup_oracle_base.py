"""Oracle base placement of ``quadwbg eval pickup --planner oracle``: GORM candidates for an oracle TCP
pose at the object's true centre (or a bowl's rim), checked by the grasp planner on its yaw variants;
placing the robot there (legs posed in closed form, arm looking at the object); the object's settle
wait after the reset; and the sim helpers the oracle and planner runs share."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

DT = torch.float64


class NoBasePoseError(RuntimeError):
    """GORM found no feasible base pose for the target."""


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


def reset_fresh(env, seed: int) -> None:
    """Reset ``env`` for a trial with ``seed`` in a freshly built scene (``reconfigure=True``): a plain reset
    kept some physics state of the trial before, and a seed's outcome depended on the trials run before it
    in the same env (bowl_flat seed 107 on the table: a success alone, ``unreachable`` after seed 103)."""
    env.reset(seed=seed, options=dict(reconfigure=True))


def _step(u, legs: torch.Tensor, arm: torch.Tensor, fingers: float) -> None:
    """One env step without rendering observations."""
    from quadwbg_ms.tasks.base import step_without_obs

    step_without_obs(u, torch.cat([legs.float().reshape(-1), arm.float().reshape(-1), torch.tensor([float(fingers)])]))


def settle_until_still(u, step, max_steps: int, min_steps: int = 0) -> int:
    """Calls ``step()`` until the task's object is at rest (10 consecutive steps under 5 mm/s and
    0.05 rad/s, after at least ``min_steps``; at most ``max_steps``), then records its rest height
    again (``PickUpEnv.record_rest_height``). Returns the steps taken."""
    still, steps = 0, 0
    while steps < max_steps and (still < 10 or steps < min_steps):
        step()
        steps += 1
        slow = float(torch.linalg.norm(u.object.linear_velocity[0])) < 0.005 and \
            float(torch.linalg.norm(u.object.angular_velocity[0])) < 0.05
        still = still + 1 if slow else 0
    u.record_rest_height()
    return steps


def _standable(height_m: torch.Tensor, pitch_rad: torch.Tensor, margin_rad: float = 0.02) -> torch.Tensor:
    """Body heights / pitches inside the leg workspace (:func:`quadwbg_ms.control.commands.pitch_limit_rad`
    plus ``margin_rad``). Shape: (K,), (K,) -> (K,) bool."""
    from quadwbg_ms.control.commands import pitch_limit_rad
    from quadwbg_ms.robot import spec

    lo, hi = spec.BODY_HEIGHT_RANGE_M
    return (pitch_rad.abs() <= pitch_limit_rad(height_m.float()).to(pitch_rad) + margin_rad) & \
        (height_m >= lo) & (height_m <= hi)


def oracle_variants(name: str, pose: torch.Tensor, axis_xy: torch.Tensor | None = None,
                    tilt_rad: float = 0.6) -> torch.Tensor:
    """The oracle TCP pose turned about world z (top-down: 4 hand yaws over 135 deg; side: the approach
    turned +-0.4 rad; rim: the grasp moved +-0.6 rad along the rim, turned about the vertical through
    ``axis_xy``, the object's centre), the spread of grasps the detector returns around it; ``top_tilted``
    (a top-down pose leaning ``tilt_rad`` about its closing axis): the 4 yaws of the upright pose, each
    leaning +-``tilt_rad`` (the run's tilted copies of the detected grasps, ``tilted_copies``).
    Shape: (4, 4) -> (V, 4, 4)."""
    from quadwbg_ms.reach.so3 import rot_y, rot_z

    if name == "top_tilted":
        upright = pose.clone()  # straight down, the same (horizontal) closing axis
        x, y = torch.tensor([0.0, 0.0, -1.0], dtype=DT), pose[:3, 1]
        upright[:3, :3] = torch.stack([x, y, torch.linalg.cross(x, y)], 1)
        lean = rot_y(torch.tensor([tilt_rad, -tilt_rad], dtype=DT))
        yaws = oracle_variants("top", upright)
        out = yaws[:, None].expand(-1, 2, 4, 4).clone()
        out[..., :3, :3] = yaws[:, None, :3, :3] @ lean
        return out.reshape(-1, 4, 4)
    if name.startswith("top"):
        angles = (0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4)
    elif name == "rim":
        angles = (-0.6, -0.3, 0.0, 0.3, 0.6)
    else:
        angles = (-0.4, -0.2, 0.0, 0.2, 0.4)
    rot = rot_z(torch.tensor(angles, dtype=DT))
    out = pose.expand(len(angles), 4, 4).clone()
    out[:, :3, :3] = rot @ pose[:3, :3]
    if name == "rim" and axis_xy is not None:
        axis = torch.cat([axis_xy.to(DT), pose[2:3, 3]])
        out[:, :3, 3] = rot @ (pose[:3, 3] - axis) + axis
    return out


def _oracle_targets(centre: torch.Tensor, robot_xyz: torch.Tensor, half_height_m: float,
                    rim_radius_m: float | None = None, tilt_rad: float = 0.0):
    """Oracle TCP poses GORM places the base for, tried in turn until one has a feasible base:
    top-down at the object's centre; a horizontal side grasp at the centre, approaching from the
    robot's reset position (tall objects on a support: top-down at the centre puts the fingers in
    the support); top-down 3 cm below the object's top; with ``rim_radius_m`` (bowls) last a top-down
    grasp on the rim nearest the robot's reset position, closing radially, 1.5 cm below the rim (top-down
    at a bowl's centre puts the fingers in its foot and the support). Last, so that the bases of the
    earlier targets (GORM samples from the trial's generator) are those without it. Without ``rim_radius_m``
    and with ``tilt_rad`` > 0, last ``top_tilted``: top-down at the centre, the closing axis across the
    robot's direction, leaning ``tilt_rad`` about it (the approach away from the robot), the TCP raised
    where needed so the leaning fingertips stay 1 cm above the object's bottom (a straight-down grasp on the
    0.75 m table is out of reach from a standing body: its GORM bases are few and none plannable).
    Yields (name, (4, 4) pose)."""
    from quadwbg_ms.reach.so3 import make_pose, rot_z

    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=DT)
    d = centre[:2] - robot_xyz[:2].to(DT)
    d = d / torch.linalg.norm(d).clamp_min(1e-9)
    side = torch.tensor([[d[0], -d[1], 0.0], [d[1], d[0], 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    top = centre.clone()
    top[2] = centre[2] + max(half_height_m - 0.03, 0.0)
    for name, rot, pos in (("top_centre", down, centre), ("side_centre", side, centre), ("top", down, top)):
        yield name, make_pose(rot, pos.to(DT))
    if rim_radius_m is not None:
        rim = centre.clone()
        rim[:2] = centre[:2] - rim_radius_m * d
        rim[2] = centre[2] + max(half_height_m - 0.015, 0.0)
        # the closing axis (the TCP's y) along the radius: top-down turned so that y = -d
        radial = rot_z(torch.atan2(-d[1], -d[0]).reshape(1) - math.pi / 2)[0] @ down
        yield "rim", make_pose(radial, rim.to(DT))
    elif tilt_rad > 0:
        from quadwbg_ms.reach.so3 import rot_y
        from quadwbg_ms.robot import spec

        g = spec.GRIPPER
        across = rot_z(torch.atan2(d[1], d[0]).reshape(1))[0] @ down  # closing axis (y) across the direction
        lean = across @ rot_y(torch.tensor(-tilt_rad, dtype=DT))
        if float((lean[:2, 0] * d).sum()) < 0:  # the approach's horizontal part away from the robot
            lean = across @ rot_y(torch.tensor(tilt_rad, dtype=DT))
        dip = g.fingertip_beyond_tcp_m * math.cos(tilt_rad) + g.finger_size_m[2] / 2 * math.sin(tilt_rad)
        pos = centre.clone()
        pos[2] = max(float(centre[2]), float(centre[2]) - half_height_m + dip + 0.01)
        yield "top_tilted", make_pose(lean, pos.to(DT))


def _rim_radius_m(u) -> float | None:
    """A bowl's rim radius (the middle of its 5 mm wall, from the instance's extents: the oracle knows
    the object), else None."""
    from quadwbg_ms.objects import CATEGORIES

    if int(u.object_category_idx[0]) != CATEGORIES.index("Bowl"):
        return None
    folder = u.object_dirs[u.object_names.index(u.object_instance[0])]
    return float(json.loads((Path(folder) / "meta.json").read_text())["extents_m"][0]) / 2 - 0.003


class BasePlacement:
    """Base choice and placement of the oracle run (a mixin of the trial runner: uses its ``cfg``,
    ``rm``, ``planner`` and ``tracker``; ``place_at`` sets its ``legs`` and ``q_cmd``)."""

    def _plannable(self, bases: torch.Tensor, grasps: torch.Tensor, supports) -> torch.Tensor:
        """Which of ``grasps`` the planner finds feasible (IK + collision + lift) from each base, arm at the
        ready pose. Shape: (M, 4, 4), (V, 4, 4) -> (M, V) bool."""
        from quadwbg_ms.control.manipulation import with_floor
        from quadwbg_ms.control.manipulation.planning import arm_ready_qpos
        from quadwbg_ms.reach.supports import SupportBoxes

        m = bases.shape[0]
        if supports is not None:
            supports = SupportBoxes(supports.pose.expand(m, -1, -1, -1), supports.half_extents_m.expand(m, -1, -1),
                                    supports.valid.expand(m, -1))
        plan = self.planner.plan(arm_ready_qpos(m), grasps[None].expand(m, -1, -1, -1), bases,
                                 with_floor(supports, m))
        return plan.candidate_failure == 0

    def base_choices(self, u, height_m: float, generator: torch.Generator, supports=None) -> list[dict]:
        """Bases to place the robot at, best first (at most ``max_placements``, >= 0.1 m apart).

        For each oracle target (:func:`_oracle_targets`) GORM samples feasible bases; of those the legs
        can stand in (GORM samples pitch over the full +-0.4 rad at every height; outside the leg
        workspace the body tips over), the ``base_check_candidates`` nearest to the reset pose are
        scored by how many of the target's :func:`oracle_variants` the planner can execute from there;
        the order is most plannable, then nearest. A target whose best base plans at least half of the
        variants is taken; otherwise the next target is tried and the best seen is kept, with the other
        targets' standable candidates after its own (unchecked, for :meth:`_next_base`: a thin box's
        top-centre target on the table had a single standable candidate, and no second view)."""
        from quadwbg_ms.reach import GORM, GORMConfig

        centre = u.object_centre().cpu().to(DT)
        base_now = _pose_from_raw(u.base_pose.raw_pose.cpu())
        supports = _support_boxes(u, height_m) if supports is None else supports
        best, others = None, []
        tilt = self.cfg.base_tilt_rad
        gorm_config = GORMConfig(ik_fallback_below=self.cfg.gorm_ik_fallback_below)
        for name, target in _oracle_targets(centre[0], base_now[0, :3, 3], float(u.object_half_height_m[0]),
                                            _rim_radius_m(u), tilt):
            gorm = GORM.build(target[None], self.rm, supports, config=gorm_config, generator=generator)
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
                variants = oracle_variants(name, target, centre[0, :2], tilt)
                score = self._plannable(world[idx], variants, supports).sum(-1)
                n_var = len(variants)
            else:
                idx, score, n_var = idx[:1], torch.zeros(1, dtype=torch.long), 0
            ranked = torch.sort(-score, stable=True)
            order, score = idx[ranked.indices], ranked.values.neg()
            # the unchecked standable candidates after them (nearest first): another view when every
            # checked one is within 0.1 m of the bases tried (GORM's candidates crowd the best poses)
            rest = torch.where(ok)[0]
            rest = rest[torch.argsort(dist[rest])][len(idx):]
            pool_idx = torch.cat([order, rest])
            pool, pool_reachability = world[pool_idx], gorm.reachability[0, pool_idx]
            picks = []
            for i, sc in zip(order.tolist(), score.tolist()):
                if all(float(torch.linalg.norm(world[i, :3, 3] - world[j, :3, 3])) >= 0.1 for j, _ in picks):
                    picks.append((i, sc))
                if len(picks) >= self.cfg.max_placements:
                    break
            choices = [dict(kind=name, base=world[i][None], plannable=f"{sc}/{n_var}", score=sc / max(n_var, 1),
                            gorm_reachability=float(gorm.reachability[0, i]), pool=pool,
                            pool_reachability=pool_reachability, checked=len(order)) for i, sc in picks]
            if best is None or choices[0]["score"] > best[0]["score"]:
                if best is not None:
                    others.append(best[0])
                best = choices
            else:
                others.append(choices[0])
            if m <= 0 or 2 * picks[0][1] >= n_var:
                break
        if best is None:
            raise NoBasePoseError("GORM found no feasible base pose the legs can stand in")
        if others:
            first = best[0]
            pool = torch.cat([first["pool"]] + [o["pool"] for o in others])
            reach = torch.cat([first["pool_reachability"]] + [o["pool_reachability"] for o in others])
            for c in best:
                c.update(pool=pool, pool_reachability=reach, checked=first["checked"])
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

    def _next_base(self, choices: list[dict], tried: list[torch.Tensor], supports, grasps: torch.Tensor | None
                   ) -> dict | None:
        """The base for another try, of the GORM candidates >= 0.1 m from the bases tried: the checked ones
        first (in the base-choice order: most plannable oracle variants, nearest), then the unchecked
        standable ones (nearest first). With ``grasps`` (the last attempt's candidates as the planner got
        them; the object has not been touched), that order is scanned in blocks of ``base_check_candidates``
        (at most ``next_base_blocks`` of them) until a block has a base from which the planner can execute
        one of them; the base that executes the most is taken. Otherwise (no grasps, or none plannable from
        the blocks scanned) the first in that order. ``supports``: the support box (None on the floor).
        On the 0.75 m table every oracle variant of a thin box or a small bowl is out of reach from the
        nearest checked candidates, which are then no better than the others: only the detected grasps tell
        them apart. ``carried`` (with ``PickupOracleConfig.carry_grasps``): the grasps that made the choice, the
        planner's fallback there."""
        pool, first = choices[0]["pool"], choices[0]
        keep = torch.stack([torch.linalg.norm(pool[:, :3, 3] - t, dim=-1) >= 0.1 for t in tried]).all(0)
        if not bool(keep.any()):
            return None
        checked = torch.arange(len(pool)) < first.get("checked", len(pool))
        order = torch.cat([torch.where(keep & checked)[0], torch.where(keep & ~checked)[0]])
        j, label, carried = int(order[0]), "next", None
        if grasps is not None and len(grasps) > 0:
            block = max(1, self.cfg.base_check_candidates)
            for start in range(0, min(len(order), block * max(1, self.cfg.next_base_blocks)), block):
                idx = order[start:start + block]
                feasible = self._plannable(pool[idx], grasps, supports)
                score = feasible.sum(-1)
                if int(score.max()) > 0:
                    best = int(score.argmax())
                    j, label = int(idx[best]), f"{int(score.max())}/{len(grasps)} detected"
                    carried = grasps[feasible[best]] if self.cfg.carry_grasps else None
                    break
        return dict(kind=first["kind"], base=pool[j][None], plannable=label, carried=carried,
                    gorm_reachability=float(first["pool_reachability"][j]))

    def settle_object(self, u) -> int:
        """Step with the robot standing (reset pose) until the object rests: at least
        ``min_object_settle_steps``, then until 10 consecutive steps under 5 mm/s and 0.05 rad/s, at most
        ``object_settle_steps``; then its rest height is recorded again. Returns the steps taken."""
        from quadwbg_ms.robot import spec

        kf = u.agent.keyframe_qpos("stand")
        legs = kf[u.agent.joint_indices(spec.LEG_JOINT_NAMES).cpu()]
        arm = kf[u.agent.joint_indices(spec.ARM_JOINT_NAMES).cpu()]
        return settle_until_still(u, lambda: _step(u, legs, arm, spec.GRIPPER.max_opening_m / 2),
                                  self.cfg.object_settle_steps, self.cfg.min_object_settle_steps)


def run_executor(u, ex, arm_idx, max_steps: int, send, success_rule: str) -> dict:
    """Run a started :class:`GraspExecutor` (one env) until it is done or failed, at most ``max_steps`` env
    steps, each sent by ``send(u, arm, fingers)``; the outcome under each task rule (``outcome``: under
    ``success_rule``) and the execution's log. The executor gets the measured gripper opening (the finger
    joints' sum) for its empty-close check."""
    from quadwbg_ms.control.manipulation import GraspFailure, Stage
    from quadwbg_ms.robot import spec
    from quadwbg_ms.tasks.pickup import SUCCESS_RULES

    finger_idx = u.agent.joint_indices(spec.GRIPPER_JOINT_NAMES)
    lifting = (int(Stage.LIFT), int(Stage.HOLD), int(Stage.DONE), int(Stage.FAILED))  # not RETREAT
    success, lost_stage, max_gain, steps = {r: False for r in SUCCESS_RULES}, None, 0.0, 0
    for _ in range(max_steps):
        steps += 1
        base = _pose_from_raw(u.base_pose.raw_pose.cpu())
        qpos = u.agent.robot.get_qpos()
        q_meas = qpos[:, arm_idx].to(DT)
        grasping = u.agent.is_grasping(u.object).cpu()
        if lost_stage is None and bool(ex.held_after_close[0]) and not bool(grasping[0]) \
                and int(ex.stage[0]) in lifting and not bool(ex.retreated[0]):
            lost_stage = Stage(int(ex.stage[0])).name.lower()  # first step without both pads after the close
        arm, fingers = ex.step(q_meas, base, grasping, qpos[:, finger_idx].sum(-1).cpu().to(DT))
        send(u, arm[0], float(fingers[0]))
        info = u.evaluate()
        for r in SUCCESS_RULES:
            success[r] |= bool(info[f"success_{r}"][0])
        max_gain = max(max_gain, float(info["object_height_gain_m"][0]))
        if int(ex.stage[0]) in (int(Stage.DONE), int(Stage.FAILED)):
            break
    info = u.evaluate()
    rec = dict(executed=True)
    for r in SUCCESS_RULES:
        outcome = ex.outcome(torch.tensor([success[r]]), info["is_grasped"].cpu(), info["fallen"].cpu())
        rec[f"outcome_{r}"] = "success" if success[r] else GraspFailure(int(outcome[0])).label
    return dict(rec, outcome=rec[f"outcome_{success_rule}"],
                final_stage=Stage(int(ex.stage[0])).name.lower(), held_after_close=bool(ex.held_after_close[0]),
                lost_grasp_in=lost_stage, held_at_end=bool(info["is_grasped"][0]), grasp_steps=steps,
                lift_commanded_m=float(ex.progress[0]),
                max_lift_m=max_gain, tcp_to_object_m=float(info["tcp_to_object_m"][0]),
                lift_m=float(info["object_height_gain_m"][0]))
