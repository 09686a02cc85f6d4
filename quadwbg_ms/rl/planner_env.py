"""The planner's training environment on the batched kinematic twin (no simulator).

One step is one high-level step (6.25 Hz): the normalised 5D action is mapped to the command
(``twin.command_from_action``), held for 8 control steps of :class:`~quadwbg_ms.rl.twin.Base5DTwin`,
then the reward set of ``config.reward`` is evaluated (``planner_rewards``) and the 38-D
observation built (``planner_obs``). Episodes last 150 high-level steps, as the pick-up task.

Targets come from a pool of episodes sampled like ``QuadWBG-PickUp-v1`` resets
(``grasp_targets.sample_scenes``) whose GORM candidates are built once (~10 ms per target);
each reset draws a pool entry and a fresh start heading. With ``require_candidates`` the pool
keeps only targets that have at least one feasible GORM base pose (training); evaluation
keeps every target. ``gorm_selection="top_reachability"`` (default) keeps, of each target's
feasible proposals, the ``gorm.num_candidates`` with the highest RM reachability (instead of a
random subset): the reward then pulls the body towards the best base poses, not the nearest of
any above the threshold (random candidates averaged 0.64-0.73 reachability by height, the best
feasible proposal 0.78-0.90). The body is blocked at the support and the object
(``config.contacts``, :mod:`quadwbg_ms.rl.twin_contacts`): a step that would bring the trunk, a leg
column or the ready arm into either leaves the trunk's planar pose where it was. The
``support_collision`` reward term (weight in the reward dataclasses, 0 = off) penalises each step the
body spheres touch the support box.

With ``obs="masked_depth"`` (the paper's masked-depth ablation) the env also renders the masked wrist
depth image of :mod:`quadwbg_ms.rl.masked_depth` (:meth:`PlannerTwinEnv.masked_depth`); the policy then
sees it instead of the target pose (``PlannerVecEnv``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Literal

import torch

from quadwbg_ms.reach import GORM, GORMConfig, ReachabilityMap, SupportBoxes
from quadwbg_ms.reach.supports import default_body_spheres
from quadwbg_ms.rl import planner_rewards as terms
from quadwbg_ms.rl.grasp_targets import SUPPORT_HEIGHTS_M, GraspAnnotationConfig, PlannerScene, sample_scenes
from quadwbg_ms.rl.masked_depth import (
    LookAtArm,
    MaskedDepthConfig,
    add_stereo_noise,
    camera_in_body,
    object_centre_in_body,
    render_cylinder_depth,
)
from quadwbg_ms.rl.planner_obs import OBS_DIM, planner_observation, target_in_body
from quadwbg_ms.rl.planner_rewards import GORMRewardWeights, VBCRewardWeights
from quadwbg_ms.rl.twin import (
    NOMINAL_COMMAND,
    Base5DTwin,
    TwinConfig,
    action_from_command,
    command_from_action,
    ready_tcp_in_body,
)
from quadwbg_ms.rl.twin_contacts import BodyContacts, ContactBlockingConfig, obstacle_boxes

logger = logging.getLogger(__name__)


@dataclass
class PlannerEnvConfig:
    """Settings of the twin planner environment."""

    num_envs: int = 1024
    """Parallel envs."""
    reward: Literal["gorm", "vbc"] = "gorm"
    """Reward set: the paper's GORM reward or VBC's approach/assistant terms ("w/o GORM")."""
    obs: Literal["pose", "masked_depth"] = "pose"
    """What the policy sees of the target: the grasp pose (paper) or the masked wrist depth image."""
    episode_high_level_steps: int = 150
    """Episode length in high-level steps (the pick-up task's limit)."""
    heights_m: tuple[float, ...] = SUPPORT_HEIGHTS_M
    """Support heights the scenes draw from."""
    pool_size: int = 2048
    """Episodes (targets with GORM candidates) in the pool."""
    require_candidates: bool = True
    """Keep only targets with a feasible GORM base pose."""
    sequential_pool: bool = False
    """Env i always takes pool entry i (evaluation); else a random entry per reset."""
    resample_heading: bool = True
    """Draw a fresh start heading at each reset (the pool keeps positions and targets)."""
    seed: int = 0
    """Seed of the scene sampler and the resets."""
    joint_obs_noise_std_rad: float = 0.02
    """Gaussian noise on the 18 observed joint positions (a robustness margin; in the task the arm
    holds its ready pose within ~1e-3 rad). Without it the twin's arm and hip joints are constant,
    rsl-rl's empirical normaliser divides their deviations by its eps (0.01) and a policy trained on
    the twin breaks on any other joint reading (measured: the first checkpoints, trained without it,
    stopped 1.4 m short in the ManiSkill task when the arm started folded)."""
    gorm_selection: Literal["random", "top_reachability"] = "top_reachability"
    """Which feasible proposals become the GORM candidates: a random subset (GORM.build's choice)
    or those with the highest RM reachability of the target (see the module docstring)."""
    gorm_build_candidates: int = 1024
    """With ``top_reachability``: feasible proposals kept per target by GORM.build before the
    top ``gorm.num_candidates`` are chosen."""
    gorm_build_proposals: int = 8192
    """With ``top_reachability``: proposals drawn per target (``GORMConfig.num_proposals``)."""
    gorm_contact_free: bool = False
    """With ``top_reachability`` and ``contacts`` on: rank first the feasible proposals at which the
    body does not touch the support or the object by the contact model (GORM's own check has the
    trunk and legs only; at 0.75 m 38 % of the side-grasp candidates put the ready arm into the
    table, where the blocked body cannot go). Targets with none keep the touching ones."""
    twin: TwinConfig = field(default_factory=TwinConfig)
    contacts: ContactBlockingConfig = field(default_factory=ContactBlockingConfig)
    """Blocking of the body at the support and the object (``rl.twin_contacts``)."""
    masked_depth: MaskedDepthConfig = field(default_factory=MaskedDepthConfig)
    """Image size and noise with ``obs="masked_depth"``."""
    masked_depth_noise: bool = True
    """Add ``add_stereo_noise`` to the rendered image (training; the evaluation on the twin too)."""
    annotation: GraspAnnotationConfig = field(default_factory=GraspAnnotationConfig)
    gorm: GORMConfig = field(default_factory=GORMConfig)
    gorm_weights: GORMRewardWeights = field(default_factory=GORMRewardWeights)
    vbc_weights: VBCRewardWeights = field(default_factory=VBCRewardWeights)


def _index_supports(s: SupportBoxes, idx: torch.Tensor) -> SupportBoxes:
    return SupportBoxes(s.pose[idx], s.half_extents_m[idx], s.valid[idx])


def build_gorm(config: PlannerEnvConfig, target_pose: torch.Tensor, rm: ReachabilityMap, supports: SupportBoxes,
               generator: torch.Generator, chunk: int = 256, obstacles: SupportBoxes | None = None) -> GORM:
    """GORM candidates of targets (E, 4, 4) with ``config.gorm_selection`` (module docstring); with
    ``obstacles`` (E, B) and ``config.gorm_contact_free``, contact-free candidates rank first."""
    if config.gorm_selection == "random":
        return GORM.build(target_pose, rm, supports, config.gorm, generator)
    k = config.gorm.num_candidates
    wide = replace(config.gorm, num_candidates=max(k, config.gorm_build_candidates),
                   num_proposals=config.gorm_build_proposals)
    parts = []
    for start in range(0, target_pose.shape[0], chunk):
        idx = torch.arange(start, min(start + chunk, target_pose.shape[0]))
        g = GORM.build(target_pose[idx], rm, _index_supports(supports, idx), wide, generator)
        n = g.num_valid.clamp(min=1)
        # the valid candidates fill slots 0..n-1 (GORM.build repeats them); rank only those
        slot = torch.arange(wide.num_candidates)[None]
        usable = slot < n[:, None]
        if config.gorm_contact_free and obstacles is not None:
            free = usable & (_touching_candidates(config, g, _index_supports(obstacles, idx)) == 0)
            usable = torch.where(free.any(1, keepdim=True), free, usable)  # none free: keep the touching ones
            n = usable.sum(1).clamp(min=1)
        score = torch.where(usable, g.reachability, torch.full_like(g.reachability, -1.0))
        order = torch.argsort(score, dim=1, descending=True)[:, :k]
        take = torch.gather(order, 1, torch.arange(k)[None].expand(len(idx), k) % n.clamp(max=k)[:, None])
        rows = torch.arange(len(idx))[:, None]
        parts.append((g.target_pose, g.position_m[rows, take], g.quaternion[rows, take], g.reachability[rows, take],
                      torch.where(g.num_valid > 0, n.clamp(max=k), torch.zeros_like(n))))
    return GORM(*(torch.cat(p) for p in zip(*parts)), config.gorm)


def _obstacles(contacts: ContactBlockingConfig, supports: SupportBoxes, object_pose: torch.Tensor,
               object_extents_m: torch.Tensor) -> SupportBoxes:
    """The boxes the body is blocked at: the supports, plus the object's box where ``contacts`` counts it."""
    return obstacle_boxes(supports, *((object_pose, object_extents_m) if contacts.include_object else ()))


def _touching_candidates(config: PlannerEnvConfig, gorm: GORM, obstacles: SupportBoxes) -> torch.Tensor:
    """1 where the body (``config.contacts``' model) at a candidate touches an obstacle of its env. Shape: (E, K)."""
    world = gorm.candidates_world().to(torch.float32)
    e, k = world.shape[:2]
    rep = SupportBoxes(obstacles.pose.repeat_interleave(k, 0), obstacles.half_extents_m.repeat_interleave(k, 0),
                       obstacles.valid.repeat_interleave(k, 0))
    contacts = BodyContacts(default_body_spheres(), config.contacts)
    return contacts.touching(world.reshape(-1, 4, 4), rep).view(e, k).to(gorm.reachability.dtype)


def build_pool(config: PlannerEnvConfig, rm: ReachabilityMap, generator: torch.Generator
               ) -> tuple[PlannerScene, GORM]:
    """Scenes and their GORM candidates (filtered to feasible targets when ``require_candidates``)."""
    scenes, gorms, have = [], [], 0
    while have < config.pool_size:
        n = config.pool_size - have if not config.require_candidates else max(64, int(1.4 * (config.pool_size - have)))
        sc = sample_scenes(n, generator, config.heights_m, annotation=config.annotation)
        obstacles = None
        if config.gorm_contact_free and config.contacts.enabled:
            obstacles = _obstacles(config.contacts, sc.supports(), sc.object_pose, sc.object_extents_m)
        g = build_gorm(config, sc.target_pose, rm, sc.supports(), generator, obstacles=obstacles)
        keep = torch.arange(n) if not config.require_candidates else torch.nonzero(g.num_valid > 0).squeeze(1)
        keep = keep[: config.pool_size - have]
        scenes.append(PlannerScene(*(getattr(sc, f)[keep] for f in PlannerScene.__dataclass_fields__)))
        gorms.append(tuple(getattr(g, a)[keep] for a in (
            "target_pose", "position_m", "quaternion", "reachability", "num_valid")))
        have += len(keep)
    scene = PlannerScene(*(torch.cat([getattr(s, f) for s in scenes]) for f in PlannerScene.__dataclass_fields__))
    parts = [torch.cat(p) for p in zip(*gorms)]
    return scene, GORM(*parts, config.gorm)


class PlannerTwinEnv:
    """Batched high-level planner env on the twin (see the module docstring).

    Attributes:
        obs: current observations. Shape: (E, 38).
        episode_length: high-level steps since the reset. Shape: (E,).
    """

    def __init__(self, config: PlannerEnvConfig, rm: ReachabilityMap):
        self.config = config
        self.rm = rm
        self.num_envs = e = config.num_envs
        self.gen = torch.Generator().manual_seed(config.seed)
        self.pool, self.pool_gorm = build_pool(config, rm, self.gen)
        logger.info("planner pool: %d targets (%.0f %% with GORM candidates)", len(self.pool.support_height_m),
                    100 * float((self.pool_gorm.num_valid > 0).float().mean()))
        self.twin = Base5DTwin(e, config.twin)
        self.pool_supports = self.pool.supports()
        self.body_spheres = default_body_spheres()
        self.contacts = BodyContacts(self.body_spheres, config.contacts)
        self.tcp_in_body = ready_tcp_in_body()
        self.pool_idx = torch.zeros(e, dtype=torch.long)
        self.gorm = self._gorm_rows(self.pool_idx)
        self.target_pose = self.pool.target_pose[self.pool_idx].clone()
        self.object_xy = self.pool.object_pose[self.pool_idx, :2, 3].clone()
        self.episode_length = torch.zeros(e, dtype=torch.long)
        nominal = action_from_command(NOMINAL_COMMAND)
        self._nominal_action = nominal
        self.last_action = nominal.repeat(e, 1)
        self.last_last_action = nominal.repeat(e, 1)
        self.closest_tcp_m = torch.zeros(e)
        md = config.masked_depth
        self.look_at = LookAtArm(md) if config.obs == "masked_depth" and md.look_at else None
        self.arm_q = self.look_at.ready.repeat(e, 1) if self.look_at is not None else None
        self.reset(torch.arange(e))

    def _gorm_rows(self, idx: torch.Tensor) -> GORM:
        g = self.pool_gorm
        return GORM(g.target_pose[idx].clone(), g.position_m[idx].clone(), g.quaternion[idx].clone(),
                    g.reachability[idx].clone(), g.num_valid[idx].clone(), g.config)

    # ------------------------------------------------------------------ episodes
    def reset(self, env_idx: torch.Tensor) -> None:
        """Starts new episodes in ``env_idx`` (b,)."""
        b = len(env_idx)
        if b == 0:
            return
        n_pool = len(self.pool.support_height_m)
        if self.config.sequential_pool:
            idx = env_idx % n_pool
        else:
            idx = torch.randint(n_pool, (b,), generator=self.gen)
        self.pool_idx[env_idx] = idx
        self.gorm.update(env_idx, self._gorm_rows(idx))
        self.target_pose[env_idx] = self.pool.target_pose[idx]
        self.object_xy[env_idx] = self.pool.object_pose[idx, :2, 3]
        yaw = ((2 * torch.rand(b, generator=self.gen) - 1) * math.pi if self.config.resample_heading
               else self.pool.robot_yaw_rad[idx])
        self.twin.reset(env_idx, self.pool.robot_xy_m[idx], yaw)
        self.episode_length[env_idx] = 0
        self.last_action[env_idx] = self._nominal_action
        self.last_last_action[env_idx] = self._nominal_action
        base = self.twin.base_pose()[env_idx]
        self.closest_tcp_m[env_idx] = self._tcp_distance(base, self.target_pose[env_idx])
        if self.look_at is not None:  # the first view: tracking from the ready pose
            self.arm_q[env_idx] = self.look_at.first_view(self._object_in_body(env_idx))

    def _object_in_body(self, env_idx: torch.Tensor | None = None) -> torch.Tensor:
        """Object centres in the body frame. Shape: (b, 3)."""
        idx = self.pool_idx if env_idx is None else self.pool_idx[env_idx]
        base = self.twin.base_pose() if env_idx is None else self.twin.base_pose()[env_idx]
        return object_centre_in_body(base, self.pool.object_pose[idx], self.pool.object_extents_m[idx])

    def _tcp_distance(self, base: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        tcp = base @ self.tcp_in_body
        return (tcp[:, :3, 3] - target[:, :3, 3]).norm(dim=-1)

    def observation(self) -> torch.Tensor:
        """Current 38-D observations. Shape: (E, 38)."""
        q = self.twin.joint_positions()
        if self.look_at is not None:
            q = torch.cat([q[:, :12], self.arm_q], 1)
        if self.config.joint_obs_noise_std_rad > 0:
            q = q + self.config.joint_obs_noise_std_rad * torch.randn(q.shape, generator=self.gen)
        return planner_observation(self.twin.base_pose(), self.target_pose, q, self.last_action)

    def masked_depth(self) -> torch.Tensor:
        """The masked wrist depth image of each env (look-at arm, or the ready pose). Shape: (E, 1, H, W)."""
        cfg = self.config.masked_depth
        base = self.twin.base_pose()
        camera = self.look_at.camera_world(base, self.arm_q) if self.look_at is not None else base @ camera_in_body()
        idx = self.pool_idx
        img = render_cylinder_depth(camera, self.pool.object_pose[idx], self.pool.object_extents_m[idx],
                                    _index_supports(self.pool_supports, idx), cfg)
        return add_stereo_noise(img, cfg, self.gen) if self.config.masked_depth_noise else img

    def reachability(self) -> torch.Tensor:
        """RM reachability of each target grasp from the current trunk pose. Shape: (E,)."""
        return self.rm.reachability(target_in_body(self.twin.base_pose(), self.target_pose))

    # ------------------------------------------------------------------ step
    def step(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """One high-level step.

        Args:
            action: normalised 5D actions (clipped to [-1, 1]). Shape: (E, 5).

        Returns:
            obs (E, 38) after auto-reset, reward (E,), done (E,) bool, extras with ``time_outs`` (E,),
            ``final_reachability`` (E,) (reachability at the last step of finished episodes, NaN
            elsewhere), ``final_target_in_body`` (E, 4, 4) (the target grasp in the body frame then,
            NaN elsewhere) and ``log`` (mean reward terms).
        """
        a = action.detach().to(torch.float32).clamp(-1.0, 1.0)
        cmd = command_from_action(a)
        if self.look_at is not None:  # the arm's targets for this step, from where the body starts it (as in the task)
            self.arm_q = self.look_at.step(self.arm_q, self._object_in_body())
        blocked = self._step_twin(cmd)
        base = self.twin.base_pose()
        parts = self._reward_terms(base, a, cmd, blocked)
        weights = (self.config.gorm_weights if self.config.reward == "gorm" else self.config.vbc_weights).as_dict()
        reward = sum(weights[k] * v for k, v in parts.items())
        self.last_last_action, self.last_action = self.last_action, a
        self.episode_length += 1
        done = self.episode_length >= self.config.episode_high_level_steps
        final = torch.full((self.num_envs,), float("nan"))
        final_target = torch.full((self.num_envs, 4, 4), float("nan"))
        ids = torch.nonzero(done).squeeze(1)
        if len(ids):
            final_target[ids] = target_in_body(base[ids], self.target_pose[ids]).to(final_target.dtype)
            final[ids] = self.rm.reachability(final_target[ids])
        log = {f"/planner/{k}": v.mean() for k, v in parts.items()}
        if len(ids):
            log["/planner/final_reachability"] = final[ids].mean()
        self.reset(ids)
        extras = dict(time_outs=done.clone(), final_reachability=final, final_target_in_body=final_target, log=log)
        return self.observation(), reward, done, extras

    def _step_twin(self, cmd: torch.Tensor) -> torch.Tensor:
        """One high-level step of the twin, blocked at obstacles; returns the blocked envs. Shape: (E,) bool."""
        if not self.config.contacts.enabled:
            self.twin.step_high_level(cmd, generator=self.gen)
            return torch.zeros(self.num_envs, dtype=torch.bool)
        state = self.twin.planar_state()
        was_touching = self.touching()
        self.twin.step_high_level(cmd, generator=self.gen)
        blocked = self.touching() & ~was_touching
        self.twin.restore_planar(blocked, state)
        return blocked

    def touching(self) -> torch.Tensor:
        """Whether the body (with the arm at its ready pose) touches the support or the object. Shape: (E,) bool."""
        idx = self.pool_idx
        obstacles = _obstacles(self.config.contacts, _index_supports(self.pool_supports, idx),
                               self.pool.object_pose[idx], self.pool.object_extents_m[idx])
        return self.contacts.touching(self.twin.base_pose(), obstacles)

    def support_contact(self, base: torch.Tensor | None = None) -> torch.Tensor:
        """1 where the body touches the env's support at ``base`` (default: the current pose). Shape: (E,)."""
        base = self.twin.base_pose() if base is None else base
        return terms.support_collision(self.body_spheres, _index_supports(self.pool_supports, self.pool_idx), base)

    def _reward_terms(self, base: torch.Tensor, a: torch.Tensor, cmd: torch.Tensor,
                      blocked: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        blocked = torch.zeros(self.num_envs) if blocked is None else blocked.to(torch.float32)
        rate = terms.action_rate_l2(a, self.last_action)
        acc = terms.action_acceleration_l2(a, self.last_action, self.last_last_action)
        contact = self.support_contact(base)
        if self.config.reward == "gorm":
            return dict(gorm=terms.gorm_reward(self.gorm, base), action_rate_l2=rate, action_acceleration_l2=acc,
                        support_collision=contact, body_blocked=blocked)
        w = self.config.vbc_weights
        dist = self._tcp_distance(base, self.target_pose)
        approach = terms.tcp_approach_progress(self.closest_tcp_m, dist, w.approach_scale_per_m)
        self.closest_tcp_m = torch.minimum(self.closest_tcp_m, dist)
        zero = torch.zeros_like(dist)
        return dict(
            tcp_approach_progress=approach,
            base_heading_cosine=terms.base_heading_cosine(base, self.object_xy),
            base_distance_tanh=terms.base_distance_tanh(base, self.object_xy, w.base_distance_m,
                                                        w.base_distance_scale_per_m),
            stand_still_when_close=terms.stand_still_when_close(cmd, dist, w.close_distance_m, w.still_speed_scale),
            action_rate_l2=rate, action_acceleration_l2=acc, lift=zero, pick_up=zero, support_collision=contact,
            body_blocked=blocked)


__all__ = ["OBS_DIM", "PlannerEnvConfig", "PlannerTwinEnv", "build_gorm", "build_pool"]
