"""Per-joint vectors in DDS motor order, derived once from the description.

Everything that needs a joint's name, limit, gain or default position reads it
from :data:`G1_JOINTS`; the arrays are read-only so nobody edits a copy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.robots.g1 import description as d


def _frozen(values) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class JointTable:
    names: tuple[str, ...]
    bodies: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    velocity: np.ndarray
    armature: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    default: np.ndarray
    index: dict[str, int] = field(repr=False)

    @property
    def count(self) -> int:
        return len(self.names)

    @property
    def torque_reach(self) -> np.ndarray:
        """rad: how far a target may sit from its joint before the default stiffness asks for more than the motor's effort."""
        return self.effort / self.kp

    def indices(self, names) -> np.ndarray:
        """DDS indices of the named joints, in the order given."""
        return np.array([self.index[n] for n in names], dtype=np.int64)

    def select(self, predicate) -> np.ndarray:
        """DDS indices of joints whose name satisfies ``predicate``."""
        return np.array([i for i, n in enumerate(self.names) if predicate(n)], dtype=np.int64)


def _build() -> JointTable:
    by_joint = {link.joint.name: link for link in d.LINKS if link.joint is not None}
    names = tuple(name for name, _ in d.DDS_JOINTS)
    motors = [d.MOTORS[m] for _, m in d.DDS_JOINTS]
    armature = np.array([m.armature for m in motors])
    omega = 2.0 * math.pi * d.PD_NATURAL_FREQUENCY_HZ
    return JointTable(
        names=names,
        bodies=tuple(by_joint[n].name for n in names),
        lower=_frozen([by_joint[n].joint.limits[0] for n in names]),
        upper=_frozen([by_joint[n].joint.limits[1] for n in names]),
        effort=_frozen([m.effort for m in motors]),
        velocity=_frozen([m.velocity for m in motors]),
        armature=_frozen(armature),
        kp=_frozen(armature * omega**2),
        kd=_frozen([d.ARM_DAMPING if any(k in n for k in d.ARM_DAMPED_JOINTS) else 2.0 * d.PD_DAMPING_RATIO * a * omega
                    for n, a in zip(names, armature, strict=True)]),
        default=_frozen(d.DEFAULT_POSE_DDS),
        index={n: i for i, n in enumerate(names)},
    )


G1_JOINTS: JointTable = _build()

LEG_JOINTS = G1_JOINTS.select(lambda n: any(k in n for k in ("hip", "knee", "ankle")))
WAIST_JOINTS = G1_JOINTS.select(lambda n: n.startswith("waist"))
ARM_JOINTS = G1_JOINTS.select(lambda n: any(k in n for k in ("shoulder", "elbow", "wrist")))
DAMPED_ARM_JOINTS = G1_JOINTS.select(lambda n: any(k in n for k in d.ARM_DAMPED_JOINTS))  # kd = d.ARM_DAMPING
