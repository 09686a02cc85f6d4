"""Shared fixtures: envs are costly to make on CPU (~5 s), so tests share them per module."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import quadwbg_ms  # noqa: F401  (registers the tasks)


def has_cuda() -> bool:
    return torch.cuda.is_available()


def pytest_collection_modifyitems(config, items):
    if has_cuda():
        return
    skip = pytest.mark.skip(reason="needs CUDA (physx_cuda)")
    for item in items:
        if "gpu_sim" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def make_env():
    """gym.make that closes every env it made at the end of the test."""
    made = []

    def _make(env_id="QuadWBG-PickUp-v1", **kwargs):
        env = gym.make(env_id, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()
