"""Fixtures of the reach tests: one coarse RM per session, built into a temporary cache."""

from __future__ import annotations

import pytest
import torch

from quadwbg_ms.reach import ArmChain, BodyCollisionModel, RMConfig, load_or_build

COARSE = RMConfig(voxel_size_m=0.1, num_orientations=64, num_samples=1_000_000)
"""10 cm voxels, 64 orientations, 1 M samples: ~10 s to build on a 2-core machine."""


@pytest.fixture(scope="session")
def coarse_config():
    return COARSE


@pytest.fixture(scope="session")
def rm_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("reach_cache")


@pytest.fixture(scope="session")
def coarse_rm(rm_cache):
    torch.manual_seed(0)
    return load_or_build(COARSE, cache_root=rm_cache, progress=False)


@pytest.fixture(scope="session")
def chain64():
    return ArmChain.from_kinematics()


@pytest.fixture(scope="session")
def chain32(chain64):
    return chain64.to(dtype=torch.float32)


@pytest.fixture(scope="session")
def collision32(chain32):
    return BodyCollisionModel(chain32)
