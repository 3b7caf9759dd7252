"""Generate the G1 URDF (for placo / pinocchio) from the same description.

urdfdom knows no capsules, so a capsule becomes a cylinder plus two end
spheres.  Sites (palms, soles, IMUs, cameras) become massless links on fixed
joints, so IK frame tasks and forward kinematics can name them.  The floating
base is left to the consumer (pinocchio's free-flyer, placo's floating base).
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from ulc_teleop.robots.g1 import description as d
from ulc_teleop.robots.g1.geometry import SHAPES, Shape
from ulc_teleop.robots.g1.mjcf import HEAD_CAMERAS, head_camera_poses


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _rpy(quat_wxyz) -> np.ndarray:
    """URDF roll-pitch-yaw; at ±90° pitch scipy warns but still returns an exact equivalent."""
    w, x, y, z = quat_wxyz
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_quat([x, y, z, w]).as_euler("xyz")


def _origin(parent: ET.Element, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(pos), rpy=_fmt(_rpy(quat)))


def _primitives(shape: Shape):
    """(kind, size dict, pos, quat) pieces urdfdom accepts for one shape."""
    if shape.kind == "sphere":
        yield "sphere", {"radius": shape.size[0]}, shape.pos, shape.quat
    elif shape.kind == "box":
        yield "box", {"size": _fmt(2 * np.asarray(shape.size))}, shape.pos, shape.quat
    else:
        radius, half = shape.size
        yield "cylinder", {"radius": radius, "length": 2 * half}, shape.pos, shape.quat
        if shape.kind == "capsule":
            w, x, y, z = shape.quat
            axis = Rotation.from_quat([x, y, z, w]).apply([0.0, 0.0, half])
            for sign in (1, -1):
                yield "sphere", {"radius": radius}, tuple(np.asarray(shape.pos) + sign * axis), shape.quat


def _add_shape(link: ET.Element, shape: Shape, tag: str) -> None:
    for kind, attrs, pos, quat in _primitives(shape):
        element = ET.SubElement(link, tag)
        _origin(element, pos, quat)
        geometry = ET.SubElement(element, "geometry")
        ET.SubElement(geometry, kind, {k: str(v) if not isinstance(v, str) else v for k, v in attrs.items()})
        if tag == "visual":
            colour = "silver" if shape.rgba[0] > 0.5 else "dark"
            ET.SubElement(element, "material", name=colour)


def _fixed_frame(robot: ET.Element, name: str, parent: str, pos, quat) -> None:
    ET.SubElement(robot, "link", name=name)
    joint = ET.SubElement(robot, "joint", name=f"{name}_fixed", type="fixed")
    _origin(joint, pos, quat)
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=name)


def build_urdf() -> str:
    robot = ET.Element("robot", name="g1_29dof")
    for name, rgba in (("dark", (0.13, 0.13, 0.15, 1)), ("silver", (0.74, 0.76, 0.8, 1))):
        ET.SubElement(ET.SubElement(robot, "material", name=name), "color", rgba=_fmt(rgba))
    motors = dict(d.DDS_JOINTS)
    for link in d.LINKS:
        element = ET.SubElement(robot, "link", name=link.name)
        inertial = ET.SubElement(element, "inertial")
        _origin(inertial, link.inertial.com, link.inertial.quat)
        ET.SubElement(inertial, "mass", value=f"{link.inertial.mass:.9g}")
        ixx, iyy, izz = link.inertial.diag
        ET.SubElement(inertial, "inertia", ixx=f"{ixx:.9g}", iyy=f"{iyy:.9g}", izz=f"{izz:.9g}", ixy="0", ixz="0", iyz="0")
        for shape in SHAPES:
            if shape.body != link.name:
                continue
            if shape.visual:
                _add_shape(element, shape, "visual")
            if shape.collision:
                _add_shape(element, shape, "collision")
        if link.joint is None:
            continue
        motor = d.MOTORS[motors[link.joint.name]]
        joint = ET.SubElement(robot, "joint", name=link.joint.name, type="revolute")
        _origin(joint, link.pos, link.quat)
        ET.SubElement(joint, "parent", link=link.parent)
        ET.SubElement(joint, "child", link=link.name)
        ET.SubElement(joint, "axis", xyz=_fmt(link.joint.axis))
        lower, upper = link.joint.limits
        ET.SubElement(joint, "limit", lower=f"{lower:.9g}", upper=f"{upper:.9g}",
                      effort=f"{motor.effort:.9g}", velocity=f"{motor.velocity:.9g}")
    for name, site in d.SITES.items():
        quat = np.roll(Rotation.from_euler("xyz", site.rpy).as_quat(), 1)
        _fixed_frame(robot, name, site.body, site.pos, quat)
    for name, (pos, quat) in head_camera_poses().items():
        _fixed_frame(robot, name, "torso_link", pos, quat)
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode", xml_declaration=True)


__all__ = ["build_urdf", "HEAD_CAMERAS"]
