"""Tracking-accuracy metrics of the ULC paper's evaluation table.

Every metric is a mean absolute error over all environments and all control
steps (steps on which an episode ended by falling are not counted)::

    E_v  m/s    ‖v_xy − v*_xy‖, pelvis linear velocity in the pelvis heading frame
    E_w  rad/s  |ω_z − ω*_z|, pelvis gyro z
    E_h  m      |h − h*|, pelvis height above the (flat) floor: base position z
    E_y  rad    |wrap(yaw − yaw*)|    torso orientation relative to the pelvis
    E_r  rad    |wrap(roll − roll*)|    heading frame, ZXY Euler as in
    E_p  rad    |wrap(pitch − pitch*)|  :func:`frames.torso_yaw_roll_pitch`
    E_a  rad    mean over the 14 arm joints of |q − q*|

The reference ``*`` is always the command the operator *intended*: the goal
after quintic interpolation, before stochastic delayed release.  The
controller is fed the delayed (effective) command, so in the ``mutation``
scenario the lag the delay introduces counts as tracking error, as in the
paper.

A metric whose capability the controller lacks (not in
``controller.capabilities``) is ``None`` (printed "/").

Falls: an episode ends as a fall when the pelvis is below
:data:`FALL_HEIGHT` or tilted more than :data:`FALL_TILT` from vertical.
Fall rate is falls / counted episodes (the harness counts an episode only if
it could run its full length, 10 s, before the run ends, so late restarts do not
bias it); time-to-fall is the mean episode time at the fall over the counted
episodes that fell (``None`` when none fell).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import ALL_CAPABILITIES
from ulc_teleop.controller.frames import projected_gravity, torso_yaw_roll_pitch, world_to_heading, wrap_angle
from ulc_teleop.controller.safety import MAX_TILT

METRICS: tuple[str, ...] = ("E_v", "E_w", "E_h", "E_y", "E_p", "E_r", "E_a")

METRIC_CAPABILITY: dict[str, str] = {
    "E_v": "velocity",
    "E_w": "yaw_rate",
    "E_h": "height",
    "E_y": "torso_yaw",
    "E_p": "torso_pitch",
    "E_r": "torso_roll",
    "E_a": "arms",
}

# Which command fields each capability owns (held at the default when lacking).
CAPABILITY_FIELDS: dict[str, tuple[str, ...]] = {
    "velocity": ("vx", "vy"),
    "yaw_rate": ("wz",),
    "height": ("height",),
    "torso_yaw": ("torso_yaw",),
    "torso_pitch": ("torso_pitch",),
    "torso_roll": ("torso_roll",),
    "arms": C.ARM_FIELDS,
}
assert set(CAPABILITY_FIELDS) == set(ALL_CAPABILITIES)

# m, pelvis height: below the deepest squat the command space asks for, by a margin, so that a
# controller missing a 0.30 m squat by millimetres is scored on its height error, not as fallen.
FALL_HEIGHT = round(float(C.LOWER[C.index("height")]) - 0.05, 3)
FALL_TILT = MAX_TILT  # rad between the pelvis z axis and vertical: where the safety layer damps

_YAW, _ROLL, _PITCH = C.index("torso_yaw"), C.index("torso_roll"), C.index("torso_pitch")


def capability_mask(capabilities) -> np.ndarray:
    """Bool (DIM,): the command fields a controller with ``capabilities`` tracks."""
    mask = np.zeros(C.DIM, dtype=bool)
    for capability in capabilities:
        if capability not in CAPABILITY_FIELDS:
            raise ValueError(f"unknown capability {capability!r}; expected one of {ALL_CAPABILITIES}")
        for name in CAPABILITY_FIELDS[capability]:
            mask[C.index(name)] = True
    return mask


@dataclass
class Measurement:
    """What was achieved, batched over N envs: the quantities the metrics compare."""

    velocity_xy: np.ndarray  # (N, 2) m/s, heading frame
    yaw_rate: np.ndarray  # (N,) rad/s
    height: np.ndarray  # (N,) m
    torso: np.ndarray  # (N, 3) rad: yaw, roll, pitch relative to the pelvis heading frame
    arms: np.ndarray  # (N, 14) rad, arm joint positions in command order
    tilt: np.ndarray  # (N,) rad, pelvis z axis vs vertical


def tilt_of(pelvis_quat: np.ndarray) -> np.ndarray:
    """Angle (rad) between the pelvis z axis and the world vertical."""
    gravity = projected_gravity(pelvis_quat)
    return np.arccos(np.clip(-gravity[..., 2], -1.0, 1.0))


def measure(base_position, base_quaternion, base_linear_velocity, pelvis_gyro, torso_quaternion, arm_q) -> Measurement:
    """Build a :class:`Measurement` from simulator quantities, each with a leading (N,) axis.

    ``base_linear_velocity`` is world frame (rotated here into the pelvis
    heading frame); ``pelvis_gyro`` is the pelvis IMU's body-frame rate (its z
    is the yaw rate); height is the base position z (flat floor).
    """
    base_position = np.atleast_2d(np.asarray(base_position, dtype=np.float64))
    base_quaternion = np.atleast_2d(np.asarray(base_quaternion, dtype=np.float64))
    velocity = world_to_heading(np.atleast_2d(np.asarray(base_linear_velocity, dtype=np.float64)), base_quaternion)
    return Measurement(
        velocity_xy=velocity[:, :2],
        yaw_rate=np.atleast_2d(np.asarray(pelvis_gyro, dtype=np.float64))[:, 2],
        height=base_position[:, 2],
        torso=torso_yaw_roll_pitch(base_quaternion, np.atleast_2d(np.asarray(torso_quaternion, dtype=np.float64))),
        arms=np.atleast_2d(np.asarray(arm_q, dtype=np.float64)),
        tilt=tilt_of(base_quaternion),
    )


def standing_still(n: int) -> Measurement:
    """N robots that never leave the default pose.

    Their errors are the floor a controller must beat to be tracking a command
    at all: over the whole command space a robot that stands still scores
    E_v ≈ 0.34 m/s, so an E_v near that means the velocity commands were ignored.
    """
    d = C.DEFAULT
    return Measurement(velocity_xy=np.zeros((n, 2)), yaw_rate=np.zeros(n), height=np.full(n, d[C.HEIGHT]),
                       torso=np.tile(d[C.TORSO], (n, 1)), arms=np.tile(d[C.ARMS], (n, 1)), tilt=np.zeros(n))


def fallen(measurement: Measurement) -> np.ndarray:
    """Bool (N,): pelvis below :data:`FALL_HEIGHT` or tilted beyond :data:`FALL_TILT`."""
    return (measurement.height < FALL_HEIGHT) | (measurement.tilt > FALL_TILT)


def step_errors(measurement: Measurement, intended: np.ndarray) -> dict[str, np.ndarray]:
    """Per-env absolute errors (N,) of one control step against the intended command (N, 21)."""
    intended = np.atleast_2d(np.asarray(intended, dtype=np.float64))
    torso_err = np.abs(wrap_angle(measurement.torso - intended[:, [_YAW, _ROLL, _PITCH]]))
    return {
        "E_v": np.linalg.norm(measurement.velocity_xy - intended[:, 0:2], axis=-1),
        "E_w": np.abs(measurement.yaw_rate - intended[:, 2]),
        "E_h": np.abs(measurement.height - intended[:, C.HEIGHT]),
        "E_y": torso_err[:, 0],
        "E_r": torso_err[:, 1],
        "E_p": torso_err[:, 2],
        "E_a": np.abs(measurement.arms - intended[:, C.ARMS]).mean(axis=-1),
    }


@dataclass
class TrackingAccumulator:
    """Running sums for the mean absolute errors and the episode statistics."""

    capabilities: tuple[str, ...]
    sums: dict[str, float] = field(default_factory=lambda: {m: 0.0 for m in METRICS})
    samples: int = 0
    episodes: int = 0
    falls: int = 0
    fall_times: list[float] = field(default_factory=list)

    def add(self, errors: dict[str, np.ndarray], mask=None) -> None:
        """Count one step's errors for the envs in ``mask`` (all when None)."""
        first = np.asarray(errors["E_v"])
        mask = np.ones(first.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        count = int(mask.sum())
        if count == 0:
            return
        for metric in METRICS:
            self.sums[metric] += float(np.asarray(errors[metric], dtype=np.float64)[mask].sum())
        self.samples += count

    def end_episode(self, fell: bool, time: float | None = None) -> None:
        self.episodes += 1
        if fell:
            self.falls += 1
            self.fall_times.append(float(time))

    def result(self) -> dict:
        """Metric -> mean absolute error (None without the capability), plus fall statistics."""
        out: dict = {}
        for metric in METRICS:
            if METRIC_CAPABILITY[metric] not in self.capabilities or self.samples == 0:
                out[metric] = None
            else:
                out[metric] = self.sums[metric] / self.samples
        out["fall_rate"] = self.falls / self.episodes if self.episodes else None
        out["time_to_fall"] = float(np.mean(self.fall_times)) if self.fall_times else None
        out["episodes"] = self.episodes
        out["falls"] = self.falls
        out["samples"] = self.samples
        return out


SUMMARY_KEYS: tuple[str, ...] = METRICS + ("fall_rate", "time_to_fall")


def summarize_seeds(per_seed: list[dict]) -> tuple[dict, dict]:
    """Mean and standard deviation (population, ddof 0) over seeds for every summary key.

    A key that is None for every seed stays None; seeds where it is None
    (e.g. time-to-fall of a seed without falls) are left out of its mean.
    """
    mean, std = {}, {}
    for key in SUMMARY_KEYS:
        values = [r[key] for r in per_seed if r.get(key) is not None]
        if not values:
            mean[key] = std[key] = None
        else:
            mean[key] = float(np.mean(values))
            std[key] = float(np.std(values))
    return mean, std
