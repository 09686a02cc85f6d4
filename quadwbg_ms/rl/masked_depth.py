"""The masked wrist depth image of the paper's reachability ablation ("masked depth" policy).

The baseline policy sees, instead of the target grasp pose, the wrist camera's depth image with
everything but the target masked out (paper §IV-C, Table IV). Here the image is a low-resolution
(``MaskedDepthConfig.width`` x ``height``, default 48 x 27) min-pooling of the IR-left camera's
depth at 424 x 240 (the D415 intrinsics, same field of view): each pixel holds the nearest target
depth within its cell, 0 where the cell has none, so a far object of a few source pixels still
shows. Values are metres along the optical axis.

The camera: with ``look_at`` (default) the manipulation module's tracking phase runs, as on the
robot while the body approaches: :class:`LookAtArm` steps the
:class:`~quadwbg_ms.control.manipulation.tracking.LookAtTracker` (tracking sphere of the camera RM)
8 control steps per high-level step towards the object's centre, starting from the ready pose,
so the target stays in view where the arm can turn to it and the arm joints in the observation
carry its bearing. Without it the arm stays at ``spec.ARM_READY_QPOS`` and the camera looks 0.8 rad
down, seeing the floor only 0.4-1.5 m ahead.

* **Twin** (training, no renderer): :func:`render_cylinder_depth` casts ``supersample`` x
  ``supersample`` rays per pixel (min-pooled) against the object as an upright cylinder (the
  Cup instances' bounding cylinder: radius half the x extent, height the z extent; the reach
  table is Cup only) and against the support box, which occludes it; :func:`add_stereo_noise`
  adds depth noise growing with depth squared and random holes, a rough stand-in for
  active-stereo errors (not fitted).
* **ManiSkill** (evaluation): :func:`downsample_masked_depth` min-pools the renderer's ideal
  depth under the ground-truth target mask into the same cells. Mask and depth are
  privileged there, as the pose policies' annotation-model targets are in the same table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from quadwbg_ms.reach.supports import SupportBoxes
from quadwbg_ms.robot import spec

SOURCE_WIDTH, SOURCE_HEIGHT = 424, 240
"""The full-resolution depth the image is sampled from (the wrist camera at ``424x240``)."""


@dataclass(frozen=True)
class MaskedDepthConfig:
    """Size and noise of the masked depth image."""

    width: int = 48
    height: int = 27
    supersample: int = 2
    """Rays per pixel and axis on the twin (their nearest hit is the pixel's depth)."""
    depth_noise_m: float = 0.002
    """Depth noise std at 1 m; it grows with depth squared (stereo: error ~ z^2 / (f b))."""
    hole_probability: float = 0.15
    """Share of target pixels dropped to 0 (stereo holes)."""
    look_at: bool = True
    """The arm tracks the object (``LookAtArm``); False: the arm holds the ready pose."""
    tracking_steps_per_high_level: int = 8
    """Look-at control steps per high-level step (the planner's 8 control steps)."""


INITIAL_TRACKING_STEPS = 150
"""Look-at control steps at a reset (3 s, at most ~3 rad of turn): the first view, in which the
target is annotated."""


def _ir_left_offset() -> torch.Tensor:
    offset = torch.eye(4)
    offset[1, 3] = spec.D415.ir_left_y_m
    return offset


class LookAtArm:
    """The tracking phase for the masked-depth planner, batched: arm joints that keep the wrist camera
    on a target point (module docstring).

    Args:
        config: image settings (``tracking_steps_per_high_level``).
    """

    def __init__(self, config: MaskedDepthConfig = MaskedDepthConfig()):
        from quadwbg_ms.control.manipulation.tracking import LookAtTracker
        from quadwbg_ms.reach import ArmChain, RMConfig, load_or_build

        chain = ArmChain.from_kinematics(dtype=torch.float64)
        self.tracker = LookAtTracker.from_rm(chain, load_or_build(RMConfig(ee_frame=spec.CAMERA_LINK), progress=False))
        self.steps = config.tracking_steps_per_high_level
        self.ready = torch.as_tensor(np.asarray(spec.ARM_READY_QPOS), dtype=torch.float32)

    def first_view(self, target_body_m: torch.Tensor) -> torch.Tensor:
        """Arm joints of the first view at a reset: ``INITIAL_TRACKING_STEPS`` look-at steps from the
        ready pose. Shape: (E, 3) -> (E, 6)."""
        return self.step(self.ready.expand(target_body_m.shape[0], 6), target_body_m, INITIAL_TRACKING_STEPS)

    def step(self, q: torch.Tensor, target_body_m: torch.Tensor, steps: int | None = None) -> torch.Tensor:
        """Arm joints after ``steps`` (default: one high-level step of) look-at control steps.

        Shape: (E, 6), (E, 3) -> (E, 6)."""
        q = q.to(torch.float64)
        for _ in range(self.steps if steps is None else steps):
            q = self.tracker.step(q, target_body_m).qpos
        return q.to(torch.float32)

    def camera_world(self, base_pose: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """The IR-left camera (camera_link axes) in the world. Shape: (E, 4, 4), (E, 6) -> (E, 4, 4)."""
        return base_pose @ self.tracker.camera_pose(q).to(torch.float32) @ _ir_left_offset()


def object_centre(object_pose: torch.Tensor, object_extents_m: torch.Tensor) -> torch.Tensor:
    """Centre of objects whose frame is the bottom centre. Shape: (E, 4, 4), (E, 3) -> (E, 3)."""
    return object_pose[:, :3, 3] + object_pose[:, :3, 2] * (object_extents_m[:, 2:3] / 2)


def points_in_frame(pose: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """World points expressed in frames ``pose``, ``R^T (p - t)``. Shape: (E, 4, 4), (E, 3) -> (E, 3)."""
    return ((points - pose[:, :3, 3])[:, None] @ pose[:, :3, :3])[:, 0]


def object_centre_in_body(base_pose: torch.Tensor, object_pose: torch.Tensor, object_extents_m: torch.Tensor
                          ) -> torch.Tensor:
    """The look-at target: object centres in the body frame. Shape: (E, 4, 4), (E, 4, 4), (E, 3) -> (E, 3)."""
    return points_in_frame(base_pose, object_centre(object_pose, object_extents_m))


@lru_cache(maxsize=1)
def camera_in_body() -> torch.Tensor:
    """The IR-left camera (``camera_link`` axes: x forward, y left, z up) in the body frame, arm at
    the ready pose (pinocchio FK). Shape: (4, 4)."""
    from quadwbg_ms.robot.kinematics import ArmKinematics

    link = ArmKinematics(ee_frame=spec.CAMERA_LINK).fk(np.asarray(spec.ARM_READY_QPOS, float))
    return torch.as_tensor(link, dtype=torch.float32) @ _ir_left_offset()


def ray_directions(config: MaskedDepthConfig) -> torch.Tensor:
    """Ray directions in the camera_link frame, scaled to x = 1 (so the ray parameter is the depth),
    ``supersample`` per pixel and axis. Shape: (H * S, W * S, 3)."""
    fx = spec.D415.ir_fx(SOURCE_WIDTH)
    k = config.supersample
    fx_lo, fy_lo = fx * config.width * k / SOURCE_WIDTH, fx * config.height * k / SOURCE_HEIGHT
    u = (torch.arange(config.width * k) + 0.5 - config.width * k / 2) / fx_lo
    v = (torch.arange(config.height * k) + 0.5 - config.height * k / 2) / fy_lo
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([torch.ones_like(uu), -uu, -vv], dim=-1)  # image right = -y, image down = -z


def _box_hit(o: torch.Tensor, d: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Entry parameter of rays (box frame) into centred boxes of half sizes; inf on a miss. Shape: (N, 3) x3 -> (N,)."""
    safe = torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)
    t1, t2 = (-half - o) / safe, (half - o) / safe
    near = torch.minimum(t1, t2).amax(-1)
    far = torch.maximum(t1, t2).amin(-1)
    hit = (far >= near.clamp(min=0.0)) & (far > 0)
    return torch.where(hit, near.clamp(min=0.0), torch.full_like(near, float("inf")))


def _cylinder_hit(o: torch.Tensor, d: torch.Tensor, radius: torch.Tensor, height: torch.Tensor) -> torch.Tensor:
    """First positive hit of rays (object frame: z up, base at z = 0) with upright closed cylinders; inf
    on a miss. Shape: (N, 3), (N, 3), (N,), (N,) -> (N,)."""
    inf = torch.full(d.shape[:-1], float("inf"))
    r2 = radius**2
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - r2
    disc = b**2 - 4 * a * c
    root = torch.sqrt(disc.clamp(min=0.0))
    side = inf
    for sign in (-1.0, 1.0):  # the nearer root first; keep the first one inside the height range and ahead
        t = (-b + sign * root) / (2 * a.clamp(min=1e-12))
        z = o[:, 2] + t * d[:, 2]
        ok = (disc >= 0) & (a > 1e-12) & (t > 0) & (z >= 0) & (z <= height)
        side = torch.where(ok & torch.isinf(side), t, side)
    caps = inf
    dz = torch.where(d[:, 2].abs() < 1e-9, torch.full_like(d[:, 2], 1e-9), d[:, 2])
    for plane in (torch.zeros_like(height), height):
        t = (plane - o[:, 2]) / dz
        x, y = o[:, 0] + t * d[:, 0], o[:, 1] + t * d[:, 1]
        caps = torch.minimum(caps, torch.where((t > 0) & (x**2 + y**2 <= r2), t, inf))
    return torch.minimum(side, caps)


def _in_frame(pose: torch.Tensor, origin: torch.Tensor, dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World rays (N, 3) origins and directions expressed in per-ray frames ``pose`` (N, 4, 4)."""
    return points_in_frame(pose, origin), (dirs[:, None] @ pose[:, :3, :3])[:, 0]


def render_cylinder_depth(camera_pose: torch.Tensor, object_pose: torch.Tensor, object_extents_m: torch.Tensor,
                          supports: SupportBoxes | None = None, config: MaskedDepthConfig = MaskedDepthConfig()
                          ) -> torch.Tensor:
    """Masked depth of upright cylindrical objects seen by cameras (module docstring).

    Only the (env, ray) pairs whose ray passes within the object's bounding sphere (plus a pixel)
    are intersected, so the cost follows the object's image area, not the image size.

    Args:
        camera_pose: camera_link-axes camera poses in the world. Shape: (E, 4, 4).
        object_pose: object frames (bottom centre, z up). Shape: (E, 4, 4).
        object_extents_m: bounding box sizes (radius = x / 2, height = z). Shape: (E, 3).
        supports: boxes that occlude the object (e.g. the table it stands on); None: none.
        config: image size.

    Returns:
        Depth in metres along the optical axis, 0 where no ray of a pixel hits the object unoccluded
        within the D415's range. Shape: (E, 1, H, W).
    """
    e, k = camera_pose.shape[0], config.supersample
    dirs_cam = ray_directions(config).reshape(-1, 3)  # (P, 3), x = 1
    unit = dirs_cam / dirs_cam.norm(dim=-1, keepdim=True)
    radius = torch.sqrt((object_extents_m[:, 0] / 2) ** 2 + (object_extents_m[:, 2] / 2) ** 2)
    local = points_in_frame(camera_pose, object_centre(object_pose, object_extents_m))  # camera_link axes
    dist = local.norm(dim=-1).clamp(min=1e-6)
    pixel_rad = SOURCE_WIDTH / (config.width * spec.D415.ir_fx(SOURCE_WIDTH))  # one low-res pixel
    half_angle = torch.asin((radius / dist).clamp(max=1.0)) + pixel_rad
    inside = dist <= radius
    cand = ((local / dist[:, None]) @ unit.T > torch.cos(half_angle.clamp(max=math.pi))[:, None]) | inside[:, None]
    env, ray = torch.nonzero(cand, as_tuple=True)
    out = torch.full((e * config.height * config.width,), float("inf"))
    if len(env):
        dirs = (dirs_cam[ray][:, None] @ camera_pose[env, :3, :3].transpose(1, 2))[:, 0]  # world, axis part 1
        origin = camera_pose[env, :3, 3]
        o, d = _in_frame(object_pose[env], origin, dirs)
        ext = object_extents_m[env]
        t = _cylinder_hit(o, d, ext[:, 0] / 2, ext[:, 2])
        if supports is not None:
            for box in range(supports.pose.shape[1]):
                ob, db = _in_frame(supports.pose[env, box], origin, dirs)
                tb = _box_hit(ob, db, supports.half_extents_m[env, box])
                occluded = supports.valid[env, box] & (tb < t - 1e-4)
                t = torch.where(occluded, torch.full_like(t, float("inf")), t)
        ok = torch.isfinite(t) & (t >= spec.D415.near_m) & (t <= spec.D415.far_m)
        row, col = ray // (config.width * k) // k, ray % (config.width * k) // k  # the pixel of each ray
        cell = (env * config.height + row) * config.width + col
        out = out.scatter_reduce(0, cell[ok], t[ok], reduce="amin")  # the nearest hit of the pixel's rays
    out = torch.where(torch.isfinite(out), out, torch.zeros_like(out))
    return out.reshape(e, 1, config.height, config.width)


def add_stereo_noise(depth: torch.Tensor, config: MaskedDepthConfig, generator: torch.Generator | None = None
                     ) -> torch.Tensor:
    """Depth noise (std ``depth_noise_m`` x depth^2) and holes on the target pixels. Shape kept."""
    on = depth > 0
    noise = torch.randn(depth.shape, generator=generator) * config.depth_noise_m * depth**2
    keep = torch.rand(depth.shape, generator=generator) >= config.hole_probability
    return torch.where(on & keep, depth + noise, torch.zeros_like(depth))


def downsample_masked_depth(depth_m: np.ndarray, mask: np.ndarray, config: MaskedDepthConfig = MaskedDepthConfig()
                            ) -> torch.Tensor:
    """The masked depth image from a full-resolution render: the nearest target depth in each cell.

    Args:
        depth_m: IR-left depth in metres at 424 x 240 (outside the D415's range: no depth). Shape: (240, 424).
        mask: target pixels. Shape: (240, 424) bool.
        config: image size.

    Returns:
        Shape: (1, 1, H, W).
    """
    if depth_m.shape != (SOURCE_HEIGHT, SOURCE_WIDTH) or mask.shape != depth_m.shape:
        raise ValueError(f"expected depth and mask of shape {(SOURCE_HEIGHT, SOURCE_WIDTH)}, got "
                         f"{depth_m.shape} and {mask.shape} (render the wrist camera at 424x240)")
    d = torch.as_tensor(np.asarray(depth_m, np.float32))
    on = torch.as_tensor(mask) & (d >= spec.D415.near_m) & (d <= spec.D415.far_m)
    rows = torch.arange(SOURCE_HEIGHT) * config.height // SOURCE_HEIGHT
    cols = torch.arange(SOURCE_WIDTH) * config.width // SOURCE_WIDTH
    cell = (rows[:, None] * config.width + cols[None, :])[on]
    out = torch.full((config.height * config.width,), float("inf"))
    out = out.scatter_reduce(0, cell, d[on], reduce="amin")
    out = torch.where(torch.isfinite(out), out, torch.zeros_like(out))
    return out.reshape(1, 1, config.height, config.width)


__all__ = ["INITIAL_TRACKING_STEPS", "LookAtArm", "MaskedDepthConfig", "add_stereo_noise", "camera_in_body",
           "downsample_masked_depth", "object_centre", "object_centre_in_body", "points_in_frame", "ray_directions",
           "render_cylinder_depth"]
