"""The processed description: deterministic build, decimated meshes, the gripper and camera."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from quadwbg_ms.paths import robot_dir, robot_urdf_path
from quadwbg_ms.robot import spec
from quadwbg_ms.robot.description import build_description


def test_build_is_deterministic(tmp_path):
    a = build_description(tmp_path / "a")
    b = build_description(tmp_path / "b")
    assert a.read_text() == b.read_text()
    for mesh in sorted((tmp_path / "a" / "meshes").glob("*.obj"))[:3]:
        assert mesh.read_bytes() == (tmp_path / "b" / "meshes" / mesh.name).read_bytes()


def test_meshes_are_decimated_and_paths_resolved():
    info = json.loads((robot_dir() / "build_info.json").read_text())
    assert info["total_visual_triangles"] < 120_000  # the source has ~0.9 M
    root = ET.parse(robot_urdf_path("legged")).getroot()
    for mesh in root.iter("mesh"):
        assert not mesh.get("filename").startswith("package://")
        assert (robot_dir() / mesh.get("filename")).exists()


def test_gripper_and_camera():
    root = ET.parse(robot_urdf_path("legged")).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    for name in spec.GRIPPER_JOINT_NAMES:
        assert joints[name].get("type") == "prismatic"
        limit = joints[name].find("limit")
        assert float(limit.get("upper")) * 2 == pytest.approx(0.085)
    links = {link.get("name") for link in root.findall("link")}
    assert {"tcp", "camera_link", "trunk"} <= links
    assert "base" not in links and "gripperMover" not in links
    assert root.find("link[@name='trunk']/inertial/mass") is not None


def test_srdf_disables_adjacent_pairs():
    srdf = ET.parse(robot_dir() / "b1_z1.srdf").getroot()
    pairs = {(d.get("link1"), d.get("link2")) for d in srdf.findall("disable_collisions")}
    assert ("link06", "gripper_base") in pairs and ("trunk", "FR_hip") in pairs


def test_unknown_mode_raises():
    with pytest.raises(ValueError, match="legged"):
        robot_urdf_path("flying")
