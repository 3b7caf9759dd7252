"""The project's own primitive shapes for the G1: collision and visual.

No meshes: every link is drawn and collided with spheres, capsules, cylinders
and boxes, so the MJCF and the URDF need no asset files and the light training
model stays cheap.  Shapes are written for the left side and the centre line;
each ``left_*`` shape is mirrored (y → −y) onto its ``right_*`` twin.

Collision roles:
  * ``foot``: the four contact spheres per foot, the only robot geoms in the
    light *training* collision profile (feet against the floor).
  * ``body``: capsules/boxes for pelvis, thighs, shins, torso, head, arms and
    hands, added in the *full* profile so arms and hands touch scene objects.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ulc_teleop.robots.g1.description import FOOT_BODIES, FOOT_CONTACT_POINTS, FOOT_SPHERE_RADIUS

DARK = (0.13, 0.13, 0.15, 1.0)
SILVER = (0.74, 0.76, 0.80, 1.0)
VISOR = (0.05, 0.05, 0.07, 1.0)
SOLE = (0.25, 0.25, 0.27, 1.0)


@dataclass(frozen=True)
class Shape:
    """A primitive in a body frame, sized the MuJoCo way.

    sphere: (r,); capsule/cylinder: (r, half-length) along the local z axis
    (use :func:`segment` to place one between two points); box: half extents.
    """

    body: str
    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rgba: tuple[float, float, float, float] = DARK
    visual: bool = True
    collision: str | None = None  # None, "foot" or "body"

    def mirrored(self) -> Shape:
        w, x, y, z = self.quat
        return replace(
            self,
            body=self.body.replace("left_", "right_"),
            pos=(self.pos[0], -self.pos[1], self.pos[2]),
            quat=(w, -x, y, -z),
        )


def segment(body: str, kind: str, start, end, radius: float, **kw) -> Shape:
    """A capsule or cylinder whose axis runs from ``start`` to ``end``."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    return Shape(body, kind, (radius, length / 2), tuple((a + b) / 2), _quat_z_to(axis / length), **kw)


def _quat_z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """Shortest-arc rotation taking +z onto ``direction`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    cross, dot = np.cross(z, direction), float(np.dot(z, direction))
    if dot < -0.999999:
        return (0.0, 1.0, 0.0, 0.0)
    q = np.array([1.0 + dot, *cross])
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


_Y = _quat_z_to(np.array([0.0, 1.0, 0.0]))
_X = _quat_z_to(np.array([1.0, 0.0, 0.0]))

_CENTRE = (
    Shape("pelvis", "box", (0.06, 0.085, 0.05), (0.0, 0.0, -0.06), rgba=SILVER),
    segment("pelvis", "capsule", (0, -0.055, -0.08), (0, 0.055, -0.08), 0.06, visual=False, collision="body"),
    Shape("waist_yaw_link", "cylinder", (0.055, 0.025), (0.0, 0.0, 0.02)),
    Shape("torso_link", "box", (0.07, 0.105, 0.075), (0.0, 0.0, 0.23), rgba=SILVER),
    Shape("torso_link", "box", (0.06, 0.08, 0.06), (0.0, 0.0, 0.1)),
    segment("torso_link", "capsule", (0, 0, 0.08), (0, 0, 0.26), 0.1, visual=False, collision="body"),
    segment("torso_link", "cylinder", (0, 0, 0.3), (0, 0, 0.39), 0.03),
    Shape("torso_link", "sphere", (0.055,), (0.0, 0.0, 0.44), rgba=VISOR, collision="body"),
    Shape("torso_link", "cylinder", (0.058, 0.012), (0.0, 0.0, 0.44), rgba=SILVER),
)

_LEFT = (
    Shape("left_hip_pitch_link", "cylinder", (0.045, 0.03), (0.0, 0.035, -0.02), _Y),
    segment("left_hip_roll_link", "capsule", (0, 0, -0.01), (0.025, 0, -0.1), 0.045),
    segment("left_hip_yaw_link", "capsule", (0, 0, -0.01), (-0.072, 0.002, -0.16), 0.055, rgba=SILVER, collision="body"),
    segment("left_knee_link", "capsule", (0, 0, -0.02), (0, 0, -0.27), 0.045, collision="body"),
    Shape("left_ankle_roll_link", "box", (0.095, 0.035, 0.012), (0.035, 0.0, -0.022), rgba=SOLE),
    Shape("left_shoulder_pitch_link", "cylinder", (0.04, 0.025), (0.0, 0.025, -0.005), _Y),
    segment("left_shoulder_roll_link", "capsule", (0, 0, 0), (0, 0.006, -0.09), 0.035),
    segment("left_shoulder_yaw_link", "capsule", (0, 0, 0), (0.0158, 0, -0.075), 0.035, rgba=SILVER, collision="body"),
    segment("left_elbow_link", "capsule", (0, 0, 0), (0.1, 0.0019, -0.01), 0.03, rgba=SILVER, collision="body"),
    segment("left_wrist_roll_link", "cylinder", (0, 0, 0), (0.038, 0, 0), 0.028),
    segment("left_wrist_pitch_link", "capsule", (0, 0, 0), (0.046, 0, 0), 0.026),
    Shape("left_wrist_yaw_link", "box", (0.045, 0.015, 0.035), (0.07, 0.0, 0.0), collision="body"),
)

_FEET = tuple(
    Shape(body, "sphere", (FOOT_SPHERE_RADIUS,), point, visual=False, collision="foot")
    for body in FOOT_BODIES
    for point in FOOT_CONTACT_POINTS
)

SHAPES: tuple[Shape, ...] = _CENTRE + _LEFT + tuple(s.mirrored() for s in _LEFT) + _FEET
