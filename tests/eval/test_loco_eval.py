"""``quadwbg eval loco``'s per-factor randomisation switch (no simulation)."""

from __future__ import annotations

import pytest

from quadwbg_ms.eval.loco import FACTORS, randomization
from quadwbg_ms.tasks.loco5d import Loco5DRandomization


def test_full_and_no_randomisation_are_the_tasks():
    assert randomization(True) == Loco5DRandomization(enabled=True)
    assert randomization(False) == Loco5DRandomization(enabled=False)


def test_only_keeps_the_named_factors_and_holds_the_rest_nominal():
    dr = randomization(False, "base_payload=20:20,friction")
    assert dr.enabled
    assert dr.base_payload_kg == (20.0, 20.0)
    assert dr.friction_range == Loco5DRandomization.friction_range
    assert dr.com_offset_x_m == (0.0, 0.0) and dr.com_offset_yz_m == (0.0, 0.0)
    assert dr.motor_strength == (1.0, 1.0) and dr.latency_s == (0.0, 0.0) and dr.gripper_payload_kg == (0.0, 0.0)
    assert randomization(True, "com_x=0.2").com_offset_x_m == (0.2, 0.2)
    assert set(FACTORS) == {"friction", "base_payload", "com_x", "com_yz", "gripper_payload", "motor_strength",
                            "latency"}


def test_unknown_factor_is_refused():
    with pytest.raises(ValueError, match="unknown factor"):
        randomization(True, "gravity")
