"""Numbers that describe the B1 + Z1 robot: joint names, the gripper, the D415 and the 5D ranges.

Pure data, shared by the description build, the ManiSkill agent, the kinematics and the
controllers, so each number lives in one place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEG_NAMES = ("FR", "FL", "RR", "RL")
LEG_JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEG_NAMES for part in ("hip", "thigh", "calf"))
"""12 leg joints, leg-major (FR hip, FR thigh, FR calf, FL hip, ...)."""
ARM_JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 7))
"""6 Z1 arm joints."""
GRIPPER_JOINT_NAMES = ("left_finger_joint", "right_finger_joint")
FOOT_LINK_NAMES = tuple(f"{leg}_foot" for leg in LEG_NAMES)
BASE5D_JOINT_NAMES = tuple(f"root_{d}_joint" for d in ("x", "y", "z", "yaw", "pitch"))
TCP_LINK = "tcp"
CAMERA_LINK = "camera_link"
ARM_BASE_LINK = "link00"
BODY_LINK = "trunk"

THIGH_LENGTH_M = 0.35
CALF_LENGTH_M = 0.35
HIP_OFFSET_Y_M = 0.12675
FOOT_RADIUS_M = 0.04

NOMINAL_BASE_HEIGHT_M = 0.54
"""Trunk height of the nominal stand (DESIGN.md: the PD stand held ~0.54 m)."""
CROUCH_BASE_HEIGHT_M = 0.36

ARM_STOW_QPOS = np.zeros(6)
"""Z1 arm pose of the stand keyframe: the Z1's folded home pose."""
ARM_READY_QPOS = np.array([0.0, 1.5, -1.0, 0.1, 0.0, 0.0])
"""Z1 arm pose with the gripper and wrist camera pointing forward, 0.6 rad below horizontal."""

BODY_HEIGHT_RANGE_M = (0.30, 0.62)
"""Trunk height range of the 5D controller (m above the ground it stands on)."""
BODY_PITCH_RANGE_RAD = (-0.4, 0.4)
"""Trunk pitch range of the 5D controller (positive = nose down, rotation about body y)."""


@dataclass(frozen=True)
class GripperSpec:
    """Parallel-jaw gripper with Robotiq 2F-85 dimensions (metres, kilograms, newtons)."""

    flange_offset_m: float = 0.051
    """From the Z1 ``link06`` origin to the gripper coupling, along x."""
    body_size_m: tuple[float, float, float] = (0.09, 0.09, 0.035)
    body_mass_kg: float = 0.75
    finger_x_m: float = 0.12
    """Finger joint origin along the approach axis, from the coupling."""
    finger_size_m: tuple[float, float, float] = (0.05, 0.012, 0.022)
    """Finger box: length along approach, thickness, width."""
    finger_mass_kg: float = 0.08
    max_opening_m: float = 0.085
    finger_force_n: float = 60.0
    """Force limit per finger (the 2F-85 grips with 20-235 N)."""
    finger_kp_n_per_m: float = 8000.0
    """Finger PD stiffness: the 60 N limit is reached 7.5 mm before the commanded closed position, so
    thin walls (cup and bowl rims) are gripped too. Measured, `quadwbg eval grasp --trials 30 --seed 100
    --variants stereo` (held-out seeds 100-129, all 7 categories): 2000 N/m / 100 N 76.7 %, 8000 / 60
    81.0 %, 20000 / 60 79.5 %, 8000 / 120 74.8 % (balls squeeze out)."""
    finger_kd_n_s_per_m: float = 100.0
    tcp_x_m: float = 0.13
    """TCP (midway between the fingers, near the pad centre) along the approach axis, from the coupling."""

    @property
    def fingertip_beyond_tcp_m(self) -> float:
        """How far the fingertips reach past the TCP along the approach axis."""
        return self.finger_x_m + self.finger_size_m[0] / 2 - self.tcp_x_m


@dataclass(frozen=True)
class D415Spec:
    """Intel RealSense D415 as mounted on the wrist (camera_link: x forward, y left, z up)."""

    mount_xyz_m: tuple[float, float, float] = (0.03, 0.0, 0.05)
    """camera_link origin (the RGB camera) relative to gripper_base."""
    mount_rpy: tuple[float, float, float] = (0.0, 0.2, 0.0)
    """Tilted 0.2 rad downwards so the finger tips sit low in the image."""
    body_size_m: tuple[float, float, float] = (0.02, 0.099, 0.023)
    body_center_y_m: float = -0.0445
    mass_kg: float = 0.072
    ir_left_y_m: float = -0.0175
    ir_right_y_m: float = -0.072
    projector_y_m: float = -0.0445
    ir_fx_1280: float = 896.9
    """IR focal length in pixels at 1280x720; scales with the image width."""
    rgb_fx_1920: float = 1380.0
    """RGB focal length in pixels at 1920x1080 (RGB has a narrower field of view)."""
    near_m: float = 0.1
    far_m: float = 6.0

    @property
    def baseline_m(self) -> float:
        return self.ir_left_y_m - self.ir_right_y_m

    def ir_fx(self, width: int) -> float:
        return self.ir_fx_1280 * width / 1280.0

    def rgb_fx(self, width: int) -> float:
        return self.rgb_fx_1920 * width / 1920.0


GRIPPER = GripperSpec()
D415 = D415Spec()

BASE5D_LIMITS = dict(
    x=(-100.0, 100.0), y=(-100.0, 100.0), z=(0.25, 0.70), yaw=(-1e4, 1e4), pitch=(-0.6, 0.6)
)
"""Limits of the virtual base joints of the ``base_5d`` mode (m, rad)."""
