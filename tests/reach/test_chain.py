"""Torch batched FK / Jacobian of the Z1 against pinocchio."""

import numpy as np
import pytest
import torch

from quadwbg_ms.robot.kinematics import ArmKinematics


@pytest.fixture(scope="module")
def kin():
    return ArmKinematics()


@pytest.mark.parametrize("frame", ["tcp", "camera_link", "link02", "gripper_base"])
def test_fk_matches_pinocchio(chain64, kin, frame):
    q = chain64.sample_uniform(64, torch.Generator().manual_seed(1))
    ours = chain64.fk(q, frame).numpy()
    ref = kin.fk_batch(q.numpy(), frame)
    assert np.abs(ours - ref).max() < 1e-6
    assert np.abs(chain64.fk_lean(q, frame).numpy() - ref).max() < 1e-6


def test_jacobian_matches_pinocchio(chain64, kin):
    q = chain64.sample_uniform(16, torch.Generator().manual_seed(2))
    jp = chain64.joint_poses(q)
    jac = chain64.jacobian(jp, chain64.frame_pose(jp, "tcp")).numpy()
    for i in range(16):
        assert np.abs(jac[i] - kin.jacobian(q[i].numpy())).max() < 1e-6


def test_limits_are_the_models(chain64, kin):
    assert np.allclose(chain64.lower.numpy(), kin.lower)
    assert np.allclose(chain64.upper.numpy(), kin.upper)
