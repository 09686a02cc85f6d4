"""RM-gated tracking -> grasping switch: threshold, latching, confirmation, command gating, resets."""

from __future__ import annotations

import pytest
import torch

from quadwbg_ms.control.manipulation import Phase, PhaseSwitch, SwitchConfig


class XReach:
    """Stub RM: reachability = the pose's x translation, clipped to [0, 1]."""

    def reachability(self, poses):
        return poses[:, 0, 3].clamp(0.0, 1.0).float()


def _poses(xs):
    p = torch.eye(4).repeat(len(xs), 1, 1)
    p[:, 0, 3] = torch.tensor(xs)
    return p


def test_switches_at_threshold_and_latches():
    sw = PhaseSwitch(3, XReach(), SwitchConfig(reachability_threshold=0.7))
    switched = sw.update(_poses([0.5, 0.7, 0.9]))
    assert switched.tolist() == [False, True, True]
    assert sw.phase.tolist() == [Phase.TRACKING, Phase.GRASPING, Phase.GRASPING]
    switched = sw.update(_poses([0.8, 0.1, 0.1]))  # env 1, 2 stay latched although reachability dropped
    assert switched.tolist() == [True, False, False]
    assert sw.grasping.all()


def test_confirm_steps_need_consecutive_passes():
    sw = PhaseSwitch(1, XReach(), SwitchConfig(reachability_threshold=0.5, confirm_steps=2))
    assert not sw.update(_poses([0.9]))[0]
    assert not sw.update(_poses([0.2]))[0]  # streak broken
    assert not sw.update(_poses([0.9]))[0]
    assert sw.update(_poses([0.9]))[0]


def test_invalid_grasp_counts_as_unreachable():
    sw = PhaseSwitch(2, XReach(), SwitchConfig(reachability_threshold=0.5))
    assert sw.update(_poses([0.9, 0.9]), valid=torch.tensor([False, True])).tolist() == [False, True]
    assert sw.last_reachability[0] == 0.0


def test_gate_command_holds_grasping_envs_still():
    sw = PhaseSwitch(2, XReach(), SwitchConfig(reachability_threshold=0.5))
    cmd = torch.tensor([[0.5, 0.1, 0.3, 0.45, 0.2], [0.4, -0.2, -0.1, 0.50, 0.1]])
    assert torch.equal(sw.gate_command(cmd), cmd)  # both tracking: pass through
    sw.update(_poses([0.9, 0.1]))
    out = sw.gate_command(cmd)
    assert out[0].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.45, 0.2])
    assert torch.equal(out[1], cmd[1])
    later = sw.gate_command(torch.tensor([[0.9, 0.9, 0.9, 0.30, -0.3], [0.0, 0.0, 0.0, 0.5, 0.0]]))
    assert later[0].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.45, 0.2])  # posture frozen at the switch


def test_reset_returns_envs_to_tracking():
    sw = PhaseSwitch(2, XReach(), SwitchConfig(reachability_threshold=0.5))
    sw.update(_poses([0.9, 0.9]))
    sw.reset(torch.tensor([True, False]))
    assert sw.phase.tolist() == [Phase.TRACKING, Phase.GRASPING]


def test_rejects_bad_thresholds():
    with pytest.raises(ValueError):
        PhaseSwitch(1, XReach(), SwitchConfig(reachability_threshold=1.5))
    with pytest.raises(ValueError):
        PhaseSwitch(1, XReach(), SwitchConfig(confirm_steps=0))


def test_works_with_a_real_reachability_map(tmp_path):
    """A coarse TCP RM: a pose in front of the arm passes, one 2 m away does not."""
    from quadwbg_ms.reach import RMConfig, load_or_build

    rm = load_or_build(RMConfig(voxel_size_m=0.1, num_orientations=64, num_samples=300_000), cache_root=tmp_path,
                       progress=False)
    down = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach straight down
    poses = torch.eye(4).repeat(2, 1, 1)
    poses[:, :3, :3] = down
    poses[0, :3, 3] = torch.tensor([0.6, 0.0, 0.0])
    poses[1, :3, 3] = torch.tensor([2.0, 0.0, 0.0])
    sw = PhaseSwitch(2, rm, SwitchConfig(reachability_threshold=0.3))
    assert sw.update(poses).tolist() == [True, False]


def test_gate_command_holds_the_measured_posture_when_given():
    sw = PhaseSwitch(2, XReach(), SwitchConfig(reachability_threshold=0.5))
    cmd = torch.tensor([[0.8, 0.0, 0.3, 0.30, 0.35], [0.4, -0.2, -0.1, 0.50, 0.1]])
    posture = torch.tensor([[0.39, 0.20], [0.45, 0.0]])
    assert torch.equal(sw.gate_command(cmd, posture), cmd)  # tracking: the posture is not used
    sw.update(_poses([0.9, 0.1]))
    out = sw.gate_command(cmd, posture)
    assert out[0].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.39, 0.20])  # held where the body is
    assert torch.equal(out[1], cmd[1])
    later = sw.gate_command(cmd, torch.tensor([[0.30, 0.35], [0.45, 0.0]]))
    assert later[0].tolist() == pytest.approx([0.0, 0.0, 0.0, 0.39, 0.20])  # latched at the switch step
    sw.reset(torch.tensor([True, False]))  # released (nothing plannable): the planner's command again
    assert torch.equal(sw.gate_command(cmd, posture)[0], cmd[0])
