"""The pinocchio models agree with SAPIEN's link poses; the arm IK converges and respects limits."""

from __future__ import annotations

import numpy as np
import pytest
import sapien

from quadwbg_ms.paths import robot_urdf_path
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.agent import LEGGED_JOINT_ORDER
from quadwbg_ms.robot.kinematics import ALL_JOINT_NAMES, ArmKinematics, WholeBodyKinematics

LINKS = ("trunk", "FR_foot", "RL_foot", "link03", "tcp", "camera_link", "left_finger")


@pytest.fixture(scope="module")
def sapien_robot():
    scene = sapien.Scene()
    loader = scene.create_urdf_loader()
    robot = loader.load(str(robot_urdf_path("legged")))
    assert [j.name for j in robot.get_active_joints()] == list(LEGGED_JOINT_ORDER)
    yield robot
    del scene  # the articulation only holds a weak reference to its scene


def random_joint_pos(rng, robot) -> np.ndarray:
    limits = np.array([j.limit[0] for j in robot.get_active_joints()])
    return rng.uniform(limits[:, 0], limits[:, 1])


def test_whole_body_fk_matches_sapien(sapien_robot):
    wb = WholeBodyKinematics()
    rng = np.random.default_rng(0)
    by_name = {link.name: link for link in sapien_robot.get_links()}
    for _ in range(5):
        q_sapien = random_joint_pos(rng, sapien_robot)
        yaw = rng.uniform(-np.pi, np.pi)
        base = sapien.Pose(p=rng.normal(size=3), q=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        sapien_robot.set_root_pose(base)
        sapien_robot.set_qpos(q_sapien)
        q_spec = np.array([q_sapien[LEGGED_JOINT_ORDER.index(n)] for n in ALL_JOINT_NAMES])
        poses = wb.link_poses(base.to_transformation_matrix(), q_spec, LINKS)
        for name in LINKS:
            expected = by_name[name].entity_pose.to_transformation_matrix()
            np.testing.assert_allclose(poses[name], expected, atol=1e-5, err_msg=name)


def test_arm_fk_is_in_the_body_frame(sapien_robot):
    arm = ArmKinematics()
    rng = np.random.default_rng(1)
    by_name = {link.name: link for link in sapien_robot.get_links()}
    sapien_robot.set_root_pose(sapien.Pose())
    for _ in range(5):
        q = random_joint_pos(rng, sapien_robot)
        sapien_robot.set_qpos(q)
        arm_q = np.array([q[LEGGED_JOINT_ORDER.index(n)] for n in spec.ARM_JOINT_NAMES])
        np.testing.assert_allclose(arm.fk(arm_q), by_name["tcp"].entity_pose.to_transformation_matrix(), atol=1e-5)


def test_ik_reaches_fk_poses_and_respects_limits():
    arm = ArmKinematics()
    rng = np.random.default_rng(2)
    solved = 0
    for _ in range(20):
        q_true = rng.uniform(arm.lower * 0.8, arm.upper * 0.8)
        result = arm.solve_ik(arm.fk(q_true), q_init=np.clip(q_true + rng.normal(0, 0.3, 6), arm.lower, arm.upper))
        assert np.all(result.qpos >= arm.lower - 1e-9) and np.all(result.qpos <= arm.upper + 1e-9)
        if result.success:
            solved += 1
            np.testing.assert_allclose(arm.fk(result.qpos)[:3, 3], arm.fk(q_true)[:3, 3], atol=2e-3)
    assert solved >= 18


def test_ik_reports_failure_out_of_reach():
    arm = ArmKinematics()
    target = np.eye(4)
    target[:3, 3] = [3.0, 0.0, 0.5]
    assert not arm.solve_ik(target).success
