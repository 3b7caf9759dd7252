"""The legs' feed-forward for bows past the waist's reach, from the table a policy's metadata carries."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.bend_posture import BendPosture
from ulc_teleop.controller.training.posture import bend_posture_metadata
from ulc_teleop.robots.g1.joints import G1_JOINTS

HIP, KNEE, ANKLE = (G1_JOINTS.index[f"left_{j}_joint"] for j in ("hip_pitch", "knee", "ankle_pitch"))
LEGS = [G1_JOINTS.index[f"{side}_{j}_joint"] for side in ("left", "right") for j in ("hip_pitch", "knee", "ankle_pitch")]


@pytest.fixture(scope="module")
def bend():
    return BendPosture(bend_posture_metadata())


def _commands(height, yaw_roll_pitch):
    commands = np.tile(C.default_command(), (len(yaw_roll_pitch), 1))
    commands[:, C.HEIGHT] = height
    commands[:, C.TORSO] = yaw_roll_pitch
    return commands


def test_what_the_waist_reaches_alone_leaves_the_legs_alone(bend):
    commands = _commands(0.75, [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [1.0, 0.3, -0.4], [np.pi / 2, 0.0, 1.5]])
    np.testing.assert_array_equal(bend.leg_offsets(commands), 0.0)  # the last: a bow to the side of a quarter twist


def test_a_deep_bow_pitches_the_pelvis_and_pushes_the_hips_back_on_both_legs(bend):
    offsets = bend.leg_offsets(_commands(0.75, [[0.0, 0.0, 0.8], [0.0, 0.0, 1.2]]))
    np.testing.assert_allclose(bend.pelvis_pitch_needed(_commands(0.75, [[0.0, 0.0, 1.2]])), 1.2 - 0.52, atol=0.01)
    assert np.all(np.delete(offsets, LEGS, axis=1) == 0.0)
    np.testing.assert_array_equal(offsets[:, LEGS[:3]], offsets[:, LEGS[3:]])  # both sides alike
    assert offsets[1, HIP] < offsets[0, HIP] < -0.2  # the hips flex with the bow
    assert offsets[1, ANKLE] > offsets[0, ANKLE] > 0.05  # and the shins come upright, the hips going back over the heels


def test_a_squat_already_pitched_past_the_bow_needs_nothing_more(bend):
    squat_pitch = np.interp(0.35, bend.height, bend.squat_pelvis_pitch)
    assert squat_pitch > 0.6
    np.testing.assert_array_equal(bend.leg_offsets(_commands(0.35, [[0.0, 0.0, 0.52 + squat_pitch - 0.05]])), 0.0)
    assert np.all(bend.leg_offsets(_commands(0.35, [[0.0, 0.0, 1.5]]))[:, HIP] < 0.0)


def test_the_offsets_change_smoothly_with_the_bow(bend):
    pitches = np.linspace(0.0, 1.57, 200)
    offsets = bend.leg_offsets(_commands(0.6, np.stack([np.zeros(200), np.zeros(200), pitches], axis=1)))
    assert np.abs(np.diff(offsets, axis=0)).max() < 0.02  # no jump over 8 mrad steps of the command


def test_the_gain_scales_the_offsets(bend):
    commands = _commands(0.7, [[0.0, 0.0, 1.0], [0.3, 0.1, 1.4]])
    np.testing.assert_allclose(BendPosture(bend_posture_metadata(0.4)).leg_offsets(commands), 0.4 * bend.leg_offsets(commands), atol=1e-12)


def test_a_table_whose_angles_do_not_match_its_grids_or_whose_gain_is_off_is_refused():
    table = bend_posture_metadata()
    with pytest.raises(ValueError, match="do not match"):
        BendPosture({**table, "angles": table["angles"][:-1]})
    with pytest.raises(ValueError, match="gain"):
        BendPosture({**table, "gain": 1.5})
