"""Analytic scenes (plane, box, cylinder, sphere) and a vectorised ray caster.

Used by the tests and the benchmark to produce ideal depth and ground-truth
segmentation with known geometry. Pure numpy; world frame is z-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = ["Primitive", "Scene", "RayHits", "plane", "box", "cylinder", "sphere"]

Material = Literal["opaque", "transparent", "specular"]
_NO_HIT = np.inf


@dataclass(frozen=True)
class Primitive:
    """One analytic solid in the world frame."""

    kind: Literal["plane", "box", "cylinder", "sphere"]
    """Shape type."""
    centre_m: np.ndarray
    """Centre (plane: a point on it), metres. Shape: (3,)."""
    R_world_from_local: np.ndarray = field(default_factory=lambda: np.eye(3))
    """Orientation; cylinders have their axis along local z, planes their normal. Shape: (3, 3)."""
    size_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """box: half extents (3); cylinder: (radius, half length, 0); sphere: (radius, 0, 0)."""
    colour_rgb: tuple[float, float, float] = (0.6, 0.6, 0.6)
    """Diffuse albedo in [0, 1] for the RGB render."""
    ir_albedo: float = 0.8
    """Diffuse albedo in the IR band."""
    material: Material = "opaque"
    """opaque, transparent (IR and the projector see through it) or specular (mirror-like in IR)."""
    object_id: int = 0
    """Segmentation id (0 = background / support plane)."""
    texture_seed: int = 0
    """Seed of the procedural colour texture."""


def plane(height_m: float = 0.0, **kw) -> Primitive:
    """Horizontal plane ``z = height_m`` (the floor or a support)."""
    return Primitive("plane", np.array([0.0, 0.0, height_m]), **kw)


def box(centre_m, half_extents_m, yaw_rad: float = 0.0, **kw) -> Primitive:
    """Box with the given half extents, rotated by ``yaw_rad`` about world z."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Primitive("box", np.asarray(centre_m, float), R, np.asarray(half_extents_m, float), **kw)


def cylinder(centre_m, radius_m: float, half_length_m: float, axis=(0.0, 0.0, 1.0), **kw) -> Primitive:
    """Capped cylinder whose axis points along ``axis`` (world frame)."""
    z = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    return Primitive("cylinder", np.asarray(centre_m, float), R, np.array([radius_m, half_length_m, 0.0]), **kw)


def sphere(centre_m, radius_m: float, **kw) -> Primitive:
    """Sphere of the given radius."""
    return Primitive("sphere", np.asarray(centre_m, float), np.eye(3), np.array([radius_m, 0.0, 0.0]), **kw)


@dataclass
class RayHits:
    """Nearest intersections of a batch of rays."""

    t_m: np.ndarray
    """Ray parameter (distance along unit rays), inf = no hit. Shape: (P,)."""
    normal: np.ndarray
    """Outward unit surface normal at the hit (world). Shape: (P, 3)."""
    index: np.ndarray
    """Index of the hit primitive in ``Scene.primitives``, -1 = no hit. Shape: (P,)."""


def _intersect(p: Primitive, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intersect rays (world) with one primitive; returns (t, normal_world)."""
    R = p.R_world_from_local
    ol = (o - p.centre_m) @ R  # local origins, (P, 3) or (3,)
    dl = d @ R
    ol = np.broadcast_to(ol, dl.shape)
    n_local = np.zeros_like(dl)
    with np.errstate(divide="ignore", invalid="ignore"):
        if p.kind == "plane":
            t = -ol[:, 2] / dl[:, 2]
            t = np.where(t > 1e-6, t, _NO_HIT)
            n_local[:, 2] = 1.0
        elif p.kind == "sphere":
            r = p.size_m[0]
            b = np.einsum("ij,ij->i", ol, dl)
            c = np.einsum("ij,ij->i", ol, ol) - r * r
            disc = b * b - c
            sq = np.sqrt(np.maximum(disc, 0.0))
            t0, t1 = -b - sq, -b + sq
            t = np.where(t0 > 1e-6, t0, np.where(t1 > 1e-6, t1, _NO_HIT))
            t = np.where(disc >= 0, t, _NO_HIT)
            n_local = ol + np.where(np.isfinite(t), t, 0.0)[:, None] * dl
            n_local /= r
        elif p.kind == "box":
            h = p.size_m
            inv = 1.0 / dl
            t_lo = (-h - ol) * inv
            t_hi = (h - ol) * inv
            tmin = np.minimum(t_lo, t_hi)
            tmax = np.maximum(t_lo, t_hi)
            t_near = tmin.max(axis=1)
            t_far = tmax.min(axis=1)
            hit = (t_near <= t_far) & (t_far > 1e-6)
            t = np.where(hit, np.where(t_near > 1e-6, t_near, t_far), _NO_HIT)
            axis = np.argmax(tmin, axis=1)
            rows = np.arange(len(t))
            n_local[rows, axis] = -np.sign(dl[rows, axis])
        elif p.kind == "cylinder":
            r, hl = p.size_m[0], p.size_m[1]
            a = dl[:, 0] ** 2 + dl[:, 1] ** 2
            b = ol[:, 0] * dl[:, 0] + ol[:, 1] * dl[:, 1]
            c = ol[:, 0] ** 2 + ol[:, 1] ** 2 - r * r
            disc = b * b - a * c
            sq = np.sqrt(np.maximum(disc, 0.0))
            cands = []
            for sgn in (-1.0, 1.0):
                ts = (-b + sgn * sq) / a
                zs = ol[:, 2] + ts * dl[:, 2]
                ok = (disc >= 0) & (ts > 1e-6) & (np.abs(zs) <= hl)
                cands.append(np.where(ok, ts, _NO_HIT))
            for cap in (-hl, hl):
                tc = (cap - ol[:, 2]) / dl[:, 2]
                xc = ol[:, 0] + tc * dl[:, 0]
                yc = ol[:, 1] + tc * dl[:, 1]
                ok = (tc > 1e-6) & (xc**2 + yc**2 <= r * r)
                cands.append(np.where(ok, tc, _NO_HIT))
            tall = np.stack(cands, axis=1)
            which = np.argmin(tall, axis=1)
            t = tall[np.arange(len(which)), which]
            hitp = ol + np.where(np.isfinite(t), t, 0.0)[:, None] * dl
            side = which < 2
            n_local[:, 0] = np.where(side, hitp[:, 0] / r, 0.0)
            n_local[:, 1] = np.where(side, hitp[:, 1] / r, 0.0)
            n_local[:, 2] = np.where(side, 0.0, np.where(which == 2, -1.0, 1.0))
        else:  # pragma: no cover - guarded by Literal
            raise ValueError(p.kind)
    t = np.where(np.isfinite(t), t, _NO_HIT)
    return t, n_local @ R.T


def _bounding_radius(p: Primitive) -> float:
    if p.kind == "box":
        return float(np.linalg.norm(p.size_m)) + 1e-6
    if p.kind == "cylinder":
        return float(np.hypot(p.size_m[0], p.size_m[1])) + 1e-6
    return float(p.size_m[0]) + 1e-6


@dataclass
class Scene:
    """A list of primitives; the first plane usually is the support."""

    primitives: list[Primitive]
    """Solids of the scene."""

    def cast(self, origin: np.ndarray, dirs: np.ndarray, skip_transparent: bool = False,
             skip_index: int | None = None) -> RayHits:
        """Nearest hit of every ray.

        Args:
            origin: Common ray origin (world), or per-ray origins. Shape: (3,) or (P, 3).
            dirs: Unit ray directions (world). Shape: (P, 3).
            skip_transparent: Ignore transparent primitives (what IR light and the
                projector "see").
            skip_index: Ignore one primitive (used for mirror bounces).

        Returns:
            The nearest hits.
        """
        n = dirs.shape[0]
        best_t = np.full(n, _NO_HIT)
        best_n = np.zeros((n, 3))
        best_i = np.full(n, -1, dtype=np.int64)
        for i, p in enumerate(self.primitives):
            if (skip_transparent and p.material == "transparent") or i == skip_index:
                continue
            if p.kind == "plane":
                rows = np.arange(n)
                t, nrm = _intersect(p, origin, dirs)
            else:  # bounding-sphere culling: only rays passing near the solid
                oc = p.centre_m - origin
                along = oc @ dirs.T if oc.ndim == 1 else np.einsum("ij,ij->i", oc, dirs)
                dist2 = (np.einsum("ij,ij->i", oc, oc) if oc.ndim == 2 else oc @ oc) - along**2
                r_b = _bounding_radius(p)
                rows = np.nonzero((dist2 <= r_b * r_b) & (along > -r_b))[0]
                if rows.size == 0:
                    continue
                o_sub = origin if np.ndim(origin) == 1 else origin[rows]
                t, nrm = _intersect(p, o_sub, dirs[rows])
            closer = t < best_t[rows]
            sel = rows[closer]
            best_t[sel] = t[closer]
            best_n[sel] = nrm[closer]
            best_i[sel] = i
        return RayHits(best_t, best_n, best_i)

    def object_ids(self) -> np.ndarray:
        """Segmentation id of every primitive. Shape: (num_primitives,)."""
        return np.array([p.object_id for p in self.primitives], dtype=np.int32)
