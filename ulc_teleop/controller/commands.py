"""The ULC command space: one named vector layout used by policy, bus and recorder.

Layout (21 floats, in this order)::

    0  vx           m/s    forward velocity in the pelvis heading frame
    1  vy           m/s    lateral velocity in the pelvis heading frame
    2  wz           rad/s  yaw rate
    3  height       m      pelvis height above the ground
    4  torso_yaw    rad    torso orientation relative to the yaw-aligned pelvis
    5  torso_roll   rad      heading frame, ZXY Euler (yaw, then roll, then pitch);
    6  torso_pitch  rad      pitch 1.57 is bent forward 90 degrees (hips + waist)
    7..20  arm joint targets, the 14 arm joints in DDS motor order

Ranges are the ULC paper's command-space table; arm targets are bounded by the
joint limits.  :class:`CommandValidator` is the gate every command passes
before it reaches a controller: non-finite vectors are rejected (the last valid
command is kept), out-of-range values are clamped and counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.robots.g1.description import DEFAULT_PELVIS_HEIGHT
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS, WAIST_JOINTS

BASE_FIELDS: tuple[str, ...] = ("vx", "vy", "wz", "height", "torso_yaw", "torso_roll", "torso_pitch")
ARM_FIELDS: tuple[str, ...] = tuple(G1_JOINTS.names[i] for i in ARM_JOINTS)
FIELDS: tuple[str, ...] = BASE_FIELDS + ARM_FIELDS
DIM = len(FIELDS)

VELOCITY = slice(0, 3)
HEIGHT = 3
TORSO = slice(4, 7)
ARMS = slice(7, DIM)

_BASE_RANGES = {
    "vx": (-0.45, 0.55),
    "vy": (-0.45, 0.45),
    "wz": (-1.2, 1.2),
    "height": (0.30, 0.75),
    "torso_yaw": (-2.62, 2.62),
    "torso_roll": (-0.52, 0.52),
    "torso_pitch": (-0.52, 1.57),
}


def _frozen(values) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    array.setflags(write=False)
    return array


LOWER = _frozen([_BASE_RANGES[f][0] for f in BASE_FIELDS] + list(G1_JOINTS.lower[ARM_JOINTS]))
UPPER = _frozen([_BASE_RANGES[f][1] for f in BASE_FIELDS] + list(G1_JOINTS.upper[ARM_JOINTS]))

# Standing still at the policy's default pose: zero velocity, upright torso,
# arms at their default joint positions, and the pelvis at the default pose's
# height (0.76 m) clipped into the command range (top: 0.75 m).
DEFAULT_HEIGHT = min(DEFAULT_PELVIS_HEIGHT, _BASE_RANGES["height"][1])
DEFAULT = _frozen([0.0, 0.0, 0.0, DEFAULT_HEIGHT, 0.0, 0.0, 0.0] + list(G1_JOINTS.default[ARM_JOINTS]))

# Live-teleop rate limits, units per second: how fast each field may move so a
# jump in operator input becomes a feasible command.
MAX_RATE = _frozen([1.0, 1.0, 2.0, 0.5, 1.5, 1.0, 1.5] + [3.0] * len(ARM_FIELDS))


def index(name: str) -> int:
    return FIELDS.index(name)


# The joints a command sets directly, and the field that sets each: the 14 arm
# joints from the arm fields (same names), and the waist from the torso fields.
# The waist's joint order (yaw, roll, pitch) is the torso fields' ZXY order, so
# with the pelvis upright the waist angles are the torso orientation; beyond the
# waist's ±0.52 rad pitch the rest of a bow has to come from the hips.
COMMANDED_JOINTS = tuple(sorted([*ARM_JOINTS, *WAIST_JOINTS]))
_SOURCE_FIELD = np.zeros(G1_JOINTS.count, dtype=int)
_SOURCE_FIELD[ARM_JOINTS] = np.arange(ARMS.start, ARMS.stop)
_SOURCE_FIELD[WAIST_JOINTS] = np.arange(TORSO.start, TORSO.stop)


def commanded_joint_angles(command: np.ndarray, joints=COMMANDED_JOINTS) -> np.ndarray:
    """Joint angles (…, len(joints)) a command (…, 21) asks of ``joints``, clipped to their limits."""
    joints = np.asarray(joints)
    return np.clip(np.asarray(command)[..., _SOURCE_FIELD[joints]], G1_JOINTS.lower[joints], G1_JOINTS.upper[joints])


def default_command() -> np.ndarray:
    return DEFAULT.copy()


def range_bounds(command_range: dict[str, tuple[float, float]] | None) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) 21-vectors: the command space narrowed to a controller's ``command_range`` (field -> (lo, hi))."""
    lower, upper = LOWER.copy(), UPPER.copy()
    for name, (lo, hi) in (command_range or {}).items():
        i = index(name)
        lower[i], upper[i] = max(float(lo), LOWER[i]), min(float(hi), UPPER[i])
        if lower[i] > upper[i]:
            raise ValueError(f"command range {name} = ({lo}, {hi}) does not overlap the command space")
    return lower, upper


class InvalidCommand(ValueError):
    """A command vector that cannot be used at all (wrong size, NaN, inf)."""


@dataclass
class CommandValidator:
    """Rejects non-finite commands, clamps out-of-range ones, and counts both."""

    last_valid: np.ndarray = field(default_factory=default_command)
    rejected: int = 0
    clamped: int = 0

    def __call__(self, command) -> np.ndarray:
        """Return a usable command; a rejected one yields the last valid command."""
        try:
            vector = check_shape_and_finite(command)
        except InvalidCommand:
            self.rejected += 1
            return self.last_valid.copy()
        clipped = np.clip(vector, LOWER, UPPER)
        if np.any(clipped != vector):
            self.clamped += 1
        self.last_valid = clipped
        return clipped.copy()


def check_shape_and_finite(command) -> np.ndarray:
    vector = np.asarray(command, dtype=np.float64)
    if vector.shape != (DIM,):
        raise InvalidCommand(f"ULC command must have {DIM} values ({', '.join(FIELDS[:7])}, 14 arm joints); got shape {vector.shape}")
    bad = ~np.isfinite(vector)
    if bad.any():
        names = [FIELDS[i] for i in np.flatnonzero(bad)]
        raise InvalidCommand(f"ULC command has non-finite values in {names}")
    return vector
