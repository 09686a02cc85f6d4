"""QuadWBG-PickUp-v1: registry, observations, determinism, standing, success logic, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils.registration import REGISTERED_ENVS

from quadwbg_ms.robot import spec
from quadwbg_ms.tasks import TASK_IDS

WRIST_KEYS = {"rgb", "ir_left", "ir_right", "depth", "segmentation", "segmentation_rgb"}


def hold_stand_action(env) -> torch.Tensor:
    u = env.unwrapped
    kf = u.agent.keyframe_qpos("stand")
    legs = kf[u.agent.joint_indices(spec.LEG_JOINT_NAMES).cpu()]
    arm = kf[u.agent.joint_indices(spec.ARM_JOINT_NAMES).cpu()]
    return torch.cat([legs, arm, torch.tensor([spec.GRIPPER.max_opening_m / 2])])[None]


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_tasks_are_registered(env_id):
    assert env_id in REGISTERED_ENVS


def test_pickup_episode_is_150_high_level_steps():
    assert REGISTERED_ENVS["QuadWBG-PickUp-v1"].max_episode_steps == 150 * 8


def test_visual_observation_keys_and_shapes(make_env):
    env = make_env(obs_mode="rgb+depth+segmentation", camera_resolution="424x240")
    obs, _ = env.reset(seed=0)
    n = env.unwrapped.num_envs
    wrist = obs["sensor_data"]["wrist"]
    assert set(wrist) == WRIST_KEYS
    assert wrist["rgb"].shape == (n, 240, 424, 3) and wrist["rgb"].dtype == torch.uint8
    for key in ("ir_left", "ir_right", "depth", "segmentation", "segmentation_rgb"):
        assert wrist[key].shape == (n, 240, 424, 1), key
    params = obs["sensor_param"]
    for cam in ("wrist_rgb", "wrist_ir_left", "wrist_ir_right"):
        assert params[cam]["intrinsic_cv"].shape == (n, 3, 3)
        assert params[cam]["extrinsic_cv"].shape == (n, 3, 4)
    fx_ir = float(params["wrist_ir_left"]["intrinsic_cv"][0, 0, 0])
    assert fx_ir == pytest.approx(896.9 * 424 / 1280, rel=1e-4)
    # the IR pair is 55 mm apart along the camera's lateral axis
    left = params["wrist_ir_left"]["cam2world_gl"][0, :3, 3]
    right = params["wrist_ir_right"]["cam2world_gl"][0, :3, 3]
    assert float(torch.linalg.norm(left - right)) == pytest.approx(0.0545, abs=1e-4)
    # the projector lights the IR images only: IR has high-frequency dots, RGB does not
    ir = wrist["ir_left"][0, ..., 0].float()
    grey = wrist["rgb"][0].float().mean(-1)
    ir_hf = (ir[:, 1:] - ir[:, :-1]).abs().mean()
    rgb_hf = (grey[:, 1:] - grey[:, :-1]).abs().mean()
    assert ir_hf > 3 * rgb_hf
    # the target object is visible to nobody yet, but the depth is ideal and positive where valid
    assert (wrist["depth"] > 0).float().mean() > 0.5


def test_state_obs_has_leading_num_envs(make_env):
    env = make_env(obs_mode="state")
    obs, info = env.reset(seed=0)
    assert obs.shape[0] == env.unwrapped.num_envs == 1
    assert set(["success", "is_grasped", "fallen"]) <= set(info)


def test_reset_determinism(make_env):
    env = make_env(obs_mode="state", reconfiguration_freq=1)
    first, _ = env.reset(seed=3)
    u = env.unwrapped
    obj_a, robot_a, name_a = u.object.pose.raw_pose.clone(), u.base_pose.raw_pose.clone(), u.object_instance[0]
    again, _ = env.reset(seed=3)
    assert torch.equal(first, again)
    assert u.object_instance[0] == name_a
    poses = []
    for seed in (4, 5):
        env.reset(seed=seed)
        poses.append(u.object.pose.raw_pose.clone())
    assert not torch.allclose(poses[0], obj_a) and not torch.allclose(poses[1], poses[0])
    assert not torch.allclose(u.base_pose.raw_pose, robot_a)


def test_legged_stand_holds_for_10_seconds(make_env):
    env = make_env(obs_mode="state", control_mode="pd_joint_pos", object_category="Ball", support_height=0.0)
    env.reset(seed=0)
    u = env.unwrapped
    action = hold_stand_action(env)
    ground_links = [link for link in u.agent.robot.links if link.name not in spec.FOOT_LINK_NAMES]
    heights, touching = [], set()
    for step in range(10 * u.control_freq):
        env.step(action)
        heights.append(float(u.base_pose.p[0, 2]))
        if step % 10 == 0:
            for link in ground_links:
                force = u.scene.get_pairwise_contact_forces(link, u.ground)
                if float(torch.linalg.norm(force)) > 1e-3:
                    touching.add(link.name)
    heights = np.array(heights)
    assert np.all(np.abs(heights - spec.NOMINAL_BASE_HEIGHT_M) < 0.05), (heights.min(), heights.max())
    assert not touching, f"links other than the feet touch the ground: {sorted(touching)}"
    assert not bool(u.agent.is_fallen()[0])


def test_support_heights_and_success_logic(make_env):
    env = make_env(obs_mode="state", object_id="cube_box", support_height=0.75, hold_steps=3,
                   success_rule="tcp_distance")
    env.reset(seed=1)
    u = env.unwrapped
    assert float(u.support_height_m[0]) == pytest.approx(0.75)
    assert float(u.object.pose.p[0, 2]) == pytest.approx(0.752, abs=1e-3)
    info = u.evaluate()
    assert not bool(info["success"][0]) and not bool(info["lifted"][0])
    # Lifted near the TCP counts only after hold_steps consecutive steps
    from mani_skill.utils.structs.pose import Pose

    for step in range(4):
        tcp = u.agent.tcp_pose().p
        centre_offset = torch.tensor([[0.0, 0.0, -float(u.object_half_height_m[0])]])
        u.object.set_pose(Pose.create_from_pq(tcp + centre_offset, u.object.pose.q))
        u.object_rest_z[:] = float(tcp[0, 2]) - 0.5
        u._elapsed_steps += 1
        info = u.evaluate()
        assert bool(info["lifted"][0])
        assert bool(info["success"][0]) == (step >= 2)
        # the "grasped" rule needs both finger pads on the object: the open gripper around it is not
        assert bool(info["success_tcp_distance"][0]) == (step >= 2)
        assert not bool(info["is_grasped"][0]) and not bool(info["success_grasped"][0])


def test_grasped_success_rule(make_env):
    """success_rule="grasped" (the default): lifted with both pads pressing counts, whatever the TCP's
    distance to the centre; the rest height can be taken again once the object has settled."""
    env = make_env(obs_mode="state", object_id="cube_box", support_height=0.0, hold_steps=2, tcp_distance_m=0.01)
    assert env.unwrapped.success_rule == "grasped"
    env.reset(seed=1)
    u = env.unwrapped
    u.object_rest_z[:] = 0.0
    u.record_rest_height()
    assert torch.allclose(u.object_rest_z, u.object.pose.p[:, 2])
    u.object_rest_z[:] = float(u.object.pose.p[0, 2]) - 0.5  # as if lifted 0.5 m
    u.agent.is_grasping = lambda obj, min_force_n=0.5: torch.ones(u.num_envs, dtype=torch.bool)
    for step in range(3):
        u._elapsed_steps += 1
        info = u.evaluate()
        assert bool(info["lifted"][0]) and not bool(info["success_tcp_distance"][0])
        assert bool(info["success"][0]) == bool(info["success_grasped"][0]) == (step >= 1)


@pytest.mark.parametrize("kwargs, match", [
    (dict(object_category="Banana"), "object_category"),
    (dict(object_category="Cup", object_id="apple"), "object_id"),
    (dict(support_height=0.5), "support_height"),
    (dict(robot_mode="wheeled"), "robot_mode"),
    (dict(object_category="Ball", transparent=True), "transparent"),
    (dict(camera_resolution="100x100"), "resolution"),
    (dict(lift_height_m=0.0), "lift_height_m"),
    (dict(success_rule="touched"), "success_rule"),
])
def test_bad_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("QuadWBG-PickUp-v1", **kwargs)


def test_unknown_task_name_raises():
    with pytest.raises(gym.error.Error):
        gym.make("QuadWBG-PickUpp-v1")


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_every_task_resets_and_steps(make_env, env_id):
    env = make_env(env_id, obs_mode="state")
    obs, info = env.reset(seed=0)
    assert obs.shape[0] == env.unwrapped.num_envs
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert torch.isfinite(obs).all() and reward.shape == (env.unwrapped.num_envs,)


@pytest.mark.gpu_sim
def test_gpu_batched_pickup_renders(make_env):
    env = make_env(obs_mode="rgb+depth+segmentation", sim_backend="physx_cuda", num_envs=4,
                   camera_resolution="424x240")
    obs, _ = env.reset(seed=0)
    assert obs["sensor_data"]["wrist"]["ir_left"].shape == (4, 240, 424, 1)
    obs, *_ = env.step(torch.zeros(env.action_space.shape))
    assert obs["sensor_data"]["wrist"]["rgb"].shape[0] == 4
