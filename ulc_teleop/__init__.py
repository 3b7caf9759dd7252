"""ulc_teleop: teleoperation data collection for LeRobot around the ULC whole-body controller."""

import os

# Before torch loads libgomp, which reads it once.  By default its OpenMP threads spin 300,000 times
# at every barrier; on a 2-core machine a second process (an evaluation beside training) then takes
# a spinning thread's core and the training's PPO slows to 386 env steps/s against 558-670 with
# brief spins (docs/results.md item 67).  A value set beforehand is kept.
os.environ.setdefault("GOMP_SPINCOUNT", "1000")

from ulc_teleop.robots.gl import select_gl_backend  # noqa: E402  (after the environment it reads)

__version__ = "0.1.0"

select_gl_backend()
