"""ulc_teleop: teleoperation data collection for LeRobot around the ULC whole-body controller."""

from ulc_teleop.robots.gl import select_gl_backend

__version__ = "0.1.0"

select_gl_backend()
