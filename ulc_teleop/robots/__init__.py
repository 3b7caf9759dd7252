"""Robot backends (MuJoCo now, Unitree DDS later) behind one low-level interface."""
