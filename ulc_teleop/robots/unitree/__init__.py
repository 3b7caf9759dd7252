"""The real G1 over Unitree DDS: its message types, their CRC, the robot backend and a MuMoCo
stand-in that speaks the same topics."""
