"""The ULC command layout and validation."""

from __future__ import annotations

import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.robots.g1.joints import ARM_JOINTS, G1_JOINTS


def test_layout_is_velocity_height_torso_then_arms_in_dds_order():
    assert C.FIELDS[:7] == ("vx", "vy", "wz", "height", "torso_yaw", "torso_roll", "torso_pitch")
    assert C.FIELDS[7:] == tuple(G1_JOINTS.names[i] for i in ARM_JOINTS)
    assert C.DIM == 21


def test_ranges_are_the_papers_command_space():
    assert C.LOWER[:7].tolist() == [-0.45, -0.45, -1.2, 0.30, -2.62, -0.52, -0.52]
    assert C.UPPER[:7].tolist() == [0.55, 0.45, 1.2, 0.75, 2.62, 0.52, 1.57]
    np.testing.assert_array_equal(C.LOWER[C.ARMS], G1_JOINTS.lower[ARM_JOINTS])


def test_out_of_range_is_clamped_and_counted():
    validator = C.CommandValidator()
    command = C.default_command()
    command[C.index("vx")] = 3.0
    used = validator(command)
    assert used[C.index("vx")] == 0.55 and validator.clamped == 1 and validator.rejected == 0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_is_rejected_and_last_valid_kept(bad):
    validator = C.CommandValidator()
    good = C.default_command()
    good[C.index("height")] = 0.6
    validator(good)
    command = good.copy()
    command[C.index("torso_pitch")] = bad
    np.testing.assert_array_equal(validator(command), good)
    assert validator.rejected == 1


def test_wrong_shape_is_rejected_with_clear_error():
    with pytest.raises(C.InvalidCommand, match="21 values"):
        C.check_shape_and_finite(np.zeros(5))


def test_range_bounds_narrow_the_command_space():
    lower, upper = C.range_bounds({"height": (0.5, 0.9), "left_elbow_joint": (0.1, 0.4)})
    i, e = C.index("height"), C.index("left_elbow_joint")
    assert (lower[i], upper[i]) == (0.5, C.UPPER[i])  # clipped to the command space
    assert (lower[e], upper[e]) == (0.1, 0.4)
    others = np.ones(C.DIM, dtype=bool)
    others[[i, e]] = False
    np.testing.assert_array_equal(lower[others], C.LOWER[others])
    np.testing.assert_array_equal(upper[others], C.UPPER[others])
    np.testing.assert_array_equal(C.range_bounds(None)[0], C.LOWER)
    with pytest.raises(ValueError, match="does not overlap"):
        C.range_bounds({"height": (1.5, 2.0)})
    with pytest.raises(ValueError):
        C.range_bounds({"no_such_field": (0.0, 1.0)})
