"""The closed-form leg IK agrees with the pinocchio model of the URDF and with robot.legs."""

from __future__ import annotations

import numpy as np
import torch

from quadwbg_ms.control.leg_ik import leg_fk, leg_ik, leg_jacobian
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.kinematics import WholeBodyKinematics
from quadwbg_ms.robot.legs import leg_qpos


def _random_leg_q(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    base = torch.tensor([0.0, 0.8, -1.6] * 4)
    return base + (torch.rand(n, 12, generator=g) - 0.5) * torch.tensor([0.6, 0.8, 1.0] * 4)


def test_fk_matches_pinocchio():
    wb = WholeBodyKinematics()
    q = _random_leg_q(5)
    ours = leg_fk(q).numpy()
    for i in range(len(q)):
        poses = wb.link_poses(np.eye(4), np.concatenate([q[i].numpy(), np.zeros(8)]), spec.FOOT_LINK_NAMES)
        pin_feet = np.stack([poses[n][:3, 3] for n in spec.FOOT_LINK_NAMES])
        np.testing.assert_allclose(ours[i], pin_feet, atol=1e-5)


def test_ik_inverts_fk():
    q = _random_leg_q(64, seed=1)
    np.testing.assert_allclose(leg_ik(leg_fk(q)).numpy(), q.numpy(), atol=1e-4)


def test_ik_agrees_with_stance_poses():
    height, pitch = torch.tensor([0.54, 0.4, 0.6]), torch.tensor([0.0, 0.2, -0.2])
    q = leg_qpos(height, pitch)
    feet = leg_fk(q)
    np.testing.assert_allclose(leg_ik(feet).numpy(), q.numpy(), atol=1e-4)
    assert torch.allclose(q[:, 0::3], torch.zeros(3, 4))


def test_jacobian_matches_finite_motion():
    q = _random_leg_q(3, seed=2)
    dq = 1e-3 * torch.randn(3, 12, generator=torch.Generator().manual_seed(3))
    predicted = torch.einsum("nlij,nlj->nli", leg_jacobian(q), dq.reshape(3, 4, 3))
    actual = leg_fk(q + dq) - leg_fk(q)
    assert torch.allclose(predicted, actual, atol=2e-6)
