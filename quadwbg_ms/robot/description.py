"""Build the processed B1 + Z1 robot description from ``example-robot-data``.

The source is ``b1_description/urdf/b1-z1.urdf`` of the ``example-robot-data`` package. The
build is deterministic (same inputs, same bytes) and makes these changes, listed in README:

* ``package://`` mesh paths resolved; every visual mesh decimated to at most
  ``max_visual_triangles`` triangles (quadric decimation) and written as OBJ next to the URDF.
* the massless ``base`` link and its fixed joint removed, so ``trunk`` is the root (SAPIEN
  rejects the degenerate inertia of ``base``); the rotor and IMU links (fixed, visual only)
  removed, their masses added to the parent link.
* the Z1's single-jaw gripper replaced by a parallel-jaw gripper with Robotiq 2F-85
  dimensions: two prismatic fingers (0-42.5 mm each, 0-85 mm opening), box pads, and a
  ``tcp`` link midway between the pads (x = approach, y = closing direction).
* a ``camera_link`` for the wrist RealSense D415 on top of the gripper (x forward, y left,
  z up, ManiSkill's camera convention); the RGB camera sits at its origin, the IR pair at
  y = -0.0175 m and -0.072 m, the projector between them (see ``quadwbg_ms.robot.d415``).
* a second URDF, ``b1_z1_base5d.urdf``, where the trunk hangs from a fixed world root by
  virtual joints (x, y, z, yaw, pitch) for the ``base_5d`` control mode.
* ``b1_z1_arm.urdf``: the trunk -> arm -> TCP chain alone, for ManiSkill's EE-pose controller.
* ``floating_gripper.urdf``: the gripper alone on virtual x, y, z, rz, ry, rx joints, for the
  grasp evaluation.
* an SRDF that disables collisions between adjacent links (for pinocchio/mplib).
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadwbg_ms.robot import spec

logger = logging.getLogger(__name__)

SOURCE_URDF = "b1_description/urdf/b1-z1.urdf"
BUILD_VERSION = 7  # bump when the build changes the output


@dataclass(frozen=True)
class DescriptionConfig:
    """Settings of the robot description build."""

    max_visual_triangles: int = 3000
    """Upper bound on triangles per visual mesh after quadric decimation."""
    finger_pad_friction: float = 2.0
    """Static friction of the finger pads (applied by the agent's ``urdf_config``)."""


def example_robot_data_dir() -> Path:
    """Folder ``robots/`` of the installed ``example-robot-data`` package."""
    import cmeel

    root = Path(cmeel.__file__).resolve().parent
    for candidate in [
        Path(p) / "share" / "example-robot-data" / "robots"
        for p in [root.parent / "cmeel.prefix", *root.parent.glob("cmeel.prefix*")]
    ]:
        if (candidate / SOURCE_URDF).exists():
            return candidate
    raise FileNotFoundError(
        "example-robot-data's b1-z1.urdf not found; install the package `example-robot-data`"
    )


def _resolve_package_path(filename: str, robots_dir: Path) -> Path:
    prefixes = ("package://example-robot-data/robots/", "package://")
    for prefix in prefixes:
        if filename.startswith(prefix):
            return robots_dir / filename[len(prefix) :]
    return robots_dir / filename


def _decimate_to_obj(src: Path, dst: Path, max_triangles: int) -> int:
    """Load a DAE/STL mesh, decimate it and write an OBJ. Returns the triangle count."""
    import trimesh

    mesh = trimesh.load(src, force="mesh", process=True)
    # Collada meshes arrive as triangle soup (a vertex per corner); merge before decimating
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    for _ in range(4):  # quadric decimation can stop short of the target on the first pass
        if len(mesh.faces) <= max_triangles:
            break
        mesh = mesh.simplify_quadric_decimation(face_count=max_triangles)
    mesh.visual = trimesh.visual.ColorVisuals(mesh)  # drop texture refs; the URDF sets colour
    dst.write_text(trimesh.exchange.obj.export_obj(mesh, include_normals=True, include_color=False))
    return int(len(mesh.faces))


def _sub(parent: ET.Element, tag: str, **attrib: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrib.items()})


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.atleast_1d(v))


def _box_inertia(mass: float, size) -> dict[str, str]:
    x, y, z = size
    return dict(
        ixx=f"{mass * (y * y + z * z) / 12:.6g}", iyy=f"{mass * (x * x + z * z) / 12:.6g}",
        izz=f"{mass * (x * x + y * y) / 12:.6g}", ixy="0", ixz="0", iyz="0",
    )


def _add_box_link(robot: ET.Element, name: str, mass: float, size, xyz, rgba: str,
                  collide: bool = True) -> ET.Element:
    link = _sub(robot, "link", name=name)
    inertial = _sub(link, "inertial")
    _sub(inertial, "origin", xyz=_fmt(xyz), rpy="0 0 0")
    _sub(inertial, "mass", value=f"{mass:.6g}")
    _sub(inertial, "inertia", **_box_inertia(mass, size))
    tags = ("visual", "collision") if collide else ("visual",)
    for tag in tags:
        el = _sub(link, tag)
        _sub(el, "origin", xyz=_fmt(xyz), rpy="0 0 0")
        _sub(_sub(el, "geometry"), "box", size=_fmt(size))
        if tag == "visual":
            _sub(_sub(el, "material", name=f"{name}_mat"), "color", rgba=rgba)
    return link


def _add_joint(robot: ET.Element, name: str, jtype: str, parent: str, child: str, xyz=(0, 0, 0),
               rpy=(0, 0, 0), axis=None, limit=None) -> ET.Element:
    joint = _sub(robot, "joint", name=name, type=jtype)
    _sub(joint, "origin", xyz=_fmt(xyz), rpy=_fmt(rpy))
    _sub(joint, "parent", link=parent)
    _sub(joint, "child", link=child)
    if axis is not None:
        _sub(joint, "axis", xyz=_fmt(axis))
    if limit is not None:
        _sub(joint, "limit", **{k: f"{v:.6g}" for k, v in limit.items()})
    return joint


def _remove_link(robot: ET.Element, name: str) -> None:
    """Remove a leaf link and the joint leading to it; add its mass to the parent link."""
    links = {el.get("name"): el for el in robot.findall("link")}
    joint = next(j for j in robot.findall("joint") if j.find("child").get("link") == name)
    parent = links[joint.find("parent").get("link")]
    mass_el = links[name].find("inertial/mass")
    parent_mass = parent.find("inertial/mass")
    if mass_el is not None and parent_mass is not None:
        parent_mass.set("value", f"{float(parent_mass.get('value')) + float(mass_el.get('value')):.6g}")
    robot.remove(links[name])
    robot.remove(joint)


def _add_gripper(robot: ET.Element, parent: str | None, offset_x_m: float = 0.0) -> None:
    """The 2F-85-sized parallel gripper (gripper_base, two prismatic fingers, tcp) on ``parent``
    (None: the caller joins ``gripper_base`` to the tree)."""
    g = spec.GRIPPER
    _add_box_link(robot, "gripper_base", g.body_mass_kg, g.body_size_m, (g.body_size_m[0] / 2, 0, 0),
                  "0.15 0.15 0.15 1")
    if parent is not None:
        _add_joint(robot, "gripper_mount", "fixed", parent, "gripper_base", xyz=(offset_x_m, 0, 0))
    for side, sign in (("left", 1.0), ("right", -1.0)):
        name = f"{side}_finger"
        size = g.finger_size_m
        _add_box_link(robot, name, g.finger_mass_kg, size, (0, sign * size[1] / 2, 0), "0.05 0.05 0.05 1")
        _add_joint(robot, f"{side}_finger_joint", "prismatic", "gripper_base", name,
                   xyz=(g.finger_x_m, 0, 0), axis=(0, sign, 0),
                   limit=dict(lower=0.0, upper=g.max_opening_m / 2, effort=g.finger_force_n, velocity=0.2))
    tcp = _sub(robot, "link", name="tcp")
    _sub(_sub(tcp, "inertial"), "mass", value="0.001")
    tcp.find("inertial").append(ET.Element("inertia", dict(ixx="1e-7", iyy="1e-7", izz="1e-7",
                                                           ixy="0", ixz="0", iyz="0")))
    _add_joint(robot, "tcp_joint", "fixed", "gripper_base", "tcp", xyz=(g.tcp_x_m, 0, 0))


def _add_camera(robot: ET.Element) -> None:
    c = spec.D415
    _add_box_link(robot, "camera_link", c.mass_kg, c.body_size_m, (-0.01, c.body_center_y_m, 0),
                  "0.3 0.3 0.32 1", collide=True)
    _add_joint(robot, "camera_mount", "fixed", "gripper_base", "camera_link", xyz=c.mount_xyz_m,
               rpy=c.mount_rpy)


def _virtual_chain(robot: ET.Element, dofs: tuple[str, ...], child: str, limits: dict, prefix: str = "root") -> None:
    """Fixed ``root`` link, then one virtual joint per dof (x, y, z prismatic; yaw/rz, pitch/ry,
    rx revolute, in that order), ending in ``child``."""
    axes = dict(x=(1, 0, 0), y=(0, 1, 0), z=(0, 0, 1), yaw=(0, 0, 1), pitch=(0, 1, 0),
                rz=(0, 0, 1), ry=(0, 1, 0), rx=(1, 0, 0))
    chain = ["root"] + [f"virtual_{d}_link" for d in dofs[:-1]] + [child]
    for name in chain[:-1]:
        link = _sub(robot, "link", name=name)
        inertial = _sub(link, "inertial")
        _sub(inertial, "mass", value="0.01")
        _sub(inertial, "inertia", ixx="1e-4", iyy="1e-4", izz="1e-4", ixy="0", ixz="0", iyz="0")
    for (parent, link), dof in zip(zip(chain[:-1], chain[1:]), dofs):
        lim = limits[dof]
        _add_joint(robot, f"{prefix}_{dof}_joint", "prismatic" if dof in ("x", "y", "z") else "revolute",
                   parent, link, axis=axes[dof], limit=dict(lower=lim[0], upper=lim[1], effort=1e5, velocity=10.0))


def _floating_gripper() -> ET.Element:
    """The gripper alone on virtual x, y, z, rz, ry, rx joints (grasp evaluation)."""
    r = ET.Element("robot", name="floating_gripper")
    wide = dict(x=(-10.0, 10.0), y=(-10.0, 10.0), z=(-1.0, 10.0), rz=(-2 * np.pi, 2 * np.pi),
                ry=(-2 * np.pi, 2 * np.pi), rx=(-2 * np.pi, 2 * np.pi))
    _virtual_chain(r, ("x", "y", "z", "rz", "ry", "rx"), "gripper_base", wide)
    _add_gripper(r, None)
    return r


def _add_base5d_chain(robot: ET.Element) -> ET.Element:
    """Return a copy of the robot with the trunk driven by virtual x, y, z, yaw, pitch joints."""
    r = copy.deepcopy(robot)
    r.set("name", "b1_z1_base5d")
    _virtual_chain(r, ("x", "y", "z", "yaw", "pitch"), "trunk", spec.BASE5D_LIMITS)
    return r


def _arm_only(robot: ET.Element) -> ET.Element:
    """Copy with only the trunk -> arm -> TCP chain (the IK chain of ``pd_ee_delta_pose``)."""
    r = copy.deepcopy(robot)
    r.set("name", "b1_z1_arm")
    drop = {n for n in (el.get("name") for el in r.findall("link"))
            if n.split("_")[0] in spec.LEG_NAMES or n.endswith("_finger")}
    for el in list(r):
        if el.tag == "link" and el.get("name") in drop:
            r.remove(el)
        elif el.tag == "joint" and el.find("child").get("link") in drop:
            r.remove(el)
    return r


def _write_srdf(robot: ET.Element, path: Path) -> None:
    srdf = ET.Element("robot", name=robot.get("name"))
    for joint in robot.findall("joint"):
        ET.SubElement(srdf, "disable_collisions", link1=joint.find("parent").get("link"),
                      link2=joint.find("child").get("link"), reason="Adjacent")
    ET.indent(srdf)
    path.write_text(ET.tostring(srdf, encoding="unicode") + "\n")


def source_hash(robots_dir: Path | None = None) -> str:
    """Hash of the build inputs (source URDF, this script, the spec) that keys caches."""
    robots_dir = robots_dir or example_robot_data_dir()
    h = hashlib.sha256()
    h.update((robots_dir / SOURCE_URDF).read_bytes())
    h.update(Path(__file__).read_bytes())
    h.update(Path(spec.__file__).read_bytes())
    h.update(str(BUILD_VERSION).encode())
    return h.hexdigest()[:16]


def build_description(out_dir: Path, config: DescriptionConfig = DescriptionConfig(),
                      force: bool = False) -> Path:
    """Build the processed description into ``out_dir``; returns the legged URDF path.

    Skips the work when ``out_dir/build_info.json`` records the same source hash.
    """
    out_dir = Path(out_dir)
    robots_dir = example_robot_data_dir()
    digest = source_hash(robots_dir)
    info_path = out_dir / "build_info.json"
    urdf_path = out_dir / "b1_z1.urdf"
    if not force and info_path.exists() and json.loads(info_path.read_text()).get("hash") == digest:
        return urdf_path
    (out_dir / "meshes").mkdir(parents=True, exist_ok=True)
    robot = ET.parse(robots_dir / SOURCE_URDF).getroot()
    robot.set("name", "b1_z1")
    for el in list(robot):
        if el.tag in ("transmission", "gazebo"):
            robot.remove(el)
    links = {el.get("name"): el for el in robot.findall("link")}
    robot.remove(links["base"])
    robot.remove(next(j for j in robot.findall("joint") if j.get("name") == "floating_base"))
    for name in [n for n in links if "rotor" in n] + ["imu_link", "gripperMover", "gripperStator"]:
        _remove_link(robot, name)
    triangles: dict[str, int] = {}
    for link in robot.findall("link"):
        for col in link.findall("collision"):
            if col.find("geometry/mesh") is not None:
                link.remove(col)
        for i, vis in enumerate(link.findall("visual")):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            src = _resolve_package_path(mesh.get("filename"), robots_dir)
            dst_name = f"{link.get('name')}_{i}.obj"
            triangles[dst_name] = _decimate_to_obj(src, out_dir / "meshes" / dst_name,
                                                   config.max_visual_triangles)
            mesh.set("filename", f"meshes/{dst_name}")
    _add_gripper(robot, "link06", spec.GRIPPER.flange_offset_m)
    _add_camera(robot)
    base5d = _add_base5d_chain(robot)
    arm = _arm_only(robot)
    outputs = ((robot, "b1_z1.urdf"), (base5d, "b1_z1_base5d.urdf"), (arm, "b1_z1_arm.urdf"),
               (_floating_gripper(), "floating_gripper.urdf"))
    for tree, name in outputs:
        ET.indent(tree)
        (out_dir / name).write_text(ET.tostring(tree, encoding="unicode") + "\n")
    _write_srdf(robot, out_dir / "b1_z1.srdf")
    info = dict(hash=digest, source=SOURCE_URDF, build_version=BUILD_VERSION,
                visual_triangles=triangles, total_visual_triangles=sum(triangles.values()))
    info_path.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    logger.info("robot description written to %s (%d visual triangles)", out_dir,
                info["total_visual_triangles"])
    return urdf_path
