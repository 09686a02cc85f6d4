"""Look-at tracking controller: convergence, limits, camera speed, and a scripted body motion."""

from __future__ import annotations

import math

import pytest
import torch

from quadwbg_ms.control.manipulation import LookAtTracker, TrackingConfig, camera_fov_contains
from quadwbg_ms.reach import ArmChain
from quadwbg_ms.reach.so3 import invert_pose, make_pose, rot_z
from quadwbg_ms.robot import spec

SPHERE_CENTRE_M = (0.325, -0.075, 0.625)
"""Tracking sphere of the default camera-frame RM (RMConfig(ee_frame="camera_link")), fixed here
so the tests need no RM build."""
SPHERE_RADIUS_M = 0.187
HALF_FOV_H = math.atan(212 / spec.D415.ir_fx(424))
HALF_FOV_V = math.atan(120 / spec.D415.ir_fx(424))


@pytest.fixture(scope="module")
def tracker():
    return LookAtTracker(ArmChain.from_kinematics(), SPHERE_CENTRE_M, SPHERE_RADIUS_M)


def _ready(n):
    return torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float64).repeat(n, 1)


TARGETS = torch.tensor([[1.0, 0.0, -0.54], [0.8, 0.5, -0.2], [0.9, -0.3, 0.2], [1.2, 0.2, -0.3]], dtype=torch.float64)


def test_converges_into_sphere_looking_at_target(tracker):
    state = tracker.converge(_ready(len(TARGETS)), TARGETS, steps=400)
    final = tracker.step(state.qpos, TARGETS)
    assert (final.pointing_error_rad < 0.02).all(), final.pointing_error_rad
    # within 5 mm of the sphere (one env settles ~1 mm outside, where joint 4 nears its limit)
    assert (final.sphere_distance_m <= 5e-3).all(), final.sphere_distance_m
    cam = tracker.camera_pose(final.qpos)
    assert camera_fov_contains(cam, TARGETS, HALF_FOV_H, HALF_FOV_V, margin_rad=0.1).all()
    assert cam[:, 2, 1].abs().max() < 0.05  # roll levelled: camera y axis horizontal


def test_steps_respect_joint_limits_and_speed_limits(tracker):
    c = tracker.config
    gen = torch.Generator().manual_seed(0)
    targets = torch.rand(16, 3, generator=gen, dtype=torch.float64) * torch.tensor([2.0, 3.0, 2.0]) \
        - torch.tensor([0.0, 1.5, 1.2])  # including targets behind the joints' reach
    q = _ready(16)
    for _ in range(150):
        cam0 = tracker.camera_pose(q)
        state = tracker.step(q, targets)
        cam1 = tracker.camera_pose(state.qpos)
        assert (state.qpos >= tracker.chain.lower - 1e-9).all() and (state.qpos <= tracker.chain.upper + 1e-9).all()
        assert ((state.qpos - q).abs() <= c.max_joint_speed_rad_s * c.control_dt_s + 1e-9).all()
        # camera speed limit (first-order: the step is linear in dq; allow 20 % for curvature)
        speed = (cam1[:, :3, 3] - cam0[:, :3, 3]).norm(dim=-1) / c.control_dt_s
        assert (speed <= 1.2 * c.max_camera_speed_m_s).all(), speed.max()
        q = state.qpos


def test_from_rm_needs_a_camera_map():
    class TcpMap:
        ee_frame = spec.TCP_LINK

    with pytest.raises(ValueError, match="camera_link"):
        LookAtTracker.from_rm(ArmChain.from_kinematics(), TcpMap())


def test_target_stays_in_view_and_camera_in_sphere_over_scripted_body_motion(tracker):
    """Body sways (x, y, yaw, height) at walking-like rates; the target is fixed in the world."""
    dt = tracker.config.control_dt_s
    target_world = torch.tensor([[1.3, 0.2, 0.05]], dtype=torch.float64)

    def body(t):
        pos = torch.tensor([[0.15 * math.sin(0.8 * t), 0.1 * math.sin(1.1 * t), 0.54 + 0.03 * math.sin(2.0 * t)]],
                           dtype=torch.float64)
        return make_pose(rot_z(torch.tensor([0.25 * math.sin(0.6 * t)], dtype=torch.float64)), pos)

    def in_body(t):
        return (invert_pose(body(t)) @ torch.cat([target_world, torch.ones(1, 1, dtype=torch.float64)], 1)[
            :, :, None])[:, :3, 0]

    q = tracker.converge(_ready(1), in_body(0.0), steps=400).qpos
    steps, in_view, in_sphere = 500, 0, 0
    for k in range(steps):  # 10 s at 50 Hz
        tgt = in_body(k * dt)
        state = tracker.step(q, tgt)
        q = state.qpos
        cam = tracker.camera_pose(q)
        in_view += int(camera_fov_contains(cam, in_body((k + 1) * dt), HALF_FOV_H, HALF_FOV_V)[0])
        in_sphere += int((cam[0, :3, 3] - torch.tensor(SPHERE_CENTRE_M, dtype=torch.float64)).norm()
                          <= SPHERE_RADIUS_M + 1e-3)
    assert in_view / steps >= 0.95
    assert in_sphere == steps


def test_config_is_typed_dataclass():
    assert TrackingConfig().max_camera_speed_m_s > 0


def test_feedforward_of_the_body_motion_keeps_the_pointing_error_small(tracker):
    """A body yawing at up to 1.2 rad/s (the planner's turns): with the target's velocity relative to the
    body fed forward (a causal finite difference, as the pick-up evaluation does), the optical axis
    lags the target far less than with the feedback alone (capped at 1 rad/s)."""
    dt = tracker.config.control_dt_s
    target_world = torch.tensor([[1.3, 0.2, 0.05]], dtype=torch.float64)

    def in_body(t):
        pose = make_pose(rot_z(torch.tensor([0.6 * math.sin(2.0 * t)], dtype=torch.float64)),
                         torch.tensor([[0.3 * t, 0.0, 0.54]], dtype=torch.float64))
        return (invert_pose(pose) @ torch.cat([target_world, torch.ones(1, 1, dtype=torch.float64)], 1)[
            :, :, None])[:, :3, 0]

    errors = {}
    for ff in (False, True):
        q = tracker.converge(_ready(1), in_body(0.0), steps=400).qpos
        errs = []
        for k in range(1, 150):  # 3 s
            tgt = in_body(k * dt)
            vel = (tgt - in_body((k - 1) * dt)) / dt if ff else None
            state = tracker.step(q, tgt, vel)
            q = state.qpos
            errs.append(float(state.pointing_error_rad[0]))
        errors[ff] = torch.tensor(errs[25:])  # after the first swing's onset
    assert float(errors[True].mean()) < 0.5 * float(errors[False].mean()), errors
    assert float(errors[True].max()) < 0.1
