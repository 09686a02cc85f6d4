"""base_5d against an obstacle: the planar target stays near the trunk, the body stops at the table."""

from __future__ import annotations

import pytest
import torch

from quadwbg_ms.robot import spec


def _walk_into_the_table(env, steps: int, lead_cap_m: float | None = None):
    """Turn to the 0.75 m table and walk at it at 0.8 m/s; returns (trunk in the table frame, lead, object z)."""
    u = env.unwrapped
    ctrl = u.agent.controller.controllers["base"]
    if lead_cap_m is not None:
        ctrl.config.max_target_lead_m = lead_cap_m
    table = u.supports[0.75].pose.to_transformation_matrix()[0]
    start = u.base_pose.to_transformation_matrix()[0]
    to_table = torch.atan2(table[1, 3] - start[1, 3], table[0, 3] - start[0, 3])
    arm = torch.tensor(spec.ARM_READY_QPOS, dtype=torch.float32)
    lead = []
    for _ in range(steps):
        base = u.base_pose.to_transformation_matrix()[0]
        err = torch.atan2(torch.sin(to_table - torch.atan2(base[1, 0], base[0, 0])),
                          torch.cos(to_table - torch.atan2(base[1, 0], base[0, 0])))
        forward = 0.8 if abs(float(err)) < 0.2 else 0.0
        env.step(torch.cat([torch.tensor([forward, 0.0, float(err.clamp(-1, 1)), 0.45, 0.0]), arm,
                            torch.tensor([spec.GRIPPER.max_opening_m / 2])])[None])
        lead.append(float((ctrl._target_qpos[0, :2] - ctrl.qpos[0, :2]).norm()))
    trunk = torch.linalg.inv(table) @ u.base_pose.to_transformation_matrix()[0][:, 3]
    return trunk[:3], max(lead), float(u.object.pose.p[0, 2])


@pytest.mark.parametrize("capped", [True, False])
def test_body_stops_at_the_table_only_with_the_lead_cap(make_env, capped):
    """Capped (the default, 3 cm): the trunk stops in front of the table and stays level, the cup stays up.
    Uncapped: the target runs on through the table and the trunk is pushed up and the cup knocked off
    (the failure the cap fixes)."""
    env = make_env(robot_mode="base_5d", control_mode="base_5d", obs_mode="state", object_category="Cup",
                   support_height=0.75, ir_projector=False)
    env.reset(seed=0)
    trunk, lead, obj_z = _walk_into_the_table(env, 300, None if capped else 1e9)
    if capped:
        assert lead <= 0.03 + 1e-4
        assert float(trunk[0]) < -0.3  # in front of the table's near edge (half depth 0.3 m)
        assert float(env.unwrapped.base_pose.p[0, 2]) < 0.45 + 0.03  # the commanded height
        assert obj_z > 0.7
    else:
        assert lead > 1.0
        assert float(env.unwrapped.base_pose.p[0, 2]) > 0.45 + 0.1 or obj_z < 0.7
