"""Shared synthetic renders for the perception tests (rendered once per session)."""

from __future__ import annotations

import numpy as np
import pytest

from quadwbg_ms.perception.synthetic_render import SyntheticRig, look_at, render_view
from quadwbg_ms.perception.synthetic_trajectory import approach_trajectory, tabletop_scene


@pytest.fixture(scope="session")
def rig() -> SyntheticRig:
    return SyntheticRig(width=424, height=240)


@pytest.fixture(scope="session")
def front_pose() -> np.ndarray:
    return look_at(np.array([0.05, -0.3, 0.4]), np.array([0.0, 0.0, 0.03]))


@pytest.fixture(scope="session")
def cylinder_view(rig, front_pose):
    return render_view(tabletop_scene("cylinder"), rig, front_pose, seed=0)


@pytest.fixture(scope="session")
def transparent_view(rig, front_pose):
    return render_view(tabletop_scene("sphere", "transparent"), rig, front_pose, seed=1)


@pytest.fixture(scope="session")
def specular_view(rig, front_pose):
    return render_view(tabletop_scene("box", "specular"), rig, front_pose, seed=2)


@pytest.fixture(scope="session")
def cylinder_trajectory(rig):
    scene = tabletop_scene("cylinder")
    return [render_view(scene, rig, T, seed=i) for i, T in enumerate(approach_trajectory(12, seed=3))]
