"""A URDF of the robot from ``[robot]`` (and ``[motors] wheel_radius_m``): chassis, four wheels, two
steering joints. Foxglove's 3D panel draws it on the frame ``base_link`` of ``/tf`` (``run.mcap``'s
``/robot_description``, :data:`URDF_TOPIC`).

The geometry is the model's (:class:`~jetson.dynamics.RobotParams`): ``base_link`` is the rear-axle
midpoint on the ground (the point whose pose the estimator tracks; REP-103: x forward, y left, z up),
the rear wheels at ``(0, +-l)``, the front ones at ``(L, +-l)`` behind a revolute steering joint about
z each (limits ``+-delta_max``), every wheel on a continuous joint about its axle (y). The chassis is a
box over the wheelbase and the track; its mass and the wheels' are ``m_c`` and ``m_w``. Only the
sizes are the robot's: the shapes are boxes and cylinders.
"""

from __future__ import annotations

import math
from typing import Any
from xml.sax.saxutils import quoteattr

URDF_TOPIC = "/robot_description"
# the schema name Foxglove's 3D panel takes a URDF from (a topic named */robot_description)
URDF_SCHEMA = {"title": "std_msgs/String", "description": "The robot's URDF (XML) as text",
               "type": "object", "properties": {"data": {"type": "string"}}}
ROOT_LINK = "base_link"
WHEEL_WIDTH_OF_RADIUS = 0.6  # a wheel's width, as a fraction of its radius (drawing only)
CHASSIS_HEIGHT_OF_RADIUS = 0.8
_CHASSIS_COLOR = "0.55 0.6 0.65 1"
_WHEEL_COLOR = "0.1 0.1 0.1 1"
_ORIGIN = '<origin xyz="0 0 0" rpy="0 0 0"/>'


def _f(x: float) -> str:
    return format(float(x), ".6g")


def _xyz(x: float, y: float, z: float) -> str:
    return f"{_f(x)} {_f(y)} {_f(z)}"


def _box_inertia(m: float, a: float, b: float, c: float) -> tuple[float, float, float]:
    return m * (b * b + c * c) / 12.0, m * (a * a + c * c) / 12.0, m * (a * a + b * b) / 12.0


def _link(name: str, geometry: str = "", origin: str = _ORIGIN, color: str = "", mass: float = 0.0,
          inertia: tuple[float, float, float] = (0.0, 0.0, 0.0), mass_at: str = _ORIGIN) -> list[str]:
    """A link: its shape at ``origin`` (none: a frame only), its mass at ``mass_at`` (0: none)."""
    out = [f"  <link name={quoteattr(name)}>"]
    if geometry:
        shape = [f"      {origin}", f"      <geometry>{geometry}</geometry>"]
        out += ["    <visual>", *shape,
                f'      <material name={quoteattr(name + "_material")}><color rgba="{color}"/></material>',
                "    </visual>", "    <collision>", *shape, "    </collision>"]
    if mass > 0.0:
        ixx, iyy, izz = inertia
        out += ["    <inertial>", f"      {mass_at}", f'      <mass value="{_f(mass)}"/>',
                f'      <inertia ixx="{_f(ixx)}" ixy="0" ixz="0" iyy="{_f(iyy)}" iyz="0" izz="{_f(izz)}"/>',
                "    </inertial>"]
    out.append("  </link>")
    return out


def _joint(name: str, kind: str, parent: str, child: str, xyz: str, axis: str = "",
           limit: tuple[float, float] | None = None) -> list[str]:
    out = [f"  <joint name={quoteattr(name)} type={quoteattr(kind)}>", f'    <parent link="{parent}"/>',
           f'    <child link="{child}"/>', f'    <origin xyz="{xyz}" rpy="0 0 0"/>']
    if axis:
        out.append(f'    <axis xyz="{axis}"/>')
    if limit is not None:
        out.append(f'    <limit lower="{_f(limit[0])}" upper="{_f(limit[1])}" effort="0" velocity="0"/>')
    out.append("  </joint>")
    return out


def robot_urdf(robot: Any, wheel_radius_m: float, name: str = "clmr") -> str:
    """The URDF (XML text) of ``robot`` (a :class:`~jetson.dynamics.RobotParams`) with wheels of
    ``wheel_radius_m``."""
    wheelbase, half_track, r = float(robot.L), float(robot.l), float(wheel_radius_m)
    if not (wheelbase > 0 and half_track >= 0 and r > 0):
        raise ValueError(f"robot_urdf: L = {wheelbase}, l = {half_track}, wheel radius {r}: not a robot")
    width = WHEEL_WIDTH_OF_RADIUS * r
    length, body_h = wheelbase + 2.0 * r, CHASSIS_HEIGHT_OF_RADIUS * r
    body_w = max(2.0 * half_track - width, width)  # between the wheels
    body_origin = f'<origin xyz="{_xyz(wheelbase / 2.0, 0.0, r + body_h / 2.0)}" rpy="0 0 0"/>'
    wheel_geometry = f'<cylinder radius="{_f(r)}" length="{_f(width)}"/>'
    wheel_origin = f'<origin xyz="0 0 0" rpy="{_f(math.pi / 2.0)} 0 0"/>'  # the cylinder's axis (z) along y
    m_w = float(getattr(robot, "m_w", 0.0))
    wheel_inertia = (m_w * (3 * r * r + width * width) / 12.0, m_w * r * r / 2.0,
                     m_w * (3 * r * r + width * width) / 12.0)
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(name)}>"]
    lines += _link(ROOT_LINK)
    m_c = float(getattr(robot, "m_c", 0.0))
    lines += _link("chassis", f'<box size="{_xyz(length, body_w, body_h)}"/>', body_origin, _CHASSIS_COLOR,
                   m_c, _box_inertia(m_c, length, body_w, body_h), body_origin)
    lines += _joint("chassis_joint", "fixed", ROOT_LINK, "chassis", "0 0 0")
    delta_max = math.radians(float(getattr(robot, "delta_max_deg", 45.0)))
    for side, y in (("left", half_track), ("right", -half_track)):
        rear = f"rear_{side}_wheel"
        lines += _link(rear, wheel_geometry, wheel_origin, _WHEEL_COLOR, m_w, wheel_inertia)
        lines += _joint(f"{rear}_joint", "continuous", ROOT_LINK, rear, _xyz(0.0, y, r), "0 1 0")
        steer, front = f"front_{side}_steering", f"front_{side}_wheel"
        lines += _link(steer)
        lines += _joint(f"{steer}_joint", "revolute", ROOT_LINK, steer, _xyz(wheelbase, y, r), "0 0 1",
                        (-delta_max, delta_max))
        lines += _link(front, wheel_geometry, wheel_origin, _WHEEL_COLOR, m_w, wheel_inertia)
        lines += _joint(f"{front}_joint", "continuous", steer, front, "0 0 0", "0 1 0")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
