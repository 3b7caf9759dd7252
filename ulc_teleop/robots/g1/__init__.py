"""The G1 29-DoF: description (source of truth) and the MJCF/URDF generated from it."""

from ulc_teleop.robots.g1.joints import G1_JOINTS, JointTable

__all__ = ["G1_JOINTS", "JointTable"]
