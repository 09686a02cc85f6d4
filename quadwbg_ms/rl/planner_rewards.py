"""Reward terms of the high-level planner, as pure functions of batched tensors.

Two reward sets (per high-level step, weights in the config dataclasses):

* **GORM** (paper §III-D): ``r = exp(-(min d_GORM)^2)`` from ``quadwbg_ms.reach.GORM.reward``,
  plus the same small action-rate / acceleration penalties as the VBC set.
* Both sets: ``support_collision``, 1 while a body sphere (trunk grid and leg columns,
  ``reach.BodySpheres``, the spheres GORM's own feasibility check uses) touches the support box.
  And ``body_blocked``, 1 on a step the twin blocked (``rl.twin_contacts``: the body, arm included,
  would have entered the support or the object); in the task such a step presses the body or the
  arm against the table or the object, which can knock the object off.
* **VBC "w/o GORM"** (the paper's ablation: VBC's approach and assistant rewards): the TCP
  approach term ``tanh(10 max(0, closest-so-far - current))``, base heading cosine, base
  approach ``1 - tanh(2 max(0, d_base - 0.6 m))``, stand-still-when-close and the
  action-rate / acceleration penalties. VBC's lifting and pick-up terms need the grasp module
  and the object's physics, which the kinematic twin does not have: their weights exist
  (``lift``, ``pick_up``) but the twin has no signal for them, so they contribute 0 there;
  in the ManiSkill task they would read ``info["lifted"]`` / ``info["success"]``.

Each term returns one value per env, Shape: (E,); penalties carry negative weights.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch


@dataclass(frozen=True)
class GORMRewardWeights:
    """Weights of the GORM reward set."""

    gorm: float = 1.0
    """``exp(-(min d)^2)``, d = Euclidean (m) + geodesic (rad) distance to the nearest GORM pose."""
    action_rate_l2: float = -0.001
    action_acceleration_l2: float = -0.001
    support_collision: float = 0.0
    """Per step with the body touching the support (:func:`support_collision`); 0 = off (the shipped
    checkpoints were trained without it)."""
    body_blocked: float = 0.0
    """Per step the twin blocked the body at the support or the object; 0 = off."""

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class VBCRewardWeights:
    """Weights of the VBC approach/assistant reward set (the paper's "w/o GORM" policy)."""

    tcp_approach_progress: float = 0.5
    base_heading_cosine: float = 0.25
    base_distance_tanh: float = 0.01
    stand_still_when_close: float = 0.25
    action_rate_l2: float = -0.001
    action_acceleration_l2: float = -0.001
    lift: float = 0.0
    """VBC's lifting term: needs the grasp module; no signal in the twin (see the module docstring)."""
    pick_up: float = 0.0
    """VBC's pick-up bonus: needs the grasp module; no signal in the twin."""
    support_collision: float = 0.0
    """Per step with the body touching the support (:func:`support_collision`); 0 = off."""
    body_blocked: float = 0.0
    """Per step the twin blocked the body at the support or the object; 0 = off."""
    approach_scale_per_m: float = 10.0
    """Slope of the approach term's tanh."""
    base_distance_m: float = 0.6
    """Base-to-object distance the base approach term aims at."""
    base_distance_scale_per_m: float = 2.0
    """Slope of the base approach term's tanh."""
    close_distance_m: float = 0.25
    """TCP-to-target distance below which standing still is rewarded."""
    still_speed_scale: float = 0.2
    """Speed (m/s and rad/s combined) at which the stand-still term has fallen to 1 - tanh(1)."""

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def gorm_reward(gorm, base_pose: torch.Tensor) -> torch.Tensor:
    """``exp(-(min d_GORM)^2)`` (0 for targets without candidates). Shape: (E, 4, 4) -> (E,)."""
    return gorm.reward(base_pose)


def tcp_approach_progress(closest_m: torch.Tensor, current_m: torch.Tensor, scale_per_m: float = 10.0
                          ) -> torch.Tensor:
    """``tanh(scale * max(0, closest-so-far - current))``: rewards new closest TCP distances. Shape: (E,)."""
    return torch.tanh(scale_per_m * (closest_m - current_m).clamp_min(0.0))


def base_heading_cosine(base_pose: torch.Tensor, object_xy_m: torch.Tensor) -> torch.Tensor:
    """Cosine between the body's forward axis and the direction to the object, in the ground plane.

    Shape: (E, 4, 4), (E, 2) -> (E,).
    """
    fwd = base_pose[:, :2, 0]
    to_obj = object_xy_m.to(base_pose) - base_pose[:, :2, 3]
    return (fwd * to_obj).sum(-1) / (fwd.norm(dim=-1) * to_obj.norm(dim=-1)).clamp_min(1e-6)


def base_distance_tanh(base_pose: torch.Tensor, object_xy_m: torch.Tensor, target_m: float = 0.6,
                       scale_per_m: float = 2.0) -> torch.Tensor:
    """``1 - tanh(scale * max(0, d_base - target))``: 1 once the base is within ``target_m``. Shape: (E,)."""
    d = (object_xy_m.to(base_pose) - base_pose[:, :2, 3]).norm(dim=-1)
    return 1.0 - torch.tanh(scale_per_m * (d - target_m).clamp_min(0.0))


def stand_still_when_close(command: torch.Tensor, tcp_distance_m: torch.Tensor, close_m: float = 0.25,
                           speed_scale: float = 0.2) -> torch.Tensor:
    """``1 - tanh(|[vx, vy, yaw rate]| / scale)`` where the TCP is within ``close_m`` of the target, else 0.

    Shape: (E, 5) physical command, (E,) -> (E,).
    """
    speed = command[:, :3].norm(dim=-1)
    return (tcp_distance_m < close_m).to(command) * (1.0 - torch.tanh(speed / speed_scale))


def support_collision(spheres, supports, base_pose: torch.Tensor, margin_m: float = 0.0) -> torch.Tensor:
    """1 where any body sphere at the base pose touches the env's support box, else 0.

    Args:
        spheres: a ``reach.BodySpheres``.
        supports: ``reach.SupportBoxes`` of the envs (E, B).
        base_pose: trunk poses. Shape: (E, 4, 4).
        margin_m: extra clearance counted as contact.

    Returns:
        Shape: (E,).
    """
    from quadwbg_ms.reach.supports import spheres_hit_boxes

    centres, radii = spheres.world(base_pose)
    return spheres_hit_boxes(centres[:, None], radii, supports, margin_m)[:, 0].to(base_pose.dtype)


def action_rate_l2(action: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
    """``|a_t - a_{t-1}|^2`` of the normalised actions. Shape: (E, 5), (E, 5) -> (E,)."""
    return (action - last_action).square().sum(-1)


def action_acceleration_l2(action: torch.Tensor, last_action: torch.Tensor, last_last_action: torch.Tensor
                           ) -> torch.Tensor:
    """``|a_t - 2 a_{t-1} + a_{t-2}|^2`` of the normalised actions. Shape: (E, 5) x 3 -> (E,)."""
    return (action - 2 * last_action + last_last_action).square().sum(-1)


__all__ = ["GORMRewardWeights", "VBCRewardWeights", "action_acceleration_l2", "action_rate_l2",
           "base_distance_tanh", "base_heading_cosine", "gorm_reward", "stand_still_when_close",
           "support_collision", "tcp_approach_progress"]
