"""The legs' share of a bow past the waist's reach, as a feed-forward on their targets.

The waist pitches 0.52 rad; a torso command bent further (to 1.57 rad) is
the hips' to make, with the pelvis pitched forward and, to keep the centre of
mass over the feet, the hips pushed back (knees and ankles).  That posture is
some 0.8 rad from the default on each joint, three times what the policy's
0.25-scaled actions reach comfortably, and trained policies never found it:
the pelvis stayed at +0.27 rad whatever the bend asked, and bends past the
waist's reach missed by 0.27–0.29 rad (docs/results.md, item 46).  So a
policy trained with it gets the change in the balanced posture
(``training.posture.bend_posture_table``, in its metadata as
``bend_posture``) added to its leg targets, and learns the balance on top, as
its waist learns on top of the commanded angles.
"""

from __future__ import annotations

import numpy as np

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.frames import forward_tilt
from ulc_teleop.robots.g1.joints import G1_JOINTS

_WAIST_REACH = G1_JOINTS.upper[G1_JOINTS.index["waist_pitch_joint"]]


def _cell(grid: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower grid index and fraction towards the next, for values clipped into the grid."""
    position = np.interp(x, grid, np.arange(len(grid)))
    low = np.minimum(np.floor(position).astype(int), len(grid) - 2)
    return low, position - low


class BendPosture:
    """Leg target offsets for bows past the waist's reach, from a policy metadata's ``bend_posture``:
    ``{"height": [...], "pelvis_pitch": [...], "squat_pelvis_pitch": [...], "joints": [[names], ...],
    "angles": [height][pelvis_pitch][joint group], "gain": g}``, ``g`` the share of the posture's
    change the policy was trained with (a policy that never had it falls in 28 % of the whole-space
    evaluation's episodes given all of it at once)."""

    def __init__(self, table: dict):
        self.height = np.asarray(table["height"], dtype=np.float64)
        self.pelvis_pitch = np.asarray(table["pelvis_pitch"], dtype=np.float64)
        self.squat_pelvis_pitch = np.asarray(table["squat_pelvis_pitch"], dtype=np.float64)
        self.angles = np.asarray(table["angles"], dtype=np.float64)
        self.joints = [[G1_JOINTS.index[name] for name in group] for group in table["joints"]]
        self.gain = float(table["gain"])
        if not 0.0 <= self.gain <= 1.0:
            raise ValueError(f"bend posture gain must be in [0, 1], not {self.gain}")
        expected = (len(self.height), len(self.pelvis_pitch), len(self.joints))
        if self.angles.shape != expected or self.squat_pelvis_pitch.shape != self.height.shape:
            raise ValueError(f"bend posture table angles {self.angles.shape} do not match its grids {expected}")

    def _posture(self, height: np.ndarray, pelvis_pitch: np.ndarray) -> np.ndarray:
        i, s = _cell(self.height, height)
        j, t = _cell(self.pelvis_pitch, pelvis_pitch)
        s, t = s[..., None], t[..., None]
        a = self.angles
        return (1 - s) * ((1 - t) * a[i, j] + t * a[i, j + 1]) + s * ((1 - t) * a[i + 1, j] + t * a[i + 1, j + 1])

    def _squat_pelvis_pitch(self, height: np.ndarray) -> np.ndarray:
        return np.interp(height, self.height, self.squat_pelvis_pitch)

    def pelvis_pitch_needed(self, command: np.ndarray) -> np.ndarray:
        """The pelvis pitch (rad) commands (…, 21) ask for: the squat's at their height, or the part of their
        torso's forward tilt past the waist's reach, whichever is larger (the reward's allowance,
        ``training.posture.pelvis_pitch_allowance``, takes the pitch itself: the same untwisted)."""
        command = np.asarray(command, dtype=np.float64)
        return np.maximum(self._squat_pelvis_pitch(command[..., C.HEIGHT]), forward_tilt(command[..., C.TORSO]) - _WAIST_REACH)

    def leg_offsets(self, command: np.ndarray) -> np.ndarray:
        """What commands (…, 21) add to the legs' targets (…, 29): the gain times the bow's balanced posture
        less the squat's at the same height (zero for commands the waist reaches alone)."""
        command = np.asarray(command, dtype=np.float64)
        height = command[..., C.HEIGHT]
        unbent = self._posture(height, self._squat_pelvis_pitch(height))
        change = self.gain * (self._posture(height, self.pelvis_pitch_needed(command)) - unbent)
        offsets = np.zeros(command.shape[:-1] + (G1_JOINTS.count,))
        for k, group in enumerate(self.joints):
            offsets[..., group] = change[..., k : k + 1]
        return offsets
