"""ManiSkill trajectory files (``RecordEpisode``) of the export's scripted pick-up-task episodes.

``OUT/episodes/pickup.h5`` + ``pickup.json`` in ManiSkill's own trajectory format (state
observations, actions, rewards, env states), one episode per frame-export episode id
``0 .. record_episodes - 1`` with the same reset seed (``seed + episode``) and the same scripted
motion as the rendered frames. The robot placement after the reset is a state change, not an
action, so the first recorded state is replaced by the state after placement: replay these
trajectories from env states (ManiSkill's ``replay_trajectory --use-env-states``), not by
re-running the actions from the reset seed. There is no grasping policy yet: the episodes
show the viewing motion only and do not lift the object.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from quadwbg_ms.dataset.manifest import TEMP_SUFFIX, file_entry
from quadwbg_ms.dataset.scripted_views import ArmViewSampler, ViewScript, episode_actions, place_robot_facing_object

logger = logging.getLogger(__name__)

EPISODES_DIR = "episodes"
TRAJECTORY_NAME = "pickup"


def record_episodes(root: Path, env_kwargs: dict, seed: int, episodes: int, script: ViewScript,
                    sampler: ArmViewSampler) -> dict:
    """Record ``episodes`` scripted episodes; returns the manifest's ``episodes`` entry.

    Written into ``episodes.partial/`` and renamed to ``episodes/`` when complete.

    Args:
        root: The dataset folder.
        env_kwargs: ``gym.make`` arguments of the frame export (obs mode is replaced by ``state``).
        seed: The export's seed; episode ``e`` resets with ``seed + e``.
        episodes: How many episodes.
        script: The viewing motion.
        sampler: Arm viewpoint sampler.
    """
    import gymnasium as gym
    import torch
    from mani_skill.utils import common
    from mani_skill.utils.wrappers.record import RecordEpisode

    final = Path(root) / EPISODES_DIR
    tmp = Path(root) / (EPISODES_DIR + TEMP_SUFFIX)
    shutil.rmtree(tmp, ignore_errors=True)
    env = gym.make("QuadWBG-PickUp-v1", **dict(env_kwargs, obs_mode="state"))
    rec = RecordEpisode(env, output_dir=str(tmp), trajectory_name=TRAJECTORY_NAME, save_video=False,
                        record_env_state=True, source_type="scripted",
                        source_desc="quadwbg export: scripted viewing motion (quadwbg_ms.dataset.scripted_views)")
    try:
        for e in range(episodes):
            rec.reset(seed=seed + e, options=dict(reconfigure=True))
            u = rec.unwrapped
            rng = np.random.default_rng(seed + e)
            place_robot_facing_object(u, rng, script)
            # the placement is not an action: record the state after it as the episode's start
            rec._trajectory_buffer.state = common.to_numpy(common.batch(u.get_state_dict()))
            rec._trajectory_buffer.observation = common.to_numpy(common.batch(u.get_obs()))
            for action, _ in episode_actions(u, rng, script, sampler):
                rec.step(torch.as_tensor(action)[None])
        rec.close()  # flushes the last episode, writes the .h5 and .json
    except BaseException:
        env.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(final, ignore_errors=True)
    tmp.replace(final)
    files = [file_entry(root, f"{EPISODES_DIR}/{TRAJECTORY_NAME}{ext}") for ext in (".h5", ".json")]
    return dict(count=episodes, obs_mode="state", files=files)


__all__ = ["EPISODES_DIR", "TRAJECTORY_NAME", "record_episodes"]
