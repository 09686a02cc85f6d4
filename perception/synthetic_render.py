"""Synthetic D415 renders of analytic scenes: active-IR stereo pair, RGB, ideal depth, segmentation.

The IR intensity at a pixel is the projected dot pattern sampled along the projector ray
through the seen surface point (with shadowing), plus weak ambient texture and noise, so
SGBM on the pair behaves like active stereo. Transparent solids are invisible to IR light
(camera and projector see the surface behind); specular solids act as IR mirrors, so the
cameras see a virtual image of the scene — both give wrong or missing stereo depth, as real
active stereo does. Ideal depth and segmentation include every solid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .camera import D415_BASELINE_M, d415_intrinsics, invert_transform, pixel_rays
from .frame import Frame
from .synthetic_scene import Scene

__all__ = ["SyntheticRig", "SyntheticView", "look_at", "render_view"]

_LIGHT_DIR_WORLD = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])


def look_at(eye_m: np.ndarray, target_m: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """OpenCV-convention camera pose looking from ``eye_m`` at ``target_m``.

    Returns:
        T_world_from_cam. Shape: (4, 4).
    """
    z = np.asarray(target_m, float) - np.asarray(eye_m, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye_m
    return T


@dataclass
class SyntheticRig:
    """Geometry and noise of the simulated wrist D415."""

    width: int = 424
    """Image width of IR and RGB cameras, pixels."""
    height: int = 240
    """Image height, pixels."""
    baseline_m: float = D415_BASELINE_M
    """IR-left to IR-right distance along +x, metres."""
    rgb_offset_x_m: float = -0.0175
    """RGB camera position along x of the IR-left frame, metres."""
    projector_offset_x_m: float = 0.5 * D415_BASELINE_M
    """Projector position along x of the IR-left frame, metres (between the IR cameras)."""
    dot_density: float = 0.12
    """Fraction of projector pattern pixels that are dots."""
    ir_noise_std: float = 2.0
    """Gaussian noise on IR intensities (0–255 scale)."""
    rgb_noise_std: float = 2.0
    """Gaussian noise on RGB intensities (0–255 scale)."""
    pattern_seed: int = 7
    """Seed of the dot pattern (fixed per device, as on the real D415)."""
    _pattern: np.ndarray | None = field(default=None, init=False, repr=False)

    @property
    def K(self) -> np.ndarray:
        """Intrinsics shared by IR and RGB cameras. Shape: (3, 3)."""
        return d415_intrinsics(self.width, self.height)

    @property
    def K_projector(self) -> np.ndarray:
        """Projector intrinsics: 1.5x pixel density over a slightly wider field. Shape: (3, 3)."""
        Kp = self.K.copy()
        Kp[:2] *= 1.5
        Kp[0, 0] *= 0.8
        Kp[1, 1] *= 0.8
        return Kp

    @property
    def T_rgb_from_irleft(self) -> np.ndarray:
        """Extrinsic from the IR-left frame to the RGB frame. Shape: (4, 4)."""
        T = np.eye(4)
        T[0, 3] = -self.rgb_offset_x_m
        return T

    def pattern(self) -> np.ndarray:
        """Blurred random dot pattern in projector pixels, float32 in [0, 1]."""
        if self._pattern is None:
            rng = np.random.default_rng(self.pattern_seed)
            h, w = int(self.height * 1.5), int(self.width * 1.5)
            dots = (rng.random((h, w)) < self.dot_density).astype(np.float32)
            dots *= rng.uniform(0.6, 1.0, (h, w)).astype(np.float32)
            blurred = cv2.GaussianBlur(dots, (0, 0), 0.7)
            self._pattern = blurred / max(float(blurred.max()), 1e-6)
        return self._pattern


@dataclass
class SyntheticView:
    """One rendered frame with its ground truth."""

    frame: Frame
    """Sensor frame exactly as the pipeline receives it."""
    depth_gt_m: np.ndarray
    """Ideal z-depth in the IR-left view, 0 = nothing. Shape: (H, W)."""
    seg_gt: np.ndarray
    """Object id per IR-left pixel (0 = background). Shape: (H, W)."""
    seg_gt_rgb: np.ndarray
    """Object id per RGB pixel. Shape: (H, W)."""
    T_world_from_irleft: np.ndarray
    """Camera pose used for the render. Shape: (4, 4)."""


def _texture(points: np.ndarray, seed: int, contrast: float) -> np.ndarray:
    """Smooth procedural texture in about [1 - contrast, 1 + contrast]. Shape: (P,)."""
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(6, 3))
    k *= (2 * np.pi / rng.uniform(0.015, 0.05, size=6))[:, None] / np.linalg.norm(k, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, 6)
    return 1.0 + contrast * np.sin(points @ k.T + phase).mean(axis=1) * 1.6


def _sample_bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float image at pixel coordinates (0 outside). Shape: (P,)."""
    n = u.size
    cols = 1024
    pad = (-n) % cols
    mu = np.pad(u.astype(np.float32), (0, pad), constant_values=-10.0).reshape(-1, cols)
    mv = np.pad(v.astype(np.float32), (0, pad), constant_values=-10.0).reshape(-1, cols)
    out = cv2.remap(image, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return out.ravel()[:n]


class _Caster:
    """Ray casts and shading helpers bound to one scene and rig."""

    def __init__(self, scene: Scene, rig: SyntheticRig, T_world_from_irleft: np.ndarray):
        self.scene, self.rig = scene, rig
        self.T_w_l = T_world_from_irleft
        T_l_p = np.eye(4)
        T_l_p[0, 3] = rig.projector_offset_x_m
        self.T_w_p = T_world_from_irleft @ T_l_p
        self.T_p_w = invert_transform(self.T_w_p)
        self.ir_albedo = np.array([p.ir_albedo for p in scene.primitives] + [0.0])
        self.material = [p.material for p in scene.primitives]

    def camera_rays(self, T_world_from_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rays = pixel_rays(self.rig.K, self.rig.height, self.rig.width).reshape(-1, 3)
        norm = np.linalg.norm(rays, axis=1)
        dirs = (rays / norm[:, None]) @ T_world_from_cam[:3, :3].T
        return T_world_from_cam[:3, 3], dirs, 1.0 / norm  # z-depth = t * cos

    def ir_diffuse(self, points: np.ndarray, normals: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Dot-pattern irradiance times IR albedo at surface points (no mirror)."""
        proj_o = self.T_w_p[:3, 3]
        to_p = proj_o - points
        dist = np.linalg.norm(to_p, axis=1)
        ldir = to_p / np.maximum(dist, 1e-9)[:, None]
        shadow = self.scene.cast(proj_o, -ldir, skip_transparent=True)
        lit = (shadow.t_m >= dist - 2e-3) & (index >= 0)
        pp = points @ self.T_p_w[:3, :3].T + self.T_p_w[:3, 3]
        Kp = self.rig.K_projector
        z = np.where(pp[:, 2] > 1e-6, pp[:, 2], 1.0)
        mu = (Kp[0, 0] * pp[:, 0] / z + Kp[0, 2]).astype(np.float32)
        mv = (Kp[1, 1] * pp[:, 1] / z + Kp[1, 2]).astype(np.float32)
        dots = _sample_bilinear(self.rig.pattern(), mu, mv)
        cos = np.clip(np.einsum("ij,ij->i", normals, ldir), 0.0, 1.0)
        falloff = np.clip((0.5 / np.maximum(dist, 1e-3)) ** 2, 0.0, 4.0)
        albedo = self.ir_albedo[index]
        ambient = 0.12 * _texture(points, 99, 0.3)
        return albedo * (ambient + 1.4 * dots * cos * falloff * lit)

    def ir_image(self, T_world_from_cam: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        o, d, _ = self.camera_rays(T_world_from_cam)
        hits = self.scene.cast(o, d, skip_transparent=True)
        t = np.where(np.isfinite(hits.t_m), hits.t_m, 0.0)
        pts = o + d * t[:, None]
        val = self.ir_diffuse(pts, hits.normal, hits.index)
        spec = np.isin(hits.index, [i for i, m in enumerate(self.material) if m == "specular"])
        if spec.any():
            n = hits.normal[spec]
            dr = d[spec] - 2.0 * np.einsum("ij,ij->i", d[spec], n)[:, None] * n
            bounce_val = np.zeros(spec.sum())
            for idx in np.unique(hits.index[spec]):
                sel = hits.index[spec] == idx
                b = self.scene.cast(pts[spec][sel] + 1e-4 * n[sel], dr[sel], skip_transparent=True,
                                    skip_index=int(idx))
                tb = np.where(np.isfinite(b.t_m), b.t_m, 0.0)
                q = pts[spec][sel] + dr[sel] * tb[:, None]
                bounce_val[sel] = self.ir_diffuse(q, b.normal, b.index)
            val[spec] = 0.1 * val[spec] + 0.85 * bounce_val
        img = 255.0 * val + rng.normal(0.0, self.rig.ir_noise_std, val.shape)
        return np.clip(img, 0, 255).astype(np.uint8).reshape(self.rig.height, self.rig.width)

    def rgb_image(self, T_world_from_cam: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        o, d, _ = self.camera_rays(T_world_from_cam)
        hits = self.scene.cast(o, d)
        colour = self._shade_rgb(o, d, hits)
        trans = np.isin(hits.index, [i for i, m in enumerate(self.material) if m == "transparent"])
        if trans.any():
            behind = self.scene.cast(o, d[trans], skip_transparent=True)
            sub = type(hits)(hits.t_m[trans], hits.normal[trans], hits.index[trans])
            colour[trans] = 0.35 * self._shade_rgb(o, d[trans], sub) + 0.65 * self._shade_rgb(o, d[trans], behind)
        img = 255.0 * colour + rng.normal(0.0, self.rig.rgb_noise_std, colour.shape)
        ids = np.append(self.scene.object_ids(), 0)[hits.index]
        h, w = self.rig.height, self.rig.width
        return np.clip(img, 0, 255).astype(np.uint8).reshape(h, w, 3), ids.reshape(h, w)

    def _shade_rgb(self, o: np.ndarray, d: np.ndarray, hits) -> np.ndarray:
        colour = np.zeros((d.shape[0], 3))
        t = np.where(np.isfinite(hits.t_m), hits.t_m, 0.0)
        pts = o + d * t[:, None]
        lam = 0.45 + 0.55 * np.clip(hits.normal @ _LIGHT_DIR_WORLD, 0.0, 1.0)
        for i, p in enumerate(self.scene.primitives):
            sel = hits.index == i
            if sel.any():
                tex = _texture(pts[sel], p.texture_seed, 0.35 if p.kind == "plane" else 0.2)
                colour[sel] = np.asarray(p.colour_rgb)[None] * (lam[sel] * tex)[:, None]
        return np.clip(colour, 0.0, 1.0)


def render_view(scene: Scene, rig: SyntheticRig, T_world_from_irleft: np.ndarray, seed: int = 0,
                T_world_from_base: np.ndarray | None = None) -> SyntheticView:
    """Render the wrist D415 at one pose.

    Args:
        scene: Analytic scene.
        rig: Camera geometry and noise.
        T_world_from_irleft: Pose of the IR-left (depth) camera, OpenCV convention. Shape: (4, 4).
        seed: Seed of the image noise.
        T_world_from_base: Robot body pose, used to fill ``Frame.T_base_from_cam``;
            identity (body = world) if omitted.

    Returns:
        The frame plus ideal depth and segmentation.
    """
    rng = np.random.default_rng(seed)
    caster = _Caster(scene, rig, T_world_from_irleft)
    T_l_r = np.eye(4)
    T_l_r[0, 3] = rig.baseline_m
    ir_left = caster.ir_image(T_world_from_irleft, rng)
    ir_right = caster.ir_image(T_world_from_irleft @ T_l_r, rng)
    T_w_rgb = T_world_from_irleft @ invert_transform(rig.T_rgb_from_irleft)
    rgb, seg_rgb = caster.rgb_image(T_w_rgb, rng)
    o, d, cos = caster.camera_rays(T_world_from_irleft)
    hits = scene.cast(o, d)
    depth = np.where(np.isfinite(hits.t_m), hits.t_m * cos, 0.0).astype(np.float32)
    seg = np.append(scene.object_ids(), 0)[hits.index].reshape(rig.height, rig.width)
    T_base = np.eye(4) if T_world_from_base is None else T_world_from_base
    frame = Frame(rgb=rgb, ir_left=ir_left, ir_right=ir_right, K_ir=rig.K, K_rgb=rig.K,
                  T_rgb_from_irleft=rig.T_rgb_from_irleft,
                  T_base_from_cam=invert_transform(T_base) @ T_world_from_irleft, baseline_m=rig.baseline_m,
                  gravity_base=T_base[:3, :3].T @ np.array([0.0, 0.0, -1.0]))
    return SyntheticView(frame, depth.reshape(rig.height, rig.width), seg, seg_rgb, T_world_from_irleft)
