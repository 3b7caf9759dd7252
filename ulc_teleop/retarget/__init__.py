"""Retargeting operator hand poses to ULC command fields (whole-body IK with placo)."""

from ulc_teleop.retarget.placo_retargeter import ROBOT_FRAME_DOC, Retargeter, RetargetResult, step_pose, torso_angles

__all__ = ["ROBOT_FRAME_DOC", "RetargetResult", "Retargeter", "step_pose", "torso_angles"]
